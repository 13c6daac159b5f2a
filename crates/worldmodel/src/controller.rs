//! C: controllers, in plain Rust (they run every env step inside many parallel rollouts, at
//! batch 1, where tensor-library overheads would dominate). Both expose their parameters as
//! one flat `Vec<f32>` for CMA-ES.

use crate::data::{CHANNELS, IMAGE_SIZE};
use crate::{ACTION_DIM, Result, WmError};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// Linear controller `a = tanh(W · [z, h] + b)` with 8 outputs.
///
/// Flat parameter layout: `W` row-major (`8` rows of `input_dim`), then `b` (8):
/// `(dim z + dim h) · 8 + 8` values.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LinearController {
    input_dim: usize,
    weights: Vec<f32>,
    bias: Vec<f32>,
}

impl LinearController {
    /// All-zero controller (outputs 0) for inputs of `input_dim` values (`dim z + dim h`).
    pub fn new(input_dim: usize) -> Self {
        Self {
            input_dim,
            weights: vec![0.0; input_dim * ACTION_DIM],
            bias: vec![0.0; ACTION_DIM],
        }
    }

    /// Controller with weights uniform in `±1/sqrt(input_dim)` drawn from `seed`.
    pub fn random(input_dim: usize, seed: u64) -> Self {
        let mut c = Self::new(input_dim);
        let b = 1.0 / (input_dim.max(1) as f32).sqrt();
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        c.weights
            .iter_mut()
            .chain(c.bias.iter_mut())
            .for_each(|w| *w = rng.random_range(-b..b));
        c
    }

    /// A controller with the given flat parameters.
    pub fn from_params(input_dim: usize, params: &[f32]) -> Result<Self> {
        let mut c = Self::new(input_dim);
        c.set_params(params)?;
        Ok(c)
    }

    /// Number of parameters: `input_dim · 8 + 8`.
    pub fn num_params_for(input_dim: usize) -> usize {
        input_dim * ACTION_DIM + ACTION_DIM
    }

    /// Input size `dim z + dim h`.
    pub fn input_dim(&self) -> usize {
        self.input_dim
    }

    /// Number of parameters.
    pub fn num_params(&self) -> usize {
        Self::num_params_for(self.input_dim)
    }

    /// Parameters as one flat vector (layout in the type's docs).
    pub fn params(&self) -> Vec<f32> {
        let mut p = self.weights.clone();
        p.extend_from_slice(&self.bias);
        p
    }

    /// Replaces all parameters; errors (and changes nothing) on a wrong length or a
    /// non-finite value.
    pub fn set_params(&mut self, params: &[f32]) -> Result<()> {
        if params.len() != self.num_params() {
            return Err(WmError::ParamCount {
                expected: self.num_params(),
                got: params.len(),
            });
        }
        if params.iter().any(|v| !v.is_finite()) {
            return Err(WmError::Data(
                "controller parameters contain NaN or infinite values".into(),
            ));
        }
        let n = self.weights.len();
        self.weights.copy_from_slice(&params[..n]);
        self.bias.copy_from_slice(&params[n..]);
        Ok(())
    }

    /// Action for the concatenated input `[z, h]`, each value in [−1, 1].
    pub fn act(&self, input: &[f32]) -> Result<[f32; ACTION_DIM]> {
        if input.len() != self.input_dim {
            return Err(WmError::Data(format!(
                "controller input has {} values, expected {}",
                input.len(),
                self.input_dim
            )));
        }
        Ok(self.act_parts(input, &[]))
    }

    /// Action for `[z, h]` given as two slices (no concatenation): the first input-size
    /// values of `[z, h]` are read, missing ones count as 0 and the rest are not read.
    pub fn act_zh(&self, z: &[f32], h: &[f32]) -> [f32; ACTION_DIM] {
        self.act_parts(z, h)
    }

    fn act_parts(&self, a: &[f32], b: &[f32]) -> [f32; ACTION_DIM] {
        let mut out = [0f32; ACTION_DIM];
        let n = self.input_dim;
        for (o, (row, bias)) in out
            .iter_mut()
            .zip(self.weights.chunks_exact(n).zip(&self.bias))
        {
            let (ra, rb) = row.split_at(a.len().min(n));
            let s: f32 = ra.iter().zip(a).map(|(w, x)| w * x).sum::<f32>()
                + rb.iter().zip(b).map(|(w, x)| w * x).sum::<f32>();
            *o = (s + bias).tanh();
        }
        out
    }
}

