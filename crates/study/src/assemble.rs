//! Putting an agent together: V, M and C from a (state, memory) pair, and the fresh search
//! state (C's initial parameters and CMA-ES) that trains C. The experiment and every
//! `clothwm train` command build their agents here, so a model trained on its own is the
//! one the study trains with the same config and seed.

use cmaes::Cmaes;
use foldenv::EnvConfig;
use foldenv::config::ObservationMode;
use worldmodel::{MdrnnCell, MdrnnConfig};

use crate::config::Config;
use crate::experiment::ExperimentError;
use crate::experiment::agent::{Actuation, Brain, Memory, Perception};
use crate::rundir::SeedState;
use crate::seeds;

/// The memory asked for, before it is built.
pub enum MemoryPart {
    /// No memory.
    None,
    /// An MDN-RNN at its seeded random initialisation (the config's architecture).
    Untrained,
    /// A trained (or loaded) MDN-RNN, as a step-by-step cell.
    Trained(MdrnnCell),
}

/// V, M and C's architecture: one agent.
pub struct Models {
    /// V.
    pub perception: Perception,
    /// M.
    pub memory: Memory,
    /// C's architecture.
    pub brain: Brain,
    /// How C's outputs become actions (`study.action_mode`).
    pub actuation: Actuation,
}

/// M's configuration for states of dimension `state_dim` (the config's M with the state and
/// action sizes filled in).
pub fn mdrnn_config_for(mdrnn: &MdrnnConfig, state_dim: usize) -> MdrnnConfig {
    let mut c = mdrnn.clone();
    c.latent_dim = state_dim;
    c.action_dim = foldenv::ACTION_DIM;
    c
}

impl Models {
    /// The agent of `seed` on `perception` with `memory`: an untrained memory is the
    /// config's MDN-RNN at the seed's initialisation; C is the CNN on pixels, else linear on
    /// [z, h] (on z alone where h cannot matter: [`Actuation::reads_memory`]).
    pub fn assemble(
        config: &Config,
        seed: u64,
        perception: Perception,
        memory: MemoryPart,
    ) -> Result<Self, ExperimentError> {
        let zd = perception.state_dim();
        let memory = match memory {
            MemoryPart::None => Memory::None,
            MemoryPart::Untrained => Memory::Rnn(MdrnnCell::untrained(
                mdrnn_config_for(&config.mdrnn, zd).arch(),
                seeds::untrained_rnn(seed),
            )?),
            MemoryPart::Trained(cell) => Memory::Rnn(cell),
        };
        let actuation = Actuation::of(config);
        let brain = Self::brain_for(config, &perception, &memory, &actuation);
        Ok(Self {
            perception,
            memory,
            brain,
            actuation,
        })
    }

    /// C for `perception` and `memory` acting through `actuation`: the CNN on pixels, else
    /// linear on z, and on h too where h can matter ([`Actuation::reads_memory`]). Weights
    /// that multiply a constant zero would only widen C's search (past
    /// `cmaes.separable_above_dim`, to a diagonal covariance), so they are left out.
    fn brain_for(
        config: &Config,
        perception: &Perception,
        memory: &Memory,
        actuation: &Actuation,
    ) -> Brain {
        match perception {
            Perception::Pixels => Brain::Cnn(config.cnn.clone()),
            _ => {
                let hd = if actuation.reads_memory() {
                    memory.hidden_dim()
                } else {
                    0
                };
                Brain::Linear {
                    input_dim: perception.state_dim() + hd,
                }
            }
        }
    }

    /// The same agent acting through `actuation` instead, C's inputs chosen for it (the
    /// dream and the planner act one env step at a time).
    pub fn with_actuation(mut self, config: &Config, actuation: Actuation) -> Self {
        self.brain = Self::brain_for(config, &self.perception, &self.memory, &actuation);
        self.actuation = actuation;
        self
    }

    /// The config's env with the observations this agent reads (images only when V or C
    /// needs them).
    pub fn env_config(&self, config: &Config) -> EnvConfig {
        let mut env = config.env.clone();
        env.observation.mode = if self.perception.needs_rgb() {
            ObservationMode::Both
        } else {
            ObservationMode::Keypoints
        };
        env
    }

    /// C's initial standard deviations relative to σ0 (CMA-ES's initial covariance
    /// diagonal): `state_scale` and `memory_scale` for the linear controller's weights on
    /// z and on h, 1 for its biases and every CNN parameter (see `study.state_sigma_scale`
    /// and `study.memory_sigma_scale`).
    pub fn initial_stds(&self, state_scale: f64, memory_scale: f64) -> Vec<f64> {
        match self.brain {
            Brain::Linear { input_dim } => {
                let zd = self.perception.state_dim();
                let row = (0..input_dim).map(|i| if i < zd { state_scale } else { memory_scale });
                let weights = (0..foldenv::ACTION_DIM).flat_map(|_| row.clone());
                weights
                    .chain(std::iter::repeat_n(1.0, foldenv::ACTION_DIM))
                    .collect()
            }
            Brain::Cnn(_) => vec![1.0; self.brain.num_params().unwrap_or(0)],
        }
    }

