//! A soak of the simulator: many env steps of the random policies over many seeds, watching
//! for what a blow-up leaves behind (non-finite positions replaced, particles at the speed
//! limit, edges stretched far beyond their rest length).
//!
//! The steps are split evenly between the policies, each policy's share into episodes of the
//! env's horizon (the last one cut short), and the episodes run in parallel on the current
//! rayon pool. Episode `e` of policy `p` is reset with
//! `seeds::derive(base_seed, &[seeds::STREAM_SOAK, p, e])`, so a soak is reproducible from
//! its base seed whatever the thread count. Rendering is off: the observation is the
//! keypoint vector.

use std::time::Instant;

use rayon::prelude::*;
use serde::Serialize;

use crate::config::{EnvConfig, ObservationMode};
use crate::env::{ClothFoldEnv, EnvError};
use crate::policy::{PolicyConfig, PolicyKind, make_policy};
use crate::seeds;

/// What a soak saw, over all steps of one policy or of all of them.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct SoakTotals {
    /// Env steps taken.
    pub steps: u64,
    /// Episodes run (the last of each policy may be shorter than the horizon).
    pub episodes: u64,
    /// Non-finite particle positions replaced by the previous ones (summed over every
    /// substep): 0 unless the simulation blew up.
    pub non_finite_positions: u64,
    /// Largest particle speed seen after any physics frame, m/s (the solver caps it at
    /// `solver.max_speed_mps`).
    pub max_particle_speed_mps: f32,
    /// Largest strain |len − rest| / rest of a stretch edge seen after any physics frame.
    pub max_edge_strain: f32,
    /// Fraction of env steps after which both pickers held a particle.
    pub both_holding_fraction: f64,
}

/// One policy's share of a soak.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct SoakPolicy {
    /// The policy's name.
    pub policy: String,
    /// What it saw.
    #[serde(flatten)]
    pub totals: SoakTotals,
}

/// The result of [`soak`].
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct SoakReport {
    /// Particles in the cloth.
    pub particles: usize,
    /// Rayon threads the episodes ran on.
    pub threads: usize,
    /// The base seed every episode's seed derives from.
    pub base_seed: u64,
    /// Everything together.
    #[serde(flatten)]
    pub totals: SoakTotals,
    /// Env steps per second of wall time.
    pub steps_per_s: f64,
    /// Wall time, seconds.
    pub wall_s: f64,
    /// Each policy's share, in the order given.
    pub policies: Vec<SoakPolicy>,
}

/// One episode's part of the totals; `both_holding_fraction` holds the count of steps.
fn episode(
    env: &mut ClothFoldEnv,
    policy: PolicyKind,
    policy_config: &PolicyConfig,
    seed: u64,
    steps: usize,
) -> Result<SoakTotals, EnvError> {
    let mut pol = make_policy(policy, policy_config);
    let (mut obs, _) = env.reset(seed)?;
    pol.reset(seed);
    let mut totals = SoakTotals {
        episodes: 1,
        ..SoakTotals::default()
    };
    let mut both_holding = 0u64;
    for _ in 0..steps {
        let action = pol.act(&obs, env);
        let step = env.step_with_frames(&action, &mut |env| {
            let sim = env.sim();
            let speed = sim
                .velocities()
                .iter()
                .fold(0.0f32, |m, v| m.max(v.length()));
            totals.max_particle_speed_mps = totals.max_particle_speed_mps.max(speed);
            totals.max_edge_strain = totals.max_edge_strain.max(sim.max_stretch_strain());
            Ok(())
        })?;
        totals.steps += 1;
        both_holding += u64::from(step.info.held.iter().all(Option::is_some));
        totals.non_finite_positions = step.info.non_finite_positions;
        obs = step.obs;
    }
    totals.both_holding_fraction = both_holding as f64;
    Ok(totals)
}

/// Adds `b` into `a` (`both_holding_fraction` as a count of steps).
fn merge(mut a: SoakTotals, b: &SoakTotals) -> SoakTotals {
    a.steps += b.steps;
    a.episodes += b.episodes;
    a.non_finite_positions += b.non_finite_positions;
    a.max_particle_speed_mps = a.max_particle_speed_mps.max(b.max_particle_speed_mps);
    a.max_edge_strain = a.max_edge_strain.max(b.max_edge_strain);
    a.both_holding_fraction += b.both_holding_fraction;
    a
}

/// Turns the count of both-holding steps into a fraction of the steps.
fn finished(mut t: SoakTotals) -> SoakTotals {
    t.both_holding_fraction /= t.steps.max(1) as f64;
    t
}

