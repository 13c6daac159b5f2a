//! `runformat`: the files a study run leaves and how they read: the run directory
//! ([`rundir`]), the variant table ([`variants`]), the statistics the report and the
//! study share ([`stats`]), the `[report]` settings stored with a run ([`config`]) and
//! how durations are written ([`durations`]).
//!
//! The study writes these files and the report reads them; both depend on this crate, and
//! it depends on neither the simulator nor the models, so a reader of a run directory
//! builds without them.

pub mod config;
pub mod durations;
pub mod rundir;
pub mod stats;
pub mod variants;

pub use config::{FindingsBasis, ReportConfig};
pub use variants::{VARIANTS, Variant, parse_variants};