/// Shape of the CNN controller on raw 64 × 64 × 3 pixels (study ablation 7).
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CnnControllerConfig {
    /// Input image side in pixels (default 64).
    pub image_size: usize,
    /// Output channels of the first convolution (default 8).
    pub conv1_channels: usize,
    /// Kernel side of the first convolution (default 5).
    pub conv1_kernel: usize,
    /// Stride of the first convolution (default 2).
    pub conv1_stride: usize,
    /// Max-pool window (and stride) after the first convolution (default 2).
    pub pool1: usize,
    /// Output channels of the second convolution (default 8).
    pub conv2_channels: usize,
    /// Kernel side of the second convolution, stride 1 (default 3).
    pub conv2_kernel: usize,
    /// Max-pool window (and stride) after the second convolution (default 2).
    pub pool2: usize,
}

impl Default for CnnControllerConfig {
    fn default() -> Self {
        Self {
            image_size: IMAGE_SIZE,
            conv1_channels: 8,
            conv1_kernel: 5,
            conv1_stride: 2,
            pool1: 2,
            conv2_channels: 8,
            conv2_kernel: 3,
            pool2: 2,
        }
    }
}

/// Derived sizes of a [`CnnControllerConfig`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct CnnDims {
    c1_out: usize,
    p1_out: usize,
    c2_out: usize,
    p2_out: usize,
    flat: usize,
}

impl CnnControllerConfig {
    fn dims(&self) -> Result<CnnDims> {
        let bad = || {
            WmError::Config(format!(
                "cnn controller: layer sizes do not fit a {0}×{0} image",
                self.image_size
            ))
        };
        if [
            self.conv1_channels,
            self.conv1_kernel,
            self.conv1_stride,
            self.pool1,
            self.conv2_channels,
            self.conv2_kernel,
            self.pool2,
        ]
        .contains(&0)
        {
            return Err(WmError::Config(
                "cnn controller: all sizes must be > 0".into(),
            ));
        }
        let c1 = self
            .image_size
            .checked_sub(self.conv1_kernel)
            .ok_or_else(bad)?
            / self.conv1_stride
            + 1;
        let p1 = c1 / self.pool1;
        let c2 = (p1.checked_sub(self.conv2_kernel).ok_or_else(bad)?) + 1;
        let p2 = c2 / self.pool2;
        if p2 == 0 {
            return Err(bad());
        }
        Ok(CnnDims {
            c1_out: c1,
            p1_out: p1,
            c2_out: c2,
            p2_out: p2,
            flat: self.conv2_channels * p2 * p2,
        })
    }

    /// Number of parameters of this shape (3 504 for the defaults: 608 + 584 + 2 312).
    pub fn num_params(&self) -> Result<usize> {
        let d = self.dims()?;
        let k1 = self.conv1_kernel * self.conv1_kernel * CHANNELS;
        let k2 = self.conv2_kernel * self.conv2_kernel * self.conv1_channels;
        Ok(self.conv1_channels * (k1 + 1)
            + self.conv2_channels * (k2 + 1)
            + ACTION_DIM * (d.flat + 1))
    }
}

/// Small CNN controller on raw pixels: conv(3→8, 5×5, stride 2) + ReLU + max-pool 2,
/// conv(8→8, 3×3) + ReLU + max-pool 2, linear to 8, tanh (defaults; see
/// [`CnnControllerConfig`]). 64 → 30 → 15 → 13 → 6 pixels, 288 features, 3 504 parameters.
///
/// Flat parameter layout: conv1 weights `[out][ky][kx][c]`, conv1 bias, conv2 weights
/// `[out][ky][kx][c]`, conv2 bias, linear weights `[8][features]` (features in CHW order),
/// linear bias.
#[derive(Clone, Debug, PartialEq)]
pub struct CnnController {
    config: CnnControllerConfig,
    dims: CnnDims,
    params: Vec<f32>,
    /// Conv weights transposed to `[ky][kx][c][out]`, so the inner loop runs over output
    /// channels (one SIMD vector for 8 channels); rebuilt by `set_params`.
    w1t: Vec<f32>,
    w2t: Vec<f32>,
}

