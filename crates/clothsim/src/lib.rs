//! `clothsim`: a particle cloth simulated with XPBD (extended position-based dynamics).
//!
//! Physics only: particles, grid constraints (stretch, shear, bending), floor contact with
//! friction, self-collision, and sphere pickers that push and grab the cloth. No rendering,
//! no task logic.
//!
//! Units are SI throughout: metres, seconds, kilograms. Y is up; the floor is y = 0.
//!
//! # The model
//!
//! - Particles on a flat `nx × nz` grid (index = row · nx + col, rows along z), equal
//!   masses, resting at y = particle radius (half the collision distance) on the floor.
//! - XPBD distance constraints from the grid (stretch, shear, bending) with physical
//!   compliances, solved with small substeps (default 8 per 0.01 s frame, 1 iteration):
//!   block Gauss–Seidel over fixed row blocks, even blocks then odd blocks in parallel.
//! - Long-range attachments (tethers) to held particles, so a hanging cloth does not sag
//!   from iteration-limited stretch.
//! - Self-collision between pairs farther apart than the collision distance in the rest
//!   shape (1.8 × spacing, FleX), on Verlet neighbour lists that are rebuilt only when the
//!   particles have moved relative to each other by half the skin; Jacobi pass with
//!   over-relaxation and Coulomb friction. Grids coarser than 0.0125 m collide points of a
//!   refined grid interpolated from the particles instead (`refine`), so a coarse cloth is
//!   as thin as a fine one.
//! - Picker spheres do not push the cloth within their grip (closer than the contact
//!   distance to the held particle in the rest shape).
//! - Floor (friction 0.75) and solid picker spheres; picking as SoftGym does it.
//! - Deterministic for any thread count: every parallel pass writes disjoint data, the work
//!   partition is fixed by the grid, reductions are exact (min/max).
//!
//! Modules, in the order a frame uses them: [`params`] (every number), `grid` (rest layout
//! and constraints), `constraints` (XPBD distance constraints), `collision` (self-collision:
//! its neighbour lists in `collision::lists`, its contact solve in `collision::solve`),
//! `contacts` (floor, picker spheres and the contacts pass), `picker` (grasp and release),
//! `refine` (self-collision points of coarse grids), `sim` (the step), [`fold`] (a scripted
//! two-picker fold used by tests and benchmarks).

mod collision;
mod constraints;
mod contacts;
pub mod fold;
mod grid;
pub mod params;
mod picker;
mod refine;
mod sim;
mod team;

pub use params::{ClothParams, PickerParams, SimParams, SolverParams};
pub use sim::{Aabb, FrameStats, Picker, PickerCommand, Sim, SimError, StageTimes};
