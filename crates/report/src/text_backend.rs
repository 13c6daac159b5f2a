//! A bitmap backend with correct text layout.
//!
//! plotters' `ab_glyph` text path places each glyph at the pen position without the glyph's
//! left side bearing and with a rounded baseline, which shows as uneven letter spacing
//! ("gener ation"). [`CleanTextBitmap`] wraps the bitmap backend and lays text out itself with
//! `ab_glyph` (advances, kerning, bearings, baseline at the ascent), drawing everything else
//! through the wrapped backend unchanged.

use std::sync::OnceLock;

use ab_glyph::{Font, FontRef, Glyph, PxScale, ScaleFont, point};
use plotters::prelude::*;
use plotters_backend::text_anchor::{HPos, VPos};
use plotters_backend::{
    BackendColor, BackendCoord, BackendStyle, BackendTextStyle, DrawingErrorKind,
};

use super::figures::FONT_TTF;

fn font() -> Option<&'static FontRef<'static>> {
    static FONT: OnceLock<Option<FontRef<'static>>> = OnceLock::new();
    FONT.get_or_init(|| FontRef::try_from_slice(FONT_TTF).ok())
        .as_ref()
}

/// A line of text laid out at the origin: glyphs positioned on a baseline at the ascent.
struct Laid {
    glyphs: Vec<Glyph>,
    width_px: f32,
    height_px: f32,
}

fn lay_out(text: &str, size_px: f32) -> Option<Laid> {
    let f = font()?;
    let scale = PxScale::from(size_px);
    let sf = f.as_scaled(scale);
    let ascent = sf.ascent();
    let mut x = 0.0f32;
    let mut prev = None;
    let mut glyphs = Vec::with_capacity(text.len());
    for c in text.chars() {
        let id = sf.glyph_id(c);
        if let Some(p) = prev {
            x += sf.kern(p, id);
        }
        glyphs.push(id.with_scale_and_position(scale, point(x, ascent)));
        x += sf.h_advance(id);
        prev = Some(id);
    }
    Some(Laid {
        glyphs,
        width_px: x,
        height_px: ascent - sf.descent(),
    })
}

/// The bitmap backend with its text drawn by [`lay_out`].
pub struct CleanTextBitmap<'a> {
    inner: BitMapBackend<'a>,
}

impl<'a> CleanTextBitmap<'a> {
    /// Wraps a bitmap backend drawing into an RGB `buffer` of `size` pixels.
    pub fn with_buffer(buffer: &'a mut [u8], size: (u32, u32)) -> Self {
        Self {
            inner: BitMapBackend::with_buffer(buffer, size),
        }
    }
}

type Error = <BitMapBackend<'static> as DrawingBackend>::ErrorType;

