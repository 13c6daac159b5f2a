//! The study report: reads a run directory (through [`runformat::rundir`], the on-disk contract)
//! and writes `RUN/report/` — `report.md`, a self-contained `index.html`, every figure as
//! PNG and SVG, and `summary.json` (the numbers and verdicts for programs, [`summary_json`]).
//!
//! Pipeline: [`load_run`] → [`analysis::analyse`] (curves, summaries) →
//! [`findings::evaluate_findings`] → figures ([`figures`], [`summary_figure`], [`montage`]) →
//! documents ([`document`], [`summary_json`]). Every file is written whole ([`runformat::rundir::write`]). The settings are
//! the run's own `[report]` section unless the caller passes others.
//!
//! ```no_run
//! let out = report::write_report(std::path::Path::new("runs/quick")).unwrap();
//! println!("open {}", out.index_html.display());
//! ```

pub mod analysis;
pub mod beyond;
pub mod document;
pub mod error;
pub mod figures;
pub mod findings;
pub mod io;
pub mod montage;
pub mod summary_figure;
pub mod summary_json;
pub mod sweep;
pub mod text_backend;

use std::path::{Path, PathBuf};

pub use analysis::{Analysis, analyse};
pub use error::ReportError;
pub use findings::{Finding, Verdict, evaluate_findings};
pub use runformat::rundir::{
    GenerationRecord, Oracle, RunData, RunMeta, SeedRun, VariantRun, load_run, report_dir,
};
pub use runformat::{FindingsBasis, ReportConfig};
pub use sweep::{SweepOutputs, write_sweep_report};

use figures::{LearningCurve, RenderedFigure, SampleEfficiency, XAxis, render};
use montage::{Tile, load_tile_image, render_montage};

/// The files of one figure.
#[derive(Clone, Debug, PartialEq)]
pub struct FigureFiles {
    /// File stem (`learning_curve_kp-wm`, `sample_efficiency_rgb_env_steps`, `final_states`).
    pub name: String,
    /// The PNG.
    pub png: PathBuf,
    /// The SVG.
    pub svg: PathBuf,
}

/// What [`write_report`] wrote.
#[derive(Clone, Debug, PartialEq)]
pub struct ReportOutputs {
    /// `RUN/report/`.
    pub dir: PathBuf,
    /// `RUN/report/report.md`.
    pub report_md: PathBuf,
    /// `RUN/report/index.html`.
    pub index_html: PathBuf,
    /// `RUN/report/summary.json`.
    pub summary_json: PathBuf,
    /// Every figure, in the order the documents show them.
    pub figures: Vec<FigureFiles>,
    /// Everything skipped or noticed on the way (also listed in the documents).
    pub notes: Vec<String>,
    /// The findings as judged on this run.
    pub findings: Vec<Finding>,
}

/// Writes the report of the run in `run_dir` into `run_dir/report/` with the settings the
/// run was started with (the `[report]` section of the configuration in its `run.json`).
pub fn write_report(run_dir: &Path) -> Result<ReportOutputs, ReportError> {
    let run = load_run(run_dir)?;
    let cfg = run.meta.report_config(run_dir)?;
    cfg.validate().map_err(ReportError::Config)?;
    write_run_report(&run, &cfg)
}

/// Writes the report of the run in `run_dir` into `run_dir/report/` with the settings `cfg`.
pub fn write_report_with(run_dir: &Path, cfg: &ReportConfig) -> Result<ReportOutputs, ReportError> {
    cfg.validate().map_err(ReportError::Config)?;
    let run = load_run(run_dir)?;
    write_run_report(&run, cfg)
}

/// Writes the report of `run`, read already, into `RUN/report/`.
fn write_run_report(run: &RunData, cfg: &ReportConfig) -> Result<ReportOutputs, ReportError> {
    let analysis = analyse(run, cfg);
    let findings = evaluate_findings(&analysis);
    let mut notes: Vec<String> = run.notes.iter().chain(&analysis.notes).cloned().collect();
    let figures = build_figures(run, &analysis, cfg, &mut notes)?;

    let dir = report_dir(&run.dir);
    let mut figure_files = Vec::new();
    for f in &figures {
        let png = dir.join(format!("{}.png", f.name));
        let svg = dir.join(format!("{}.svg", f.name));
        runformat::rundir::write(&png, &f.png)?;
        runformat::rundir::write(&svg, f.svg.as_bytes())?;
        figure_files.push(FigureFiles {
            name: f.name.clone(),
            png,
            svg,
        });
    }
    let mut html_notes = Vec::new();
    let doc = document::Doc {
        run,
        analysis: &analysis,
        findings: &findings,
        figures: &figures,
        notes: &notes,
        cfg,
    };
    let html = document::html(&doc, &mut html_notes);
    let md = document::markdown(&doc);
    notes.extend(html_notes);
    let report_md = dir.join("report.md");
    let index_html = dir.join("index.html");
    let summary = dir.join("summary.json");
    runformat::rundir::write(&report_md, md.as_bytes())?;
    runformat::rundir::write(&index_html, html.as_bytes())?;
    runformat::rundir::write_json_pretty(
        &summary,
        &summary_json::summary_json(run, &analysis, &findings),
    )?;
    Ok(ReportOutputs {
        dir,
        report_md,
        index_html,
        summary_json: summary,
        figures: figure_files,
        notes,
        findings: findings.to_vec(),
    })
}

