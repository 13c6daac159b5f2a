//! The report's two documents, `report.md` and a self-contained `index.html`, written from
//! the same [`Doc`]: run facts, findings, the summary table, figures, images and notes.

use std::path::Path;

use base64::Engine;

use super::analysis::{Analysis, VariantSummary};
use super::figures::{RenderedFigure, format_steps};
use super::findings::{Comparison, Finding, Verdict};
use super::montage::xml_escape;
use super::summary_figure::SUMMARY_FIGURE;
use crate::ReportConfig;
use runformat::durations::{duration_unit, fmt_duration};
use runformat::rundir::{RunData, SeedRun};
use runformat::stats::MeanCi;
use runformat::variants::Group;

/// Everything both documents are written from.
pub struct Doc<'a> {
    /// The run.
    pub run: &'a RunData,
    /// Its analysis.
    pub analysis: &'a Analysis,
    /// The three findings.
    pub findings: &'a [Finding],
    /// The rendered figures, in display order.
    pub figures: &'a [RenderedFigure],
    /// All notes (reader, analysis, rendering).
    pub notes: &'a [String],
    /// The report's settings.
    pub cfg: &'a ReportConfig,
}

/// `mean ± half` with `decimals`, or `mean (1 seed)` without an interval.
pub fn fmt_ci(ci: &MeanCi, decimals: usize) -> String {
    if ci.n == 0 || ci.mean.is_nan() {
        "—".into()
    } else if ci.has_interval() {
        format!(
            "{:.*} ± {:.*}",
            decimals,
            ci.mean,
            decimals,
            ci.half_width()
        )
    } else {
        format!("{:.*} (1 seed)", decimals, ci.mean)
    }
}

fn fmt_ci_with(ci: &MeanCi, f: impl Fn(f64) -> String) -> String {
    if ci.n == 0 || ci.mean.is_nan() {
        "—".into()
    } else if ci.has_interval() {
        format!("{} ± {}", f(ci.mean), f(ci.half_width()))
    } else {
        format!("{} (1 seed)", f(ci.mean))
    }
}

/// A duration mean ± half-width, both in the mean's unit (`4.4 ± 8.7 min`).
fn fmt_duration_ci(ci: &MeanCi) -> String {
    if ci.n == 0 || ci.mean.is_nan() {
        return "—".into();
    }
    let (div, unit, dec) = duration_unit(ci.mean);
    if ci.has_interval() {
        format!(
            "{:.*} ± {:.*} {unit}",
            dec,
            ci.mean / div,
            dec,
            ci.half_width() / div
        )
    } else {
        format!("{:.*} {unit} (1 seed)", dec, ci.mean / div)
    }
}

fn fmt_interval(ci: &MeanCi) -> String {
    if ci.has_interval() {
        format!("{:.3} [{:.3}, {:.3}]", ci.mean, ci.low, ci.high)
    } else {
        format!("{:.3} (1 seed, no interval)", ci.mean)
    }
}

fn fmt_params(s: &VariantSummary) -> String {
    if s.param_count.0 == s.param_count.1 {
        s.param_count.0.to_string()
    } else {
        format!("{}–{}", s.param_count.0, s.param_count.1)
    }
}

/// A table row: an optional colour swatch for the first cell, then the cells.
/// A table row: the colour swatch of its first cell, if any, and its cells.
pub(crate) type Row = (Option<(u8, u8, u8)>, Vec<String>);

