//! Model-predictive control by the cross-entropy method (CEM): before every env step,
//! [`Cem::plan`] samples action sequences of a few steps from a diagonal Gaussian, scores
//! them with a model of the task, refits the Gaussian to the best of them a few times, and
//! returns the first action of the best sequence found; the rest of that sequence, shifted
//! by one step, is where the next step's search starts.
//!
//! What scores a sequence is the caller's: [`CemOraclePolicy`] uses the simulator itself
//! through [`ClothFoldEnv::state`] / [`ClothFoldEnv::restore`] (SoftGym's "dynamics oracle",
//! the ceiling of a learned model with this planner); the study's planning variants
//! (`kp-plan`, `rgb-plan`) roll their MDN-RNN forward instead.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::env::{ACTION_DIM, Action, ClothFoldEnv, EnvState, Observation};
use crate::policy::Policy;
use crate::seeds::{STREAM_PLAN, derive};

/// The planner's settings (`[policy.cem]`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CemConfig {
    /// Env steps each sequence plans ahead (cut to the steps left in the episode).
    /// Default 10.
    pub horizon: usize,
    /// Sequences scored per refit. Default 32.
    pub population: usize,
    /// Best sequences the Gaussian is refitted to. Default 4.
    pub elites: usize,
    /// Refits per env step. Default 3.
    pub iterations: usize,
    /// Standard deviation of every action component at the start of each step's search
    /// (actions lie in [−1, 1]). Default 0.5.
    pub init_std: f32,
    /// Floor of the standard deviations while refitting. Default 0.05.
    pub min_std: f32,
    /// Weight of the old mean and standard deviation in each refit (0: the elites' own).
    /// Default 0.1.
    pub momentum: f32,
    /// Seed of the samples; each env step draws from `(seed, episode seed, step)`.
    /// Default 0.
    pub seed: u64,
}

impl Default for CemConfig {
    fn default() -> Self {
        Self {
            horizon: 10,
            population: 32,
            elites: 4,
            iterations: 3,
            init_std: 0.5,
            min_std: 0.05,
            momentum: 0.1,
            seed: 0,
        }
    }
}

impl CemConfig {
    /// Checks every value is in range; the error names the key.
    pub fn validate(&self) -> Result<(), String> {
        if self.horizon == 0 || self.population == 0 || self.iterations == 0 {
            return Err("policy.cem: horizon, population and iterations must be at least 1".into());
        }
        if self.elites == 0 || self.elites > self.population {
            return Err(format!(
                "policy.cem.elites must be between 1 and the population ({}), got {}",
                self.population, self.elites
            ));
        }
        let finite_nonneg = |v: f32| v.is_finite() && v >= 0.0;
        if !(finite_nonneg(self.init_std) && finite_nonneg(self.min_std)) {
            return Err("policy.cem: init_std and min_std must be finite and >= 0".into());
        }
        if !(0.0..1.0).contains(&self.momentum) {
            return Err(format!(
                "policy.cem.momentum must be in [0, 1), got {}",
                self.momentum
            ));
        }
        Ok(())
    }

    /// Model steps one plan costs at a planning horizon of `h`.
    pub fn model_steps(&self, h: usize) -> u64 {
        (self.iterations * self.population * h) as u64
    }

    /// Model steps the plans of a whole episode of `episode_steps` env steps cost (each
    /// plan's horizon cut to the steps left).
    pub fn episode_model_steps(&self, episode_steps: usize) -> u64 {
        (0..episode_steps)
            .map(|t| self.model_steps(self.horizon.min(episode_steps - t)))
            .sum()
    }
}

/// What one [`Cem::plan`] did.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PlanStats {
    /// Score of the sequence whose first action was returned.
    pub best_score: f64,
    /// Steps the model was asked to take (sequences × their length).
    pub model_steps: u64,
}

/// The planner: its settings and the sequence the next step's search starts from.
#[derive(Clone, Debug)]
pub struct Cem {
    config: CemConfig,
    /// `horizon × ACTION_DIM`: the plan left over from the last step, shifted.
    mean: Vec<f32>,
}

impl Cem {
    /// A planner with `config` (checked), starting from the zero plan.
    pub fn new(config: CemConfig) -> Result<Self, String> {
        config.validate()?;
        let mean = vec![0.0; config.horizon * ACTION_DIM];
        Ok(Self { config, mean })
    }

    /// The settings.
    pub fn config(&self) -> &CemConfig {
        &self.config
    }

    /// Forgets the last plan (at the start of an episode).
    pub fn reset(&mut self) {
        self.mean.fill(0.0);
    }

