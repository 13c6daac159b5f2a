//! Errors reading a run directory or writing its report.

/// Everything that can go wrong loading a run or writing its report. Each variant names the
/// file (and for metrics, the 1-based line) so the user can find and fix it.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    /// The run directory could not be read, or the report not written into it.
    #[error(transparent)]
    Run(#[from] runformat::rundir::RunDirError),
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
