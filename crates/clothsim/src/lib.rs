//! `clothsim`: a particle cloth simulated with XPBD (extended position-based dynamics).
//!
//! Physics only: particles, grid constraints (stretch, shear, bending), floor contact with
//! friction, self-collision, and sphere pickers that push and grab the cloth. No rendering,
//! no task logic.
//!
//! Units are SI throughout: metres, seconds, kilograms. Y is up; the floor is y = 0.

mod params;
mod sim;

pub use params::{ClothParams, PickerParams, SimParams, SolverParams};
pub use sim::{Aabb, Picker, PickerCommand, Sim, SimError};
