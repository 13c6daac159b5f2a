//! Errors: everything a caller can get wrong is reported, nothing panics.

use std::path::PathBuf;

/// What went wrong when building, driving, saving or loading a [`crate::Cmaes`].
#[derive(Debug, thiserror::Error)]
pub enum CmaesError {
    /// The start point has no coordinates.
    #[error("the start point x0 is empty: CMA-ES needs at least one parameter")]
    EmptyStart,
    /// A start coordinate is NaN or infinite.
    #[error("x0[{index}] = {value} is not finite")]
    NonFiniteStart {
        /// Offending coordinate.
        index: usize,
        /// Its value.
        value: f64,
    },
    /// A configuration value is out of range.
    #[error("invalid config: {0}")]
    InvalidConfig(String),
    /// `tell` got a different number of candidates than the population size.
    #[error("tell got {got} candidates but the population size is {expected}")]
    CandidateCount {
        /// λ.
        expected: usize,
        /// What was passed.
        got: usize,
    },
    /// `tell` got a different number of fitness values than candidates.
    #[error("tell got {fitness} fitness values for {candidates} candidates")]
    FitnessCount {
        /// Number of candidates.
        candidates: usize,
        /// Number of fitness values.
        fitness: usize,
    },
    /// A told candidate has the wrong dimension.
    #[error("candidate {index} has {got} coordinates, expected {expected}")]
    CandidateDimension {
        /// Offending candidate.
        index: usize,
        /// n.
        expected: usize,
        /// Its length.
        got: usize,
    },
    /// A told candidate has a NaN or infinite coordinate.
    #[error("candidate {index} has a non-finite coordinate")]
    NonFiniteCandidate {
        /// Offending candidate.
        index: usize,
    },
    /// A driver loop ended without a single finite fitness value.
    #[error("no candidate had a finite fitness value")]
    NoFiniteFitness,
    /// A saved state is inconsistent (wrong lengths, non-finite values, mode mismatch).
    #[error("invalid saved state: {0}")]
    InvalidState(String),
    /// A saved state could not be parsed or written as JSON.
    #[error("state JSON: {0}")]
    Json(#[from] serde_json::Error),
    /// Reading or writing a state file failed.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
}
