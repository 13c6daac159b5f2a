//! Policies that ship with the environment: `random`, `brownian`, `zero` and the `scripted`
//! fold that proves the simulator can fold and sets the top of every plot.

use glam::Vec3A;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use serde::{Deserialize, Serialize};

use crate::cem::{CemConfig, CemOraclePolicy};
use crate::env::{ACTION_DIM, Action, ClothFoldEnv, NUM_PICKERS, Observation};
use crate::layout;

/// A policy maps the current observation (and, for oracles, the environment) to an action.
///
/// Environment policies may read the full state (the scripted oracle reads corner
/// positions); learned controllers read only the observation.
pub trait Policy {
    /// Called at the start of every episode with that episode's seed.
    fn reset(&mut self, seed: u64);
    /// The action for the current state.
    fn act(&mut self, obs: &Observation, env: &ClothFoldEnv) -> Action;
}

/// The built-in policies, by name.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PolicyKind {
    /// Uniform in the action box each step (the study's data collection).
    Random,
    /// A random walk in action space: each step adds Gaussian noise to the last action.
    Brownian,
    /// All zeros: pickers stay put and hold nothing.
    Zero,
    /// The hand-written fold.
    Scripted,
    /// SoftGym's dynamics oracle: CEM over action sequences scored by the simulator
    /// ([`crate::cem::CemOraclePolicy`], settings in `[policy.cem]`).
    #[serde(rename = "cem-oracle")]
    CemOracle,
}

impl PolicyKind {
    /// All policy names, for help texts and errors.
    pub const NAMES: [&'static str; 5] = ["random", "brownian", "zero", "scripted", "cem-oracle"];

    /// The policy's name.
    pub fn name(self) -> &'static str {
        match self {
            Self::Random => "random",
            Self::Brownian => "brownian",
            Self::Zero => "zero",
            Self::Scripted => "scripted",
            Self::CemOracle => "cem-oracle",
        }
    }
}

impl std::str::FromStr for PolicyKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "random" => Ok(Self::Random),
            "brownian" => Ok(Self::Brownian),
            "zero" => Ok(Self::Zero),
            "scripted" => Ok(Self::Scripted),
            "cem-oracle" => Ok(Self::CemOracle),
            other => Err(format!(
                "unknown policy `{other}`; choose one of: {}",
                Self::NAMES.join(", ")
            )),
        }
    }
}

/// Parameters of the built-in policies.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PolicyConfig {
    /// Standard deviation of the Brownian policy's per-step action change. Default 0.3.
    pub brownian_std: f32,
    /// The scripted fold's waypoints.
    pub scripted: ScriptedConfig,
    /// The CEM planner of the `cem-oracle` policy (and of the study's planning variants).
    pub cem: CemConfig,
}

impl PolicyConfig {
    /// Checks every value is in range; the error names the key.
    pub fn validate(&self) -> Result<(), String> {
        self.cem.validate()
    }
}

/// The scripted fold: hover over the A corners, descend and pick, carry along an arc to the
/// mirrored B corners, lower, release, lift away.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ScriptedConfig {
    /// Height of the picker centres above a corner before descending, metres. Default 0.1.
    pub hover_height_m: f32,
    /// Peak height of the carrying arc above the straight line A → B, as a fraction of the
    /// A–B distance. Default 0.35.
    pub arc_height_frac: f32,
    /// Env steps spent on the carry. Default 20.
    pub carry_steps: usize,
    /// Gap left between the held corner and the B corner when releasing, metres. Default 0.02.
    pub release_gap_m: f32,
    /// Height the pickers rise to after releasing, metres. Default 0.15.
    pub retreat_height_m: f32,
    /// Largest number of steps any single phase may take before moving on. Default 15.
    pub phase_timeout_steps: usize,
}

impl Default for PolicyConfig {
    fn default() -> Self {
        Self {
            brownian_std: 0.3,
            scripted: ScriptedConfig::default(),
            cem: CemConfig::default(),
        }
    }
}

impl Default for ScriptedConfig {
    fn default() -> Self {
        Self {
            hover_height_m: 0.1,
            arc_height_frac: 0.35,
            carry_steps: 20,
            release_gap_m: 0.02,
            retreat_height_m: 0.15,
            phase_timeout_steps: 15,
        }
    }
}

