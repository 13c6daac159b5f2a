//! `study`: the experiment's configuration and presets, and the study built on them.

pub mod config;

pub use config::{Config, ConfigError, PRESETS};
