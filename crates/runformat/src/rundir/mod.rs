//! The run directory: every file a run leaves, its name and its format, written by the
//! experiment and the trainers and read back by the report.
//!
//! Layout of a study run:
//! ```text
//! RUN/run.json, RUN/config.toml               what was run (RunMeta) and its whole config
//! RUN/oracle.json, RUN/oracle/{final.png,rollout.gif}   the scripted fold, the task's ceiling
//! RUN/cem_oracle.json, RUN/cem_oracle/        CEM scored by the simulator (runs with a dream or
//!                                             planning variant): the planner's ceiling
//! RUN/shared/seed-K/random/                   the random-policy rollouts of seed K (.npz)
//! RUN/shared/seed-K/vae-0/                    V trained on them (shared by the RGB variants)
//! RUN/VARIANT/seed-K/metrics.{jsonl,csv}      one GenerationRecord per line
//! RUN/VARIANT/seed-K/eval.jsonl               two EvalRecords (best, mean) per iteration
//! RUN/VARIANT/seed-K/state.json               SeedState: where to resume
//! RUN/VARIANT/seed-K/events.out.tfevents.clothwm   the same curves for TensorBoard (and in
//!                                             each model directory, V's or M's losses per epoch)
//! RUN/VARIANT/seed-K/models/iter-NN/{vae,mdrnn}/   V and M of each iteration (M's with
//!                                             open_loop.json, its k-step prediction errors)
//! RUN/VARIANT/seed-K/rollouts/iter-NN/        every real rollout of each iteration (variants
//!                                             1–4 and those beyond the study)
//! RUN/VARIANT/seed-K/best/{final.png,rollout.gif,params.json}
//! RUN/VARIANT/seed-K/vae/reconstructions.png, mdrnn/predictions.png
//! RUN/report/                                 the report (report.md, index.html, figures)
//!
//! A sweep (`clothwm experiment --sweep KEY=V1,V2`) is a directory with `sweep.json`, one
//! such run directory per value (`SWEEP/KEY=V1/`, ...) and its own `SWEEP/report/`.
//! ```
//!
//! Every whole file is written through [`atomicio`] (a reader never sees half a file); the
//! metrics files grow by appended lines, and a resumed run first cuts them back to the
//! generations its `state.json` knows ([`truncate_lines`]).

mod evals;
mod read;
mod records;
mod sweep;
mod tensorboard;

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::config::ReportConfig;

pub use evals::{EvalController, EvalRecord, append_eval, read_evals, truncate_evals};
pub use read::{Oracle, RunData, SeedRun, VariantRun, load_run};
pub use records::{
    GenerationRecord, append_record, read_metrics, remove_records, truncate_lines, truncate_records,
};
pub use sweep::{SWEEP_JSON, SweepMeta};
pub use tensorboard::{EpochScalars, append_epoch, events_path};

/// What was run: `RUN/run.json`.
pub const RUN_JSON: &str = "run.json";
/// The run's whole configuration as TOML: `RUN/config.toml`.
pub const CONFIG_TOML: &str = "config.toml";
/// The CEM dynamics oracle's result: `RUN/cem_oracle.json` (runs with a dream or planning
/// variant).
pub const CEM_ORACLE_JSON: &str = "cem_oracle.json";
/// The CEM oracle's pictures: `RUN/cem_oracle/`.
pub const CEM_ORACLE_DIR: &str = "cem_oracle";
/// The scripted oracle's result: `RUN/oracle.json`.
pub const ORACLE_JSON: &str = "oracle.json";
/// The oracle's pictures: `RUN/oracle/`.
pub const ORACLE_DIR: &str = "oracle";
/// The last frame of a recorded rollout.
pub const FINAL_PNG: &str = "final.png";
/// The animation of a recorded rollout.
pub const ROLLOUT_GIF: &str = "rollout.gif";
/// The best controller's parameters and its recorded episode: `best/params.json`.
pub const PARAMS_JSON: &str = "params.json";
/// One JSON [`GenerationRecord`] per line.
pub const METRICS_JSONL: &str = "metrics.jsonl";
/// The same records as CSV.
pub const METRICS_CSV: &str = "metrics.csv";
/// The held-out evaluations, one [`EvalRecord`] per line.
pub const EVAL_JSONL: &str = "eval.jsonl";
/// The resumable state of a variant and seed (the study's `SeedState`).
pub const STATE_JSON: &str = "state.json";
/// An empty file that marks a model directory as finished.
pub const DONE: &str = "done";
/// The checkpoint name of V (`vae.safetensors`, `vae.json`).
pub const VAE_CHECKPOINT: &str = "vae";
/// The checkpoint name of M (`mdrnn.safetensors`, `mdrnn.json`).
pub const MDRNN_CHECKPOINT: &str = "mdrnn";
/// V's originals-over-reconstructions picture.
pub const RECONSTRUCTIONS_PNG: &str = "reconstructions.png";
/// M's open-loop prediction errors on its held-out episodes, next to its checkpoint.
pub const OPEN_LOOP_JSON: &str = "open_loop.json";
/// M's one-step predictions picture.
pub const PREDICTIONS_PNG: &str = "predictions.png";
/// The per-epoch loss log of `clothwm train vae|mdrnn`.
pub const LOSSES_CSV: &str = "losses.csv";
/// The keypoint standardizer a model was trained with.
pub const STANDARDIZER_JSON: &str = "standardizer.json";
/// How M's states were made (`clothwm train mdrnn`).
pub const STATE_SOURCE_JSON: &str = "state_source.json";
/// The options of `clothwm train controller`, checked on a resume.
pub const OPTIONS_JSON: &str = "options.json";
/// The best controller so far (`clothwm train controller`).
pub const BEST_JSON: &str = "best.json";

