//! The report of a sweep (`clothwm experiment --sweep KEY=V1,V2,...`): every value's run read
//! back, and for each variant the values compared at equal real env steps — a figure (one
//! line per value) and a table of best-so-far normalised performance at fixed budgets of
//! real env steps, with the held-out performance at the end. Written into `SWEEP/report/`
//! beside each value's own report in `SWEEP/KEY=VALUE/report/`.

use std::path::Path;

use runformat::rundir::{RUN_JSON, RunData, SweepMeta, load_run, report_dir};
use runformat::stats::{MeanCi, mean_ci95};
use runformat::variants::VARIANTS;
use serde_json::{Map, Value, json};

use crate::analysis::{Analysis, VariantCurves, VariantSummary, analyse, best_at_budget};
use crate::document::{CSS, Row, data_uri, fmt_ci, html_table, md_table};
use crate::figures::sweep::{SweepFigure, SweepLine};
use crate::figures::{format_steps, render};
use crate::summary_json::{variants_from_analysis, wall_s};
use crate::{FigureFiles, ReportConfig, ReportError};

/// What [`write_sweep_report`] wrote.
#[derive(Clone, Debug, PartialEq)]
pub struct SweepOutputs {
    /// `SWEEP/report/`.
    pub dir: std::path::PathBuf,
    /// `SWEEP/report/report.md`.
    pub report_md: std::path::PathBuf,
    /// `SWEEP/report/index.html`.
    pub index_html: std::path::PathBuf,
    /// `SWEEP/report/summary.json`.
    pub summary_json: std::path::PathBuf,
    /// One figure per variant.
    pub figures: Vec<FigureFiles>,
    /// Values or seeds skipped, and what the readers noticed.
    pub notes: Vec<String>,
    /// The comparison, per variant.
    pub variants: Vec<SweepVariant>,
}

/// One value of one variant at equal real env steps.
#[derive(Clone, Debug, PartialEq)]
pub struct ValueRow {
    /// The value, as given.
    pub value: String,
    /// Best-so-far normalised performance at each budget of [`SweepVariant::budgets`]
    /// (mean and 95 % interval across seeds; `None` when no seed reached the budget).
    pub at_budget: Vec<Option<MeanCi>>,
    /// Each seed's best-so-far at the last budget.
    pub per_seed_at_full: Vec<f64>,
    /// Held-out normalised performance of the best controller at the end, across seeds.
    pub heldout: Option<MeanCi>,
    /// The same for the CMA-ES mean (what `report.findings_on = "heldout_mean"` judges).
    pub heldout_mean: Option<MeanCi>,
}

/// One variant of the sweep.
#[derive(Clone, Debug, PartialEq)]
pub struct SweepVariant {
    /// Variant id.
    pub id: &'static str,
    /// Budgets of real env steps compared at: those of `[report] budget_steps` below the
    /// full budget, then the full budget (the fewest real env steps any value's seed ran).
    pub budgets: Vec<u64>,
    /// One row per value that ran the variant.
    pub rows: Vec<ValueRow>,
}

/// Compares the values of a sweep (each value's run with its analysis), variant by
/// variant, at `budgets` and at the full budget.
pub fn compare(values: &[(String, RunData, Analysis)], budgets: &[u64]) -> Vec<SweepVariant> {
    let mut out = Vec::new();
    for info in VARIANTS.iter() {
        let present: Vec<(&String, &VariantCurves, Option<&VariantSummary>)> = values
            .iter()
            .filter_map(|(v, _, a)| {
                let curves = a.curves.iter().find(|c| c.info.id == info.id)?;
                Some((v, curves, a.summary(info.id)))
            })
            .collect();
        let full = present
            .iter()
            .flat_map(|(_, c, _)| c.seeds.iter())
            .filter_map(|s| s.env_steps.last().copied())
            .min();
        let Some(full) = full else { continue };
        let mut budgets: Vec<u64> = budgets.iter().copied().filter(|&b| b < full).collect();
        budgets.push(full);
        let rows = present
            .iter()
            .map(|(value, curves, summary)| {
                let at = |b: u64| {
                    let xs: Vec<f64> = curves
                        .seeds
                        .iter()
                        .filter_map(|s| best_at_budget(s, b))
                        .collect();
                    mean_ci95(&xs)
                };
                ValueRow {
                    value: value.to_string(),
                    at_budget: budgets.iter().map(|&b| at(b)).collect(),
                    per_seed_at_full: curves
                        .seeds
                        .iter()
                        .filter_map(|s| best_at_budget(s, full))
                        .collect(),
                    heldout: summary
                        .map(|s| s.heldout_best)
                        .filter(|c| c.n > 0 && c.mean.is_finite()),
                    heldout_mean: summary
                        .map(|s| s.heldout_mean)
                        .filter(|c| c.n > 0 && c.mean.is_finite()),
                }
            })
            .collect();
        out.push(SweepVariant {
            id: info.id,
            budgets,
            rows,
        });
    }
    out
}

