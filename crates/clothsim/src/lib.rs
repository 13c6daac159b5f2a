//! `clothsim`: a particle cloth simulated with XPBD (extended position-based dynamics).
//!
//! Physics only: particles, grid constraints (stretch, shear, bending), floor contact with
//! friction, self-collision, and sphere pickers that push and grab the cloth. No rendering,
//! no task logic.
//!
//! Units are SI throughout: metres, seconds, kilograms. Y is up; the floor is y = 0.
//!
//! Modules, in the order a frame uses them: [`params`] (every number), `grid` (rest layout
//! and constraints), `constraints` (XPBD distance constraints), `collision` (floor, spheres,
//! self-collision), `picker` (grasp and release), `sim` (the step), [`fold`] (a scripted
//! two-picker fold used by tests and benchmarks).

mod collision;
mod constraints;
pub mod fold;
mod grid;
pub mod params;
mod picker;
mod sim;

pub use params::{ClothParams, PickerParams, SimParams, SolverParams};
pub use sim::{Aabb, Picker, PickerCommand, Sim, SimError, StageTimes};
