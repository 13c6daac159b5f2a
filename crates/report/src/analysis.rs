//! What the report computes from a run: per-seed summaries, curves aggregated across seeds,
//! and per-variant summary rows.
//!
//! Conventions (the report states them too):
//! - generations are indexed by line order in `metrics.jsonl` (0, 1, 2, ... across
//!   iterations), not by the `generation` field;
//! - "best so far" is the running maximum of the recorded `best_so_far_*` fields, so a curve
//!   never decreases even if a record does (a note is added when one does);
//! - across seeds, generation g is aggregated over the seeds that reached g (the curves per
//!   generation);
//! - on real env steps, every seed contributes at x its value at its last generation with
//!   `env_steps` ≤ x, for x up to the smallest final `env_steps` of the variant's seeds (the
//!   curves per env step: seeds whose populations differ, e.g. after restarts, reach a
//!   generation at different step counts, and a budget ends each seed at its own count
//!   just past it);
//! - a seed's held-out numbers are those of its last evaluation (`eval.jsonl`) of each
//!   controller; a seed without one has NaN there, which the statistics leave out;
//! - at a budget of B real env steps a seed's value is its best-so-far normalised performance
//!   at its last generation with `env_steps` ≤ B; a variant has a value only when every one
//!   of its seeds ran to at least B steps and had a generation by then. The full budget is
//!   the smallest final `env_steps` over every seed of every variant, so all reached it.

use crate::ReportConfig;
use runformat::FindingsBasis;
use runformat::rundir::{EvalController, EvalRecord, RunData, SeedRun, VariantRun};
use runformat::stats::{MeanCi, mean_ci95};
use runformat::variants::Variant;

/// Curves of one seed, one entry per generation.
#[derive(Clone, Debug, PartialEq)]
pub struct SeedCurves {
    /// The seed.
    pub seed: u64,
    /// Cumulative real env steps at each generation.
    pub env_steps: Vec<u64>,
    /// Cumulative wall time at each generation, seconds.
    pub wall_s: Vec<f64>,
    /// Running maximum of `best_so_far_return`.
    pub best_so_far_return: Vec<f64>,
    /// Running maximum of `best_so_far_normalized_performance`.
    pub best_so_far_norm: Vec<f64>,
    /// The generation's mean return over candidates.
    pub mean_return: Vec<f64>,
    /// The generation's 95% interval over candidates (low, high), from the file.
    pub mean_return_ci: Vec<(f64, f64)>,
}

/// One aggregated point: generation index, env steps there, and the value across seeds.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CurvePoint {
    /// Generation index (line order); on a curve per env step, the latest generation any
    /// contributing seed had finished by then.
    pub generation: usize,
    /// Cumulative real env steps: the mean over the contributing seeds on a curve per
    /// generation, the grid point on a curve per env step.
    pub env_steps: f64,
    /// Mean and 95% interval across seeds.
    pub value: MeanCi,
}

/// A variant's curves: per seed and aggregated across seeds.
#[derive(Clone, Debug, PartialEq)]
pub struct VariantCurves {
    /// The variant.
    pub info: &'static Variant,
    /// Each seed's own curves.
    pub seeds: Vec<SeedCurves>,
    /// Best-so-far return across seeds.
    pub best_so_far_return: Vec<CurvePoint>,
    /// Best-so-far normalised performance across seeds, per generation.
    pub best_so_far_norm: Vec<CurvePoint>,
    /// Best-so-far normalised performance across seeds, per real env step: one point at
    /// every step count some seed finished a generation at, up to the count all reached.
    pub best_so_far_norm_by_steps: Vec<CurvePoint>,
    /// Generation mean return: across seeds when there are two or more; for one seed the
    /// interval is the file's interval over that generation's candidates.
    pub mean_return: Vec<CurvePoint>,
    /// Generation indices where a new iteration (or loop) begins, after the first, taken from
    /// the seed with the most generations.
    pub iteration_starts: Vec<usize>,
}