/// `RUN/shared/seed-K`: what the variants of seed K share.
pub fn shared_dir(run: &Path, seed: u64) -> PathBuf {
    run.join("shared").join(format!("seed-{seed}"))
}

/// `RUN/shared/seed-K/random`: the random-policy rollouts.
pub fn random_dir(run: &Path, seed: u64) -> PathBuf {
    shared_dir(run, seed).join("random")
}

/// `RUN/shared/seed-K/vae-0`: V trained on the random rollouts.
pub fn shared_vae_dir(run: &Path, seed: u64) -> PathBuf {
    shared_dir(run, seed).join("vae-0")
}

/// `RUN/VARIANT/seed-K`: one variant and seed.
pub fn seed_dir(run: &Path, variant: &str, seed: u64) -> PathBuf {
    run.join(variant).join(format!("seed-{seed}"))
}

/// `SEED_DIR/models/iter-NN`: V and M of one iteration.
pub fn models_dir(seed_dir: &Path, iteration: usize) -> PathBuf {
    seed_dir.join("models").join(format!("iter-{iteration:02}"))
}

/// `SEED_DIR/rollouts/iter-NN`: the rollouts of one iteration.
pub fn rollouts_dir(seed_dir: &Path, iteration: usize) -> PathBuf {
    seed_dir
        .join("rollouts")
        .join(format!("iter-{iteration:02}"))
}

/// `ROLLOUTS_DIR/genGGGG_rIII.npz`: rollout `i` of generation `generation`.
pub fn rollout_file(rollouts_dir: &Path, generation: usize, i: usize) -> PathBuf {
    rollouts_dir.join(format!("gen{generation:04}_r{i:03}.npz"))
}

/// `SEED_DIR/best`: the best controller's rollout and parameters.
pub fn best_dir(seed_dir: &Path) -> PathBuf {
    seed_dir.join("best")
}

/// `SEED_DIR/vae`: V's pictures (`reconstructions.png`); in a models directory, V itself.
pub fn vae_dir(dir: &Path) -> PathBuf {
    dir.join("vae")
}

/// `SEED_DIR/mdrnn`: M's pictures (`predictions.png`); in a models directory, M itself.
pub fn mdrnn_dir(dir: &Path) -> PathBuf {
    dir.join("mdrnn")
}

/// `RUN/report`: the report.
pub fn report_dir(run: &Path) -> PathBuf {
    run.join("report")
}

/// Errors reading or writing a run directory; each names the file (and for metrics, the
/// 1-based line) so the user can find and fix it.
#[derive(Debug, thiserror::Error)]
pub enum RunDirError {
    /// A file or directory could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file or directory.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// A JSON file is malformed or lacks a field.
    #[error("{path}: invalid JSON: {message}")]
    Json {
        /// The file.
        path: PathBuf,
        /// The parser's message (it names the field and position).
        message: String,
    },
    /// A line of a `metrics.jsonl` is malformed or lacks a field.
    #[error("{path}:{line}: invalid metrics record: {message}")]
    MetricsLine {
        /// The metrics file.
        path: PathBuf,
        /// 1-based line number.
        line: usize,
        /// What is wrong with it.
        message: String,
    },
    /// The `[report]` section of the configuration stored with the run does not parse.
    #[error("{path}: the stored configuration: {message}")]
    Config {
        /// `run.json`.
        path: PathBuf,
        /// The parser's message, naming the key.
        message: String,
    },
}

