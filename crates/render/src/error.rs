//! Errors of the renderer and its file writers.

use std::path::PathBuf;

/// Everything that can go wrong when configuring the renderer or writing pictures.
#[derive(Debug, thiserror::Error)]
pub enum RenderError {
    /// A configuration value is out of range.
    #[error("invalid render parameters: {0}")]
    InvalidParams(String),
    /// A scene does not match its declared grid, or an image size is unusable.
    #[error("invalid input: {0}")]
    InvalidInput(String),
    /// Creating, writing or renaming a file failed.
    #[error("cannot write {path}: {source}")]
    Io {
        /// The file concerned.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
    /// PNG encoding failed.
    #[error("cannot encode PNG {path}: {source}")]
    Png {
        /// The file concerned.
        path: PathBuf,
        /// The underlying error.
        source: image::ImageError,
    },
    /// GIF encoding failed.
    #[error("cannot encode GIF {path}: {source}")]
    Gif {
        /// The file concerned.
        path: PathBuf,
        /// The underlying error.
        source: gif::EncodingError,
    },
    /// A frame pushed to a GIF has another size than the GIF.
    #[error("frame of {got_w}×{got_h} pushed to GIF {path} of {want_w}×{want_h}")]
    FrameSize {
        /// The file concerned.
        path: PathBuf,
        /// Width of the GIF.
        want_w: usize,
        /// Height of the GIF.
        want_h: usize,
        /// Width of the frame.
        got_w: usize,
        /// Height of the frame.
        got_h: usize,
    },
}
