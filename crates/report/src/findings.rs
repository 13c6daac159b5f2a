//! The study's three findings, each judged against this run.
//!
//! Every comparison uses the same metric: each seed's best normalised performance, summarised
//! as the mean over seeds with its 95% t-interval. The rules (also printed in the report):
//!
//! - "A beats B" (findings 1 and 2), per pair: **supported** when A's interval lies entirely
//!   above B's; **not supported** when A's mean is not above B's mean; **inconclusive**
//!   otherwise (A ahead but the intervals overlap, or a variant has a single seed so has no
//!   interval).
//! - "no notable difference" (finding 3), per pair: **supported** when each mean lies inside
//!   the other's interval; **not supported** when the intervals do not overlap;
//!   **inconclusive** otherwise (overlap, but a mean outside the other's interval, or no
//!   interval).
//! - A finding combines its tested pairs: not supported if any pair is not supported,
//!   supported if every pair is supported, inconclusive otherwise; **not tested in this run**
//!   when none of its pairs has both variants in the run.

use super::analysis::{Analysis, VariantSummary};
use super::figures::format_steps;
use study::stats::MeanCi;
use study::variants::order as variant_order;

/// How a run bears on a finding.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Verdict {
    /// The run's numbers back the finding by the stated rule.
    Supported,
    /// The run's numbers go against it.
    NotSupported,
    /// The run cannot decide (overlapping intervals, too few seeds).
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
}

/// Which question a comparison asks.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Question {
    /// Is A better than B?
    ABeatsB,
    /// Are A and B about the same?
    NoDifference,
}

/// One pair of variants compared on best normalised performance.
#[derive(Clone, Debug, PartialEq)]
pub struct Comparison {
    /// First variant id (the one claimed better, for [`Question::ABeatsB`]).
    pub a: &'static str,
    /// Second variant id.
    pub b: &'static str,
    /// A's best normalised performance over seeds; `None` if A is not in the run.
    pub a_ci: Option<MeanCi>,
    /// B's, likewise.
    pub b_ci: Option<MeanCi>,
    /// The pair's verdict.
    pub verdict: Verdict,
}

