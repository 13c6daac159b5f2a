//! The one error type of this crate. Every variant names the file or directory it is about,
//! so a message alone tells the user which file to look at and what is wrong with it.

use std::path::PathBuf;

/// What went wrong while reading or writing a rollout file or a dataset directory.
#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    /// An operating-system error while touching `path` (open, read, write, rename, list).
    #[error("{}: {action}: {source}", path.display())]
    Io {
        /// The file or directory.
        path: PathBuf,
        /// What we were doing, e.g. "cannot open".
        action: &'static str,
        /// The underlying error.
        source: std::io::Error,
    },
    /// The file is not a readable zip archive (garbage, or truncated so that the zip
    /// directory at its end is missing), or an entry failed to decompress.
    #[error("{}: not a valid .npz (zip) archive, or the file is truncated/corrupt: {source}", path.display())]
    Zip {
        /// The `.npz` file.
        path: PathBuf,
        /// The zip reader's or writer's error.
        source: zip::result::ZipError,
    },
    /// A required array is not in the archive.
    #[error("{}: missing array `{key}` (arrays present: {present})", path.display())]
    MissingKey {
        /// The `.npz` file.
        path: PathBuf,
        /// The array name (without `.npy`).
        key: String,
        /// Comma-separated names of the arrays that are there.
        present: String,
    },
    /// An array has an element type this reader does not accept.
    #[error("{}: array `{key}` has dtype `{found}`, expected {expected}", path.display())]
    Dtype {
        /// The `.npz` file.
        path: PathBuf,
        /// The array name.
        key: String,
        /// The dtype string found in the `.npy` header, e.g. `>f8`.
        found: String,
        /// What would have been accepted, e.g. "`<f4` (or `<f8`, converted)".
        expected: &'static str,
    },
    /// An array's shape does not fit the rollout layout (or the other arrays).
    #[error("{}: array `{key}` has shape {shape:?}, expected {expected}", path.display())]
    Shape {
        /// The `.npz` file.
        path: PathBuf,
        /// The array name.
        key: String,
        /// The shape found in the `.npy` header.
        shape: Vec<usize>,
        /// A description of the expected shape, e.g. "(T=100, A)".
        expected: String,
    },
    /// The array is stored in Fortran (column-major) order, which this reader does not handle.
    #[error(
        "{}: array `{key}` is stored in Fortran order, which is not supported \
         (save it with np.ascontiguousarray first)",
        path.display()
    )]
    FortranOrder {
        /// The `.npz` file.
        path: PathBuf,
        /// The array name.
        key: String,
    },
    /// A `.npy` entry is malformed: bad magic, unparsable header, wrong data length, or an
    /// invalid value (a bool byte other than 0 or 1).
    #[error("{}: array `{key}` is not a valid .npy: {reason}", path.display())]
    BadNpy {
        /// The `.npz` file.
        path: PathBuf,
        /// The array name.
        key: String,
        /// What is wrong.
        reason: String,
    },
    /// The in-memory rollout is inconsistent (lengths do not match `T`, `H`, `W`, `A`, `K`), so
    /// it was not written. `path` is where it would have gone.
    #[error("{}: rollout not written, it is inconsistent: {reason}", path.display())]
    InvalidRollout {
        /// The destination file.
        path: PathBuf,
        /// Which lengths disagree.
        reason: String,
    },
    /// `WriteMode::New` was asked for a directory that already holds a dataset.
    #[error(
        "{}: already holds a dataset ({what}); pass --append to add rollouts to it \
         or --overwrite to replace it",
        dir.display()
    )]
    DatasetExists {
        /// The dataset directory.
        dir: PathBuf,
        /// What was found, e.g. "manifest.json and 12 .npz files".
        what: String,
    },
    /// A rollout file of that index exists already (from an earlier run being appended to, or
    /// written twice in this run).
    #[error("{}: rollout {index} exists already; refusing to overwrite it", path.display())]
    RolloutExists {
        /// The rollout file.
        path: PathBuf,
        /// Its index.
        index: usize,
    },
    /// The dataset directory does not exist or is not a directory.
    #[error("{}: dataset directory not found (or not a directory)", dir.display())]
    NoDirectory {
        /// The path given.
        dir: PathBuf,
    },
    /// The dataset directory holds no `.npz` rollout files.
    #[error("{}: holds no .npz rollout files", dir.display())]
    EmptyDataset {
        /// The dataset directory.
        dir: PathBuf,
    },
    /// `Dataset::load` was given an index past the end.
    #[error("{}: rollout index {index} out of range (the dataset has {len})", dir.display())]
    IndexOutOfRange {
        /// The dataset directory.
        dir: PathBuf,
        /// The index asked for.
        index: usize,
        /// The number of rollouts.
        len: usize,
    },
    /// `manifest.json` could not be parsed or serialised.
    #[error("{}: invalid manifest: {source}", path.display())]
    Manifest {
        /// The manifest file.
        path: PathBuf,
        /// The JSON error.
        source: serde_json::Error,
    },
}

/// Result with [`DatasetError`].
pub type Result<T, E = DatasetError> = std::result::Result<T, E>;
