//! Parameters of the simulation, each with a documented default.
//!
//! Defaults follow SoftGym's ClothFold (FleX) unless noted. Physical quantities are in
//! physical units so that a coarser cloth behaves like the same cloth.

use serde::{Deserialize, Serialize};

/// Everything the simulator needs to build and step a cloth scene.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SimParams {
    /// The cloth: size, resolution, mass and stiffness.
    pub cloth: ClothParams,
    /// The pickers (grippers).
    pub picker: PickerParams,
    /// Time stepping and constraint solving.
    pub solver: SolverParams,
}

/// The cloth's geometry and material.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ClothParams {
    /// Size along x (columns) and z (rows), metres. Default 0.6 × 0.368 (SoftGym).
    pub size_m: [f32; 2],
    /// Particle spacing in metres, used when `grid` is not set. Default 0.0125 (twice
    /// SoftGym's 0.00625), giving a 49 × 30 grid at the default size.
    pub spacing_m: f32,
    /// Explicit particle grid `[nx, nz]`; overrides `spacing_m` when set (e.g. `[96, 58]`
    /// for SoftGym's resolution).
    pub grid: Option<[usize; 2]>,
    /// Rotation of the cloth about the y axis at reset, radians. Default 0.
    pub rotation_rad: f32,
    /// Total mass, kilograms. Default 0.5.
    pub mass_kg: f32,
}

/// The sphere pickers.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PickerParams {
    /// Sphere radius, metres. Default 0.05 (SoftGym).
    pub radius_m: f32,
    /// Extra reach beyond picker radius + particle radius when grasping, metres.
    /// Default 0.005 (SoftGym).
    pub grasp_margin_m: f32,
}

/// Placeholder: the solver's parameters are defined in the simulator implementation.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SolverParams {
    /// Simulated time per frame, seconds. Default 0.01 (SoftGym: one FleX step).
    pub frame_dt_s: f32,
    /// Gravity along y, m/s². Default −9.8.
    pub gravity_mps2: f32,
    /// Solver substeps per frame.
    pub substeps: u32,
}

impl Default for SimParams {
    fn default() -> Self {
        Self {
            cloth: ClothParams::default(),
            picker: PickerParams::default(),
            solver: SolverParams::default(),
        }
    }
}

impl Default for ClothParams {
    fn default() -> Self {
        Self {
            size_m: [0.6, 0.368],
            spacing_m: 0.0125,
            grid: None,
            rotation_rad: 0.0,
            mass_kg: 0.5,
        }
    }
}

impl ClothParams {
    /// The particle grid `[nx, nz]` these parameters give.
    pub fn grid_dims(&self) -> [usize; 2] {
        match self.grid {
            Some(g) => g,
            None => [
                (self.size_m[0] / self.spacing_m).round() as usize + 1,
                (self.size_m[1] / self.spacing_m).round() as usize + 1,
            ],
        }
    }
}

impl Default for PickerParams {
    fn default() -> Self {
        Self {
            radius_m: 0.05,
            grasp_margin_m: 0.005,
        }
    }
}

impl Default for SolverParams {
    fn default() -> Self {
        Self {
            frame_dt_s: 0.01,
            gravity_mps2: -9.8,
            substeps: 8,
        }
    }
}