    /// Plans the next action with `steps_left` env steps left in the episode; `stream`
    /// (the episode's seed and step) seeds the samples. `score(sequences, h)` gets `n`
    /// sequences of `h` actions, row-major `n × h × ACTION_DIM`, and returns their `n`
    /// scores (higher is better; a non-finite score counts as the worst).
    pub fn plan<E>(
        &mut self,
        steps_left: usize,
        stream: [u64; 2],
        mut score: impl FnMut(&[f32], usize) -> Result<Vec<f64>, E>,
    ) -> Result<(Action, PlanStats), E> {
        let c = &self.config;
        let h = c.horizon.min(steps_left).max(1);
        let len = h * ACTION_DIM;
        let mut rng =
            ChaCha8Rng::seed_from_u64(derive(c.seed, &[STREAM_PLAN, stream[0], stream[1]]));
        let mut mean = self.mean[..len].to_vec();
        let mut std = vec![c.init_std; len];
        let mut best: (f64, Vec<f32>) = (f64::NEG_INFINITY, mean.clone());
        let mut model_steps = 0;
        let mut samples = vec![0.0f32; c.population * len];
        for it in 0..c.iterations {
            for (i, seq) in samples.chunks_exact_mut(len).enumerate() {
                // The first sequence of a step is the plan it starts from, unperturbed, so
                // a step never does worse (by the model) than carrying the last plan on.
                let exact = it == 0 && i == 0;
                for ((s, m), sd) in seq.iter_mut().zip(&mean).zip(&std) {
                    let eps: f32 = if exact {
                        0.0
                    } else {
                        StandardNormal.sample(&mut rng)
                    };
                    *s = (m + sd * eps).clamp(-1.0, 1.0);
                }
            }
            let scores: Vec<f64> = score(&samples, h)?
                .into_iter()
                .map(|s| if s.is_finite() { s } else { f64::NEG_INFINITY })
                .collect();
            assert_eq!(scores.len(), c.population, "one score per sequence");
            model_steps += (c.population * h) as u64;
            let mut order: Vec<usize> = (0..c.population).collect();
            order.sort_by(|&a, &b| scores[b].total_cmp(&scores[a]).then(a.cmp(&b)));
            if scores[order[0]] > best.0 || best.0 == f64::NEG_INFINITY && it == 0 {
                best = (
                    scores[order[0]],
                    samples[order[0] * len..(order[0] + 1) * len].to_vec(),
                );
            }
            let elites = &order[..c.elites];
            for d in 0..len {
                let k = c.elites as f32;
                let m = elites.iter().map(|&e| samples[e * len + d]).sum::<f32>() / k;
                let var = elites
                    .iter()
                    .map(|&e| (samples[e * len + d] - m).powi(2))
                    .sum::<f32>()
                    / k;
                mean[d] = c.momentum * mean[d] + (1.0 - c.momentum) * m;
                std[d] = (c.momentum * std[d] + (1.0 - c.momentum) * var.sqrt()).max(c.min_std);
            }
        }
        let (best_score, seq) = best;
        let action: Action = seq[..ACTION_DIM].try_into().expect("one action");
        // The next step starts from the rest of the plan, then zeros.
        self.mean.fill(0.0);
        self.mean[..len - ACTION_DIM].copy_from_slice(&seq[ACTION_DIM..]);
        Ok((
            action,
            PlanStats {
                best_score,
                model_steps,
            },
        ))
    }
}

/// SoftGym's "dynamics oracle": CEM that scores each sequence by running it in the
/// simulator from the current state (the sum of its rewards), one scratch env per
/// sequence, in parallel. Replans every step.
pub struct CemOraclePolicy {
    cem: Cem,
    scratch: Vec<ClothFoldEnv>,
    episode_seed: u64,
    sim_steps: u64,
    real_steps: u64,
}

impl CemOraclePolicy {
    /// The oracle with `config` (checked).
    pub fn new(config: CemConfig) -> Result<Self, String> {
        Ok(Self {
            cem: Cem::new(config)?,
            scratch: Vec::new(),
            episode_seed: 0,
            sim_steps: 0,
            real_steps: 0,
        })
    }

    /// Env steps simulated while planning, since the policy was made.
    pub fn sim_steps(&self) -> u64 {
        self.sim_steps
    }

    /// Actions returned (real env steps), since the policy was made.
    pub fn real_steps(&self) -> u64 {
        self.real_steps
    }

    /// One scratch env per sequence, with `env`'s configuration (built on first use and
    /// whenever the configuration changes), each simulating on one thread: the sequences
    /// run in parallel instead.
    fn prepare_scratch(&mut self, env: &ClothFoldEnv) -> bool {
        let n = self.cem.config().population;
        if self
            .scratch
            .first()
            .is_some_and(|e| e.config() != env.config())
        {
            self.scratch.clear();
        }
        while self.scratch.len() < n {
            let Ok(mut e) = ClothFoldEnv::new(env.config().clone()) else {
                return false;
            };
            e.set_sim_threads(1);
            self.scratch.push(e);
        }
        true
    }
}

