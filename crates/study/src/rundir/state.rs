//! `state.json`: everything needed to continue a variant and seed exactly where it stopped.

use std::path::{Path, PathBuf};

use cmaes::Cmaes;
use serde::{Deserialize, Serialize};

use super::{RunDirError, STATE_JSON, read_json_if_exists, write_json};

/// Everything needed to continue a variant and seed exactly where it stopped.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct SeedState {
    /// Iteration (or loop) in progress.
    pub iteration: usize,
    /// Generations finished within it.
    pub generation_in_iteration: usize,
    /// Generations finished in total (= lines of metrics.jsonl).
    pub generations: usize,
    /// The evolution strategy (of the current run, after restarts).
    pub es: Cmaes,
    /// Restarts of the search so far (`study.max_restarts`); states written before
    /// restarts existed read as 0.
    #[serde(default)]
    pub restarts: usize,
    /// Real env steps so far, random data included.
    pub env_steps: u64,
    /// Steps inside M so far (dream and planning variants; 0 for the others).
    #[serde(default)]
    pub model_steps: u64,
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
    pub fn load(dir: &Path) -> Result<Option<Self>, RunDirError> {
        read_json_if_exists(&dir.join(STATE_JSON))
    }

    /// Writes `state.json` into `dir`, whole.
    pub fn save(&self, dir: &Path) -> Result<(), RunDirError> {
        write_json(&dir.join(STATE_JSON), self)
    }
}
