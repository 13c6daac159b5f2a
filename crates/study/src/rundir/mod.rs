//! The run directory: its files and formats are [`runformat::rundir`] (re-exported here, so
//! the study and the report read and write them through one definition); this module adds
//! what only the writer keeps: the resumable [`SeedState`], and M's open-loop errors as
//! `open_loop.json` records them.

mod state;

pub use runformat::rundir::*;
pub use state::SeedState;

/// The `open_loop.json` record of M's open-loop `errors` on `held_out_episodes` held-out
/// episodes: only the step counts some episode was long enough for.
pub fn open_loop_record(held_out_episodes: usize, errors: &[OpenLoopError]) -> OpenLoopRecord {
    OpenLoopRecord {
        held_out_episodes,
        errors: errors.iter().filter(|e| e.windows > 0).copied().collect(),
    }
}