/// Running maximum, so that "best so far" never decreases. NaN values are skipped; entries
/// before the first finite value are NaN (nothing to plot yet).
fn running_max(xs: impl Iterator<Item = f64>) -> Vec<f64> {
    let mut best = f64::NEG_INFINITY;
    xs.map(|x| {
        if x > best {
            best = x;
        }
        if best == f64::NEG_INFINITY {
            f64::NAN
        } else {
            best
        }
    })
    .collect()
}

/// Whether a recorded series ever decreases (a contract violation worth a note); NaN values
/// are skipped.
fn decreases(xs: impl Iterator<Item = f64>) -> bool {
    let mut prev = f64::NEG_INFINITY;
    xs.filter(|x| !x.is_nan()).any(|x| {
        let d = x < prev;
        prev = x;
        d
    })
}

/// A seed's curves, and notes about records whose best-so-far decreased.
pub fn seed_curves(seed: &SeedRun, notes: &mut Vec<String>) -> SeedCurves {
    let r = &seed.records;
    let non_finite = r
        .iter()
        .flat_map(|g| {
            [
                g.mean_return,
                g.ci95_low,
                g.ci95_high,
                g.best_return,
                g.best_so_far_return,
            ]
            .into_iter()
            .chain([
                g.best_normalized_performance,
                g.best_so_far_normalized_performance,
            ])
            .chain(g.candidate_returns.iter().copied())
        })
        .filter(|x| !x.is_finite())
        .count();
    if non_finite > 0 {
        notes.push(format!(
            "{}: {non_finite} value(s) are null/NaN; statistics and curves leave them out",
            seed.dir.display()
        ));
    }
    if decreases(r.iter().map(|g| g.best_so_far_return))
        || decreases(r.iter().map(|g| g.best_so_far_normalized_performance))
    {
        notes.push(format!(
            "{}: a best_so_far field decreases; the report uses its running maximum",
            seed.dir.display()
        ));
    }
    SeedCurves {
        seed: seed.seed,
        env_steps: r.iter().map(|g| g.env_steps).collect(),
        wall_s: r.iter().map(|g| g.wall_s).collect(),
        best_so_far_return: running_max(r.iter().map(|g| g.best_so_far_return)),
        best_so_far_norm: running_max(r.iter().map(|g| g.best_so_far_normalized_performance)),
        mean_return: r.iter().map(|g| g.mean_return).collect(),
        mean_return_ci: r.iter().map(|g| (g.ci95_low, g.ci95_high)).collect(),
    }
}

fn aggregate(seeds: &[SeedCurves], pick: impl Fn(&SeedCurves) -> &[f64]) -> Vec<CurvePoint> {
    let len = seeds.iter().map(|s| pick(s).len()).max().unwrap_or(0);
    (0..len)
        .filter_map(|g| {
            let here: Vec<&SeedCurves> = seeds.iter().filter(|s| pick(s).len() > g).collect();
            let values: Vec<f64> = here.iter().map(|s| pick(s)[g]).collect();
            let steps: Vec<f64> = here.iter().map(|s| s.env_steps[g] as f64).collect();
            let value = mean_ci95(&values)?;
            Some(CurvePoint {
                generation: g,
                env_steps: steps.iter().sum::<f64>() / steps.len() as f64,
                value,
            })
        })
        .collect()
}

/// `pick` across seeds at every env-step count some seed finished a generation at, up to the
/// count every seed reached: each seed contributes its value at its last generation within
/// that many steps.
fn aggregate_by_steps(
    seeds: &[SeedCurves],
    pick: impl Fn(&SeedCurves) -> &[f64],
) -> Vec<CurvePoint> {
    let end = seeds
        .iter()
        .map(|s| s.env_steps.last().copied().unwrap_or(0))
        .min()
        .unwrap_or(0);
    let mut grid: Vec<u64> = seeds
        .iter()
        .flat_map(|s| s.env_steps.iter().copied().filter(|&x| x <= end))
        .collect();
    grid.sort_unstable();
    grid.dedup();
    grid.into_iter()
        .filter_map(|x| {
            let mut values = Vec::new();
            let mut generation = 0;
            for s in seeds {
                if let Some(g) = s.env_steps.iter().rposition(|&steps| steps <= x) {
                    values.push(pick(s)[g]);
                    generation = generation.max(g);
                }
            }
            Some(CurvePoint {
                generation,
                env_steps: x as f64,
                value: mean_ci95(&values)?,
            })
        })
        .collect()
}

