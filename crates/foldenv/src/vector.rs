//! Many ClothFold envs stepped together on rayon threads, into one batch of observations,
//! with Gymnasium's next-step autoreset: the step after an episode ends resets that env
//! instead of stepping it.
//!
//! Env `i` of a [`VecEnv`] gives exactly what a lone [`ClothFoldEnv`] gives when it is reset
//! with the same seeds ([`EpisodeSeeds`]) and stepped with the same actions: which thread
//! steps which env never changes a result.

use rayon::prelude::*;

use crate::config::EnvConfig;
use crate::env::{Action, ClothFoldEnv, EnvError, Info};
use crate::seeds::{STREAM_EPISODE, derive};

/// The seeds of one env's episodes: the seed it was last reset with for the first, then
/// seeds derived from it for each later reset that names none (an autoreset, or Gymnasium's
/// `reset()` without a seed). An env never seeded starts from 0.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct EpisodeSeeds {
    base: u64,
    episodes: u64,
}

impl EpisodeSeeds {
    /// The stream that starts with `base`.
    pub fn new(base: u64) -> Self {
        Self { base, episodes: 0 }
    }

    /// The seed of the next episode: `base` first, then `derive(base, [5, k])` for episode k.
    pub fn next_seed(&mut self) -> u64 {
        let seed = match self.episodes {
            0 => self.base,
            k => derive(self.base, &[STREAM_EPISODE, k]),
        };
        self.episodes += 1;
        seed
    }

    /// The seed for a reset that names `seed` (the stream restarts there) or none (its next).
    pub fn for_reset(&mut self, seed: Option<u64>) -> u64 {
        if let Some(s) = seed {
            *self = Self::new(s);
        }
        self.next_seed()
    }
}

/// What one env's last reset or step gave, besides its observation.
#[derive(Clone, Debug, PartialEq)]
pub struct Outcome {
    /// The reward (0 after a reset).
    pub reward: f32,
    /// Always false: the task never terminates early.
    pub terminated: bool,
    /// True when the step reached the horizon.
    pub truncated: bool,
    /// True when this call reset the env (a [`VecEnv::reset`] or an autoreset).
    pub reset: bool,
    /// The env's diagnostics after the call.
    pub info: Info,
}

/// Errors of a vector env: which env, and what went wrong there.
#[derive(Debug, thiserror::Error)]
pub enum VecEnvError {
    /// Env `index` refused its action or its reset.
    #[error("env {index}: {source}")]
    Env {
        /// The env's index in the batch.
        index: usize,
        /// What it said.
        #[source]
        source: EnvError,
    },
    /// A batch argument has the wrong length.
    #[error("{what} holds {got} values; {expected} are needed ({per_env} per env × {n} envs)")]
    Batch {
        /// Which argument.
        what: &'static str,
        /// Its length.
        got: usize,
        /// The length needed.
        expected: usize,
        /// Values per env.
        per_env: usize,
        /// Envs in the batch.
        n: usize,
    },
    /// A vector env needs at least one env.
    #[error("a vector env needs at least one env, got 0")]
    Empty,
    /// The `particles` observation is not batched.
    #[error(
        "a vector env batches keypoints and images, not particles (env.observation.mode = \"particles\"); step single envs for particles"
    )]
    Particles,
}

/// The batch buffers observations are written into: env `i`'s keypoints at
/// `keypoints[i·K..(i+1)·K]` and its image at `rgb[i·H·W·3..]`.
pub struct Batch<'a> {
    /// `n × keypoint_len` floats.
    pub keypoints: &'a mut [f32],
    /// `n × H × W × 3` bytes, when the observation mode includes images (ignored otherwise).
    pub rgb: Option<&'a mut [u8]>,
}

/// `n` ClothFold envs of one configuration, stepped in parallel.
pub struct VecEnv {
    envs: Vec<ClothFoldEnv>,
    seeds: Vec<EpisodeSeeds>,
    outcomes: Vec<Outcome>,
}

impl VecEnv {
    /// `n` envs made from `config`, each reset with seed 0 (call [`reset`](Self::reset) to seed them).
    pub fn new(config: &EnvConfig, n: usize) -> Result<Self, VecEnvError> {
        if n == 0 {
            return Err(VecEnvError::Empty);
        }
        if config.observation.mode.has_particles() {
            return Err(VecEnvError::Particles);
        }
        let envs = (0..n)
            .into_par_iter()
            .map(|index| {
                ClothFoldEnv::new(config.clone())
                    .map_err(|source| VecEnvError::Env { index, source })
            })
            .collect::<Result<Vec<_>, _>>()?;
        let outcomes = envs
            .iter()
            .map(|env| Outcome {
                reward: 0.0,
                terminated: false,
                truncated: false,
                reset: true,
                info: env.info(),
            })
            .collect();
        Ok(Self {
            seeds: vec![EpisodeSeeds::default(); n],
            envs,
            outcomes,
        })
    }

    /// Number of envs.
    pub fn len(&self) -> usize {
        self.envs.len()
    }

