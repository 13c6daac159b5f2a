//! Policies that ship with the environment: `random`, `brownian`, `zero`, the `pick-drag`
//! exploration that grasps, and the `scripted` fold that proves the simulator can fold and
//! sets the top of every plot.

use clothsim::Sim;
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
    /// Exploration that grasps: each picker picks a random particle, drags it along a random
    /// path, releases it and lets the cloth settle, again and again
    /// ([`PickDragPolicy`], settings in `[policy.pick_drag]`).
    #[serde(rename = "pick-drag")]
    PickDrag,
    /// The hand-written fold.
    Scripted,
    /// SoftGym's dynamics oracle: CEM over action sequences scored by the simulator
    /// ([`crate::cem::CemOraclePolicy`], settings in `[policy.cem]`).
    #[serde(rename = "cem-oracle")]
    CemOracle,
}

impl PolicyKind {
    /// All policy names, for help texts and errors.
    pub const NAMES: [&'static str; 6] = [
        "random",
        "brownian",
        "zero",
        "pick-drag",
        "scripted",
        "cem-oracle",
    ];

    /// The policy's name.
    pub fn name(self) -> &'static str {
        match self {
            Self::Random => "random",
            Self::Brownian => "brownian",
            Self::Zero => "zero",
            Self::PickDrag => "pick-drag",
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
            "pick-drag" => Ok(Self::PickDrag),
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
    /// The pick-drag exploration's strokes.
    pub pick_drag: PickDragConfig,
    /// The scripted fold's waypoints.
    pub scripted: ScriptedConfig,
    /// The CEM planner of the `cem-oracle` policy (and of the study's planning variants).
    pub cem: CemConfig,
}

impl PolicyConfig {
    /// Checks every value is in range; the error names the key.
    pub fn validate(&self) -> Result<(), String> {
        self.pick_drag.validate()?;
        self.cem.validate()
    }
}

/// The `pick-drag` exploration: strokes of grasp, drag, release and settle, with every
/// stroke's particle, path and pace drawn from the episode's seed.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PickDragConfig {
    /// Height above the chosen particle a picker moves to before it descends to grasp,
    /// metres. Default 0.08.
    pub hover_height_m: f32,
    /// Range of a drag's horizontal distance, metres. Default [0.05, 0.3].
    pub distance_range_m: [f32; 2],
    /// Range of the peak height a drag lifts the held particle by, metres. Default [0.0, 0.2].
    pub lift_range_m: [f32; 2],
    /// Range of a drag's pace, as a fraction of the largest move per env step. Default
    /// [0.3, 1.0].
    pub pace_range: [f32; 2],
    /// Range of env steps the cloth is left to settle after a release. Default [1, 4].
    pub settle_steps_range: [usize; 2],
    /// Chance that a stroke moves both pickers together (one drag for both, started when
    /// both hold); otherwise each picker drags on its own path. Default 0.5.
    pub together_probability: f32,
    /// Largest number of steps reaching or grasping a particle may take before the stroke
    /// is given up. Default 12.
    pub phase_timeout_steps: usize,
}

impl Default for PickDragConfig {
    fn default() -> Self {
        Self {
            hover_height_m: 0.08,
            distance_range_m: [0.05, 0.3],
            lift_range_m: [0.0, 0.2],
            pace_range: [0.3, 1.0],
            settle_steps_range: [1, 4],
            together_probability: 0.5,
            phase_timeout_steps: 12,
        }
    }
}

