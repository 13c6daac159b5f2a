//! The side-by-side figure of final cloth states: one labelled tile per variant (its best
//! seed's `best/final.png`) and one for the scripted oracle, as PNG and as SVG (the SVG
//! embeds the tiles as PNG data URIs, so it too is self-contained).

use std::path::Path;

use base64::Engine;
use image::{Rgb, RgbImage, imageops};
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use super::error::ReportError;
use super::figures::{RenderedFigure, ensure_font};
use super::io::png_bytes;

/// One tile of the montage.
#[derive(Clone, Debug)]
pub struct Tile {
    /// First label line (the variant id, or "scripted oracle").
    pub title: String,
    /// Second label line (what the number below it is).
    pub detail: String,
    /// Colour of the bar above the labels (the variant's colour).
    pub rgb: (u8, u8, u8),
    /// The image, resized to the tile; `None` draws a "no image" placeholder.
    pub image: Option<RgbImage>,
}

/// Loads a PNG for a tile, resized to `tile_px` square; `None` (with a note) when it is
/// missing or cannot be decoded.
pub fn load_tile_image(path: &Path, tile_px: u32, notes: &mut Vec<String>) -> Option<RgbImage> {
    let bytes = match std::fs::read(path) {
        Ok(b) => b,
        Err(e) => {
            notes.push(format!("cannot read {}: {e}", path.display()));
            return None;
        }
    };
    match image::load_from_memory_with_format(&bytes, image::ImageFormat::Png) {
        Ok(img) => Some(imageops::resize(
            &img.to_rgb8(),
            tile_px,
            tile_px,
            imageops::FilterType::Triangle,
        )),
        Err(e) => {
            notes.push(format!("cannot decode {}: {e}", path.display()));
            None
        }
    }
}

const PAD: u32 = 14;
const HEADER: u32 = 56;
const LABEL: u32 = 62;
const COLUMNS: u32 = 4;

struct Layout {
    tile: u32,
    cols: u32,
    width: u32,
    height: u32,
}

impl Layout {
    fn new(n: usize, tile: u32) -> Self {
        let n = n.max(1) as u32;
        let cols = n.min(COLUMNS);
        let rows = n.div_ceil(cols);
        Layout {
            tile,
            cols,
            width: cols * (tile + PAD) + PAD,
            height: HEADER + rows * (tile + LABEL + PAD),
        }
    }
    /// Top-left corner of tile `i`.
    fn origin(&self, i: usize) -> (u32, u32) {
        let i = i as u32;
        let (c, r) = (i % self.cols, i / self.cols);
        (
            PAD + c * (self.tile + PAD),
            HEADER + r * (self.tile + LABEL + PAD),
        )
    }
}

const TITLE: &str = "Final cloth state of each variant's best controller";

/// Draws the montage as PNG and SVG.
pub fn render_montage(tiles: &[Tile], tile_px: u32) -> Result<RenderedFigure, ReportError> {
    ensure_font()?;
    let name = "final_states".to_string();
    let fail = |message: String| ReportError::Figure {
        name: name.clone(),
        message,
    };
    let lay = Layout::new(tiles.len(), tile_px);
    let mut img = RgbImage::from_pixel(lay.width, lay.height, Rgb([255, 255, 255]));
    for (i, t) in tiles.iter().enumerate() {
        let (x, y) = lay.origin(i);
        match &t.image {
            Some(tile) => imageops::overlay(&mut img, tile, i64::from(x), i64::from(y)),
            None => {
                let grey = RgbImage::from_pixel(tile_px, tile_px, Rgb([225, 225, 225]));
                imageops::overlay(&mut img, &grey, i64::from(x), i64::from(y));
            }
        }
    }
    let (w, h) = (lay.width, lay.height);
    let mut buf = img.into_raw();
    {
        let root =
            super::text_backend::CleanTextBitmap::with_buffer(&mut buf, (w, h)).into_drawing_area();
        let e = |e: DrawingAreaErrorKind<_>| fail(e.to_string());
        let centre = Pos::new(HPos::Center, VPos::Top);
        root.draw(&Text::new(
            TITLE,
            (w as i32 / 2, 14),
            ("sans-serif", 26).into_font().color(&BLACK).pos(centre),
        ))
        .map_err(e)?;
        for (i, t) in tiles.iter().enumerate() {
            let (x, y) = lay.origin(i);
            let (x, y, s) = (x as i32, y as i32, tile_px as i32);
            let c = RGBColor(t.rgb.0, t.rgb.1, t.rgb.2);
            root.draw(&Rectangle::new(
                [(x, y + s), (x + s, y + s + 6)],
                c.filled(),
            ))
            .map_err(e)?;
            if t.image.is_none() {
                root.draw(&Text::new(
                    "no image",
                    (x + s / 2, y + s / 2 - 10),
                    ("sans-serif", 20)
                        .into_font()
                        .color(&RGBColor(110, 110, 110))
                        .pos(centre),
                ))
                .map_err(e)?;
            }
            root.draw(&Text::new(
                t.title.as_str(),
                (x + s / 2, y + s + 12),
                ("sans-serif", 21).into_font().color(&BLACK).pos(centre),
            ))
            .map_err(e)?;
            root.draw(&Text::new(
                t.detail.as_str(),
                (x + s / 2, y + s + 38),
                ("sans-serif", 16)
                    .into_font()
                    .color(&RGBColor(70, 70, 70))
                    .pos(centre),
            ))
            .map_err(e)?;
        }
        root.present().map_err(e)?;
    }
    let img = RgbImage::from_raw(w, h, buf).ok_or_else(|| fail("bad buffer size".into()))?;
    let png = png_bytes(&img).map_err(fail)?;
    let svg = montage_svg(tiles, &lay).map_err(fail)?;
    Ok(RenderedFigure { name, png, svg })
}