/// Runs `total_steps` env steps split between `policies` (see the module docs) on the env of
/// `env_config` with rendering off. `on_steps(n)` is called after each episode with its
/// number of steps (from any thread).
pub fn soak(
    env_config: &EnvConfig,
    policy_config: &PolicyConfig,
    policies: &[PolicyKind],
    total_steps: u64,
    base_seed: u64,
    on_steps: &(dyn Fn(u64) + Sync),
) -> Result<SoakReport, EnvError> {
    let mut config = env_config.clone();
    config.observation.mode = ObservationMode::Keypoints;
    // Build one env up front so a bad configuration fails before any work.
    let particles = ClothFoldEnv::new(config.clone())?.sim().positions().len();
    let horizon = config.horizon as u64;
    // (policy index, episode index, steps) of every episode.
    let mut episodes = Vec::new();
    let n = policies.len().max(1) as u64;
    for p in 0..policies.len() as u64 {
        let share = total_steps / n + u64::from(p < total_steps % n);
        for e in 0..share.div_ceil(horizon) {
            episodes.push((p, e, (share - e * horizon).min(horizon) as usize));
        }
    }
    let start = Instant::now();
    let results: Vec<(usize, SoakTotals)> = episodes
        .into_par_iter()
        .map_init(
            || ClothFoldEnv::new(config.clone()),
            |env, (p, e, steps)| -> Result<(usize, SoakTotals), EnvError> {
                let env = env.as_mut().map_err(|e| EnvError::InvalidConfig {
                    name: "env",
                    reason: e.to_string(),
                })?;
                let seed = seeds::derive(base_seed, &[seeds::STREAM_SOAK, p, e]);
                let policy = policies[p as usize];
                let totals = episode(env, policy, policy_config, seed, steps)?;
                on_steps(totals.steps);
                Ok((p as usize, totals))
            },
        )
        .collect::<Result<_, _>>()?;
    let wall_s = start.elapsed().as_secs_f64().max(1e-9);
    let mut per_policy = vec![SoakTotals::default(); policies.len()];
    for (p, t) in &results {
        per_policy[*p] = merge(std::mem::take(&mut per_policy[*p]), t);
    }
    let all = per_policy.iter().fold(SoakTotals::default(), merge);
    Ok(SoakReport {
        particles,
        threads: rayon::current_num_threads(),
        base_seed,
        steps_per_s: all.steps as f64 / wall_s,
        wall_s,
        totals: finished(all),
        policies: policies
            .iter()
            .zip(per_policy)
            .map(|(kind, t)| SoakPolicy {
                policy: kind.name().to_string(),
                totals: finished(t),
            })
            .collect(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A 9 × 6 cloth with short episodes: a soak small enough for a test.
    fn tiny() -> EnvConfig {
        let mut c = EnvConfig::default();
        c.sim.cloth.spacing_m = 0.075;
        c.horizon = 7;
        c
    }

    #[test]
    fn steps_are_split_between_policies_into_episodes_of_the_horizon() {
        let policies = [PolicyKind::Random, PolicyKind::Brownian];
        let counted = std::sync::atomic::AtomicU64::new(0);
        let on_steps = |n| {
            counted.fetch_add(n, std::sync::atomic::Ordering::Relaxed);
        };
        let r = soak(
            &tiny(),
            &PolicyConfig::default(),
            &policies,
            31,
            5,
            &on_steps,
        )
        .unwrap();
        assert_eq!(r.totals.steps, 31);
        assert_eq!(counted.into_inner(), 31, "every step reported");
        // 16 random steps: 7 + 7 + 2; 15 brownian: 7 + 7 + 1.
        let shares: Vec<(u64, u64)> = r
            .policies
            .iter()
            .map(|p| (p.totals.steps, p.totals.episodes))
            .collect();
        assert_eq!(shares, [(16, 3), (15, 3)]);
        assert_eq!(r.totals.episodes, 6);
        assert_eq!(r.totals.non_finite_positions, 0);
        assert!(r.totals.max_particle_speed_mps > 0.0, "the cloth moved");
        assert!(r.totals.max_edge_strain > 0.0);
        assert!((0.0..=1.0).contains(&r.totals.both_holding_fraction));
    }

    #[test]
    fn a_soak_is_reproducible_from_its_base_seed_on_any_thread_count() {
        let run = |threads: usize, seed: u64| {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            pool.install(|| {
                soak(
                    &tiny(),
                    &PolicyConfig::default(),
                    &[PolicyKind::Brownian],
                    40,
                    seed,
                    &|_| {},
                )
                .unwrap()
                .totals
            })
        };
        let one = run(1, 9);
        assert_eq!(one, run(3, 9));
        assert_ne!(one, run(1, 10), "another base seed, other episodes");
    }
}