impl RunDirError {
    /// A [`RunDirError::Io`] for `path`.
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Self::Io {
            path: path.into(),
            source,
        }
    }
}

/// Writes `bytes` to `path` whole (through [`atomicio`]), creating the parent directory.
pub fn write(path: &Path, bytes: &[u8]) -> Result<(), RunDirError> {
    atomicio::write_creating_dirs(path, bytes).map_err(|e| RunDirError::io(path, e))
}

/// Writes `value` to `path` as pretty-printed JSON, whole.
pub fn write_json_pretty<T: Serialize>(path: &Path, value: &T) -> Result<(), RunDirError> {
    let json = serde_json::to_vec_pretty(value).map_err(|e| RunDirError::Json {
        path: path.to_path_buf(),
        message: e.to_string(),
    })?;
    write(path, &json)
}

/// Writes `value` to `path` as one line of JSON, whole.
pub fn write_json<T: Serialize>(path: &Path, value: &T) -> Result<(), RunDirError> {
    let json = serde_json::to_vec(value).map_err(|e| RunDirError::Json {
        path: path.to_path_buf(),
        message: e.to_string(),
    })?;
    write(path, &json)
}

/// Reads the JSON file at `path`.
pub fn read_json<T: for<'de> Deserialize<'de>>(path: &Path) -> Result<T, RunDirError> {
    let text = std::fs::read_to_string(path).map_err(|e| RunDirError::io(path, e))?;
    serde_json::from_str(&text).map_err(|e| RunDirError::Json {
        path: path.to_path_buf(),
        message: e.to_string(),
    })
}

/// Reads the JSON file at `path`, or `None` when there is no such file.
pub fn read_json_if_exists<T: for<'de> Deserialize<'de>>(
    path: &Path,
) -> Result<Option<T>, RunDirError> {
    if path.exists() {
        read_json(path).map(Some)
    } else {
        Ok(None)
    }
}

/// Marks the model directory `dir` as finished.
pub fn mark_done(dir: &Path) -> Result<(), RunDirError> {
    write(&dir.join(DONE), b"")
}

/// Whether the model directory `dir` is marked finished.
pub fn is_done(dir: &Path) -> bool {
    dir.join(DONE).exists()
}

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

impl RunMeta {
    /// Reads `RUN/run.json`, if there is one.
    pub fn load(run: &Path) -> Result<Option<Self>, RunDirError> {
        read_json_if_exists(&run.join(RUN_JSON))
    }

    /// Writes `RUN/run.json` and `RUN/config.toml`.
    pub fn save(&self, run: &Path) -> Result<(), RunDirError> {
        write_json_pretty(&run.join(RUN_JSON), self)?;
        write(&run.join(CONFIG_TOML), self.config_toml.as_bytes())
    }

    /// The `[report]` section of the configuration the run was started with
    /// (`config_toml`; defaults for keys it does not give); `run` names the run directory
    /// in errors. The other sections are the writer's and are not read here.
    pub fn report_config(&self, run: &Path) -> Result<ReportConfig, RunDirError> {
        let bad = |message: String| RunDirError::Config {
            path: run.join(RUN_JSON),
            message,
        };
        let mut root: toml::Table = self
            .config_toml
            .parse()
            .map_err(|e: toml::de::Error| bad(e.to_string().trim_end().to_string()))?;
        match root.remove("report") {
            Some(section) => section.try_into().map_err(|e: toml::de::Error| {
                bad(format!("in [report]: {}", e.to_string().trim_end()))
            }),
            None => Ok(ReportConfig::default()),
        }
    }

    /// Pick-and-place motions per episode when the run's C chose pick and place points
    /// (`study.action_mode = "pick-place"`; `study.pick_place.motions`, 1 when not given);
    /// `None` for the study's picker moves, or when the config does not say.
    pub fn pick_place_motions(&self) -> Option<usize> {
        let root: toml::Table = self.config_toml.parse().ok()?;
        let study = root.get("study")?.as_table()?;
        (study.get("action_mode")?.as_str()? == "pick-place").then(|| {
            study
                .get("pick_place")
                .and_then(|p| p.get("motions"))
                .and_then(toml::Value::as_integer)
                .map_or(1, |m| m.max(0) as usize)
        })
    }
}