/// Escapes text for XML/HTML.
pub fn xml_escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

fn montage_svg(tiles: &[Tile], lay: &Layout) -> Result<String, String> {
    let b64 = base64::engine::general_purpose::STANDARD;
    let s = lay.tile;
    let mut out = format!(
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{w}\" height=\"{h}\" viewBox=\"0 0 {w} {h}\" \
         font-family=\"DejaVu Sans, sans-serif\">\n<rect width=\"{w}\" height=\"{h}\" fill=\"white\"/>\n\
         <text x=\"{cx}\" y=\"38\" font-size=\"26\" text-anchor=\"middle\">{title}</text>\n",
        w = lay.width,
        h = lay.height,
        cx = lay.width / 2,
        title = xml_escape(TITLE),
    );
    for (i, t) in tiles.iter().enumerate() {
        let (x, y) = lay.origin(i);
        match &t.image {
            Some(img) => out.push_str(&format!(
                "<image x=\"{x}\" y=\"{y}\" width=\"{s}\" height=\"{s}\" href=\"data:image/png;base64,{}\"/>\n",
                b64.encode(png_bytes(img)?)
            )),
            None => out.push_str(&format!(
                "<rect x=\"{x}\" y=\"{y}\" width=\"{s}\" height=\"{s}\" fill=\"#e1e1e1\"/>\n\
                 <text x=\"{cx}\" y=\"{cy}\" font-size=\"20\" fill=\"#6e6e6e\" text-anchor=\"middle\">no image</text>\n",
                cx = x + s / 2,
                cy = y + s / 2,
            )),
        }
        out.push_str(&format!(
            "<rect x=\"{x}\" y=\"{by}\" width=\"{s}\" height=\"6\" fill=\"rgb({r},{g},{b})\"/>\n\
             <text x=\"{cx}\" y=\"{ty}\" font-size=\"21\" text-anchor=\"middle\">{title}</text>\n\
             <text x=\"{cx}\" y=\"{dy}\" font-size=\"16\" fill=\"#464646\" text-anchor=\"middle\">{detail}</text>\n",
            by = y + s,
            r = t.rgb.0,
            g = t.rgb.1,
            b = t.rgb.2,
            cx = x + s / 2,
            ty = y + s + 32,
            dy = y + s + 55,
            title = xml_escape(&t.title),
            detail = xml_escape(&t.detail),
        ));
    }
    out.push_str("</svg>\n");
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn layout_fits_all_tiles() {
        for n in 1..=9 {
            let lay = Layout::new(n, 100);
            for i in 0..n {
                let (x, y) = lay.origin(i);
                assert!(
                    x + 100 <= lay.width && y + 100 + LABEL <= lay.height,
                    "n={n} i={i}"
                );
            }
        }
        assert_eq!(xml_escape("a<b & \"c\">"), "a&lt;b &amp; &quot;c&quot;&gt;");
    }
}
