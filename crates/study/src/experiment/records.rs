//! What a run writes as it goes: per-generation metrics (JSONL and CSV) and the resumable
//! state of each variant and seed.

use std::io::Write;
use std::path::{Path, PathBuf};

use cmaes::Cmaes;
use serde::{Deserialize, Serialize};

use super::ExperimentError;
use crate::report::run::GenerationRecord;

/// Writes `bytes` to `path` through a temporary file and a rename.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), ExperimentError> {
    let tmp = path.with_extension("tmp");
    std::fs::write(&tmp, bytes).map_err(|e| ExperimentError::io(&tmp, e))?;
    std::fs::rename(&tmp, path).map_err(|e| ExperimentError::io(path, e))
}

/// Everything needed to continue a variant and seed exactly where it stopped.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct SeedState {
    /// Iteration (or loop) in progress.
    pub iteration: usize,
    /// Generations finished within it.
    pub generation_in_iteration: usize,
    /// Generations finished in total (= lines of metrics.jsonl).
    pub generations: usize,
    /// The evolution strategy.
    pub es: Cmaes,
    /// Real env steps so far, random data included.
    pub env_steps: u64,
    /// Wall time so far, seconds.
    pub wall_s: f64,
    /// Best mean return of any candidate so far.
    pub best_return: f64,
    /// Best mean final normalised performance of any candidate so far.
    pub best_normalized_performance: f64,
    /// Parameters of the best-return candidate.
    pub best_params: Vec<f32>,
    /// Rollouts V and M train on in the current iteration.
    pub training_data: Vec<PathBuf>,
    /// Every rollout so far (random data and all iterations').
    pub all_data: Vec<PathBuf>,
    /// True once every generation is done.
    pub finished: bool,
}

impl SeedState {
    /// Reads `state.json` from `dir`, if there is one.
    pub fn load(dir: &Path) -> Result<Option<Self>, ExperimentError> {
        let path = dir.join("state.json");
        if !path.exists() {
            return Ok(None);
        }
        let text = std::fs::read_to_string(&path).map_err(|e| ExperimentError::io(&path, e))?;
        serde_json::from_str(&text)
            .map(Some)
            .map_err(|e| ExperimentError::Corrupt(path, e.to_string()))
    }

    /// Writes `state.json` into `dir` atomically.
    pub fn save(&self, dir: &Path) -> Result<(), ExperimentError> {
        let json = serde_json::to_vec(self)
            .map_err(|e| ExperimentError::Corrupt(dir.join("state.json"), e.to_string()))?;
        write_atomic(&dir.join("state.json"), &json)
    }
}

/// Keeps the first `n` lines of `path` (drops generations written after the last saved
/// state, so a resumed run neither loses nor repeats one).
pub fn truncate_lines(path: &Path, n: usize) -> Result<(), ExperimentError> {
    if !path.exists() {
        return Ok(());
    }
    let text = std::fs::read_to_string(path).map_err(|e| ExperimentError::io(path, e))?;
    let kept: String = text.split_inclusive('\n').take(n).collect();
    if kept.len() != text.len() {
        write_atomic(path, kept.as_bytes())?;
    }
    Ok(())
}

/// Appends one generation to `metrics.jsonl` and `metrics.csv` in `dir`.
pub fn append_record(dir: &Path, record: &GenerationRecord) -> Result<(), ExperimentError> {
    let jsonl = dir.join("metrics.jsonl");
    let mut line = serde_json::to_string(record)
        .map_err(|e| ExperimentError::Corrupt(jsonl.clone(), e.to_string()))?;
    line.push('\n');
    append(&jsonl, line.as_bytes())?;
    let csv = dir.join("metrics.csv");
    if !csv.exists() || record.generation == 0 {
        let header = "variant,seed,iteration,generation,mean_return,ci95_low,ci95_high,best_return,best_so_far_return,best_normalized_performance,best_so_far_normalized_performance,env_steps,wall_s,param_count,candidate_returns\n";
        write_atomic(&csv, header.as_bytes())?;
    }
    let r = record;
    let cands: Vec<String> = r.candidate_returns.iter().map(|c| format!("{c}")).collect();
    let row = format!(
        "{},{},{},{},{},{},{},{},{},{},{},{},{:.3},{},{}\n",
        r.variant,
        r.seed,
        r.iteration,
        r.generation,
        r.mean_return,
        r.ci95_low,
        r.ci95_high,
        r.best_return,
        r.best_so_far_return,
        r.best_normalized_performance,
        r.best_so_far_normalized_performance,
        r.env_steps,
        r.wall_s,
        r.param_count,
        cands.join(";")
    );
    append(&csv, row.as_bytes())
}

fn append(path: &Path, bytes: &[u8]) -> Result<(), ExperimentError> {
    let mut f = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(path)
        .map_err(|e| ExperimentError::io(path, e))?;
    f.write_all(bytes).map_err(|e| ExperimentError::io(path, e))
}
