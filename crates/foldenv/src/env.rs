//! The ClothFold environment: Gymnasium-shaped `reset` / `step` over the cloth simulator.

use clothsim::{Aabb, PickerCommand, Sim, SimError, SimParams};
use glam::Vec3A;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use render::{Frame, RenderError, Renderer, Scene};

use crate::config::{EnvConfig, KeypointOrigin, ObservationMode};
use crate::layout;
use crate::reward::{Performance, performance};
use crate::space::{BoxSpace, ImageSpace, ObservationSpace};

/// Number of pickers (grippers).
pub const NUM_PICKERS: usize = 2;
/// Action dimension: (dx, dy, dz, pick) per picker.
pub const ACTION_DIM: usize = 4 * NUM_PICKERS;

/// A normalised action: per picker (dx, dy, dz, pick), each in [−1, 1] (clipped).
pub type Action = [f32; ACTION_DIM];

/// Errors from building or stepping the environment.
#[derive(Debug, thiserror::Error)]
pub enum EnvError {
    /// An action component is NaN or infinite.
    #[error(
        "action component {index} is {value} (picker {picker}, {axis}); actions must be finite numbers in [-1, 1]"
    )]
    NonFiniteAction {
        /// Position in the 8-vector.
        index: usize,
        /// Which picker it drives.
        picker: usize,
        /// `dx`, `dy`, `dz` or `pick`.
        axis: &'static str,
        /// The offending value.
        value: f32,
    },
    /// `step` was called after the episode ended without a `reset`.
    #[error("step called after the episode ended (step {steps} of {horizon}); call reset first")]
    EpisodeOver {
        /// Steps taken.
        steps: usize,
        /// The horizon.
        horizon: usize,
    },
    /// A configuration value is out of range.
    #[error("invalid env config `{name}`: {reason}")]
    InvalidConfig {
        /// Dotted key, e.g. `env.action_repeat`.
        name: &'static str,
        /// What is wrong and what is allowed.
        reason: String,
    },
    /// [`ClothFoldEnv::restore`] was given a state saved by an env of another configuration.
    #[error(
        "this state was saved by an env with another configuration; restore it into an env made with the same one"
    )]
    ForeignState,
    /// An output buffer handed to [`ClothFoldEnv::write_observation`] has the wrong length.
    #[error("the {what} buffer holds {got} values, the observation {expected}")]
    BufferSize {
        /// `keypoints` or `rgb`.
        what: &'static str,
        /// Its length.
        got: usize,
        /// The length the observation needs.
        expected: usize,
    },
    /// The simulator refused its parameters.
    #[error(transparent)]
    Sim(#[from] SimError),
    /// The renderer refused its parameters or an image size.
    #[error(transparent)]
    Render(#[from] RenderError),
}

/// What the agent observes after a reset or step.
#[derive(Clone, Debug, PartialEq)]
pub struct Observation {
    /// Keypoint positions (xyz each) followed by both pickers' centres: 78 floats by default.
    pub keypoints: Vec<f32>,
    /// The camera image, `H × W × 3` u8 row-major, when the observation mode includes it.
    pub rgb: Option<Vec<u8>>,
    /// Every particle and the pickers, in the `particles` observation mode.
    pub particles: Option<Particles>,
}

/// The cloth as particles: what a learned particle model reads and predicts.
#[derive(Clone, Debug, PartialEq)]
pub struct Particles {
    /// Every particle's position, `N × 3` f32 (x, y, z), metres, in the simulator's order
    /// (row-major over the cloth grid).
    pub positions: Vec<f32>,
    /// The pickers' centres, metres.
    pub pickers: [[f32; 3]; NUM_PICKERS],
    /// The particle each picker holds, −1 for none.
    pub held: [i32; NUM_PICKERS],
}

impl Particles {
    /// The particles of `sim` now.
    pub fn of(sim: &Sim) -> Self {
        let positions = sim
            .positions()
            .iter()
            .flat_map(|p| [p.x, p.y, p.z])
            .collect();
        let pickers = sim.pickers();
        Self {
            positions,
            pickers: std::array::from_fn(|i| pickers[i].pos.to_array()),
            held: std::array::from_fn(|i| pickers[i].held.map_or(-1, |h| h as i32)),
        }
    }

    /// Number of particles `N`.
    pub fn len(&self) -> usize {
        self.positions.len() / 3
    }

    /// True for a cloth of no particles (never for a built env).
    pub fn is_empty(&self) -> bool {
        self.positions.is_empty()
    }
}

/// Diagnostics after a reset or step.
#[derive(Clone, Debug, PartialEq)]
pub struct Info {
    /// SoftGym's ClothFold performance (higher is better, 0 is a perfect fold).
    pub performance: f32,
    /// `(performance − initial) / (0 − initial)`: 0 at the start, 1 for a perfect fold.
    pub normalized_performance: f32,
    /// Particle each picker holds.
    pub held: [Option<usize>; NUM_PICKERS],
    /// Env steps taken in this episode.
    pub step: usize,
    /// Which variation this episode uses (0 when variations are off).
    pub variation: usize,
    /// Particle positions the simulator found NaN or infinite and put back since the reset
    /// (see [`clothsim::FrameStats`]): 0 unless the simulation blew up.
    pub non_finite_positions: u64,
}

/// The result of one `step`.
#[derive(Clone, Debug, PartialEq)]
pub struct Step {
    /// Observation after the step.
    pub obs: Observation,
    /// Reward: the performance after the step (SoftGym).
    pub reward: f32,
    /// The task never terminates early (SoftGym): always false.
    pub terminated: bool,
    /// True at the horizon.
    pub truncated: bool,
    /// Diagnostics.
    pub info: Info,
}

/// The cloth's own frame at reset: where its A edge is and which way its axes point.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ClothFrame {
    /// Midpoint of the column-0 (A side) edge, on the floor.
    pub a_edge_mid: Vec3A,
    /// Unit vector along the columns (col 0 → col nx−1), horizontal.
    pub x_axis: Vec3A,
    /// Unit vector along the rows (row 0 → row nz−1), horizontal.
    pub z_axis: Vec3A,
}