/// Builds a policy by kind. `config` must have passed [`PolicyConfig::validate`] (every
/// loaded configuration has).
pub fn make_policy(kind: PolicyKind, config: &PolicyConfig) -> Box<dyn Policy + Send> {
    match kind {
        PolicyKind::Random => Box::new(RandomPolicy::new()),
        PolicyKind::Brownian => Box::new(BrownianPolicy::new(config.brownian_std)),
        PolicyKind::Zero => Box::new(ZeroPolicy),
        PolicyKind::Scripted => Box::new(ScriptedPolicy::new(config.scripted.clone())),
        PolicyKind::CemOracle => Box::new(
            CemOraclePolicy::new(config.cem.clone())
                .expect("policy.cem is checked with the config"),
        ),
    }
}

/// Uniform random actions in [−1, 1]⁸, seeded per episode.
pub struct RandomPolicy {
    rng: ChaCha8Rng,
}

impl RandomPolicy {
    /// A random policy (reseeded by `reset`).
    pub fn new() -> Self {
        Self {
            rng: ChaCha8Rng::seed_from_u64(0),
        }
    }
}

impl Default for RandomPolicy {
    fn default() -> Self {
        Self::new()
    }
}

impl Policy for RandomPolicy {
    fn reset(&mut self, seed: u64) {
        self.rng = ChaCha8Rng::seed_from_u64(seed);
    }
    fn act(&mut self, _obs: &Observation, _env: &ClothFoldEnv) -> Action {
        std::array::from_fn(|_| self.rng.random_range(-1.0f32..=1.0))
    }
}

/// A random walk in action space, clipped to [−1, 1].
pub struct BrownianPolicy {
    rng: ChaCha8Rng,
    noise: Normal<f32>,
    last: Action,
}

impl BrownianPolicy {
    /// A Brownian policy with per-step standard deviation `std` (non-finite or negative
    /// values are treated as 0).
    pub fn new(std: f32) -> Self {
        let std = if std.is_finite() { std.max(0.0) } else { 0.0 };
        Self {
            rng: ChaCha8Rng::seed_from_u64(0),
            noise: Normal::new(0.0, std).unwrap_or(Normal::new(0.0, 0.0).expect("zero std")),
            last: [0.0; ACTION_DIM],
        }
    }
}

impl Policy for BrownianPolicy {
    fn reset(&mut self, seed: u64) {
        self.rng = ChaCha8Rng::seed_from_u64(seed);
        self.last = [0.0; ACTION_DIM];
    }
    fn act(&mut self, _obs: &Observation, _env: &ClothFoldEnv) -> Action {
        for a in &mut self.last {
            *a = (*a + self.noise.sample(&mut self.rng)).clamp(-1.0, 1.0);
        }
        self.last
    }
}

/// Does nothing.
pub struct ZeroPolicy;

impl Policy for ZeroPolicy {
    fn reset(&mut self, _seed: u64) {}
    fn act(&mut self, _obs: &Observation, _env: &ClothFoldEnv) -> Action {
        [0.0; ACTION_DIM]
    }
}

/// The phases of the scripted fold, in order.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Phase {
    /// Move above the A corners.
    Approach,
    /// Descend with the pick flag on until both pickers hold a particle.
    Descend,
    /// Carry along an arc to just above the B corners (progress in steps).
    Carry(usize),
    /// Open the grippers.
    Release,
    /// Rise away from the cloth, then hold still.
    Retreat,
    /// Stay put.
    Done,
}

/// The hand-written fold. Works for any variation: it reads the corners' positions.
pub struct ScriptedPolicy {
    config: ScriptedConfig,
    phase: Phase,
    phase_steps: usize,
    /// Where each picker's held corner starts the carry and where it should end.
    carry: [(Vec3A, Vec3A); NUM_PICKERS],
}

impl ScriptedPolicy {
    /// A scripted fold with the given waypoints.
    pub fn new(config: ScriptedConfig) -> Self {
        Self {
            config,
            phase: Phase::Approach,
            phase_steps: 0,
            carry: [(Vec3A::ZERO, Vec3A::ZERO); NUM_PICKERS],
        }
    }

    fn next_phase(&mut self, phase: Phase) {
        self.phase = phase;
        self.phase_steps = 0;
    }
}

