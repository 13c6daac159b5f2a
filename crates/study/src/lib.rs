//! `study`: the experiment's configuration and presets, the seven variants, the study built
//! on them, and the run directory it leaves (which the `report` crate reads).

pub mod assemble;
pub mod config;
pub mod experiment;
pub mod plan;
pub mod rundir;
pub mod seeds;
pub mod stats;
pub mod train;
pub mod variants;

pub use config::{Config, ConfigError, PRESETS};
pub use variants::{VARIANTS, Variant, parse_variants};
