//! A dataset directory: `rollout_000000.npz`, `rollout_000001.npz`, ... and `manifest.json`.
//!
//! [`DatasetWriter`] fills one (refusing to mix with an existing dataset unless told to append
//! or overwrite); [`Dataset`] opens one, also a plain directory of numpy-written `.npz` files
//! without a manifest.

use std::collections::BTreeSet;
use std::fs;
use std::path::{Path, PathBuf};
use std::sync::Mutex;

use serde::{Deserialize, Serialize};

use crate::Rollout;
use crate::error::{DatasetError, Result};

/// The manifest's file name inside a dataset directory.
pub const MANIFEST_FILE: &str = "manifest.json";

/// The file name of rollout `index`: `rollout_000042.npz` (six digits, more past 999 999).
pub fn rollout_file_name(index: usize) -> String {
    format!("rollout_{index:06}.npz")
}

/// The index in a `rollout_NNNNNN.npz` name, if it is one.
fn parse_rollout_index(name: &str) -> Option<usize> {
    let digits = name.strip_prefix("rollout_")?.strip_suffix(".npz")?;
    if digits.is_empty() || !digits.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    digits.parse().ok()
}

/// What a dataset directory holds, written by [`DatasetWriter::finish`] as `manifest.json`.
///
/// Not `deny_unknown_fields`: a manifest is data that a newer clothwm may extend, and reading
/// it must not fail on a field this version does not know.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct Manifest {
    /// Version of clothwm that wrote the dataset (this crate's version by default).
    pub clothwm_version: String,
    /// The seed the rollouts were produced from. Default 0.
    pub seed: u64,
    /// Number of rollout files; [`DatasetWriter::finish`] fills it in.
    pub num_rollouts: usize,
    /// Rollout file names, relative to the directory, in index order; filled by `finish`.
    pub files: Vec<String>,
    /// The configuration that produced the rollouts (e.g. the env config serialised).
    pub config: serde_json::Value,
    /// Anything else the producer wants to record (policy name, timings, ...).
    pub extra: serde_json::Value,
}

impl Default for Manifest {
    fn default() -> Self {
        Self {
            clothwm_version: env!("CARGO_PKG_VERSION").to_string(),
            seed: 0,
            num_rollouts: 0,
            files: Vec::new(),
            config: serde_json::Value::Null,
            extra: serde_json::Value::Null,
        }
    }
}

impl Manifest {
    /// A manifest for rollouts produced from `seed` with `config`; the rest default.
    pub fn new(seed: u64, config: serde_json::Value) -> Self {
        Self {
            seed,
            config,
            ..Self::default()
        }
    }

    /// Reads `dir/manifest.json`; `Ok(None)` when there is none.
    pub fn read(dir: impl AsRef<Path>) -> Result<Option<Manifest>> {
        let path = dir.as_ref().join(MANIFEST_FILE);
        let text = match fs::read_to_string(&path) {
            Ok(text) => text,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
            Err(source) => {
                return Err(DatasetError::Io {
                    path,
                    action: "cannot read",
                    source,
                });
            }
        };
        serde_json::from_str(&text)
            .map(Some)
            .map_err(|source| DatasetError::Manifest { path, source })
    }

    /// Writes `dir/manifest.json` whole ([`atomicio::write`]).
    pub fn write(&self, dir: impl AsRef<Path>) -> Result<()> {
        let path = dir.as_ref().join(MANIFEST_FILE);
        let mut json =
            serde_json::to_vec_pretty(self).map_err(|source| DatasetError::Manifest {
                path: path.clone(),
                source,
            })?;
        json.push(b'\n');
        atomicio::write(&path, &json).map_err(|source| DatasetError::Io {
            path: path.clone(),
            action: "cannot write",
            source,
        })
    }
}

/// What [`DatasetWriter::create`] does with a directory that already holds a dataset.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum WriteMode {
    /// Refuse (the default): the user must say `--append` or `--overwrite`.
    #[default]
    New,
    /// Keep the existing rollouts and number the new ones after them.
    Append,
    /// Delete the existing `.npz` files and manifest first.
    Overwrite,
}

