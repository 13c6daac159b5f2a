//! Data preparation shared by V, M and C: the image layout and its conversions, the holdout
//! split, M's episodes and the standardizer of keypoint states.
//!
//! Images are u8 HWC, 64 × 64 × 3, as `Rollout::observations` stores them; the networks take
//! f32 NCHW tensors in [0, 1] ([`images_to_tensor`], [`tensor_to_images`]).

use crate::{Result, WmError};
use burn::tensor::{Device, Tensor, TensorData};
use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// Side of the square input image in pixels (the VAE and the CNN controller are built for 64).
pub const IMAGE_SIZE: usize = 64;
/// Colour channels of an image (the dataset's own constant).
pub use dataset::CHANNELS;
/// Values in one image: 64 · 64 · 3.
pub const IMAGE_LEN: usize = IMAGE_SIZE * IMAGE_SIZE * CHANNELS;

/// Reads a float tensor back to the host.
pub(crate) fn to_vec<const D: usize>(t: Tensor<D>) -> Result<Vec<f32>> {
    t.into_data()
        .try_into_vec::<f32>()
        .map_err(|e| WmError::Data(format!("reading a tensor back: {e:?}")))
}

/// Number of whole 64 × 64 × 3 images in a byte buffer (error if not a whole number).
pub fn image_count(images: &[u8]) -> Result<usize> {
    if !images.len().is_multiple_of(IMAGE_LEN) {
        return Err(WmError::Data(format!(
            "image buffer of {} bytes is not a whole number of 64x64x3 images",
            images.len()
        )));
    }
    Ok(images.len() / IMAGE_LEN)
}

/// Converts u8 HWC images to an f32 NCHW tensor in [0, 1], mirroring image i left-right where
/// `flip[i]` is true. The conversion runs in parallel on the host, one copy into the tensor.
pub fn images_to_tensor(images: &[u8], flip: Option<&[bool]>, device: &Device) -> Tensor<4> {
    const S: usize = IMAGE_SIZE;
    let data = unit_images(images, flip, |y, x, c| c * S * S + y * S + x);
    let n = images.len() / IMAGE_LEN;
    Tensor::from_data(TensorData::new(data, [n, CHANNELS, S, S]), device)
}

/// u8 HWC images as f32 values in [0, 1], image by image in parallel, mirrored left-right
/// where `flip[i]` is true; the value of pixel `(y, x)`, channel `c` of an image goes to
/// `place(y, x, c)` within its image (NCHW for burn's tensors, HWC for the host layers).
pub(crate) fn unit_images(
    images: &[u8],
    flip: Option<&[bool]>,
    place: impl Fn(usize, usize, usize) -> usize + Sync,
) -> Vec<f32> {
    const S: usize = IMAGE_SIZE;
    let mut data = vec![0f32; images.len() / IMAGE_LEN * IMAGE_LEN];
    data.par_chunks_mut(IMAGE_LEN)
        .zip(images.par_chunks(IMAGE_LEN))
        .enumerate()
        .for_each(|(i, (dst, src))| {
            let mirror = flip.is_some_and(|f| f.get(i).copied().unwrap_or(false));
            for y in 0..S {
                for x in 0..S {
                    let sx = if mirror { S - 1 - x } else { x };
                    let s = (y * S + sx) * CHANNELS;
                    for c in 0..CHANNELS {
                        dst[place(y, x, c)] = src[s + c] as f32 * (1.0 / 255.0);
                    }
                }
            }
        });
    data
}

/// Converts f32 NCHW values in [0, 1] back to u8 HWC images.
pub fn tensor_to_images(values: &[f32], n: usize) -> Vec<u8> {
    const S: usize = IMAGE_SIZE;
    let mut out = vec![0u8; n * IMAGE_LEN];
    for i in 0..n {
        for c in 0..CHANNELS {
            for p in 0..S * S {
                let v = values[i * IMAGE_LEN + c * S * S + p];
                out[i * IMAGE_LEN + p * CHANNELS + c] = (v.clamp(0.0, 1.0) * 255.0).round() as u8;
            }
        }
    }
    out
}

/// Splits `n` items into (train, test) index lists, `test_fraction` of them (at least one
/// when `n ≥ 2` and the fraction is > 0) held out, drawn with `seed`.
pub fn holdout_split(n: usize, test_fraction: f64, seed: u64) -> (Vec<usize>, Vec<usize>) {
    let mut idx: Vec<usize> = (0..n).collect();
    idx.shuffle(&mut ChaCha8Rng::seed_from_u64(seed ^ 0x5EED_7E57));
    let mut n_test = (n as f64 * test_fraction).round() as usize;
    if test_fraction > 0.0 && n >= 2 {
        n_test = n_test.clamp(1, n - 1);
    }
    let test = idx.split_off(n - n_test);
    idx.sort_unstable();
    let mut test = test;
    test.sort_unstable();
    (idx, test)
}