/// `RUN/oracle.json`: the scripted fold's result, image paths relative to the run directory.
/// (Fields in alphabetical order, the order the file has always had.)
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct OracleRecord {
    /// `oracle/final.png`.
    pub final_png: String,
    /// `oracle/rollout.gif`.
    pub gif: String,
    /// The oracle rollout's final normalised performance.
    pub normalized_performance: f64,
    /// The oracle rollout's return.
    #[serde(rename = "return")]
    pub return_: f64,
}

/// `RUN/cem_oracle.json`: CEM (foldenv's `cem`, `[policy.cem]`) scored by the simulator
/// itself through state save/restore, SoftGym's "dynamics oracle": what the planning
/// variant's planner reaches with a perfect model.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CemOracleRecord {
    /// `cem_oracle/final.png`.
    pub final_png: String,
    /// `cem_oracle/rollout.gif`.
    pub gif: String,
    /// Its final normalised performance.
    pub normalized_performance: f64,
    /// Its return.
    #[serde(rename = "return")]
    pub return_: f64,
    /// Env steps the planner simulated per real step.
    pub sim_steps_per_step: f64,
    /// Wall time of the episode, seconds.
    pub wall_s: f64,
}

/// `models/iter-NN/mdrnn/open_loop.json`: M's open-loop prediction errors on its held-out
/// episodes (only the step counts some episode was long enough for).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct OpenLoopRecord {
    /// Held-out episodes measured.
    pub held_out_episodes: usize,
    /// One entry per step count.
    pub errors: Vec<OpenLoopError>,
}

/// One entry of `open_loop.json`: M's open-loop prediction error `k` steps ahead (as the
/// world model measures it; fields in the order the file has always had).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct OpenLoopError {
    /// Steps predicted ahead.
    pub k: usize,
    /// Mean squared error per state dimension of M's k-step prediction.
    pub mse: f64,
    /// The same for "nothing moves" (the state k steps earlier): the baseline a useful
    /// model beats.
    pub copy_mse: f64,
    /// Mean absolute error of M's predicted reward for the k-th step.
    pub reward_mae: f64,
    /// Predictions averaged (start steps over all episodes).
    pub windows: usize,
}

impl OracleRecord {
    /// The record of a scripted fold whose pictures are in `RUN/oracle/`.
    pub fn new(return_: f64, normalized_performance: f64) -> Self {
        Self {
            final_png: format!("{ORACLE_DIR}/{FINAL_PNG}"),
            gif: format!("{ORACLE_DIR}/{ROLLOUT_GIF}"),
            normalized_performance,
            return_,
        }
    }

    /// Writes `RUN/oracle.json`.
    pub fn save(&self, run: &Path) -> Result<(), RunDirError> {
        write_json(&run.join(ORACLE_JSON), self)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn meta(config_toml: &str) -> RunMeta {
        RunMeta {
            clothwm_version: "0".into(),
            preset: "smoke".into(),
            variants: vec!["kp-only".into()],
            seeds: vec![0],
            config_toml: config_toml.into(),
            started_unix_s: 0.0,
            finished_unix_s: None,
        }
    }

    #[test]
    fn the_report_settings_are_the_stored_report_section_with_defaults_for_the_rest() {
        let run = Path::new("runs/x");
        let stored = meta("[env]\nhorizon = 16\n\n[report]\nfont_px = 30\n");
        let cfg = stored.report_config(run).unwrap();
        assert_eq!(
            cfg,
            ReportConfig {
                font_px: 30,
                ..ReportConfig::default()
            }
        );
        assert_eq!(
            meta("[env]\nhorizon = 16\n").report_config(run).unwrap(),
            ReportConfig::default()
        );
        let err = meta("[report]\nfontpx = 30\n")
            .report_config(run)
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("runs/x/run.json") && err.contains("fontpx"),
            "{err}"
        );
        let err = meta("[report\n")
            .report_config(run)
            .unwrap_err()
            .to_string();
        assert!(err.contains("runs/x/run.json"), "{err}");
    }
}
