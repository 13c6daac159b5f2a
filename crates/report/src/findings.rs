//! The study's three findings, each judged against this run.
//!
//! Every comparison uses the same metric, [`ReportConfig::findings_on`](crate::ReportConfig):
//! by default each seed's held-out normalised performance (its best controller on cloth
//! variations training never saw, at its last evaluation), with the training best-so-far
//! shown beside it; a finding whose variants have no held-out evaluation is judged on
//! training, and says so. For a pair (A, B) the report computes the difference of the means over seeds,
//! d = mean(A) − mean(B), with its 95% Welch interval [low, high] (Welch–Satterthwaite degrees
//! of freedom, [`runformat::stats::welch_diff_ci95`]). The rules (also printed in the report):
//!
//! - "A beats B" (findings 1 and 2), per pair: **supported** when low > 0; **not supported**
//!   when high < 0; **inconclusive** otherwise (the interval contains 0).
//! - "no notable difference" (finding 3), per pair, with the equivalence margin
//!   δ = [`ReportConfig::equivalence_margin`](crate::ReportConfig) (default 0.1 normalised
//!   performance): **supported** when −δ ≤ low and high ≤ δ (the interval lies inside
//!   [−δ, δ]); **not supported** when low > δ or high < −δ (it lies entirely outside);
//!   **inconclusive** otherwise.
//! - A pair where either variant has fewer than two seeds (with a finite value) has no
//!   interval and is **inconclusive**.
//! - A finding combines its tested pairs: not supported if any pair is not supported,
//!   supported if every pair is supported, inconclusive otherwise; **not tested in this run**
//!   when none of its pairs has both variants in the run.
//!
//! For an inconclusive pair the report says how many seeds per variant a decisive answer
//! would need if the observed difference and spreads held: the smallest n (up to
//! [`MAX_SEEDS`]) with t_{0.975, ν_n} · s_p · √(2/n) < g ([`runformat::stats::seeds_needed`]).
//! Here s_p = √((s_A² + s_B²)/2) is the pooled standard deviation of the two variants' seeds
//! for equal seed counts, ν_n = (n − 1)(s_A² + s_B²)² / (s_A⁴ + s_B⁴) the Welch–Satterthwaite
//! degrees of freedom of n seeds each (2n − 2 for equal spreads), so n equal to the observed
//! seed count gives back the observed interval; a variant with a single seed is given the
//! other's spread. The gap g is |d| for "A beats B" (then the interval excludes 0) and
//! |δ − |d|| for "no notable difference" (then it lies wholly inside or wholly outside
//! [−δ, δ]). When g = 0 (d = 0, or |d| = δ) no number of seeds decides; with a single seed
//! on each side there is no spread to go by and the number is unknown.

use super::analysis::{Analysis, VariantSummary};
use super::figures::format_steps;
use runformat::FindingsBasis;
use runformat::stats::{DiffCi, MeanCi, sample_std, seeds_needed, welch_diff_ci95};
use runformat::variants::order as variant_order;

/// The most seeds per variant the report will suggest; beyond it, "more than".
pub const MAX_SEEDS: usize = 1000;

/// How a run bears on a finding.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Verdict {
    /// The run's numbers back the finding by the stated rule.
    Supported,
    /// The run's numbers go against it.
    NotSupported,
    /// The run cannot decide (the interval of the difference straddles the boundary, or too
    /// few seeds).
    Inconclusive,
    /// The variants the finding needs are absent from the run.
    NotTested,
}

impl Verdict {
    /// The words used in the report.
    pub fn label(self) -> &'static str {
        match self {
            Verdict::Supported => "supported",
            Verdict::NotSupported => "not supported",
            Verdict::Inconclusive => "inconclusive",
            Verdict::NotTested => "not tested in this run",
        }
    }

    /// The word used in `summary.json`: `supported`, `not supported`, `inconclusive` or
    /// `not tested`.
    pub fn json_label(self) -> &'static str {
        match self {
            Verdict::NotTested => "not tested",
            v => v.label(),
        }
    }
}

