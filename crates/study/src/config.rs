//! The whole run's configuration: one struct, TOML files, embedded presets.
//!
//! Every field has a documented default in the struct that owns it; a preset file only
//! lists what differs. Unknown keys are errors that name the key.

use std::path::Path;

use cmaes::CmaesConfig;
use foldenv::{EnvConfig, PolicyConfig};
use serde::{Deserialize, Serialize};
use worldmodel::{CnnControllerConfig, MdrnnConfig, VaeConfig};

use crate::variants::Procedure;

/// Everything one clothwm run is made of.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Config {
    /// The ClothFold task (physics included).
    pub env: EnvConfig,
    /// The built-in policies' parameters.
    pub policy: PolicyConfig,
    /// The study's procedure: data, iterations, generations, rollouts.
    pub study: StudyConfig,
    /// V: the convolutional VAE and its training.
    pub vae: VaeConfig,
    /// M: the MDN-RNN and its training (`latent_dim` is set from the state per variant).
    pub mdrnn: MdrnnConfig,
    /// C for variant 7: the CNN controller on raw pixels.
    pub cnn: CnnControllerConfig,
    /// The evolution strategy that trains C.
    pub cmaes: CmaesConfig,
    /// C trained inside M's dream (variants `kp-dream`, `rgb-dream`).
    pub dream: DreamConfig,
    /// Planning with M (variants `kp-plan`, `rgb-plan`; the planner itself is `[policy.cem]`).
    pub plan: PlanConfig,
    /// Figures and tables of the report.
    pub report: ReportConfig,
    /// The learned cloth model (a mesh graph network over the particles) and its training
    /// (`clothwm train dynamics`).
    pub dynamics: worldmodel::dynamics::DynamicsConfig,
}

/// The dream variants' procedure (Ha & Schmidhuber's Doom agent): M is trained on the real
/// rollouts so far, CMA-ES trains C inside M for `generations_per_iteration` generations,
/// and every `real_rollout_every` generations the dream's best candidate runs once in the
/// real env: that rollout is what the report plots and M's data for the next iteration.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DreamConfig {
    /// Iterations of data → M → C in the dream. Default 3.
    pub iterations: usize,
    /// CMA-ES generations in the dream per iteration. Default 40.
    pub generations_per_iteration: usize,
    /// Dream episodes per candidate (M samples its next states, so they differ); the
    /// candidate's dream return is their mean. Default 4.
    pub rollouts_per_candidate: usize,
    /// Temperature τ of M's samples: mixture weights `softmax(log π / τ)`, σ × √τ. Above 1
    /// the dream is noisier than M believes the world is, which makes its errors harder for
    /// C to exploit; 0 takes the most likely component's mean. Default 1.15 (Ha &
    /// Schmidhuber's Doom agent).
    pub temperature: f64,
    /// Generations between real rollouts of the dream's best candidate (the first and last
    /// generation of an iteration always have one). Default 5.
    pub real_rollout_every: usize,
    /// A dream episode ends when M's done head gives at least this probability (or at the
    /// env's horizon). Default 0.5.
    pub done_threshold: f64,
    /// Restarts of C's search in the dream (as `study.max_restarts`, with the study's
    /// restart settings). Default 0: one search per iteration, as Ha & Schmidhuber's. In
    /// the dream a stalled search is cheap to restart but IPOP's doubling populations are
    /// not (quick's ten restarts reach λ = 4 096).
    pub max_restarts: usize,
    /// M's settings for these variants (see [`ModelOverrides`]).
    pub mdrnn: ModelOverrides,
}

/// M's settings that the variants beyond the study may set apart from `[mdrnn]`: they use M
/// as a model of the task rather than as a feature, so its predictions, the reward's
/// above all, must be good, not merely its hidden state useful. Unset keys keep
/// `[mdrnn]`'s.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ModelOverrides {
    /// `mdrnn.max_epochs` for these variants.
    pub max_epochs: Option<usize>,
    /// `mdrnn.reward_weight` for these variants: M's loss divides the reward's squared error
    /// by `latent_dim + 2` like every predicted dimension, so with 78 keypoints the reward
    /// weighs 1/80 of the loss at the default weight 1.
    pub reward_weight: Option<f64>,
}

