//! `study`: the experiment's configuration and presets, and the study built on them.

pub mod config;
pub mod report;

pub use config::{Config, ConfigError, PRESETS};
