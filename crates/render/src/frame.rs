//! An owned RGB image plus the 2-D drawing helpers used for overlays and montages.

use glam::Vec3A;

use crate::RenderError;
use crate::camera::Camera;

/// An RGB image, 8 bits per channel, row-major, top row first.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Frame {
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    /// `width * height * 3` bytes.
    pub rgb: Vec<u8>,
}

impl Frame {
    /// Wraps `rgb`, checking its length against the size.
    pub fn new(width: usize, height: usize, rgb: Vec<u8>) -> Result<Self, RenderError> {
        if width == 0 || height == 0 || rgb.len() != width * height * 3 {
            return Err(RenderError::InvalidInput(format!(
                "frame of {width}×{height} needs {} bytes, got {}",
                width * height * 3,
                rgb.len()
            )));
        }
        Ok(Self { width, height, rgb })
    }

    /// A frame filled with one colour.
    pub fn filled(width: usize, height: usize, colour: [u8; 3]) -> Self {
        let rgb = colour.repeat(width * height);
        Self { width, height, rgb }
    }

    /// The colour of pixel (x, y); `None` outside the frame.
    pub fn pixel(&self, x: usize, y: usize) -> Option<[u8; 3]> {
        if x >= self.width || y >= self.height {
            return None;
        }
        let i = (y * self.width + x) * 3;
        Some([self.rgb[i], self.rgb[i + 1], self.rgb[i + 2]])
    }

    /// Enlarges the frame by an integer factor, nearest neighbour (for looking at 64 px
    /// observations next to larger renders).
    pub fn upscale_nearest(&self, factor: usize) -> Frame {
        let factor = factor.max(1);
        let (w, h) = (self.width * factor, self.height * factor);
        let mut rgb = Vec::with_capacity(w * h * 3);
        for y in 0..h {
            for x in 0..w {
                let i = ((y / factor) * self.width + x / factor) * 3;
                rgb.extend_from_slice(&self.rgb[i..i + 3]);
            }
        }
        Frame {
            width: w,
            height: h,
            rgb,
        }
    }

    /// Copies `src` into this frame with its top-left corner at (x0, y0), clipped.
    pub fn blit(&mut self, src: &Frame, x0: usize, y0: usize) {
        for y in 0..src.height.min(self.height.saturating_sub(y0)) {
            let n = src.width.min(self.width.saturating_sub(x0)) * 3;
            let d = ((y0 + y) * self.width + x0) * 3;
            let s = y * src.width * 3;
            self.rgb[d..d + n].copy_from_slice(&src.rgb[s..s + n]);
        }
    }
}

/// Lays frames out in a grid of `columns` columns, each cell as large as the largest frame,
/// separated by `gap_px` pixels of `background`. Used for side-by-side comparisons.
pub fn montage(
    frames: &[Frame],
    columns: usize,
    gap_px: usize,
    background: [u8; 3],
) -> Result<Frame, RenderError> {
    if frames.is_empty() || columns == 0 {
        return Err(RenderError::InvalidInput(
            "a montage needs at least one frame and one column".into(),
        ));
    }
    let cell_w = frames.iter().map(|f| f.width).max().unwrap_or(1);
    let cell_h = frames.iter().map(|f| f.height).max().unwrap_or(1);
    let columns = columns.min(frames.len());
    let rows = frames.len().div_ceil(columns);
    let width = columns * cell_w + (columns + 1) * gap_px;
    let height = rows * cell_h + (rows + 1) * gap_px;
    let mut out = Frame::filled(width, height, background);
    for (k, f) in frames.iter().enumerate() {
        let (c, r) = (k % columns, k / columns);
        out.blit(
            f,
            gap_px + c * (cell_w + gap_px),
            gap_px + r * (cell_h + gap_px),
        );
    }
    Ok(out)
}

