//! Reading a run directory (the on-disk contract written by the experiment pipeline) into
//! [`RunData`].
//!
//! Layout: `RUN/run.json`, optional `RUN/oracle.json`, and `RUN/VARIANT/seed-K/metrics.jsonl`
//! with optional images next to it. Only the seven known variant ids are read, in SPEC order;
//! any subset of variants and seeds may be present.
//!
//! Strictness: a malformed line anywhere in `metrics.jsonl` is an error naming the file and
//! line, with one exception — a LAST line that does not parse and has no terminating newline
//! is taken to be a record cut off by a killed run: it is skipped and a note says so. Missing
//! images, seeds without metrics and empty metrics files are notes, never errors. Unknown
//! extra fields in records are ignored, so the pipeline may log more than the report reads.
//! A float field written as `null` (how serde_json writes NaN) is read as NaN; a present
//! field is still required — a missing one is an error.

use std::fs;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::error::ReportError;
use super::variants::{VARIANTS, VariantInfo};

/// `RUN/run.json`: what was run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunMeta {
    /// Version of clothwm that produced the run.
    pub clothwm_version: String,
    /// Name of the preset the configuration started from.
    pub preset: String,
    /// The variant ids the run was asked to train.
    pub variants: Vec<String>,
    /// The seeds the run was asked to train.
    pub seeds: Vec<u64>,
    /// The full configuration as TOML.
    pub config_toml: String,
    /// Start time, seconds since the Unix epoch.
    pub started_unix_s: f64,
    /// End time, seconds since the Unix epoch; `None` while running or when killed.
    pub finished_unix_s: Option<f64>,
}

/// `RUN/oracle.json` as written: the scripted fold, the ceiling of the task.
#[derive(Clone, Debug, PartialEq, Deserialize)]
struct OracleFile {
    #[serde(rename = "return")]
    return_: f64,
    normalized_performance: f64,
    final_png: String,
    gif: String,
}

/// The scripted oracle's result, with image paths resolved (and checked to exist).
#[derive(Clone, Debug, PartialEq)]
pub struct Oracle {
    /// The oracle rollout's return.
    pub return_: f64,
    /// Its normalised performance: the dashed ceiling line in the figures.
    pub normalized_performance: f64,
    /// Final frame, if the file exists.
    pub final_png: Option<PathBuf>,
    /// Rollout animation, if the file exists.
    pub gif: Option<PathBuf>,
}

/// One CMA-ES generation of one variant and seed: one line of `metrics.jsonl`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GenerationRecord {
    /// Variant id; must match the directory.
    pub variant: String,
    /// Seed; must match the directory.
    pub seed: u64,
    /// Training iteration (or loop, for variants 5–7) this generation belongs to.
    pub iteration: u64,
    /// Generation number as written by the pipeline (informational: the report orders
    /// generations by line order).
    pub generation: u64,
    /// Each candidate's mean return over its rollouts.
    #[serde(deserialize_with = "vec_f64_or_null")]
    pub candidate_returns: Vec<f64>,
    /// Mean return over this generation's candidates.
    #[serde(deserialize_with = "f64_or_null")]
    pub mean_return: f64,
    /// Lower end of the 95% t-interval of `mean_return` over candidates.
    #[serde(deserialize_with = "f64_or_null")]
    pub ci95_low: f64,
    /// Upper end of the 95% t-interval of `mean_return` over candidates.
    #[serde(deserialize_with = "f64_or_null")]
    pub ci95_high: f64,
    /// Best candidate's return in this generation.
    #[serde(deserialize_with = "f64_or_null")]
    pub best_return: f64,
    /// Best return so far (never decreases).
    #[serde(deserialize_with = "f64_or_null")]
    pub best_so_far_return: f64,
    /// Normalised performance of this generation's best candidate.
    #[serde(deserialize_with = "f64_or_null")]
    pub best_normalized_performance: f64,
    /// Best normalised performance so far.
    #[serde(deserialize_with = "f64_or_null")]
    pub best_so_far_normalized_performance: f64,
    /// Cumulative real env steps, including the random-data rollouts before training.
    pub env_steps: u64,
    /// Cumulative wall time of this variant and seed, seconds.
    #[serde(deserialize_with = "f64_or_null")]
    pub wall_s: f64,
    /// The controller's parameter count.
    pub param_count: u64,
}

