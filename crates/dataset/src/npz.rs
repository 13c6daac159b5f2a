//! A [`Rollout`] as one `.npz` file: a zip archive with one `.npy` array per field.
//!
//! | array | shape | dtype | written |
//! |---|---|---|---|
//! | `observations` | `T × H × W × 3` | `\|u1` | when images are stored |
//! | `actions` | `T × A` | `<f4` | always |
//! | `rewards` | `T` | `<f4` | always |
//! | `terminals` | `T` | `\|b1` | always |
//! | `keypoints` | `T × K` | `<f4` | when keypoints are stored |
//! | `initial_observation` | `H × W × 3` | `\|u1` | when non-empty |
//! | `initial_keypoints` | `K` | `<f4` | when non-empty |
//! | `performance` | `T` | `<f4` | when non-empty |
//! | `normalized_performance` | `T` | `<f4` | when non-empty |
//! | `particles` | `(T + 1) × N × 3` | `<f4` | when particles are stored |
//! | `held` | `T × 2` | `<i4` | when particles are stored (−1: the picker holds nothing) |
//! | `pickers` | `(T + 1) × 2 × 3` | `<f4` | when particles are stored |
//!
//! Empty fields are omitted rather than written as zero-size arrays, so a keypoint-only
//! dataset has no `observations` and an image-only one no `keypoints`; reading an absent
//! array leaves the field empty (and `image_hw` `[0, 0]`, `keypoint_dim` 0). When reading,
//! `actions`, `rewards` and `terminals` are required; `observations` is optional because
//! keypoint-only datasets omit it (such files are not usable by the PyTorch World Models
//! code, which trains its VAE on `observations`), and so are clothwm's own arrays.
//!
//! Reading accepts what numpy writes for these arrays: `np.savez` and `np.savez_compressed`
//! (zip64 entries included), `.npy` versions 1.0–3.0, `|u1` for images, `|b1` (`?`) for
//! terminals, `<f4` for floats and also `<f8` (numpy's default float), rounded to the nearest
//! f32 (values beyond the f32 range become ±inf). `actions` may be 1-D (`T`, read as `A = 1`). Big-endian data, other dtypes and
//! Fortran-order arrays are refused with an error naming the file and the array.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{self, BufReader, BufWriter, Read, Write};
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use zip::write::SimpleFileOptions;
use zip::{CompressionMethod, DateTime, ZipArchive, ZipWriter};

use crate::error::{DatasetError, Result};
use crate::{CHANNELS, Rollout, npy};

/// How `.npz` files are written.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct NpzOptions {
    /// Deflate the arrays (`np.savez_compressed`); false stores them (`np.savez`).
    /// Default true.
    pub compress: bool,
    /// Deflate level 0–9 (zlib's scale; numpy uses zlib's default, 6). Default 6.
    pub deflate_level: u8,
}

impl Default for NpzOptions {
    fn default() -> Self {
        Self {
            compress: true,
            deflate_level: 6,
        }
    }
}

/// Accepted dtypes, for error messages.
const EXPECT_U8: &str = "`|u1` (uint8)";
const EXPECT_BOOL: &str = "`|b1` (bool)";
const EXPECT_FLOAT: &str = "`<f4` (float32) or `<f8` (float64, rounded to float32)";
const EXPECT_I32: &str = "`<i4` (int32) or `<i8` (int64 within the int32 range)";

impl Rollout {
    /// Writes the rollout to `path` as a compressed `.npz` with [`NpzOptions::default`].
    /// See [`Rollout::write_npz_with`].
    pub fn write_npz(&self, path: impl AsRef<Path>) -> Result<()> {
        self.write_npz_with(path, &NpzOptions::default())
    }

    /// Writes the rollout to `path` as `.npz` (layout in the [module docs](crate::npz)).
    ///
    /// The layout is checked first ([`Rollout::layout_problem`]); an inconsistent rollout is
    /// [`DatasetError::InvalidRollout`] and nothing is written. The file is written to a
    /// temporary name in the same directory, synced, then renamed over `path`, so readers
    /// never see a half-written file. The bytes depend only on the rollout and the options
    /// (zip timestamps are fixed at 1980-01-01).
    pub fn write_npz_with(&self, path: impl AsRef<Path>, options: &NpzOptions) -> Result<()> {
        let path = path.as_ref();
        if let Some(reason) = self.layout_problem() {
            return Err(DatasetError::InvalidRollout {
                path: path.to_path_buf(),
                reason,
            });
        }
        let file =
            atomicio::AtomicFile::create(path).map_err(|e| io_error(path, "cannot create", e))?;
        self.write_zip(file, path, options)?
            .commit()
            .map_err(|e| io_error(path, "cannot sync and rename into place", e))
    }