    /// C's initial parameters for the search seeded `seed`: the network's seeded random
    /// initialisation, the linear controller's times `init_scale` (see
    /// `study.controller_init_scale`).
    pub fn initial_params(&self, seed: u64, init_scale: f64) -> Result<Vec<f64>, ExperimentError> {
        let scale = match self.brain {
            Brain::Linear { .. } => init_scale,
            Brain::Cnn(_) => 1.0,
        };
        Ok(self
            .brain
            .initial_params(seed)?
            .into_iter()
            .map(|v| f64::from(v) * scale)
            .collect())
    }

    /// The search state before the first generation: C's seeded initial parameters as
    /// CMA-ES's mean (and the best so far), CMA-ES seeded from `seed`, with `popsize`
    /// overriding the config's; nothing run yet.
    pub fn fresh_state(
        &self,
        config: &Config,
        seed: u64,
        popsize: Option<usize>,
    ) -> Result<SeedState, ExperimentError> {
        let x0 = self.initial_params(
            seeds::controller_init(seed),
            config.study.controller_init_scale,
        )?;
        let mut cma = config.cmaes.clone();
        cma.seed = seeds::cmaes(seed);
        cma.popsize = popsize.or(cma.popsize);
        let stds = self.initial_stds(
            config.study.state_sigma_scale,
            config.study.memory_sigma_scale,
        );
        Ok(SeedState {
            iteration: 0,
            generation_in_iteration: 0,
            generations: 0,
            es: Cmaes::with_stds(&x0, &stds, cma)?,
            restarts: 0,
            env_steps: 0,
            model_steps: 0,
            wall_s: 0.0,
            best_return: f64::NEG_INFINITY,
            best_normalized_performance: f64::NEG_INFINITY,
            best_params: x0.iter().map(|&v| v as f32).collect(),
            training_data: Vec::new(),
            all_data: Vec::new(),
            finished: false,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::experiment::{Search, restart_if_stopped};
    use worldmodel::Standardizer;

    const STATE_DIM: usize = 3;

    fn keypoint_models(config: &Config, memory: MemoryPart) -> Models {
        let standardizer = Standardizer {
            mean: vec![0.0; STATE_DIM],
            std: vec![1.0; STATE_DIM],
        };
        Models::assemble(config, 0, Perception::Keypoints(standardizer), memory).unwrap()
    }

    #[test]
    fn the_weights_on_z_and_on_h_get_their_own_scales_and_the_biases_sigma0() {
        let mut config = Config::default();
        config.study.state_sigma_scale = 0.3;
        config.study.memory_sigma_scale = 0.1;
        config.cmaes.sigma0 = 0.5;
        let models = keypoint_models(&config, MemoryPart::Untrained);
        let hidden = models.memory.hidden_dim();
        assert!(hidden > 0);
        let stds = models.initial_stds(0.3, 0.1);
        let input = STATE_DIM + hidden;
        assert_eq!(stds.len(), models.brain.num_params().unwrap());
        assert_eq!(
            stds.len(),
            input * foldenv::ACTION_DIM + foldenv::ACTION_DIM
        );
        for (i, &s) in stds.iter().enumerate() {
            let expected = match i {
                i if i >= input * foldenv::ACTION_DIM => 1.0,
                i if i % input < STATE_DIM => 0.3,
                _ => 0.1,
            };
            assert_eq!(s, expected, "parameter {i}");
        }
        let state = models.fresh_state(&config, 0, None).unwrap();
        for (got, s) in state.es.coordinate_std().iter().zip(&stds) {
            assert!((got - 0.5 * s).abs() < 1e-15);
        }
        let no_memory = keypoint_models(&config, MemoryPart::None);
        assert!(no_memory.initial_stds(1.0, 0.1).iter().all(|&s| s == 1.0));
    }

    #[test]
    fn c_reads_h_only_where_it_can_differ_from_ms_initial_state() {
        let weights = |input: usize| (input + 1) * foldenv::ACTION_DIM;
        let mut config = Config::default();
        let hidden = keypoint_models(&config, MemoryPart::Untrained)
            .memory
            .hidden_dim();
        let params =
            |config: &Config, memory| keypoint_models(config, memory).brain.num_params().unwrap();
        // The study's picker actions: C decides every step, h carries the past.
        assert_eq!(
            params(&config, MemoryPart::Untrained),
            weights(STATE_DIM + hidden)
        );
        // One pick and place: C decides once, at the first step, where h is zero.
        config.study.action_mode = crate::config::ActionMode::PickPlace;
        config.study.pick_place.motions = 1;
        let once = keypoint_models(&config, MemoryPart::Untrained);
        assert!(!once.actuation.reads_memory());
        assert_eq!(once.brain.num_params().unwrap(), weights(STATE_DIM));
        assert_eq!(params(&config, MemoryPart::None), weights(STATE_DIM));
        assert!(once.initial_stds(0.3, 0.1).iter().all(|&s| s != 0.1));
        // Stepping in M's dream, C reads h again.
        let dreaming = once.with_actuation(&config, Actuation::Picker);
        assert_eq!(
            dreaming.brain.num_params().unwrap(),
            weights(STATE_DIM + hidden)
        );
        // Two motions: C's second decision sees what M made of the first.
        config.study.pick_place.motions = 2;
        assert_eq!(
            params(&config, MemoryPart::Untrained),
            weights(STATE_DIM + hidden)
        );
    }

    #[test]
    fn the_controller_init_scale_scales_the_linear_controllers_start_and_zero_starts_at_zero() {
        let mut config = Config::default();
        let models = keypoint_models(&config, MemoryPart::None);
        let full = models.fresh_state(&config, 4, None).unwrap();
        config.study.controller_init_scale = 0.5;
        let half = models.fresh_state(&config, 4, None).unwrap();
        assert!(full.es.mean().iter().any(|&m| m != 0.0));
        for (h, f) in half.es.mean().iter().zip(full.es.mean()) {
            assert_eq!(*h, 0.5 * f);
        }
        config.study.controller_init_scale = 0.0;
        let zero = models.fresh_state(&config, 4, None).unwrap();
        assert!(zero.es.mean().iter().all(|&m| m == 0.0));
        assert!(zero.best_params.iter().all(|&m| m == 0.0));
    }

    /// Runs the search of `state` two generations on a constant fitness.
    fn flat_generations(state: &mut SeedState) {
        for _ in 0..2 {
            let candidates = state.es.ask();
            state
                .es
                .tell(&candidates, &vec![-16.0; candidates.len()])
                .unwrap();
        }
    }

    /// [`flat_generations`] from a fresh state: with a stagnation window of 1 and an
    /// unreachable tolerance the search has stopped.
    fn stalled(config: &Config, models: &Models, best_normalized_performance: f64) -> SeedState {
        let mut state = models.fresh_state(config, 0, None).unwrap();
        flat_generations(&mut state);
        assert!(state.es.should_stop().is_some());
        state.best_params = vec![0.25; state.es.dim()];
        state.best_normalized_performance = best_normalized_performance;
        state
    }

    #[test]
    fn a_restart_is_local_from_the_best_once_something_folds_and_fresh_before() {
        let mut config = Config::default();
        config.cmaes.sigma0 = 0.5;
        config.cmaes.popsize = Some(4);
        config.cmaes.stop.stagnation_generations = Some(1);
        config.cmaes.stop.stagnation_tol = 1e9;
        config.study.max_restarts = 3;
        config.study.local_restart_sigma_factor = Some(0.2);
        config.study.local_restart_above = 0.1;
        let models = keypoint_models(&config, MemoryPart::None);
        let search = Search::of(&config).unwrap();

        let mut folds = stalled(&config, &models, 0.3);
        assert!(
            restart_if_stopped(&mut folds, &models, 0, &search)
                .unwrap()
                .is_some()
        );
        assert_eq!(folds.restarts, 1);
        assert_eq!(folds.es.popsize(), 4, "a local restart keeps λ");
        assert!((folds.es.sigma() - 0.1).abs() < 1e-15);
        assert!(folds.es.mean().iter().all(|&m| m == 0.25), "from the best");

        let mut nothing = stalled(&config, &models, 0.05);
        restart_if_stopped(&mut nothing, &models, 0, &search).unwrap();
        assert_eq!(nothing.es.popsize(), 8, "a fresh restart doubles λ");
        assert_eq!(nothing.es.sigma(), 0.5);
        let fresh: Vec<f64> = models
            .brain
            .initial_params(seeds::restart(0, 1).0)
            .unwrap()
            .into_iter()
            .map(f64::from)
            .collect();
        assert_eq!(nothing.es.mean(), &fresh[..]);

        // A fresh restart after a local one starts from σ0 again, not from σ0 × 0.2.
        flat_generations(&mut folds);
        folds.best_normalized_performance = 0.0;
        restart_if_stopped(&mut folds, &models, 0, &search).unwrap();
        assert_eq!((folds.restarts, folds.es.popsize()), (2, 8));
        assert_eq!(folds.es.sigma(), 0.5);

        let mut ipop = config.clone();
        ipop.study.local_restart_sigma_factor = None;
        let mut state = stalled(&ipop, &models, 0.9);
        restart_if_stopped(&mut state, &models, 0, &Search::of(&ipop).unwrap()).unwrap();
        assert_eq!(
            state.es.popsize(),
            8,
            "without local restarts every restart is fresh"
        );

        for bad in [0.0, -1.0, f64::NAN] {
            let mut c = config.clone();
            c.study.local_restart_sigma_factor = Some(bad);
            assert!(Search::of(&c).is_err(), "factor {bad}");
            let mut c = config.clone();
            c.study.memory_sigma_scale = bad;
            assert!(Search::of(&c).is_err(), "memory scale {bad}");
        }
        let mut c = config.clone();
        c.study.local_restart_above = f64::NAN;
        assert!(Search::of(&c).is_err(), "a NaN threshold");
    }
}