/// Writes rollouts into a dataset directory, then its manifest.
///
/// [`DatasetWriter::write`] takes `&self` and may be called from several threads at once,
/// each producer writing its own indices.
#[derive(Debug)]
pub struct DatasetWriter {
    dir: PathBuf,
    /// File index of the writer's index 0 (after the last existing rollout when appending).
    first_index: usize,
    /// The manifest that was there before (appending only).
    previous_manifest: Option<Manifest>,
    /// File indices written by this writer, to refuse writing one twice.
    written: Mutex<BTreeSet<usize>>,
}

impl DatasetWriter {
    /// Prepares `dir` (created if missing) for writing rollouts.
    ///
    /// A directory "holds a dataset" when it has a `manifest.json` or any `.npz` file.
    /// [`WriteMode::New`] refuses such a directory with [`DatasetError::DatasetExists`];
    /// [`WriteMode::Append`] keeps it and numbers new rollouts after the highest existing
    /// `rollout_N.npz`; [`WriteMode::Overwrite`] deletes its `.npz` files and manifest
    /// (other files are left alone).
    pub fn create(dir: impl AsRef<Path>, mode: WriteMode) -> Result<DatasetWriter> {
        let dir = dir.as_ref().to_path_buf();
        fs::create_dir_all(&dir).map_err(|source| DatasetError::Io {
            path: dir.clone(),
            action: "cannot create directory",
            source,
        })?;
        let existing = npz_files(&dir)?;
        let manifest_path = dir.join(MANIFEST_FILE);
        let has_manifest = manifest_path.exists();
        let mut first_index = 0;
        let mut previous_manifest = None;
        if has_manifest || !existing.is_empty() {
            match mode {
                WriteMode::New => {
                    let mut what = Vec::new();
                    if has_manifest {
                        what.push(MANIFEST_FILE.to_string());
                    }
                    if !existing.is_empty() {
                        what.push(format!("{} .npz files", existing.len()));
                    }
                    return Err(DatasetError::DatasetExists {
                        dir,
                        what: what.join(" and "),
                    });
                }
                WriteMode::Append => {
                    previous_manifest = Manifest::read(&dir)?;
                    first_index = existing
                        .iter()
                        .filter_map(|p| parse_rollout_index(&file_name(p)))
                        .max()
                        .map_or(0, |max| max + 1);
                }
                WriteMode::Overwrite => {
                    let doomed = existing
                        .iter()
                        .chain(has_manifest.then_some(&manifest_path));
                    for path in doomed {
                        fs::remove_file(path).map_err(|source| DatasetError::Io {
                            path: path.clone(),
                            action: "cannot remove",
                            source,
                        })?;
                    }
                }
            }
        }
        Ok(DatasetWriter {
            dir,
            first_index,
            previous_manifest,
            written: Mutex::new(BTreeSet::new()),
        })
    }

    /// The dataset directory.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The file index that [`DatasetWriter::write`]'s index 0 maps to: 0, or one past the
    /// highest existing rollout when appending.
    pub fn first_index(&self) -> usize {
        self.first_index
    }

    /// The manifest the directory had before, when appending to a dataset that had one.
    pub fn previous_manifest(&self) -> Option<&Manifest> {
        self.previous_manifest.as_ref()
    }

    /// Writes `rollout` as `rollout_{first_index + index:06}.npz` and returns its path.
    ///
    /// `index` counts this writer's rollouts from 0 whatever the mode, so producers need not
    /// know whether they append. Writing an index twice, or over a file that exists, is
    /// [`DatasetError::RolloutExists`].
    pub fn write(&self, index: usize, rollout: &Rollout) -> Result<PathBuf> {
        let file_index = self.first_index.saturating_add(index);
        let path = self.dir.join(rollout_file_name(file_index));
        let newly_claimed = self
            .written
            .lock()
            .map(|mut set| set.insert(file_index))
            .unwrap_or(false);
        if !newly_claimed || path.exists() {
            return Err(DatasetError::RolloutExists {
                path,
                index: file_index,
            });
        }
        rollout.write_npz(&path)?;
        Ok(path)
    }

    /// Writes `manifest.json` with `files` and `num_rollouts` set to the `.npz` files now in
    /// the directory (in [`Dataset`] order), and returns the manifest written.
    pub fn finish(self, mut manifest: Manifest) -> Result<Manifest> {
        let files = npz_files(&self.dir)?;
        manifest.files = files.iter().map(|p| file_name(p)).collect();
        manifest.num_rollouts = files.len();
        manifest.write(&self.dir)?;
        Ok(manifest)
    }
}

