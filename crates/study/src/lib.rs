//! `study`: the experiment's configuration and presets, the study built on the variants,
//! and the run directory it leaves. The run directory's format, the variant table and the
//! statistics are the `runformat` crate's (re-exported here as [`rundir`], [`variants`] and
//! [`stats`]), which the `report` crate reads with.

pub mod assemble;
pub mod config;
pub mod experiment;
pub mod plan;
pub mod rundir;
pub mod seeds;
pub mod train;

pub use runformat::{stats, variants};

pub use config::{Config, ConfigError, PRESETS};
pub use variants::{VARIANTS, Variant, parse_variants};
