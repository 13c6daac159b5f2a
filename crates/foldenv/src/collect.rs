//! Collecting rollout datasets: many episodes of a built-in policy, in parallel, each from
//! its own derived seed so the dataset does not depend on the thread count.

use dataset::{DatasetError, DatasetWriter, Manifest, Rollout};
use rayon::prelude::*;
use serde::Serialize;

use crate::config::EnvConfig;
use crate::env::{ClothFoldEnv, EnvError};
use crate::policy::{PolicyConfig, PolicyKind, make_policy};
use crate::record::RolloutRecorder;
use crate::rollout::run_episode;
use crate::seeds;

/// Errors while collecting.
#[derive(Debug, thiserror::Error)]
pub enum CollectError {
    /// The environment failed.
    #[error(transparent)]
    Env(#[from] EnvError),
    /// Writing the dataset failed.
    #[error(transparent)]
    Dataset(#[from] DatasetError),
}

/// What a collection run produced.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct CollectSummary {
    /// Rollouts written by this run.
    pub rollouts: usize,
    /// Rollouts in the directory afterwards (more when appending).
    pub total_rollouts: usize,
    /// Env steps taken.
    pub env_steps: usize,
    /// Mean return of the rollouts written.
    pub mean_return: f64,
    /// Mean final normalised performance of the rollouts written.
    pub mean_final_normalized_performance: f64,
    /// Particle positions the simulator found NaN or infinite (and put back), summed over
    /// the rollouts written: 0 unless one blew up.
    pub non_finite_positions: u64,
    /// Fraction of the env steps after which a picker held a particle.
    pub grasp_fraction: f64,
}

/// The seed of the rollout with (global) index `index` in a dataset collected from `seed`.
pub fn rollout_seed(seed: u64, index: usize) -> u64 {
    seeds::derive(seed, &[seeds::STREAM_COLLECT, index as u64])
}

/// What [`collect`] keeps of each rollout for its summary.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, serde::Deserialize)]
pub struct RolloutStats {
    /// Sum of rewards.
    pub episode_return: f64,
    /// Normalised performance after the last step.
    pub final_normalized_performance: f32,
    /// Env steps taken.
    pub steps: usize,
    /// Non-finite particle positions put back during the rollout.
    pub non_finite_positions: u64,
    /// Env steps after which a picker held a particle.
    #[serde(default)]
    pub grasp_steps: usize,
}

/// Runs the rollout of global index `index` of a dataset of `policy` collected from `seed`
/// in `env`, and records it.
/// [`collect`] runs this for every index; a distributed collection runs it on other
/// processes, with the same result.
pub fn collect_one(
    env: &mut ClothFoldEnv,
    policy: PolicyKind,
    policy_config: &PolicyConfig,
    seed: u64,
    index: usize,
) -> Result<(Rollout, RolloutStats), EnvError> {
    let mut pol = make_policy(policy, policy_config);
    let mut recorder = RolloutRecorder::new();
    let s = run_episode(env, pol.as_mut(), rollout_seed(seed, index), &mut recorder)?;
    let stats = RolloutStats {
        episode_return: s.episode_return,
        final_normalized_performance: s.final_normalized_performance,
        steps: s.steps,
        non_finite_positions: s.non_finite_positions,
        grasp_steps: s.grasp_steps,
    };
    Ok((recorder.into_rollout(), stats))
}

/// Runs `rollouts` episodes of `policy` and writes each as `.npz` through `writer`, then the
/// manifest. `on_done` is called after each rollout is written (from any thread).
pub fn collect(
    env_config: &EnvConfig,
    policy: PolicyKind,
    policy_config: &PolicyConfig,
    rollouts: usize,
    seed: u64,
    writer: DatasetWriter,
    on_done: &(dyn Fn() + Sync),
) -> Result<CollectSummary, CollectError> {
    // Build one env up front so a bad configuration fails before any work.
    ClothFoldEnv::new(env_config.clone())?;
    let first = writer.first_index();
    let results: Vec<RolloutStats> = (0..rollouts)
        .into_par_iter()
        .map_init(
            || ClothFoldEnv::new(env_config.clone()),
            |env, i| -> Result<RolloutStats, CollectError> {
                let env = env.as_mut().map_err(|e| EnvError::InvalidConfig {
                    name: "env",
                    reason: e.to_string(),
                })?;
                let (rollout, stats) = collect_one(env, policy, policy_config, seed, first + i)?;
                writer.write(i, &rollout)?;
                on_done();
                Ok(stats)
            },
        )
        .collect::<Result<_, _>>()?;
    finish(env_config, policy, seed, writer, &results)
}

/// Writes the manifest of a collection whose rollouts (with these `results`, in index
/// order) `writer` has written, and sums them up.
pub fn finish(
    env_config: &EnvConfig,
    policy: PolicyKind,
    seed: u64,
    writer: DatasetWriter,
    results: &[RolloutStats],
) -> Result<CollectSummary, CollectError> {
    let mut manifest = Manifest::new(seed, serde_json::to_value(env_config).unwrap_or_default());
    manifest.extra = serde_json::json!({
        "policy": policy.name(),
        "seeding": "rollout i uses foldenv::collect::rollout_seed(seed, i)",
    });
    let manifest = writer.finish(manifest)?;
    let n = results.len().max(1) as f64;
    let env_steps: usize = results.iter().map(|r| r.steps).sum();
    let grasp_steps: usize = results.iter().map(|r| r.grasp_steps).sum();
    Ok(CollectSummary {
        rollouts: results.len(),
        total_rollouts: manifest.num_rollouts,
        env_steps,
        mean_return: results.iter().map(|r| r.episode_return).sum::<f64>() / n,
        mean_final_normalized_performance: results
            .iter()
            .map(|r| f64::from(r.final_normalized_performance))
            .sum::<f64>()
            / n,
        non_finite_positions: results.iter().map(|r| r.non_finite_positions).sum(),
        grasp_fraction: grasp_steps as f64 / env_steps.max(1) as f64,
    })
}
