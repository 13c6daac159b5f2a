//! The report's line plots, drawn with plotters into both a PNG (bitmap backend, text with the
//! embedded DejaVu Sans) and an SVG (text as `<text>` elements).
//!
//! Each plot is a [`Plot`]: one `draw` generic over the backend, so the PNG and the SVG are
//! the same drawing.

pub mod sweep;

use std::sync::OnceLock;

use plotters::coord::Shift;
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;
use plotters::style::FontStyle;

use super::analysis::{CurvePoint, SeedCurves, VariantCurves};
use super::error::ReportError;
use crate::ReportConfig;
use runformat::variants::{Group, Variant};

/// DejaVu Sans, embedded so figures render on machines without fonts (licence next to it).
pub(crate) static FONT_TTF: &[u8] = include_bytes!("../assets/DejaVuSans.ttf");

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
        let root =
            super::text_backend::CleanTextBitmap::with_buffer(&mut buf, (w, h)).into_drawing_area();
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
pub fn variant_colour(info: &Variant) -> RGBColor {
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
pub(crate) fn y_range(values: impl Iterator<Item = f64>) -> (f64, f64) {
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

pub(crate) fn err<E: std::fmt::Display>(e: E) -> String {
    e.to_string()
}

/// Font sizes derived from the configured base size.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Fonts {
    /// Base size, pixels.
    pub(crate) base: u32,
}

impl Fonts {
    pub(crate) fn title(self) -> (&'static str, u32) {
        ("sans-serif", self.base * 5 / 4)
    }
    pub(crate) fn label(self) -> (&'static str, u32) {
        ("sans-serif", self.base)
    }
    pub(crate) fn tick(self) -> (&'static str, u32) {
        ("sans-serif", self.base * 4 / 5)
    }
    pub(crate) fn legend(self) -> (&'static str, u32) {
        ("sans-serif", self.base * 4 / 5)
    }
}

/// The outline of a band through (x, low, high) points; points with a non-finite value are
/// left out.
fn band_points(points: &[(f64, f64, f64)]) -> Vec<(f64, f64)> {
    let points: Vec<(f64, f64, f64)> = points
        .iter()
        .copied()
        .filter(|(x, lo, hi)| x.is_finite() && lo.is_finite() && hi.is_finite())
        .collect();
    points
        .iter()
        .map(|&(x, _, hi)| (x, hi))
        .chain(points.iter().rev().map(|&(x, lo, _)| (x, lo)))
        .collect()
}

/// Decimals for y tick labels so that ticks read cleanly for the range shown.
pub(crate) fn y_decimals(y0: f64, y1: f64) -> usize {
    let range = (y1 - y0).abs();
    if range >= 20.0 {
        0
    } else if range >= 2.0 {
        1
    } else {
        2
    }
}

/// What a legend entry looks like.
#[derive(Clone, Copy, Debug)]
pub(crate) enum Swatch {
    /// A solid line of the given width.
    Line(RGBAColor, u32),
    /// A translucent band.
    Band(RGBAColor),
    /// A dashed line.
    Dashed(RGBAColor),
    /// A horizontal bar with a filled circle on it (a mean and its interval).
    BarDot(RGBAColor),
    /// A horizontal bar with a filled triangle on it.
    BarTriangle(RGBAColor),
    /// A small circle (one seed).
    Dot(RGBAColor),
}

/// The legend, drawn below the plot in columns so it never hides data.
pub(crate) fn draw_legend<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    entries: &[(String, Swatch)],
    fonts: Fonts,
    column_x: &[i32],
) -> Result<(), String> {
    let columns = column_x.len().max(1);
    let row_h = (fonts.base as i32 * 3) / 2;
    let style = TextStyle::from(fonts.legend().into_font())
        .color(&BLACK)
        .pos(plotters::style::text_anchor::Pos::new(
            plotters::style::text_anchor::HPos::Left,
            plotters::style::text_anchor::VPos::Center,
        ));
    for (i, (label, swatch)) in entries.iter().enumerate() {
        let x = column_x.get(i % columns).copied().unwrap_or(0);
        let y = 8 + (i / columns) as i32 * row_h + row_h / 2;
        match *swatch {
            Swatch::Line(c, width) => area
                .draw(&PathElement::new(
                    [(x, y), (x + 30, y)],
                    c.stroke_width(width),
                ))
                .map_err(err)?,
            Swatch::Band(c) => area
                .draw(&Rectangle::new([(x, y - 7), (x + 30, y + 7)], c.filled()))
                .map_err(err)?,
            Swatch::Dashed(c) => {
                for k in 0..3 {
                    let x0 = x + k * 11;
                    area.draw(&PathElement::new([(x0, y), (x0 + 7, y)], c.stroke_width(2)))
                        .map_err(err)?;
                }
            }
            Swatch::BarDot(c) => {
                area.draw(&PathElement::new([(x, y), (x + 30, y)], c.stroke_width(4)))
                    .map_err(err)?;
                area.draw(&Circle::new((x + 15, y), 7, c.filled()))
                    .map_err(err)?;
            }
            Swatch::BarTriangle(c) => {
                area.draw(&PathElement::new([(x, y), (x + 30, y)], c.stroke_width(4)))
                    .map_err(err)?;
                area.draw(&TriangleMarker::new((x + 15, y), 9, c.filled()))
                    .map_err(err)?;
            }
            Swatch::Dot(c) => area
                .draw(&Circle::new((x + 15, y), 5, c.stroke_width(2)))
                .map_err(err)?,
        }
        area.draw(&Text::new(label.clone(), (x + 40, y), style.clone()))
            .map_err(err)?;
    }
    Ok(())
}