impl CnnController {
    /// Controller with weights uniform in `±1/sqrt(fan_in)` drawn from `seed`.
    pub fn random(config: CnnControllerConfig, seed: u64) -> Result<Self> {
        let dims = config.dims()?;
        let n = config.num_params()?;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let k1 = config.conv1_kernel * config.conv1_kernel * CHANNELS;
        let k2 = config.conv2_kernel * config.conv2_kernel * config.conv1_channels;
        let mut params = Vec::with_capacity(n);
        for (count, fan_in) in [
            (config.conv1_channels * (k1 + 1), k1),
            (config.conv2_channels * (k2 + 1), k2),
            (ACTION_DIM * (dims.flat + 1), dims.flat),
        ] {
            let b = 1.0 / (fan_in as f32).sqrt();
            params.extend((0..count).map(|_| rng.random_range(-b..b)));
        }
        let mut c = Self {
            config,
            dims,
            params,
            w1t: Vec::new(),
            w2t: Vec::new(),
        };
        c.transpose_weights();
        Ok(c)
    }

    fn transpose_weights(&mut self) {
        let cfg = &self.config;
        let n_k1 = cfg.conv1_kernel * cfg.conv1_kernel * CHANNELS;
        let n_k2 = cfg.conv2_kernel * cfg.conv2_kernel * cfg.conv1_channels;
        let (c1, c2) = (cfg.conv1_channels, cfg.conv2_channels);
        let w1 = &self.params[..c1 * n_k1];
        let w2_start = c1 * n_k1 + c1;
        let w2 = &self.params[w2_start..w2_start + c2 * n_k2];
        let t = |w: &[f32], outs: usize, n: usize| {
            let mut out = vec![0f32; w.len()];
            for o in 0..outs {
                for p in 0..n {
                    out[p * outs + o] = w[o * n + p];
                }
            }
            out
        };
        self.w1t = t(w1, c1, n_k1);
        self.w2t = t(w2, c2, n_k2);
    }

    /// The configuration.
    pub fn config(&self) -> &CnnControllerConfig {
        &self.config
    }

    /// Number of parameters.
    pub fn num_params(&self) -> usize {
        self.params.len()
    }

    /// Parameters as one flat vector (layout in the type's docs).
    pub fn params(&self) -> Vec<f32> {
        self.params.clone()
    }

    /// Replaces all parameters; errors (and changes nothing) on a wrong length or a
    /// non-finite value.
    pub fn set_params(&mut self, params: &[f32]) -> Result<()> {
        if params.len() != self.params.len() {
            return Err(WmError::ParamCount {
                expected: self.params.len(),
                got: params.len(),
            });
        }
        if params.iter().any(|v| !v.is_finite()) {
            return Err(WmError::Data(
                "controller parameters contain NaN or infinite values".into(),
            ));
        }
        self.params.copy_from_slice(params);
        self.transpose_weights();
        Ok(())
    }