/// Which question a comparison asks.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Question {
    /// Is A better than B?
    ABeatsB,
    /// Are A and B about the same, within ± the margin?
    NoDifference {
        /// The equivalence margin δ, normalised performance.
        margin: f64,
    },
}

/// How many seeds per variant would decide an inconclusive pair, if the observed
/// difference and spread held.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SeedsNeeded {
    /// This many seeds per variant.
    Seeds(usize),
    /// More than [`MAX_SEEDS`].
    MoreThan(usize),
    /// None: the observed difference sits exactly on the boundary (d = 0, or |d| = δ).
    Never,
    /// The spread cannot be estimated (a single seed on each side).
    Unknown,
}

impl SeedsNeeded {
    /// The words used in the report.
    pub fn label(self) -> String {
        match self {
            SeedsNeeded::Seeds(n) => format!("{n} seeds per variant"),
            SeedsNeeded::MoreThan(n) => format!("more than {n} seeds per variant"),
            SeedsNeeded::Never => "no number of seeds".into(),
            SeedsNeeded::Unknown => "unknown (one seed each: no spread to go by)".into(),
        }
    }
}

/// One pair of variants compared on one per-seed number.
#[derive(Clone, Debug, PartialEq)]
pub struct Comparison {
    /// The number compared.
    pub basis: FindingsBasis,
    /// First variant id (the one claimed better, for [`Question::ABeatsB`]).
    pub a: &'static str,
    /// Second variant id.
    pub b: &'static str,
    /// A's best normalised performance over seeds; `None` if A is not in the run.
    pub a_ci: Option<MeanCi>,
    /// B's, likewise.
    pub b_ci: Option<MeanCi>,
    /// mean(A) − mean(B) with its 95% Welch interval; `None` when a variant is absent or has
    /// fewer than two seeds.
    pub diff: Option<DiffCi>,
    /// The pair's verdict.
    pub verdict: Verdict,
    /// For an inconclusive pair with both variants present: the seeds a decisive answer
    /// would need.
    pub seeds_needed: Option<SeedsNeeded>,
}

impl Finding {
    /// The verdict the pairs shown beside would give (not tested when there are none).
    pub fn beside_verdict(&self) -> Verdict {
        combine(&self.beside)
    }
}

impl Comparison {
    /// mean(A) − mean(B), also without an interval; `None` when a variant is absent.
    pub fn mean_difference(&self) -> Option<f64> {
        Some(self.a_ci?.mean - self.b_ci?.mean)
    }
}

/// A finding of the study and how this run bears on it.
#[derive(Clone, Debug, PartialEq)]
pub struct Finding {
    /// Short statement of the finding.
    pub title: &'static str,
    /// What the study reported.
    pub study: &'static str,
    /// The rule used to judge it here.
    pub rule: String,
    /// What the verdict rests on: the configured basis, or training when none of the
    /// finding's variants was evaluated on held-out cloths.
    pub basis: FindingsBasis,
    /// The pairs compared, on `basis`.
    pub comparisons: Vec<Comparison>,
    /// The same pairs on the other measure (training when the verdict rests on held-out
    /// cloths, held-out otherwise; empty without held-out numbers), shown beside the verdict
    /// and not part of it.
    pub beside: Vec<Comparison>,
    /// The combined verdict.
    pub verdict: Verdict,
    /// Further numbers shown with the finding but not part of the verdict (sample
    /// efficiency).
    pub context: Vec<String>,
}

const RULE_COMMON: &str = "Per pair, on each seed's number: d = mean(A) − mean(B) over seeds with its 95% Welch \
interval [low, high] (Welch–Satterthwaite degrees of freedom).";