impl Policy for ScriptedPolicy {
    fn reset(&mut self, _seed: u64) {
        self.next_phase(Phase::Approach);
    }

    fn act(&mut self, _obs: &Observation, env: &ClothFoldEnv) -> Action {
        let sim = env.sim();
        let pos = sim.positions();
        let pickers = sim.pickers();
        let [a0, a1, b0, b1] = layout::corners(sim.grid());
        let (a_corners, b_corners) = ([a0, a1], [b0, b1]);
        let c = &self.config;
        let r = sim.params().picker.radius_m;
        let step_reach = env.config().action.max_displacement_m * env.config().action_repeat as f32;
        let close = |p: Vec3A, t: Vec3A| (p - t).abs().max_element() < 1e-3;
        self.phase_steps += 1;
        let timed_out = self.phase_steps > c.phase_timeout_steps;

        let mut targets = [Vec3A::ZERO; NUM_PICKERS];
        let mut pick = [false; NUM_PICKERS];
        match self.phase {
            Phase::Approach => {
                for i in 0..NUM_PICKERS {
                    targets[i] = pos[a_corners[i]] + Vec3A::Y * c.hover_height_m;
                }
                if (0..NUM_PICKERS).all(|i| close(pickers[i].pos, targets[i])) || timed_out {
                    self.next_phase(Phase::Descend);
                }
            }
            Phase::Descend => {
                for i in 0..NUM_PICKERS {
                    pick[i] = true;
                    // Hold position once this picker has its particle.
                    targets[i] = if pickers[i].held.is_some() {
                        pickers[i].pos
                    } else {
                        pos[a_corners[i]] + Vec3A::Y * (0.5 * r)
                    };
                }
                if pickers.iter().all(|p| p.held.is_some()) || timed_out {
                    for i in 0..NUM_PICKERS {
                        // Carry so that the held particle (not the picker centre, which
                        // holds it at an offset) ends one layer plus the gap above B.
                        let offset = pickers[i]
                            .held
                            .map_or(Vec3A::ZERO, |h| pickers[i].pos - pos[h]);
                        let layer = sim.collision_distance_m() + c.release_gap_m;
                        let above_b = pos[b_corners[i]] + Vec3A::Y * layer + offset;
                        self.carry[i] = (pickers[i].pos, above_b);
                    }
                    self.next_phase(Phase::Carry(0));
                }
            }
            Phase::Carry(k) => {
                let n = c.carry_steps.max(1);
                let s = ((k + 1) as f32 / n as f32).min(1.0);
                for i in 0..NUM_PICKERS {
                    pick[i] = true;
                    let (from, to) = self.carry[i];
                    let lift = c.arc_height_frac * from.distance(to);
                    targets[i] =
                        from.lerp(to, s) + Vec3A::Y * (lift * (std::f32::consts::PI * s).sin());
                }
                let arrived = (0..NUM_PICKERS).all(|i| close(pickers[i].pos, targets[i]));
                if k + 1 >= n && (arrived || self.phase_steps > c.phase_timeout_steps) {
                    self.next_phase(Phase::Release);
                } else {
                    self.phase = Phase::Carry((k + 1).min(n));
                }
            }
            Phase::Release => {
                for i in 0..NUM_PICKERS {
                    targets[i] = pickers[i].pos;
                }
                self.next_phase(Phase::Retreat);
            }
            Phase::Retreat => {
                for i in 0..NUM_PICKERS {
                    let p = pickers[i].pos;
                    targets[i] = Vec3A::new(p.x, c.retreat_height_m, p.z);
                }
                if (0..NUM_PICKERS).all(|i| close(pickers[i].pos, targets[i])) || timed_out {
                    self.next_phase(Phase::Done);
                }
            }
            Phase::Done => {
                for i in 0..NUM_PICKERS {
                    targets[i] = pickers[i].pos;
                }
            }
        }

        let mut action = [0.0; ACTION_DIM];
        for i in 0..NUM_PICKERS {
            let d = (targets[i] - pickers[i].pos) / step_reach;
            action[4 * i..4 * i + 3].copy_from_slice(&[d.x, d.y, d.z]);
            action[4 * i + 3] = if pick[i] { 1.0 } else { -1.0 };
        }
        action.map(|v| v.clamp(-1.0, 1.0))
    }
}
