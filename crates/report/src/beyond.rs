//! The report's section on M used as a model (the variants beyond the study): real env
//! steps to a normalised performance of 0.5 for every variant, the dream against reality,
//! M's open-loop prediction errors, and the CEM dynamics oracle. Each table is a header,
//! rows and a note, written into both documents.

use runformat::rundir::{RunData, SeedRun};
use runformat::stats::mean_ci95;
use runformat::variants::Procedure;

use super::document::{Row, fmt_ci};

/// The normalised performance whose first crossing counts as "reached".
pub const REACH: f64 = 0.5;

/// One table of the section.
pub struct Table {
    /// Its heading.
    pub title: String,
    /// Column names.
    pub header: Vec<String>,
    /// Rows, each with the variant's swatch.
    pub rows: Vec<Row>,
    /// What the numbers mean.
    pub note: String,
}

/// Real env steps at which a seed's best-so-far normalised performance first reached
/// [`REACH`], if it did.
fn steps_to_reach(seed: &SeedRun) -> Option<u64> {
    seed.records
        .iter()
        .find(|r| r.best_so_far_normalized_performance >= REACH)
        .map(|r| r.env_steps)
}

/// The section's tables: empty for a run with no variant beyond the study and no
/// measured M.
pub fn tables(run: &RunData) -> Vec<Table> {
    let beyond = run
        .variants
        .iter()
        .any(|v| matches!(v.info.procedure, Procedure::Dream | Procedure::Plan));
    let mut out = Vec::new();
    if beyond {
        out.push(reach_table(run));
    }
    if let Some(t) = dream_table(run) {
        out.push(t);
    }
    if let Some(t) = open_loop_table(run) {
        out.push(t);
    }
    out
}

fn per_seed<T>(seeds: &[SeedRun], f: impl Fn(&SeedRun) -> T) -> Vec<T> {
    seeds.iter().map(f).collect()
}

fn reach_table(run: &RunData) -> Table {
    let header = [
        "variant",
        "seeds reaching 0.5",
        "real env steps to 0.5, per seed",
        "best normalised, per seed",
        "held-out (best C), mean",
        "real env steps in all",
        "steps inside M",
    ]
    .map(String::from)
    .to_vec();
    let mut rows: Vec<Row> = run
        .variants
        .iter()
        .map(|v| {
            let reach = per_seed(&v.seeds, steps_to_reach);
            let last = |s: &SeedRun| s.records.last().cloned();
            let best: Vec<f64> = per_seed(&v.seeds, |s| {
                last(s).map_or(f64::NAN, |r| r.best_so_far_normalized_performance)
            });
            let heldout: Vec<f64> = v
                .seeds
                .iter()
                .filter_map(|s| {
                    s.evals
                        .iter()
                        .rev()
                        .find(|e| e.controller == runformat::rundir::EvalController::Best)
                })
                .map(|e| e.heldout_normalized_performance)
                .collect();
            let steps: Vec<f64> = per_seed(&v.seeds, |s| {
                last(s).map_or(f64::NAN, |r| r.env_steps as f64)
            });
            let model: Vec<f64> =
                per_seed(&v.seeds, |s| last(s).map_or(0.0, |r| r.model_steps as f64));
            let list = |xs: Vec<String>| xs.join(" ");
            let ci = |xs: &[f64], d| mean_ci95(xs).map_or("—".into(), |c| fmt_ci(&c, d));
            (
                Some(v.info.rgb),
                vec![
                    format!("{} ({})", v.info.id, v.info.label),
                    format!(
                        "{} of {}",
                        reach.iter().filter(|r| r.is_some()).count(),
                        reach.len()
                    ),
                    list(
                        reach
                            .iter()
                            .map(|r| r.map_or("—".into(), |n| n.to_string()))
                            .collect(),
                    ),
                    list(best.iter().map(|b| format!("{b:.3}")).collect()),
                    ci(&heldout, 3),
                    mean_ci95(&steps).map_or("—".into(), |c| format!("{:.0}", c.mean)),
                    if model.iter().all(|&m| m == 0.0) {
                        "—".into()
                    } else {
                        mean_ci95(&model).map_or("—".into(), |c| format!("{:.0}", c.mean))
                    },
                ],
            )
        })
        .collect();
    if let Some(o) = &run.cem_oracle {
        rows.push((
            Some((0, 0, 0)),
            vec![
                "CEM dynamics oracle (the planner on the simulator)".into(),
                if o.normalized_performance >= REACH {
                    "1 of 1"
                } else {
                    "0 of 1"
                }
                .into(),
                "—".into(),
                format!("{:.3}", o.normalized_performance),
                "—".into(),
                "—".into(),
                format!("{:.0} simulated per real step", o.sim_steps_per_step),
            ],
        ));
    }
    Table {
        title: "Real env steps to a normalised performance of 0.5".into(),
        header,
        rows,
        note: "Real env steps (random data included) at which each seed's best-so-far normalised \
               performance first reached 0.5, \"—\" where it never did; a dream variant's performance \
               is that of the real rollouts of its dream's best candidates. Steps inside M: the dream \
               episodes' steps, or every step of every sequence the planner scored. The CEM oracle \
               is the same planner scoring its sequences with the simulator itself (SoftGym's \
               dynamics oracle): the ceiling of planning with a perfect model."
            .into(),
    }
}