    /// Action for a u8 HWC image (`image_size² · 3` bytes), each value in [−1, 1].
    pub fn act(&self, image: &[u8]) -> Result<[f32; ACTION_DIM]> {
        let cfg = &self.config;
        let s = cfg.image_size;
        if image.len() != s * s * CHANNELS {
            return Err(WmError::Data(format!(
                "cnn controller input has {} bytes, expected {}",
                image.len(),
                s * s * CHANNELS
            )));
        }
        let d = self.dims;
        let (c1, k1, st1) = (cfg.conv1_channels, cfg.conv1_kernel, cfg.conv1_stride);
        let (c2, k2) = (cfg.conv2_channels, cfg.conv2_kernel);
        let n_k1 = k1 * k1 * CHANNELS;
        let n_k2 = k2 * k2 * c1;
        let (_, rest) = self.params.split_at(c1 * n_k1);
        let (b1, rest) = rest.split_at(c1);
        let (_, rest) = rest.split_at(c2 * n_k2);
        let (b2, rest) = rest.split_at(c2);
        let (wl, bl) = rest.split_at(ACTION_DIM * d.flat);

        // conv1 + ReLU, output HWC [c1_out][c1_out][c1].
        let mut a1 = vec![0f32; d.c1_out * d.c1_out * c1];
        let mut patch = vec![0f32; n_k1.max(n_k2)];
        for oy in 0..d.c1_out {
            for ox in 0..d.c1_out {
                let mut p = 0;
                for ky in 0..k1 {
                    let row = ((oy * st1 + ky) * s + ox * st1) * CHANNELS;
                    for v in &image[row..row + k1 * CHANNELS] {
                        patch[p] = *v as f32 * (1.0 / 255.0);
                        p += 1;
                    }
                }
                let out = &mut a1[(oy * d.c1_out + ox) * c1..][..c1];
                channel_mac(out, b1, &patch[..n_k1], &self.w1t);
            }
        }
        let p1 = max_pool_hwc(&a1, d.c1_out, c1, cfg.pool1, d.p1_out);
        // conv2 + ReLU, stride 1.
        let mut a2 = vec![0f32; d.c2_out * d.c2_out * c2];
        for oy in 0..d.c2_out {
            for ox in 0..d.c2_out {
                let mut p = 0;
                for ky in 0..k2 {
                    let row = ((oy + ky) * d.p1_out + ox) * c1;
                    patch[p..p + k2 * c1].copy_from_slice(&p1[row..row + k2 * c1]);
                    p += k2 * c1;
                }
                let out = &mut a2[(oy * d.c2_out + ox) * c2..][..c2];
                channel_mac(out, b2, &patch[..n_k2], &self.w2t);
            }
        }
        let p2 = max_pool_hwc(&a2, d.c2_out, c2, cfg.pool2, d.p2_out);
        // Features in CHW order for the linear layer.
        let mut feat = vec![0f32; d.flat];
        for y in 0..d.p2_out {
            for x in 0..d.p2_out {
                for c in 0..c2 {
                    feat[c * d.p2_out * d.p2_out + y * d.p2_out + x] =
                        p2[(y * d.p2_out + x) * c2 + c];
                }
            }
        }
        let mut out = [0f32; ACTION_DIM];
        for (o, (w, b)) in out.iter_mut().zip(wl.chunks_exact(d.flat).zip(bl)) {
            let acc: f32 = w.iter().zip(&feat).map(|(a, b)| a * b).sum();
            *o = (acc + b).tanh();
        }
        Ok(out)
    }
}

/// `out[o] = relu(bias[o] + Σ_p patch[p] · wt[p][o])` with the sum over `p` in order and the
/// inner loop over output channels (vectorisable); `wt` is `[patch][out]`.
fn channel_mac(out: &mut [f32], bias: &[f32], patch: &[f32], wt: &[f32]) {
    let n = out.len();
    out.copy_from_slice(bias);
    for (&x, row) in patch.iter().zip(wt.chunks_exact(n)) {
        for (o, &w) in out.iter_mut().zip(row) {
            *o += x * w;
        }
    }
    for o in out.iter_mut() {
        *o = o.max(0.0);
    }
}