/// A float that may be written as `null`: serde_json writes NaN and infinities as `null`, so
/// a diverged rollout's NaN return arrives as `null`. It is read back as NaN (the statistics
/// leave non-finite values out) instead of failing the whole run.
fn f64_or_null<'de, D: serde::Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
}

/// [`f64_or_null`] for each element of a list.
fn vec_f64_or_null<'de, D: serde::Deserializer<'de>>(d: D) -> Result<Vec<f64>, D::Error> {
    Ok(Vec::<Option<f64>>::deserialize(d)?
        .into_iter()
        .map(|x| x.unwrap_or(f64::NAN))
        .collect())
}

/// One seed of one variant.
#[derive(Clone, Debug, PartialEq)]
pub struct SeedRun {
    /// The seed (from the `seed-K` directory name).
    pub seed: u64,
    /// `RUN/VARIANT/seed-K`.
    pub dir: PathBuf,
    /// Every generation, in file order.
    pub records: Vec<GenerationRecord>,
    /// `best/final.png`, if it exists.
    pub best_final_png: Option<PathBuf>,
    /// `best/rollout.gif`, if it exists.
    pub best_gif: Option<PathBuf>,
    /// `vae/reconstructions.png`, if it exists.
    pub vae_reconstructions: Option<PathBuf>,
    /// `mdrnn/predictions.png`, if it exists.
    pub mdrnn_predictions: Option<PathBuf>,
}

/// All seeds of one variant.
#[derive(Clone, Debug, PartialEq)]
pub struct VariantRun {
    /// What the report knows about the variant (id, label, group, colour).
    pub info: &'static VariantInfo,
    /// The seeds with at least one record, in increasing seed order.
    pub seeds: Vec<SeedRun>,
}

/// A whole run directory, read.
#[derive(Clone, Debug, PartialEq)]
pub struct RunData {
    /// The run directory.
    pub dir: PathBuf,
    /// `run.json`.
    pub meta: RunMeta,
    /// `oracle.json`, when present.
    pub oracle: Option<Oracle>,
    /// The variants with data, in SPEC order.
    pub variants: Vec<VariantRun>,
    /// Things the reader skipped or noticed (missing images, truncated lines, ...), shown in
    /// the report.
    pub notes: Vec<String>,
}

impl RunData {
    /// The variant with this id, if the run has data for it.
    pub fn variant(&self, id: &str) -> Option<&VariantRun> {
        self.variants.iter().find(|v| v.info.id == id)
    }
}

/// Reads a run directory. Errors name the file (and line) that is wrong; missing optional
/// pieces become [`RunData::notes`].
pub fn load_run(dir: &Path) -> Result<RunData, ReportError> {
    let mut notes = Vec::new();
    let meta_path = dir.join("run.json");
    let meta: RunMeta = read_json(&meta_path)?;
    let oracle = load_oracle(dir, &mut notes)?;

    let mut variants = Vec::new();
    for info in VARIANTS.iter() {
        let vdir = dir.join(info.id);
        if !vdir.is_dir() {
            if meta.variants.iter().any(|v| v == info.id) {
                notes.push(format!(
                    "variant `{}` is listed in run.json but has no directory",
                    info.id
                ));
            }
            continue;
        }
        let seeds = load_seeds(&vdir, info, &mut notes)?;
        if seeds.is_empty() {
            notes.push(format!("variant `{}` has no seed with metrics", info.id));
            continue;
        }
        variants.push(VariantRun { info, seeds });
    }
    for listed in &meta.variants {
        if !VARIANTS.iter().any(|v| v.id == listed) {
            notes.push(format!(
                "run.json lists unknown variant `{listed}`; it is not reported"
            ));
        }
    }
    Ok(RunData {
        dir: dir.to_path_buf(),
        meta,
        oracle,
        variants,
        notes,
    })
}

fn read_json<T: for<'de> Deserialize<'de>>(path: &Path) -> Result<T, ReportError> {
    let text = fs::read_to_string(path).map_err(|e| ReportError::io(path, e))?;
    serde_json::from_str(&text).map_err(|e| ReportError::Json {
        path: path.to_path_buf(),
        message: e.to_string(),
    })
}

fn existing(path: PathBuf, what: &str, notes: &mut Vec<String>) -> Option<PathBuf> {
    if path.is_file() {
        Some(path)
    } else {
        notes.push(format!("{what} missing: {}", path.display()));
        None
    }
}