    /// Writes every array into the zip in `file`; returns the flushed file, not yet
    /// committed. Errors name `dest`, the file the user asked for (dropping the uncommitted
    /// file removes its temporary name).
    fn write_zip(
        &self,
        file: atomicio::AtomicFile,
        dest: &Path,
        options: &NpzOptions,
    ) -> Result<atomicio::AtomicFile> {
        let mut zip = ZipWriter::new(BufWriter::new(file));
        let entry = if options.compress {
            SimpleFileOptions::default()
                .compression_method(CompressionMethod::Deflated)
                .compression_level(Some(i64::from(options.deflate_level.min(9))))
        } else {
            SimpleFileOptions::default().compression_method(CompressionMethod::Stored)
        }
        .last_modified_time(DateTime::default())
        .unix_permissions(0o644);
        let zip_err = |source| DatasetError::Zip {
            path: dest.to_path_buf(),
            source,
        };
        let write_err = |e| io_error(dest, "cannot write", e);

        let t = self.len();
        let [h, w] = self.image_hw;
        let k = self.keypoint_dim;
        let mut put = |key: &str, descr: &str, shape: &[usize], data: &[u8]| -> Result<()> {
            zip.start_file(format!("{key}.npy"), entry)
                .map_err(zip_err)?;
            npy::write_header(&mut zip, descr, shape).map_err(write_err)?;
            zip.write_all(data).map_err(write_err)
        };
        if self.has_images() {
            put(
                "observations",
                "|u1",
                &[t, h, w, CHANNELS],
                &self.observations,
            )?;
        }
        put(
            "actions",
            "<f4",
            &[t, self.action_dim],
            &f32_bytes(&self.actions),
        )?;
        put("rewards", "<f4", &[t], &f32_bytes(&self.rewards))?;
        let terminals: Vec<u8> = self.terminals.iter().map(|&d| u8::from(d)).collect();
        put("terminals", "|b1", &[t], &terminals)?;
        if self.has_keypoints() {
            put("keypoints", "<f4", &[t, k], &f32_bytes(&self.keypoints))?;
        }
        if !self.initial_observation.is_empty() {
            put(
                "initial_observation",
                "|u1",
                &[h, w, CHANNELS],
                &self.initial_observation,
            )?;
        }
        if !self.initial_keypoints.is_empty() {
            put(
                "initial_keypoints",
                "<f4",
                &[k],
                &f32_bytes(&self.initial_keypoints),
            )?;
        }
        if !self.performance.is_empty() {
            put("performance", "<f4", &[t], &f32_bytes(&self.performance))?;
        }
        if !self.normalized_performance.is_empty() {
            let data = f32_bytes(&self.normalized_performance);
            put("normalized_performance", "<f4", &[t], &data)?;
        }
        if self.has_particles() {
            let n = self.num_particles;
            put(
                "particles",
                "<f4",
                &[t + 1, n, 3],
                &f32_bytes(&self.particles),
            )?;
            let held: Vec<u8> = self.held.iter().flat_map(|h| h.to_le_bytes()).collect();
            put("held", "<i4", &[t, crate::PICKERS], &held)?;
            let pickers = f32_bytes(&self.pickers);
            put("pickers", "<f4", &[t + 1, crate::PICKERS, 3], &pickers)?;
        }
        let buffered = zip.finish().map_err(zip_err)?;
        buffered
            .into_inner()
            .map_err(|e| io_error(dest, "cannot write", e.into_error()))
    }