impl ModelOverrides {
    /// `mdrnn` with these overrides applied.
    fn apply(&self, mdrnn: &mut worldmodel::MdrnnConfig) {
        if let Some(e) = self.max_epochs {
            mdrnn.max_epochs = e;
        }
        if let Some(w) = self.reward_weight {
            mdrnn.reward_weight = w;
        }
    }
}

impl Default for DreamConfig {
    fn default() -> Self {
        Self {
            iterations: 3,
            generations_per_iteration: 40,
            rollouts_per_candidate: 4,
            temperature: 1.15,
            real_rollout_every: 5,
            done_threshold: 0.5,
            max_restarts: 0,
            mdrnn: ModelOverrides::default(),
        }
    }
}

/// The planning variants' procedure: M is trained on the real rollouts so far, then
/// `episodes_per_iteration` real episodes are run by CEM over action sequences scored by
/// rolling M forward from the current state (`[policy.cem]`, the planner of the
/// `cem-oracle` policy), replanning every step; those episodes are M's data for the next
/// iteration.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PlanConfig {
    /// Iterations of data → M → planned episodes. Default 3.
    pub iterations: usize,
    /// Real episodes planned with each iteration's M. Default 8.
    pub episodes_per_iteration: usize,
    /// Temperature of M's predictions while scoring a sequence: 0 (default) rolls M
    /// forward on the mean of its most likely component; above 0 it samples as the dream
    /// does.
    pub temperature: f64,
    /// M's settings for this variant (see [`ModelOverrides`]).
    pub mdrnn: ModelOverrides,
}

impl Default for PlanConfig {
    fn default() -> Self {
        Self {
            iterations: 3,
            episodes_per_iteration: 8,
            temperature: 0.0,
            mdrnn: ModelOverrides::default(),
        }
    }
}

impl DreamConfig {
    /// Checks every value is in range; the error names the key.
    pub fn validate(&self) -> Result<(), String> {
        if self.iterations == 0
            || self.generations_per_iteration == 0
            || self.rollouts_per_candidate == 0
            || self.real_rollout_every == 0
        {
            return Err("dream: iterations, generations_per_iteration, rollouts_per_candidate and real_rollout_every must be at least 1".into());
        }
        require(
            self.temperature.is_finite() && self.temperature >= 0.0,
            "dream.temperature",
            "be finite and >= 0",
            self.temperature,
        )?;
        require(
            (0.0..=1.0).contains(&self.done_threshold),
            "dream.done_threshold",
            "be in [0, 1]",
            self.done_threshold,
        )?;
        Ok(())
    }

    /// Whether generation `g` (0-based) of an iteration runs the dream's best candidate in
    /// the real env.
    pub fn real_rollout_after(&self, g: usize) -> bool {
        g.is_multiple_of(self.real_rollout_every) || g + 1 == self.generations_per_iteration
    }
}

impl PlanConfig {
    /// Checks every value is in range; the error names the key.
    pub fn validate(&self) -> Result<(), String> {
        if self.iterations == 0 || self.episodes_per_iteration == 0 {
            return Err("plan: iterations and episodes_per_iteration must be at least 1".into());
        }
        require(
            self.temperature.is_finite() && self.temperature >= 0.0,
            "plan.temperature",
            "be finite and >= 0",
            self.temperature,
        )?;
        Ok(())
    }
}