/// The columns of the summary table, one row per variant.
fn summary_rows(doc: &Doc) -> (Vec<String>, Vec<Row>) {
    let pct = (doc.cfg.threshold_fraction * 100.0).round();
    let header = vec![
        "variant".into(),
        "seeds".into(),
        "generations".into(),
        "best return".into(),
        "best normalised performance (training)".into(),
        "held-out: best controller".into(),
        "held-out: CMA-ES mean".into(),
        "training start state: best controller".into(),
        format!("real env steps to {pct}% of final best"),
        format!("wall time to {pct}% of final best"),
        "controller parameters".into(),
    ];
    let rows = doc
        .analysis
        .summaries
        .iter()
        .map(|s| {
            let gens_min = s.seeds.iter().map(|x| x.generations).min().unwrap_or(0);
            let gens_max = s.seeds.iter().map(|x| x.generations).max().unwrap_or(0);
            (
                Some(s.info.rgb),
                vec![
                    format!("{} ({})", s.info.id, s.info.label),
                    s.seeds.len().to_string(),
                    if gens_min == gens_max {
                        gens_min.to_string()
                    } else {
                        format!("{gens_min}–{gens_max}")
                    },
                    fmt_ci(&s.best_return, 2),
                    fmt_ci(&s.best_norm, 3),
                    fmt_ci(&s.heldout_best, 3),
                    fmt_ci(&s.heldout_mean, 3),
                    fmt_ci(&s.train_start_best, 3),
                    fmt_ci_with(&s.steps_to_threshold, format_steps),
                    fmt_duration_ci(&s.wall_to_threshold_s),
                    fmt_params(s),
                ],
            )
        })
        .collect();
    (header, rows)
}

fn oracle_row(doc: &Doc) -> Option<Vec<String>> {
    let o = doc.run.oracle.as_ref()?;
    Some(vec![
        "scripted oracle (ceiling)".into(),
        "—".into(),
        "—".into(),
        format!("{:.2}", o.return_),
        format!("{:.3}", o.normalized_performance),
        "—".into(),
        "—".into(),
        "—".into(),
        "—".into(),
        "—".into(),
        "—".into(),
    ])
}

fn fmt_diff(c: &Comparison) -> String {
    match (c.diff, c.mean_difference()) {
        (Some(d), _) => format!("{:+.3} [{:+.3}, {:+.3}]", d.diff, d.low, d.high),
        (None, Some(d)) => format!("{d:+.3} (no interval: fewer than 2 seeds)"),
        (None, None) => "—".into(),
    }
}

/// The finding's pairs on the measure its verdict rests on, then (marked "beside") on the
/// other one.
fn finding_rows(f: &Finding) -> Vec<Vec<String>> {
    let row = |c: &Comparison, beside: bool| {
        let with_seeds = |ci: Option<MeanCi>| {
            ci.filter(|x| x.n > 0).map_or("absent".into(), |x| {
                format!("{} · {} seeds", fmt_interval(&x), x.n)
            })
        };
        let verdict = if beside {
            format!("beside: {}", c.verdict.label())
        } else {
            c.verdict.label().into()
        };
        vec![
            c.basis.label().into(),
            format!("{} vs {}", c.a, c.b),
            with_seeds(c.a_ci),
            with_seeds(c.b_ci),
            fmt_diff(c),
            verdict,
            c.seeds_needed.map_or("—".into(), |n| n.label()),
        ]
    };
    let judged = f.comparisons.iter().map(|c| row(c, false));
    judged
        .chain(f.beside.iter().map(|c| row(c, true)))
        .collect()
}

const FINDING_HEADER: [&str; 7] = [
    "measured on",
    "pair (A vs B)",
    "A: mean [95% CI] · seeds",
    "B: mean [95% CI] · seeds",
    "A − B [95% Welch CI]",
    "verdict",
    "seeds for a decisive answer",
];

/// The budget-matched table: best-so-far normalised performance at equal real env steps.
fn budget_rows(doc: &Doc) -> (Vec<String>, Vec<Row>) {
    let mut header = vec!["variant".to_string()];
    for b in &doc.analysis.budgets {
        header.push(if b.full {
            format!("full budget ({} steps)", format_steps(b.steps as f64))
        } else {
            format!("{} steps", format_steps(b.steps as f64))
        });
    }
    let rows = doc
        .analysis
        .summaries
        .iter()
        .map(|s| {
            let mut cells = vec![format!("{} ({})", s.info.id, s.info.label)];
            cells.extend(
                s.at_budget
                    .iter()
                    .map(|c| c.as_ref().map_or("—".into(), |c| fmt_ci(c, 3))),
            );
            (Some(s.info.rgb), cells)
        })
        .collect();
    (header, rows)
}

