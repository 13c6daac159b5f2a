//! `sweep.json`: a sweep of one config key over several values, each value a whole run
//! directory below the sweep's (`RUN/KEY=VALUE/`), so that each resumes on its own.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::{RunDirError, read_json_if_exists, write_json_pretty};

/// The sweep file's name.
pub const SWEEP_JSON: &str = "sweep.json";

/// What a sweep runs: `RUN/sweep.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SweepMeta {
    /// The dotted config key swept, e.g. `cmaes.popsize`.
    pub key: String,
    /// Its values, as given on the command line.
    pub values: Vec<String>,
    /// Preset or config file the sweep started from.
    pub preset: String,
}

impl SweepMeta {
    /// The run directory of `value`, below `sweep`.
    pub fn run_dir(&self, sweep: &Path, value: &str) -> PathBuf {
        sweep.join(format!("{}={value}", self.key))
    }

    /// Reads `sweep.json` of `sweep`, if there is one.
    pub fn load(sweep: &Path) -> Result<Option<Self>, RunDirError> {
        read_json_if_exists(&sweep.join(SWEEP_JSON))
    }

    /// Writes `sweep.json` into `sweep`.
    pub fn save(&self, sweep: &Path) -> Result<(), RunDirError> {
        write_json_pretty(&sweep.join(SWEEP_JSON), self)
    }
}