/// Max-pool of an HWC map of side `side` and `ch` channels with window = stride = `pool`.
fn max_pool_hwc(input: &[f32], side: usize, ch: usize, pool: usize, out_side: usize) -> Vec<f32> {
    let mut out = vec![f32::NEG_INFINITY; out_side * out_side * ch];
    for oy in 0..out_side {
        for ox in 0..out_side {
            let o = &mut out[(oy * out_side + ox) * ch..][..ch];
            for py in 0..pool {
                for px in 0..pool {
                    let i = ((oy * pool + py) * side + ox * pool + px) * ch;
                    for (ov, iv) in o.iter_mut().zip(&input[i..i + ch]) {
                        *ov = ov.max(*iv);
                    }
                }
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::IMAGE_LEN;

    #[test]
    fn linear_params_round_trip_and_count() {
        let (z, h) = (32, 256);
        let c = LinearController::random(z + h, 3);
        assert_eq!(c.num_params(), (z + h) * 8 + 8);
        let p = c.params();
        assert_eq!(p.len(), c.num_params());
        let mut d = LinearController::new(z + h);
        assert_ne!(d, c);
        d.set_params(&p).unwrap();
        assert_eq!(d, c);
        assert_eq!(d.params(), p);
    }

    #[test]
    fn wrong_length_is_an_error_and_changes_nothing() {
        let mut c = LinearController::random(10, 1);
        let before = c.clone();
        let err = c.set_params(&[0.0; 87]).unwrap_err();
        assert!(
            matches!(
                err,
                WmError::ParamCount {
                    expected: 88,
                    got: 87
                }
            ),
            "{err}"
        );
        assert!(c.set_params(&[f32::NAN; 88]).is_err());
        assert_eq!(c, before);
        let mut cnn = CnnController::random(CnnControllerConfig::default(), 0).unwrap();
        assert!(cnn.set_params(&[0.0; 3]).is_err());
    }

    /// The flat layout the type documents (W row-major, 8 rows of `input_dim`, then b) is
    /// the one `act` reads: a vector written by hand, for the input [z, h] = [2, -1], gives
    /// the actions worked out by hand (pre-activations 0, ±atanh(1/2), ±20, 1/4).
    #[test]
    fn a_hand_written_parameter_vector_gives_the_hand_computed_action() {
        let atanh_half = 0.5 * 3f32.ln(); // tanh(atanh_half) = 1/2
        #[rustfmt::skip]
        let params = [
            // W: row r is action r's weights on (z, h).
            1.0, 2.0,     // 2 - 2 = 0
            1.0, 0.0,     // 2, + bias -2 = 0
            0.0, -1.0,    // 1, + bias atanh_half - 1
            0.25, 0.0,    // 0.5, + bias atanh_half - 0.5
            -0.25, 0.0,   // -0.5, + bias 0.5 - atanh_half
            10.0, 0.0,    // 20: saturated
            0.0, 20.0,    // -20: saturated
            0.0, 0.0,     // the bias alone
            // b
            0.0, -2.0, atanh_half - 1.0, atanh_half - 0.5, 0.5 - atanh_half, 0.0, 0.0, 0.25,
        ];
        let c = LinearController::from_params(2, &params).unwrap();
        assert_eq!(c.params(), params, "the flat vector round-trips");
        let a = c.act(&[2.0, -1.0]).unwrap();
        let expected = [0.0, 0.0, 0.5, 0.5, -0.5, 1.0, -1.0, 0.244_918_66];
        for (i, (got, want)) in a.iter().zip(expected).enumerate() {
            assert!(
                (got - want).abs() < 1e-6,
                "action {i}: {got} against {want}"
            );
        }
        assert_eq!(c.act_zh(&[2.0], &[-1.0]), a, "[z, h] as two slices");
        assert!(c.act(&[1.0]).is_err());
    }

    #[test]
    fn cnn_params_round_trip_and_every_one_counts() {
        let cfg = CnnControllerConfig::default();
        assert_eq!(
            cfg.num_params().unwrap(),
            3 * 8 * 25 + 8 + 8 * 8 * 9 + 8 + 8 * 288 + 8
        );
        let c = CnnController::random(cfg.clone(), 5).unwrap();
        assert_eq!(c.num_params(), 3504);
        let img: Vec<u8> = (0..IMAGE_LEN).map(|i| (i * 37 % 251) as u8).collect();
        let a = c.act(&img).unwrap();
        // The flat vector into a fresh controller: the same actions, bit for bit.
        let p = c.params();
        let mut d = CnnController::random(cfg, 6).unwrap();
        assert_ne!(d.act(&img).unwrap(), a, "another seed, another controller");
        d.set_params(&p).unwrap();
        assert_eq!(d.params(), p);
        assert_eq!(d.act(&img).unwrap(), a);
        // The last output bias moves the last action and no other.
        let mut q = p.clone();
        *q.last_mut().unwrap() += 0.5;
        d.set_params(&q).unwrap();
        let b = d.act(&img).unwrap();
        assert_eq!(b[..ACTION_DIM - 1], a[..ACTION_DIM - 1]);
        assert_ne!(b[ACTION_DIM - 1], a[ACTION_DIM - 1]);
        assert!(c.act(&img[1..]).is_err());
    }

    #[test]
    fn cnn_depends_on_the_image() {
        let c = CnnController::random(CnnControllerConfig::default(), 9).unwrap();
        let dark = vec![0u8; IMAGE_LEN];
        let mut bright = dark.clone();
        for (i, v) in bright.iter_mut().enumerate() {
            if (i / 3) % 64 < 32 {
                *v = 255;
            }
        }
        assert_ne!(c.act(&dark).unwrap(), c.act(&bright).unwrap());
    }
}