impl Comparison {
    /// (A − B) / |B| of the means, as a percentage; `None` when untested or B's mean is 0.
    pub fn relative_difference_pct(&self) -> Option<f64> {
        let (a, b) = (self.a_ci?, self.b_ci?);
        (b.mean != 0.0).then(|| 100.0 * (a.mean - b.mean) / b.mean.abs())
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
    pub rule: &'static str,
    /// The pairs compared.
    pub comparisons: Vec<Comparison>,
    /// The combined verdict.
    pub verdict: Verdict,
    /// Further numbers shown with the finding but not part of the verdict (relative
    /// differences, sample efficiency).
    pub context: Vec<String>,
}

const RULE_BEATS: &str = "Per pair, on each seed's best normalised performance (mean over seeds, 95% t-interval): \
supported when the first variant's interval lies entirely above the second's; not supported when its mean is not \
above the second's mean; inconclusive otherwise (intervals overlap, or a single seed gives no interval). Combined: \
not supported if any pair is, supported if all pairs are, else inconclusive.";

const RULE_SAME: &str = "Per pair, on each seed's best normalised performance (mean over seeds, 95% t-interval): \
supported when each mean lies inside the other's interval; not supported when the intervals do not overlap; \
inconclusive otherwise (or with a single seed, no interval). Combined: not supported if any pair is, supported if \
all pairs are, else inconclusive.";

fn judge(question: Question, a: MeanCi, b: MeanCi) -> Verdict {
    let intervals = a.has_interval() && b.has_interval();
    match question {
        Question::ABeatsB => {
            if a.mean.is_nan() || b.mean.is_nan() {
                Verdict::Inconclusive
            } else if a.mean <= b.mean {
                Verdict::NotSupported
            } else if intervals && a.low > b.high {
                Verdict::Supported
            } else {
                Verdict::Inconclusive
            }
        }
        Question::NoDifference => {
            if !intervals || a.mean.is_nan() || b.mean.is_nan() {
                Verdict::Inconclusive
            } else if a.low > b.high || b.low > a.high {
                Verdict::NotSupported
            } else if (b.low..=b.high).contains(&a.mean) && (a.low..=a.high).contains(&b.mean) {
                Verdict::Supported
            } else {
                Verdict::Inconclusive
            }
        }
    }
}

fn compare(analysis: &Analysis, q: Question, a: &'static str, b: &'static str) -> Comparison {
    let ci = |id| analysis.summary(id).map(|s: &VariantSummary| s.best_norm);
    let (a_ci, b_ci) = (ci(a), ci(b));
    let verdict = match (a_ci, b_ci) {
        (Some(x), Some(y)) => judge(q, x, y),
        _ => Verdict::NotTested,
    };
    Comparison {
        a,
        b,
        a_ci,
        b_ci,
        verdict,
    }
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
    let comparisons: Vec<Comparison> = pairs
        .iter()
        .map(|&(a, b)| compare(analysis, q, a, b))
        .collect();
    let mut context = Vec::new();
    if q == Question::ABeatsB {
        let diffs: Vec<String> = comparisons
            .iter()
            .filter_map(|c| {
                c.relative_difference_pct()
                    .map(|p| format!("{p:+.0}% ({} vs {})", c.a, c.b))
            })
            .collect();
        if !diffs.is_empty() {
            context.push(format!(
                "Relative difference of mean best normalised performance in this run: {}.",
                diffs.join(", ")
            ));
        }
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
        rule: match q {
            Question::ABeatsB => RULE_BEATS,
            Question::NoDifference => RULE_SAME,
        },
        verdict: combine(&comparisons),
        comparisons,
    }
}

/// The three findings of the study, judged on this run's analysis.
pub fn evaluate_findings(analysis: &Analysis) -> [Finding; 3] {
    [
        finding(
            analysis,
            "Keypoints beat pixels",
            "The keypoint models reached a better policy than the RGB models; keypoints increased the best model's \
             performance by about 50%.",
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
            Question::NoDifference,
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

    fn ci(mean: f64, half: f64, n: usize) -> MeanCi {
        MeanCi {
            mean,
            low: mean - half,
            high: mean + half,
            n,
        }
    }

    #[test]
    fn beats_rule() {
        let q = Question::ABeatsB;
        assert_eq!(
            judge(q, ci(0.8, 0.05, 3), ci(0.5, 0.05, 3)),
            Verdict::Supported
        );
        assert_eq!(
            judge(q, ci(0.6, 0.1, 3), ci(0.5, 0.1, 3)),
            Verdict::Inconclusive
        );
        assert_eq!(
            judge(q, ci(0.4, 0.01, 3), ci(0.5, 0.01, 3)),
            Verdict::NotSupported
        );
        // One seed: no interval, so at best inconclusive.
        assert_eq!(
            judge(q, ci(0.9, 0.0, 1), ci(0.1, 0.0, 1)),
            Verdict::Inconclusive
        );
    }

    #[test]
    fn same_rule() {
        let q = Question::NoDifference;
        assert_eq!(
            judge(q, ci(0.50, 0.1, 3), ci(0.55, 0.1, 3)),
            Verdict::Supported
        );
        assert_eq!(
            judge(q, ci(0.2, 0.05, 3), ci(0.6, 0.05, 3)),
            Verdict::NotSupported
        );
        assert_eq!(
            judge(q, ci(0.50, 0.06, 3), ci(0.60, 0.06, 3)),
            Verdict::Inconclusive
        );
    }

    #[test]
    fn combine_rule() {
        let c = |v| Comparison {
            a: "x",
            b: "y",
            a_ci: None,
            b_ci: None,
            verdict: v,
        };
        use Verdict::*;
        assert_eq!(combine(&[c(NotTested), c(NotTested)]), NotTested);
        assert_eq!(combine(&[c(Supported), c(NotTested)]), Supported);
        assert_eq!(combine(&[c(Supported), c(Inconclusive)]), Inconclusive);
        assert_eq!(combine(&[c(Supported), c(NotSupported)]), NotSupported);
    }
}