/// Each sequence's sum of rewards from `state`, in the scratch envs; a sequence the
/// simulator refuses scores −∞.
fn simulate_sequences(
    scratch: &mut [ClothFoldEnv],
    state: &EnvState,
    seqs: &[f32],
    h: usize,
) -> Vec<f64> {
    seqs.par_chunks_exact(h * ACTION_DIM)
        .zip(scratch.par_iter_mut())
        .map(|(seq, env)| {
            if env.restore(state).is_err() {
                return f64::NEG_INFINITY;
            }
            let mut total = 0.0;
            for a in seq.chunks_exact(ACTION_DIM) {
                let action: Action = a.try_into().expect("ACTION_DIM chunk");
                match env.simulate(&action) {
                    Ok((r, _)) => total += f64::from(r),
                    Err(_) => return f64::NEG_INFINITY,
                }
            }
            total
        })
        .collect()
}

impl Policy for CemOraclePolicy {
    fn reset(&mut self, seed: u64) {
        self.cem.reset();
        self.episode_seed = seed;
    }

    fn act(&mut self, _obs: &Observation, env: &ClothFoldEnv) -> Action {
        let steps_left = env.config().horizon.saturating_sub(env.steps());
        if steps_left == 0 || !self.prepare_scratch(env) {
            return [0.0; ACTION_DIM];
        }
        let state = env.state();
        let scratch = &mut self.scratch;
        let planned = self.cem.plan(
            steps_left,
            [self.episode_seed, env.steps() as u64],
            |seqs, h| {
                Ok::<_, std::convert::Infallible>(simulate_sequences(scratch, &state, seqs, h))
            },
        );
        let (action, stats) = match planned {
            Ok(p) => p,
            Err(never) => match never {},
        };
        self.sim_steps += stats.model_steps;
        self.real_steps += 1;
        action
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A quadratic "model": the score of a sequence is minus its squared distance from a
    /// target sequence whose actions are all `target`.
    fn quadratic(target: f32) -> impl FnMut(&[f32], usize) -> Result<Vec<f64>, ()> {
        move |seqs, h| {
            Ok(seqs
                .chunks_exact(h * ACTION_DIM)
                .map(|s| -s.iter().map(|v| f64::from(v - target).powi(2)).sum::<f64>())
                .collect())
        }
    }

    #[test]
    fn finds_the_best_sequence_of_a_quadratic_model() {
        let config = CemConfig {
            horizon: 2,
            iterations: 8,
            population: 64,
            elites: 8,
            ..CemConfig::default()
        };
        let mut cem = Cem::new(config).unwrap();
        let (action, stats) = cem.plan(100, [0, 0], quadratic(0.6)).unwrap();
        let off = |a: &Action| a.iter().map(|v| (v - 0.6).abs()).sum::<f32>() / 8.0;
        assert!(off(&action) < 0.15, "{action:?}");
        assert_eq!(stats.model_steps, 8 * 64 * 2);
        // Its first sequence (the zero plan) scored −(0.6² · 16) = −5.76; refitting must
        // beat that by far.
        assert!(stats.best_score > -0.3, "{}", stats.best_score);
        // The rest of the plan is where the next step starts: near the target already.
        let (next, _) = cem.plan(100, [0, 1], quadratic(0.6)).unwrap();
        assert!(off(&next) < 0.15, "{next:?}");
    }

    #[test]
    fn plans_no_further_than_the_episode_and_is_seeded() {
        let mut lengths = Vec::new();
        let mut cem = Cem::new(CemConfig::default()).unwrap();
        let (a, _) = cem
            .plan(3, [7, 1], |seqs, h| {
                lengths.push(h);
                quadratic(-0.3)(seqs, h)
            })
            .unwrap();
        assert_eq!(lengths, [3, 3, 3]);
        let c = CemConfig::default();
        // Horizon 10 in a 12-step episode: three full plans, then 9, 8, ..., 1 steps left.
        assert_eq!(c.episode_model_steps(12), 3 * 32 * (3 * 10 + 45));
        let mut again = Cem::new(CemConfig::default()).unwrap();
        assert_eq!(again.plan(3, [7, 1], quadratic(-0.3)).unwrap().0, a);
        let mut other = Cem::new(CemConfig::default()).unwrap();
        assert_ne!(other.plan(3, [8, 1], quadratic(-0.3)).unwrap().0, a);
    }

    #[test]
    fn bad_settings_name_their_key() {
        let bad = CemConfig {
            elites: 40,
            ..CemConfig::default()
        };
        assert!(Cem::new(bad).unwrap_err().contains("elites"));
        let bad = CemConfig {
            momentum: 1.0,
            ..CemConfig::default()
        };
        assert!(Cem::new(bad).unwrap_err().contains("momentum"));
    }
}