/// An opened dataset directory: its rollout files in order, and its manifest if it has one.
#[derive(Clone, Debug)]
pub struct Dataset {
    dir: PathBuf,
    files: Vec<PathBuf>,
    manifest: Option<Manifest>,
}

impl Dataset {
    /// Opens `dir`: lists its `.npz` files (`rollout_N.npz` by index, then any others by name)
    /// and reads `manifest.json` if present. The listing, not the manifest, decides which
    /// rollouts there are, so a directory of numpy-written files without a manifest opens too.
    /// A missing directory is [`DatasetError::NoDirectory`], one without `.npz` files
    /// [`DatasetError::EmptyDataset`].
    pub fn open(dir: impl AsRef<Path>) -> Result<Dataset> {
        let dir = dir.as_ref().to_path_buf();
        if !dir.is_dir() {
            return Err(DatasetError::NoDirectory { dir });
        }
        let files = npz_files(&dir)?;
        if files.is_empty() {
            return Err(DatasetError::EmptyDataset { dir });
        }
        let manifest = Manifest::read(&dir)?;
        Ok(Dataset {
            dir,
            files,
            manifest,
        })
    }

    /// The dataset directory.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The manifest, if the directory has one.
    pub fn manifest(&self) -> Option<&Manifest> {
        self.manifest.as_ref()
    }

    /// Number of rollout files.
    pub fn len(&self) -> usize {
        self.files.len()
    }

    /// Always false for an opened dataset (opening an empty directory fails).
    pub fn is_empty(&self) -> bool {
        self.files.is_empty()
    }

    /// The rollout files, in order.
    pub fn paths(&self) -> &[PathBuf] {
        &self.files
    }

    /// Reads rollout `i` (0-based position in [`Dataset::paths`]).
    pub fn load(&self, i: usize) -> Result<Rollout> {
        let path = self
            .files
            .get(i)
            .ok_or_else(|| DatasetError::IndexOutOfRange {
                dir: self.dir.clone(),
                index: i,
                len: self.files.len(),
            })?;
        Rollout::read_npz(path)
    }

    /// Reads the rollouts one by one, in order.
    pub fn iter(&self) -> impl ExactSizeIterator<Item = Result<Rollout>> + '_ {
        self.files.iter().map(Rollout::read_npz)
    }
}

/// The `.npz` files directly in `dir`: `rollout_N.npz` by N first, then others by name.
fn npz_files(dir: &Path) -> Result<Vec<PathBuf>> {
    let io = |source| DatasetError::Io {
        path: dir.to_path_buf(),
        action: "cannot list directory",
        source,
    };
    let mut files = Vec::new();
    for entry in fs::read_dir(dir).map_err(io)? {
        let entry = entry.map_err(io)?;
        let path = entry.path();
        let is_npz = path.extension().is_some_and(|e| e == "npz");
        if is_npz && path.is_file() {
            files.push(path);
        }
    }
    files.sort_by_cached_key(|p| {
        let name = file_name(p);
        (parse_rollout_index(&name).map_or((1, 0), |i| (0, i)), name)
    });
    Ok(files)
}