fn dream_table(run: &RunData) -> Option<Table> {
    let header = [
        "variant",
        "seed",
        "real rollouts",
        "dream return of the candidate run, mean",
        "its real return, mean",
        "last dream",
        "last real",
    ]
    .map(String::from)
    .to_vec();
    let mut rows = Vec::new();
    for v in run
        .variants
        .iter()
        .filter(|v| v.info.procedure == Procedure::Dream)
    {
        for s in &v.seeds {
            let pairs: Vec<(f64, f64)> = s
                .records
                .iter()
                .filter_map(|r| r.dream_return.map(|d| (d, r.best_return)))
                .collect();
            if pairs.is_empty() {
                continue;
            }
            let mean =
                |f: fn(&(f64, f64)) -> f64| pairs.iter().map(f).sum::<f64>() / pairs.len() as f64;
            let last = pairs[pairs.len() - 1];
            rows.push((
                Some(v.info.rgb),
                vec![
                    v.info.id.to_string(),
                    s.seed.to_string(),
                    pairs.len().to_string(),
                    format!("{:.2}", mean(|p| p.0)),
                    format!("{:.2}", mean(|p| p.1)),
                    format!("{:.2}", last.0),
                    format!("{:.2}", last.1),
                ],
            ));
        }
    }
    (!rows.is_empty()).then(|| Table {
        title: "The dream against reality".into(),
        header,
        rows,
        note:
            "For each real rollout of a dream's best candidate: the return M's dream gave it and \
               the return the real env gave it. A dream return far above the real one is a model \
               error C has learnt to exploit; far below, a dream more pessimistic than the world."
                .into(),
    })
}

fn open_loop_table(run: &RunData) -> Option<Table> {
    let header = [
        "variant",
        "iteration",
        "steps ahead",
        "squared error per dimension",
        "nothing moves",
        "reward error",
        "windows",
    ]
    .map(String::from)
    .to_vec();
    let mut rows = Vec::new();
    for v in &run.variants {
        let iterations: Vec<usize> = {
            let mut its: Vec<usize> = v
                .seeds
                .iter()
                .flat_map(|s| s.open_loop.iter().map(|(i, _)| *i))
                .collect();
            its.sort_unstable();
            its.dedup();
            match its.as_slice() {
                [] => continue,
                [only] => vec![*only],
                [first, .., last] => vec![*first, *last],
            }
        };
        for it in iterations {
            let records: Vec<_> = v
                .seeds
                .iter()
                .filter_map(|s| s.open_loop.iter().find(|(i, _)| *i == it).map(|(_, r)| r))
                .collect();
            let ks: Vec<usize> = records
                .first()
                .map(|r| r.errors.iter().map(|e| e.k).collect())
                .unwrap_or_default();
            for k in ks {
                let errs: Vec<_> = records
                    .iter()
                    .filter_map(|r| r.errors.iter().find(|e| e.k == k))
                    .collect();
                let n = errs.len() as f64;
                let mean = |xs: Vec<f64>| xs.iter().sum::<f64>() / n;
                rows.push((
                    Some(v.info.rgb),
                    vec![
                        v.info.id.to_string(),
                        it.to_string(),
                        k.to_string(),
                        format!("{:.4}", mean(errs.iter().map(|e| e.mse).collect())),
                        format!("{:.4}", mean(errs.iter().map(|e| e.copy_mse).collect())),
                        format!("{:.4}", mean(errs.iter().map(|e| e.reward_mae).collect())),
                        errs.iter().map(|e| e.windows).sum::<usize>().to_string(),
                    ],
                ));
            }
        }
    }
    (!rows.is_empty()).then(|| Table {
        title: "M's open-loop predictions on held-out episodes".into(),
        header,
        rows,
        note: "M reads a held-out real episode up to a start step, then predicts the given number \
               of steps from the real actions alone, feeding back the mean of its most likely \
               component; the error is against the real state (standardised keypoints or V's \
               latent), mean over dimensions, windows and seeds, beside the error of \"nothing \
               moves\" (the start state) and the mean absolute error of M's predicted reward. The \
               first and last iteration's M of each variant. A dream or a plan is only as good as \
               these predictions are that far ahead."
            .into(),
    })
}