const RULE_COMBINE: &str = "A variant with fewer than two seeds gives no interval: inconclusive. Combined: not \
supported if any pair is, supported if all pairs are, else inconclusive. For an inconclusive pair, the seeds per \
variant a decisive answer would need if the observed difference and spreads held: the smallest n with \
t(0.975, ν) · s_p · √(2/n) below the gap, where s_p = √((s_A² + s_B²)/2) is the pooled sd of the seeds and ν the \
Welch–Satterthwaite degrees of freedom of n seeds each (2n − 2 for equal spreads); the gap is";

fn rule_text(q: Question) -> String {
    match q {
        Question::ABeatsB => format!(
            "{RULE_COMMON} Supported when low > 0; not supported when high < 0; inconclusive otherwise (the interval \
             contains 0). {RULE_COMBINE} |d|."
        ),
        Question::NoDifference { margin } => format!(
            "{RULE_COMMON} With the equivalence margin δ = {margin}: supported when the interval lies inside [−δ, δ] \
             (−δ ≤ low and high ≤ δ); not supported when it lies entirely outside (low > δ or high < −δ); \
             inconclusive otherwise. {RULE_COMBINE} |δ − |d||."
        ),
    }
}

/// The verdict of one pair from the interval of its difference; inconclusive without one.
pub fn judge(question: Question, diff: Option<&DiffCi>) -> Verdict {
    let Some(d) = diff.filter(|d| d.low.is_finite() && d.high.is_finite()) else {
        return Verdict::Inconclusive;
    };
    match question {
        Question::ABeatsB => {
            if d.low > 0.0 {
                Verdict::Supported
            } else if d.high < 0.0 {
                Verdict::NotSupported
            } else {
                Verdict::Inconclusive
            }
        }
        Question::NoDifference { margin } => {
            if -margin <= d.low && d.high <= margin {
                Verdict::Supported
            } else if d.low > margin || d.high < -margin {
                Verdict::NotSupported
            } else {
                Verdict::Inconclusive
            }
        }
    }
}

/// The seeds per variant that would decide a pair whose seeds' values are `a` and `b`, if
/// their difference and spreads held (see the module documentation).
pub fn seeds_to_decide(question: Question, a: &[f64], b: &[f64]) -> SeedsNeeded {
    let finite =
        |xs: &[f64]| -> Vec<f64> { xs.iter().copied().filter(|x| x.is_finite()).collect() };
    let (a, b) = (finite(a), finite(b));
    let (Some(ma), Some(mb)) = (runformat::stats::mean(&a), runformat::stats::mean(&b)) else {
        return SeedsNeeded::Unknown;
    };
    let d = ma - mb;
    let gap = match question {
        Question::ABeatsB => d.abs(),
        Question::NoDifference { margin } => (margin - d.abs()).abs(),
    };
    if gap == 0.0 {
        return SeedsNeeded::Never;
    }
    let (sd_a, sd_b) = match (sample_std(&a), sample_std(&b)) {
        (Some(x), Some(y)) => (x, y),
        (Some(x), None) | (None, Some(x)) => (x, x),
        (None, None) => return SeedsNeeded::Unknown,
    };
    match seeds_needed(gap, sd_a, sd_b, MAX_SEEDS) {
        Some(n) => SeedsNeeded::Seeds(n),
        None => SeedsNeeded::MoreThan(MAX_SEEDS),
    }
}

fn compare(
    analysis: &Analysis,
    basis: FindingsBasis,
    q: Question,
    a: &'static str,
    b: &'static str,
) -> Comparison {
    let (sa, sb) = (analysis.summary(a), analysis.summary(b));
    let ci = |s: Option<&VariantSummary>| s.map(|s| s.ci(basis));
    let (a_ci, b_ci) = (ci(sa), ci(sb));
    let (verdict, diff, seeds_needed) = match (sa, sb) {
        (Some(x), Some(y)) => {
            let (xs, ys) = (x.per_seed(basis), y.per_seed(basis));
            let diff = welch_diff_ci95(&xs, &ys);
            let verdict = judge(q, diff.as_ref());
            let needed = (verdict == Verdict::Inconclusive).then(|| seeds_to_decide(q, &xs, &ys));
            (verdict, diff, needed)
        }
        _ => (Verdict::NotTested, None, None),
    };
    Comparison {
        basis,
        a,
        b,
        a_ci,
        b_ci,
        diff,
        verdict,
        seeds_needed,
    }
}