/// All curves of a variant.
pub fn variant_curves(variant: &VariantRun, notes: &mut Vec<String>) -> VariantCurves {
    let seeds: Vec<SeedCurves> = variant
        .seeds
        .iter()
        .map(|s| seed_curves(s, notes))
        .collect();
    let mut mean_return = aggregate(&seeds, |s| &s.mean_return);
    if let [only] = seeds.as_slice() {
        for p in &mut mean_return {
            let (low, high) = only.mean_return_ci[p.generation];
            p.value.low = low;
            p.value.high = high;
        }
    }
    let iteration_starts = variant
        .seeds
        .iter()
        .max_by_key(|s| s.records.len())
        .map(|s| {
            s.records
                .windows(2)
                .enumerate()
                .filter(|(_, w)| w[1].iteration != w[0].iteration)
                .map(|(i, _)| i + 1)
                .collect()
        })
        .unwrap_or_default();
    VariantCurves {
        info: variant.info,
        iteration_starts,
        best_so_far_return: aggregate(&seeds, |s| &s.best_so_far_return),
        best_so_far_norm: aggregate(&seeds, |s| &s.best_so_far_norm),
        best_so_far_norm_by_steps: aggregate_by_steps(&seeds, |s| &s.best_so_far_norm),
        mean_return,
        seeds,
    }
}

/// One seed's end-of-run numbers.
#[derive(Clone, Debug, PartialEq)]
pub struct SeedSummary {
    /// The seed.
    pub seed: u64,
    /// Best return reached.
    pub best_return: f64,
    /// Best normalised performance reached.
    pub best_norm: f64,
    /// Real env steps when the best-so-far normalised performance first reached the threshold
    /// (see [`threshold_for`]).
    pub steps_to_threshold: u64,
    /// Wall time at that generation, seconds.
    pub wall_to_threshold_s: f64,
    /// The controller's parameter count (last record).
    pub param_count: u64,
    /// Generations recorded.
    pub generations: usize,
    /// Held-out normalised performance of the best controller (mean over the held-out cloth
    /// variations), at the seed's last evaluation; NaN without one.
    pub heldout_best: f64,
    /// The same for the CMA-ES mean; NaN without an evaluation.
    pub heldout_mean: f64,
    /// The best controller's normalised performance on the training start state, at the
    /// last evaluation; NaN without one.
    pub train_start_best: f64,
}

/// The level a seed must reach to count as "converged": `fraction` × its final best
/// normalised performance when that is positive; the final value itself otherwise (90% of a
/// negative number would lie above it).
pub fn threshold_for(final_best: f64, fraction: f64) -> f64 {
    if final_best > 0.0 {
        fraction * final_best
    } else {
        final_best
    }
}

/// A seed's summary from its curves; `None` for a seed with no generations.
pub fn seed_summary(c: &SeedCurves, param_count: u64, cfg: &ReportConfig) -> Option<SeedSummary> {
    let best_norm = *c.best_so_far_norm.last()?;
    let best_return = *c.best_so_far_return.last()?;
    let threshold = threshold_for(best_norm, cfg.threshold_fraction);
    let g = c
        .best_so_far_norm
        .iter()
        .position(|&v| v >= threshold)
        .unwrap_or(c.best_so_far_norm.len() - 1);
    Some(SeedSummary {
        seed: c.seed,
        best_return,
        best_norm,
        steps_to_threshold: c.env_steps[g],
        wall_to_threshold_s: c.wall_s[g],
        param_count,
        generations: c.best_so_far_norm.len(),
        heldout_best: f64::NAN,
        heldout_mean: f64::NAN,
        train_start_best: f64::NAN,
    })
}

/// The last evaluation of `controller` among `evals`.
fn last_eval(evals: &[EvalRecord], controller: EvalController) -> Option<&EvalRecord> {
    evals.iter().rev().find(|e| e.controller == controller)
}