/// The plot area, the legend area and the legend's column positions (pixels from the left).
pub(crate) type Areas<DB> = (DrawingArea<DB, Shift>, DrawingArea<DB, Shift>, Vec<i32>);

/// Splits a figure into title, plot and legend areas. The legend takes as many columns (up
/// to three, filled row by row) as fit the width, each column as wide as its longest label.
pub(crate) fn layout<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    title: &str,
    fonts: Fonts,
    legend: &[(String, Swatch)],
    left_px: i32,
) -> Result<Areas<DB>, String> {
    root.fill(&WHITE).map_err(err)?;
    let (w, _) = root.dim_in_pixel();
    let font = TextStyle::from(fonts.legend().into_font());
    let mut widths = Vec::with_capacity(legend.len());
    for (label, _) in legend {
        let (lw, _) = root.estimate_text_size(label, &font).map_err(err)?;
        widths.push(lw as i32 + 40 + 28);
    }
    let available = w as i32 - left_px;
    let mut column_x = vec![left_px];
    for columns in (2..=3usize).rev() {
        let col_w: Vec<i32> = (0..columns)
            .map(|c| {
                widths
                    .iter()
                    .skip(c)
                    .step_by(columns)
                    .copied()
                    .max()
                    .unwrap_or(0)
            })
            .collect();
        if legend.len() >= columns && col_w.iter().sum::<i32>() <= available {
            column_x = col_w
                .iter()
                .scan(left_px, |x, cw| {
                    let here = *x;
                    *x += cw;
                    Some(here)
                })
                .collect();
            break;
        }
    }
    // The title shrinks to fit the width (long variant labels).
    let mut title_px = fonts.title().1;
    while title_px > 12 {
        let style = TextStyle::from(("sans-serif", title_px).into_font());
        let (tw, _) = root.estimate_text_size(title, &style).map_err(err)?;
        if tw + 24 <= w {
            break;
        }
        title_px -= 1;
    }
    let body = root
        .margin(10, 0, 0, 0)
        .titled(title, ("sans-serif", title_px).into_font().color(&BLACK))
        .map_err(err)?;
    let (_, h) = body.dim_in_pixel();
    let rows = legend.len().div_ceil(column_x.len()) as u32;
    let legend_h = rows * (fonts.base * 3 / 2) + 16;
    let (plot, legend_area) = body.split_vertically(h.saturating_sub(legend_h));
    Ok((plot, legend_area, column_x))
}

pub(crate) const GRID: RGBColor = RGBColor(222, 222, 222);

/// A line chart of the report: x over `x`, y over `y`, with its margins, grid and labels.
pub(crate) type LineChart<'a, DB> =
    ChartContext<'a, DB, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

