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
//!
//! Strain is read after every physics frame as the largest |len − rest| / rest over the
//! stretch edges. Besides its maximum, a soak reports how often it is large: the fraction of
//! frames in which some edge is longer than [`SoakSettings::overstretch_ratio`] times its
//! rest length, and the [`SoakSettings::strain_quantile`] quantile of the frames' largest
//! strains (nearest rank: the smallest value that at least that fraction of the frames do
//! not exceed). One frame of a torn cloth moves the maximum; only a cloth that stays torn
//! moves these two.

use std::time::Instant;

use rayon::prelude::*;
use serde::Serialize;

use crate::config::{EnvConfig, ObservationMode};
use crate::env::{ClothFoldEnv, EnvError};
use crate::policy::{PolicyConfig, PolicyKind, make_policy};
use crate::seeds;

/// What a soak runs and how it judges strain.
#[derive(Clone, Debug, PartialEq)]
pub struct SoakSettings {
    /// Env steps in total, split evenly between the policies.
    pub total_steps: u64,
    /// The seed every episode's seed derives from (see the module docs).
    pub base_seed: u64,
    /// An edge longer than this many times its rest length is over-stretched (default 2:
    /// twice its rest length, a strain of 1).
    pub overstretch_ratio: f32,
    /// The quantile of the frames' largest strains reported (default 0.999: the 99.9th
    /// percentile). Between 0 and 1.
    pub strain_quantile: f64,
}

impl Default for SoakSettings {
    fn default() -> Self {
        Self {
            total_steps: 1_000_000,
            base_seed: 0,
            overstretch_ratio: 2.0,
            strain_quantile: 0.999,
        }
    }
}

impl SoakSettings {
    /// Describes the first setting out of range, or `None` when they can run.
    pub fn problem(&self) -> Option<String> {
        if self.total_steps == 0 {
            Some("the soak needs at least 1 env step".into())
        } else if !(self.overstretch_ratio.is_finite() && self.overstretch_ratio > 1.0) {
            Some(format!(
                "the over-stretch ratio must be a finite number above 1 (an edge longer than that many times its rest length), got {}",
                self.overstretch_ratio
            ))
        } else if !(0.0..=1.0).contains(&self.strain_quantile) {
            Some(format!(
                "the strain quantile must be between 0 and 1 (0.999 for the 99.9th percentile), got {}",
                self.strain_quantile
            ))
        } else {
            None
        }
    }

    /// The strain above which an edge is over-stretched: `overstretch_ratio − 1`.
    fn overstretch_strain(&self) -> f32 {
        self.overstretch_ratio - 1.0
    }
}

/// What a soak saw, over all steps of one policy or of all of them.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct SoakTotals {
    /// Env steps taken.
    pub steps: u64,
    /// Episodes run (the last of each policy may be shorter than the horizon).
    pub episodes: u64,
    /// Physics frames simulated (strain is read after each).
    pub frames: u64,
    /// Non-finite particle positions replaced by the previous ones (summed over every
    /// substep): 0 unless the simulation blew up.
    pub non_finite_positions: u64,
    /// Largest particle speed seen after any physics frame, m/s (the solver caps it at
    /// `solver.max_speed_mps`).
    pub max_particle_speed_mps: f32,
    /// Largest strain |len − rest| / rest of a stretch edge seen after any physics frame.
    pub max_edge_strain: f32,
    /// Fraction of frames after which some stretch edge was longer than
    /// [`SoakSettings::overstretch_ratio`] times its rest length.
    pub overstretched_frame_fraction: f64,
    /// The [`SoakSettings::strain_quantile`] quantile of the frames' largest edge strains.
    pub edge_strain_quantile: f32,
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
    /// [`SoakSettings::overstretch_ratio`]: the length over rest length of an
    /// over-stretched edge.
    pub overstretch_ratio: f32,
    /// [`SoakSettings::strain_quantile`]: the quantile `edge_strain_quantile` reports.
    pub strain_quantile: f64,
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

/// The counts behind [`SoakTotals`] while episodes are added up: every frame's largest
/// strain is kept for the quantile.
#[derive(Clone, Debug, Default)]
struct Tally {
    steps: u64,
    episodes: u64,
    non_finite_positions: u64,
    max_particle_speed_mps: f32,
    overstretched_frames: u64,
    both_holding_steps: u64,
    /// The largest edge strain after each frame, in the order simulated.
    frame_strains: Vec<f32>,
}

impl Tally {
    /// Adds `other` into `self`.
    fn add(&mut self, other: &Tally) {
        self.steps += other.steps;
        self.episodes += other.episodes;
        self.non_finite_positions += other.non_finite_positions;
        self.max_particle_speed_mps = self
            .max_particle_speed_mps
            .max(other.max_particle_speed_mps);
        self.overstretched_frames += other.overstretched_frames;
        self.both_holding_steps += other.both_holding_steps;
        self.frame_strains.extend_from_slice(&other.frame_strains);
    }