/// A seed's best-so-far normalised performance at a budget of `budget` real env steps: the
/// running maximum at its last generation with `env_steps` ≤ `budget`; `None` when the seed
/// stopped before `budget` steps or had no generation by then.
pub fn best_at_budget(c: &SeedCurves, budget: u64) -> Option<f64> {
    if *c.env_steps.last()? < budget {
        return None;
    }
    let g = c.env_steps.iter().rposition(|&s| s <= budget)?;
    Some(c.best_so_far_norm[g]).filter(|v| v.is_finite())
}

/// The full budget of a run: the smallest final `env_steps` over every seed of every
/// variant (`None` for a run without generations).
pub fn full_budget(curves: &[VariantCurves]) -> Option<u64> {
    curves
        .iter()
        .flat_map(|v| &v.seeds)
        .filter_map(|s| s.env_steps.last().copied())
        .min()
}

/// A variant's row of the summary table: mean ± 95% CI over seeds.
#[derive(Clone, Debug, PartialEq)]
pub struct VariantSummary {
    /// The variant.
    pub info: &'static Variant,
    /// Each seed's numbers.
    pub seeds: Vec<SeedSummary>,
    /// Best return across seeds.
    pub best_return: MeanCi,
    /// Best normalised performance across seeds.
    pub best_norm: MeanCi,
    /// Real env steps to reach the threshold, across seeds.
    pub steps_to_threshold: MeanCi,
    /// Wall time to reach the threshold (seconds), across seeds.
    pub wall_to_threshold_s: MeanCi,
    /// Smallest and largest parameter count over seeds (equal unless seeds differ).
    pub param_count: (u64, u64),
    /// The seed whose best normalised performance is highest (ties: the lowest seed).
    pub best_seed: u64,
    /// Held-out normalised performance of the best controller, across seeds (n = 0 and NaN
    /// when no seed was evaluated).
    pub heldout_best: MeanCi,
    /// Held-out normalised performance of the CMA-ES mean, across seeds.
    pub heldout_mean: MeanCi,
    /// The best controller on the training start state, across seeds.
    pub train_start_best: MeanCi,
    /// Best-so-far normalised performance at each of [`Analysis::budgets`], across seeds;
    /// `None` where a seed had not reached the budget.
    pub at_budget: Vec<Option<MeanCi>>,
}

impl VariantSummary {
    /// Each seed's best normalised performance, in seed order.
    pub fn best_norm_per_seed(&self) -> Vec<f64> {
        self.per_seed(FindingsBasis::Training)
    }

    /// Each seed's number on `basis`, in seed order (NaN where a seed has none).
    pub fn per_seed(&self, basis: FindingsBasis) -> Vec<f64> {
        let of = |s: &SeedSummary| match basis {
            FindingsBasis::Heldout => s.heldout_best,
            FindingsBasis::HeldoutMean => s.heldout_mean,
            FindingsBasis::Training => s.best_norm,
        };
        self.seeds.iter().map(of).collect()
    }

    /// The mean and 95% interval over seeds on `basis`.
    pub fn ci(&self, basis: FindingsBasis) -> MeanCi {
        match basis {
            FindingsBasis::Heldout => self.heldout_best,
            FindingsBasis::HeldoutMean => self.heldout_mean,
            FindingsBasis::Training => self.best_norm,
        }
    }
}

/// A budget of the budget-matched table.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Budget {
    /// Real env steps, random-data rollouts included.
    pub steps: u64,
    /// Whether it is the full budget (the smallest final `env_steps` of the run).
    pub full: bool,
}