impl DrawingBackend for CleanTextBitmap<'_> {
    type ErrorType = Error;

    fn get_size(&self) -> (u32, u32) {
        self.inner.get_size()
    }

    fn ensure_prepared(&mut self) -> Result<(), DrawingErrorKind<Error>> {
        self.inner.ensure_prepared()
    }

    fn present(&mut self) -> Result<(), DrawingErrorKind<Error>> {
        self.inner.present()
    }

    fn draw_pixel(
        &mut self,
        p: BackendCoord,
        c: BackendColor,
    ) -> Result<(), DrawingErrorKind<Error>> {
        self.inner.draw_pixel(p, c)
    }

    fn draw_line<S: BackendStyle>(
        &mut self,
        from: BackendCoord,
        to: BackendCoord,
        style: &S,
    ) -> Result<(), DrawingErrorKind<Error>> {
        self.inner.draw_line(from, to, style)
    }

    fn draw_rect<S: BackendStyle>(
        &mut self,
        ul: BackendCoord,
        br: BackendCoord,
        style: &S,
        fill: bool,
    ) -> Result<(), DrawingErrorKind<Error>> {
        self.inner.draw_rect(ul, br, style, fill)
    }

    fn draw_path<S: BackendStyle, I: IntoIterator<Item = BackendCoord>>(
        &mut self,
        path: I,
        style: &S,
    ) -> Result<(), DrawingErrorKind<Error>> {
        self.inner.draw_path(path, style)
    }

    fn draw_circle<S: BackendStyle>(
        &mut self,
        center: BackendCoord,
        radius: u32,
        style: &S,
        fill: bool,
    ) -> Result<(), DrawingErrorKind<Error>> {
        self.inner.draw_circle(center, radius, style, fill)
    }

    fn fill_polygon<S: BackendStyle, I: IntoIterator<Item = BackendCoord>>(
        &mut self,
        vert: I,
        style: &S,
    ) -> Result<(), DrawingErrorKind<Error>> {
        self.inner.fill_polygon(vert, style)
    }

    fn blit_bitmap(
        &mut self,
        pos: BackendCoord,
        size: (u32, u32),
        src: &[u8],
    ) -> Result<(), DrawingErrorKind<Error>> {
        self.inner.blit_bitmap(pos, size, src)
    }

    fn draw_text<T: BackendTextStyle>(
        &mut self,
        text: &str,
        style: &T,
        pos: BackendCoord,
    ) -> Result<(), DrawingErrorKind<Error>> {
        let colour = style.color();
        if colour.alpha == 0.0 {
            return Ok(());
        }
        let (Some(f), Some(laid)) = (font(), lay_out(text, style.size() as f32)) else {
            return self.inner.draw_text(text, style, pos);
        };
        let (w, h) = (laid.width_px.round() as i32, laid.height_px.round() as i32);
        let dx = match style.anchor().h_pos {
            HPos::Left => 0,
            HPos::Center => -w / 2,
            HPos::Right => -w,
        };
        let dy = match style.anchor().v_pos {
            VPos::Top => 0,
            VPos::Center => -h / 2,
            VPos::Bottom => -h,
        };
        let trans = style.transform();
        let (width, height) = self.get_size();
        let mut pixels = Vec::new();
        for g in laid.glyphs {
            let Some(outline) = f.outline_glyph(g) else {
                continue;
            };
            let b = outline.px_bounds();
            outline.draw(|gx, gy, coverage| {
                if coverage > 0.0 {
                    let lx = b.min.x as i32 + gx as i32 + dx;
                    let ly = b.min.y as i32 + gy as i32 + dy;
                    let (tx, ty) = trans.transform(lx, ly);
                    pixels.push((pos.0 + tx, pos.1 + ty, coverage));
                }
            });
        }
        for (x, y, coverage) in pixels {
            if x >= 0 && y >= 0 && x < width as i32 && y < height as i32 {
                self.inner.draw_pixel(
                    (x, y),
                    BackendColor {
                        alpha: colour.alpha * f64::from(coverage.min(1.0)),
                        rgb: colour.rgb,
                    },
                )?;
            }
        }
        Ok(())
    }

    fn estimate_text_size<T: BackendTextStyle>(
        &self,
        text: &str,
        style: &T,
    ) -> Result<(u32, u32), DrawingErrorKind<Error>> {
        match lay_out(text, style.size() as f32) {
            Some(l) => Ok((l.width_px.round() as u32, l.height_px.round() as u32)),
            None => self.inner.estimate_text_size(text, style),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn layout_uses_advances_and_grows_with_text() {
        let a = lay_out("generation", 20.0).unwrap();
        let b = lay_out("generation generation", 20.0).unwrap();
        assert!(a.width_px > 50.0 && a.width_px < 150.0, "{}", a.width_px);
        assert!(b.width_px > 2.0 * a.width_px);
        assert!((a.height_px - 20.0).abs() < 1.0);
        // Pen positions strictly increase.
        assert!(
            a.glyphs
                .windows(2)
                .all(|w| w[1].position.x > w[0].position.x)
        );
    }
}
