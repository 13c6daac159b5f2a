//! Running one episode of a policy and summarising it.

use serde::Serialize;

use crate::env::{ClothFoldEnv, EnvError};
use crate::policy::Policy;
use crate::record::Recorder;

/// What one episode achieved.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct EpisodeSummary {
    /// Env steps taken.
    pub steps: usize,
    /// Sum of rewards.
    #[serde(rename = "return")]
    pub episode_return: f64,
    /// Performance after the last step.
    pub final_performance: f32,
    /// Normalised performance after the last step.
    pub final_normalized_performance: f32,
    /// Best normalised performance reached at any step.
    pub max_normalized_performance: f32,
    /// FNV-1a hash of the final particle positions, hex.
    pub state_hash: String,
    /// Particle positions the simulator found NaN or infinite (and put back) in the
    /// episode: 0 unless it blew up.
    pub non_finite_positions: u64,
    /// Env steps after which a picker held a particle: what a learned model of the cloth
    /// sees of grasping (the study's uniform random policy grasps on few).
    pub grasp_steps: usize,
}

/// Resets `env` with `seed`, runs `policy` to the horizon and summarises the episode.
/// `recorder` watches every step (and every frame, if it asks to).
pub fn run_episode(
    env: &mut ClothFoldEnv,
    policy: &mut dyn Policy,
    seed: u64,
    recorder: &mut dyn Recorder,
) -> Result<EpisodeSummary, EnvError> {
    let (mut obs, info) = env.reset(seed)?;
    policy.reset(seed);
    recorder.on_reset(env, &obs)?;
    let per_frame = recorder.wants_frames();
    let mut summary = EpisodeSummary {
        steps: 0,
        episode_return: 0.0,
        final_performance: info.performance,
        final_normalized_performance: info.normalized_performance,
        max_normalized_performance: info.normalized_performance,
        state_hash: String::new(),
        non_finite_positions: 0,
        grasp_steps: 0,
    };
    loop {
        let action = policy.act(&obs, env);
        let step = if per_frame {
            env.step_with_frames(&action, &mut |env| recorder.on_frame(env))?
        } else {
            env.step(&action)?
        };
        recorder.on_step(env, &action, &step)?;
        obs = step.obs;
        summary.steps += 1;
        summary.grasp_steps += usize::from(step.info.held.iter().any(Option::is_some));
        summary.episode_return += f64::from(step.reward);
        summary.final_performance = step.info.performance;
        summary.final_normalized_performance = step.info.normalized_performance;
        summary.max_normalized_performance = summary
            .max_normalized_performance
            .max(step.info.normalized_performance);
        if step.terminated || step.truncated {
            break;
        }
    }
    summary.state_hash = format!("{:016x}", env.sim().state_hash());
    summary.non_finite_positions = env.info().non_finite_positions;
    Ok(summary)
}