/// Everything the report shows, computed once.
#[derive(Clone, Debug, PartialEq)]
pub struct Analysis {
    /// Curves per variant, in the study's order.
    pub curves: Vec<VariantCurves>,
    /// Summary rows per variant, in the study's order.
    pub summaries: Vec<VariantSummary>,
    /// Notes found while analysing.
    pub notes: Vec<String>,
    /// The convergence threshold used ([`ReportConfig::threshold_fraction`]).
    pub threshold_fraction: f64,
    /// The equivalence margin of "no notable difference" ([`ReportConfig::equivalence_margin`]).
    pub equivalence_margin: f64,
    /// What the findings are judged on ([`ReportConfig::findings_on`]).
    pub findings_on: FindingsBasis,
    /// The budgets of the budget-matched table: [`ReportConfig::budget_steps`], then the full
    /// budget (absent for a run without generations).
    pub budgets: Vec<Budget>,
    /// C's pick-and-place motions per episode, when it chose pick and place points
    /// ([`runformat::rundir::RunMeta::pick_place_motions`]).
    pub pick_place_motions: Option<usize>,
}

impl Analysis {
    /// The summary row of a variant, if the run has it.
    pub fn summary(&self, id: &str) -> Option<&VariantSummary> {
        self.summaries.iter().find(|s| s.info.id == id)
    }
}