    /// Reads a rollout from a `.npz` written by [`Rollout::write_npz`] or by numpy (module
    /// docs say what is accepted). Every error names `path` and, where it applies, the array.
    pub fn read_npz(path: impl AsRef<Path>) -> Result<Rollout> {
        let path = path.as_ref();
        let file = File::open(path).map_err(|e| io_error(path, "cannot open", e))?;
        let mut archive = NpzReader::new(path, BufReader::new(file))?;

        let rewards = archive.floats("rewards", 1)?;
        let t = rewards.shape[0];
        let terminals = archive.bools("terminals", t)?;
        let actions = archive.actions(t)?;
        let observations = archive.optional_u8("observations", |s| {
            (s.len() == 4 && s[0] == t && s[3] == CHANNELS).then(|| [s[1], s[2]])
        })?;
        let image_hw = observations.as_ref().map_or([0, 0], |(hw, _)| *hw);
        let initial_observation = archive.optional_u8("initial_observation", |s| {
            let hw = [s.first().copied()?, s.get(1).copied()?];
            (s.len() == 3 && s[2] == CHANNELS && (observations.is_none() || hw == image_hw))
                .then_some(hw)
        })?;
        let keypoints = archive.optional_floats("keypoints", |s| s.len() == 2 && s[0] == t)?;
        let keypoint_dim = keypoints.as_ref().map_or(0, |k| k.shape[1]);
        let initial_keypoints = archive.optional_floats("initial_keypoints", |s| {
            s.len() == 1 && (keypoints.is_none() || s[0] == keypoint_dim)
        })?;
        let performance = archive.optional_floats("performance", |s| s == [t])?;
        let normalized = archive.optional_floats("normalized_performance", |s| s == [t])?;
        let particles =
            archive.optional_floats("particles", |s| s.len() == 3 && s[0] == t + 1 && s[2] == 3)?;
        let num_particles = particles.as_ref().map_or(0, |p| p.shape[1]);
        let held = archive.optional_i32("held", |s| s == [t, crate::PICKERS])?;
        let pickers = archive.optional_floats("pickers", |s| s == [t + 1, crate::PICKERS, 3])?;
        for (key, present) in [
            ("particles", particles.is_some()),
            ("held", held.is_some()),
            ("pickers", pickers.is_some()),
        ] {
            if !present && (particles.is_some() || held.is_some() || pickers.is_some()) {
                return Err(archive.missing(key));
            }
        }

        // Initial arrays without their per-step arrays only make sense for an empty rollout.
        if observations.is_none() && initial_observation.is_some() && t > 0 {
            return Err(archive.missing("observations"));
        }
        if keypoints.is_none() && initial_keypoints.is_some() && t > 0 {
            return Err(archive.missing("keypoints"));
        }
        let image_hw = initial_observation.as_ref().map_or(image_hw, |(hw, _)| *hw);
        let keypoint_dim = initial_keypoints
            .as_ref()
            .map_or(keypoint_dim, |k| k.values.len());
        let rollout = Rollout {
            observations: observations.map(|(_, d)| d).unwrap_or_default(),
            image_hw,
            initial_observation: initial_observation.map(|(_, d)| d).unwrap_or_default(),
            action_dim: actions.shape.get(1).copied().unwrap_or(1),
            actions: actions.values,
            rewards: rewards.values,
            terminals,
            keypoints: keypoints.map(|k| k.values).unwrap_or_default(),
            initial_keypoints: initial_keypoints.map(|k| k.values).unwrap_or_default(),
            keypoint_dim,
            performance: performance.map(|p| p.values).unwrap_or_default(),
            normalized_performance: normalized.map(|p| p.values).unwrap_or_default(),
            particles: particles.map(|p| p.values).unwrap_or_default(),
            num_particles,
            held: held.unwrap_or_default(),
            pickers: pickers.map(|p| p.values).unwrap_or_default(),
        };
        // The shape checks above should make this unreachable; keep the invariant explicit.
        match rollout.layout_problem() {
            None => Ok(rollout),
            Some(reason) => Err(DatasetError::BadNpy {
                path: path.to_path_buf(),
                key: "(rollout layout)".into(),
                reason,
            }),
        }
    }
}

/// A float array read from the archive.
struct Floats {
    shape: Vec<usize>,
    values: Vec<f32>,
}

/// An open `.npz`, with its entries indexed by array name.
struct NpzReader<R> {
    path: PathBuf,
    archive: ZipArchive<R>,
    /// Array name (entry name without `.npy`) to zip entry index.
    entries: BTreeMap<String, usize>,
}

impl<R: Read + io::Seek> NpzReader<R> {
    fn new(path: &Path, reader: R) -> Result<Self> {
        let archive = ZipArchive::new(reader).map_err(|source| DatasetError::Zip {
            path: path.to_path_buf(),
            source,
        })?;
        let entries = (0..archive.len())
            .filter_map(|i| {
                let name = archive.name_for_index(i)?.ok()?;
                let key = name.strip_suffix(".npy").unwrap_or(&name);
                Some((key.to_string(), i))
            })
            .collect();
        Ok(Self {
            path: path.to_path_buf(),
            archive,
            entries,
        })
    }

    fn missing(&self, key: &str) -> DatasetError {
        DatasetError::MissingKey {
            path: self.path.clone(),
            key: key.into(),
            present: self.entries.keys().cloned().collect::<Vec<_>>().join(", "),
        }
    }

    fn bad(&self, key: &str, reason: impl Into<String>) -> DatasetError {
        DatasetError::BadNpy {
            path: self.path.clone(),
            key: key.into(),
            reason: reason.into(),
        }
    }