/// One cloth variation: its size and rotation.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Variation {
    /// Side lengths (x, z), metres.
    pub size_m: [f32; 2],
    /// Rotation about y, radians.
    pub rotation_rad: f32,
}

/// A snapshot of an episode ([`ClothFoldEnv::state`]): restored, the env continues exactly as
/// it would have from the moment it was taken (for planners and search).
#[derive(Clone)]
pub struct EnvState {
    config: EnvConfig,
    episode: Episode,
}

impl EnvState {
    /// Env steps taken in the episode when the snapshot was taken.
    pub fn steps(&self) -> usize {
        self.episode.steps
    }
}

/// Everything an episode changes: what a reset builds and a step advances.
#[derive(Clone)]
struct Episode {
    sim: Sim,
    frame: ClothFrame,
    pairs: Vec<(usize, usize)>,
    keypoints: Vec<usize>,
    initial_performance: f32,
    steps: usize,
    variation: usize,
}

/// The ClothFold task.
pub struct ClothFoldEnv {
    config: EnvConfig,
    variations: Vec<Variation>,
    renderer: Renderer,
    episode: Episode,
    /// The simulator's thread cap ([`ClothFoldEnv::set_sim_threads`]).
    sim_threads: usize,
}

impl ClothFoldEnv {
    /// Builds the environment and resets it with seed 0.
    pub fn new(config: EnvConfig) -> Result<Self, EnvError> {
        validate(&config)?;
        let variations = sample_variations(&config);
        let sim = Sim::new(&config.sim)?;
        let renderer = Renderer::new(&config.render)?;
        let mut env = Self {
            renderer,
            variations,
            episode: Episode {
                frame: cloth_frame(&sim),
                pairs: Vec::new(),
                keypoints: Vec::new(),
                initial_performance: 0.0,
                steps: 0,
                variation: 0,
                sim,
            },
            sim_threads: 0,
            config,
        };
        env.reset(0)?;
        Ok(env)
    }

