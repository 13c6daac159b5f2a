//! The study's seeds: every model, search and rollout draws from its own stream below the
//! seed of its variant and seed, so no result depends on the order work is scheduled in.
//!
//! The top-level streams are foldenv's ([`STREAM_EVAL`], [`STREAM_MODEL`]); the sub-streams
//! of [`STREAM_MODEL`] are named here, once. Their numbers decide the results: never renumber.

use foldenv::seeds::derive;
pub use foldenv::seeds::{STREAM_EVAL, STREAM_MODEL};

/// V's initialisation and training, per iteration.
pub const MODEL_VAE: u64 = 1;
/// M's initialisation and training, per iteration.
pub const MODEL_MDRNN: u64 = 2;
/// The untrained RNN's random initialisation.
pub const MODEL_UNTRAINED_RNN: u64 = 3;
/// C's initial parameters (CMA-ES's starting mean).
pub const MODEL_CONTROLLER_INIT: u64 = 4;
/// CMA-ES's own sampling.
pub const MODEL_CMAES: u64 = 5;
/// The draw of earlier rollouts carried into each retraining set, per iteration.
pub const MODEL_CARRY_OVER: u64 = 6;
/// The k-th restart of C's search: its initial parameters and CMA-ES's sampling.
pub const MODEL_RESTART: u64 = 7;
/// M's samples in the dream, per generation and dream episode.
pub const MODEL_DREAM: u64 = 8;

/// The seed of V trained in `iteration`.
pub fn vae(seed: u64, iteration: usize) -> u64 {
    derive(seed, &[STREAM_MODEL, MODEL_VAE, iteration as u64])
}

/// The seed of M trained in `iteration`.
pub fn mdrnn(seed: u64, iteration: usize) -> u64 {
    derive(seed, &[STREAM_MODEL, MODEL_MDRNN, iteration as u64])
}

/// The seed of the untrained RNN.
pub fn untrained_rnn(seed: u64) -> u64 {
    derive(seed, &[STREAM_MODEL, MODEL_UNTRAINED_RNN])
}

/// The seed of C's initial parameters.
pub fn controller_init(seed: u64) -> u64 {
    derive(seed, &[STREAM_MODEL, MODEL_CONTROLLER_INIT])
}

/// The seed of CMA-ES.
pub fn cmaes(seed: u64) -> u64 {
    derive(seed, &[STREAM_MODEL, MODEL_CMAES])
}

/// The seeds of restart `restart` (1, 2, …) of C's search: (initial parameters, CMA-ES).
pub fn restart(seed: u64, restart: usize) -> (u64, u64) {
    let of = |part| derive(seed, &[STREAM_MODEL, MODEL_RESTART, restart as u64, part]);
    (of(0), of(1))
}

/// The seed of the carry-over draw after `iteration`.
pub fn carry_over(seed: u64, iteration: usize) -> u64 {
    derive(seed, &[STREAM_MODEL, MODEL_CARRY_OVER, iteration as u64])
}

/// The seed of M's samples in dream episode `episode` of generation `generation`.
pub fn dream(seed: u64, generation: usize, episode: usize) -> u64 {
    derive(
        seed,
        &[STREAM_MODEL, MODEL_DREAM, generation as u64, episode as u64],
    )
}

/// The episode seed of rollout `rollout` of candidate `candidate` in generation `generation`.
pub fn evaluation(seed: u64, generation: usize, candidate: usize, rollout: usize) -> u64 {
    derive(
        seed,
        &[
            STREAM_EVAL,
            generation as u64,
            candidate as u64,
            rollout as u64,
        ],
    )
}

/// The episode seed of the best controller's recorded rollout (beyond any generation's).
pub fn best_rollout(seed: u64) -> u64 {
    derive(seed, &[STREAM_EVAL, u64::MAX])
}