/// What the budget-matched table shows, under it in both documents.
const BUDGET_NOTE: &str = "Each seed's best-so-far normalised performance at its last generation with at most that \
many real env steps (random-data rollouts included), then mean ± 95% CI over seeds. The full budget is the smallest \
final step count over every seed of every variant, so all of them reached it. — : a seed stopped short of the \
budget, or had spent it (on random-data rollouts) before its first generation.";

/// Why the summary shows held-out numbers next to training ones.
const HELDOUT_NOTE: &str = "Training columns are the best-so-far normalised performance found during training, on \
the training start state or, when the run trains on cloth variations, on those; held-out columns run the same controllers (at the last evaluation) on cloth variations \
never trained on, averaged over them. A controller found by luck on one start state shows a high training and a \
low held-out score; the CMA-ES mean is the search distribution's centre, less prone to such luck. — : no \
eval.jsonl (see the notes).";

fn run_facts(run: &RunData) -> Vec<(String, String)> {
    let m = &run.meta;
    let name = run.dir.file_name().map_or_else(
        || run.dir.display().to_string(),
        |n| n.to_string_lossy().into_owned(),
    );
    let duration = m
        .finished_unix_s
        .map_or("unfinished (no finish time in run.json)".into(), |f| {
            fmt_duration(f - m.started_unix_s)
        });
    vec![
        ("run".into(), name),
        ("preset".into(), m.preset.clone()),
        ("clothwm version".into(), m.clothwm_version.clone()),
        ("variants requested".into(), m.variants.join(", ")),
        (
            "seeds requested".into(),
            m.seeds
                .iter()
                .map(|s| s.to_string())
                .collect::<Vec<_>>()
                .join(", "),
        ),
        ("duration".into(), duration),
        (
            "C's action".into(),
            match m.pick_place_motions() {
                None => "each picker's move and pick flag, every env step (the study's)".into(),
                Some(n) => format!(
                    "a pick point and a place point per picker, {n} per episode (SoftGym's pick and place)"
                ),
            },
        ),
    ]
}

/// The conventions the numbers follow, stated in both documents.
fn conventions(cfg: &ReportConfig) -> Vec<String> {
    vec![
        "Generations are counted in metrics.jsonl line order across iterations (0, 1, 2, …).".into(),
        "Best so far is the running maximum of the recorded best-so-far fields; across seeds, each generation is \
         averaged over the seeds that reached it, and its env-step coordinate is those seeds' mean."
            .into(),
        "Intervals are two-sided 95% Student-t intervals of the mean over seeds (t quantile for n − 1 degrees of \
         freedom); with one seed there is no interval, and the learning-curve band of the generation mean is then the \
         interval over that generation's candidates, as logged."
            .into(),
        "A difference between two variants is mean(A) − mean(B) over seeds with its 95% Welch interval: the t \
         quantile for the Welch–Satterthwaite degrees of freedom (not whole numbers, so computed rather than looked \
         up), without assuming equal spreads. Differences are absolute, in normalised performance."
            .into(),
        format!(
            "Steps and time \"to {:.0}% of final best\": the first generation at which a seed's best-so-far \
             normalised performance reaches {} × its own final best (its final best itself when that is not \
             positive); then mean ± 95% CI over seeds.",
            cfg.threshold_fraction * 100.0,
            cfg.threshold_fraction
        ),
        "Real env steps include the random-data rollouts collected before training.".into(),
    ]
}

/// The best seed's run of a variant, for its images.
fn best_seed<'a>(doc: &'a Doc, id: &str) -> Option<&'a SeedRun> {
    let v = doc.run.variant(id)?;
    let best = doc.analysis.summary(id).map(|s| s.best_seed);
    v.seeds
        .iter()
        .find(|s| Some(s.seed) == best)
        .or(v.seeds.first())
}