    /// Starts a new episode. With variations on, `seed` picks variation `seed % count`.
    pub fn reset(&mut self, seed: u64) -> Result<(Observation, Info), EnvError> {
        let mut params: SimParams = self.config.sim.clone();
        self.episode.variation = 0;
        if !self.variations.is_empty() {
            self.episode.variation = (seed % self.variations.len() as u64) as usize;
            let v = self.variations[self.episode.variation];
            params.cloth.size_m = v.size_m;
            params.cloth.rotation_rad = v.rotation_rad;
        }
        self.episode.sim = Sim::new(&params)?;
        self.episode.sim.set_max_threads(self.sim_threads);
        self.episode.frame = cloth_frame(&self.episode.sim);
        let grid = self.episode.sim.grid();
        self.episode.pairs = layout::fold_pairs(grid);
        self.episode.keypoints = layout::keypoint_indices(grid, &self.config.observation);
        self.episode.steps = 0;

        let p = &self.config.pickers;
        let bounds = self.scene_bounds();
        for sign in [-1.0f32, 1.0] {
            let pos = self.episode.frame.a_edge_mid
                + Vec3A::Y * p.start_height_m
                + self.episode.frame.z_axis * (sign * p.start_offset_m);
            self.episode.sim.add_picker(self.clip_to_box(pos), bounds);
        }
        self.episode.initial_performance = self.performance().total;
        Ok((self.observation(), self.info()))
    }

    /// Applies `action` for `action_repeat` frames. Out-of-range components are clipped;
    /// NaN or infinite ones are refused.
    pub fn step(&mut self, action: &Action) -> Result<Step, EnvError> {
        self.step_with_frames(action, &mut |_| Ok(()))
    }

    /// [`step`](Self::step), calling `on_frame` after every physics frame (for videos).
    pub fn step_with_frames(
        &mut self,
        action: &Action,
        on_frame: &mut dyn FnMut(&mut Self) -> Result<(), EnvError>,
    ) -> Result<Step, EnvError> {
        let (reward, truncated, info) = self.advance(action, on_frame)?;
        Ok(Step {
            obs: self.observation(),
            reward,
            terminated: false,
            truncated,
            info,
        })
    }

    /// [`step`](Self::step), writing the observation into the caller's buffers instead of
    /// new ones (see [`write_observation`](Self::write_observation)): the returned
    /// [`Step`]'s `obs` is empty. Vector envs step this way into one batch array.
    pub fn step_into(
        &mut self,
        action: &Action,
        keypoints: &mut [f32],
        rgb: Option<&mut [u8]>,
    ) -> Result<Step, EnvError> {
        self.check_buffers(keypoints, rgb.as_deref())?;
        let (reward, truncated, info) = self.advance(action, &mut |_| Ok(()))?;
        self.write_observation(keypoints, rgb)?;
        Ok(Step {
            obs: Observation {
                keypoints: Vec::new(),
                rgb: None,
                particles: None,
            },
            reward,
            terminated: false,
            truncated,
            info,
        })
    }

    /// [`step`](Self::step) without an observation: applies the action and returns the
    /// reward and whether the horizon is reached, rendering nothing. Planners that score
    /// action sequences with the simulator ([`crate::cem::CemOraclePolicy`]) step this way.
    pub fn simulate(&mut self, action: &Action) -> Result<(f32, bool), EnvError> {
        let (reward, truncated, _) = self.advance(action, &mut |_| Ok(()))?;
        Ok((reward, truncated))
    }