/// All figures of a run: a learning curve per variant, four sample-efficiency plots (two per
/// group present), the summary of best normalised performance (per-seed dots) and the
/// final-state montage.
pub fn build_figures(
    run: &RunData,
    analysis: &Analysis,
    cfg: &ReportConfig,
    notes: &mut Vec<String>,
) -> Result<Vec<RenderedFigure>, ReportError> {
    let mut out = Vec::new();
    for c in &analysis.curves {
        out.push(render(
            &LearningCurve {
                curves: c,
                font_px: cfg.font_px,
            },
            cfg,
        )?);
    }
    let oracle = run.oracle.as_ref().map(|o| o.normalized_performance);
    for group in document::groups_present(analysis) {
        for x in [XAxis::Generations, XAxis::EnvSteps] {
            let plot = SampleEfficiency {
                group,
                curves: analysis
                    .curves
                    .iter()
                    .filter(|c| c.info.group() == group)
                    .collect(),
                x,
                oracle,
                cem_oracle: run.cem_oracle.as_ref().map(|o| o.normalized_performance),
                font_px: cfg.font_px,
            };
            out.push(render(&plot, cfg)?);
        }
    }
    if !analysis.summaries.is_empty() {
        out.push(render(
            &summary_figure::SummaryFigure {
                summaries: &analysis.summaries,
                oracle,
                font_px: cfg.font_px,
                heldout_of_mean: analysis.findings_on == FindingsBasis::HeldoutMean,
            },
            cfg,
        )?);
    }
    let mut tiles = Vec::new();
    for s in &analysis.summaries {
        let seed = run
            .variant(s.info.id)
            .and_then(|v| v.seeds.iter().find(|x| x.seed == s.best_seed));
        let image = seed
            .and_then(|x| x.best_final_png.as_ref())
            .and_then(|p| load_tile_image(p, cfg.montage_tile_px, notes));
        let best = s
            .seeds
            .iter()
            .find(|x| x.seed == s.best_seed)
            .map_or(f64::NAN, |x| x.best_norm);
        let shown = seed.and_then(|x| x.best_rollout_normalized_performance);
        let detail = tile_detail(s.best_seed, best, shown);
        tiles.push(Tile {
            title: s.info.id.to_string(),
            detail,
            rgb: s.info.rgb,
            image,
        });
    }
    if let Some(o) = &run.oracle {
        tiles.push(Tile {
            title: "scripted oracle".into(),
            detail: format!("norm. perf. {:.3}", o.normalized_performance),
            rgb: (0, 0, 0),
            image: o
                .final_png
                .as_ref()
                .and_then(|p| load_tile_image(p, cfg.montage_tile_px, notes)),
        });
    }
    if !tiles.is_empty() {
        out.push(render_montage(&tiles, cfg.montage_tile_px)?);
    }
    Ok(out)
}

/// A montage tile's caption: the seed and its training best, and the score of the rollout
/// the tile shows where that differs (on cloth variations the picture's rollout need not run
/// on the cloth the training best was found on).
fn tile_detail(seed: u64, best: f64, shown: Option<f64>) -> String {
    match shown {
        Some(shown) if (shown - best).abs() > 5e-4 => {
            format!("seed {seed}, this rollout {shown:.3} (best {best:.3})")
        }
        _ => format!("seed {seed}, norm. perf. {best:.3}"),
    }
}

#[cfg(test)]
mod tile_tests {
    use super::tile_detail;

    #[test]
    fn a_tile_names_its_own_rollouts_score_when_it_is_not_the_best() {
        assert_eq!(tile_detail(3, 0.67, None), "seed 3, norm. perf. 0.670");
        assert_eq!(
            tile_detail(3, 0.67, Some(0.6702)),
            "seed 3, norm. perf. 0.670"
        );
        assert_eq!(
            tile_detail(3, 0.67, Some(-0.294)),
            "seed 3, this rollout -0.294 (best 0.670)"
        );
    }
}