/// The axis texts of a [`line_chart`].
pub(crate) struct Axes<'a> {
    /// The x axis's description.
    pub x_desc: &'a str,
    /// The y axis's description.
    pub y_desc: &'a str,
    /// The x tick labels.
    pub x_fmt: &'a dyn Fn(&f64) -> String,
    /// Width of the y label area, pixels.
    pub y_label_px: u32,
}

/// Builds a [`LineChart`] on `plot` and draws its mesh.
pub(crate) fn line_chart<'a, DB: DrawingBackend>(
    plot: &'a DrawingArea<DB, Shift>,
    fonts: Fonts,
    x: (f64, f64),
    y: (f64, f64),
    axes: &Axes,
) -> Result<LineChart<'a, DB>, String> {
    let mut chart = ChartBuilder::on(plot)
        .margin_left(12)
        .margin_right(28)
        .margin_top(8)
        .x_label_area_size(fonts.base * 5 / 2)
        .y_label_area_size(axes.y_label_px)
        .build_cartesian_2d(x.0..x.1, y.0..y.1)
        .map_err(err)?;
    let dec = y_decimals(y.0, y.1);
    chart
        .configure_mesh()
        .x_desc(axes.x_desc)
        .y_desc(axes.y_desc)
        .label_style(fonts.tick())
        .axis_desc_style(fonts.label())
        .light_line_style(TRANSPARENT)
        .bold_line_style(GRID)
        .x_label_formatter(axes.x_fmt)
        .y_label_formatter(&|v| fmt_tick(*v, dec))
        .draw()
        .map_err(err)?;
    Ok(chart)
}

/// The scripted oracle's normalised performance `o` as a dashed line across the chart.
pub(crate) fn oracle_line<DB: DrawingBackend>(
    chart: &mut LineChart<DB>,
    o: f64,
    x_max: f64,
) -> Result<(), String> {
    dashed_line(chart, o, x_max, BLACK, 10)
}

/// The CEM dynamics oracle's colour: grey, with short dashes.
pub(crate) const CEM_ORACLE_RGB: RGBColor = RGBColor(110, 110, 110);

