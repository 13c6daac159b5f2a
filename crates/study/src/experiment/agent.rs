//! The agent in the real environment: V encodes each observation, C picks the action from
//! [z, h], and M advances its memory h — for a whole generation of rollouts at once, stepped
//! in lockstep so V and M run batched while the physics runs in parallel.

use crate::config::PickPlaceConfig;
use crate::variants::Procedure;
use foldenv::policy::ScriptedConfig;
use foldenv::{
    ACTION_DIM, ClothFoldEnv, EnvConfig, NUM_PICKERS, Observation, PickPlaceMotion, Recorder,
};
use rayon::prelude::*;
use worldmodel::IMAGE_LEN;
use worldmodel::{
    CnnController, CnnControllerConfig, LinearController, MdrnnCell, Standardizer, Vae, VaeEncoder,
};

use super::ExperimentError;

/// V: how an observation becomes the controller's state.
pub enum Perception {
    /// The keypoint vector, standardised with dataset statistics.
    Keypoints(Standardizer),
    /// The VAE's latent mean of the RGB observation: the model (for M's data and the
    /// pictures) and its encoder for rollouts, built once ([`Perception::vae`]).
    Vae(Box<Vae>, Box<VaeEncoder>),
    /// V's encoder alone: what an MPI rank that only runs rollouts is sent
    /// ([`super::rollouts`]).
    Encoder(Box<VaeEncoder>),
    /// Raw pixels (the CNN controller reads the image itself; the state is empty).
    Pixels,
}

impl Perception {
    /// V as the controller's perception.
    pub fn vae(vae: Vae) -> Result<Self, ExperimentError> {
        let encoder = vae.encoder()?;
        Ok(Self::Vae(Box::new(vae), Box::new(encoder)))
    }

    /// Dimension of the state z.
    pub fn state_dim(&self) -> usize {
        match self {
            Self::Keypoints(s) => s.dim(),
            Self::Vae(v, _) => v.latent_dim(),
            Self::Encoder(e) => e.latent_dim(),
            Self::Pixels => 0,
        }
    }

    /// True when observations must include the image.
    pub fn needs_rgb(&self) -> bool {
        !matches!(self, Self::Keypoints(_))
    }

    /// Encodes a batch of observations: `n × state_dim`, row-major.
    pub fn encode(&self, obs: &[Observation]) -> Result<Vec<f32>, ExperimentError> {
        match self {
            Self::Keypoints(s) => {
                let mut out: Vec<f32> = obs
                    .iter()
                    .flat_map(|o| o.keypoints.iter().copied())
                    .collect();
                s.apply_in_place(&mut out);
                Ok(out)
            }
            Self::Vae(_, encoder) | Self::Encoder(encoder) => {
                let mut images = Vec::with_capacity(obs.len() * IMAGE_LEN);
                for o in obs {
                    images
                        .extend_from_slice(o.rgb.as_deref().ok_or(ExperimentError::MissingImage)?);
                }
                Ok(encoder.encode_images(&images)?)
            }
            Self::Pixels => Ok(Vec::new()),
        }
    }
}

/// M: the memory the controller gets.
pub enum Memory {
    /// No memory: h is empty.
    None,
    /// An MDN-RNN (trained or at its random initialisation); h is its LSTM hidden state.
    Rnn(MdrnnCell),
}

impl Memory {
    /// Dimension of h.
    pub fn hidden_dim(&self) -> usize {
        match self {
            Self::None => 0,
            Self::Rnn(cell) => cell.arch().hidden_dim,
        }
    }
}

/// C's architecture.
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
pub enum Brain {
    /// Linear on [z, h] with tanh.
    Linear {
        /// `dim z + dim h`.
        input_dim: usize,
    },
    /// The small CNN on raw pixels.
    Cnn(CnnControllerConfig),
}

impl Brain {
    /// Number of parameters.
    pub fn num_params(&self) -> Result<usize, ExperimentError> {
        Ok(match self {
            Self::Linear { input_dim } => LinearController::num_params_for(*input_dim),
            Self::Cnn(cfg) => cfg.num_params()?,
        })
    }

    /// Initial parameters (the network's seeded random initialisation).
    pub fn initial_params(&self, seed: u64) -> Result<Vec<f32>, ExperimentError> {
        Ok(match self {
            Self::Linear { input_dim } => LinearController::random(*input_dim, seed).params(),
            Self::Cnn(cfg) => CnnController::random(cfg.clone(), seed)?.params(),
        })
    }