    fn shape_error(&self, key: &str, shape: &[usize], expected: String) -> DatasetError {
        DatasetError::Shape {
            path: self.path.clone(),
            key: key.into(),
            shape: shape.to_vec(),
            expected,
        }
    }

    fn dtype_error(&self, key: &str, found: &str, expected: &'static str) -> DatasetError {
        DatasetError::Dtype {
            path: self.path.clone(),
            key: key.into(),
            found: found.into(),
            expected,
        }
    }

    /// Reads the array `key` (None when absent): its header, and its data bytes with the
    /// length checked against the shape and `item_bytes(descr)`.
    fn raw(
        &mut self,
        key: &str,
        item_bytes: impl Fn(&str) -> Option<usize>,
        expected: &'static str,
    ) -> Result<Option<(npy::Header, Vec<u8>)>> {
        let Some(&index) = self.entries.get(key) else {
            return Ok(None);
        };
        let mut entry = self
            .archive
            .by_index(index)
            .map_err(|source| DatasetError::Zip {
                path: self.path.clone(),
                source,
            })?;
        // The declared size bounds the allocation; `take` stops a lying header from making us
        // read much more than that. The one byte beyond it makes the reader hit the end of
        // the entry, which is where it checks the CRC.
        let declared = entry.size();
        let mut bytes = Vec::with_capacity(usize::try_from(declared).unwrap_or(0).min(1 << 30));
        let read = entry
            .by_ref()
            .take(declared.saturating_add(1))
            .read_to_end(&mut bytes);
        drop(entry);
        read.map_err(|e| self.bad(key, format!("cannot decompress: {e}")))?;
        if bytes.len() as u64 > declared {
            return Err(self.bad(key, "entry is longer than its zip header says"));
        }
        let (header, data) = npy::parse(&bytes).map_err(|reason| self.bad(key, reason))?;
        let Some(item) = item_bytes(&header.descr) else {
            return Err(self.dtype_error(key, &header.descr, expected));
        };
        if header.fortran_order && header.shape.iter().filter(|&&d| d > 1).count() > 1 {
            return Err(DatasetError::FortranOrder {
                path: self.path.clone(),
                key: key.into(),
            });
        }
        let want = header
            .element_count()
            .and_then(|n| n.checked_mul(item))
            .ok_or_else(|| self.bad(key, format!("shape {:?} is too large", header.shape)))?;
        if data.len() != want {
            return Err(self.bad(
                key,
                format!(
                    "shape {:?} needs {want} data bytes, found {} (truncated?)",
                    header.shape,
                    data.len()
                ),
            ));
        }
        let offset = bytes.len() - data.len();
        bytes.drain(..offset);
        Ok(Some((header, bytes)))
    }

    fn optional_floats_any(&mut self, key: &str) -> Result<Option<Floats>> {
        let parsed = self.raw(key, float_item_bytes, EXPECT_FLOAT)?;
        Ok(parsed.map(|(header, data)| {
            let values = if header.descr.ends_with('8') {
                data.chunks_exact(8)
                    .map(|b| f64::from_le_bytes(b.try_into().unwrap_or([0; 8])) as f32)
                    .collect()
            } else {
                data.chunks_exact(4)
                    .map(|b| f32::from_le_bytes(b.try_into().unwrap_or([0; 4])))
                    .collect()
            };
            Floats {
                shape: header.shape,
                values,
            }
        }))
    }

    /// A required float array of `ndim` dimensions.
    fn floats(&mut self, key: &str, ndim: usize) -> Result<Floats> {
        let floats = self
            .optional_floats_any(key)?
            .ok_or_else(|| self.missing(key))?;
        if floats.shape.len() != ndim {
            let expected = format!("{ndim} dimension(s)");
            return Err(self.shape_error(key, &floats.shape, expected));
        }
        Ok(floats)
    }

    /// An optional float array whose shape must satisfy `ok`.
    fn optional_floats(
        &mut self,
        key: &str,
        ok: impl Fn(&[usize]) -> bool,
    ) -> Result<Option<Floats>> {
        let floats = self.optional_floats_any(key)?;
        match floats {
            Some(f) if !ok(&f.shape) => Err(self.shape_error(key, &f.shape, expected_shape(key))),
            other => Ok(other),
        }
    }

    /// `actions`, `(T, A)` or `(T,)`.
    fn actions(&mut self, t: usize) -> Result<Floats> {
        let key = "actions";
        let actions = self
            .optional_floats_any(key)?
            .ok_or_else(|| self.missing(key))?;
        match actions.shape.as_slice() {
            [n] | [n, _] if *n == t => Ok(actions),
            shape => Err(self.shape_error(key, shape, format!("(T={t}, A) or (T={t},)"))),
        }
    }

