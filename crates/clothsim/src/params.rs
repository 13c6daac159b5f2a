//! Parameters of the simulation, each with a documented default.
//!
//! Defaults follow SoftGym's ClothFold (FleX) unless noted. Physical quantities are in
//! physical units so that a coarser cloth behaves like the same cloth.

use serde::{Deserialize, Serialize};

use crate::SimError;

/// Everything the simulator needs to build and step a cloth scene.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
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

/// Time stepping and constraint solving (XPBD with small substeps).
///
/// One frame of `frame_dt_s` is split into `substeps` substeps; each substep integrates
/// gravity, runs `iterations` Gauss–Seidel sweeps over the grid constraints (stretch, shear,
/// bending), resolves self-collision, floor and picker contacts and derives velocities.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SolverParams {
    /// Simulated time per frame, seconds. Default 0.01 (SoftGym: one FleX step).
    pub frame_dt_s: f32,
    /// Gravity along y, m/s². Default −9.8.
    pub gravity_mps2: f32,
    /// Substeps per frame. Default 8: XPBD converges far better with many small steps and
    /// one iteration each than with few steps and many iterations; with the tethers 8
    /// keeps a 0.5 kg cloth hanging from two corners within a few per cent of strain and a
    /// scripted fold's layers above 80% of the collision distance at 49 × 30 and 96 × 58.
    pub substeps: u32,
    /// Constraint sweeps per substep. Default 1 (the "small steps" form of XPBD).
    pub iterations: u32,
    /// Compliance of the stretch constraints (grid neighbours), metres per newton
    /// (inverse spring stiffness). In a square spring grid the stiffness of one spring equals
    /// the sheet's 2-D stretch modulus (N/m) whatever the spacing, so this value is
    /// resolution-independent. Default 1e-6 (1 MN/m: practically inextensible; the
    /// remaining stretch comes from the finite number of substeps).
    pub stretch_compliance_m_per_n: f32,
    /// Compliance of the shear constraints (diagonals), m/N; resolution-independent like
    /// stretch. Default 1e-5 (a little softer than stretch, as SoftGym's 0.9 vs 0.8 ordering
    /// of PBD coefficients suggests only loosely: cloth shears more easily than it stretches).
    pub shear_compliance_m_per_n: f32,
    /// Compliance of the bending constraints (neighbours two apart), m/N, at the reference
    /// spacing `bend_reference_spacing_m`. A distance constraint across two edges measures
    /// curvature κ as a length change ∝ κ²L³, so its energy per area ∝ k κ⁴ L⁴: the compliance
    /// actually used is this value × (spacing / reference)⁴, which keeps the bending
    /// behaviour of a coarser grid like the fine one. Default 1e-3.
    pub bend_compliance_m_per_n: f32,
    /// Spacing at which `bend_compliance_m_per_n` applies unscaled, metres. Default 0.00625
    /// (SoftGym's spacing).
    pub bend_reference_spacing_m: f32,
    /// Velocity damping rate, 1/s: each substep velocities are scaled by
    /// `max(0, 1 − damping_per_s · h)`. Default 1.0 (light air drag).
    pub damping_per_s: f32,
    /// Coulomb friction coefficient of the floor (position-based, static and kinetic).
    /// Default 0.75 (SoftGym).
    pub floor_friction: f32,
    /// Speed limit of every particle, m/s; keeps the simulation bounded whatever the
    /// actions. Default 5 (a drop from the top of the picker box reaches 3.1 m/s).
    pub max_speed_mps: f32,
    /// Self-collision distance as a multiple of the spacing of the collision points (the
    /// particles, or a refinement of their grid, see `collision_max_spacing_m`; the smaller
    /// of the two axes): non-neighbouring points are kept at least this far apart, and pairs
    /// closer than it in the rest shape never collide. Default 1.8 (FleX).
    pub collision_distance_factor: f32,
    /// Largest spacing of the self-collision points, metres. Self-collision acts between
    /// points of a grid that refines the particle grid by an integer factor f =
    /// ceil(spacing / this) (the smaller spacing; the particles and points bilinearly
    /// interpolated between them, a contact being a constraint on the corners of the two
    /// points' cells). The collision distance is `collision_distance_factor` × the points'
    /// spacing, so a coarse cloth gets a thin cloth's layer thickness without its layers
    /// slipping through the gaps between particles (a point-to-point distance shorter than
    /// about 0.7 × the point spacing lets a layer pass through a cell). Default 0.0125:
    /// 49 × 30 and finer grids collide their particles directly; 16 × 10 (0.04 m) is
    /// refined 4× and collides at 1.8 cm instead of 7.2 cm, which took the scripted fold's
    /// final normalised performance there from −0.19 to 0.86.
    pub collision_max_spacing_m: f32,
    /// Pairs closer than this many spacings in the rest shape never collide; the filter
    /// distance is the larger of this and the collision distance, so the default 0 gives
    /// FleX's rule (pairs closer than the collision distance at rest are filtered). 2.9
    /// also filters pairs up to two grid steps apart, which the bending constraints keep
    /// apart anyway: about 2× less self-collision work on a flat cloth, but the corner
    /// under a picker may then crumple to half the collision distance. Default 0.
    pub collision_filter_factor: f32,
    /// Over-relaxation of the self-collision pass: each particle moves by this factor times
    /// the mean push of its contacts (Jacobi averaging under-corrects a particle pressed
    /// by several others). Default 2.0: the smallest layer separation of the scripted fold
    /// was 0.79 / 0.82 of the collision distance at 1.5 and 0.84 / 0.85 at 2.0 (96 × 58 /
    /// 49 × 30).
    pub collision_relaxation: f32,
    /// Coulomb friction coefficient between touching particles (layer on layer),
    /// position-based like the floor's. Default 0.3: without it a collapsing fold slides
    /// its free edge out over the lower layer.
    pub self_friction: f32,
    /// Particle radius (floor and picker contact, grasp reach) as a fraction of the
    /// collision distance. Default 0.5, so a layer on the floor and a layer on another layer
    /// rest at the same thickness: a flat cloth lies at y = radius, a folded layer at
    /// y = 3 radius.
    pub particle_radius_factor: f32,
    /// Turns self-collision on (default true).
    pub self_collision: bool,
    /// Verlet skin of the self-collision neighbour lists, as a multiple of the collision
    /// distance: candidates are all pairs within collision distance × (1 + skin), and the
    /// lists are rebuilt only when the particles have moved relative to each other by more
    /// than the skin since the last build, so no contact is ever missed. It changes speed
    /// only, never the result. Default 0.5 (of 0.3 / 0.4 / 0.5 / 0.65 / 0.8 the fastest at
    /// 96 × 58).
    pub collision_skin_factor: f32,
    /// Skin of the neighbour lists while the cloth lies still, as a multiple of the
    /// collision distance: once the particles' relative motion per substep would take a
    /// few hundred substeps to use it up, the lists are rebuilt with this thinner skin,
    /// which leaves out most pairs of a cloth at rest (a flat cloth's nearest non-filtered
    /// pairs, two spacings apart, lie at 1.11 × the collision distance). When the cloth
    /// moves again they go stale and are rebuilt with `collision_skin_factor`. It changes
    /// speed only, never the result. Default 0.05.
    pub collision_rest_skin_factor: f32,
    /// Skin of the cached patch pairs the far self-collision pairs are searched among, as a
    /// multiple of the collision distance: patch pairs within collision distance ×
    /// (1 + skin + patch skin) are kept and searched anew (spatial hash) only when some
    /// particle has moved more than half the patch skin since, so most list rebuilds only
    /// test the cached pairs. It changes speed only, never the contacts. Default 2.0.
    pub collision_patch_skin_factor: f32,
    /// Long-range attachments to held particles (see `tether_slack`). Default true.
    pub tethers: bool,
    /// A particle may be at most its rest distance × (1 + slack) from a held particle.
    /// Default 0.005: with 0.01 a 96 × 58 cloth hanging from two corners reached 6.6 % edge
    /// strain, with 0.005 3.7 % (49 × 30: 2.9 % and 1.4 %).
    pub tether_slack: f32,
    /// Rows per constraint block. The grid is cut into blocks of this many rows; each block
    /// is solved sequentially (Gauss–Seidel), even blocks in parallel and then odd blocks in
    /// parallel (they share no particles). The partition does not depend on the thread
    /// count, so results are bit-identical for any number of threads. At least 2.
    /// Default 4.
    pub block_rows: u32,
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
            iterations: 1,
            stretch_compliance_m_per_n: 1e-6,
            shear_compliance_m_per_n: 1e-5,
            bend_compliance_m_per_n: 1e-3,
            bend_reference_spacing_m: 0.00625,
            damping_per_s: 1.0,
            floor_friction: 0.75,
            max_speed_mps: 5.0,
            collision_distance_factor: 1.8,
            collision_max_spacing_m: 0.0125,
            collision_filter_factor: 0.0,
            collision_relaxation: 2.0,
            self_friction: 0.3,
            particle_radius_factor: 0.5,
            self_collision: true,
            collision_skin_factor: 0.5,
            collision_rest_skin_factor: 0.05,
            collision_patch_skin_factor: 2.0,
            tethers: true,
            tether_slack: 0.005,
            block_rows: 4,
        }
    }
}