/// True when some variant of `pairs` has a held-out number on `basis` for some seed.
fn has_heldout(analysis: &Analysis, basis: FindingsBasis, pairs: &[(&str, &str)]) -> bool {
    pairs
        .iter()
        .flat_map(|&(a, b)| [a, b])
        .filter_map(|id| analysis.summary(id))
        .any(|s| s.per_seed(basis).iter().any(|x| x.is_finite()))
}

fn combine(comparisons: &[Comparison]) -> Verdict {
    let tested: Vec<Verdict> = comparisons
        .iter()
        .map(|c| c.verdict)
        .filter(|v| *v != Verdict::NotTested)
        .collect();
    if tested.is_empty() {
        Verdict::NotTested
    } else if tested.contains(&Verdict::NotSupported) {
        Verdict::NotSupported
    } else if tested.iter().all(|v| *v == Verdict::Supported) {
        Verdict::Supported
    } else {
        Verdict::Inconclusive
    }
}

fn finding(
    analysis: &Analysis,
    title: &'static str,
    study: &'static str,
    q: Question,
    pairs: &[(&'static str, &'static str)],
) -> Finding {
    let configured = analysis.findings_on;
    let heldout = match configured {
        FindingsBasis::Training => FindingsBasis::Heldout,
        other => other,
    };
    let evaluated = has_heldout(analysis, heldout, pairs);
    let basis = if evaluated {
        configured
    } else {
        FindingsBasis::Training
    };
    let other = match basis {
        FindingsBasis::Training => evaluated.then_some(heldout),
        _ => Some(FindingsBasis::Training),
    };
    let on = |basis: FindingsBasis| -> Vec<Comparison> {
        pairs
            .iter()
            .map(|&(a, b)| compare(analysis, basis, q, a, b))
            .collect()
    };
    let comparisons = on(basis);
    let beside = other.map(on).unwrap_or_default();
    let mut context = Vec::new();
    if basis != configured {
        context.push(format!(
            "Judged on {}: none of its variants was evaluated on held-out cloths (study.heldout_variations = 0, or \
             no iteration finished).",
            basis.label()
        ));
    }
    let mut ids: Vec<&str> = pairs.iter().flat_map(|&(a, b)| [a, b]).collect();
    ids.sort_by_key(|id| variant_order(id));
    ids.dedup();
    let steps: Vec<String> = ids
        .iter()
        .filter_map(|id| analysis.summary(id))
        .map(|s| {
            let c = &s.steps_to_threshold;
            if c.has_interval() {
                format!(
                    "{} {} ± {}",
                    s.info.id,
                    format_steps(c.mean),
                    format_steps(c.half_width())
                )
            } else {
                format!("{} {}", s.info.id, format_steps(c.mean))
            }
        })
        .collect();
    if !steps.is_empty() {
        context.push(format!(
            "Sample efficiency (not part of the verdict): real env steps until {:.0}% of the seed's own final best — {}.",
            analysis.threshold_fraction * 100.0,
            steps.join("; ")
        ));
    }
    Finding {
        title,
        study,
        context,
        rule: rule_text(q),
        verdict: combine(&comparisons),
        basis,
        comparisons,
        beside,
    }
}