    /// Always false: a vector env has at least one env.
    pub fn is_empty(&self) -> bool {
        self.envs.is_empty()
    }

    /// Caps the threads each env's simulator may use per frame (0, the default: no cap, a
    /// frame's helpers join when a thread is free). Results do not depend on it.
    pub fn set_sim_threads(&mut self, max_threads: usize) {
        for env in &mut self.envs {
            env.set_sim_threads(max_threads);
        }
    }

    /// Env `i`, read-only.
    pub fn env(&self, i: usize) -> &ClothFoldEnv {
        &self.envs[i]
    }

    /// What each env's last reset or step gave.
    pub fn outcomes(&self) -> &[Outcome] {
        &self.outcomes
    }

    /// Resets every env: env `i` with `seeds[i]` when it is given (its episode seeds restart
    /// there), else with its next episode seed. Writes the first observations into `batch`.
    pub fn reset(&mut self, seeds: &[Option<u64>], batch: Batch) -> Result<(), VecEnvError> {
        self.check(seeds.len(), 1, "seeds")?;
        let plan: Vec<Option<u64>> = self
            .seeds
            .iter_mut()
            .zip(seeds)
            .map(|(stream, &seed)| Some(stream.for_reset(seed)))
            .collect();
        let actions = vec![[0.0; crate::ACTION_DIM]; self.len()];
        self.run(&actions, &plan, batch)
    }

    /// Steps env `i` with `actions[i]`, or, if its episode ended on the previous step,
    /// resets it with its next episode seed instead (the action is ignored; reward 0, not
    /// terminated or truncated). Every action is checked before any env moves: a NaN or
    /// infinite component is an error naming its env, and no env is stepped.
    pub fn step(&mut self, actions: &[Action], batch: Batch) -> Result<(), VecEnvError> {
        self.check(actions.len(), 1, "actions")?;
        for (index, (env, action)) in self.envs.iter().zip(actions).enumerate() {
            if let Err(component) = env.action_space().clip(action) {
                let source = EnvError::NonFiniteAction {
                    index: component,
                    picker: component / 4,
                    axis: ["dx", "dy", "dz", "pick"][component % 4],
                    value: action[component],
                };
                return Err(VecEnvError::Env { index, source });
            }
        }
        let plan: Vec<Option<u64>> = self
            .outcomes
            .iter()
            .zip(&mut self.seeds)
            .map(|(o, stream)| (o.terminated || o.truncated).then(|| stream.next_seed()))
            .collect();
        self.run(actions, &plan, batch)
    }

    /// Resets env `i` with `plan[i]` when it is given, else steps it with `actions[i]`, all
    /// in parallel, each writing its own part of `batch`.
    fn run(
        &mut self,
        actions: &[Action],
        plan: &[Option<u64>],
        batch: Batch,
    ) -> Result<(), VecEnvError> {
        let n = self.len();
        let k = self.envs[0].keypoint_len();
        let [h, w] = self.envs[0].image_hw();
        let has_rgb = self.envs[0].config().observation.mode.has_rgb();
        self.check(batch.keypoints.len(), k, "the keypoint batch")?;
        let rgb_chunks: Vec<Option<&mut [u8]>> = match batch.rgb {
            Some(rgb) if has_rgb => {
                self.check(rgb.len(), h * w * 3, "the image batch")?;
                rgb.chunks_exact_mut(h * w * 3).map(Some).collect()
            }
            _ => (0..n).map(|_| None).collect(),
        };
        self.envs
            .par_iter_mut()
            .zip(&mut self.outcomes)
            .zip(batch.keypoints.par_chunks_exact_mut(k))
            .zip(rgb_chunks)
            .zip(actions.par_iter().zip(plan))
            .enumerate()
            .try_for_each(|(index, ((((env, outcome), kp), rgb), (action, reset)))| {
                let result = match reset {
                    Some(seed) => env.reset(*seed).map(|(obs, info)| {
                        // The observation the reset rendered, copied: no second render.
                        kp.copy_from_slice(&obs.keypoints);
                        if let (Some(out), Some(image)) = (rgb, obs.rgb) {
                            out.copy_from_slice(&image);
                        }
                        Outcome {
                            reward: 0.0,
                            terminated: false,
                            truncated: false,
                            reset: true,
                            info,
                        }
                    }),
                    None => env.step_into(action, kp, rgb).map(|s| Outcome {
                        reward: s.reward,
                        terminated: s.terminated,
                        truncated: s.truncated,
                        reset: false,
                        info: s.info,
                    }),
                };
                *outcome = result.map_err(|source| VecEnvError::Env { index, source })?;
                Ok(())
            })
    }

    fn check(&self, got: usize, per_env: usize, what: &'static str) -> Result<(), VecEnvError> {
        let n = self.len();
        if got != n * per_env {
            return Err(VecEnvError::Batch {
                what,
                got,
                expected: n * per_env,
                per_env,
                n,
            });
        }
        Ok(())
    }
}