/// The study's procedure ("Sample Efficient Robot Learning with Structured World Models":
/// random data, then iterations of V → M → C by CMA-ES). Defaults are the study's numbers.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct StudyConfig {
    /// The variants `clothwm experiment` runs when `--variants` is not given: a
    /// comma-separated list of ids, or `study` (the study's seven), `beyond` or `all`.
    /// Default `study`.
    pub variants: String,
    /// Rollouts of the random policy collected before training. Default 1 500.
    pub random_rollouts: usize,
    /// The policy of those rollouts: `random` (the study's uniform random actions, default)
    /// or any built-in policy, e.g. `pick-drag`, whose data grasps the cloth.
    pub random_policy: foldenv::PolicyKind,
    /// What C's eight outputs mean: `picker` (the study's, default) — every env step, each
    /// picker's move and pick flag; or `pick-place` (SoftGym's `pickerpickplace` action
    /// mode) — once per motion, each picker's pick point and place point, which the
    /// scripted fold's motion (`[policy.scripted]`) then carries out over many env steps
    /// (`[study.pick_place]`). The dream and plan variants always act as pickers: their C
    /// and planner work in M, which predicts one env step at a time.
    pub action_mode: ActionMode,
    /// The pick-and-place action mode's settings.
    pub pick_place: PickPlaceConfig,
    /// Iterations of the iterative procedure (variants 1–4). Default 20.
    pub iterations: usize,
    /// CMA-ES generations per iteration, and per loop of variants 5–7. Default 10.
    pub generations_per_iteration: usize,
    /// Loops of variants 5–7 (each `generations_per_iteration` generations). Default 40.
    pub loops: usize,
    /// Rollouts per candidate; its return is their mean. Default 4 (the study).
    pub rollouts_per_candidate: usize,
    /// Every candidate of a generation runs from the same `rollouts_per_candidate` start
    /// states (with `env.variations`, the same cloths), drawn anew each generation: common
    /// random numbers, so that candidates are ranked by how they fold rather than by which
    /// cloths they happened to draw. Off, every rollout draws its own (the study). Default
    /// false.
    pub common_start_states: bool,
    /// Earlier rollouts drawn at random into each retraining set. Default 50.
    pub carry_over_rollouts: usize,
    /// Seeds per variant when `--seeds` is not given. Default 2.
    pub seeds: usize,
    /// Seeds added until the findings are decided (`--until-decided`).
    pub until_decided: UntilDecidedConfig,
    /// Base seed; seed k of a run uses `base_seed + k`. Default 0.
    pub base_seed: u64,
    /// Device the VAE and MDN-RNN train on: `cpu`, `wgpu` / `wgpu:N` (cargo feature `wgpu`:
    /// Vulkan, Metal or DX12 GPUs) or `cuda:N` (cargo feature `cuda`).
    /// Default `cpu`.
    pub device: String,
    /// Side of the pictures and GIFs of best rollouts, pixels. Default 256.
    pub video_size_px: usize,
    /// Fraction of the data held out when training V and M. Default 0.1.
    pub holdout_fraction: f64,
    /// Cloth variations (size and rotation, drawn as `env.variations` draws them, from
    /// `heldout_variation_seed`) the best controller and the CMA-ES mean are run on after
    /// every iteration (or loop), beside the training start state: `eval.jsonl`. A
    /// controller found by luck on one start state scores high in training and low here.
    /// 0 turns the evaluation off. Default 10.
    pub heldout_variations: usize,
    /// Budget of real env steps per variant and seed (random data included): once a
    /// variant's count reaches it, its search ends after the current generation and its
    /// iteration is closed as usual. `None` (default): the generations decide. With it, a
    /// sweep of `cmaes.popsize` compares populations on equal budgets.
    pub max_env_steps: Option<u64>,
    /// Seed of the held-out variations; must differ from `env.variations.seed` so that they
    /// are not training's own cloths. Default 1 000 003.
    pub heldout_variation_seed: u64,
    /// Restarts of C's search (IPOP-CMA-ES, Auger & Hansen 2005): when CMA-ES meets one of
    /// its local stopping criteria (`cmaes.stop`: stagnation of the best-so-far, TolFun,
    /// TolX, …) the search starts again from a freshly drawn controller with a new sampling
    /// seed and the population multiplied by `restart_popsize_factor`, at most this many
    /// times; the best controller so far is kept. Without restarts a run ignores those
    /// criteria and searches on. Default 0, the study's single run.
    pub max_restarts: usize,
    /// Population growth per restart: 2 in IPOP-CMA-ES, 1 keeps λ (and `--plan`'s step
    /// counts) fixed. Default 2.
    pub restart_popsize_factor: f64,
    /// C's weights on M's hidden state h start with standard deviation σ0 × this, every
    /// other parameter with σ0 (CMA-ES's initial covariance is diagonal with these
    /// variances, as pycma's `CMA_stds`), in the first search and in every restart. h has
    /// 256 values against 78 keypoints or a 32-d z, so with one σ0 for all most of the
    /// search's sampling goes to the weights on h. Variants without memory and the CNN
    /// controller are not affected, nor is C when it decides only at the first step (one
    /// pick and place, `pick_place.motions = 1`): h is then M's initial state, zero, and C
    /// has no weights on it. Default 1, the study's one σ0.
    pub memory_sigma_scale: f64,
    /// The linear C's weights on the state z start with standard deviation σ0 × this
    /// (its biases with σ0), like `memory_sigma_scale` for h. Each weight multiplies a
    /// standardised input, so with σ0 = 0.5 on 30 inputs a candidate's outputs move by
    /// about 0.5 × √30 ≈ 2.7 before tanh: almost every candidate saturates, and what it
    /// does depends on the cloth in a way the search then has to undo. Default 1, the
    /// study's one σ0.
    pub state_sigma_scale: f64,
    /// The linear C's seeded random initialisation (uniform in ±1/√inputs) is multiplied
    /// by this, for the first search and for every fresh restart: 0 starts the search at
    /// C = 0 (every output 0), so no weight starts out reading an input it should not.
    /// The CNN controller keeps its initialisation. Default 1, the study's.
    pub controller_init_scale: f64,
    /// Local restarts (the local regime of BIPOP-CMA-ES, Hansen 2009): when set, a restart
    /// whose search has already found a controller with normalised performance of at least
    /// `local_restart_above` starts from that best controller, with σ = σ0 × this and the
    /// population of the run that stopped, so a fold found late is refined instead of thrown
    /// away; a search that has found nothing restarts from a fresh controller with a larger
    /// population as without it. Default none: every restart is fresh (IPOP-CMA-ES).
    pub local_restart_sigma_factor: Option<f64>,
    /// The best normalised performance so far from which a restart is local (see
    /// `local_restart_sigma_factor`). Default 0.1: some of the cloth is folded.
    pub local_restart_above: f64,
    /// Steps ahead at which every trained M's open-loop prediction error is measured on
    /// its held-out episodes (`models/iter-NN/mdrnn/open_loop.json`, in the report): a
    /// dream or a plan is only as good as M's predictions that far ahead. Default
    /// [1, 5, 20].
    pub open_loop_steps: Vec<usize>,
    /// Start steps of those predictions: every this many steps of each held-out episode.
    /// Default 5.
    pub open_loop_stride: usize,
}

