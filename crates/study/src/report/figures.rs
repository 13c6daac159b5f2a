//! The report's line plots, drawn with plotters into both a PNG (bitmap backend, text with the
//! embedded DejaVu Sans) and an SVG (text as `<text>` elements).
//!
//! Each plot is a [`Plot`]: one `draw` generic over the backend, so the PNG and the SVG are
//! the same drawing.

use std::sync::OnceLock;

use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::FontStyle;

use super::analysis::{CurvePoint, VariantCurves};
use super::config::ReportConfig;
use super::error::ReportError;
use super::variants::{Group, VariantInfo};

/// DejaVu Sans, embedded so figures render on machines without fonts (licence next to it).
pub(crate) static FONT_TTF: &[u8] = include_bytes!("../../assets/DejaVuSans.ttf");

/// Registers the embedded font with plotters once; an error if the TTF cannot be parsed.
pub(crate) fn ensure_font() -> Result<(), ReportError> {
    static REGISTERED: OnceLock<bool> = OnceLock::new();
    let ok = *REGISTERED.get_or_init(|| {
        plotters::style::register_font("sans-serif", FontStyle::Normal, FONT_TTF).is_ok()
            && plotters::style::register_font("sans-serif", FontStyle::Bold, FONT_TTF).is_ok()
    });
    if ok {
        Ok(())
    } else {
        Err(ReportError::Figure {
            name: "font".into(),
            message: "the embedded DejaVu Sans could not be loaded".into(),
        })
    }
}

/// A figure that can draw itself on any plotters backend.
pub trait Plot {
    /// File stem of the figure (`learning_curve_kp-wm`, ...).
    fn name(&self) -> String;
    /// Draws the figure on `root`.
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<(), String>;
}

/// A figure encoded both ways.
#[derive(Clone, Debug, PartialEq)]
pub struct RenderedFigure {
    /// File stem.
    pub name: String,
    /// PNG bytes.
    pub png: Vec<u8>,
    /// SVG text.
    pub svg: String,
}

/// Renders `plot` to PNG and SVG at the configured size.
pub fn render(plot: &impl Plot, cfg: &ReportConfig) -> Result<RenderedFigure, ReportError> {
    render_sized(plot, cfg.figure_width_px, cfg.figure_height_px)
}

/// Renders `plot` to PNG and SVG at `w × h` pixels.
pub fn render_sized(plot: &impl Plot, w: u32, h: u32) -> Result<RenderedFigure, ReportError> {
    ensure_font()?;
    let name = plot.name();
    let fail = |message: String| ReportError::Figure {
        name: name.clone(),
        message,
    };
    let mut buf = vec![255u8; w as usize * h as usize * 3];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        plot.draw(&root).map_err(fail)?;
        root.present().map_err(|e| fail(e.to_string()))?;
    }
    let img = image::RgbImage::from_raw(w, h, buf)
        .ok_or_else(|| fail("bitmap buffer has the wrong size".into()))?;
    let png = super::io::png_bytes(&img).map_err(fail)?;
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (w, h)).into_drawing_area();
        plot.draw(&root).map_err(fail)?;
        root.present().map_err(|e| fail(e.to_string()))?;
    }
    Ok(RenderedFigure { name, png, svg })
}

/// The plotters colour of a variant.
pub fn variant_colour(info: &VariantInfo) -> RGBColor {
    RGBColor(info.rgb.0, info.rgb.1, info.rgb.2)
}

/// Env steps as axis text: 950, 12k, 1.5M.
pub fn format_steps(x: f64) -> String {
    let a = x.abs();
    if a >= 1e6 {
        let s = format!("{:.2}", x / 1e6);
        format!("{}M", s.trim_end_matches('0').trim_end_matches('.'))
    } else if a >= 1e3 {
        let s = format!("{:.1}", x / 1e3);
        format!("{}k", s.trim_end_matches('0').trim_end_matches('.'))
    } else {
        format!("{x:.0}")
    }
}