/// A horizontal dashed line at `y` in `colour`, dashes `dash` pixels long.
fn dashed_line<DB: DrawingBackend>(
    chart: &mut LineChart<DB>,
    y: f64,
    x_max: f64,
    colour: RGBColor,
    dash: u32,
) -> Result<(), String> {
    chart
        .draw_series(DashedLineSeries::new(
            [(0.0, y), (x_max, y)],
            dash,
            6,
            colour.stroke_width(2),
        ))
        .map_err(err)?;
    Ok(())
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
        let grey = RGBColor(80, 80, 80);
        let n_seeds = c.seeds.len();
        let multi = n_seeds >= 2;

        // A legend entry's text with several seeds, and with one.
        let label =
            |several: &str, one: &str| -> String { if multi { several } else { one }.into() };
        let mut legend: Vec<(String, Swatch)> = vec![(
            label("best so far, mean over seeds", "best so far"),
            Swatch::Line(colour.to_rgba(), 3),
        )];
        if multi {
            legend.push((
                "best so far, 95% CI across seeds".into(),
                Swatch::Band(colour.mix(0.25)),
            ));
            legend.push((
                "best so far, individual seeds".into(),
                Swatch::Line(colour.mix(0.6), 1),
            ));
        }
        legend.push((
            label(
                "generation mean return, mean over seeds",
                "generation mean return",
            ),
            Swatch::Line(grey.to_rgba(), 2),
        ));
        legend.push((
            label(
                "generation mean, 95% CI across seeds",
                "generation mean, 95% CI over candidates",
            ),
            Swatch::Band(grey.mix(0.25)),
        ));
        if !c.iteration_starts.is_empty() {
            legend.push((
                "start of an iteration / loop".into(),
                Swatch::Dashed(RGBColor(150, 150, 150).to_rgba()),
            ));
        }
        let title = format!(
            "{} ({}): learning curve, {} seed{}",
            c.info.id,
            c.info.label,
            n_seeds,
            if n_seeds == 1 { "" } else { "s" }
        );
        let y_label_px = fonts.base * 4;
        let (plot, legend_area, column_x) =
            layout(root, &title, fonts, &legend, y_label_px as i32 + 12)?;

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
        let axes = Axes {
            x_desc: "CMA-ES generation",
            y_desc: "return (episode reward sum)",
            x_fmt: &|x| format!("{x:.0}"),
            y_label_px,
        };
        let mut chart = line_chart(&plot, fonts, (0.0, x_max), (y0, y1), &axes)?;

        for &g in &c.iteration_starts {
            let x = g as f64 - 0.5;
            chart
                .draw_series(DashedLineSeries::new(
                    [(x, y0), (x, y1)],
                    6,
                    5,
                    RGBColor(150, 150, 150).stroke_width(1),
                ))
                .map_err(err)?;
        }
        let tri = |pts: &[CurvePoint]| -> Vec<(f64, f64, f64)> {
            pts.iter()
                .map(|p| (p.generation as f64, p.value.low, p.value.high))
                .collect()
        };
        // The generation mean, then the best so far: each its band (the mean's always, the
        // best's across seeds), the seeds' thin lines (with several seeds) and its mean line.
        let mean_return: fn(&SeedCurves) -> &[f64] = |s| &s.mean_return;
        let best_so_far: fn(&SeedCurves) -> &[f64] = |s| &s.best_so_far_return;
        for (pts, per_seed, band, colour, (band_mix, seed_mix, width)) in [
            (&c.mean_return, mean_return, true, grey, (0.16, 0.4, 2)),
            (
                &c.best_so_far_return,
                best_so_far,
                multi,
                colour,
                (0.2, 0.6, 3),
            ),
        ] {
            if band {
                chart
                    .draw_series(std::iter::once(Polygon::new(
                        band_points(&tri(pts)),
                        colour.mix(band_mix).filled(),
                    )))
                    .map_err(err)?;
            }
            if multi {
                for s in &c.seeds {
                    chart
                        .draw_series(LineSeries::new(
                            per_seed(s)
                                .iter()
                                .enumerate()
                                .map(|(g, &v)| (g as f64, v))
                                .filter(|(_, v)| v.is_finite()),
                            colour.mix(seed_mix).stroke_width(1),
                        ))
                        .map_err(err)?;
                }
            }
            chart
                .draw_series(LineSeries::new(
                    pts.iter().map(|p| (p.generation as f64, p.value.mean)),
                    colour.stroke_width(width),
                ))
                .map_err(err)?;
        }
        draw_legend(&legend_area, &legend, fonts, &column_x)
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
    /// The group's variants present in the run, the study's order.
    pub curves: Vec<&'a VariantCurves>,
    /// The x axis.
    pub x: XAxis,
    /// The oracle's normalised performance, if known.
    pub oracle: Option<f64>,
    /// The CEM dynamics oracle's, for a run with a dream or planning variant.
    pub cem_oracle: Option<f64>,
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

    /// The curve of `c` on this x axis.
    fn points<'c>(&self, c: &'c VariantCurves) -> &'c [CurvePoint] {
        match self.x {
            XAxis::Generations => &c.best_so_far_norm,
            XAxis::EnvSteps => &c.best_so_far_norm_by_steps,
        }
    }
}