impl PickDragConfig {
    /// Checks every value is in range; the error names the key.
    pub fn validate(&self) -> Result<(), String> {
        let key = |name: &str| format!("policy.pick_drag.{name}");
        let range = |name: &str, [lo, hi]: [f32; 2], min: f32| {
            if lo.is_finite() && hi.is_finite() && min <= lo && lo <= hi {
                Ok(())
            } else {
                Err(format!(
                    "{} = [{lo}, {hi}]: needs {min} <= low <= high, finite",
                    key(name)
                ))
            }
        };
        range("distance_range_m", self.distance_range_m, 0.0)?;
        range("lift_range_m", self.lift_range_m, 0.0)?;
        range("pace_range", self.pace_range, 0.0)?;
        if !(self.pace_range[0] > 0.0 && self.pace_range[1] <= 1.0) {
            return Err(format!(
                "{} = {:?}: a pace is a fraction of the largest move, in (0, 1]",
                key("pace_range"),
                self.pace_range
            ));
        }
        if !(self.hover_height_m.is_finite() && self.hover_height_m >= 0.0) {
            return Err(format!(
                "{} = {}: needs a height >= 0",
                key("hover_height_m"),
                self.hover_height_m
            ));
        }
        let [lo, hi] = self.settle_steps_range;
        if lo > hi {
            return Err(format!(
                "{} = [{lo}, {hi}]: needs low <= high",
                key("settle_steps_range")
            ));
        }
        if !(0.0..=1.0).contains(&self.together_probability) {
            return Err(format!(
                "{} = {}: a probability, in [0, 1]",
                key("together_probability"),
                self.together_probability
            ));
        }
        if self.phase_timeout_steps == 0 {
            return Err(format!("{} must be at least 1", key("phase_timeout_steps")));
        }
        Ok(())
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
            pick_drag: PickDragConfig::default(),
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
        PolicyKind::PickDrag => Box::new(PickDragPolicy::new(config.pick_drag.clone())),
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

/// What one picker of the pick-drag exploration is doing.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Stroke {
    /// Move above the chosen particle.
    Reach(usize),
    /// Descend onto it, pick flag on, until it is held.
    Grasp(usize),
    /// Holding, waiting for the other picker to hold too (a stroke together).
    Wait,
    /// Carry the held particle along the path, step `k` of `n`.
    Drag {
        k: usize,
        n: usize,
        from: Vec3A,
        to: Vec3A,
        lift: f32,
    },
    /// Let go, then leave the cloth be for this many more steps.
    Settle(usize),
    /// The stroke is over: wait for the other picker before the next one.
    Idle,
}

/// One drag's path, drawn at the start of a stroke.
#[derive(Clone, Copy, Debug, PartialEq)]
struct DragPath {
    /// Horizontal displacement of the held particle, metres.
    offset: Vec3A,
    /// Peak height of the arc above the straight line, metres.
    lift: f32,
    /// Fraction of the largest move per env step.
    pace: f32,
}

/// Exploration that grasps, so that a learned model sees what matters: the cloth pulled by
/// a held particle. Each stroke, every picker goes above a random particle, descends and
/// grasps it, drags it along a random arc (direction, distance, lift and pace drawn per
/// stroke), releases it and lets the cloth settle for a few steps. A stroke moves both
/// pickers together (one path, started once both hold) or each on its own path.
pub struct PickDragPolicy {
    config: PickDragConfig,
    rng: ChaCha8Rng,
    stroke: [Stroke; NUM_PICKERS],
    stage_steps: [usize; NUM_PICKERS],
    paths: [DragPath; NUM_PICKERS],
    together: bool,
}

impl PickDragPolicy {
    /// A pick-drag exploration with the given strokes (reseeded by `reset`).
    pub fn new(config: PickDragConfig) -> Self {
        let path = DragPath {
            offset: Vec3A::ZERO,
            lift: 0.0,
            pace: 1.0,
        };
        Self {
            config,
            rng: ChaCha8Rng::seed_from_u64(0),
            stroke: [Stroke::Idle; NUM_PICKERS],
            stage_steps: [0; NUM_PICKERS],
            paths: [path; NUM_PICKERS],
            together: false,
        }
    }

    fn draw(&mut self, [lo, hi]: [f32; 2]) -> f32 {
        if lo < hi {
            self.rng.random_range(lo..=hi)
        } else {
            lo
        }
    }

    fn draw_path(&mut self) -> DragPath {
        let angle = self.rng.random_range(0.0..std::f32::consts::TAU);
        let distance = self.draw(self.config.distance_range_m);
        DragPath {
            offset: Vec3A::new(angle.cos(), 0.0, angle.sin()) * distance,
            lift: self.draw(self.config.lift_range_m),
            pace: self.draw(self.config.pace_range),
        }
    }

    /// Starts a stroke for both pickers on a cloth of `particles` particles.
    fn start_stroke(&mut self, particles: usize) {
        self.together = self.rng.random::<f32>() < self.config.together_probability;
        let shared = self.draw_path();
        for i in 0..NUM_PICKERS {
            self.paths[i] = if self.together || i == 0 {
                shared
            } else {
                self.draw_path()
            };
            let particle = self.rng.random_range(0..particles);
            self.set(i, Stroke::Reach(particle));
        }
    }

    fn set(&mut self, picker: usize, stroke: Stroke) {
        self.stroke[picker] = stroke;
        self.stage_steps[picker] = 0;
    }

