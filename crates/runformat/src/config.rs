//! The `[report]` section of a run's configuration: the settings a reader of the run
//! directory needs (the report's threshold, figure sizes, margins), read from the
//! configuration stored in `run.json` without the rest of it ([`crate::rundir::RunMeta::report_config`]).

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
    /// The equivalence margin δ of "no notable difference" findings, in normalised
    /// performance: two variants count as equivalent when the 95% interval of their
    /// difference lies inside [−δ, δ]. Default 0.1.
    pub equivalence_margin: f64,
    /// Real env-step budgets (random-data rollouts included) at which the budget-matched
    /// table compares the variants' best-so-far normalised performance, besides the full
    /// budget every variant reached. Default [10 000, 50 000].
    pub budget_steps: Vec<u64>,
    /// What the findings are judged on. Default `heldout`: a verdict on cloths training
    /// never saw cannot rest on a trajectory memorised on its own start state.
    pub findings_on: FindingsBasis,
}

/// Each seed's number that the findings compare (the others are shown beside it).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FindingsBasis {
    /// The best controller's mean normalised performance on the held-out cloth variations,
    /// at the seed's last evaluation (`eval.jsonl`).
    Heldout,
    /// The same for the CMA-ES mean, the centre of the search distribution.
    HeldoutMean,
    /// The best-so-far normalised performance found in training (the study's measure).
    Training,
}

impl FindingsBasis {
    /// The words the report uses.
    pub fn label(self) -> &'static str {
        match self {
            Self::Heldout => "held-out cloths (best controller)",
            Self::HeldoutMean => "held-out cloths (CMA-ES mean)",
            Self::Training => "training (best so far)",
        }
    }

    /// The word used in `summary.json`.
    pub fn json_label(self) -> &'static str {
        match self {
            Self::Heldout => "heldout",
            Self::HeldoutMean => "heldout_mean",
            Self::Training => "training",
        }
    }
}

impl Default for ReportConfig {
    fn default() -> Self {
        Self {
            threshold_fraction: 0.9,
            figure_width_px: 960,
            figure_height_px: 660,
            montage_tile_px: 256,
            font_px: 26,
            equivalence_margin: 0.1,
            budget_steps: vec![10_000, 50_000],
            findings_on: FindingsBasis::Heldout,
        }
    }
}

impl ReportConfig {
    /// Checks that the settings can produce a report: a threshold in (0, 1], figures of at
    /// least 320 × 240 and at most 8192 pixels a side, fonts of 8–96 px, tiles of 16–2048 px,
    /// an equivalence margin in (0, 1], at most 16 budgets, each positive.
    pub fn validate(&self) -> Result<(), String> {
        if !(self.threshold_fraction > 0.0 && self.threshold_fraction <= 1.0) {
            return Err(format!(
                "threshold_fraction must be in (0, 1], got {}",
                self.threshold_fraction
            ));
        }
        if !(320..=8192).contains(&self.figure_width_px)
            || !(240..=8192).contains(&self.figure_height_px)
        {
            return Err(format!(
                "figure size must be 320–8192 × 240–8192 px, got {} × {}",
                self.figure_width_px, self.figure_height_px
            ));
        }
        if !(8..=96).contains(&self.font_px) {
            return Err(format!("font_px must be 8–96, got {}", self.font_px));
        }
        if !(16..=2048).contains(&self.montage_tile_px) {
            return Err(format!(
                "montage_tile_px must be 16–2048, got {}",
                self.montage_tile_px
            ));
        }
        if !(self.equivalence_margin > 0.0 && self.equivalence_margin <= 1.0) {
            return Err(format!(
                "equivalence_margin must be in (0, 1], got {}",
                self.equivalence_margin
            ));
        }
        if self.budget_steps.len() > 16 || self.budget_steps.contains(&0) {
            return Err(format!(
                "budget_steps must hold at most 16 positive step counts, got {:?}",
                self.budget_steps
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_is_valid_and_bad_values_are_rejected() {
        assert_eq!(ReportConfig::default().validate(), Ok(()));
        let bad = [
            ReportConfig {
                threshold_fraction: f64::NAN,
                ..Default::default()
            },
            ReportConfig {
                threshold_fraction: 0.0,
                ..Default::default()
            },
            ReportConfig {
                figure_width_px: 0,
                ..Default::default()
            },
            ReportConfig {
                font_px: 0,
                ..Default::default()
            },
            ReportConfig {
                montage_tile_px: 1,
                ..Default::default()
            },
        ];
        for cfg in bad {
            assert!(cfg.validate().is_err(), "{cfg:?}");
        }
        let from_toml: ReportConfig = toml::from_str("font_px = 30").unwrap();
        assert_eq!(from_toml.font_px, 30);
        assert_eq!(from_toml.threshold_fraction, 0.9);
        assert!(toml::from_str::<ReportConfig>("fontpx = 30").is_err());
    }
}