    /// Applies the action for `action_repeat` frames: (reward, truncated, info).
    fn advance(
        &mut self,
        action: &Action,
        on_frame: &mut dyn FnMut(&mut Self) -> Result<(), EnvError>,
    ) -> Result<(f32, bool, Info), EnvError> {
        if self.episode.steps >= self.config.horizon {
            return Err(EnvError::EpisodeOver {
                steps: self.episode.steps,
                horizon: self.config.horizon,
            });
        }
        let a = self.action_space().clip(action).map_err(|index| {
            let axis = ["dx", "dy", "dz", "pick"][index % 4];
            EnvError::NonFiniteAction {
                index,
                picker: index / 4,
                axis,
                value: action[index],
            }
        })?;
        let max_d = self.config.action.max_displacement_m;
        let mut commands = [PickerCommand::default(); NUM_PICKERS];
        for _ in 0..self.config.action_repeat {
            for (i, cmd) in commands.iter_mut().enumerate() {
                let wanted = Vec3A::new(a[4 * i], a[4 * i + 1], a[4 * i + 2]) * max_d;
                let pos = self.episode.sim.pickers()[i].pos;
                cmd.delta_m = self.clip_to_box(pos + wanted) - pos;
                cmd.pick = a[4 * i + 3] > self.config.action.pick_threshold;
            }
            self.episode.sim.step_frame(&commands);
            on_frame(self)?;
        }
        self.episode.steps += 1;
        let info = self.info();
        Ok((
            info.performance,
            self.episode.steps >= self.config.horizon,
            info,
        ))
    }

    /// The action space: 8 components in [−1, 1]. [`step`](Self::step) clips an action
    /// into it and refuses a NaN or infinite component.
    pub fn action_space(&self) -> BoxSpace {
        BoxSpace {
            low: vec![-1.0; ACTION_DIM],
            high: vec![1.0; ACTION_DIM],
        }
    }

    /// What the observations of the configured mode hold: the keypoint vector (unbounded
    /// positions, metres), the `H × W × 3` image, or both.
    pub fn observation_space(&self) -> ObservationSpace {
        let n = self.keypoint_len();
        let keypoints = BoxSpace {
            low: vec![f32::NEG_INFINITY; n],
            high: vec![f32::INFINITY; n],
        };
        let [height, width] = self.image_hw();
        let rgb = ImageSpace {
            height,
            width,
            channels: 3,
        };
        match self.config.observation.mode {
            ObservationMode::Keypoints => ObservationSpace::Keypoints(keypoints),
            ObservationMode::Rgb => ObservationSpace::Rgb(rgb),
            ObservationMode::Both => ObservationSpace::Both { keypoints, rgb },
            ObservationMode::Particles => ObservationSpace::Particles {
                keypoints,
                particles: self.episode.sim.positions().len(),
            },
        }
    }

    /// The current observation (renders the image when the mode includes it).
    pub fn observation(&mut self) -> Observation {
        let rgb = if self.config.observation.mode.has_rgb() {
            let pickers = picker_centres(&self.episode.sim);
            Some(
                self.renderer
                    .render(&scene(&self.episode.sim, &pickers))
                    .to_vec(),
            )
        } else {
            None
        };
        let particles = self
            .config
            .observation
            .mode
            .has_particles()
            .then(|| Particles::of(&self.episode.sim));
        Observation {
            keypoints: self.keypoint_vector(),
            rgb,
            particles,
        }
    }

    /// Writes the current observation into `keypoints` (the keypoint vector's length) and,
    /// when the mode includes images and `rgb` is given, the image into `rgb` (`H × W × 3`).
    /// The image is rendered straight from the renderer's buffer: one copy, no allocation.
    pub fn write_observation(
        &mut self,
        keypoints: &mut [f32],
        rgb: Option<&mut [u8]>,
    ) -> Result<(), EnvError> {
        self.check_buffers(keypoints, rgb.as_deref())?;
        self.fill_keypoints(keypoints);
        if let Some(rgb) = rgb
            && self.config.observation.mode.has_rgb()
        {
            let pickers = picker_centres(&self.episode.sim);
            rgb.copy_from_slice(self.renderer.render(&scene(&self.episode.sim, &pickers)));
        }
        Ok(())
    }

