//! The simulation state and its step. (API contract; the solver is being written.)

use glam::Vec3A;

use crate::SimParams;

/// Errors building a simulation from parameters.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// A parameter is out of its valid range.
    #[error("invalid simulation parameter `{name}`: {reason}")]
    InvalidParam {
        /// Dotted config path of the parameter, e.g. `cloth.mass_kg`.
        name: &'static str,
        /// What is wrong and what is allowed.
        reason: String,
    },
}

/// An axis-aligned box, metres.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Aabb {
    /// Minimum corner.
    pub min: Vec3A,
    /// Maximum corner.
    pub max: Vec3A,
}

/// A sphere picker: a solid sphere that pushes the cloth and can hold one particle.
#[derive(Clone, Debug, PartialEq)]
pub struct Picker {
    /// Centre, metres.
    pub pos: Vec3A,
    /// The box the centre is clipped to.
    pub bounds: Aabb,
    /// The particle held, if any.
    pub held: Option<usize>,
}

/// What a picker does during one frame.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct PickerCommand {
    /// Desired displacement of the centre this frame, metres (clipped to the picker's bounds).
    pub delta_m: Vec3A,
    /// Pick flag: grasp (if holding nothing) or keep holding while true; release when false.
    pub pick: bool,
}

/// A cloth scene: particles, constraints, pickers.
pub struct Sim {
    _private: (),
}

impl Sim {
    /// Builds a flat cloth on the floor, centred at the origin and rotated about y by
    /// `params.cloth.rotation_rad`, with no pickers.
    pub fn new(params: &SimParams) -> Result<Self, SimError> {
        let _ = params;
        todo!()
    }
    /// Adds a picker at `pos` (clipped to `bounds`, shrunk by the picker radius).
    pub fn add_picker(&mut self, pos: Vec3A, bounds: Aabb) {
        let _ = (pos, bounds);
        todo!()
    }
    /// Advances one frame (`solver.frame_dt_s`), applying one command per picker.
    pub fn step_frame(&mut self, commands: &[PickerCommand]) {
        let _ = commands;
        todo!()
    }
    /// Particle positions, index = row * nx + col.
    pub fn positions(&self) -> &[Vec3A] {
        todo!()
    }
    /// Particle positions at construction (the rest layout).
    pub fn initial_positions(&self) -> &[Vec3A] {
        todo!()
    }
    /// Inverse masses (0 = held / infinite mass).
    pub fn inv_mass(&self) -> &[f32] {
        todo!()
    }
    /// The particle grid `[nx, nz]`.
    pub fn grid(&self) -> [usize; 2] {
        todo!()
    }
    /// The pickers.
    pub fn pickers(&self) -> &[Picker] {
        todo!()
    }
    /// The parameters this scene was built from.
    pub fn params(&self) -> &SimParams {
        todo!()
    }
    /// Minimum distance kept between non-neighbouring particles (self-collision), metres.
    pub fn collision_distance_m(&self) -> f32 {
        todo!()
    }
    /// A 64-bit hash of the positions' bytes (FNV-1a), for determinism checks.
    pub fn state_hash(&self) -> u64 {
        todo!()
    }
}
