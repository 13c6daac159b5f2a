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
use crate::experiment::agent::{Brain, Memory, Perception};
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
    /// [z, h].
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
        let brain = match perception {
            Perception::Pixels => Brain::Cnn(config.cnn.clone()),
            _ => Brain::Linear {
                input_dim: zd + memory.hidden_dim(),
            },
        };
        Ok(Self {
            perception,
            memory,
            brain,
        })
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

    /// The search state before the first generation: C's seeded initial parameters as
    /// CMA-ES's mean (and the best so far), CMA-ES seeded from `seed`, with `popsize`
    /// overriding the config's; nothing run yet.
    pub fn fresh_state(
        &self,
        config: &Config,
        seed: u64,
        popsize: Option<usize>,
    ) -> Result<SeedState, ExperimentError> {
        let x0: Vec<f64> = self
            .brain
            .initial_params(seeds::controller_init(seed))?
            .into_iter()
            .map(f64::from)
            .collect();
        let mut cma = config.cmaes.clone();
        cma.seed = seeds::cmaes(seed);
        cma.popsize = popsize.or(cma.popsize);
        Ok(SeedState {
            iteration: 0,
            generation_in_iteration: 0,
            generations: 0,
            es: Cmaes::new(&x0, cma)?,
            restarts: 0,
            env_steps: 0,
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
