//! Pictures and videos on disk: PNG frames and animated GIFs, both written whole through
//! [`atomicio::AtomicFile`] (a hidden temporary file beside the destination, synced and renamed
//! into place), so a crash never leaves a half-written file under the real name.

use std::io::BufWriter;
use std::path::{Path, PathBuf};

use atomicio::AtomicFile;
use image::ImageEncoder;

use crate::RenderError;
use crate::frame::Frame;

/// NeuQuant speed used to build each GIF frame's palette (1 = best, 30 = fastest). 10 keeps
/// a 256 × 256 frame at a few milliseconds, so an 800-frame episode encodes in seconds,
/// while the cloth's few flat colours quantise without visible banding.
pub const GIF_QUANTISE_SPEED: i32 = 10;

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> RenderError + '_ {
    move |source| RenderError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// Writes `frame` as an 8-bit RGB PNG at `path`, whole ([`AtomicFile`]).
pub fn write_png(path: impl AsRef<Path>, frame: &Frame) -> Result<(), RenderError> {
    let path = path.as_ref();
    let (w, h) = dims_u32(path, frame)?;
    let file = AtomicFile::create(path).map_err(io_err(path))?;
    let mut out = BufWriter::new(file);
    image::codecs::png::PngEncoder::new(&mut out)
        .write_image(&frame.rgb, w, h, image::ExtendedColorType::Rgb8)
        .map_err(|source| RenderError::Png {
            path: path.to_path_buf(),
            source,
        })?;
    let file = out.into_inner().map_err(|e| io_err(path)(e.into_error()))?;
    file.commit().map_err(io_err(path))
}

fn dims_u32(path: &Path, frame: &Frame) -> Result<(u32, u32), RenderError> {
    if frame.rgb.len() != frame.width * frame.height * 3 || frame.width == 0 || frame.height == 0 {
        return Err(RenderError::InvalidInput(format!(
            "frame for {} is {}×{} but holds {} bytes",
            path.display(),
            frame.width,
            frame.height,
            frame.rgb.len()
        )));
    }
    let w = u32::try_from(frame.width).map_err(|_| too_big(path))?;
    let h = u32::try_from(frame.height).map_err(|_| too_big(path))?;
    Ok((w, h))
}

fn too_big(path: &Path) -> RenderError {
    RenderError::InvalidInput(format!("image for {} is too large", path.display()))
}

/// An animated GIF being written frame by frame. Frames go to an [`AtomicFile`]; [`finish`]
/// commits it to `path`. Dropping the writer without finishing removes the temporary file.
///
/// [`finish`]: GifWriter::finish
pub struct GifWriter {
    path: PathBuf,
    encoder: Option<gif::Encoder<BufWriter<AtomicFile>>>,
    width: u16,
    height: u16,
    delay_cs: u16,
}

impl GifWriter {
    /// Starts a looping GIF of `width` × `height` pixels showing each frame for `delay_cs`
    /// hundredths of a second.
    pub fn create(
        path: impl AsRef<Path>,
        width: usize,
        height: usize,
        delay_cs: u16,
    ) -> Result<Self, RenderError> {
        let path = path.as_ref().to_path_buf();
        let (Ok(w), Ok(h)) = (u16::try_from(width), u16::try_from(height)) else {
            return Err(too_big(&path));
        };
        if w == 0 || h == 0 {
            return Err(RenderError::InvalidInput(format!(
                "GIF {} must have a positive size, got {width}×{height}",
                path.display()
            )));
        }
        let file = AtomicFile::create(&path).map_err(io_err(&path))?;
        let gif_err = |source| RenderError::Gif {
            path: path.clone(),
            source,
        };
        let mut encoder = gif::Encoder::new(BufWriter::new(file), w, h, &[]).map_err(gif_err)?;
        encoder.set_repeat(gif::Repeat::Infinite).map_err(gif_err)?;
        Ok(Self {
            path,
            encoder: Some(encoder),
            width: w,
            height: h,
            delay_cs,
        })
    }

    /// Quantises `frame` to a 256-colour palette and appends it.
    pub fn push(&mut self, frame: &Frame) -> Result<(), RenderError> {
        if frame.width != self.width as usize
            || frame.height != self.height as usize
            || frame.rgb.len() != frame.width * frame.height * 3
        {
            return Err(RenderError::FrameSize {
                path: self.path.clone(),
                want_w: self.width as usize,
                want_h: self.height as usize,
                got_w: frame.width,
                got_h: frame.height,
            });
        }
        let mut gif_frame =
            gif::Frame::from_rgb_speed(self.width, self.height, &frame.rgb, GIF_QUANTISE_SPEED);
        gif_frame.delay = self.delay_cs;
        let path = &self.path;
        let encoder = self.encoder.as_mut().ok_or_else(|| RenderError::Gif {
            path: path.clone(),
            source: gif::EncodingError::from(std::io::Error::other("writer already finished")),
        })?;
        encoder
            .write_frame(&gif_frame)
            .map_err(|source| RenderError::Gif {
                path: path.clone(),
                source,
            })
    }