    /// `terminals`, `(T,)` bool.
    fn bools(&mut self, key: &str, t: usize) -> Result<Vec<bool>> {
        let (header, data) = self
            .raw(
                key,
                |d| matches!(d, "|b1" | "b1" | "?" | "<b1" | ">b1" | "=b1").then_some(1),
                EXPECT_BOOL,
            )?
            .ok_or_else(|| self.missing(key))?;
        if header.shape != [t] {
            return Err(self.shape_error(key, &header.shape, format!("(T={t},)")));
        }
        data.iter()
            .map(|&b| match b {
                0 => Ok(false),
                1 => Ok(true),
                other => Err(self.bad(key, format!("bool byte {other} is neither 0 nor 1"))),
            })
            .collect()
    }

    /// An optional integer array whose shape must satisfy `ok`, as i32.
    fn optional_i32(
        &mut self,
        key: &str,
        ok: impl Fn(&[usize]) -> bool,
    ) -> Result<Option<Vec<i32>>> {
        let item = |d: &str| match d {
            "<i4" => Some(4),
            "<i8" => Some(8),
            _ => None,
        };
        let Some((header, data)) = self.raw(key, item, EXPECT_I32)? else {
            return Ok(None);
        };
        if !ok(&header.shape) {
            return Err(self.shape_error(key, &header.shape, expected_shape(key)));
        }
        if header.descr == "<i4" {
            return Ok(Some(
                data.chunks_exact(4)
                    .map(|b| i32::from_le_bytes(b.try_into().unwrap_or([0; 4])))
                    .collect(),
            ));
        }
        data.chunks_exact(8)
            .map(|b| {
                let v = i64::from_le_bytes(b.try_into().unwrap_or([0; 8]));
                i32::try_from(v)
                    .map_err(|_| self.bad(key, format!("{v} is beyond the int32 range")))
            })
            .collect::<Result<_>>()
            .map(Some)
    }

    /// An optional u8 array; `hw` extracts `[H, W]` from a valid shape, None when invalid.
    fn optional_u8(
        &mut self,
        key: &str,
        hw: impl Fn(&[usize]) -> Option<[usize; 2]>,
    ) -> Result<Option<([usize; 2], Vec<u8>)>> {
        let parsed = self.raw(
            key,
            |d| matches!(d, "|u1" | "u1" | "<u1" | ">u1" | "=u1" | "B").then_some(1),
            EXPECT_U8,
        )?;
        let Some((header, data)) = parsed else {
            return Ok(None);
        };
        match hw(&header.shape) {
            Some(hw) if hw[0] > 0 && hw[1] > 0 => Ok(Some((hw, data))),
            _ => Err(self.shape_error(key, &header.shape, expected_shape(key))),
        }
    }
}

/// Bytes per element of an accepted float dtype.
fn float_item_bytes(descr: &str) -> Option<usize> {
    match descr {
        "<f4" => Some(4),
        "<f8" => Some(8),
        _ => None,
    }
}

/// The expected shape of an optional array, for error messages.
fn expected_shape(key: &str) -> String {
    match key {
        "observations" => "(T, H, W, 3) with H, W > 0",
        "initial_observation" => "(H, W, 3) matching observations",
        "keypoints" => "(T, K)",
        "initial_keypoints" => "(K,) matching keypoints",
        "particles" => "(T + 1, N, 3)",
        "held" => "(T, 2)",
        "pickers" => "(T + 1, 2, 3)",
        _ => "(T,)",
    }
    .into()
}

/// Little-endian bytes of `values`.
fn f32_bytes(values: &[f32]) -> Vec<u8> {
    values.iter().flat_map(|v| v.to_le_bytes()).collect()
}