    /// C for each candidate's parameters, for `episodes` episodes of `per_candidate` each
    /// (episode `i` is run by controller `i / per_candidate`).
    pub(super) fn controllers(
        &self,
        params: &[Vec<f32>],
        per_candidate: usize,
        episodes: usize,
    ) -> Result<Vec<Controller>, ExperimentError> {
        assert_eq!(
            params.len() * per_candidate,
            episodes,
            "per_candidate episodes per candidate"
        );
        params.iter().map(|p| self.build(p)).collect()
    }

    /// C with these parameters.
    fn build(&self, params: &[f32]) -> Result<Controller, ExperimentError> {
        Ok(match self {
            Self::Linear { input_dim } => {
                Controller::Linear(LinearController::from_params(*input_dim, params)?)
            }
            Self::Cnn(cfg) => {
                let mut c = CnnController::random(cfg.clone(), 0)?;
                c.set_params(params)?;
                Controller::Cnn(c)
            }
        })
    }
}

/// C, built: what picks the action.
pub(super) enum Controller {
    Linear(LinearController),
    Cnn(CnnController),
}

impl Controller {
    /// The action for state `z` and memory `h`; the CNN reads `rgb` instead.
    pub(super) fn act(
        &self,
        z: &[f32],
        h: &[f32],
        rgb: Option<&[u8]>,
    ) -> Result<[f32; ACTION_DIM], ExperimentError> {
        Ok(match self {
            Controller::Linear(c) => c.act_zh(z, h),
            Controller::Cnn(c) => c.act(rgb.ok_or(ExperimentError::MissingImage)?)?,
        })
    }
}

/// How C's outputs become the env's actions.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub enum Actuation {
    /// They are the env's action, every step (the study's).
    Picker,
    /// Once per motion, each picker's pick and place offsets, carried out by
    /// [`PickPlaceMotion`].
    PickPlace {
        /// The offsets' scale and the motions per episode (`[study.pick_place]`).
        settings: PickPlaceConfig,
        /// The motion's waypoints (`[policy.scripted]`).
        waypoints: ScriptedConfig,
    },
}

impl Actuation {
    /// Whether C's memory input h can differ from M's initial state when C decides. With one
    /// pick and place per episode C decides once, at the first step, before M has seen
    /// anything, so h is M's initial state (zero) and C's weights on it multiply zero.
    pub fn reads_memory(&self) -> bool {
        !matches!(self, Self::PickPlace { settings, .. } if settings.motions == 1)
    }

    /// How a variant run by `procedure` acts: C in M's dream and the planner act one env
    /// step at a time, as M predicts; the rest as `config` asks ([`Actuation::of`]).
    pub fn for_procedure(config: &crate::config::Config, procedure: Procedure) -> Self {
        match procedure {
            Procedure::Dream | Procedure::Plan => Self::Picker,
            _ => Self::of(config),
        }
    }

    /// The actuation `config` asks for.
    pub fn of(config: &crate::config::Config) -> Self {
        match config.study.action_mode {
            crate::config::ActionMode::Picker => Self::Picker,
            crate::config::ActionMode::PickPlace => Self::PickPlace {
                settings: config.study.pick_place.clone(),
                waypoints: config.policy.scripted.clone(),
            },
        }
    }
}

/// Where one rollout's pick-and-place motions stand.
#[derive(Default)]
struct Motions {
    current: Option<PickPlaceMotion>,
    started: usize,
}

impl Motions {
    /// The running motion's next action, after starting a new motion from C's output `a`
    /// when none runs and motions are left.
    fn act(
        &mut self,
        settings: &PickPlaceConfig,
        waypoints: &ScriptedConfig,
        a: &[f32],
        env: &ClothFoldEnv,
    ) -> [f32; ACTION_DIM] {
        let idle = self.current.as_ref().is_none_or(PickPlaceMotion::done);
        if idle && self.started < settings.motions {
            let r = settings.reach_m;
            let offsets: [[[f32; 2]; 2]; NUM_PICKERS] = std::array::from_fn(|i| {
                let o = |k: usize| [r * a[4 * i + k], r * a[4 * i + k + 1]];
                [o(0), o(2)]
            });
            self.current = Some(PickPlaceMotion::toward(
                waypoints.clone(),
                env.sim(),
                offsets,
            ));
            self.started += 1;
        }
        match &mut self.current {
            Some(motion) => motion.act(env),
            None => [0.0; ACTION_DIM], // no motions at all (`motions` is checked to be ≥ 1)
        }
    }
}