fn load_oracle(dir: &Path, notes: &mut Vec<String>) -> Result<Option<Oracle>, ReportError> {
    let path = dir.join("oracle.json");
    if !path.is_file() {
        notes.push("oracle.json missing: no scripted-fold ceiling in the figures".into());
        return Ok(None);
    }
    let file: OracleFile = read_json(&path)?;
    Ok(Some(Oracle {
        return_: file.return_,
        normalized_performance: file.normalized_performance,
        final_png: existing(dir.join(&file.final_png), "oracle final frame", notes),
        gif: existing(dir.join(&file.gif), "oracle rollout GIF", notes),
    }))
}

fn load_seeds(
    vdir: &Path,
    info: &'static VariantInfo,
    notes: &mut Vec<String>,
) -> Result<Vec<SeedRun>, ReportError> {
    let entries = fs::read_dir(vdir).map_err(|e| ReportError::io(vdir, e))?;
    let mut seed_dirs = Vec::new();
    for entry in entries {
        let entry = entry.map_err(|e| ReportError::io(vdir, e))?;
        let name = entry.file_name();
        let Some(seed) = name
            .to_str()
            .and_then(|n| n.strip_prefix("seed-"))
            .and_then(|k| k.parse::<u64>().ok())
        else {
            continue;
        };
        if entry.path().is_dir() {
            seed_dirs.push((seed, entry.path()));
        }
    }
    seed_dirs.sort();

    let mut seeds = Vec::new();
    for (seed, sdir) in seed_dirs {
        let metrics = sdir.join("metrics.jsonl");
        if !metrics.is_file() {
            notes.push(format!(
                "{}: no metrics.jsonl, seed skipped",
                sdir.display()
            ));
            continue;
        }
        let records = read_metrics(&metrics, info.id, seed, notes)?;
        if records.is_empty() {
            notes.push(format!("{}: no records, seed skipped", metrics.display()));
            continue;
        }
        let wants_vae = matches!(info.id, "rgb-wm" | "rgb-rnn-untrained" | "vae-only");
        let wants_mdrnn = matches!(info.id, "kp-wm" | "rgb-wm");
        let vae = sdir.join("vae/reconstructions.png");
        let mdrnn = sdir.join("mdrnn/predictions.png");
        seeds.push(SeedRun {
            seed,
            best_final_png: existing(sdir.join("best/final.png"), "best final frame", notes),
            best_gif: existing(sdir.join("best/rollout.gif"), "best rollout GIF", notes),
            vae_reconstructions: if wants_vae {
                existing(vae, "VAE reconstructions", notes)
            } else {
                vae.is_file().then_some(vae)
            },
            mdrnn_predictions: if wants_mdrnn {
                existing(mdrnn, "MDN-RNN predictions", notes)
            } else {
                mdrnn.is_file().then_some(mdrnn)
            },
            dir: sdir,
            records,
        });
    }
    Ok(seeds)
}

/// Parses one `metrics.jsonl`. Blank lines are ignored; see the module docs for the truncated
/// last line rule.
pub fn read_metrics(
    path: &Path,
    variant: &str,
    seed: u64,
    notes: &mut Vec<String>,
) -> Result<Vec<GenerationRecord>, ReportError> {
    let text = fs::read_to_string(path).map_err(|e| ReportError::io(path, e))?;
    let ends_with_newline = text.ends_with('\n');
    let lines: Vec<&str> = text.lines().collect();
    let mut records = Vec::with_capacity(lines.len());
    for (i, line) in lines.iter().enumerate() {
        let line_no = i + 1;
        if line.trim().is_empty() {
            continue;
        }
        let bad = |message: String| ReportError::MetricsLine {
            path: path.to_path_buf(),
            line: line_no,
            message,
        };
        let record: GenerationRecord = match serde_json::from_str(line) {
            Ok(r) => r,
            Err(e) if i + 1 == lines.len() && !ends_with_newline => {
                notes.push(format!(
                    "{}:{line_no}: truncated last record skipped (a killed run?): {e}",
                    path.display()
                ));
                break;
            }
            Err(e) => return Err(bad(e.to_string())),
        };
        if record.variant != variant || record.seed != seed {
            return Err(bad(format!(
                "record is for variant `{}` seed {}, but the file is under `{variant}/seed-{seed}`",
                record.variant, record.seed
            )));
        }
        records.push(record);
    }
    Ok(records)
}
