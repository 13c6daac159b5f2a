//! Errors reading a run directory or writing its report.

use std::path::PathBuf;

/// Everything that can go wrong loading a run or writing its report. Each variant names the
/// file (and for metrics, the 1-based line) so the user can find and fix it.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    /// A file or directory could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file or directory.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// A JSON file (`run.json`, `oracle.json`) is malformed or lacks a field.
    #[error("{path}: invalid JSON: {message}")]
    Json {
        /// The file.
        path: PathBuf,
        /// The parser's message (it names the field and position).
        message: String,
    },
    /// A line of a `metrics.jsonl` is malformed or lacks a field.
    #[error("{path}:{line}: invalid metrics record: {message}")]
    MetricsLine {
        /// The metrics file.
        path: PathBuf,
        /// 1-based line number.
        line: usize,
        /// What is wrong with it.
        message: String,
    },
    /// The report settings are out of range.
    #[error("invalid report settings: {0}")]
    Config(String),
    /// A figure could not be drawn or encoded.
    #[error("cannot draw figure {name}: {message}")]
    Figure {
        /// The figure's file stem.
        name: String,
        /// The plotting or encoding library's message.
        message: String,
    },
}

impl ReportError {
    /// An [`ReportError::Io`] for `path`.
    pub(crate) fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        ReportError::Io {
            path: path.into(),
            source,
        }
    }
}