/// Gathers images by index into one contiguous buffer.
pub fn gather_images(images: &[u8], indices: &[usize]) -> Vec<u8> {
    let mut out = Vec::with_capacity(indices.len() * IMAGE_LEN);
    for &i in indices {
        out.extend_from_slice(&images[i * IMAGE_LEN..(i + 1) * IMAGE_LEN]);
    }
    out
}

/// One episode as sequences for M: states `(T + 1) × L` (the state before the first step, then
/// after each step), actions `T × A`, rewards `T`, dones `T` (1.0 where the episode ended).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct SequenceEpisode {
    /// States, `(T + 1) × L` row-major.
    pub states: Vec<f32>,
    /// Actions, `T × A` row-major.
    pub actions: Vec<f32>,
    /// Rewards, `T`.
    pub rewards: Vec<f32>,
    /// Done flags as 0.0 / 1.0, `T`.
    pub dones: Vec<f32>,
}

impl SequenceEpisode {
    /// Number of steps `T`.
    pub fn len(&self) -> usize {
        self.rewards.len()
    }

    /// True when there are no steps.
    pub fn is_empty(&self) -> bool {
        self.rewards.is_empty()
    }

    /// Builds an episode from a rollout's standardised keypoints.
    pub fn from_keypoints(rollout: &dataset::Rollout, standardizer: &Standardizer) -> Result<Self> {
        let k = rollout.keypoint_dim;
        if k != standardizer.dim()
            || rollout.keypoints.len() != rollout.len() * k
            || rollout.initial_keypoints.len() != k
        {
            return Err(WmError::Data(format!(
                "rollout keypoints do not match dimension {} of the standardizer",
                standardizer.dim()
            )));
        }
        let mut states = rollout.initial_keypoints.clone();
        states.extend_from_slice(&rollout.keypoints);
        standardizer.apply_in_place(&mut states);
        Self::from_states(states, rollout)
    }

    /// Builds an episode from precomputed states (e.g. VAE latents of the initial observation
    /// and of each observation, `(T + 1) × L`) and the rollout's actions, rewards and dones.
    pub fn from_states(states: Vec<f32>, rollout: &dataset::Rollout) -> Result<Self> {
        let t = rollout.len();
        if rollout.actions.len() != t * rollout.action_dim
            || rollout.terminals.len() != t
            || !states.len().is_multiple_of(t + 1)
        {
            return Err(WmError::Data(
                "rollout arrays have inconsistent lengths".into(),
            ));
        }
        Ok(Self {
            states,
            actions: rollout.actions.clone(),
            rewards: rollout.rewards.clone(),
            dones: rollout
                .terminals
                .iter()
                .map(|&d| if d { 1.0 } else { 0.0 })
                .collect(),
        })
    }

    pub(crate) fn check(&self, l: usize, a: usize) -> Result<()> {
        let t = self.len();
        if self.states.len() != (t + 1) * l || self.actions.len() != t * a || self.dones.len() != t
        {
            return Err(WmError::Data(format!(
                "episode arrays do not match {t} steps of state dim {l} and action dim {a}"
            )));
        }
        if self
            .states
            .iter()
            .chain(&self.actions)
            .chain(&self.rewards)
            .any(|v| !v.is_finite())
        {
            return Err(WmError::Data(
                "episode contains NaN or infinite values".into(),
            ));
        }
        Ok(())
    }
}

/// Per-dimension mean and standard deviation of a dataset, for keypoint states.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Standardizer {
    /// Mean per dimension.
    pub mean: Vec<f32>,
    /// Standard deviation per dimension (dimensions with a spread below 1e-6 get 1.0, so
    /// constant inputs map to 0 rather than to NaN).
    pub std: Vec<f32>,
}

impl Standardizer {
    /// Fits mean and std over rows of `dim` values (`data.len()` must be a multiple of `dim`).
    pub fn fit(data: &[f32], dim: usize) -> Result<Self> {
        if dim == 0 || data.is_empty() || !data.len().is_multiple_of(dim) {
            return Err(WmError::Data(format!(
                "cannot fit a standardizer of dim {dim} on {} values",
                data.len()
            )));
        }
        let n = (data.len() / dim) as f64;
        let mut mean = vec![0f64; dim];
        for row in data.chunks(dim) {
            for (m, &v) in mean.iter_mut().zip(row) {
                *m += v as f64;
            }
        }
        mean.iter_mut().for_each(|m| *m /= n);
        let mut var = vec![0f64; dim];
        for row in data.chunks(dim) {
            for ((s, &v), m) in var.iter_mut().zip(row).zip(&mean) {
                *s += (v as f64 - m).powi(2);
            }
        }
        let std = var
            .iter()
            .map(|s| {
                let sd = (s / n).sqrt();
                if sd.is_finite() && sd > 1e-6 {
                    sd as f32
                } else {
                    1.0
                }
            })
            .collect();
        if mean.iter().any(|m| !m.is_finite()) {
            return Err(WmError::Data(
                "standardizer data contains NaN or infinite values".into(),
            ));
        }
        Ok(Self {
            mean: mean.into_iter().map(|m| m as f32).collect(),
            std,
        })
    }