impl Default for StudyConfig {
    fn default() -> Self {
        Self {
            variants: "study".to_string(),
            random_rollouts: 1500,
            random_policy: foldenv::PolicyKind::Random,
            action_mode: ActionMode::Picker,
            pick_place: PickPlaceConfig::default(),
            iterations: 20,
            generations_per_iteration: 10,
            loops: 40,
            rollouts_per_candidate: 4,
            common_start_states: false,
            carry_over_rollouts: 50,
            seeds: 2,
            until_decided: UntilDecidedConfig::default(),
            base_seed: 0,
            device: "cpu".to_string(),
            video_size_px: 256,
            holdout_fraction: 0.1,
            heldout_variations: 10,
            max_env_steps: None,
            heldout_variation_seed: 1_000_003,
            max_restarts: 0,
            restart_popsize_factor: 2.0,
            memory_sigma_scale: 1.0,
            state_sigma_scale: 1.0,
            controller_init_scale: 1.0,
            local_restart_sigma_factor: None,
            local_restart_above: 0.1,
            open_loop_steps: vec![1, 5, 20],
            open_loop_stride: 5,
        }
    }
}

/// What C's outputs mean (`study.action_mode`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ActionMode {
    /// Each picker's move and pick flag, every env step.
    #[default]
    Picker,
    /// Each picker's pick and place points, once per motion.
    PickPlace,
}

/// `clothwm experiment --until-decided` (`[study.until_decided]`): after the run, seeds are
/// added to the variants of every inconclusive pair of a still inconclusive finding, a
/// round at a time, re-judging after each, until every finding is decided or `max_seeds`
/// is reached.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct UntilDecidedConfig {
    /// Run this way without the flag. Default false.
    pub enabled: bool,
    /// The most seeds any variant gets (`--max-seeds`). Default 12.
    pub max_seeds: usize,
    /// Seeds added per round to each undecided variant (`--seeds-per-round`). Default 2.
    pub seeds_per_round: usize,
}

