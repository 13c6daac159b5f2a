//! Throughput measurement of the environment (physics, and rendering once enabled).

use std::time::Instant;

use serde::Serialize;

use crate::env::{ClothFoldEnv, EnvError};
use crate::policy::{Policy, PolicyConfig, PolicyKind, make_policy};

/// Throughput of the environment on one configuration.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct EnvBench {
    /// Particles in the cloth.
    pub particles: usize,
    /// Rayon threads the physics ran on.
    pub threads: usize,
    /// Env steps timed in each run.
    pub steps: usize,
    /// Timed runs; the figures are those of the fastest (noise from other work on the
    /// machine only ever slows a run down).
    pub repeats: usize,
    /// Env steps per second of each run, in order.
    pub env_steps_per_s_runs: Vec<f64>,
    /// Policy driving the cloth while timed.
    pub policy: String,
    /// Env steps per second of wall time.
    pub env_steps_per_s: f64,
    /// Physics frames per second.
    pub frames_per_s: f64,
    /// Wall time per particle per solver substep, nanoseconds.
    pub ns_per_particle_substep: f64,
    /// Wall time per env step, milliseconds.
    pub step_ms: f64,
    /// True when the timed steps rendered the RGB observation.
    pub render: bool,
    /// Time to render the 64 × 64 observation of a mid-episode state, milliseconds.
    pub render_ms_64: f64,
    /// Time to render a 256 × 256 frame of the same state, milliseconds.
    pub render_ms_256: f64,
    /// `render_ms_64` as a fraction of a (physics-only) env step.
    pub render_fraction_of_step: f64,
    /// Particle positions the simulator found NaN or infinite (and put back) in all runs:
    /// 0 unless it blew up.
    pub non_finite_positions: u64,
}

/// Times `steps` env steps of `policy` (episodes repeat as needed) `repeats` times, each
/// run from the same reset after one untimed warm-up step, and reports the fastest run.
/// Runs on the current rayon pool.
pub fn bench_env(
    env: &mut ClothFoldEnv,
    policy: PolicyKind,
    policy_config: &PolicyConfig,
    steps: usize,
    repeats: usize,
) -> Result<EnvBench, EnvError> {
    let mut runs = Vec::with_capacity(repeats.max(1));
    for _ in 0..repeats.max(1) {
        runs.push(time_steps(env, policy, policy_config, steps)?);
    }
    let secs = runs.iter().map(|r| r.0).fold(f64::INFINITY, f64::min);
    let render_ms = |env: &mut ClothFoldEnv, size: usize| -> Result<f64, EnvError> {
        env.render_frame(size, size)?; // warm the buffers for this size
        let reps = 20;
        let t = Instant::now();
        for _ in 0..reps {
            env.render_frame(size, size)?;
        }
        Ok(t.elapsed().as_secs_f64() * 1e3 / reps as f64)
    };
    let (render_ms_64, render_ms_256) = (render_ms(env, 64)?, render_ms(env, 256)?);
    let rendered = env.config().observation.mode.has_rgb();
    let physics_step_ms = secs * 1e3 / steps as f64 - if rendered { render_ms_64 } else { 0.0 };
    let frames = (steps * env.config().action_repeat) as f64;
    let particles = env.sim().positions().len();
    let substeps = env.sim().params().solver.substeps as f64;
    Ok(EnvBench {
        particles,
        threads: rayon::current_num_threads(),
        steps,
        repeats: runs.len(),
        env_steps_per_s_runs: runs.iter().map(|r| steps as f64 / r.0).collect(),
        policy: policy.name().to_string(),
        env_steps_per_s: steps as f64 / secs,
        frames_per_s: frames / secs,
        ns_per_particle_substep: secs * 1e9 / (frames * substeps * particles as f64),
        step_ms: secs * 1e3 / steps as f64,
        render: rendered,
        render_ms_64,
        render_ms_256,
        render_fraction_of_step: render_ms_64 / physics_step_ms.max(1e-9),
        non_finite_positions: runs.iter().map(|r| r.1).sum(),
    })
}

/// Seconds of wall time for `steps` env steps of `policy` from reset seed 0, after one
/// untimed warm-up step, and the non-finite positions of those steps.
fn time_steps(
    env: &mut ClothFoldEnv,
    policy: PolicyKind,
    policy_config: &PolicyConfig,
    steps: usize,
) -> Result<(f64, u64), EnvError> {
    let mut pol: Box<dyn Policy + Send> = make_policy(policy, policy_config);
    let mut seed = 0;
    let (mut obs, _) = env.reset(seed)?;
    pol.reset(seed);
    let warm = pol.act(&obs, env);
    obs = env.step(&warm)?.obs;
    let mut non_finite = 0;
    let start = Instant::now();
    for _ in 0..steps {
        if env.steps() >= env.config().horizon {
            non_finite += env.info().non_finite_positions;
            seed += 1;
            obs = env.reset(seed)?.0;
            pol.reset(seed);
        }
        let a = pol.act(&obs, env);
        obs = env.step(&a)?.obs;
    }
    let secs = start.elapsed().as_secs_f64().max(1e-9);
    Ok((secs, non_finite + env.info().non_finite_positions))
}