/// The three findings of the study, judged on this run's analysis.
///
/// With one pick and place per episode (`study.pick_place.motions = 1`) C decides at the
/// first step, where M's hidden state is its initial state whether M is trained or not, so
/// each pair of finding 3 is one controller by construction: its pairs and the finding are
/// **not tested** (their numbers are still shown), and `--until-decided` runs no seeds for
/// them. C then has no weights on h, so finding 1 says that its first pair repeats its
/// second.
pub fn evaluate_findings(analysis: &Analysis) -> [Finding; 3] {
    let mut findings = study_findings(analysis);
    if analysis.pick_place_motions == Some(1) {
        let memory = &mut findings[2];
        memory.context.insert(
            0,
            "Not tested: C chose one pick and place per episode, at its first step, where M's hidden state is its \
             initial state whether M is trained or not, so each pair here is the same controller by construction \
             and says nothing about M (study.pick_place.motions = 2 gives M a role)."
                .into(),
        );
        for c in memory.comparisons.iter_mut().chain(&mut memory.beside) {
            c.verdict = Verdict::NotTested;
            c.seeds_needed = None;
        }
        memory.verdict = Verdict::NotTested;
        findings[0].context.insert(
            0,
            "With one pick and place C reads no h (it is M's initial state at C's only decision), so kp-wm and \
             rgb-wm act as kp-only and vae-only do by construction, seed for seed: the first pair repeats the \
             second with an M trained beside it."
                .into(),
        );
    }
    findings
}