    /// Writes the trailer, flushes and commits the file into place. Returns the final path.
    pub fn finish(mut self) -> Result<PathBuf, RenderError> {
        let path = self.path.clone();
        let Some(encoder) = self.encoder.take() else {
            return Ok(path);
        };
        let out = encoder.into_inner().map_err(|source| RenderError::Gif {
            path: path.clone(),
            source,
        })?;
        let file = out
            .into_inner()
            .map_err(|e| io_err(&path)(e.into_error()))?;
        file.commit().map_err(io_err(&path))?;
        Ok(path)
    }
}

#[cfg(test)]
mod tests {
    use std::fs::File;

    use super::*;

    /// Number of entries in `dir`, temporary files included.
    fn entries(dir: &Path) -> usize {
        std::fs::read_dir(dir).unwrap().count()
    }

    fn temp_dir(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("render-test-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    fn gradient(w: usize, h: usize, shift: usize) -> Frame {
        let mut rgb = Vec::with_capacity(w * h * 3);
        for y in 0..h {
            for x in 0..w {
                rgb.extend_from_slice(&[(x * 7 + shift) as u8, (y * 5) as u8, ((x + y) * 3) as u8]);
            }
        }
        Frame::new(w, h, rgb).unwrap()
    }

    /// A rendered cloth frame: the kind of picture the GIFs hold.
    fn cloth_frame(w: usize, h: usize, fold: f32) -> Frame {
        let cloth = crate::SyntheticCloth {
            fold,
            ..crate::SyntheticCloth::flat(49, 30)
        };
        let p = cloth.positions();
        let pickers = [glam::Vec3A::new(-0.3, 0.1, -0.1)];
        let scene = cloth.scene(&p, &pickers);
        let mut r = crate::Renderer::new(&crate::RenderParams::default()).unwrap();
        r.render_frame_size(&scene, w, h).unwrap()
    }

    #[test]
    fn png_round_trips_bytes() {
        let dir = temp_dir("png");
        let path = dir.join("frame.png");
        let frame = gradient(23, 17, 0);
        write_png(&path, &frame).unwrap();
        assert_eq!(entries(&dir), 1, "temporary file renamed away");
        let back = image::open(&path).unwrap().to_rgb8();
        assert_eq!((back.width(), back.height()), (23, 17));
        assert_eq!(back.into_raw(), frame.rgb);
        std::fs::remove_dir_all(dir).unwrap();
    }

    #[test]
    fn missing_directory_is_an_error_naming_the_path() {
        let dir = temp_dir("missing");
        let path = dir.join("no/such/dir/frame.png");
        let err = write_png(&path, &gradient(4, 4, 0)).unwrap_err();
        assert!(err.to_string().contains("no/such/dir/frame.png"), "{err}");
        let gif_path = dir.join("nope/video.gif");
        let err = GifWriter::create(&gif_path, 4, 4, 5)
            .err()
            .expect("must fail");
        assert!(err.to_string().contains("nope/video.gif"), "{err}");
        std::fs::remove_dir_all(dir).unwrap();
    }

    #[test]
    fn gif_writes_decodable_animation() {
        let dir = temp_dir("gif");
        let path = dir.join("video.gif");
        let mut gif = GifWriter::create(&path, 32, 24, 4).unwrap();
        for k in 0..3 {
            gif.push(&cloth_frame(32, 24, k as f32 * 0.4)).unwrap();
        }
        assert!(!path.exists(), "not in place before finish");
        let err = gif.push(&gradient(8, 8, 0)).unwrap_err();
        assert!(matches!(err, RenderError::FrameSize { .. }), "{err}");
        assert_eq!(gif.finish().unwrap(), path);
        assert_eq!(entries(&dir), 1, "temporary file renamed away");

        let mut options = gif::DecodeOptions::new();
        options.set_color_output(gif::ColorOutput::RGBA);
        let mut decoder = options.read_info(File::open(&path).unwrap()).unwrap();
        let mut frames = 0usize;
        while let Some(f) = decoder.read_next_frame().unwrap() {
            assert_eq!((f.width, f.height, f.delay), (32, 24, 4));
            // Quantised colours stay close to the originals.
            let original = cloth_frame(32, 24, frames as f32 * 0.4);
            let err: f64 = f
                .buffer
                .chunks(4)
                .zip(original.rgb.chunks(3))
                .map(|(a, b)| {
                    (0..3)
                        .map(|c| (a[c] as f64 - b[c] as f64).abs())
                        .sum::<f64>()
                })
                .sum::<f64>()
                / (32.0 * 24.0 * 3.0);
            assert!(err < 2.0, "mean quantisation error {err}");
            frames += 1;
        }
        assert_eq!(frames, 3);
        std::fs::remove_dir_all(dir).unwrap();
    }

    #[test]
    fn unfinished_gif_leaves_no_file() {
        let dir = temp_dir("dropgif");
        let path = dir.join("video.gif");
        let mut gif = GifWriter::create(&path, 8, 8, 4).unwrap();
        gif.push(&gradient(8, 8, 0)).unwrap();
        assert_eq!(entries(&dir), 1, "the temporary file exists while writing");
        drop(gif);
        assert_eq!(entries(&dir), 0, "the temporary file is removed");
        std::fs::remove_dir_all(dir).unwrap();
    }
}
