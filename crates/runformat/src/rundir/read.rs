//! Reading a whole run directory back ([`load_run`]): what the report draws from.
//!
//! Only the known variant ids are read, in the study's order; any subset of variants
//! and seeds may be present. Missing images, seeds without metrics and empty metrics files
//! are notes, never errors.

use std::fs;
use std::path::{Path, PathBuf};

use super::GenerationRecord;
use super::{
    CEM_ORACLE_JSON, CemOracleRecord, EVAL_JSONL, EvalRecord, FINAL_PNG, METRICS_JSONL,
    OPEN_LOOP_JSON, ORACLE_JSON, OpenLoopRecord, OracleRecord, PARAMS_JSON, PREDICTIONS_PNG,
    RECONSTRUCTIONS_PNG, ROLLOUT_GIF, RUN_JSON, RunDirError, RunMeta, best_dir, mdrnn_dir,
    models_dir, read_evals, read_json, read_json_if_exists, read_metrics, vae_dir,
};
use crate::variants::{MemoryKind, StateKind, VARIANTS, Variant};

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

/// One seed of one variant.
#[derive(Clone, Debug, PartialEq)]
pub struct SeedRun {
    /// The seed (from the `seed-K` directory name).
    pub seed: u64,
    /// `RUN/VARIANT/seed-K`.
    pub dir: PathBuf,
    /// Every generation, in file order.
    pub records: Vec<GenerationRecord>,
    /// The held-out evaluations (`eval.jsonl`), in file order; empty for runs without one.
    pub evals: Vec<EvalRecord>,
    /// `best/final.png`, if it exists.
    pub best_final_png: Option<PathBuf>,
    /// The final normalised performance of the rollout `best/final.png` shows (from
    /// `best/params.json`), if recorded. With cloth variations it runs on a start state of
    /// its own, so it can differ from the training best.
    pub best_rollout_normalized_performance: Option<f64>,
    /// `best/rollout.gif`, if it exists.
    pub best_gif: Option<PathBuf>,
    /// `vae/reconstructions.png`, if it exists.
    pub vae_reconstructions: Option<PathBuf>,
    /// `mdrnn/predictions.png`, if it exists.
    pub mdrnn_predictions: Option<PathBuf>,
    /// Each trained M's open-loop prediction errors, by iteration (`open_loop.json`).
    pub open_loop: Vec<(usize, OpenLoopRecord)>,
}

/// All seeds of one variant.
#[derive(Clone, Debug, PartialEq)]
pub struct VariantRun {
    /// The variant (id, label, group, colour).
    pub info: &'static Variant,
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
    /// `cem_oracle.json`, when present (runs with a dream or planning variant).
    pub cem_oracle: Option<CemOracleRecord>,
    /// The variants with data, in the study's order.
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
pub fn load_run(dir: &Path) -> Result<RunData, RunDirError> {
    let mut notes = Vec::new();
    let meta: RunMeta = read_json(&dir.join(RUN_JSON))?;
    let oracle = load_oracle(dir, &mut notes)?;
    let cem_path = dir.join(CEM_ORACLE_JSON);
    let cem_oracle = if cem_path.is_file() {
        Some(read_json(&cem_path)?)
    } else {
        None
    };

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
        cem_oracle,
        variants,
        notes,
    })
}

/// `final_normalized_performance` of a best rollout's `params.json`; `None` when the file
/// or the number is missing (a run that stopped before its pictures).
fn best_rollout_score(path: &Path) -> Option<f64> {
    let value: serde_json::Value = read_json_if_exists(path).ok().flatten()?;
    value["final_normalized_performance"].as_f64()
}

fn existing(path: PathBuf, what: &str, notes: &mut Vec<String>) -> Option<PathBuf> {
    if path.is_file() {
        Some(path)
    } else {
        notes.push(format!("{what} missing: {}", path.display()));
        None
    }
}

fn load_oracle(dir: &Path, notes: &mut Vec<String>) -> Result<Option<Oracle>, RunDirError> {
    let path = dir.join(ORACLE_JSON);
    if !path.is_file() {
        notes.push("oracle.json missing: no scripted-fold ceiling in the figures".into());
        return Ok(None);
    }
    let file: OracleRecord = read_json(&path)?;
    Ok(Some(Oracle {
        return_: file.return_,
        normalized_performance: file.normalized_performance,
        final_png: existing(dir.join(&file.final_png), "oracle final frame", notes),
        gif: existing(dir.join(&file.gif), "oracle rollout GIF", notes),
    }))
}

/// Every `models/iter-NN/mdrnn/open_loop.json` of a seed, by iteration.
fn read_open_loop(sdir: &Path) -> Result<Vec<(usize, OpenLoopRecord)>, RunDirError> {
    let mut out = Vec::new();
    for it in 0.. {
        let models = models_dir(sdir, it);
        if !models.is_dir() {
            break;
        }
        let path = mdrnn_dir(&models).join(OPEN_LOOP_JSON);
        if path.is_file() {
            out.push((it, read_json(&path)?));
        }
    }
    Ok(out)
}

fn load_seeds(
    vdir: &Path,
    info: &'static Variant,
    notes: &mut Vec<String>,
) -> Result<Vec<SeedRun>, RunDirError> {
    let entries = fs::read_dir(vdir).map_err(|e| RunDirError::io(vdir, e))?;
    let mut seed_dirs = Vec::new();
    for entry in entries {
        let entry = entry.map_err(|e| RunDirError::io(vdir, e))?;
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
        let metrics = sdir.join(METRICS_JSONL);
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
        let eval_path = sdir.join(EVAL_JSONL);
        let evals = if eval_path.is_file() {
            read_evals(&eval_path, info.id, seed, notes)?
        } else {
            notes.push(format!(
                "{}: no eval.jsonl, no held-out performance for this seed",
                sdir.display()
            ));
            Vec::new()
        };
        let wants_vae = info.state == StateKind::Vae;
        let wants_mdrnn = info.memory == MemoryKind::Trained;
        let vae = vae_dir(&sdir).join(RECONSTRUCTIONS_PNG);
        let mdrnn = mdrnn_dir(&sdir).join(PREDICTIONS_PNG);
        let best = best_dir(&sdir);
        seeds.push(SeedRun {
            seed,
            best_final_png: existing(best.join(FINAL_PNG), "best final frame", notes),
            best_rollout_normalized_performance: best_rollout_score(&best.join(PARAMS_JSON)),
            best_gif: existing(best.join(ROLLOUT_GIF), "best rollout GIF", notes),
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
            open_loop: read_open_loop(&sdir)?,
            dir: sdir,
            records,
            evals,
        });
    }
    Ok(seeds)
}