/// (variant id, seed, path, caption) of each VAE and MDN-RNN image, best seed first.
fn model_images(doc: &Doc) -> Vec<(String, String, &'static str)> {
    let mut out = Vec::new();
    for v in &doc.run.variants {
        let Some(best) = best_seed(doc, v.info.id) else {
            continue;
        };
        // The best seed's image, else the first seed that has one.
        let pick = |f: fn(&SeedRun) -> Option<&std::path::PathBuf>| {
            f(best)
                .map(|p| (best.seed, p))
                .or_else(|| v.seeds.iter().find_map(|s| f(s).map(|p| (s.seed, p))))
        };
        if let Some((seed, p)) = pick(|s| s.vae_reconstructions.as_ref()) {
            out.push((
                p.display().to_string(),
                format!("VAE reconstructions, {} seed {seed}", v.info.id),
                "vae",
            ));
        }
        if let Some((seed, p)) = pick(|s| s.mdrnn_predictions.as_ref()) {
            out.push((
                p.display().to_string(),
                format!(
                    "MDN-RNN one-step predictions against ground truth, {} seed {seed}",
                    v.info.id
                ),
                "mdrnn",
            ));
        }
    }
    out
}

/// The path of a run file as seen from `RUN/report/`.
fn from_report_dir(run: &RunData, path: &Path) -> String {
    match path.strip_prefix(&run.dir) {
        Ok(rel) => format!("../{}", rel.display()),
        Err(_) => path.display().to_string(),
    }
}

/// A Markdown table; `|` in a cell is escaped.
pub(crate) fn md_table(header: &[String], rows: &[Vec<String>]) -> String {
    let esc = |s: &String| s.replace('|', "\\|");
    let mut out = format!(
        "| {} |\n",
        header.iter().map(esc).collect::<Vec<_>>().join(" | ")
    );
    out.push_str(&format!("|{}\n", "---|".repeat(header.len())));
    for r in rows {
        out.push_str(&format!(
            "| {} |\n",
            r.iter().map(esc).collect::<Vec<_>>().join(" | ")
        ));
    }
    out
}

fn figure_caption(name: &str) -> String {
    if let Some(id) = name.strip_prefix("learning_curve_") {
        return format!(
            "Learning curve of {id}: best-so-far return (thick, mean over seeds with 95% CI band; thin lines are \
             individual seeds) and the generation mean return ± 95% CI (grey)."
        );
    }
    if let Some(rest) = name.strip_prefix("sample_efficiency_") {
        let group = if rest.starts_with("kp") {
            "keypoint"
        } else {
            "RGB"
        };
        let axis = if rest.ends_with("env_steps") {
            "cumulative real env steps (random-data rollouts included)"
        } else {
            "CMA-ES generations"
        };
        return format!(
            "Sample efficiency of the {group} variants: best-so-far normalised performance (mean over seeds, 95% \
             CI band across seeds) against {axis}; dashed: the scripted oracle (and, grey, CEM \
             planning on the simulator when the run has a dream or planning variant)."
        );
    }
    if name == SUMMARY_FIGURE {
        return "Best normalised performance of each variant: dot and bar, the mean over seeds and its 95% CI; each \
                white dot one seed (training best so far). Triangles, where the run evaluated them: the same best \
                controllers on the held-out cloth variations. Dashed: the scripted oracle."
            .into();
    }
    "Final cloth state of each variant's best controller (its best seed), beside the scripted oracle's. The number \
     is that seed's best normalised performance."
        .into()
}