impl Default for UntilDecidedConfig {
    fn default() -> Self {
        Self {
            enabled: false,
            max_seeds: 12,
            seeds_per_round: 2,
        }
    }
}

impl UntilDecidedConfig {
    /// Checks every value is in range for a run that starts with `seeds` seeds; the error
    /// names the key.
    pub fn validate(&self, seeds: usize) -> Result<(), String> {
        if self.seeds_per_round == 0 {
            return Err(
                "study.until_decided.seeds_per_round (--seeds-per-round) must be at least 1".into(),
            );
        }
        if self.enabled && self.max_seeds < seeds {
            return Err(format!(
                "study.until_decided.max_seeds (--max-seeds) {} is below the {seeds} seeds the run starts with",
                self.max_seeds
            ));
        }
        Ok(())
    }
}

/// The pick-and-place action mode (`[study.pick_place]`). C's outputs for picker `i`,
/// `a[4i..4i+4]` in [−1, 1], are its pick point's and its place point's offsets in the
/// floor plane (x, z) from the picker's centre, times `reach_m`; the particles nearest to
/// those points are picked and placed on.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PickPlaceConfig {
    /// The offset an output of ±1 stands for, metres. Default 1.0: a cloth of up to a
    /// metre, with tanh within 11 % of linear up to 0.6 m.
    pub reach_m: f32,
    /// Pick-and-place motions per episode; after the last the pickers hold still. Default
    /// 1: one fold. A motion takes at least 24 env steps with the default waypoints (20 of
    /// them the carry).
    pub motions: usize,
}

impl Default for PickPlaceConfig {
    fn default() -> Self {
        Self {
            reach_m: 1.0,
            motions: 1,
        }
    }
}

impl PickPlaceConfig {
    /// Checks every value is in range; the error names the key.
    pub fn validate(&self) -> Result<(), String> {
        require(
            self.reach_m.is_finite() && self.reach_m > 0.0,
            "study.pick_place.reach_m",
            "be a positive number of metres",
            self.reach_m,
        )?;
        require(
            self.motions >= 1,
            "study.pick_place.motions",
            "be at least 1",
            self.motions,
        )
    }
}

impl StudyConfig {
    /// Checks every value is in range; the error names the key.
    pub fn validate(&self) -> Result<(), String> {
        if self.iterations == 0 || self.generations_per_iteration == 0 || self.loops == 0 {
            return Err(
                "study.iterations, study.generations_per_iteration and study.loops must be at least 1"
                    .into(),
            );
        }
        if self.rollouts_per_candidate == 0 {
            return Err("study.rollouts_per_candidate must be at least 1".into());
        }
        if self.random_rollouts < 2 {
            return Err("study.random_rollouts must be at least 2 (V and M hold some out)".into());
        }
        if self.seeds == 0 {
            return Err("study.seeds must be at least 1".into());
        }
        crate::parse_variants(&self.variants).map_err(|e| format!("study.variants: {e}"))?;
        self.until_decided.validate(self.seeds)?;
        self.pick_place.validate()?;
        require(
            self.holdout_fraction > 0.0 && self.holdout_fraction < 1.0,
            "study.holdout_fraction",
            "lie strictly between 0 and 1",
            self.holdout_fraction,
        )?;
        require(
            (16..=2048).contains(&self.video_size_px),
            "study.video_size_px",
            "be between 16 and 2048",
            self.video_size_px,
        )?;
        self.validate_search()
    }