/// The actions of `n` rollouts at once (`n × ACTION_DIM`): rollout `i`'s by controller
/// `i / per_candidate` from its row of the states `z` and of the memories `h` (`n` rows
/// each, `h` empty without memory) and, for the CNN, its image `rgb(i)`.
pub(super) fn act_all<'a>(
    controllers: &[Controller],
    per_candidate: usize,
    n: usize,
    z: &[f32],
    h: &[f32],
    rgb: impl Fn(usize) -> Option<&'a [u8]> + Sync,
) -> Result<Vec<f32>, ExperimentError> {
    let (zd, hd) = (z.len() / n.max(1), h.len() / n.max(1));
    let mut actions = vec![0.0f32; n * ACTION_DIM];
    actions
        .par_chunks_mut(ACTION_DIM)
        .enumerate()
        .try_for_each(|(i, out)| -> Result<(), ExperimentError> {
            let a = controllers[i / per_candidate].act(
                &z[i * zd..(i + 1) * zd],
                &h[i * hd..(i + 1) * hd],
                rgb(i),
            )?;
            out.copy_from_slice(&a);
            Ok(())
        })?;
    Ok(actions)
}

/// The outcome of one rollout.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct EpisodeOutcome {
    /// Sum of rewards.
    pub episode_return: f64,
    /// Normalised performance after the last step.
    pub final_normalized_performance: f32,
    /// Env steps taken.
    pub steps: usize,
    /// Non-finite particle positions the simulator put back during the rollout (0 unless
    /// it blew up).
    pub non_finite_positions: u64,
}

