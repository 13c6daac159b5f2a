//! The task's configuration, each field with its documented default (SoftGym ClothFold).

use clothsim::SimParams;
use render::RenderParams;
use serde::{Deserialize, Serialize};

/// Everything that defines a ClothFold task instance.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EnvConfig {
    /// The physics: cloth, pickers, solver.
    pub sim: SimParams,
    /// Physics frames per env step, each applying the same action. Default 8 (SoftGym).
    pub action_repeat: usize,
    /// Env steps per episode; the episode is truncated after this many. Default 100.
    pub horizon: usize,
    /// How actions map to picker motion.
    pub action: ActionConfig,
    /// Where the pickers start and the box they stay in.
    pub pickers: PickerLayout,
    /// The reward's weights.
    pub reward: RewardConfig,
    /// What the observation holds.
    pub observation: ObservationConfig,
    /// Randomised cloth sizes and rotations.
    pub variations: VariationConfig,
    /// The camera and image of RGB observations (64 × 64 by default).
    pub render: RenderParams,
}

/// Mapping from normalised actions in [−1, 1] to picker motion.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ActionConfig {
    /// Displacement per frame per axis at action ±1, metres. Default 0.01 (SoftGym).
    pub max_displacement_m: f32,
    /// A picker picks when its normalised pick value exceeds this. Default 0 (SoftGym maps
    /// [−1, 1] to [0, 1] and picks above 0.5).
    pub pick_threshold: f32,
}

/// Placement of the two pickers at reset and the box their centres are clipped to.
///
/// All offsets are in the cloth's own frame (x along its columns, z along its rows), so a
/// rotated cloth variation gets a box rotated with it; for the default unrotated cloth this is
/// SoftGym's axis-aligned box.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PickerLayout {
    /// Height of both pickers at reset, metres. Default 0.1 (SoftGym).
    pub start_height_m: f32,
    /// Offset of each picker from the A-edge midpoint along the edge, metres: one towards −z,
    /// one towards +z. Default 0.1 (SoftGym).
    pub start_offset_m: f32,
    /// Half extent of the box (x, z) around the A-edge midpoint, metres. Default [0.7, 0.4].
    pub box_half_extent_m: [f32; 2],
    /// Vertical range of the box, metres. Default [0, 0.5].
    pub box_height_m: [f32; 2],
}

/// Weights of SoftGym's ClothFold reward.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RewardConfig {
    /// Weight of the penalty for moving half B away from where it started. Default 1.2.
    pub drag_weight: f32,
}

/// Which observations the env produces.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ObservationConfig {
    /// Which observations are produced. Default `both`.
    pub mode: ObservationMode,
    /// Which keypoints make up the keypoint vector. Default `grid`.
    pub keypoints: KeypointLayout,
    /// Keypoint grid columns × rows (used by `grid`). Default [6, 4] (the study: 24 points).
    pub keypoint_grid: [usize; 2],
    /// Where the keypoint vector's positions are measured from. Default `world` (the study).
    pub keypoint_origin: KeypointOrigin,
}

/// The origin of the keypoint vector's positions (keypoints and pickers alike).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum KeypointOrigin {
    /// The world's origin: absolute positions, as the study's 78-float vector.
    World,
    /// The cloth's centre on the floor: the mean x and z of the keypoints, heights kept
    /// above the floor. The vector then says where the cloth's points and the pickers are
    /// relative to the cloth, the same for a cloth anywhere on the table, which is what a
    /// controller trained on some cloths needs to act on others.
    Cloth,
    /// Every keypoint relative to each picker (all keypoints from picker 0, then from
    /// picker 1), then the pickers as in `cloth`: 3 × (2 × keypoints + 2) values. What a
    /// picker must do next (reach a corner, carry it over another) is then a difference the
    /// vector holds as it is, not one a controller must compute.
    Pickers,
}

/// Which observations the env produces each step.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ObservationMode {
    /// The keypoint vector only (no rendering).
    Keypoints,
    /// The RGB image (the keypoint vector is still filled: it costs nothing).
    Rgb,
    /// Both.
    Both,
    /// Every particle's position, the pickers' centres and the particle each holds: the
    /// cloth as a learned particle model sees it (no rendering; the keypoint vector is
    /// still filled).
    Particles,
}

impl ObservationMode {
    /// True when the RGB image is rendered.
    pub fn has_rgb(self) -> bool {
        matches!(self, Self::Rgb | Self::Both)
    }

    /// True when every particle's position is observed.
    pub fn has_particles(self) -> bool {
        self == Self::Particles
    }
}

/// The particles whose positions form the keypoint observation (followed by the pickers').
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum KeypointLayout {
    /// An evenly spaced grid over the cloth, corners included (the study's 6 × 4 = 24 points,
    /// 78 floats with the pickers).
    Grid,
    /// SoftGym's own four corners (18 floats with the pickers).
    Corners,
}

/// Random cloth variations, as SoftGym caches them: a fixed list drawn from a seed, and each
/// reset picks one.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct VariationConfig {
    /// Number of variations; 0 disables them (every reset gives the configured cloth).
    /// Default 0.
    pub count: usize,
    /// Seed the list of variations is drawn from. Default 0.
    pub seed: u64,
    /// Range of each side's length, metres. Default [0.375, 0.74] (SoftGym: 60–119 particles
    /// at 0.00625 m).
    pub size_range_m: [f32; 2],
    /// Largest rotation about y either way, radians. Default π/4 (SoftGym).
    pub max_rotation_rad: f32,
}

impl Default for EnvConfig {
    fn default() -> Self {
        Self {
            sim: SimParams::default(),
            action_repeat: 8,
            horizon: 100,
            action: ActionConfig::default(),
            pickers: PickerLayout::default(),
            reward: RewardConfig::default(),
            observation: ObservationConfig::default(),
            variations: VariationConfig::default(),
            render: RenderParams::default(),
        }
    }
}

impl Default for ActionConfig {
    fn default() -> Self {
        Self {
            max_displacement_m: 0.01,
            pick_threshold: 0.0,
        }
    }
}

impl Default for PickerLayout {
    fn default() -> Self {
        Self {
            start_height_m: 0.1,
            start_offset_m: 0.1,
            box_half_extent_m: [0.7, 0.4],
            box_height_m: [0.0, 0.5],
        }
    }
}

impl Default for RewardConfig {
    fn default() -> Self {
        Self { drag_weight: 1.2 }
    }
}

impl Default for ObservationConfig {
    fn default() -> Self {
        Self {
            mode: ObservationMode::Both,
            keypoints: KeypointLayout::Grid,
            keypoint_grid: [6, 4],
            keypoint_origin: KeypointOrigin::World,
        }
    }
}

impl Default for VariationConfig {
    fn default() -> Self {
        Self {
            count: 0,
            seed: 0,
            size_range_m: [0.375, 0.74],
            max_rotation_rad: std::f32::consts::FRAC_PI_4,
        }
    }
}