/// Computes curves and summaries for every variant of the run.
pub fn analyse(run: &RunData, cfg: &ReportConfig) -> Analysis {
    let mut notes = Vec::new();
    let curves: Vec<VariantCurves> = run
        .variants
        .iter()
        .map(|v| variant_curves(v, &mut notes))
        .collect();
    let mut budgets: Vec<Budget> = cfg
        .budget_steps
        .iter()
        .map(|&steps| Budget { steps, full: false })
        .collect();
    budgets.extend(full_budget(&curves).map(|steps| Budget { steps, full: true }));
    let mut unevaluated = Vec::new();
    let mut summaries = Vec::new();
    for (variant, vc) in run.variants.iter().zip(&curves) {
        let mut seeds = Vec::new();
        for (c, s) in vc.seeds.iter().zip(&variant.seeds) {
            let params = s.records.last().map_or(0, |r| r.param_count);
            let Some(mut summary) = seed_summary(c, params, cfg) else {
                continue;
            };
            match last_eval(&s.evals, EvalController::Best) {
                Some(e) => {
                    summary.heldout_best = e.heldout_normalized_performance;
                    summary.train_start_best = e.train_start_normalized_performance;
                }
                None => unevaluated.push(s.dir.display().to_string()),
            }
            if let Some(e) = last_eval(&s.evals, EvalController::Mean) {
                summary.heldout_mean = e.heldout_normalized_performance;
            }
            seeds.push(summary);
        }
        let col = |f: fn(&SeedSummary) -> f64| {
            let xs: Vec<f64> = seeds.iter().map(f).collect();
            mean_ci95(&xs).unwrap_or(MeanCi {
                mean: f64::NAN,
                low: f64::NAN,
                high: f64::NAN,
                n: 0,
            })
        };
        let best_seed = seeds
            .iter()
            .fold(None::<&SeedSummary>, |best, s| match best {
                Some(b) if b.best_norm >= s.best_norm || s.best_norm.is_nan() => Some(b),
                _ => Some(s),
            })
            .map_or(0, |s| s.seed);
        let at_budget = budgets
            .iter()
            .map(|b| {
                let values: Option<Vec<f64>> = vc
                    .seeds
                    .iter()
                    .map(|c| best_at_budget(c, b.steps))
                    .collect();
                values.and_then(|v| mean_ci95(&v))
            })
            .collect();
        summaries.push(VariantSummary {
            info: variant.info,
            best_return: col(|s| s.best_return),
            best_norm: col(|s| s.best_norm),
            steps_to_threshold: col(|s| s.steps_to_threshold as f64),
            wall_to_threshold_s: col(|s| s.wall_to_threshold_s),
            param_count: (
                seeds.iter().map(|s| s.param_count).min().unwrap_or(0),
                seeds.iter().map(|s| s.param_count).max().unwrap_or(0),
            ),
            best_seed,
            heldout_best: col(|s| s.heldout_best),
            heldout_mean: col(|s| s.heldout_mean),
            train_start_best: col(|s| s.train_start_best),
            at_budget,
            seeds,
        });
    }
    let seed_count: usize = run.variants.iter().map(|v| v.seeds.len()).sum();
    if !unevaluated.is_empty() {
        notes.push(if unevaluated.len() == seed_count {
            "no seed has an eval.jsonl with an evaluation of its best controller (the run predates \
             held-out evaluation, or stopped before its first iteration ended): the held-out columns show —"
                .to_string()
        } else {
            format!(
                "{} has no eval.jsonl evaluation of its best controller; the held-out statistics leave it out",
                unevaluated.join(", ")
            )
        });
    }
    Analysis {
        curves,
        summaries,
        notes,
        threshold_fraction: cfg.threshold_fraction,
        equivalence_margin: cfg.equivalence_margin,
        findings_on: cfg.findings_on,
        budgets,
        pick_place_motions: run.meta.pick_place_motions(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn running_max_never_decreases() {
        let xs = [1.0, 0.5, 2.0, 1.5, 3.0];
        assert_eq!(running_max(xs.into_iter()), vec![1.0, 1.0, 2.0, 2.0, 3.0]);
        assert!(decreases(xs.into_iter()));
        assert!(!decreases([1.0, 1.0, 2.0].into_iter()));
    }

    #[test]
    fn threshold_first_crossing() {
        let c = SeedCurves {
            seed: 3,
            env_steps: vec![100, 200, 300, 400],
            wall_s: vec![1.0, 2.0, 3.0, 4.0],
            best_so_far_return: vec![-5.0, -4.0, -3.0, -3.0],
            best_so_far_norm: vec![0.1, 0.5, 0.95, 1.0],
            mean_return: vec![0.0; 4],
            mean_return_ci: vec![(0.0, 0.0); 4],
        };
        let s = seed_summary(&c, 42, &ReportConfig::default()).unwrap();
        assert_eq!(s.steps_to_threshold, 300);
        assert_eq!(s.wall_to_threshold_s, 3.0);
        assert_eq!(s.best_norm, 1.0);
        assert_eq!(s.best_return, -3.0);
        assert_eq!(threshold_for(-0.2, 0.9), -0.2);
    }

    fn curves(seed: u64, env_steps: Vec<u64>, norm: Vec<f64>) -> SeedCurves {
        let n = env_steps.len();
        SeedCurves {
            seed,
            env_steps,
            wall_s: vec![0.0; n],
            best_so_far_return: vec![0.0; n],
            best_so_far_norm: norm,
            mean_return: vec![0.0; n],
            mean_return_ci: vec![(0.0, 0.0); n],
        }
    }

    #[test]
    fn curves_per_env_step_align_seeds_of_different_populations() {
        // Seed 0 runs 100 steps a generation; seed 1 200 after a restart that doubled λ.
        let a = curves(0, vec![100, 200, 300, 400], vec![0.1, 0.2, 0.3, 0.4]);
        let b = curves(1, vec![100, 300, 700], vec![0.5, 0.6, 0.7]);
        let by_steps = aggregate_by_steps(&[a.clone(), b.clone()], |s| &s.best_so_far_norm);
        let xs: Vec<f64> = by_steps.iter().map(|p| p.env_steps).collect();
        // Up to 400, where seed 0 ends; at 200 seed 1 is still at its generation of 100 steps.
        assert_eq!(xs, [100.0, 200.0, 300.0, 400.0]);
        let means: Vec<f64> = by_steps.iter().map(|p| p.value.mean).collect();
        let want = [0.3, 0.35, 0.45, 0.5];
        for (got, want) in means.iter().zip(want) {
            assert!((got - want).abs() < 1e-12, "{means:?}");
        }
        assert_eq!(by_steps[3].generation, 3);
        assert!(
            by_steps.iter().all(|p| p.value.n == 2),
            "every point has both seeds"
        );
        // Per generation, the mean env steps of generation 2 (300 and 700) is 500, and of
        // generation 3 (seed 0 alone) 400: that curve's x runs backwards, which is why the
        // env-step figures use the curve above.
        let by_gen = aggregate(&[a, b], |s| &s.best_so_far_norm);
        assert_eq!(by_gen[2].env_steps, 500.0);
        assert_eq!(by_gen[3].env_steps, 400.0);
    }
}
