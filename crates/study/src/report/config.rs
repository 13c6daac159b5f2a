//! The report's own settings. Defaults give the figures used in the written report.

use serde::{Deserialize, Serialize};

/// Settings of the report: the convergence threshold and figure sizes.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ReportConfig {
    /// A seed has "reached" its result when its best-so-far normalised performance first
    /// attains this fraction of its final best. Default 0.9.
    pub threshold_fraction: f64,
    /// Width of a line-plot figure, pixels. Default 960.
    pub figure_width_px: u32,
    /// Height of a line-plot figure, pixels. Default 660.
    pub figure_height_px: u32,
    /// Side of one tile of the final-state montage, pixels (images are resized to it).
    /// Default 256, the size of `best/final.png`.
    pub montage_tile_px: u32,
    /// Base font size of figure text (axis labels; titles are 1.25×), pixels. Default 26.
    pub font_px: u32,
}

impl Default for ReportConfig {
    fn default() -> Self {
        Self {
            threshold_fraction: 0.9,
            figure_width_px: 960,
            figure_height_px: 660,
            montage_tile_px: 256,
            font_px: 26,
        }
    }
}
