//! `RUN/report/summary.json`: the report's numbers for programs (sweeps, comparisons of
//! runs), written beside `report.md`.
//!
//! Schema:
//! ```text
//! {
//!   "preset":   string,             run.json's preset
//!   "seeds":    [int, ...],         run.json's seeds
//!   "wall_s":   number,             finished_unix_s − started_unix_s when the run finished;
//!                                   else the sum over every seed of every variant of its
//!                                   last metrics record's wall_s
//!   "variants": { VARIANT_ID: {
//!       "best_normalized_performance":    STAT,   training best so far, per seed its final
//!       "heldout_normalized_performance": STAT    best controller at its last evaluation
//!   }, ... },
//!   "findings": [ { "id": 1 | 2 | 3,
//!                   "verdict": "supported" | "not supported" | "inconclusive" | "not tested",
//!                   "judged_on": "heldout" | "heldout_mean" | "training",
//!                   "seeds": { VARIANT_ID: int, ... },   seeds with a value on judged_on
//!                   "beside": { "on": string, "verdict": string } | null },
//!                                                    the verdict the other measure would give
//!                 ... ],
//!   "cem_oracle": { "normalized_performance": number, "return": number,
//!                   "sim_steps_per_step": number }   only in runs with a dream or planning
//!                                                     variant (`cem_oracle.json`)
//! }
//! STAT = { "mean": number | null, "ci95": [low, high] | [null, null], "per_seed": [number | null, ...] }
//! ```
//! `per_seed` lists the variant's seeds in increasing seed order (those with records), null
//! where a value is missing (no `eval.jsonl`, or NaN); `mean` and `ci95` are over the finite
//! values (95% t-interval); `ci95` is `[null, null]` with fewer than two. "not tested": none
//! of the finding's pairs has both variants in the run.
//!
//! [`variants_object`] builds the `variants` object from a [`RunData`] alone, so that a
//! sweep summary (`"sweep": {"key", "values", "runs": {VALUE: {"variants": …}}}`) can reuse it.

use serde_json::{Map, Value, json};

use super::analysis::{Analysis, VariantSummary, analyse};
use super::findings::Finding;
use crate::ReportConfig;
use runformat::rundir::RunData;
use runformat::stats::MeanCi;

/// A number, or null when it is not finite.
fn number(x: f64) -> Value {
    if x.is_finite() { json!(x) } else { Value::Null }
}

/// One STAT object from a variant's per-seed values and their summary.
fn stat(ci: &MeanCi, per_seed: &[f64]) -> Value {
    let has = ci.n > 0 && ci.mean.is_finite();
    let interval = if has && ci.has_interval() {
        json!([number(ci.low), number(ci.high)])
    } else {
        json!([null, null])
    };
    json!({
        "mean": if has { number(ci.mean) } else { Value::Null },
        "ci95": interval,
        "per_seed": per_seed.iter().map(|&x| number(x)).collect::<Vec<_>>(),
    })
}

fn variant_entry(s: &VariantSummary) -> Value {
    let heldout: Vec<f64> = s.seeds.iter().map(|x| x.heldout_best).collect();
    json!({
        "best_normalized_performance": stat(&s.best_norm, &s.best_norm_per_seed()),
        "heldout_normalized_performance": stat(&s.heldout_best, &heldout),
    })
}

/// The `variants` object of an analysis.
pub fn variants_from_analysis(analysis: &Analysis) -> Value {
    let map: Map<String, Value> = analysis
        .summaries
        .iter()
        .map(|s| (s.info.id.to_string(), variant_entry(s)))
        .collect();
    Value::Object(map)
}

/// The `variants` object of a run (analysed with `cfg`).
pub fn variants_object(run: &RunData, cfg: &ReportConfig) -> Value {
    variants_from_analysis(&analyse(run, cfg))
}

/// The run's wall time, seconds: finish − start from `run.json` when it finished, else the
/// sum of every seed's last recorded `wall_s`.
pub fn wall_s(run: &RunData) -> f64 {
    match run.meta.finished_unix_s {
        Some(f) => f - run.meta.started_unix_s,
        None => run
            .variants
            .iter()
            .flat_map(|v| &v.seeds)
            .filter_map(|s| s.records.last().map(|r| r.wall_s))
            .filter(|w| w.is_finite())
            .sum(),
    }
}

/// One finding's entry in `findings`.
fn finding_object(id: usize, f: &Finding) -> Value {
    let mut seeds = Map::new();
    for c in &f.comparisons {
        for (v, ci) in [(c.a, c.a_ci), (c.b, c.b_ci)] {
            if let Some(ci) = ci {
                seeds.insert(v.to_string(), json!(ci.n));
            }
        }
    }
    let beside = f.beside.first().map(|c| {
        json!({
            "on": c.basis.json_label(),
            "verdict": f.beside_verdict().json_label(),
        })
    });
    json!({
        "id": id,
        "verdict": f.verdict.json_label(),
        "judged_on": f.basis.json_label(),
        "seeds": seeds,
        "beside": beside,
    })
}

/// The whole `summary.json` document.
pub fn summary_json(run: &RunData, analysis: &Analysis, findings: &[Finding]) -> Value {
    let mut doc = json!({
        "preset": run.meta.preset,
        "seeds": run.meta.seeds,
        "wall_s": number(wall_s(run)),
        "variants": variants_from_analysis(analysis),
        "findings": findings
            .iter()
            .enumerate()
            .map(|(i, f)| finding_object(i + 1, f))
            .collect::<Vec<_>>(),
    });
    if let Some(o) = &run.cem_oracle {
        doc["cem_oracle"] = json!({
            "normalized_performance": number(o.normalized_performance),
            "return": number(o.return_),
            "sim_steps_per_step": number(o.sim_steps_per_step),
        });
    }
    doc
}