    /// The totals, fractions and quantile computed from the counts.
    fn totals(&self, quantile: f64) -> SoakTotals {
        let frames = self.frame_strains.len() as u64;
        SoakTotals {
            steps: self.steps,
            episodes: self.episodes,
            frames,
            non_finite_positions: self.non_finite_positions,
            max_particle_speed_mps: self.max_particle_speed_mps,
            max_edge_strain: self.frame_strains.iter().fold(0.0f32, |m, &s| m.max(s)),
            overstretched_frame_fraction: self.overstretched_frames as f64 / frames.max(1) as f64,
            edge_strain_quantile: nearest_rank(&self.frame_strains, quantile),
            both_holding_fraction: self.both_holding_steps as f64 / self.steps.max(1) as f64,
        }
    }
}

/// The nearest-rank `q` quantile of `values`: the smallest value with at least a fraction
/// `q` of them at or below it (the smallest value for `q = 0`, 0 for no values).
fn nearest_rank(values: &[f32], q: f64) -> f32 {
    if values.is_empty() {
        return 0.0;
    }
    let rank = ((q * values.len() as f64).ceil() as usize).clamp(1, values.len());
    let mut sorted = values.to_vec();
    *sorted.select_nth_unstable_by(rank - 1, f32::total_cmp).1
}

/// One episode's tally.
fn episode(
    env: &mut ClothFoldEnv,
    policy: PolicyKind,
    policy_config: &PolicyConfig,
    seed: u64,
    steps: usize,
    overstretch_strain: f32,
) -> Result<Tally, EnvError> {
    let mut pol = make_policy(policy, policy_config);
    let (mut obs, _) = env.reset(seed)?;
    pol.reset(seed);
    let mut tally = Tally {
        episodes: 1,
        ..Tally::default()
    };
    for _ in 0..steps {
        let action = pol.act(&obs, env);
        let step = env.step_with_frames(&action, &mut |env| {
            let sim = env.sim();
            let speed = sim
                .velocities()
                .iter()
                .fold(0.0f32, |m, v| m.max(v.length()));
            tally.max_particle_speed_mps = tally.max_particle_speed_mps.max(speed);
            let strain = sim.max_stretch_strain();
            tally.overstretched_frames += u64::from(strain > overstretch_strain);
            tally.frame_strains.push(strain);
            Ok(())
        })?;
        tally.steps += 1;
        tally.both_holding_steps += u64::from(step.info.held.iter().all(Option::is_some));
        tally.non_finite_positions = step.info.non_finite_positions;
        obs = step.obs;
    }
    Ok(tally)
}

