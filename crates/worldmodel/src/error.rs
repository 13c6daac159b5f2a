//! The crate's error type.

use std::path::PathBuf;

/// Everything that can go wrong in `worldmodel`. Nothing in this crate panics on user input.
#[derive(Debug, thiserror::Error)]
pub enum WmError {
    /// A configuration value is out of its valid range.
    #[error("invalid config: {0}")]
    Config(String),
    /// Input data has the wrong shape or content.
    #[error("invalid data: {0}")]
    Data(String),
    /// A device string could not be parsed or names a backend that is not compiled in.
    #[error("device '{name}': {reason}")]
    Device {
        /// The device string given.
        name: String,
        /// Why it was rejected.
        reason: String,
    },
    /// A parameter vector has the wrong length.
    #[error("parameter vector has {got} values, the model has {expected}")]
    ParamCount {
        /// Number of parameters the model has.
        expected: usize,
        /// Number of values given.
        got: usize,
    },
    /// A file or directory could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// File involved.
        path: PathBuf,
        /// Underlying error.
        source: std::io::Error,
    },
    /// A checkpoint is missing, corrupt or of another architecture.
    #[error("checkpoint {path}: {reason}")]
    Checkpoint {
        /// File involved.
        path: PathBuf,
        /// What is wrong with it.
        reason: String,
    },
    /// Training diverged (a loss became NaN or infinite).
    #[error("training diverged: {0}")]
    Diverged(String),
}

impl WmError {
    /// Wraps an I/O error with the path it happened on.
    pub(crate) fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        WmError::Io {
            path: path.into(),
            source,
        }
    }

    /// A checkpoint error on `path`.
    pub(crate) fn checkpoint(path: impl Into<PathBuf>, reason: impl Into<String>) -> Self {
        WmError::Checkpoint {
            path: path.into(),
            reason: reason.into(),
        }
    }
}