    /// Refuses output buffers of the wrong length.
    fn check_buffers(&self, keypoints: &[f32], rgb: Option<&[u8]>) -> Result<(), EnvError> {
        let expected = self.keypoint_len();
        if keypoints.len() != expected {
            return Err(EnvError::BufferSize {
                what: "keypoints",
                got: keypoints.len(),
                expected,
            });
        }
        let [h, w] = self.image_hw();
        if let Some(rgb) = rgb
            && self.config.observation.mode.has_rgb()
            && rgb.len() != h * w * 3
        {
            return Err(EnvError::BufferSize {
                what: "rgb",
                got: rgb.len(),
                expected: h * w * 3,
            });
        }
        Ok(())
    }

    /// A snapshot of the episode so far, for [`restore`](Self::restore).
    pub fn state(&self) -> EnvState {
        EnvState {
            config: self.config.clone(),
            episode: self.episode.clone(),
        }
    }

    /// Puts the env back into a [`state`](Self::state) snapshot, from this env or another
    /// one made with the same configuration. From there every step gives bit for bit what
    /// it gave after the snapshot was taken.
    pub fn restore(&mut self, state: &EnvState) -> Result<(), EnvError> {
        if state.config != self.config {
            return Err(EnvError::ForeignState);
        }
        self.episode.clone_from(&state.episode);
        self.episode.sim.set_max_threads(self.sim_threads);
        Ok(())
    }

    /// Caps the threads the simulator may use per frame (0: no cap; see
    /// [`Sim::set_max_threads`]). Results do not depend on it.
    pub fn set_sim_threads(&mut self, max_threads: usize) {
        self.sim_threads = max_threads;
        self.episode.sim.set_max_threads(max_threads);
    }

    /// The RGB observation's `[height, width]`.
    pub fn image_hw(&self) -> [usize; 2] {
        [self.config.render.height, self.config.render.width]
    }

    /// Renders the current state at any size (for videos and pictures).
    pub fn render_frame(&mut self, width: usize, height: usize) -> Result<Frame, EnvError> {
        let pickers = picker_centres(&self.episode.sim);
        let scene = scene(&self.episode.sim, &pickers);
        Ok(self.renderer.render_frame_size(&scene, width, height)?)
    }

    /// The renderer (its camera projects world points for overlays).
    pub fn renderer(&self) -> &Renderer {
        &self.renderer
    }

    /// The keypoint vector: keypoint particles' xyz, then the pickers' centres.
    pub fn keypoint_vector(&self) -> Vec<f32> {
        let mut keypoints = vec![0.0; self.keypoint_len()];
        self.fill_keypoints(&mut keypoints);
        keypoints
    }

    /// Length of the keypoint vector: 3 × (keypoints + pickers), 78 by default; with
    /// keypoints from each picker (`keypoint_origin = "pickers"`), 3 × (2 × keypoints + 2).
    pub fn keypoint_len(&self) -> usize {
        layout::keypoint_vector_len(
            self.episode.keypoints.len(),
            self.config.observation.keypoint_origin,
        )
    }

    /// Writes the keypoint vector into `out`, which has [`keypoint_len`](Self::keypoint_len)
    /// values.
    fn fill_keypoints(&self, out: &mut [f32]) {
        let pos = self.episode.sim.positions();
        let points = self.episode.keypoints.iter().map(|&i| pos[i]);
        let cloth_centre = || {
            let sum = points.clone().fold(Vec3A::ZERO, |s, p| s + p);
            let centre = sum / self.episode.keypoints.len() as f32;
            Vec3A::new(centre.x, 0.0, centre.z)
        };
        let pickers = self.episode.sim.pickers().iter().map(|p| p.pos);
        let mut write = |values: &mut dyn Iterator<Item = Vec3A>| {
            for (o, p) in out.chunks_exact_mut(3).zip(values) {
                o.copy_from_slice(&[p.x, p.y, p.z]);
            }
        };
        match self.config.observation.keypoint_origin {
            KeypointOrigin::World => write(&mut points.chain(pickers)),
            KeypointOrigin::Cloth => {
                let origin = cloth_centre();
                write(&mut points.chain(pickers).map(|p| p - origin));
            }
            KeypointOrigin::Pickers => {
                let origin = cloth_centre();
                let from = |picker: Vec3A| points.clone().map(move |p| p - picker);
                let relative = pickers.clone().flat_map(from);
                write(&mut relative.chain(pickers.map(|p| p - origin)));
            }
        }
    }