    /// Checks the settings of C's search and its restarts (`memory_sigma_scale`,
    /// `local_restart_*`, `restart_popsize_factor`); the error names the key.
    pub fn validate_search(&self) -> Result<(), String> {
        require(
            self.memory_sigma_scale.is_finite() && self.memory_sigma_scale > 0.0,
            "study.memory_sigma_scale",
            "be positive",
            self.memory_sigma_scale,
        )?;
        require(
            self.state_sigma_scale.is_finite() && self.state_sigma_scale > 0.0,
            "study.state_sigma_scale",
            "be positive",
            self.state_sigma_scale,
        )?;
        require(
            self.controller_init_scale.is_finite() && self.controller_init_scale >= 0.0,
            "study.controller_init_scale",
            "be 0 or positive",
            self.controller_init_scale,
        )?;
        if let Some(f) = self.local_restart_sigma_factor {
            require(
                f.is_finite() && f > 0.0,
                "study.local_restart_sigma_factor",
                "be positive",
                f,
            )?;
        }
        require(
            self.local_restart_above.is_finite(),
            "study.local_restart_above",
            "be a number",
            self.local_restart_above,
        )?;
        require(
            (1.0..=16.0).contains(&self.restart_popsize_factor),
            "study.restart_popsize_factor",
            "be between 1 and 16",
            self.restart_popsize_factor,
        )?;
        Ok(())
    }
}

/// `Err("KEY must MUST, got VALUE")` unless `ok`: the message of a setting out of range.
fn require(ok: bool, key: &str, must: &str, value: impl std::fmt::Display) -> Result<(), String> {
    if ok {
        Ok(())
    } else {
        Err(format!("{key} must {must}, got {value}"))
    }
}

/// The presets shipped with clothwm: name, what it is for, TOML text.
pub use presets::PRESETS;

/// Figures and tables of the report: the `[report]` section, defined with the run
/// directory's format so the report reads it without the study.
pub use runformat::ReportConfig;

/// Errors loading a configuration (the loader is the `presets` crate's).
pub use presets::{ConfigError, Source};

impl Config {
    /// Loads the configuration `source` names; every value is checked ([`Config::validate`]).
    pub fn from_source(source: &Source) -> Result<Self, ConfigError> {
        Self::from_table(source.table()?, &source.origin())
    }

    /// Parses a TOML document; `origin` names it in errors.
    pub fn from_toml(text: &str, origin: &str) -> Result<Self, ConfigError> {
        Self::from_table(presets::parse(text, origin)?, origin)
    }