fn io_error(path: &Path, action: &'static str, source: io::Error) -> DatasetError {
    DatasetError::Io {
        path: path.to_path_buf(),
        action,
        source,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testutil::{assert_bit_identical, random_rollout};

    /// Writes a zip of raw `.npy` entries `(name, descr, shape, data)`, to build files our
    /// writer would never produce.
    fn write_raw_npz(path: &Path, entries: &[(&str, &str, Vec<usize>, Vec<u8>)]) {
        let file = File::create(path).expect("create test file");
        let mut zip = ZipWriter::new(file);
        for (name, descr, shape, data) in entries {
            zip.start_file(format!("{name}.npy"), SimpleFileOptions::default())
                .expect("start entry");
            npy::write_header(&mut zip, descr, shape).expect("header");
            zip.write_all(data).expect("data");
        }
        zip.finish().expect("finish zip");
    }

    /// The four World Models arrays of a valid `t`-step rollout with 2×2 images, `A = 2`.
    fn world_models_entries(t: usize) -> Vec<(&'static str, &'static str, Vec<usize>, Vec<u8>)> {
        vec![
            ("observations", "|u1", vec![t, 2, 2, 3], vec![9; t * 12]),
            ("actions", "<f4", vec![t, 2], f32_bytes(&vec![0.5; t * 2])),
            ("rewards", "<f4", vec![t], f32_bytes(&vec![-1.0; t])),
            ("terminals", "|b1", vec![t], vec![0; t]),
        ]
    }

    fn replace(
        mut entries: Vec<(&'static str, &'static str, Vec<usize>, Vec<u8>)>,
        entry: (&'static str, &'static str, Vec<usize>, Vec<u8>),
    ) -> Vec<(&'static str, &'static str, Vec<usize>, Vec<u8>)> {
        entries.retain(|e| e.0 != entry.0);
        entries.push(entry);
        entries
    }

    fn entry_names(path: &Path) -> Vec<String> {
        let archive = ZipArchive::new(File::open(path).expect("open")).expect("zip");
        archive
            .file_names()
            .map(|n| n.expect("name").into_owned())
            .collect()
    }

    #[test]
    fn random_rollout_round_trips_bit_for_bit() {
        let dir = tempfile::tempdir().expect("tempdir");
        for (seed, compress) in [(11, true), (12, false)] {
            let rollout = random_rollout(seed, 23, [6, 5], 8, 78);
            let path = dir.path().join(format!("r{seed}.npz"));
            let options = NpzOptions {
                compress,
                ..NpzOptions::default()
            };
            rollout.write_npz_with(&path, &options).expect("write");
            let back = Rollout::read_npz(&path).expect("read back");
            assert_bit_identical(&rollout, &back);
            let mut names = entry_names(&path);
            names.sort();
            assert_eq!(names.len(), 12, "all twelve arrays written: {names:?}");
        }
    }

    #[test]
    fn empty_fields_are_omitted_and_read_back_empty() {
        let dir = tempfile::tempdir().expect("tempdir");
        let mut rollout = random_rollout(3, 10, [0, 0], 8, 78);
        rollout.initial_keypoints.clear();
        rollout.performance.clear();
        rollout.particles.clear();
        rollout.held.clear();
        rollout.pickers.clear();
        rollout.num_particles = 0;
        let path = dir.path().join("kp_only.npz");
        rollout.write_npz(&path).expect("write");
        let names = entry_names(&path);
        assert!(
            !names.iter().any(|n| n.contains("observation")),
            "{names:?}"
        );
        assert!(!names.contains(&"performance.npy".to_string()), "{names:?}");
        assert!(
            !names
                .iter()
                .any(|n| n == "particles.npy" || n == "held.npy")
        );
        assert!(
            names.contains(&"normalized_performance.npy".to_string()),
            "{names:?}"
        );
        assert_bit_identical(&rollout, &Rollout::read_npz(&path).expect("read"));

        let empty = Rollout::default();
        let path = dir.path().join("empty.npz");
        empty.write_npz(&path).expect("an empty rollout is valid");
        assert_bit_identical(&empty, &Rollout::read_npz(&path).expect("read"));
    }

    #[test]
    fn writes_are_deterministic_and_leave_no_temporary_files() {
        let dir = tempfile::tempdir().expect("tempdir");
        let rollout = random_rollout(4, 7, [3, 3], 8, 18);
        let (a, b) = (dir.path().join("a.npz"), dir.path().join("b.npz"));
        rollout.write_npz(&a).expect("write a");
        rollout.write_npz(&b).expect("write b");
        assert_eq!(fs_read(&a), fs_read(&b));
        let mut names: Vec<_> = std::fs::read_dir(dir.path())
            .expect("list")
            .map(|e| e.expect("entry").file_name().into_string().expect("utf8"))
            .collect();
        names.sort();
        assert_eq!(names, ["a.npz", "b.npz"]);
    }

    #[test]
    fn inconsistent_rollout_is_refused_before_writing() {
        let dir = tempfile::tempdir().expect("tempdir");
        let mut rollout = random_rollout(5, 4, [2, 2], 8, 3);
        rollout.actions.pop();
        let path = dir.path().join("bad.npz");
        let err = rollout.write_npz(&path).expect_err("inconsistent");
        assert!(
            matches!(&err, DatasetError::InvalidRollout { reason, .. } if reason.contains("actions"))
        );
        assert!(err.to_string().contains("bad.npz"), "{err}");
        assert_eq!(std::fs::read_dir(dir.path()).expect("list").count(), 0);
    }

    #[test]
    fn write_errors_name_the_destination() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("no_such_dir").join("r.npz");
        let err = random_rollout(8, 2, [2, 2], 8, 3)
            .write_npz(&path)
            .expect_err("parent directory is missing");
        assert!(matches!(err, DatasetError::Io { .. }), "{err:?}");
        assert!(
            err.to_string().contains(&path.display().to_string()),
            "{err}"
        );
    }

    #[test]
    fn truncated_and_garbage_files_are_errors_naming_the_file() {
        let dir = tempfile::tempdir().expect("tempdir");
        let good = dir.path().join("good.npz");
        random_rollout(6, 20, [8, 8], 8, 78)
            .write_npz(&good)
            .expect("write");
        let bytes = fs_read(&good);
        let truncated = dir.path().join("truncated.npz");
        std::fs::write(&truncated, &bytes[..bytes.len() / 2]).expect("write half");
        let garbage = dir.path().join("garbage.npz");
        std::fs::write(&garbage, b"this is not a zip file at all, just some words").expect("w");
        for path in [&truncated, &garbage] {
            let err = read_err(path);
            assert!(matches!(err, DatasetError::Zip { .. }), "{err:?}");
            assert!(
                err.to_string().contains(&path.display().to_string()),
                "{err}"
            );
        }
        let missing = dir.path().join("missing.npz");
        let err = read_err(&missing);
        assert!(matches!(err, DatasetError::Io { .. }) && err.to_string().contains("missing.npz"));
    }

    #[test]
    fn corrupted_entry_data_is_an_error() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("flipped.npz");
        random_rollout(7, 20, [8, 8], 8, 78)
            .write_npz_with(
                &path,
                &NpzOptions {
                    compress: false,
                    ..NpzOptions::default()
                },
            )
            .expect("write");
        // Flip a byte in the middle of the (stored) observations: the CRC no longer matches.
        let mut bytes = fs_read(&path);
        bytes[2000] ^= 0xff;
        std::fs::write(&path, &bytes).expect("rewrite");
        let err = read_err(&path);
        assert!(
            matches!(&err, DatasetError::BadNpy { key, .. } if key == "observations"),
            "{err:?}"
        );
    }

    #[test]
    fn missing_key_is_named() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("no_actions.npz");
        let mut entries = world_models_entries(3);
        entries.retain(|e| e.0 != "actions");
        write_raw_npz(&path, &entries);
        let err = read_err(&path);
        assert!(
            matches!(&err, DatasetError::MissingKey { key, .. } if key == "actions"),
            "{err:?}"
        );
        let text = err.to_string();
        assert!(
            text.contains("no_actions.npz") && text.contains("`actions`"),
            "{text}"
        );
    }

    #[test]
    fn wrong_shapes_are_specific_errors() {
        let dir = tempfile::tempdir().expect("tempdir");
        let cases = [
            ("actions", "<f4", vec![4, 2], f32_bytes(&[0.0; 8])),
            ("observations", "|u1", vec![3, 2, 2, 4], vec![0; 48]),
            ("observations", "|u1", vec![3, 12], vec![0; 36]),
            ("terminals", "|b1", vec![2], vec![0; 2]),
            ("rewards", "<f4", vec![3, 1], f32_bytes(&[0.0; 3])),
            ("keypoints", "<f4", vec![2, 3], f32_bytes(&[0.0; 6])),
            ("performance", "<f4", vec![4], f32_bytes(&[0.0; 4])),
            ("particles", "<f4", vec![3, 2, 3], f32_bytes(&[0.0; 18])),
        ];
        for (i, entry) in cases.into_iter().enumerate() {
            let key = entry.0;
            let err = read_replaced(&dir.path().join(format!("shape{i}.npz")), entry);
            assert!(
                matches!(&err, DatasetError::Shape { key: k, .. } if k == key),
                "{err:?}"
            );
            assert!(err.to_string().contains(&format!("shape{i}.npz")), "{err}");
        }
    }

    #[test]
    fn particles_need_their_held_column_and_int64_held_is_read() {
        let dir = tempfile::tempdir().expect("tempdir");
        let particles = ("particles", "<f4", vec![4, 2, 3], f32_bytes(&[0.5; 24]));
        let path = dir.path().join("no_held.npz");
        write_raw_npz(&path, &replace(world_models_entries(3), particles.clone()));
        let err = read_err(&path);
        assert!(
            matches!(&err, DatasetError::MissingKey { key, .. } if key == "held"),
            "{err:?}"
        );
        // numpy's default integer is int64: read as int32 when it fits.
        let held: Vec<u8> = [-1i64, 0, 1, -1, 1, 1]
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect();
        let path = dir.path().join("i8.npz");
        let pickers = ("pickers", "<f4", vec![4, 2, 3], f32_bytes(&[0.25; 24]));
        let entries = replace(replace(world_models_entries(3), particles), pickers.clone());
        write_raw_npz(&path, &replace(entries, ("held", "<i8", vec![3, 2], held)));
        let r = Rollout::read_npz(&path).expect("int64 held");
        assert_eq!((r.num_particles, r.held_at(1)), (2, Some(&[1, -1][..])));
        assert_eq!(r.particles_at(3), Some(&[0.5; 6][..]));
        let path = dir.path().join("wrong_particle.npz");
        let entries = replace(
            world_models_entries(3),
            ("particles", "<f4", vec![4, 2, 3], f32_bytes(&[0.0; 24])),
        );
        let entries = replace(entries, pickers);
        let held: Vec<u8> = [0i32, 0, 2, 0, 0, 0]
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect();
        write_raw_npz(&path, &replace(entries, ("held", "<i4", vec![3, 2], held)));
        assert!(
            read_err(&path)
                .to_string()
                .contains("particle 2 of a cloth of 2")
        );
    }

    #[test]
    fn wrong_dtypes_are_refused_and_f8_is_converted() {
        let dir = tempfile::tempdir().expect("tempdir");
        let cases = [
            ("rewards", ">f8", vec![3], vec![0; 24]),
            ("rewards", "<i8", vec![3], vec![0; 24]),
            ("observations", "<f4", vec![3, 2, 2, 3], vec![0; 144]),
            ("terminals", "|u1", vec![3], vec![0; 3]),
        ];
        for (i, entry) in cases.into_iter().enumerate() {
            let (key, descr) = (entry.0, entry.1);
            let err = read_replaced(&dir.path().join(format!("dtype{i}.npz")), entry);
            assert!(
                matches!(&err, DatasetError::Dtype { key: k, found, .. } if k == key && found == descr),
                "{err:?}"
            );
        }
        let path = dir.path().join("f8.npz");
        let f8: Vec<u8> = [0.1f64, -2.5, 1e300]
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect();
        write_raw_npz(
            &path,
            &replace(world_models_entries(3), ("rewards", "<f8", vec![3], f8)),
        );
        let rollout = Rollout::read_npz(&path).expect("f8 is accepted");
        assert_eq!(rollout.rewards, [0.1f64 as f32, -2.5, f32::INFINITY]);
    }

    #[test]
    fn malformed_arrays_are_bad_npy() {
        let dir = tempfile::tempdir().expect("tempdir");
        let cases = [
            ("rewards", "<f4", vec![3], vec![0; 8]),
            ("terminals", "|b1", vec![3], vec![0, 2, 1]),
        ];
        for (i, entry) in cases.into_iter().enumerate() {
            let key = entry.0;
            let err = read_replaced(&dir.path().join(format!("bad{i}.npz")), entry);
            assert!(
                matches!(&err, DatasetError::BadNpy { key: k, .. } if k == key),
                "{err:?}"
            );
        }
    }

    #[test]
    fn one_dimensional_actions_read_as_a_single_action() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("a1.npz");
        let actions = ("actions", "<f4", vec![3], f32_bytes(&[1.0, 2.0, 3.0]));
        write_raw_npz(&path, &replace(world_models_entries(3), actions));
        let rollout = Rollout::read_npz(&path).expect("1-d actions");
        assert_eq!(
            (rollout.action_dim, rollout.actions),
            (1, vec![1.0, 2.0, 3.0])
        );
        assert_eq!(rollout.image_hw, [2, 2]);
    }

    /// The error reading the World Models file of 3 steps with `entry` in place of the array
    /// of its key, written to `path`.
    fn read_replaced(
        path: &Path,
        entry: (&'static str, &'static str, Vec<usize>, Vec<u8>),
    ) -> DatasetError {
        write_raw_npz(path, &replace(world_models_entries(3), entry));
        read_err(path)
    }

    /// The error reading `path` gives (panics, without printing the rollout, if none).
    fn read_err(path: &Path) -> DatasetError {
        match Rollout::read_npz(path) {
            Ok(_) => panic!("{} was read without error", path.display()),
            Err(e) => e,
        }
    }

    fn fs_read(path: &Path) -> Vec<u8> {
        std::fs::read(path).expect("read file")
    }
}