    /// The current diagnostics.
    pub fn info(&self) -> Info {
        let perf = self.performance().total;
        let mut held = [None; NUM_PICKERS];
        for (h, p) in held.iter_mut().zip(self.episode.sim.pickers()) {
            *h = p.held;
        }
        Info {
            performance: perf,
            normalized_performance: self.normalize(perf),
            held,
            step: self.episode.steps,
            variation: self.episode.variation,
            non_finite_positions: self.episode.sim.non_finite_positions(),
        }
    }

    /// SoftGym's ClothFold performance of the current state, with its two terms.
    pub fn performance(&self) -> Performance {
        performance(
            self.episode.sim.positions(),
            self.episode.sim.initial_positions(),
            &self.episode.pairs,
            self.config.reward.drag_weight,
        )
    }

    /// Maps a performance to the normalised scale (0 at reset, 1 for a perfect fold).
    pub fn normalize(&self, performance: f32) -> f32 {
        let p0 = self.episode.initial_performance;
        if p0 == 0.0 {
            return 0.0;
        }
        (performance - p0) / (0.0 - p0)
    }

    /// The simulator, read-only (positions, pickers, grid).
    pub fn sim(&self) -> &Sim {
        &self.episode.sim
    }

    /// The configuration.
    pub fn config(&self) -> &EnvConfig {
        &self.config
    }

    /// The cloth's frame at this episode's reset.
    pub fn cloth_frame(&self) -> ClothFrame {
        self.episode.frame
    }

    /// Env steps taken in this episode.
    pub fn steps(&self) -> usize {
        self.episode.steps
    }

    /// The list of variations (empty when they are off).
    pub fn variations(&self) -> &[Variation] {
        &self.variations
    }

    /// Keypoint particle indices, in observation order.
    pub fn keypoint_indices(&self) -> &[usize] {
        &self.episode.keypoints
    }

    /// Clips a picker centre to the picker box: the configured box around the A-edge midpoint
    /// in the cloth's frame, shrunk by the picker radius.
    pub fn clip_to_box(&self, pos: Vec3A) -> Vec3A {
        let p = &self.config.pickers;
        let r = self.config.sim.picker.radius_m;
        let f = &self.episode.frame;
        let rel = pos - f.a_edge_mid;
        let [hx, hz] = p.box_half_extent_m;
        let x = rel.dot(f.x_axis).clamp(-(hx - r), hx - r);
        let z = rel.dot(f.z_axis).clamp(-(hz - r), hz - r);
        let y = pos.y.clamp(p.box_height_m[0] + r, p.box_height_m[1] - r);
        f.a_edge_mid + f.x_axis * x + f.z_axis * z + Vec3A::Y * y
    }

    /// The axis-aligned box around the (possibly rotated) picker box, passed to the simulator
    /// as its own outer limit.
    fn scene_bounds(&self) -> Aabb {
        let p = &self.config.pickers;
        let f = &self.episode.frame;
        let [hx, hz] = p.box_half_extent_m;
        let ex = (f.x_axis * hx).abs() + (f.z_axis * hz).abs();
        Aabb {
            min: Vec3A::new(
                f.a_edge_mid.x - ex.x,
                p.box_height_m[0],
                f.a_edge_mid.z - ex.z,
            ),
            max: Vec3A::new(
                f.a_edge_mid.x + ex.x,
                p.box_height_m[1],
                f.a_edge_mid.z + ex.z,
            ),
        }
    }
}