/// Draws filled, anti-aliased discs of `radius_px` at pixel positions `points_px` (the
/// coordinates [`Camera::project`] returns). Points off the frame or non-finite are skipped.
pub fn draw_points(frame: &mut Frame, points_px: &[(f32, f32)], colour: [u8; 3], radius_px: f32) {
    if radius_px.is_nan() || radius_px <= 0.0 {
        return;
    }
    for &(px, py) in points_px {
        if !(px.is_finite() && py.is_finite()) {
            continue;
        }
        let reach = radius_px + 1.0;
        let x0 = (px - reach).floor().max(0.0) as usize;
        let y0 = (py - reach).floor().max(0.0) as usize;
        let x1 = ((px + reach).ceil().min(frame.width as f32)).max(0.0) as usize;
        let y1 = ((py + reach).ceil().min(frame.height as f32)).max(0.0) as usize;
        for y in y0..y1 {
            for x in x0..x1 {
                let dx = x as f32 + 0.5 - px;
                let dy = y as f32 + 0.5 - py;
                let alpha = (radius_px + 0.5 - (dx * dx + dy * dy).sqrt()).clamp(0.0, 1.0);
                if alpha <= 0.0 {
                    continue;
                }
                let i = (y * frame.width + x) * 3;
                for (dst, &c) in frame.rgb[i..i + 3].iter_mut().zip(&colour) {
                    *dst = (*dst as f32 + (c as f32 - *dst as f32) * alpha).round() as u8;
                }
            }
        }
    }
}

/// Projects world points with `camera` into `frame` and draws them as discs: keypoint and
/// picker overlays. Points behind the camera are skipped.
pub fn draw_world_points(
    frame: &mut Frame,
    camera: &Camera,
    points: &[Vec3A],
    colour: [u8; 3],
    radius_px: f32,
) {
    for &p in points {
        if let Some((x, y, _)) = camera.project(p, frame.width, frame.height) {
            draw_points(frame, &[(x, y)], colour, radius_px);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn disc_is_drawn_where_asked_and_clipped() {
        let mut f = Frame::filled(20, 10, [0, 0, 0]);
        draw_points(
            &mut f,
            &[(5.5, 5.5), (-30.0, 2.0), (f32::NAN, 1.0), (19.9, 0.1)],
            [255, 0, 0],
            2.0,
        );
        assert_eq!(f.pixel(5, 5), Some([255, 0, 0]));
        assert_eq!(f.pixel(15, 5), Some([0, 0, 0]));
        assert_eq!(f.pixel(19, 0).map(|p| p[0] > 100), Some(true));
        let lit = f.rgb.chunks(3).filter(|p| p[0] > 0).count();
        assert!(
            lit > 10 && lit < 40,
            "disc of radius 2 plus a clipped one: {lit}"
        );
    }

    #[test]
    fn montage_places_frames_in_grid() {
        let a = Frame::filled(4, 3, [10, 0, 0]);
        let b = Frame::filled(2, 2, [0, 20, 0]);
        let m = montage(&[a.clone(), b, a], 2, 1, [255, 255, 255]).unwrap();
        assert_eq!((m.width, m.height), (2 * 4 + 3, 2 * 3 + 3));
        assert_eq!(m.pixel(1, 1), Some([10, 0, 0]));
        assert_eq!(m.pixel(6, 1), Some([0, 20, 0]));
        assert_eq!(m.pixel(1, 5), Some([10, 0, 0]));
        assert_eq!(m.pixel(0, 0), Some([255, 255, 255]));
        assert!(montage(&[], 2, 1, [0; 3]).is_err());
    }

    #[test]
    fn frame_new_checks_length() {
        assert!(Frame::new(2, 2, vec![0; 12]).is_ok());
        assert!(Frame::new(2, 2, vec![0; 11]).is_err());
        assert!(Frame::new(0, 2, vec![]).is_err());
        let up = Frame::filled(2, 1, [1, 2, 3]).upscale_nearest(3);
        assert_eq!(
            (up.width, up.height, up.pixel(5, 2)),
            (6, 3, Some([1, 2, 3]))
        );
    }
}