/// Y range covering `values` with 6% padding (a unit range around a constant).
fn y_range(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for v in values.filter(|v| v.is_finite()) {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    if !lo.is_finite() {
        return (0.0, 1.0);
    }
    if hi - lo < 1e-9 {
        return (lo - 0.5, hi + 0.5);
    }
    let pad = 0.06 * (hi - lo);
    (lo - pad, hi + pad)
}

fn err<E: std::fmt::Display>(e: E) -> String {
    e.to_string()
}

/// Font sizes derived from the configured base size.
#[derive(Clone, Copy, Debug)]
struct Fonts {
    base: u32,
}

impl Fonts {
    fn title(self) -> (&'static str, u32) {
        ("sans-serif", self.base * 5 / 4)
    }
    fn label(self) -> (&'static str, u32) {
        ("sans-serif", self.base)
    }
    fn tick(self) -> (&'static str, u32) {
        ("sans-serif", self.base * 4 / 5)
    }
    fn legend(self) -> (&'static str, u32) {
        ("sans-serif", self.base * 4 / 5)
    }
}

fn band_points(points: &[(f64, f64, f64)]) -> Vec<(f64, f64)> {
    points
        .iter()
        .map(|&(x, _, hi)| (x, hi))
        .chain(points.iter().rev().map(|&(x, lo, _)| (x, lo)))
        .collect()
}

/// Learning curve of one variant: best-so-far return (mean over seeds, 95% band across
/// seeds, each seed thin) and the generation mean return ± 95% band, against generations.
pub struct LearningCurve<'a> {
    /// The variant's curves.
    pub curves: &'a VariantCurves,
    /// Base font size, pixels.
    pub font_px: u32,
}

impl Plot for LearningCurve<'_> {
    fn name(&self) -> String {
        format!("learning_curve_{}", self.curves.info.id)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<(), String> {
        let c = self.curves;
        let fonts = Fonts { base: self.font_px };
        let colour = variant_colour(c.info);
        let grey = RGBColor(90, 90, 90);
        root.fill(&WHITE).map_err(err)?;
        let n_seeds = c.seeds.len();
        let x_max = c.best_so_far_return.len().saturating_sub(1).max(1) as f64;
        let (y0, y1) = y_range(
            c.best_so_far_return
                .iter()
                .chain(&c.mean_return)
                .flat_map(|p| [p.value.low, p.value.high])
                .chain(c.seeds.iter().flat_map(|s| {
                    s.best_so_far_return
                        .iter()
                        .chain(&s.mean_return)
                        .copied()
                        .collect::<Vec<_>>()
                })),
        );
        let title = format!(
            "{} ({}): learning curve, {} seed{}",
            c.info.id,
            c.info.label,
            n_seeds,
            if n_seeds == 1 { "" } else { "s" }
        );
        let mut chart = ChartBuilder::on(root)
            .caption(title, fonts.title())
            .margin(18)
            .x_label_area_size(fonts.base * 3)
            .y_label_area_size(fonts.base * 4)
            .build_cartesian_2d(0f64..x_max, y0..y1)
            .map_err(err)?;
        chart
            .configure_mesh()
            .x_desc("CMA-ES generation")
            .y_desc("return (episode reward sum)")
            .label_style(fonts.tick())
            .axis_desc_style(fonts.label())
            .light_line_style(RGBColor(235, 235, 235))
            .bold_line_style(RGBColor(215, 215, 215))
            .x_label_formatter(&|x| format!("{x:.0}"))
            .y_label_formatter(&|y| format!("{y:.1}"))
            .draw()
            .map_err(err)?;

        let tri = |pts: &[CurvePoint]| -> Vec<(f64, f64, f64)> {
            pts.iter()
                .map(|p| (p.generation as f64, p.value.low, p.value.high))
                .collect()
        };
        let band_label = if n_seeds >= 2 {
            "95% CI across seeds"
        } else {
            "95% CI over candidates"
        };
        // Generation mean: band, per-seed thin lines, mean line.
        chart
            .draw_series(std::iter::once(Polygon::new(
                band_points(&tri(&c.mean_return)),
                grey.mix(0.18).filled(),
            )))
            .map_err(err)?
            .label(format!("generation mean, {band_label}"))
            .legend(move |(x, y)| Rectangle::new([(x, y - 6), (x + 20, y + 6)], grey.mix(0.25).filled()));
        if n_seeds >= 2 {
            for s in &c.seeds {
                chart
                    .draw_series(LineSeries::new(
                        s.mean_return.iter().enumerate().map(|(g, &v)| (g as f64, v)),
                        grey.mix(0.45).stroke_width(1),
                    ))
                    .map_err(err)?;
            }
        }
        chart
            .draw_series(LineSeries::new(
                c.mean_return
                    .iter()
                    .map(|p| (p.generation as f64, p.value.mean)),
                grey.stroke_width(2),
            ))
            .map_err(err)?
            .label("generation mean return")
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 20, y)], grey.stroke_width(2)));
        // Best so far: band across seeds, per-seed thin lines, mean line.
        if n_seeds >= 2 {
            chart
                .draw_series(std::iter::once(Polygon::new(
                    band_points(&tri(&c.best_so_far_return)),
                    colour.mix(0.2).filled(),
                )))
                .map_err(err)?
                .label("best so far, 95% CI across seeds")
                .legend(move |(x, y)| {
                    Rectangle::new([(x, y - 6), (x + 20, y + 6)], colour.mix(0.25).filled())
                });
            for (i, s) in c.seeds.iter().enumerate() {
                let series = chart
                    .draw_series(LineSeries::new(
                        s.best_so_far_return
                            .iter()
                            .enumerate()
                            .map(|(g, &v)| (g as f64, v)),
                        colour.mix(0.55).stroke_width(1),
                    ))
                    .map_err(err)?;
                if i == 0 {
                    series.label("best so far, individual seeds").legend(move |(x, y)| {
                        PathElement::new([(x, y), (x + 20, y)], colour.mix(0.55).stroke_width(1))
                    });
                }
            }
        }
        chart
            .draw_series(LineSeries::new(
                c.best_so_far_return
                    .iter()
                    .map(|p| (p.generation as f64, p.value.mean)),
                colour.stroke_width(3),
            ))
            .map_err(err)?
            .label(if n_seeds >= 2 {
                "best so far (mean over seeds)"
            } else {
                "best so far"
            })
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 20, y)], colour.stroke_width(3)));
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::LowerRight)
            .label_font(fonts.legend())
            .background_style(WHITE.mix(0.85))
            .border_style(RGBColor(180, 180, 180))
            .draw()
            .map_err(err)?;
        Ok(())
    }
}