/// Most particles a cloth may have (keeps indices in `u32` and memory bounded).
pub const MAX_PARTICLES: usize = 1 << 22;

fn finite_positive(name: &'static str, v: f32) -> Result<(), SimError> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(SimError::InvalidParam {
            name,
            reason: format!("must be finite and > 0, got {v}"),
        })
    }
}

fn finite_non_negative(name: &'static str, v: f32) -> Result<(), SimError> {
    if v.is_finite() && v >= 0.0 {
        Ok(())
    } else {
        Err(SimError::InvalidParam {
            name,
            reason: format!("must be finite and >= 0, got {v}"),
        })
    }
}

fn in_range(name: &'static str, v: u32, lo: u32, hi: u32) -> Result<(), SimError> {
    if (lo..=hi).contains(&v) {
        Ok(())
    } else {
        Err(SimError::InvalidParam {
            name,
            reason: format!("must be in {lo}..={hi}, got {v}"),
        })
    }
}

impl SimParams {
    /// Checks every parameter; the error names the dotted key of the first bad one.
    pub fn validate(&self) -> Result<(), SimError> {
        let c = &self.cloth;
        finite_positive("cloth.size_m", c.size_m[0])?;
        finite_positive("cloth.size_m", c.size_m[1])?;
        match c.grid {
            Some([nx, nz]) => {
                if nx < 2 || nz < 2 {
                    return Err(SimError::InvalidParam {
                        name: "cloth.grid",
                        reason: format!("needs at least 2 x 2 particles, got {nx} x {nz}"),
                    });
                }
                if nx.saturating_mul(nz) > MAX_PARTICLES {
                    return Err(SimError::InvalidParam {
                        name: "cloth.grid",
                        reason: format!("at most {MAX_PARTICLES} particles, got {nx} x {nz}"),
                    });
                }
            }
            None => {
                finite_positive("cloth.spacing_m", c.spacing_m)?;
                let n = |s: f32| (f64::from(s) / f64::from(c.spacing_m)).round() + 1.0;
                let (nx, nz) = (n(c.size_m[0]), n(c.size_m[1]));
                if nx * nz > MAX_PARTICLES as f64 {
                    return Err(SimError::InvalidParam {
                        name: "cloth.spacing_m",
                        reason: format!("gives {nx} x {nz} particles, more than {MAX_PARTICLES}"),
                    });
                }
            }
        }
        if !c.rotation_rad.is_finite() {
            return Err(SimError::InvalidParam {
                name: "cloth.rotation_rad",
                reason: format!("must be finite, got {}", c.rotation_rad),
            });
        }
        finite_positive("cloth.mass_kg", c.mass_kg)?;
        finite_positive("picker.radius_m", self.picker.radius_m)?;
        finite_non_negative("picker.grasp_margin_m", self.picker.grasp_margin_m)?;
        let s = &self.solver;
        finite_positive("solver.frame_dt_s", s.frame_dt_s)?;
        if !s.gravity_mps2.is_finite() {
            return Err(SimError::InvalidParam {
                name: "solver.gravity_mps2",
                reason: format!("must be finite, got {}", s.gravity_mps2),
            });
        }
        in_range("solver.substeps", s.substeps, 1, 1000)?;
        in_range("solver.iterations", s.iterations, 1, 1000)?;
        finite_non_negative(
            "solver.stretch_compliance_m_per_n",
            s.stretch_compliance_m_per_n,
        )?;
        finite_non_negative(
            "solver.shear_compliance_m_per_n",
            s.shear_compliance_m_per_n,
        )?;
        finite_non_negative("solver.bend_compliance_m_per_n", s.bend_compliance_m_per_n)?;
        finite_positive(
            "solver.bend_reference_spacing_m",
            s.bend_reference_spacing_m,
        )?;
        finite_non_negative("solver.damping_per_s", s.damping_per_s)?;
        finite_non_negative("solver.floor_friction", s.floor_friction)?;
        finite_positive("solver.max_speed_mps", s.max_speed_mps)?;
        finite_positive(
            "solver.collision_distance_factor",
            s.collision_distance_factor,
        )?;
        finite_positive("solver.collision_max_spacing_m", s.collision_max_spacing_m)?;
        finite_non_negative("solver.collision_filter_factor", s.collision_filter_factor)?;
        finite_positive("solver.collision_relaxation", s.collision_relaxation)?;
        finite_non_negative("solver.self_friction", s.self_friction)?;
        finite_positive("solver.particle_radius_factor", s.particle_radius_factor)?;
        finite_non_negative("solver.collision_skin_factor", s.collision_skin_factor)?;
        finite_non_negative(
            "solver.collision_rest_skin_factor",
            s.collision_rest_skin_factor,
        )?;
        finite_non_negative(
            "solver.collision_patch_skin_factor",
            s.collision_patch_skin_factor,
        )?;
        finite_non_negative("solver.tether_slack", s.tether_slack)?;
        in_range("solver.block_rows", s.block_rows, 2, u32::MAX)?;
        Ok(())
    }
}