impl Plot for SampleEfficiency<'_> {
    fn name(&self) -> String {
        format!("sample_efficiency_{}_{}", self.group.slug(), self.x.slug())
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<(), String> {
        let fonts = Fonts { base: self.font_px };
        let oracle = self.oracle.filter(|o| o.is_finite());
        // Seed counts go in the band entry when equal across variants, else per label.
        let counts: Vec<usize> = self.curves.iter().map(|c| c.seeds.len()).collect();
        let same_n = counts.windows(2).all(|w| w[0] == w[1]);
        let mut legend: Vec<(String, Swatch)> = self
            .curves
            .iter()
            .map(|c| {
                let n = c.seeds.len();
                let label = if same_n {
                    format!("{} ({})", c.info.id, c.info.label)
                } else {
                    format!("{} ({}), n = {n}", c.info.id, c.info.label)
                };
                (label, Swatch::Line(variant_colour(c.info).to_rgba(), 3))
            })
            .collect();
        if let Some(o) = oracle {
            legend.push((
                format!("scripted oracle ({o:.2})"),
                Swatch::Dashed(BLACK.to_rgba()),
            ));
        }
        let cem = self.cem_oracle.filter(|o| o.is_finite());
        if let Some(o) = cem {
            legend.push((
                format!("CEM on the simulator ({o:.2})"),
                Swatch::Dashed(CEM_ORACLE_RGB.to_rgba()),
            ));
        }
        let band = match (same_n, counts.first()) {
            (true, Some(1)) => "single seed: no band".to_string(),
            (true, Some(n)) => format!("95% CI across {n} seeds"),
            _ => "95% CI across seeds".to_string(),
        };
        legend.push((band, Swatch::Band(RGBColor(120, 120, 120).mix(0.25))));
        let title = format!(
            "{} variants: sample efficiency, per {}",
            match self.group {
                Group::Keypoint => "Keypoint",
                Group::Rgb => "RGB",
            },
            match self.x {
                XAxis::Generations => "generation",
                XAxis::EnvSteps => "real env step",
            }
        );
        let y_label_px = fonts.base * 4;
        let (plot, legend_area, column_x) =
            layout(root, &title, fonts, &legend, y_label_px as i32 + 12)?;

        let xs = self
            .curves
            .iter()
            .flat_map(|c| self.points(c).iter().map(|p| self.x_of(p)));
        let x_max = xs.fold(1.0f64, f64::max);
        let (y0, y1) = y_range(
            self.curves
                .iter()
                .flat_map(|c| self.points(c).iter())
                .flat_map(|p| [p.value.low, p.value.high])
                .chain(oracle)
                .chain(cem)
                .chain(std::iter::once(0.0)),
        );
        let x_desc = match self.x {
            XAxis::Generations => "CMA-ES generation",
            XAxis::EnvSteps => "real env steps (random-data rollouts included)",
        };
        let x_fmt = |x: &f64| match self.x {
            XAxis::Generations => format!("{x:.0}"),
            XAxis::EnvSteps => format_steps(*x),
        };
        let axes = Axes {
            x_desc,
            y_desc: "best normalised performance so far",
            x_fmt: &x_fmt,
            y_label_px,
        };
        let mut chart = line_chart(&plot, fonts, (0.0, x_max), (y0, y1), &axes)?;
        for c in &self.curves {
            if c.seeds.len() >= 2 {
                let pts: Vec<(f64, f64, f64)> = self
                    .points(c)
                    .iter()
                    .map(|p| (self.x_of(p), p.value.low, p.value.high))
                    .collect();
                chart
                    .draw_series(std::iter::once(Polygon::new(
                        band_points(&pts),
                        variant_colour(c.info).mix(0.14).filled(),
                    )))
                    .map_err(err)?;
            }
        }
        for c in &self.curves {
            chart
                .draw_series(LineSeries::new(
                    self.points(c).iter().map(|p| (self.x_of(p), p.value.mean)),
                    variant_colour(c.info).stroke_width(3),
                ))
                .map_err(err)?;
        }
        if let Some(o) = oracle {
            oracle_line(&mut chart, o, x_max)?;
        }
        if let Some(o) = cem {
            dashed_line(&mut chart, o, x_max, CEM_ORACLE_RGB, 4)?;
        }
        draw_legend(&legend_area, &legend, fonts, &column_x)
    }
}

/// A tick label with `dec` decimals; a value that rounds to zero is "0", never "-0".
pub(crate) fn fmt_tick(v: f64, dec: usize) -> String {
    let s = format!("{v:.dec$}");
    match s.strip_prefix('-') {
        Some(rest) if rest.chars().all(|c| c == '0' || c == '.') => rest.to_string(),
        _ => s,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_tick_that_rounds_to_zero_has_no_minus_sign() {
        assert_eq!(fmt_tick(-1e-17, 2), "0.00");
        assert_eq!(fmt_tick(-0.004, 2), "0.00");
        assert_eq!(fmt_tick(-0.2, 2), "-0.20");
        assert_eq!(fmt_tick(0.5, 1), "0.5");
    }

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