/// Writes the sweep's report into `SWEEP/report/`.
pub fn write_sweep_report(dir: &Path, cfg: &ReportConfig) -> Result<SweepOutputs, ReportError> {
    cfg.validate().map_err(ReportError::Config)?;
    let meta = SweepMeta::load(dir)?.ok_or_else(|| {
        ReportError::Config(format!(
            "{} has no sweep.json: not a sweep directory (clothwm experiment --sweep writes one)",
            dir.display()
        ))
    })?;
    let mut notes = Vec::new();
    let mut values = Vec::new();
    for v in &meta.values {
        let run_dir = meta.run_dir(dir, v);
        if !run_dir.join(RUN_JSON).is_file() {
            notes.push(format!(
                "{}={v}: not run yet ({})",
                meta.key,
                run_dir.display()
            ));
            continue;
        }
        let run = load_run(&run_dir)?;
        let analysis = analyse(&run, cfg);
        let tag = |n: &String| format!("{}={v}: {n}", meta.key);
        notes.extend(run.notes.iter().chain(&analysis.notes).map(tag));
        values.push((v.clone(), run, analysis));
    }
    let variants = compare(&values, &cfg.budget_steps);
    let oracle = values
        .iter()
        .find_map(|(_, r, _)| r.oracle.as_ref().map(|o| o.normalized_performance));

    let out_dir = report_dir(dir);
    let mut figures = Vec::new();
    let mut embedded = Vec::new();
    for sv in &variants {
        let fig = SweepFigure {
            variant: sv.id,
            key: &meta.key,
            lines: values
                .iter()
                .filter_map(|(v, _, a)| {
                    let c = a.curves.iter().find(|c| c.info.id == sv.id)?;
                    Some(SweepLine {
                        label: format!("{}={v}", meta.key),
                        seeds: c.seeds.len(),
                        points: &c.best_so_far_norm_by_steps,
                    })
                })
                .collect(),
            oracle,
            font_px: cfg.font_px,
        };
        let rendered = render(&fig, cfg)?;
        let png = out_dir.join(format!("{}.png", rendered.name));
        let svg = out_dir.join(format!("{}.svg", rendered.name));
        runformat::rundir::write(&png, &rendered.png)?;
        runformat::rundir::write(&svg, rendered.svg.as_bytes())?;
        embedded.push((rendered.name.clone(), rendered.png));
        figures.push(FigureFiles {
            name: rendered.name,
            png,
            svg,
        });
    }
    let md = markdown(&meta, &variants, &notes);
    let html = html(&meta, &variants, &embedded, &notes);
    let report_md = out_dir.join("report.md");
    let index_html = out_dir.join("index.html");
    let summary_json = out_dir.join("summary.json");
    runformat::rundir::write(&report_md, md.as_bytes())?;
    runformat::rundir::write(&index_html, html.as_bytes())?;
    let summary = sweep_summary(&meta, &values);
    runformat::rundir::write(&summary_json, format!("{summary:#}\n").as_bytes())?;
    Ok(SweepOutputs {
        dir: out_dir,
        report_md,
        index_html,
        summary_json,
        figures,
        notes,
        variants,
    })
}

/// The sweep's `summary.json`: the schema of a run's (see [`crate::summary_json`]) with
/// `preset`, the union of the values' `seeds` and their summed `wall_s`; `variants` and
/// `findings` are empty at the top (each value's own `report/summary.json` has them), and
/// `sweep` holds `key`, `values` and `runs` keyed by value, each with its `variants` object.
pub fn sweep_summary(meta: &SweepMeta, values: &[(String, RunData, Analysis)]) -> Value {
    let mut seeds: Vec<u64> = values
        .iter()
        .flat_map(|(_, r, _)| r.meta.seeds.iter().copied())
        .collect();
    seeds.sort_unstable();
    seeds.dedup();
    let runs: Map<String, Value> = values
        .iter()
        .map(|(v, _, a)| (v.clone(), json!({ "variants": variants_from_analysis(a) })))
        .collect();
    json!({
        "preset": meta.preset,
        "seeds": seeds,
        "wall_s": values.iter().map(|(_, r, _)| wall_s(r)).sum::<f64>(),
        "variants": {},
        "findings": [],
        "sweep": { "key": meta.key, "values": meta.values, "runs": runs },
    })
}