    /// Fits on the keypoints (initial and per step) of rollouts.
    pub fn fit_rollouts(rollouts: &[dataset::Rollout]) -> Result<Self> {
        let dim = rollouts.first().map(|r| r.keypoint_dim).unwrap_or(0);
        let mut data = Vec::new();
        for r in rollouts {
            data.extend_from_slice(&r.initial_keypoints);
            data.extend_from_slice(&r.keypoints);
        }
        Self::fit(&data, dim)
    }

    /// Dimension.
    pub fn dim(&self) -> usize {
        self.mean.len()
    }

    /// Standardises rows of `dim` values in place: `(x − mean) / std`.
    pub fn apply_in_place(&self, data: &mut [f32]) {
        for row in data.chunks_mut(self.dim().max(1)) {
            for ((v, m), s) in row.iter_mut().zip(&self.mean).zip(&self.std) {
                *v = (*v - m) / s;
            }
        }
    }

    /// Undoes [`apply_in_place`](Self::apply_in_place).
    pub fn invert_in_place(&self, data: &mut [f32]) {
        for row in data.chunks_mut(self.dim().max(1)) {
            for ((v, m), s) in row.iter_mut().zip(&self.mean).zip(&self.std) {
                *v = *v * s + m;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bench::synthetic_images;

    #[test]
    fn image_conversion_round_trips_and_flips() {
        let device = Device::flex();
        let img = synthetic_images(2, 3);
        let t = images_to_tensor(&img, None, &device);
        assert_eq!(tensor_to_images(&to_vec(t).unwrap(), 2), img);
        let f = to_vec(images_to_tensor(&img, Some(&[true, false]), &device)).unwrap();
        let back = tensor_to_images(&f, 2);
        // Pixel (y, x) of the flipped image is pixel (y, 63 - x) of the original.
        for (y, x) in [(0, 0), (10, 5), (40, 63)] {
            let a = (y * 64 + x) * 3;
            let b = (y * 64 + 63 - x) * 3;
            assert_eq!(back[a..a + 3], img[b..b + 3]);
        }
        assert_eq!(back[IMAGE_LEN..], img[IMAGE_LEN..]);
    }

    #[test]
    fn holdout_split_is_disjoint_and_complete() {
        let (tr, te) = holdout_split(50, 0.1, 3);
        assert_eq!(te.len(), 5);
        let mut all: Vec<usize> = tr.iter().chain(&te).copied().collect();
        all.sort_unstable();
        assert_eq!(all, (0..50).collect::<Vec<_>>());
        assert_eq!(holdout_split(50, 0.1, 3), (tr, te.clone()));
        assert_ne!(holdout_split(50, 0.1, 4).1, te);
    }

    #[test]
    fn standardizer_centres_and_scales() {
        let data: Vec<f32> = (0..300)
            .map(|i| {
                if i % 3 == 2 {
                    7.0
                } else {
                    (i as f32 * 0.7).sin() * 3.0 + 2.0
                }
            })
            .collect();
        let s = Standardizer::fit(&data, 3).unwrap();
        let mut x = data.clone();
        s.apply_in_place(&mut x);
        for d in 0..2 {
            let col: Vec<f32> = x.iter().skip(d).step_by(3).copied().collect();
            let mean = col.iter().sum::<f32>() / col.len() as f32;
            let var = col.iter().map(|v| (v - mean).powi(2)).sum::<f32>() / col.len() as f32;
            assert!(
                mean.abs() < 1e-4 && (var - 1.0).abs() < 1e-3,
                "dim {d}: {mean} {var}"
            );
        }
        // The constant dimension maps to 0, not NaN.
        assert!(x.iter().skip(2).step_by(3).all(|v| *v == 0.0));
        s.invert_in_place(&mut x);
        assert!(x.iter().zip(&data).all(|(a, b)| (a - b).abs() < 1e-4));
        assert!(Standardizer::fit(&data[..4], 3).is_err());
        assert!(Standardizer::fit(&[f32::NAN, 1.0], 1).is_err());
    }
}