/// Writes `report.md`.
pub fn markdown(doc: &Doc) -> String {
    let mut md = String::from("# clothwm study report\n\n");
    for (k, v) in run_facts(doc.run) {
        md.push_str(&format!("- **{k}:** {v}\n"));
    }
    md.push_str("\n## Findings of the study, judged on this run\n\n");
    for (i, f) in doc.findings.iter().enumerate() {
        md.push_str(&format!(
            "### {}. {} — **{}** on {}\n\n*Study:* {}\n\n",
            i + 1,
            f.title,
            f.verdict.label(),
            f.basis.label(),
            f.study
        ));
        if f.verdict != Verdict::NotTested
            || f.comparisons
                .iter()
                .any(|c| c.a_ci.is_some() || c.b_ci.is_some())
        {
            let header: Vec<String> = FINDING_HEADER.iter().map(|s| s.to_string()).collect();
            md.push_str(&md_table(&header, &finding_rows(f)));
            md.push('\n');
        }
        for c in &f.context {
            md.push_str(&format!("{c}\n\n"));
        }
        md.push_str(&format!("*Rule:* {}\n\n", f.rule));
    }
    md.push_str("## Summary (mean ± 95% CI over seeds)\n\n");
    let (header, rows) = summary_rows(doc);
    let mut rows: Vec<Vec<String>> = rows.into_iter().map(|(_, r)| r).collect();
    rows.extend(oracle_row(doc));
    md.push_str(&md_table(&header, &rows));
    md.push_str(&format!("\n{HELDOUT_NOTE}\n"));
    md.push_str("\n## Budget-matched: best normalised performance at equal real env steps\n\n");
    let (header, rows) = budget_rows(doc);
    let rows: Vec<Vec<String>> = rows.into_iter().map(|(_, r)| r).collect();
    md.push_str(&md_table(&header, &rows));
    md.push_str(&format!("\n{BUDGET_NOTE}\n"));
    md.push_str("\n## Figures\n\n");
    for f in doc.figures {
        md.push_str(&format!(
            "![{name}]({name}.png)\n\n*{cap}* ([SVG]({name}.svg))\n\n",
            name = f.name,
            cap = figure_caption(&f.name)
        ));
    }
    md.push_str("## Rollouts of the best controllers\n\n");
    for v in &doc.run.variants {
        if let Some(gif) =
            best_seed(doc, v.info.id).and_then(|s| s.best_gif.as_ref().map(|g| (s.seed, g)))
        {
            md.push_str(&format!(
                "- {} (seed {}): ![{} rollout]({})\n",
                v.info.id,
                gif.0,
                v.info.id,
                from_report_dir(doc.run, gif.1)
            ));
        }
    }
    if let Some(g) = doc.run.oracle.as_ref().and_then(|o| o.gif.as_ref()) {
        md.push_str(&format!(
            "- scripted oracle: ![oracle rollout]({})\n",
            from_report_dir(doc.run, g)
        ));
    }
    let beyond = super::beyond::tables(doc.run);
    if !beyond.is_empty() {
        md.push_str("\n## Beyond the study: M as a model\n\n");
        for t in &beyond {
            let rows: Vec<Vec<String>> = t.rows.iter().map(|(_, r)| r.clone()).collect();
            md.push_str(&format!("### {}\n\n", t.title));
            md.push_str(&md_table(&t.header, &rows));
            md.push_str(&format!("\n{}\n\n", t.note));
        }
    }
    let images = model_images(doc);
    if !images.is_empty() {
        md.push_str("\n## World-model diagnostics\n\n");
        for (path, caption, _) in &images {
            md.push_str(&format!(
                "![{caption}]({})\n\n*{caption}.*\n\n",
                from_report_dir(doc.run, Path::new(path))
            ));
        }
    }
    md.push_str("\n## Conventions\n\n");
    for c in conventions(doc.cfg) {
        md.push_str(&format!("- {c}\n"));
    }
    if !doc.notes.is_empty() {
        md.push_str("\n## Notes\n\n");
        for n in doc.notes {
            md.push_str(&format!("- {n}\n"));
        }
    }
    md.push_str(&format!(
        "\n## Configuration\n\n```toml\n{}\n```\n",
        doc.run.meta.config_toml.trim_end()
    ));
    md
}