/// Runs `settings.total_steps` env steps split between `policies` (see the module docs) on
/// the env of `env_config` with rendering off. `on_steps(n)` is called after each episode
/// with its number of steps (from any thread).
pub fn soak(
    env_config: &EnvConfig,
    policy_config: &PolicyConfig,
    policies: &[PolicyKind],
    settings: &SoakSettings,
    on_steps: &(dyn Fn(u64) + Sync),
) -> Result<SoakReport, EnvError> {
    if let Some(reason) = settings.problem() {
        return Err(EnvError::InvalidConfig {
            name: "soak",
            reason,
        });
    }
    let mut config = env_config.clone();
    config.observation.mode = ObservationMode::Keypoints;
    // Build one env up front so a bad configuration fails before any work.
    let particles = ClothFoldEnv::new(config.clone())?.sim().positions().len();
    let horizon = config.horizon as u64;
    let (total_steps, base_seed) = (settings.total_steps, settings.base_seed);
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
    let results: Vec<(usize, Tally)> = episodes
        .into_par_iter()
        .map_init(
            || ClothFoldEnv::new(config.clone()),
            |env, (p, e, steps)| -> Result<(usize, Tally), EnvError> {
                let env = env.as_mut().map_err(|e| EnvError::InvalidConfig {
                    name: "env",
                    reason: e.to_string(),
                })?;
                let seed = seeds::derive(base_seed, &[seeds::STREAM_SOAK, p, e]);
                let policy = policies[p as usize];
                let strain = settings.overstretch_strain();
                let tally = episode(env, policy, policy_config, seed, steps, strain)?;
                on_steps(tally.steps);
                Ok((p as usize, tally))
            },
        )
        .collect::<Result<_, _>>()?;
    let wall_s = start.elapsed().as_secs_f64().max(1e-9);
    let mut per_policy = vec![Tally::default(); policies.len()];
    for (p, t) in results {
        per_policy[p].add(&t);
    }
    let mut all = Tally::default();
    for t in &per_policy {
        all.add(t);
    }
    let q = settings.strain_quantile;
    Ok(SoakReport {
        particles,
        threads: rayon::current_num_threads(),
        base_seed,
        overstretch_ratio: settings.overstretch_ratio,
        strain_quantile: q,
        steps_per_s: all.steps as f64 / wall_s,
        wall_s,
        totals: all.totals(q),
        policies: policies
            .iter()
            .zip(&per_policy)
            .map(|(kind, t)| SoakPolicy {
                policy: kind.name().to_string(),
                totals: t.totals(q),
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

    fn settings(total_steps: u64, base_seed: u64) -> SoakSettings {
        SoakSettings {
            total_steps,
            base_seed,
            ..SoakSettings::default()
        }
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
            &settings(31, 5),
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
        let frames: u64 = r.policies.iter().map(|p| p.totals.frames).sum();
        assert_eq!(r.totals.frames, frames);
        assert_eq!(r.totals.non_finite_positions, 0);
        assert!(r.totals.max_particle_speed_mps > 0.0, "the cloth moved");
        assert!(r.totals.max_edge_strain > 0.0);
        assert!(r.totals.edge_strain_quantile <= r.totals.max_edge_strain);
        assert!((0.0..=1.0).contains(&r.totals.both_holding_fraction));
    }

    /// The frames' largest strains of the soak's one episode, recorded by hand.
    fn strains_by_hand(config: &EnvConfig, policy: PolicyKind, base_seed: u64) -> Vec<f32> {
        let mut config = config.clone();
        config.observation.mode = ObservationMode::Keypoints;
        let mut env = ClothFoldEnv::new(config.clone()).unwrap();
        let seed = seeds::derive(base_seed, &[seeds::STREAM_SOAK, 0, 0]);
        let mut pol = make_policy(policy, &PolicyConfig::default());
        let (mut obs, _) = env.reset(seed).unwrap();
        pol.reset(seed);
        let mut strains = Vec::new();
        for _ in 0..config.horizon {
            let action = pol.act(&obs, &env);
            obs = env
                .step_with_frames(&action, &mut |env| {
                    strains.push(env.sim().max_stretch_strain());
                    Ok(())
                })
                .unwrap()
                .obs;
        }
        strains
    }

    #[test]
    fn the_over_stretched_fraction_and_the_quantile_count_the_frames() {
        // Random actions pick and drag every few steps: the strain changes from frame to frame.
        let config = EnvConfig {
            horizon: 16,
            ..tiny()
        };
        let strains = strains_by_hand(&config, PolicyKind::Random, 4);
        let mut sorted = strains.clone();
        sorted.sort_by(f32::total_cmp);
        // A threshold between two frames' strains, so that the count is neither 0 nor all.
        let threshold = sorted[sorted.len() * 2 / 3];
        let over = strains.iter().filter(|&&s| s > threshold).count();
        assert!(over > 0 && over < strains.len(), "{sorted:?}");
        let run = |strain_quantile: f64| {
            let s = SoakSettings {
                total_steps: config.horizon as u64,
                base_seed: 4,
                overstretch_ratio: 1.0 + threshold,
                strain_quantile,
            };
            soak(
                &config,
                &PolicyConfig::default(),
                &[PolicyKind::Random],
                &s,
                &|_| {},
            )
            .unwrap()
            .totals
        };
        let t = run(0.5);
        assert_eq!(t.frames, strains.len() as u64);
        assert_eq!(
            t.overstretched_frame_fraction,
            over as f64 / strains.len() as f64
        );
        assert_eq!(t.max_edge_strain, *sorted.last().unwrap());
        // Nearest rank: the ⌈0.5 n⌉-th smallest.
        let median = sorted[(strains.len() as f64 * 0.5).ceil() as usize - 1];
        assert_eq!(t.edge_strain_quantile, median);
        assert_eq!(run(1.0).edge_strain_quantile, t.max_edge_strain);
        assert_eq!(run(0.0).edge_strain_quantile, sorted[0]);
    }

    #[test]
    fn the_nearest_rank_quantile_is_the_smallest_value_that_covers_the_fraction() {
        // 1000 strains 0.001, 0.002, ..., 1.0, shuffled: at or below 0.999 lie 999 of them.
        let mut values: Vec<f32> = (1..=1000).map(|i| i as f32 / 1000.0).collect();
        values.reverse();
        values.swap(3, 700);
        assert_eq!(nearest_rank(&values, 0.999), 0.999);
        assert_eq!(nearest_rank(&values, 0.9995), 1.0);
        assert_eq!(nearest_rank(&values, 0.5), 0.5);
        assert_eq!(nearest_rank(&values, 0.0), 0.001);
        assert_eq!(nearest_rank(&[], 0.999), 0.0);
    }

    #[test]
    fn settings_out_of_range_are_refused_before_any_work() {
        let cases = [
            (settings(0, 0), "at least 1 env step"),
            (
                SoakSettings {
                    overstretch_ratio: 1.0,
                    ..SoakSettings::default()
                },
                "above 1",
            ),
            (
                SoakSettings {
                    strain_quantile: 99.9,
                    ..SoakSettings::default()
                },
                "between 0 and 1",
            ),
        ];
        for (s, expected) in cases {
            let err = soak(
                &tiny(),
                &PolicyConfig::default(),
                &[PolicyKind::Random],
                &s,
                &|_| panic!("no episode runs"),
            )
            .unwrap_err();
            assert!(err.to_string().contains(expected), "{err}");
        }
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
                    &settings(40, seed),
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