/// The pickers' centres.
fn picker_centres(sim: &Sim) -> Vec<Vec3A> {
    sim.pickers().iter().map(|p| p.pos).collect()
}

/// The scene as the renderer sees it.
fn scene<'a>(sim: &'a Sim, pickers: &'a [Vec3A]) -> Scene<'a> {
    Scene {
        positions: sim.positions(),
        grid: sim.grid(),
        pickers,
        picker_radius_m: sim.params().picker.radius_m,
    }
}

/// The cloth frame of a freshly built simulation.
fn cloth_frame(sim: &Sim) -> ClothFrame {
    let pos = sim.initial_positions();
    let [c00, c_top, c_right, _] = layout::corners(sim.grid());
    let flat = |v: Vec3A| Vec3A::new(v.x, 0.0, v.z);
    let a_edge_mid = flat((pos[c00] + pos[c_top]) * 0.5);
    ClothFrame {
        a_edge_mid,
        x_axis: flat(pos[c_right] - pos[c00]).normalize_or(Vec3A::X),
        z_axis: flat(pos[c_top] - pos[c00]).normalize_or(Vec3A::Z),
    }
}

/// Draws the list of variations from `variations.seed`.
fn sample_variations(config: &EnvConfig) -> Vec<Variation> {
    let v = &config.variations;
    let mut rng = ChaCha8Rng::seed_from_u64(v.seed);
    (0..v.count)
        .map(|_| {
            let [lo, hi] = v.size_range_m;
            Variation {
                size_m: [rng.random_range(lo..=hi), rng.random_range(lo..=hi)],
                rotation_rad: rng.random_range(-v.max_rotation_rad..=v.max_rotation_rad),
            }
        })
        .collect()
}

fn validate(c: &EnvConfig) -> Result<(), EnvError> {
    let bad = |name: &'static str, reason: &str| {
        Err(EnvError::InvalidConfig {
            name,
            reason: reason.to_string(),
        })
    };
    if c.action_repeat == 0 {
        return bad("env.action_repeat", "must be at least 1");
    }
    if c.horizon == 0 {
        return bad("env.horizon", "must be at least 1");
    }
    if !(c.action.max_displacement_m.is_finite() && c.action.max_displacement_m > 0.0) {
        return bad("env.action.max_displacement_m", "must be a positive number");
    }
    if !c.action.pick_threshold.is_finite() || c.action.pick_threshold.abs() >= 1.0 {
        return bad(
            "env.action.pick_threshold",
            "must lie strictly inside (-1, 1)",
        );
    }
    let r = c.sim.picker.radius_m;
    let p = &c.pickers;
    if p.box_half_extent_m
        .iter()
        .any(|&h| !(h.is_finite() && h > r))
    {
        return bad(
            "env.pickers.box_half_extent_m",
            "each half extent must be larger than the picker radius",
        );
    }
    let span = p.box_height_m[1] - p.box_height_m[0];
    if span.is_nan() || span <= 2.0 * r {
        return bad(
            "env.pickers.box_height_m",
            "the range must be [low, high] with high - low above the picker diameter",
        );
    }
    let [kc, kr] = c.observation.keypoint_grid;
    if kc < 2 || kr < 2 {
        return bad(
            "env.observation.keypoint_grid",
            "needs at least 2 × 2 points",
        );
    }
    let v = &c.variations;
    let [lo, hi] = v.size_range_m;
    if v.count > 0 && !(lo.is_finite() && hi.is_finite() && lo > 0.0 && lo <= hi) {
        return bad(
            "env.variations.size_range_m",
            "must be [min, max] with 0 < min <= max",
        );
    }
    if !(v.max_rotation_rad.is_finite() && v.max_rotation_rad >= 0.0) {
        return bad(
            "env.variations.max_rotation_rad",
            "must be a non-negative number",
        );
    }
    Ok(())
}
