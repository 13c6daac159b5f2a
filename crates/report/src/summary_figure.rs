//! The summary figure: every variant's best normalised performance as its mean over seeds
//! with the 95% interval, each seed a dot on it, and beside it the held-out performance of
//! the same best controllers (or of the CMA-ES means, when the findings are judged on them)
//! — one row per variant, so long variant names stay readable.

use plotters::coord::Shift;
use plotters::prelude::*;

use super::analysis::VariantSummary;
use super::figures::{
    Fonts, GRID, Plot, Swatch, draw_legend, err, fmt_tick, layout, variant_colour,
};
use runformat::stats::MeanCi;

/// File stem of the summary figure.
pub const SUMMARY_FIGURE: &str = "summary_normalized_performance";

/// Mean ± 95% CI and per-seed dots of best normalised performance per variant (training
/// best so far, and held-out when the run evaluated it), with the oracle's as a dashed line.
pub struct SummaryFigure<'a> {
    /// The variants' summary rows, in the study's order.
    pub summaries: &'a [VariantSummary],
    /// The oracle's normalised performance, if known.
    pub oracle: Option<f64>,
    /// Base font size, pixels.
    pub font_px: u32,
    /// The held-out rows show the CMA-ES mean instead of the best controller (as the
    /// findings do under `report.findings_on = "heldout_mean"`).
    pub heldout_of_mean: bool,
}

/// One row of the figure: a mean, its interval and the seeds' values.
struct Row<'a> {
    ci: MeanCi,
    per_seed: Vec<f64>,
    colour: RGBColor,
    held_out: bool,
    label: &'a str,
}

impl SummaryFigure<'_> {
    fn any_heldout(&self) -> bool {
        self.summaries.iter().any(|s| s.heldout_best.n > 0)
    }

    /// The rows, top to bottom: per variant its training row, then its held-out row when
    /// the run has held-out numbers.
    fn rows(&self) -> Vec<Row<'_>> {
        let heldout = self.any_heldout();
        let mut rows = Vec::new();
        for s in self.summaries {
            let colour = variant_colour(s.info);
            rows.push(Row {
                ci: s.best_norm,
                per_seed: s.best_norm_per_seed(),
                colour,
                held_out: false,
                label: s.info.id,
            });
            if heldout {
                let (ci, per_seed) = if self.heldout_of_mean {
                    (
                        s.heldout_mean,
                        s.seeds.iter().map(|x| x.heldout_mean).collect(),
                    )
                } else {
                    (
                        s.heldout_best,
                        s.seeds.iter().map(|x| x.heldout_best).collect(),
                    )
                };
                rows.push(Row {
                    ci,
                    per_seed,
                    colour,
                    held_out: true,
                    label: s.info.id,
                });
            }
        }
        rows
    }
}

/// Vertical offset of seed `k` of `n` within its row (category units), so that equal
/// values do not hide one another.
fn jitter(k: usize, n: usize) -> f64 {
    if n <= 1 {
        return 0.0;
    }
    let spread = 0.4f64.min(0.3 * (n - 1) as f64);
    -spread / 2.0 + spread * k as f64 / (n - 1) as f64
}

