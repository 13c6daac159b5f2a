//! `dataset`: rollouts stored as compressed `.npz` files with the keys the PyTorch World
//! Models code reads (`observations`, `actions`, `rewards`, `terminals`) plus clothwm's own.

/// One episode, as stored on disk. `T` is the number of env steps.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Rollout {
    /// Observations after each step, `T × H × W × 3` u8, row-major (`observations`).
    pub observations: Vec<u8>,
    /// Image height and width in pixels.
    pub image_hw: [usize; 2],
    /// Observation before the first step, `H × W × 3` u8 (`initial_observation`).
    pub initial_observation: Vec<u8>,
    /// Actions, `T × A` f32 (`actions`).
    pub actions: Vec<f32>,
    /// Action dimension `A` (8 for two pickers).
    pub action_dim: usize,
    /// Rewards, `T` f32 (`rewards`).
    pub rewards: Vec<f32>,
    /// Episode ended after this step, `T` bool (`terminals`).
    pub terminals: Vec<bool>,
    /// Keypoint observations after each step, `T × K` f32 (`keypoints`).
    pub keypoints: Vec<f32>,
    /// Keypoints before the first step, `K` f32 (`initial_keypoints`).
    pub initial_keypoints: Vec<f32>,
    /// Keypoint dimension `K` (78 by default).
    pub keypoint_dim: usize,
    /// Performance after each step, `T` f32 (`performance`).
    pub performance: Vec<f32>,
    /// Normalised performance after each step, `T` f32 (`normalized_performance`).
    pub normalized_performance: Vec<f32>,
}

impl Rollout {
    /// Number of env steps `T`.
    pub fn len(&self) -> usize {
        self.rewards.len()
    }
    /// True when the rollout has no steps.
    pub fn is_empty(&self) -> bool {
        self.rewards.is_empty()
    }
}
