//! `study`: the experiment's configuration and presets, the seven variants, and the study
//! built on them.

pub mod config;
pub mod experiment;
pub mod report;
pub mod rundir;
pub mod train;
pub mod variants;

pub use config::{Config, ConfigError, PRESETS};
pub use variants::{VARIANTS, Variant, parse_variants};