fn file_name(path: &Path) -> String {
    path.file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testutil::{assert_bit_identical, random_rollout};

    fn small(seed: u64) -> Rollout {
        random_rollout(seed, 4, [2, 2], 8, 6)
    }

    fn write_dataset(dir: &Path, mode: WriteMode, seeds: &[u64]) -> Result<Manifest> {
        let writer = DatasetWriter::create(dir, mode)?;
        for (i, &seed) in seeds.iter().enumerate() {
            writer.write(i, &small(seed))?;
        }
        writer.finish(Manifest::new(7, serde_json::json!({"seeds": seeds})))
    }

    fn names(dataset: &Dataset) -> Vec<String> {
        dataset.paths().iter().map(|p| file_name(p)).collect()
    }

    #[test]
    fn written_dataset_opens_with_manifest_and_rollouts_in_order() {
        let tmp = tempfile::tempdir().expect("tempdir");
        let dir = tmp.path().join("data");
        let manifest = write_dataset(&dir, WriteMode::New, &[1, 2, 3]).expect("write");
        assert_eq!(manifest.num_rollouts, 3);
        assert_eq!(
            manifest.files,
            [
                "rollout_000000.npz",
                "rollout_000001.npz",
                "rollout_000002.npz"
            ]
        );
        let dataset = Dataset::open(&dir).expect("open");
        assert_eq!(dataset.manifest(), Some(&manifest));
        assert_eq!(dataset.len(), 3);
        for (i, (loaded, seed)) in dataset.iter().zip([1, 2, 3]).enumerate() {
            let loaded = loaded.expect("readable");
            assert_bit_identical(&loaded, &small(seed));
            assert_bit_identical(&dataset.load(i).expect("load"), &small(seed));
        }
        assert!(matches!(
            dataset.load(3),
            Err(DatasetError::IndexOutOfRange {
                index: 3,
                len: 3,
                ..
            })
        ));
    }

    #[test]
    fn new_mode_refuses_an_existing_dataset() {
        let tmp = tempfile::tempdir().expect("tempdir");
        let with_manifest = tmp.path().join("a");
        write_dataset(&with_manifest, WriteMode::New, &[1]).expect("first write");
        let only_npz = tmp.path().join("b");
        fs::create_dir(&only_npz).expect("mkdir");
        small(1).write_npz(only_npz.join("x.npz")).expect("write");
        for dir in [&with_manifest, &only_npz] {
            match DatasetWriter::create(dir, WriteMode::New) {
                Err(err @ DatasetError::DatasetExists { .. }) => {
                    let text = err.to_string();
                    assert!(
                        text.contains("--append") && text.contains("--overwrite"),
                        "{text}"
                    );
                    assert!(text.contains(&dir.display().to_string()), "{text}");
                }
                other => panic!("expected DatasetExists, got {other:?}"),
            }
        }
        // A directory with unrelated files only is not a dataset.
        let other = tmp.path().join("c");
        fs::create_dir(&other).expect("mkdir");
        fs::write(other.join("notes.txt"), "hi").expect("write");
        DatasetWriter::create(&other, WriteMode::New).expect("no dataset there");
    }

    #[test]
    fn append_continues_numbering_and_keeps_old_rollouts() {
        let tmp = tempfile::tempdir().expect("tempdir");
        let dir = tmp.path();
        write_dataset(dir, WriteMode::New, &[1, 2]).expect("first run");
        let writer = DatasetWriter::create(dir, WriteMode::Append).expect("append");
        assert_eq!(writer.first_index(), 2);
        assert_eq!(writer.previous_manifest().map(|m| m.num_rollouts), Some(2));
        let path = writer.write(0, &small(3)).expect("write");
        assert!(path.ends_with("rollout_000002.npz"), "{}", path.display());
        let manifest = writer
            .finish(Manifest::new(8, serde_json::Value::Null))
            .expect("finish");
        assert_eq!(manifest.num_rollouts, 3);
        let dataset = Dataset::open(dir).expect("open");
        assert_eq!(names(&dataset), manifest.files);
        for (loaded, seed) in dataset.iter().zip([1, 2, 3]) {
            assert_bit_identical(&loaded.expect("readable"), &small(seed));
        }
    }

    #[test]
    fn overwrite_removes_old_rollouts_and_manifest_only() {
        let tmp = tempfile::tempdir().expect("tempdir");
        let dir = tmp.path();
        write_dataset(dir, WriteMode::New, &[1, 2, 3]).expect("first run");
        fs::write(dir.join("README.txt"), "keep me").expect("write");
        let writer = DatasetWriter::create(dir, WriteMode::Overwrite).expect("overwrite");
        assert_eq!(writer.first_index(), 0);
        assert!(
            !dir.join(MANIFEST_FILE).exists(),
            "manifest removed up front"
        );
        writer.write(0, &small(9)).expect("write");
        writer.finish(Manifest::default()).expect("finish");
        let dataset = Dataset::open(dir).expect("open");
        assert_eq!(names(&dataset), ["rollout_000000.npz"]);
        assert_bit_identical(&dataset.load(0).expect("load"), &small(9));
        assert!(dir.join("README.txt").exists());
    }

    #[test]
    fn an_index_is_written_once() {
        let tmp = tempfile::tempdir().expect("tempdir");
        let writer = DatasetWriter::create(tmp.path(), WriteMode::New).expect("create");
        writer.write(5, &small(1)).expect("first");
        assert!(matches!(
            writer.write(5, &small(2)),
            Err(DatasetError::RolloutExists { index: 5, .. })
        ));
        // The first rollout is untouched.
        let back = Rollout::read_npz(tmp.path().join("rollout_000005.npz")).expect("read");
        assert_bit_identical(&back, &small(1));
    }

    #[test]
    fn parallel_producers_write_their_own_indices() {
        let tmp = tempfile::tempdir().expect("tempdir");
        let writer = DatasetWriter::create(tmp.path(), WriteMode::New).expect("create");
        std::thread::scope(|s| {
            for thread in 0..4 {
                let writer = &writer;
                s.spawn(move || {
                    for i in (thread..12).step_by(4) {
                        writer.write(i, &small(i as u64)).expect("write");
                    }
                });
            }
        });
        let manifest = writer.finish(Manifest::default()).expect("finish");
        assert_eq!(manifest.num_rollouts, 12);
        let dataset = Dataset::open(tmp.path()).expect("open");
        for (i, loaded) in dataset.iter().enumerate() {
            assert_bit_identical(&loaded.expect("readable"), &small(i as u64));
        }
    }

    #[test]
    fn open_errors_name_the_directory() {
        let tmp = tempfile::tempdir().expect("tempdir");
        let missing = tmp.path().join("nope");
        match Dataset::open(&missing) {
            Err(err @ DatasetError::NoDirectory { .. }) => {
                assert!(err.to_string().contains(&missing.display().to_string()));
            }
            other => panic!("expected NoDirectory, got {other:?}"),
        }
        fs::write(tmp.path().join(MANIFEST_FILE), "{}").expect("write");
        assert!(matches!(
            Dataset::open(tmp.path()),
            Err(DatasetError::EmptyDataset { .. })
        ));
        fs::write(tmp.path().join("a.npz"), b"").expect("write");
        fs::write(tmp.path().join(MANIFEST_FILE), "{not json").expect("write");
        assert!(matches!(
            Dataset::open(tmp.path()),
            Err(DatasetError::Manifest { .. })
        ));
    }

    #[test]
    fn files_are_listed_by_index_then_by_name() {
        let tmp = tempfile::tempdir().expect("tempdir");
        for name in [
            "rollout_1000000.npz",
            "zeta.npz",
            "rollout_000010.npz",
            "rollout_999999.npz",
            "alpha.npz",
            "rollout_000002.npz",
            "notes.txt",
            ".rollout_000003.npz.tmp-1-0",
        ] {
            fs::write(tmp.path().join(name), b"").expect("write");
        }
        let dataset = Dataset::open(tmp.path()).expect("open");
        assert_eq!(
            names(&dataset),
            [
                "rollout_000002.npz",
                "rollout_000010.npz",
                "rollout_999999.npz",
                "rollout_1000000.npz",
                "alpha.npz",
                "zeta.npz"
            ]
        );
        let writer = DatasetWriter::create(tmp.path(), WriteMode::Append).expect("append");
        assert_eq!(writer.first_index(), 1_000_001);
    }

    #[test]
    fn manifest_json_round_trips_and_tolerates_unknown_fields() {
        let tmp = tempfile::tempdir().expect("tempdir");
        let mut manifest = Manifest::new(42, serde_json::json!({"env": {"horizon": 100}}));
        manifest.extra = serde_json::json!({"policy": "random"});
        manifest.write(tmp.path()).expect("write");
        assert_eq!(
            Manifest::read(tmp.path()).expect("read"),
            Some(manifest.clone())
        );
        let mut value: serde_json::Value =
            serde_json::from_str(&fs::read_to_string(tmp.path().join(MANIFEST_FILE)).expect("r"))
                .expect("json");
        value["written_by_a_newer_version"] = serde_json::json!(true);
        fs::write(tmp.path().join(MANIFEST_FILE), value.to_string()).expect("write");
        assert_eq!(Manifest::read(tmp.path()).expect("read"), Some(manifest));
    }
}