/// The x axis of a sample-efficiency plot.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum XAxis {
    /// CMA-ES generations.
    Generations,
    /// Cumulative real env steps.
    EnvSteps,
}

impl XAxis {
    /// Short identifier used in file names.
    pub fn slug(self) -> &'static str {
        match self {
            XAxis::Generations => "generations",
            XAxis::EnvSteps => "env_steps",
        }
    }
}

/// Sample efficiency of one group of variants: best-so-far normalised performance (mean over
/// seeds with a 95% band across seeds) against generations or real env steps, with the
/// scripted oracle as a dashed ceiling.
pub struct SampleEfficiency<'a> {
    /// Keypoint or RGB.
    pub group: Group,
    /// The group's variants present in the run, SPEC order.
    pub curves: Vec<&'a VariantCurves>,
    /// The x axis.
    pub x: XAxis,
    /// The oracle's normalised performance, if known.
    pub oracle: Option<f64>,
    /// Base font size, pixels.
    pub font_px: u32,
}

impl SampleEfficiency<'_> {
    fn x_of(&self, p: &CurvePoint) -> f64 {
        match self.x {
            XAxis::Generations => p.generation as f64,
            XAxis::EnvSteps => p.env_steps,
        }
    }
}

impl Plot for SampleEfficiency<'_> {
    fn name(&self) -> String {
        format!("sample_efficiency_{}_{}", self.group.slug(), self.x.slug())
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<(), String> {
        let fonts = Fonts { base: self.font_px };
        root.fill(&WHITE).map_err(err)?;
        let xs = self
            .curves
            .iter()
            .flat_map(|c| c.best_so_far_norm.iter().map(|p| self.x_of(p)));
        let x_max = xs.fold(1.0f64, f64::max);
        let (y0, y1) = y_range(
            self.curves
                .iter()
                .flat_map(|c| c.best_so_far_norm.iter())
                .flat_map(|p| [p.value.low, p.value.high])
                .chain(self.oracle)
                .chain(std::iter::once(0.0)),
        );
        let x_desc = match self.x {
            XAxis::Generations => "CMA-ES generation",
            XAxis::EnvSteps => "real env steps (incl. random-data rollouts)",
        };
        let title = format!(
            "{} variants: best normalised performance vs {}",
            self.group.label(),
            match self.x {
                XAxis::Generations => "generations",
                XAxis::EnvSteps => "real env steps",
            }
        );
        let mut chart = ChartBuilder::on(root)
            .caption(title, fonts.title())
            .margin(18)
            .x_label_area_size(fonts.base * 3)
            .y_label_area_size(fonts.base * 4)
            .build_cartesian_2d(0f64..x_max, y0..y1)
            .map_err(err)?;
        let x_fmt = |x: &f64| match self.x {
            XAxis::Generations => format!("{x:.0}"),
            XAxis::EnvSteps => format_steps(*x),
        };
        chart
            .configure_mesh()
            .x_desc(x_desc)
            .y_desc("best-so-far normalised performance")
            .label_style(fonts.tick())
            .axis_desc_style(fonts.label())
            .light_line_style(RGBColor(235, 235, 235))
            .bold_line_style(RGBColor(215, 215, 215))
            .x_label_formatter(&x_fmt)
            .y_label_formatter(&|y| format!("{y:.2}"))
            .draw()
            .map_err(err)?;
        for c in &self.curves {
            let colour = variant_colour(c.info);
            let pts: Vec<(f64, f64, f64)> = c
                .best_so_far_norm
                .iter()
                .map(|p| (self.x_of(p), p.value.low, p.value.high))
                .collect();
            if c.seeds.len() >= 2 {
                chart
                    .draw_series(std::iter::once(Polygon::new(
                        band_points(&pts),
                        colour.mix(0.18).filled(),
                    )))
                    .map_err(err)?;
            }
            chart
                .draw_series(LineSeries::new(
                    c.best_so_far_norm
                        .iter()
                        .map(|p| (self.x_of(p), p.value.mean)),
                    colour.stroke_width(3),
                ))
                .map_err(err)?
                .label(format!("{} ({}), n={}", c.info.id, c.info.label, c.seeds.len()))
                .legend(move |(x, y)| {
                    PathElement::new([(x, y), (x + 20, y)], colour.stroke_width(3))
                });
        }
        if let Some(o) = self.oracle.filter(|o| o.is_finite()) {
            chart
                .draw_series(DashedLineSeries::new(
                    [(0.0, o), (x_max, o)],
                    10,
                    6,
                    BLACK.stroke_width(2),
                ))
                .map_err(err)?
                .label(format!("scripted oracle ({o:.2})"))
                .legend(|(x, y)| PathElement::new([(x, y), (x + 20, y)], BLACK.stroke_width(2)));
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::LowerRight)
            .label_font(fonts.legend())
            .background_style(WHITE.mix(0.85))
            .border_style(RGBColor(180, 180, 180))
            .draw()
            .map_err(err)?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn steps_format() {
        assert_eq!(format_steps(950.0), "950");
        assert_eq!(format_steps(12_000.0), "12k");
        assert_eq!(format_steps(12_500.0), "12.5k");
        assert_eq!(format_steps(1_500_000.0), "1.5M");
        assert_eq!(format_steps(0.0), "0");
    }

    #[test]
    fn y_range_pads_and_handles_degenerate() {
        let (lo, hi) = y_range([0.0, 1.0, f64::NAN].into_iter());
        assert!(lo < 0.0 && hi > 1.0);
        assert_eq!(y_range(std::iter::empty()), (0.0, 1.0));
        assert_eq!(y_range([2.0].into_iter()), (1.5, 2.5));
    }
}