    fn settle(&mut self, picker: usize) {
        let [lo, hi] = self.config.settle_steps_range;
        let steps = self.rng.random_range(lo..=hi);
        self.set(picker, Stroke::Settle(steps));
    }

    /// The drag of `picker` along its path, from where it is now.
    fn drag(&self, picker: usize, from: Vec3A, step_reach: f32, env: &ClothFoldEnv) -> Stroke {
        let path = self.paths[picker];
        let to = env.clip_to_box(from + path.offset);
        let per_step = (path.pace * step_reach).max(f32::EPSILON);
        let n = ((from.distance(to) / per_step).ceil() as usize).max(1);
        Stroke::Drag {
            k: 0,
            n,
            from,
            to,
            lift: path.lift,
        }
    }
}

impl Policy for PickDragPolicy {
    fn reset(&mut self, seed: u64) {
        self.rng = ChaCha8Rng::seed_from_u64(seed);
        self.stroke = [Stroke::Idle; NUM_PICKERS];
        self.stage_steps = [0; NUM_PICKERS];
    }

    fn act(&mut self, _obs: &Observation, env: &ClothFoldEnv) -> Action {
        let sim = env.sim();
        let pos = sim.positions();
        let pickers = sim.pickers();
        let r = sim.params().picker.radius_m;
        let step_reach = env.config().action.max_displacement_m * env.config().action_repeat as f32;
        let timeout = self.config.phase_timeout_steps;
        if self.stroke.iter().all(|s| *s == Stroke::Idle) {
            self.start_stroke(pos.len());
        }
        // A stroke together starts its drag once both hold, or alone once the other gave up.
        let waiting = |s: &Stroke| matches!(s, Stroke::Reach(_) | Stroke::Grasp(_) | Stroke::Wait);
        let stroke = self.stroke;
        for (i, picker) in pickers.iter().enumerate() {
            let other = stroke[1 - i];
            if stroke[i] == Stroke::Wait && (other == Stroke::Wait || !waiting(&other)) {
                self.stroke[i] = self.drag(i, picker.pos, step_reach, env);
            }
        }

        let mut action = [0.0; ACTION_DIM];
        for i in 0..NUM_PICKERS {
            self.stage_steps[i] += 1;
            let here = pickers[i].pos;
            let timed_out = self.stage_steps[i] > timeout;
            let (target, pick) = match self.stroke[i] {
                Stroke::Reach(p) => {
                    let target = pos[p] + Vec3A::Y * self.config.hover_height_m;
                    if here.distance(target) < 1e-3 || timed_out {
                        self.set(i, Stroke::Grasp(p));
                    }
                    (target, false)
                }
                Stroke::Grasp(p) => {
                    if pickers[i].held.is_some() {
                        let next = if self.together {
                            Stroke::Wait
                        } else {
                            self.drag(i, here, step_reach, env)
                        };
                        self.set(i, next);
                        (here, true)
                    } else {
                        if timed_out {
                            self.settle(i);
                        }
                        (pos[p] + Vec3A::Y * (0.5 * r), true)
                    }
                }
                Stroke::Wait => (here, true),
                Stroke::Drag {
                    k,
                    n,
                    from,
                    to,
                    lift,
                } => {
                    let s = (k + 1) as f32 / n as f32;
                    let target =
                        from.lerp(to, s) + Vec3A::Y * (lift * (std::f32::consts::PI * s).sin());
                    if k + 1 >= n || pickers[i].held.is_none() {
                        self.settle(i);
                    } else {
                        self.stroke[i] = Stroke::Drag {
                            k: k + 1,
                            n,
                            from,
                            to,
                            lift,
                        };
                    }
                    (target, true)
                }
                Stroke::Settle(left) => {
                    self.stroke[i] = if left <= 1 {
                        Stroke::Idle
                    } else {
                        Stroke::Settle(left - 1)
                    };
                    (here, false)
                }
                Stroke::Idle => (here, false),
            };
            let d = (target - here) / step_reach;
            action[4 * i..4 * i + 3].copy_from_slice(&[d.x, d.y, d.z]);
            action[4 * i + 3] = if pick { 1.0 } else { -1.0 };
        }
        action.map(|v| v.clamp(-1.0, 1.0))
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

/// One pick and place by both pickers: each goes above its pick particle, descends with
/// the pick flag on until it holds it, carries it along an arc to just above its place
/// particle, lets go and rises (the [`ScriptedConfig`] waypoints). The scripted fold is
/// this motion from the A corners to the B corners; a controller in `pick-place` mode
/// chooses the particles ([`PickPlaceMotion::toward`]).
#[derive(Clone, Debug)]
pub struct PickPlaceMotion {
    config: ScriptedConfig,
    phase: Phase,
    phase_steps: usize,
    /// Each picker's particle to pick and the particle to lay it on.
    pick: [usize; NUM_PICKERS],
    place: [usize; NUM_PICKERS],
    /// Where each picker's held particle starts the carry and where it should end.
    carry: [(Vec3A, Vec3A); NUM_PICKERS],
}

impl PickPlaceMotion {
    /// Picker `i` moves particle `pick[i]` onto particle `place[i]`.
    pub fn new(
        config: ScriptedConfig,
        pick: [usize; NUM_PICKERS],
        place: [usize; NUM_PICKERS],
    ) -> Self {
        Self {
            config,
            phase: Phase::Approach,
            phase_steps: 0,
            pick,
            place,
            carry: [(Vec3A::ZERO, Vec3A::ZERO); NUM_PICKERS],
        }
    }

    /// The motion toward two points per picker, each an offset in the floor plane (x, z)
    /// from that picker's centre now: the particles nearest to them (horizontally) are
    /// the ones picked and placed on.
    pub fn toward(
        config: ScriptedConfig,
        sim: &Sim,
        offsets: [[[f32; 2]; 2]; NUM_PICKERS],
    ) -> Self {
        let pickers = sim.pickers();
        let nearest = |i: usize, [dx, dz]: [f32; 2]| {
            let (x, z) = (pickers[i].pos.x + dx, pickers[i].pos.z + dz);
            let d2 = |p: &Vec3A| (p.x - x).powi(2) + (p.z - z).powi(2);
            let pos = sim.positions();
            (0..pos.len())
                .min_by(|&a, &b| d2(&pos[a]).total_cmp(&d2(&pos[b])))
                .unwrap_or(0)
        };
        let pick = std::array::from_fn(|i| nearest(i, offsets[i][0]));
        let place = std::array::from_fn(|i| nearest(i, offsets[i][1]));
        Self::new(config, pick, place)
    }

    /// True once the pickers have let go and risen: from here they hold still.
    pub fn done(&self) -> bool {
        self.phase == Phase::Done
    }

    fn next_phase(&mut self, phase: Phase) {
        self.phase = phase;
        self.phase_steps = 0;
    }

    /// The next action.
    pub fn act(&mut self, env: &ClothFoldEnv) -> Action {
        let sim = env.sim();
        let pos = sim.positions();
        let pickers = sim.pickers();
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
                    targets[i] = pos[self.pick[i]] + Vec3A::Y * c.hover_height_m;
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
                        pos[self.pick[i]] + Vec3A::Y * (0.5 * r)
                    };
                }
                if pickers.iter().all(|p| p.held.is_some()) || timed_out {
                    for i in 0..NUM_PICKERS {
                        // Carry so that the held particle (not the picker centre, which
                        // holds it at an offset) ends one layer plus the gap above its
                        // place particle.
                        let offset = pickers[i]
                            .held
                            .map_or(Vec3A::ZERO, |h| pickers[i].pos - pos[h]);
                        let layer = sim.collision_distance_m() + c.release_gap_m;
                        let above = pos[self.place[i]] + Vec3A::Y * layer + offset;
                        self.carry[i] = (pickers[i].pos, above);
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

/// The hand-written fold: the pick-and-place motion from the A corners to the B corners.
/// Works for any variation: it reads the corners' positions.
pub struct ScriptedPolicy {
    config: ScriptedConfig,
    motion: Option<PickPlaceMotion>,
}

impl ScriptedPolicy {
    /// A scripted fold with the given waypoints.
    pub fn new(config: ScriptedConfig) -> Self {
        Self {
            config,
            motion: None,
        }
    }
}

impl Policy for ScriptedPolicy {
    fn reset(&mut self, _seed: u64) {
        self.motion = None;
    }

    fn act(&mut self, _obs: &Observation, env: &ClothFoldEnv) -> Action {
        let motion = self.motion.get_or_insert_with(|| {
            let [a0, a1, b0, b1] = layout::corners(env.sim().grid());
            PickPlaceMotion::new(self.config.clone(), [a0, a1], [b0, b1])
        });
        motion.act(env)
    }
}
