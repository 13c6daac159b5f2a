//! The sweep figure: one variant's best-so-far normalised performance against real env
//! steps, one line per value of the swept key (mean over seeds, 95 % band across seeds).

use plotters::coord::Shift;
use plotters::prelude::*;

use super::{
    Axes, Fonts, Plot, Swatch, band_points, draw_legend, err, format_steps, layout, line_chart,
    oracle_line, y_range,
};
use crate::analysis::CurvePoint;

/// Colours of the sweep's values, in order (Okabe–Ito, readable by colour-blind readers).
const PALETTE: [RGBColor; 7] = [
    RGBColor(0, 114, 178),
    RGBColor(213, 94, 0),
    RGBColor(0, 158, 115),
    RGBColor(204, 121, 167),
    RGBColor(230, 159, 0),
    RGBColor(86, 180, 233),
    RGBColor(0, 0, 0),
];

/// Colour of the `i`-th value.
pub fn value_colour(i: usize) -> RGBColor {
    PALETTE[i % PALETTE.len()]
}

/// One value's line.
pub struct SweepLine<'a> {
    /// `KEY=VALUE`.
    pub label: String,
    /// Seeds behind the line.
    pub seeds: usize,
    /// Best-so-far normalised performance across seeds, per generation.
    pub points: &'a [CurvePoint],
}

/// One variant of a sweep.
pub struct SweepFigure<'a> {
    /// Variant id.
    pub variant: &'a str,
    /// The swept key.
    pub key: &'a str,
    /// One line per value, in the sweep's order.
    pub lines: Vec<SweepLine<'a>>,
    /// The scripted oracle's normalised performance, if known.
    pub oracle: Option<f64>,
    /// Base font size, pixels.
    pub font_px: u32,
}

impl Plot for SweepFigure<'_> {
    fn name(&self) -> String {
        format!("sweep_{}", self.variant)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<(), String> {
        let fonts = Fonts { base: self.font_px };
        let oracle = self.oracle.filter(|o| o.is_finite());
        let mut legend: Vec<(String, Swatch)> = self
            .lines
            .iter()
            .enumerate()
            .map(|(i, l)| {
                (
                    format!("{}, n = {}", l.label, l.seeds),
                    Swatch::Line(value_colour(i).to_rgba(), 3),
                )
            })
            .collect();
        if let Some(o) = oracle {
            legend.push((
                format!("scripted oracle ({o:.2})"),
                Swatch::Dashed(BLACK.to_rgba()),
            ));
        }
        legend.push((
            "95% CI across seeds".into(),
            Swatch::Band(RGBColor(120, 120, 120).mix(0.25)),
        ));
        let title = format!("{}: sweep of {}, per real env step", self.variant, self.key);
        let y_label_px = fonts.base * 4;
        let (plot, legend_area, column_x) =
            layout(root, &title, fonts, &legend, y_label_px as i32 + 12)?;
        let x_max = self
            .lines
            .iter()
            .flat_map(|l| l.points.iter().map(|p| p.env_steps))
            .fold(1.0f64, f64::max);
        let (y0, y1) = y_range(
            self.lines
                .iter()
                .flat_map(|l| l.points.iter())
                .flat_map(|p| [p.value.low, p.value.high, p.value.mean])
                .chain(oracle)
                .chain(std::iter::once(0.0)),
        );
        let axes = Axes {
            x_desc: "real env steps (random-data rollouts included)",
            y_desc: "best normalised performance so far",
            x_fmt: &|x| format_steps(*x),
            y_label_px,
        };
        let mut chart = line_chart(&plot, fonts, (0.0, x_max), (y0, y1), &axes)?;
        for (i, l) in self.lines.iter().enumerate() {
            if l.seeds >= 2 {
                let pts: Vec<(f64, f64, f64)> = l
                    .points
                    .iter()
                    .map(|p| (p.env_steps, p.value.low, p.value.high))
                    .collect();
                chart
                    .draw_series(std::iter::once(Polygon::new(
                        band_points(&pts),
                        value_colour(i).mix(0.14).filled(),
                    )))
                    .map_err(err)?;
            }
        }
        for (i, l) in self.lines.iter().enumerate() {
            chart
                .draw_series(LineSeries::new(
                    l.points.iter().map(|p| (p.env_steps, p.value.mean)),
                    value_colour(i).stroke_width(3),
                ))
                .map_err(err)?;
        }
        if let Some(o) = oracle {
            oracle_line(&mut chart, o, x_max)?;
        }
        draw_legend(&legend_area, &legend, fonts, &column_x)
    }
}