/// Runs one rollout per entry of `seeds`; rollout `i` uses controller parameters
/// `params[i / per_candidate]`, its outputs turned into actions by `actuation`.
/// `recorders[i]` watches rollout `i`.
#[allow(clippy::too_many_arguments)]
pub fn evaluate<R: Recorder + Send>(
    env_config: &EnvConfig,
    perception: &Perception,
    memory: &Memory,
    brain: &Brain,
    actuation: &Actuation,
    params: &[Vec<f32>],
    per_candidate: usize,
    seeds: &[u64],
    recorders: &mut [R],
) -> Result<Vec<EpisodeOutcome>, ExperimentError> {
    let n = seeds.len();
    assert_eq!(recorders.len(), n, "one recorder per rollout");
    let controllers = brain.controllers(params, per_candidate, n)?;
    let mut envs: Vec<ClothFoldEnv> = (0..n)
        .into_par_iter()
        .map(|_| ClothFoldEnv::new(env_config.clone()))
        .collect::<Result<_, _>>()?;
    let mut obs: Vec<Observation> = envs
        .par_iter_mut()
        .zip(seeds.par_iter())
        .zip(recorders.par_iter_mut())
        .map(|((env, &seed), rec)| {
            let (obs, _) = env.reset(seed)?;
            rec.on_reset(env, &obs)?;
            Ok(obs)
        })
        .collect::<Result<_, ExperimentError>>()?;
    // M is stepped only where C reads its h.
    let mut lstm = match memory {
        Memory::Rnn(cell) if actuation.reads_memory() => Some(cell.initial_state(n)),
        _ => None,
    };
    let mut outcomes = vec![
        EpisodeOutcome {
            episode_return: 0.0,
            final_normalized_performance: 0.0,
            steps: 0,
            non_finite_positions: 0,
        };
        n
    ];
    let mut motions: Vec<Motions> = (0..n).map(|_| Motions::default()).collect();
    for _ in 0..env_config.horizon {
        let z = perception.encode(&obs)?;
        let h: &[f32] = lstm.as_ref().map(|s| s.h.as_slice()).unwrap_or(&[]);
        // C's outputs, then the actions they stand for.
        let mut actions = act_all(&controllers, per_candidate, n, &z, h, |i| {
            obs[i].rgb.as_deref()
        })?;
        if let Actuation::PickPlace {
            settings,
            waypoints,
        } = actuation
        {
            actions
                .par_chunks_mut(ACTION_DIM)
                .zip(motions.par_iter_mut())
                .zip(envs.par_iter())
                .for_each(|((a, m), env)| {
                    let action = m.act(settings, waypoints, a, env);
                    a.copy_from_slice(&action);
                });
        }
        if let (Memory::Rnn(cell), Some(state)) = (memory, &lstm) {
            let (_, next) = cell.step(&z, &actions, state)?;
            lstm = Some(next);
        }
        obs = envs
            .par_iter_mut()
            .zip(recorders.par_iter_mut())
            .zip(actions.par_chunks(ACTION_DIM))
            .zip(outcomes.par_iter_mut())
            .map(|(((env, rec), a), out)| {
                let action: [f32; ACTION_DIM] = a.try_into().expect("ACTION_DIM chunk");
                let step = if rec.wants_frames() {
                    env.step_with_frames(&action, &mut |e| rec.on_frame(e))?
                } else {
                    env.step(&action)?
                };
                rec.on_step(env, &action, &step)?;
                out.episode_return += f64::from(step.reward);
                out.final_normalized_performance = step.info.normalized_performance;
                out.steps += 1;
                out.non_finite_positions = step.info.non_finite_positions;
                Ok(step.obs)
            })
            .collect::<Result<_, ExperimentError>>()?;
    }
    Ok(outcomes)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{ActionMode, Config};
    use foldenv::config::ObservationMode;
    use worldmodel::Standardizer;

    /// quick's keypoints: the 4 corners seen from each picker (12 values per picker), then
    /// the pickers from the cloth's centre.
    const INPUT: usize = 30;

    /// A linear C on quick's keypoints, unstandardised, whose outputs are picker `i`'s
    /// offsets to its A corner and to its B corner (x and z) over `reach_m`: the corners'
    /// order is A0, B0, A1, B1.
    fn corner_to_corner(reach_m: f32) -> Vec<f32> {
        let mut params = vec![0.0; INPUT * ACTION_DIM + ACTION_DIM];
        for (picker, a, b) in [(0, 0, 1), (1, 2, 3)] {
            for (output, corner) in [(0, a), (2, b)] {
                for (axis, coordinate) in [(0, 0), (1, 2)] {
                    let row = 4 * picker + output + axis;
                    let column = 12 * picker + 3 * corner + coordinate;
                    params[row * INPUT + column] = 1.0 / reach_m;
                }
            }
        }
        params
    }

    fn run(config: &Config, actuation: &Actuation, seeds: &[u64]) -> Vec<f32> {
        let mut env = config.env.clone();
        env.observation.mode = ObservationMode::Keypoints;
        let perception = Perception::Keypoints(Standardizer {
            mean: vec![0.0; INPUT],
            std: vec![1.0; INPUT],
        });
        let brain = Brain::Linear { input_dim: INPUT };
        let reach = match actuation {
            Actuation::PickPlace { settings, .. } => settings.reach_m,
            Actuation::Picker => 1.0,
        };
        let params = vec![corner_to_corner(reach)];
        let mut recorders = vec![(); seeds.len()];
        let outcomes = evaluate(
            &env,
            &perception,
            &Memory::None,
            &brain,
            actuation,
            &params,
            seeds.len(),
            seeds,
            &mut recorders,
        )
        .unwrap();
        outcomes
            .iter()
            .map(|o| o.final_normalized_performance)
            .collect()
    }

    #[test]
    fn a_linear_c_that_reads_the_corners_folds_any_cloth_by_pick_and_place() {
        let mut config = Config::preset("quick").unwrap();
        config.study.action_mode = ActionMode::PickPlace;
        config.study.pick_place.reach_m = 3.0;
        let seeds = [0, 1, 2];
        let folds = run(&config, &Actuation::of(&config), &seeds);
        assert!(folds.iter().all(|&p| p >= 0.6), "pick and place: {folds:?}");
        // The same weights as picker moves (the pick flag, output 3, stays at 0: off) fold
        // nothing.
        let moves = run(&config, &Actuation::Picker, &seeds);
        assert!(moves.iter().all(|&p| p < 0.3), "picker moves: {moves:?}");
    }

    #[test]
    fn the_pick_place_settings_are_checked_by_name() {
        let mut config = Config::default();
        config.study.pick_place.reach_m = f32::NAN;
        let e = config.study.validate().unwrap_err();
        assert!(e.contains("study.pick_place.reach_m"), "{e}");
        config.study.pick_place.reach_m = 1.0;
        config.study.pick_place.motions = 0;
        let e = config.study.validate().unwrap_err();
        assert!(e.contains("study.pick_place.motions"), "{e}");
    }
}