impl Plot for SummaryFigure<'_> {
    fn name(&self) -> String {
        SUMMARY_FIGURE.into()
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<(), String> {
        let fonts = Fonts { base: self.font_px };
        let oracle = self.oracle.filter(|o| o.is_finite());
        let heldout = self.any_heldout();
        let grey = RGBColor(90, 90, 90);
        let mut legend = vec![
            (
                "training best so far: mean, 95% CI over seeds".to_string(),
                Swatch::BarDot(grey.to_rgba()),
            ),
            ("one seed".to_string(), Swatch::Dot(grey.to_rgba())),
        ];
        if heldout {
            let whose = if self.heldout_of_mean {
                "CMA-ES mean"
            } else {
                "best controller"
            };
            legend.push((
                format!("held-out cloths, {whose}: mean, 95% CI"),
                Swatch::BarTriangle(grey.mix(0.6)),
            ));
        }
        if let Some(o) = oracle {
            legend.push((
                format!("scripted oracle ({o:.2})"),
                Swatch::Dashed(BLACK.to_rgba()),
            ));
        }
        let rows = self.rows();
        // A seed's dot is well inside a mean's marker, so both stay visible.
        let dot = fonts.base / 7 + 1;
        // Room on the left for the longest variant id at tick size.
        let tick = TextStyle::from(fonts.tick().into_font());
        let mut label_w = 0u32;
        for r in &rows {
            label_w = label_w.max(root.estimate_text_size(r.label, &tick).map_err(err)?.0);
        }
        let left_px = label_w + 24;
        let (plot, legend_area, column_x) = layout(
            root,
            "Best normalised performance per variant (each dot one seed)",
            fonts,
            &legend,
            12,
        )?;
        let values = rows
            .iter()
            .flat_map(|r| {
                [r.ci.low, r.ci.high, r.ci.mean]
                    .into_iter()
                    .chain(r.per_seed.iter().copied())
            })
            .chain(oracle)
            .chain([0.0]);
        let (x0, x1) = super::figures::y_range(values);
        let n = rows.len().max(1) as f64;
        let mut chart = ChartBuilder::on(&plot)
            .margin_left(12)
            .margin_right(28)
            .margin_top(8)
            .x_label_area_size(fonts.base * 5 / 2)
            .y_label_area_size(left_px)
            .build_cartesian_2d(x0..x1, -0.5..n - 0.5)
            .map_err(err)?;
        let dec = super::figures::y_decimals(x0, x1);
        chart
            .configure_mesh()
            .x_desc("normalised performance")
            .label_style(fonts.tick())
            .axis_desc_style(fonts.label())
            .light_line_style(TRANSPARENT)
            .bold_line_style(GRID)
            .disable_y_mesh()
            .y_labels(0)
            .x_label_formatter(&|x| fmt_tick(*x, dec))
            .draw()
            .map_err(err)?;
        // Row i sits at y = n − 1 − i, so the first variant is on top.
        let y_of = |i: usize| n - 1.0 - i as f64;
        let label_style = TextStyle::from(fonts.tick().into_font()).color(&BLACK).pos(
            plotters::style::text_anchor::Pos::new(
                plotters::style::text_anchor::HPos::Right,
                plotters::style::text_anchor::VPos::Center,
            ),
        );
        for (i, r) in rows.iter().enumerate() {
            let y = y_of(i);
            if !r.held_out {
                let (px, py) = chart.backend_coord(&(x0, y));
                let py = if heldout {
                    // Between the variant's two rows.
                    (py + chart.backend_coord(&(x0, y - 1.0)).1) / 2
                } else {
                    py
                };
                root.draw(&Text::new(
                    r.label.to_string(),
                    (px - 10, py),
                    label_style.clone(),
                ))
                .map_err(err)?;
                if i > 0 {
                    let sep = y + 0.5;
                    chart
                        .draw_series(LineSeries::new(
                            [(x0, sep), (x1, sep)],
                            RGBColor(200, 200, 200).stroke_width(1),
                        ))
                        .map_err(err)?;
                }
            }
            let colour = if r.held_out {
                r.colour.mix(0.6)
            } else {
                r.colour.to_rgba()
            };
            if r.ci.n > 0 && r.ci.mean.is_finite() {
                if r.ci.has_interval() {
                    chart
                        .draw_series(LineSeries::new(
                            [(r.ci.low, y), (r.ci.high, y)],
                            colour.stroke_width(5),
                        ))
                        .map_err(err)?;
                    for end in [r.ci.low, r.ci.high] {
                        chart
                            .draw_series(LineSeries::new(
                                [(end, y - 0.15), (end, y + 0.15)],
                                colour.stroke_width(3),
                            ))
                            .map_err(err)?;
                    }
                }
                let size = fonts.base / 3 + 2;
                if r.held_out {
                    chart
                        .draw_series(std::iter::once(TriangleMarker::new(
                            (r.ci.mean, y),
                            size + 3,
                            colour.filled(),
                        )))
                        .map_err(err)?;
                } else {
                    chart
                        .draw_series(std::iter::once(Circle::new(
                            (r.ci.mean, y),
                            size,
                            colour.filled(),
                        )))
                        .map_err(err)?;
                }
            }
            let finite: Vec<f64> = r
                .per_seed
                .iter()
                .copied()
                .filter(|v| v.is_finite())
                .collect();
            for (k, &v) in finite.iter().enumerate() {
                let at = (v, y + jitter(k, finite.len()));
                chart
                    .draw_series([
                        Circle::new(at, dot, WHITE.filled()),
                        Circle::new(at, dot, BLACK.stroke_width(2)),
                    ])
                    .map_err(err)?;
            }
        }
        if let Some(o) = oracle {
            chart
                .draw_series(DashedLineSeries::new(
                    [(o, -0.5), (o, n - 0.5)],
                    10,
                    6,
                    BLACK.stroke_width(2),
                ))
                .map_err(err)?;
        }
        draw_legend(&legend_area, &legend, fonts, &column_x)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn jitter_is_centred_and_bounded() {
        assert_eq!(jitter(0, 1), 0.0);
        for n in 2..12 {
            let offs: Vec<f64> = (0..n).map(|k| jitter(k, n)).collect();
            assert!((offs.iter().sum::<f64>()).abs() < 1e-12);
            assert!(offs.iter().all(|o| o.abs() <= 0.2 + 1e-12));
            assert!(offs.windows(2).all(|w| w[1] > w[0]));
        }
    }
}