/// The style of the report pages (the run's and a sweep's).
pub(crate) const CSS: &str = r#"
body { font-family: "DejaVu Sans", "Helvetica Neue", Arial, sans-serif; color: #1d1d1f; margin: 0; background: #fafafa; }
main { max-width: 1240px; margin: 0 auto; padding: 24px 32px 64px; background: white; }
h1 { font-size: 28px; margin: 8px 0 12px; }
h2 { font-size: 21px; margin-top: 36px; border-bottom: 1px solid #ddd; padding-bottom: 6px; }
h3 { font-size: 17px; margin: 22px 0 6px; }
dl.facts { display: grid; grid-template-columns: max-content 1fr; gap: 3px 16px; font-size: 14px; }
dl.facts dt { color: #666; } dl.facts dd { margin: 0; }
table { border-collapse: collapse; font-size: 13.5px; margin: 8px 0 10px; }
th, td { border-bottom: 1px solid #e3e3e3; padding: 5px 10px; text-align: right; }
th { background: #f3f3f3; font-weight: 600; } td:first-child, th:first-child { text-align: left; }
td:not(:first-child) { font-variant-numeric: tabular-nums; }
td:first-child { min-width: 160px; }
.table { overflow-x: auto; max-width: 100%; }
.swatch { display: inline-block; width: 12px; height: 12px; border-radius: 2px; margin-right: 6px; vertical-align: -1px; }
.verdict { display: inline-block; padding: 1px 8px; border-radius: 10px; font-size: 13px; font-weight: 600; }
.supported { background: #d8f0dc; color: #1e6b2c; } .not-supported { background: #f8d7d5; color: #8f1d17; }
.inconclusive { background: #fbefc9; color: #7a5b00; } .not-tested { background: #e6e6e6; color: #555; }
.rule, .study { font-size: 13px; color: #444; margin: 4px 0; }
.grid2 { display: grid; grid-template-columns: 1fr 1fr; gap: 14px; }
figure { margin: 10px 0; } figure img { width: 100%; height: auto; border: 1px solid #eee; }
figcaption { font-size: 12.5px; color: #444; margin-top: 4px; }
.gifs { display: grid; grid-template-columns: repeat(auto-fill, minmax(220px, 1fr)); gap: 12px; }
.gifs figure img { max-width: 280px; }
.wide img { max-width: 100%; width: auto; }
ul.notes { font-size: 13px; color: #444; } pre { background: #f5f5f5; padding: 10px; font-size: 12px; overflow-x: auto; }
"#;

/// `bytes` as a `data:` URI, so that the page needs no other file.
pub(crate) fn data_uri(mime: &str, bytes: &[u8]) -> String {
    format!(
        "data:{mime};base64,{}",
        base64::engine::general_purpose::STANDARD.encode(bytes)
    )
}

/// An HTML table, cells escaped; a row's swatch is drawn before its first cell. Its cells
/// wrap, so the summary's twelve columns fit a 1 400-pixel window; a table wider than the
/// page still scrolls inside its own box instead of being cut off.
pub(crate) fn html_table(header: &[String], rows: &[Row]) -> String {
    let mut out = String::from("<div class=\"table\"><table><thead><tr>");
    for h in header {
        out.push_str(&format!("<th>{}</th>", xml_escape(h)));
    }
    out.push_str("</tr></thead><tbody>\n");
    for (swatch, r) in rows {
        out.push_str("<tr>");
        for (i, c) in r.iter().enumerate() {
            let sw = match (i, swatch) {
                (0, Some((r, g, b))) => {
                    format!("<span class=\"swatch\" style=\"background: rgb({r},{g},{b})\"></span>")
                }
                _ => String::new(),
            };
            out.push_str(&format!("<td>{sw}{}</td>", xml_escape(c)));
        }
        out.push_str("</tr>\n");
    }
    out.push_str("</tbody></table></div>\n");
    out
}

fn verdict_badge(v: Verdict) -> String {
    let class = match v {
        Verdict::Supported => "supported",
        Verdict::NotSupported => "not-supported",
        Verdict::Inconclusive => "inconclusive",
        Verdict::NotTested => "not-tested",
    };
    format!("<span class=\"verdict {class}\">{}</span>", v.label())
}

/// Reads a run file for embedding; `None` with a note if it cannot be read.
fn embed_file(path: &Path, mime: &str, notes: &mut Vec<String>) -> Option<String> {
    match std::fs::read(path) {
        Ok(b) => Some(data_uri(mime, &b)),
        Err(e) => {
            notes.push(format!("cannot embed {}: {e}", path.display()));
            None
        }
    }
}

/// Writes the self-contained `index.html` (every image a data URI, CSS inline). Files that
/// cannot be read are left out and noted in `extra_notes`.
pub fn html(doc: &Doc, extra_notes: &mut Vec<String>) -> String {
    let mut h = String::from(
        "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">\n\
         <meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">\n<title>clothwm study report</title>\n<style>",
    );
    h.push_str(CSS);
    h.push_str(
        "</style></head><body><main>\n<h1>clothwm study report</h1>\n<dl class=\"facts\">\n",
    );
    for (k, v) in run_facts(doc.run) {
        h.push_str(&format!(
            "<dt>{}</dt><dd>{}</dd>\n",
            xml_escape(&k),
            xml_escape(&v)
        ));
    }
    h.push_str("</dl>\n<h2>Findings of the study, judged on this run</h2>\n");
    for (i, f) in doc.findings.iter().enumerate() {
        h.push_str(&format!(
            "<h3>{}. {} {} <small>on {}</small></h3>\n<p class=\"study\"><b>Study:</b> {}</p>\n",
            i + 1,
            xml_escape(f.title),
            verdict_badge(f.verdict),
            xml_escape(f.basis.label()),
            xml_escape(f.study)
        ));
        let header: Vec<String> = FINDING_HEADER.iter().map(|s| s.to_string()).collect();
        let rows: Vec<Row> = finding_rows(f).into_iter().map(|r| (None, r)).collect();
        h.push_str(&html_table(&header, &rows));
        for c in &f.context {
            h.push_str(&format!("<p class=\"study\">{}</p>\n", xml_escape(c)));
        }
        h.push_str(&format!(
            "<p class=\"rule\"><b>Rule:</b> {}</p>\n",
            xml_escape(&f.rule)
        ));
    }
    h.push_str("<h2>Summary <small>(mean ± 95% CI over seeds)</small></h2>\n");
    let (header, mut rows) = summary_rows(doc);
    if let Some(o) = oracle_row(doc) {
        rows.push((Some((0, 0, 0)), o));
    }
    h.push_str(&html_table(&header, &rows));
    h.push_str(&format!(
        "<p class=\"rule\">{}</p>\n",
        xml_escape(HELDOUT_NOTE)
    ));
    if let Some(f) = doc.figures.iter().find(|f| f.name == SUMMARY_FIGURE) {
        h.push_str(&format!(
            "<figure class=\"wide\"><img alt=\"{name}\" src=\"{src}\"><figcaption>{cap}</figcaption></figure>\n",
            name = xml_escape(&f.name),
            src = data_uri("image/png", &f.png),
            cap = xml_escape(&figure_caption(&f.name)),
        ));
    }
    h.push_str("<h2>Budget-matched <small>(best normalised performance at equal real env steps)</small></h2>\n");
    let (header, rows) = budget_rows(doc);
    h.push_str(&html_table(&header, &rows));
    h.push_str(&format!(
        "<p class=\"rule\">{}</p>\n",
        xml_escape(BUDGET_NOTE)
    ));

    let fig = |f: &RenderedFigure| {
        format!(
            "<figure><img alt=\"{name}\" src=\"{src}\"><figcaption>{cap}</figcaption></figure>\n",
            name = xml_escape(&f.name),
            src = data_uri("image/png", &f.png),
            cap = xml_escape(&figure_caption(&f.name)),
        )
    };
    // The figures whose names start with `prefix`, two to a row under the heading `title`
    // (nothing when there are none).
    let mut grid = |title: &str, prefix: &str| {
        let figures: Vec<&RenderedFigure> = doc
            .figures
            .iter()
            .filter(|f| f.name.starts_with(prefix))
            .collect();
        if !figures.is_empty() {
            h.push_str(&format!("<h2>{title}</h2>\n<div class=\"grid2\">\n"));
            for f in figures {
                h.push_str(&fig(f));
            }
            h.push_str("</div>\n");
        }
    };
    grid("Learning curves", "learning_curve_");
    grid("Sample efficiency", "sample_efficiency_");
    let beyond = super::beyond::tables(doc.run);
    if !beyond.is_empty() {
        h.push_str("<h2>Beyond the study <small>(M as a model)</small></h2>\n");
        for t in &beyond {
            h.push_str(&format!("<h3>{}</h3>\n", xml_escape(&t.title)));
            h.push_str(&html_table(&t.header, &t.rows));
            h.push_str(&format!("<p class=\"rule\">{}</p>\n", xml_escape(&t.note)));
        }
    }
    h.push_str("<h2>Final cloth states and rollouts</h2>\n");
    if let Some(f) = doc.figures.iter().find(|f| f.name == "final_states") {
        h.push_str(&fig(f).replace("<figure>", "<figure class=\"wide\">"));
    }
    h.push_str("<div class=\"gifs\">\n");
    for v in &doc.run.variants {
        let Some(seed) = best_seed(doc, v.info.id) else {
            continue;
        };
        let Some(gif) = seed.best_gif.as_ref() else {
            continue;
        };
        if let Some(src) = embed_file(gif, "image/gif", extra_notes) {
            let (r, g, b) = v.info.rgb;
            h.push_str(&format!(
                "<figure><img alt=\"{id} rollout\" src=\"{src}\"><figcaption><span class=\"swatch\" \
                 style=\"background: rgb({r},{g},{b})\"></span>{id} ({label}), seed {seed}: best controller's \
                 rollout</figcaption></figure>\n",
                id = v.info.id,
                label = xml_escape(v.info.label),
                seed = seed.seed,
            ));
        }
    }
    if let Some(gif) = doc.run.oracle.as_ref().and_then(|o| o.gif.as_ref())
        && let Some(src) = embed_file(gif, "image/gif", extra_notes)
    {
        h.push_str(&format!(
            "<figure><img alt=\"oracle rollout\" src=\"{src}\"><figcaption>scripted oracle (the ceiling)\
             </figcaption></figure>\n"
        ));
    }
    h.push_str("</div>\n");
    let images = model_images(doc);
    if !images.is_empty() {
        h.push_str("<h2>World-model diagnostics</h2>\n");
        for (kind, heading) in [
            ("vae", "VAE reconstructions"),
            ("mdrnn", "MDN-RNN one-step predictions against ground truth"),
        ] {
            let of_kind: Vec<_> = images.iter().filter(|(_, _, k)| *k == kind).collect();
            if of_kind.is_empty() {
                continue;
            }
            h.push_str(&format!("<h3>{heading}</h3>\n<div class=\"grid2\">\n"));
            for (path, caption, _) in of_kind {
                if let Some(src) = embed_file(Path::new(path), "image/png", extra_notes) {
                    h.push_str(&format!(
                        "<figure><img class=\"diag\" alt=\"{c}\" src=\"{src}\"><figcaption>{c} \
                         (<code>{p}</code>)</figcaption></figure>\n",
                        c = xml_escape(caption),
                        p = xml_escape(&from_report_dir(doc.run, Path::new(path))),
                    ));
                }
            }
            h.push_str("</div>\n");
        }
    }
    h.push_str("<h2>Conventions</h2>\n<ul class=\"notes\">\n");
    for c in conventions(doc.cfg) {
        h.push_str(&format!("<li>{}</li>\n", xml_escape(&c)));
    }
    h.push_str("</ul>\n");
    let all_notes: Vec<&String> = doc.notes.iter().chain(extra_notes.iter()).collect();
    if !all_notes.is_empty() {
        h.push_str("<h2>Notes</h2>\n<ul class=\"notes\">\n");
        for n in all_notes {
            h.push_str(&format!("<li>{}</li>\n", xml_escape(n)));
        }
        h.push_str("</ul>\n");
    }
    h.push_str(&format!(
        "<h2>Configuration</h2>\n<details><summary>config TOML</summary><pre>{}</pre></details>\n",
        xml_escape(&doc.run.meta.config_toml)
    ));
    h.push_str("</main></body></html>\n");
    h
}

/// The groups that have at least one variant in the analysis.
pub fn groups_present(analysis: &Analysis) -> Vec<Group> {
    [Group::Rgb, Group::Keypoint]
        .into_iter()
        .filter(|g| analysis.curves.iter().any(|c| c.info.group() == *g))
        .collect()
}