    /// Loads a TOML file.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        Self::from_source(&Source::File(path.to_path_buf()))
    }

    /// One of the embedded presets (`smoke`, `quick`, `paper`, `paper-variations`).
    pub fn preset(name: &str) -> Result<Self, ConfigError> {
        Self::from_source(&Source::Preset(name.to_string()))
    }

    fn from_table(table: toml::Table, origin: &str) -> Result<Self, ConfigError> {
        presets::from_table::<Self>(table, origin)?.checked(origin)
    }

    /// The config if every value is in range ([`Config::validate`]); `origin` names it in
    /// the error.
    fn checked(self, origin: &str) -> Result<Self, ConfigError> {
        self.validate().map_err(|message| ConfigError::Parse {
            origin: origin.to_string(),
            message,
        })?;
        Ok(self)
    }

    /// Checks that every value is in range, so that a bad one (a NaN σ0, zero seeds, a
    /// population of one) is refused when the config is loaded, before any work; the
    /// message names the key. What only running the study needs beyond this is
    /// [`Config::validate_experiment`]; the env's own settings are checked by the env.
    pub fn validate(&self) -> Result<(), String> {
        self.policy.validate()?;
        self.study.validate()?;
        self.dream.validate()?;
        self.plan.validate()?;
        self.report.validate().map_err(|m| format!("report: {m}"))?;
        self.dynamics.validate()?;
        // CMA-ES checks its settings whatever the dimension when a search starts; a
        // one-parameter search checks them now.
        cmaes::Cmaes::new(&[0.0], self.cmaes.clone()).map_err(|e| format!("cmaes: {e}"))?;
        self.vae.validate().map_err(|e| e.to_string())?;
        for procedure in [Procedure::Iterative, Procedure::Dream, Procedure::Plan] {
            self.mdrnn_for(procedure)
                .validate()
                .map_err(|e| e.to_string())?;
        }
        Ok(())
    }

    /// Checks what running the study with `seeds` seeds needs beyond values in range: at
    /// least one seed, V's 64 × 64 images, and held-out cloths that are not training's.
    pub fn validate_experiment(&self, seeds: usize) -> Result<(), String> {
        if seeds == 0 {
            return Err("the number of seeds (--seeds, or study.seeds) must be at least 1".into());
        }
        let s = &self.study;
        let v = &self.env.variations;
        if s.heldout_variations > 0 && v.count > 0 && s.heldout_variation_seed == v.seed {
            return Err("study.heldout_variation_seed equals env.variations.seed: the held-out cloths would be training's own; choose another seed".into());
        }
        let r = &self.env.render;
        if (r.width, r.height) != (64, 64) {
            return Err(
                "env.render must be 64 × 64: V and the CNN controller read 64 × 64 images".into(),
            );
        }
        Ok(())
    }

    /// `[mdrnn]` for variants trained by `procedure`: with `[dream.mdrnn]`'s or
    /// `[plan.mdrnn]`'s overrides for the variants beyond the study.
    pub fn mdrnn_for(&self, procedure: Procedure) -> worldmodel::MdrnnConfig {
        let mut m = self.mdrnn.clone();
        match procedure {
            Procedure::Dream => self.dream.mdrnn.apply(&mut m),
            Procedure::Plan => self.plan.mdrnn.apply(&mut m),
            Procedure::Iterative | Procedure::OneShot => {}
        }
        m
    }

    /// Sets one value by its dotted key, e.g. `cmaes.popsize` = `16` or `env.horizon` = `50`:
    /// the value is read as a TOML value (a number, `true`, `[96, 58]`, a quoted string),
    /// or as a plain string when it is not one. An unknown key or a value of the wrong type
    /// is an error naming the key.
    pub fn set(&mut self, key: &str, value: &str) -> Result<(), ConfigError> {
        let origin = format!("setting {key}={value}");
        let config: Self =
            presets::set(&*self, key, value).map_err(|message| ConfigError::Parse {
                origin: origin.clone(),
                message,
            })?;
        *self = config.checked(&origin)?;
        Ok(())
    }

    /// The configuration as TOML (every field, defaults included).
    pub fn to_toml(&self) -> String {
        toml::to_string_pretty(self).unwrap_or_else(|e| format!("# cannot serialise: {e}\n"))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_presets_crate_knows_every_section() {
        let root = toml::Table::try_from(Config::default()).unwrap();
        let mut sections: Vec<&str> = root.keys().map(String::as_str).collect();
        let mut known = presets::SECTIONS.to_vec();
        sections.sort_unstable();
        known.sort_unstable();
        assert_eq!(sections, known);
    }

    #[test]
    fn every_preset_parses() {
        for (name, _, _) in PRESETS {
            Config::preset(name).unwrap_or_else(|e| panic!("{e}"));
        }
    }

    #[test]
    fn presets_differ_in_resolution() {
        let grid = |n| Config::preset(n).unwrap().env.sim.cloth.grid_dims();
        let [s, q, p] = [grid("smoke"), grid("quick"), grid("paper")];
        assert!(s[0] * s[1] < q[0] * q[1] && q[0] * q[1] < p[0] * p[1]);
        assert_eq!(p, [96, 58], "paper uses SoftGym's resolution");
    }

    #[test]
    fn paper_starts_in_one_state_and_its_variant_draws_softgyms_variations() {
        let paper = Config::preset("paper").unwrap();
        let varied = Config::preset("paper-variations").unwrap();
        assert_eq!(
            paper.env.variations.count, 0,
            "the study's single start state"
        );
        assert_eq!(varied.env.variations.count, 1000);
        let mut same = varied.clone();
        same.env.variations = paper.env.variations.clone();
        assert_eq!(same, paper, "the two differ only in their variations");
    }

    #[test]
    fn unknown_key_is_an_error_naming_it() {
        let err = Config::from_toml("[env]\nhorizn = 5\n", "test").unwrap_err();
        let msg = err.to_string();
        assert!(msg.contains("horizn"), "{msg}");
    }

    #[test]
    fn ill_typed_value_is_an_error_naming_the_key() {
        let err = Config::from_toml("[env]\nhorizon = \"long\"\n", "test").unwrap_err();
        let msg = err.to_string();
        assert!(msg.contains("horizon"), "{msg}");
    }

    #[test]
    fn nested_unknown_key_is_an_error() {
        let err = Config::from_toml("[env.sim.cloth]\nmass = 1.0\n", "test").unwrap_err();
        assert!(err.to_string().contains("mass"), "{err}");
    }

    #[test]
    fn unknown_preset_lists_the_available_ones() {
        let err = Config::preset("fast").unwrap_err().to_string();
        assert!(err.contains("fast") && err.contains("smoke") && err.contains("paper"));
    }

    #[test]
    fn set_changes_one_value_and_names_bad_keys() {
        let mut cfg = Config::preset("quick").unwrap();
        cfg.set("cmaes.popsize", "16").unwrap();
        cfg.set("study.rollouts_per_candidate", "4").unwrap();
        cfg.set("env.sim.cloth.grid", "[40, 24]").unwrap();
        cfg.set("study.device", "cpu").unwrap();
        let mut want = Config::preset("quick").unwrap();
        want.cmaes.popsize = Some(16);
        want.study.rollouts_per_candidate = 4;
        want.env.sim.cloth.grid = Some([40, 24]);
        assert_eq!(cfg, want);
        for (key, value, named) in [
            ("cmaes.popsiz", "3", "popsiz"),
            ("cmaez.popsize", "3", "cmaez"),
            ("study.iterations", "many", "iterations"),
            ("env..horizon", "3", "dotted"),
        ] {
            let err = cfg.set(key, value).unwrap_err().to_string();
            assert!(err.contains(named), "{key}: {err}");
        }
        assert_eq!(cfg, want, "a refused value changes nothing");
    }

    #[test]
    fn round_trips_through_toml() {
        let cfg = Config::preset("quick").unwrap();
        let again = Config::from_toml(&cfg.to_toml(), "round trip").unwrap();
        assert_eq!(cfg, again);
    }

    #[test]
    fn a_value_out_of_range_is_refused_on_loading_naming_the_key() {
        for (key, value, named) in [
            ("cmaes.sigma0", "nan", "sigma0"),
            ("cmaes.sigma0", "0", "sigma0"),
            ("cmaes.popsize", "1", "popsize"),
            ("cmaes.popsize", "0", "popsize"),
            ("study.seeds", "0", "study.seeds"),
            (
                "study.rollouts_per_candidate",
                "0",
                "rollouts_per_candidate",
            ),
            ("study.holdout_fraction", "1.0", "holdout_fraction"),
            ("study.memory_sigma_scale", "nan", "memory_sigma_scale"),
            ("study.state_sigma_scale", "0", "state_sigma_scale"),
            ("study.controller_init_scale", "-1", "controller_init_scale"),
            ("study.variants", "\"kp-foo\"", "study.variants"),
            (
                "study.until_decided.seeds_per_round",
                "0",
                "seeds_per_round",
            ),
            ("report.threshold_fraction", "0", "threshold_fraction"),
            ("vae.learning_rate", "-1", "learning_rate"),
            ("dream.mdrnn.reward_weight", "inf", "weights"),
        ] {
            let mut cfg = Config::preset("smoke").unwrap();
            let err = cfg.set(key, value).unwrap_err().to_string();
            assert!(err.contains(named), "{key}={value}: {err}");
            assert_eq!(
                cfg,
                Config::preset("smoke").unwrap(),
                "{key}: nothing changed"
            );
            let text = format!(
                "[{}]\n{} = {value}\n",
                key.split('.').next().unwrap(),
                key.split_once('.').unwrap().1
            );
            let err = Config::from_toml(&text, "file.toml")
                .unwrap_err()
                .to_string();
            assert!(
                err.contains("file.toml") && err.contains(named),
                "{text}: {err}"
            );
        }
    }

    #[test]
    fn running_the_study_needs_a_seed_64_pixel_images_and_unseen_held_out_cloths() {
        let smoke = Config::preset("smoke").unwrap();
        assert_eq!(smoke.validate_experiment(1), Ok(()));
        let err = smoke.validate_experiment(0).unwrap_err();
        assert!(err.contains("--seeds"), "{err}");
        let mut big = smoke.clone();
        big.set("env.render.width", "128").unwrap();
        assert!(big.validate_experiment(1).unwrap_err().contains("64 × 64"));
        let mut same = Config::preset("paper-variations").unwrap();
        same.study.heldout_variation_seed = same.env.variations.seed;
        assert!(
            same.validate_experiment(1)
                .unwrap_err()
                .contains("heldout_variation_seed")
        );
    }
}