fn study_findings(analysis: &Analysis) -> [Finding; 3] {
    [
        finding(
            analysis,
            "Keypoints beat pixels",
            "The keypoint models reached a better policy than the RGB models.",
            Question::ABeatsB,
            &[
                ("kp-wm", "rgb-wm"),
                ("kp-only", "vae-only"),
                ("kp-only", "cnn"),
            ],
        ),
        finding(
            analysis,
            "A learned or constructed reduced state beats raw pixels",
            "Sample efficiency and performance were both improved by a reduced representation (keypoints or the VAE \
             latent) over the CNN on raw pixels.",
            Question::ABeatsB,
            &[("vae-only", "cnn"), ("kp-only", "cnn")],
        ),
        finding(
            analysis,
            "The MDN-RNN made no notable difference",
            "With an untrained RNN both models reached about the same performance on similar timescales; the \
             presence or absence of the RNN gave no notable gains.",
            Question::NoDifference {
                margin: analysis.equivalence_margin,
            },
            &[
                ("kp-wm", "kp-rnn-untrained"),
                ("rgb-wm", "rgb-rnn-untrained"),
            ],
        ),
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    fn diff(low: f64, high: f64) -> DiffCi {
        DiffCi {
            diff: 0.5 * (low + high),
            low,
            high,
            df: 4.0,
            se: 0.1,
            n_a: 3,
            n_b: 3,
        }
    }

    #[test]
    fn beats_rule() {
        let q = Question::ABeatsB;
        assert_eq!(judge(q, Some(&diff(0.01, 0.3))), Verdict::Supported);
        assert_eq!(judge(q, Some(&diff(-0.3, -0.01))), Verdict::NotSupported);
        assert_eq!(judge(q, Some(&diff(-0.1, 0.3))), Verdict::Inconclusive);
        // Touching 0 is not excluding it.
        assert_eq!(judge(q, Some(&diff(0.0, 0.3))), Verdict::Inconclusive);
        // No interval (fewer than two seeds): inconclusive.
        assert_eq!(judge(q, None), Verdict::Inconclusive);
        assert_eq!(
            judge(q, Some(&diff(f64::NAN, f64::NAN))),
            Verdict::Inconclusive
        );
    }

    #[test]
    fn same_rule() {
        let q = Question::NoDifference { margin: 0.1 };
        assert_eq!(judge(q, Some(&diff(-0.05, 0.08))), Verdict::Supported);
        assert_eq!(judge(q, Some(&diff(-0.1, 0.1))), Verdict::Supported);
        assert_eq!(judge(q, Some(&diff(0.12, 0.3))), Verdict::NotSupported);
        assert_eq!(judge(q, Some(&diff(-0.4, -0.11))), Verdict::NotSupported);
        assert_eq!(judge(q, Some(&diff(0.05, 0.15))), Verdict::Inconclusive);
        assert_eq!(judge(q, Some(&diff(-0.3, 0.3))), Verdict::Inconclusive);
        assert_eq!(judge(q, None), Verdict::Inconclusive);
        // A wider margin turns the straddling interval into a supported one.
        let wide = Question::NoDifference { margin: 0.2 };
        assert_eq!(judge(wide, Some(&diff(0.05, 0.15))), Verdict::Supported);
    }

    #[test]
    fn seeds_to_decide_follows_its_definition() {
        // d = 0.1, both sds 0.1 (pooled 0.1, df 2n − 2): gap 0.1 for "beats"; by the t table n = 9
        // (t_16 · 0.1 · √(2/9) = 0.09993 < 0.1, t_14 · 0.1 · √(2/8) = 0.10724).
        let a = [0.6, 0.7, 0.8];
        let b = [0.5, 0.6, 0.7];
        assert_eq!(
            seeds_to_decide(Question::ABeatsB, &a, &b),
            SeedsNeeded::Seeds(9)
        );
        // Equivalence with δ = 0.2: gap δ − |d| = 0.1, the same n.
        assert_eq!(
            seeds_to_decide(Question::NoDifference { margin: 0.2 }, &a, &b),
            SeedsNeeded::Seeds(9)
        );
        // δ = 0.05 < |d| = 0.1: the gap is |d| − δ = 0.05, four times the seeds roughly.
        match seeds_to_decide(Question::NoDifference { margin: 0.05 }, &a, &b) {
            SeedsNeeded::Seeds(n) => assert!((30..=35).contains(&n), "n = {n}"),
            other => panic!("{other:?}"),
        }
        // Equal means: no number of seeds shows one ahead.
        assert_eq!(
            seeds_to_decide(Question::ABeatsB, &a, &a),
            SeedsNeeded::Never
        );
        // A single seed on one side takes the other's spread: d = 0.2, both sds 0.1, so
        // t_{2n−2} · 0.1 · √(2/n) < 0.2: n = 3 gives 2.776445 · 0.081650 = 0.2267, n = 4 gives
        // 2.446912 · 0.070711 = 0.1730. So 4.
        assert_eq!(
            seeds_to_decide(Question::ABeatsB, &a, &[0.5]),
            SeedsNeeded::Seeds(4)
        );
        // At the observed seed count the observed interval is inconclusive, so more are needed.
        let (x, y) = ([0.50, 0.70, 0.60], [0.55, 0.65, 0.30]);
        assert_eq!(
            judge(Question::ABeatsB, welch_diff_ci95(&x, &y).as_ref()),
            Verdict::Inconclusive
        );
        match seeds_to_decide(Question::ABeatsB, &x, &y) {
            SeedsNeeded::Seeds(n) => assert!(n > 3, "n = {n}"),
            other => panic!("{other:?}"),
        }
        // One seed each: no spread.
        assert_eq!(
            seeds_to_decide(Question::ABeatsB, &[0.7], &[0.5]),
            SeedsNeeded::Unknown
        );
        // A tiny difference in a large spread.
        assert_eq!(
            seeds_to_decide(Question::ABeatsB, &[0.0, 1.0], &[0.0, 0.999]),
            SeedsNeeded::MoreThan(MAX_SEEDS)
        );
    }

    #[test]
    fn combine_rule() {
        let c = |v| Comparison {
            basis: FindingsBasis::Heldout,
            a: "x",
            b: "y",
            a_ci: None,
            b_ci: None,
            diff: None,
            verdict: v,
            seeds_needed: None,
        };
        use Verdict::*;
        assert_eq!(combine(&[c(NotTested), c(NotTested)]), NotTested);
        assert_eq!(combine(&[c(Supported), c(NotTested)]), Supported);
        assert_eq!(combine(&[c(Supported), c(Inconclusive)]), Inconclusive);
        assert_eq!(combine(&[c(Supported), c(NotSupported)]), NotSupported);
    }
}