fn cell(ci: &Option<MeanCi>) -> String {
    ci.as_ref()
        .map_or_else(|| "—".to_string(), |c| fmt_ci(c, 3))
}

/// The table of one variant: one row per value, one column per budget, then held-out.
fn table(key: &str, sv: &SweepVariant) -> (Vec<String>, Vec<Vec<String>>) {
    let n = sv.budgets.len();
    let mut header = vec![key.to_string()];
    for (i, b) in sv.budgets.iter().enumerate() {
        let which = if i + 1 == n { " (full)" } else { "" };
        header.push(format!("best at {} steps{which}", format_steps(*b as f64)));
    }
    header.push("per seed at full".into());
    header.push("held-out (best C, end)".into());
    header.push("held-out (CMA-ES mean, end)".into());
    let rows = sv
        .rows
        .iter()
        .map(|r| {
            let mut row = vec![r.value.clone()];
            row.extend(r.at_budget.iter().map(cell));
            row.push(
                r.per_seed_at_full
                    .iter()
                    .map(|x| format!("{x:.3}"))
                    .collect::<Vec<_>>()
                    .join(", "),
            );
            row.push(cell(&r.heldout));
            row.push(cell(&r.heldout_mean));
            row
        })
        .collect();
    (header, rows)
}

const INTRO: &str = "Each value of the swept key ran the same variants and seeds. Values are compared at equal real env steps: each seed's best-so-far normalised performance after at most that many steps (random-data rollouts included), mean ± 95 % t-interval across seeds; the full budget is the fewest steps any value's seed ran. Held-out: the best controller and the CMA-ES mean at the end on the unseen cloth variations.";

fn markdown(meta: &SweepMeta, variants: &[SweepVariant], notes: &[String]) -> String {
    let mut md = format!(
        "# Sweep of `{}` = {} ({})\n\n{INTRO}\n",
        meta.key,
        meta.values.join(", "),
        meta.preset
    );
    for sv in variants {
        md.push_str(&format!("\n## {}\n\n![](sweep_{}.png)\n\n", sv.id, sv.id));
        let (header, rows) = table(&meta.key, sv);
        md.push_str(&md_table(&header, &rows));
    }
    if !notes.is_empty() {
        md.push_str("\n## Notes\n\n");
        for n in notes {
            md.push_str(&format!("- {n}\n"));
        }
    }
    md
}

fn html(
    meta: &SweepMeta,
    variants: &[SweepVariant],
    figures: &[(String, Vec<u8>)],
    notes: &[String],
) -> String {
    use crate::montage::xml_escape as esc;
    let title = format!("Sweep of {} = {}", meta.key, meta.values.join(", "));
    let mut h = format!(
        "<!doctype html><html><head><meta charset=\"utf-8\"><title>{}</title><style>{}</style></head><body><main><h1>{}</h1><p class=\"rule\">{} — {}</p>\n",
        esc(&title),
        CSS,
        esc(&title),
        esc(&meta.preset),
        esc(INTRO)
    );
    for sv in variants {
        h.push_str(&format!("<h2>{}</h2>\n", esc(sv.id)));
        if let Some((_, png)) = figures
            .iter()
            .find(|(n, _)| *n == format!("sweep_{}", sv.id))
        {
            h.push_str(&format!(
                "<figure><img alt=\"sweep of {} for {}\" src=\"{}\"></figure>\n",
                esc(&meta.key),
                esc(sv.id),
                data_uri("image/png", png)
            ));
        }
        let (header, rows) = table(&meta.key, sv);
        let rows: Vec<Row> = rows.into_iter().map(|r| (None, r)).collect();
        h.push_str(&html_table(&header, &rows));
    }
    if !notes.is_empty() {
        h.push_str("<h2>Notes</h2><ul class=\"notes\">");
        for n in notes {
            h.push_str(&format!("<li>{}</li>", esc(n)));
        }
        h.push_str("</ul>");
    }
    h.push_str("</main></body></html>\n");
    h
}
