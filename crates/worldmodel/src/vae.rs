//! V: the convolutional VAE of World Models (Ha & Schmidhuber; ctallec's PyTorch layout).
//!
//! Encoder: four 4 × 4 stride-2 convolutions (3→32→64→128→256 channels, ReLU), 64 → 31 → 14 →
//! 6 → 2 pixels, flattened to 1 024 values; two dense heads give the mean `mu` and the
//! log-variance `logvar` (= 2 · log σ) of a diagonal Gaussian over the latent.
//! Decoder: dense latent → 1 024 (ReLU), reshaped to 1 024 × 1 × 1, then four stride-2
//! transposed convolutions with kernels 5, 5, 6, 6 (1 024→128→64→32→3 channels, ReLU between,
//! sigmoid at the end), 1 → 5 → 13 → 30 → 64 pixels.
//! Loss per image: summed squared error over the 64 · 64 · 3 values + KL divergence to N(0, I).

use crate::adam::{AdamParams, HostAdam};
use crate::checkpoint::{self, CheckpointInfo, TrainState};
use crate::init::torch_uniform;
use crate::{EpochProgress, Result, WmError};
use burn::module::Module;
use burn::nn::conv::{Conv2d, Conv2dConfig, ConvTranspose2d, ConvTranspose2dConfig};
use burn::nn::{Initializer, Linear, LinearConfig};
use burn::optim::GradientsParams;
use burn::tensor::activation::{relu, sigmoid};
use burn::tensor::{Device, Tensor, TensorData};
use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::path::Path;
use std::time::Instant;

/// Side of the square input image in pixels (the architecture is built for 64).
pub const IMAGE_SIZE: usize = 64;
/// Colour channels of the input image.
pub const CHANNELS: usize = 3;
/// Values in one image: 64 · 64 · 3.
pub const IMAGE_LEN: usize = IMAGE_SIZE * IMAGE_SIZE * CHANNELS;
/// Architecture id written into checkpoints.
pub const ARCHITECTURE: &str = "vae-conv64-v1";

/// Configuration of the VAE and its training. Defaults follow SPEC §2 and ctallec's
/// `trainvae.py`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct VaeConfig {
    /// Latent dimension (default 32).
    pub latent_dim: usize,
    /// Adam learning rate at the start (default 1e-3).
    pub learning_rate: f64,
    /// Images per training batch (default 32).
    pub batch_size: usize,
    /// Maximum number of epochs (default 50).
    pub max_epochs: usize,
    /// Epochs without a new best test loss before the learning rate is multiplied by
    /// `lr_decay_factor` (default 5, as PyTorch's `ReduceLROnPlateau` in ctallec's code).
    pub plateau_patience: usize,
    /// Factor applied to the learning rate on a plateau (default 0.5: halving).
    pub lr_decay_factor: f64,
    /// Epochs without a new best test loss before training stops (default 30, ctallec).
    pub early_stop_patience: usize,
    /// Fraction of the images held out for the test split by [`holdout_split`]
    /// (default 0.1).
    pub test_fraction: f64,
    /// Randomly mirror training images left-right (default false).
    pub flip_augmentation: bool,
    /// Seed of weight initialisation, shuffling, augmentation and sampling (default 0).
    pub seed: u64,
    /// Continue from the checkpoint in the checkpoint directory when one exists (default
    /// false: start from scratch and overwrite it).
    pub resume: bool,
    /// Images per batch when encoding or evaluating (default 256).
    pub eval_batch_size: usize,
}

impl Default for VaeConfig {
    fn default() -> Self {
        Self {
            latent_dim: 32,
            learning_rate: 1e-3,
            batch_size: 32,
            max_epochs: 50,
            plateau_patience: 5,
            lr_decay_factor: 0.5,
            early_stop_patience: 30,
            test_fraction: 0.1,
            flip_augmentation: false,
            seed: 0,
            resume: false,
            eval_batch_size: 256,
        }
    }
}

impl VaeConfig {
    /// Checks every value is in range.
    pub fn validate(&self) -> Result<()> {
        let bad = |m: &str| Err(WmError::Config(format!("vae: {m}")));
        if self.latent_dim == 0 {
            return bad("latent_dim must be > 0");
        }
        if !(self.learning_rate.is_finite() && self.learning_rate > 0.0) {
            return bad("learning_rate must be finite and > 0");
        }
        if self.batch_size == 0 || self.eval_batch_size == 0 {
            return bad("batch sizes must be > 0");
        }
        if !(self.lr_decay_factor > 0.0 && self.lr_decay_factor <= 1.0) {
            return bad("lr_decay_factor must be in (0, 1]");
        }
        if !(0.0..1.0).contains(&self.test_fraction) {
            return bad("test_fraction must be in [0, 1)");
        }
        Ok(())
    }
}

/// Shape-defining part of the configuration, stored in checkpoints and compared on load.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct VaeArch {
    /// Latent dimension.
    pub latent_dim: usize,
    /// Input side in pixels.
    pub image_size: usize,
}

/// The VAE as a burn module.
#[derive(Module, Debug)]
pub struct Vae {
    enc1: Conv2d,
    enc2: Conv2d,
    enc3: Conv2d,
    enc4: Conv2d,
    fc_mu: Linear,
    fc_logvar: Linear,
    fc_dec: Linear,
    dec1: ConvTranspose2d,
    dec2: ConvTranspose2d,
    dec3: ConvTranspose2d,
    dec4: ConvTranspose2d,
}

fn conv(rng: &mut ChaCha8Rng, cin: usize, cout: usize, device: &Device) -> Conv2d {
    let mut c = Conv2dConfig::new([cin, cout], [4, 4])
        .with_stride([2, 2])
        .with_initializer(Initializer::Zeros)
        .init(device);
    let fan_in = cin * 16;
    c.weight = torch_uniform(rng, [cout, cin, 4, 4], fan_in, device);
    c.bias = Some(torch_uniform(rng, [cout], fan_in, device));
    c
}

fn deconv(
    rng: &mut ChaCha8Rng,
    cin: usize,
    cout: usize,
    k: usize,
    device: &Device,
) -> ConvTranspose2d {
    let mut c = ConvTranspose2dConfig::new([cin, cout], [k, k])
        .with_stride([2, 2])
        .with_initializer(Initializer::Zeros)
        .init(device);
    // PyTorch computes a transposed convolution's fan-in from weight dim 1 (output channels).
    let fan_in = cout * k * k;
    c.weight = torch_uniform(rng, [cin, cout, k, k], fan_in, device);
    c.bias = Some(torch_uniform(rng, [cout], fan_in, device));
    c
}

pub(crate) fn linear(rng: &mut ChaCha8Rng, din: usize, dout: usize, device: &Device) -> Linear {
    let mut l = LinearConfig::new(din, dout)
        .with_initializer(Initializer::Zeros)
        .init(device);
    l.weight = torch_uniform(rng, [din, dout], din, device);
    l.bias = Some(torch_uniform(rng, [dout], din, device));
    l
}

/// Flattened size of the encoder output (256 channels × 2 × 2).
const ENC_FLAT: usize = 1024;

impl Vae {
    /// A freshly initialised VAE (PyTorch-style uniform init drawn from `seed`).
    pub fn new(latent_dim: usize, seed: u64, device: &Device) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let r = &mut rng;
        Self {
            enc1: conv(r, 3, 32, device),
            enc2: conv(r, 32, 64, device),
            enc3: conv(r, 64, 128, device),
            enc4: conv(r, 128, 256, device),
            fc_mu: linear(r, ENC_FLAT, latent_dim, device),
            fc_logvar: linear(r, ENC_FLAT, latent_dim, device),
            fc_dec: linear(r, latent_dim, ENC_FLAT, device),
            dec1: deconv(r, ENC_FLAT, 128, 5, device),
            dec2: deconv(r, 128, 64, 5, device),
            dec3: deconv(r, 64, 32, 6, device),
            dec4: deconv(r, 32, 3, 6, device),
        }
    }

    /// Latent dimension.
    pub fn latent_dim(&self) -> usize {
        self.fc_mu.weight.dims()[1]
    }

    /// Shape-defining configuration (for checkpoints).
    pub fn arch(&self) -> VaeArch {
        VaeArch {
            latent_dim: self.latent_dim(),
            image_size: IMAGE_SIZE,
        }
    }

    /// Encodes images `[B, 3, 64, 64]` in [0, 1] to `(mu, logvar)`, each `[B, latent]`.
    pub fn encode(&self, images: Tensor<4>) -> (Tensor<2>, Tensor<2>) {
        let x = relu(self.enc1.forward(images));
        let x = relu(self.enc2.forward(x));
        let x = relu(self.enc3.forward(x));
        let x = relu(self.enc4.forward(x));
        let [b, _, _, _] = x.dims();
        let x = x.reshape([b, ENC_FLAT]);
        (self.fc_mu.forward(x.clone()), self.fc_logvar.forward(x))
    }

    /// Decodes latents `[B, latent]` to images `[B, 3, 64, 64]` in [0, 1].
    pub fn decode(&self, z: Tensor<2>) -> Tensor<4> {
        let x = relu(self.fc_dec.forward(z));
        let x = relu(dense_transposed_conv(&self.dec1, x));
        let x = relu(self.dec2.forward(x));
        let x = relu(self.dec3.forward(x));
        sigmoid(self.dec4.forward(x))
    }

    /// Encodes u8 HWC images (`N × 64 × 64 × 3`, as in `Rollout::observations`) to their
    /// latent means, `N × latent` row-major, in batches of `batch_size`.
    pub fn encode_images(&self, images: &[u8], batch_size: usize) -> Result<Vec<f32>> {
        let n = image_count(images)?;
        let device = self.device();
        let model = self.valid();
        let mut out = Vec::with_capacity(n * self.latent_dim());
        for start in (0..n).step_by(batch_size.max(1)) {
            let end = (start + batch_size.max(1)).min(n);
            let x = images_to_tensor(&images[start * IMAGE_LEN..end * IMAGE_LEN], None, &device);
            let (mu, _) = model.encode(x);
            out.extend(to_vec(mu)?);
        }
        Ok(out)
    }

    /// Decodes latents (`N × latent` row-major) to u8 HWC images.
    pub fn decode_latents(&self, z: &[f32]) -> Result<Vec<u8>> {
        let l = self.latent_dim();
        if l == 0 || !z.len().is_multiple_of(l) {
            return Err(WmError::Data(format!(
                "{} latent values are not a whole number of {l}-d latents",
                z.len()
            )));
        }
        let n = z.len() / l;
        let device = self.device();
        let t = Tensor::from_data(TensorData::new(z.to_vec(), [n, l]), &device);
        let y = to_vec(self.valid().decode(t))?;
        Ok(tensor_to_images(&y, n))
    }

    /// Latent means of a rollout's initial observation and of each observation after a step:
    /// `(T + 1) × latent`, the states [`crate::SequenceEpisode::from_states`] expects.
    pub fn encode_rollout(
        &self,
        rollout: &dataset::Rollout,
        batch_size: usize,
    ) -> Result<Vec<f32>> {
        if rollout.image_hw != [IMAGE_SIZE, IMAGE_SIZE] {
            return Err(WmError::Data(format!(
                "rollout images are {:?}, the VAE needs 64x64",
                rollout.image_hw
            )));
        }
        let mut images = Vec::with_capacity((rollout.len() + 1) * IMAGE_LEN);
        images.extend_from_slice(&rollout.initial_observation);
        images.extend_from_slice(&rollout.observations);
        if images.len() != (rollout.len() + 1) * IMAGE_LEN {
            return Err(WmError::Data(
                "rollout observations do not match its length".into(),
            ));
        }
        self.encode_images(&images, batch_size)
    }

    /// Reconstructs u8 HWC images through the latent mean: returns u8 HWC images.
    pub fn reconstruct_images(&self, images: &[u8]) -> Result<Vec<u8>> {
        let n = image_count(images)?;
        let device = self.device();
        let model = self.valid();
        let x = images_to_tensor(images, None, &device);
        let (mu, _) = model.encode(x);
        let y = to_vec(model.decode(mu))?;
        Ok(tensor_to_images(&y, n))
    }

    fn device(&self) -> Device {
        self.fc_mu.weight.device()
    }
}

/// A stride-2 transposed convolution applied to a 1 × 1 input is a dense layer: output
/// `[b, co, ky, kx] = Σ_ci x[b, ci] · W[ci, co, ky, kx] + bias[co]`. This computes it as one
/// matmul with the convolution's own weights (same parameters and checkpoint layout as
/// `dec1`), which burn-flex runs about an order of magnitude faster than its generic
/// transposed convolution for this shape. `x` is `[B, C_in]`; returns `[B, C_out, k, k]`.
fn dense_transposed_conv(conv: &ConvTranspose2d, x: Tensor<2>) -> Tensor<4> {
    let [b, _] = x.dims();
    let [cin, cout, kh, kw] = conv.weight.dims();
    let y = x.matmul(conv.weight.val().reshape([cin, cout * kh * kw]));
    let y = y.reshape([b, cout, kh, kw]);
    match &conv.bias {
        Some(bias) => y + bias.val().reshape([1, cout, 1, 1]),
        None => y,
    }
}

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
    let n = images.len() / IMAGE_LEN;
    let mut data = vec![0f32; n * IMAGE_LEN];
    const S: usize = IMAGE_SIZE;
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
                        dst[c * S * S + y * S + x] = src[s + c] as f32 * (1.0 / 255.0);
                    }
                }
            }
        });
    Tensor::from_data(TensorData::new(data, [n, CHANNELS, S, S]), device)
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

/// Per-image loss terms of a batch: `(total, reconstruction, kl)`, each a scalar tensor
/// averaged over the batch of per-image sums.
pub fn vae_loss(
    recon: Tensor<4>,
    target: Tensor<4>,
    mu: Tensor<2>,
    logvar: Tensor<2>,
) -> (Tensor<1>, Tensor<1>, Tensor<1>) {
    let [b, _, _, _] = recon.dims();
    let inv_b = 1.0 / b as f64;
    let rec = (recon - target).square().sum().mul_scalar(inv_b);
    let kl = (logvar.clone().add_scalar(1.0) - mu.square() - logvar.exp())
        .sum()
        .mul_scalar(-0.5 * inv_b);
    (rec.clone() + kl.clone(), rec, kl)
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

/// Result of [`train_vae`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct VaeMetrics {
    /// Mean training loss per image in the last epoch run (squared error + KL).
    pub train_loss: f64,
    /// Best held-out loss per image (the returned model's).
    pub test_loss: f64,
    /// Reconstruction part (summed squared error per image) of `test_loss`.
    pub test_recon: f64,
    /// KL part of `test_loss`.
    pub test_kl: f64,
    /// Epochs run in total, including those before a resume.
    pub epochs: usize,
    /// Epoch (from 1) that gave the best test loss.
    pub best_epoch: usize,
    /// Training throughput over this run, images per second (forward + backward + update).
    pub images_per_s: f64,
    /// Learning rate at the end.
    pub final_learning_rate: f64,
    /// Per-epoch mean training loss, in order.
    pub train_loss_history: Vec<f64>,
    /// Per-epoch test loss, in order.
    pub test_loss_history: Vec<f64>,
    /// Epoch the run resumed from (0 when it started from scratch).
    pub resumed_from_epoch: usize,
}

fn standard_normal(rng: &mut ChaCha8Rng, n: usize) -> Vec<f32> {
    (0..n).map(|_| StandardNormal.sample(rng)).collect()
}

/// Evaluates the mean per-image loss `(total, recon, kl)` on `images`, with sampling noise
/// drawn from `seed` (so the value is reproducible).
pub fn evaluate_vae(
    model: &Vae,
    images: &[u8],
    batch_size: usize,
    seed: u64,
) -> Result<(f64, f64, f64)> {
    let n = image_count(images)?;
    if n == 0 {
        return Err(WmError::Data("no images to evaluate".into()));
    }
    let device = model.device();
    let model = model.valid();
    let latent = model.latent_dim();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (mut tot, mut rec, mut kl) = (0.0, 0.0, 0.0);
    for start in (0..n).step_by(batch_size.max(1)) {
        let end = (start + batch_size.max(1)).min(n);
        let b = end - start;
        let x = images_to_tensor(&images[start * IMAGE_LEN..end * IMAGE_LEN], None, &device);
        let (mu, logvar) = model.encode(x.clone());
        let eps = Tensor::from_data(
            TensorData::new(standard_normal(&mut rng, b * latent), [b, latent]),
            &device,
        );
        let z = mu.clone() + logvar.clone().mul_scalar(0.5).exp() * eps;
        let (t, r, k) = vae_loss(model.decode(z), x, mu, logvar);
        let w = b as f64;
        tot += t.into_scalar::<f32>() as f64 * w;
        rec += r.into_scalar::<f32>() as f64 * w;
        kl += k.into_scalar::<f32>() as f64 * w;
    }
    let n = n as f64;
    Ok((tot / n, rec / n, kl / n))
}

/// Trains a VAE on u8 HWC images (`N × 64 × 64 × 3`), early-stopping on `test_images`.
///
/// Calls `progress` after every epoch. With a `checkpoint_dir`, writes the latest state
/// (`vae_last.*`: weights, Adam state, epoch, learning rate, best loss, plateau counters) after
/// every epoch and the best model (`vae.safetensors` + `vae.json`) whenever the test loss
/// improves; with `config.resume` it continues from `vae_last.*` when present. Returns the
/// model with the best test loss (on `device`, without autodiff) and its metrics.
pub fn train_vae(
    config: &VaeConfig,
    train_images: &[u8],
    test_images: &[u8],
    device: &Device,
    progress: &mut dyn FnMut(&EpochProgress),
    checkpoint_dir: Option<&Path>,
) -> Result<(Vae, VaeMetrics)> {
    config.validate()?;
    let n_train = image_count(train_images)?;
    let n_test = image_count(test_images)?;
    if n_train == 0 || n_test == 0 {
        return Err(WmError::Data(format!(
            "vae training needs train and test images (got {n_train} and {n_test})"
        )));
    }
    let ad_device = device.clone().autodiff();
    let mut model = Vae::new(config.latent_dim, config.seed, &ad_device);
    let mut optim = HostAdam::new(AdamParams::default());
    let mut state = TrainState::new(config.learning_rate);
    let mut best: Option<Vae> = None;
    let mut history = (Vec::new(), Vec::new());
    let config_json = serde_json::to_value(config).unwrap_or_default();

    if config.resume
        && let Some(dir) = checkpoint_dir
        && checkpoint::exists(dir, "vae_last")
    {
        let (m, info) =
            checkpoint::load_module(model, dir, "vae_last", ARCHITECTURE, &arch_json(config))?;
        model = m;
        optim = HostAdam::load(AdamParams::default(), &model, dir, "vae_last")?;
        state = info.train_state.clone().unwrap_or(state);
        if let Some(h) = info
            .metrics
            .get("train_loss_history")
            .and_then(|v| serde_json::from_value(v.clone()).ok())
        {
            history.0 = h;
        }
        if let Some(h) = info
            .metrics
            .get("test_loss_history")
            .and_then(|v| serde_json::from_value(v.clone()).ok())
        {
            history.1 = h;
        }
        if checkpoint::exists(dir, "vae") {
            let (b, _) = checkpoint::load_module(
                Vae::new(config.latent_dim, config.seed, device),
                dir,
                "vae",
                ARCHITECTURE,
                &arch_json(config),
            )?;
            best = Some(b);
        }
    }
    let resumed_from = state.epoch;

    let mut order: Vec<usize> = Vec::with_capacity(n_train);
    let latent = config.latent_dim;
    let mut trained_images = 0usize;
    let mut train_time_s = 0.0;
    let mut last_train_loss = f64::NAN;
    let mut best_terms = (f64::NAN, f64::NAN);
    let mut batch_buf = Vec::with_capacity(config.batch_size * IMAGE_LEN);

    while state.epoch < config.max_epochs
        && state.epochs_since_best < config.early_stop_patience.max(1)
    {
        let t0 = Instant::now();
        // Seeded per epoch, so a resumed run draws exactly what an uninterrupted one would.
        let mut rng = ChaCha8Rng::seed_from_u64(epoch_seed(config.seed, state.epoch));
        order.clear();
        order.extend(0..n_train);
        order.shuffle(&mut rng);
        let mut sum_loss = 0.0;
        for chunk in order.chunks(config.batch_size) {
            let b = chunk.len();
            batch_buf.clear();
            for &i in chunk {
                batch_buf.extend_from_slice(&train_images[i * IMAGE_LEN..(i + 1) * IMAGE_LEN]);
            }
            let flips: Option<Vec<bool>> = config.flip_augmentation.then(|| {
                (0..b)
                    .map(|_| rand::RngExt::random_bool(&mut rng, 0.5))
                    .collect()
            });
            let x = images_to_tensor(&batch_buf, flips.as_deref(), &ad_device);
            let eps = Tensor::from_data(
                TensorData::new(standard_normal(&mut rng, b * latent), [b, latent]),
                &ad_device,
            );
            let (mu, logvar) = model.encode(x.clone());
            let z = mu.clone() + logvar.clone().mul_scalar(0.5).exp() * eps;
            let (loss, _, _) = vae_loss(model.decode(z), x, mu, logvar);
            let value = loss.clone().into_scalar::<f32>() as f64;
            if !value.is_finite() {
                return Err(WmError::Diverged(format!(
                    "vae loss {value} in epoch {}",
                    state.epoch + 1
                )));
            }
            sum_loss += value * b as f64;
            let grads = GradientsParams::from_grads(loss.backward(), &model);
            model = optim.step(state.learning_rate, model, grads)?;
        }
        let epoch_train_s = t0.elapsed().as_secs_f64();
        train_time_s += epoch_train_s;
        trained_images += n_train;
        state.epoch += 1;
        last_train_loss = sum_loss / n_train as f64;
        let eval_seed = config.seed ^ 0xE7A1_0000 ^ state.epoch as u64;
        let (test_loss, test_rec, test_kl) =
            evaluate_vae(&model, test_images, config.eval_batch_size, eval_seed)?;
        history.0.push(last_train_loss);
        history.1.push(test_loss);
        let lr_used = state.learning_rate;
        let improved = state.record(test_loss, config.plateau_patience, config.lr_decay_factor);
        if improved || best.is_none() {
            best = Some(model.valid());
            best_terms = (test_rec, test_kl);
        }
        let metrics = VaeMetrics {
            train_loss: last_train_loss,
            test_loss: state.best_loss,
            test_recon: best_terms.0,
            test_kl: best_terms.1,
            epochs: state.epoch,
            best_epoch: state.best_epoch,
            images_per_s: trained_images as f64 / train_time_s.max(1e-9),
            final_learning_rate: state.learning_rate,
            train_loss_history: history.0.clone(),
            test_loss_history: history.1.clone(),
            resumed_from_epoch: resumed_from,
        };
        if let Some(dir) = checkpoint_dir {
            let metrics_json = serde_json::to_value(&metrics).unwrap_or_default();
            if improved && let Some(b) = &best {
                let info = CheckpointInfo::new(
                    ARCHITECTURE,
                    arch_json(config),
                    config_json.clone(),
                    metrics_json.clone(),
                    b,
                );
                checkpoint::save_module(b, dir, "vae", &info)?;
            }
            let mut info = CheckpointInfo::new(
                ARCHITECTURE,
                arch_json(config),
                config_json.clone(),
                metrics_json,
                &model,
            );
            info.train_state = Some(state.clone());
            checkpoint::save_module(&model, dir, "vae_last", &info)?;
            optim.save(&model, dir, "vae_last")?;
        }
        progress(&EpochProgress {
            epoch: state.epoch,
            max_epochs: config.max_epochs,
            train_loss: last_train_loss,
            test_loss,
            learning_rate: lr_used,
            epoch_s: t0.elapsed().as_secs_f64(),
        });
    }
    let best = best.unwrap_or_else(|| model.valid());
    let best = best.to_device(device);
    let metrics = VaeMetrics {
        train_loss: last_train_loss,
        test_loss: state.best_loss,
        test_recon: best_terms.0,
        test_kl: best_terms.1,
        epochs: state.epoch,
        best_epoch: state.best_epoch,
        images_per_s: trained_images as f64 / train_time_s.max(1e-9),
        final_learning_rate: state.learning_rate,
        train_loss_history: history.0,
        test_loss_history: history.1,
        resumed_from_epoch: resumed_from,
    };
    Ok((best, metrics))
}

/// Seed of the shuffling / noise stream of an epoch.
pub(crate) fn epoch_seed(seed: u64, epoch: usize) -> u64 {
    seed ^ (0x9E37_79B9_7F4A_7C15u64.wrapping_mul(epoch as u64 + 1))
}

fn arch_json(config: &VaeConfig) -> serde_json::Value {
    serde_json::to_value(VaeArch {
        latent_dim: config.latent_dim,
        image_size: IMAGE_SIZE,
    })
    .unwrap_or_default()
}

/// Saves a trained VAE (weights + JSON sidecar) as `dir/name.safetensors` + `dir/name.json`.
pub fn save_vae(
    model: &Vae,
    dir: &Path,
    name: &str,
    config: &VaeConfig,
    metrics: Option<&VaeMetrics>,
) -> Result<()> {
    let arch = serde_json::to_value(model.arch()).unwrap_or_default();
    let info = CheckpointInfo::new(
        ARCHITECTURE,
        arch,
        serde_json::to_value(config).unwrap_or_default(),
        metrics
            .and_then(|m| serde_json::to_value(m).ok())
            .unwrap_or_default(),
        model,
    );
    checkpoint::save_module(model, dir, name, &info)
}

/// Loads a VAE saved by [`train_vae`] or [`save_vae`]. With `expected_latent_dim` the
/// checkpoint must have that latent size; without, the size comes from the sidecar. Errors
/// name the file and the mismatch when the checkpoint is of another architecture.
pub fn load_vae(
    dir: &Path,
    name: &str,
    expected_latent_dim: Option<usize>,
    device: &Device,
) -> Result<(Vae, CheckpointInfo)> {
    let info = checkpoint::read_info(dir, name)?;
    checkpoint::check_architecture(&info, dir, name, ARCHITECTURE)?;
    let from_file: VaeArch = serde_json::from_value(info.arch.clone()).map_err(|e| {
        WmError::checkpoint(
            checkpoint::info_path(dir, name),
            format!("bad vae arch: {e}"),
        )
    })?;
    let arch = VaeArch {
        latent_dim: expected_latent_dim.unwrap_or(from_file.latent_dim),
        image_size: IMAGE_SIZE,
    };
    let model = Vae::new(arch.latent_dim, 0, device);
    let expected = serde_json::to_value(&arch).unwrap_or_default();
    checkpoint::load_module(model, dir, name, ARCHITECTURE, &expected)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bench::synthetic_images;

    fn tiny_config() -> VaeConfig {
        VaeConfig {
            batch_size: 16,
            max_epochs: 3,
            seed: 11,
            ..VaeConfig::default()
        }
    }

    fn recon_error(model: &Vae, images: &[u8]) -> f64 {
        let rec = model.reconstruct_images(images).unwrap();
        rec.iter()
            .zip(images)
            .map(|(a, b)| (*a as f64 - *b as f64).powi(2))
            .sum::<f64>()
            / images.len() as f64
    }

    #[test]
    fn shapes_and_output_range() {
        let device = Device::flex();
        let vae = Vae::new(32, 0, &device);
        let x = images_to_tensor(&synthetic_images(2, 1), None, &device);
        let (mu, logvar) = vae.encode(x);
        assert_eq!(mu.dims(), [2, 32]);
        assert_eq!(logvar.dims(), [2, 32]);
        let y = vae.decode(mu);
        assert_eq!(y.dims(), [2, 3, 64, 64]);
        let v = to_vec(y).unwrap();
        assert!(v.iter().all(|p| (0.0..=1.0).contains(p)));
        let latents = vae.encode_images(&synthetic_images(3, 2), 2).unwrap();
        assert_eq!(latents.len(), 3 * 32);
        let imgs = synthetic_images(3, 2);
        let mut rollout = dataset::Rollout {
            initial_observation: imgs[..IMAGE_LEN].to_vec(),
            observations: imgs[IMAGE_LEN..].to_vec(),
            image_hw: [64, 64],
            rewards: vec![0.0; 2],
            ..Default::default()
        };
        assert_eq!(vae.encode_rollout(&rollout, 2).unwrap(), latents);
        rollout.image_hw = [32, 32];
        assert!(vae.encode_rollout(&rollout, 2).is_err());
        assert!(vae.encode_images(&[0u8; 100], 2).is_err());
    }

    #[test]
    fn dense_path_equals_the_transposed_convolution() {
        let device = Device::flex();
        let vae = Vae::new(8, 3, &device);
        let x: Vec<f32> = (0..2 * ENC_FLAT)
            .map(|i| ((i * 7) as f32 * 0.01).sin())
            .collect();
        let x = Tensor::<2>::from_data(TensorData::new(x, [2, ENC_FLAT]), &device);
        let reference = to_vec(vae.dec1.forward(x.clone().reshape([2, ENC_FLAT, 1, 1]))).unwrap();
        let dense = dense_transposed_conv(&vae.dec1, x);
        assert_eq!(dense.dims(), [2, 128, 5, 5]);
        for (a, b) in to_vec(dense).unwrap().iter().zip(&reference) {
            assert!((a - b).abs() < 1e-4, "{a} vs {b}");
        }
    }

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
    fn training_reduces_loss_and_reconstruction_error() {
        let device = Device::flex();
        let train = synthetic_images(128, 1);
        let test = synthetic_images(16, 2);
        let config = VaeConfig {
            max_epochs: 4,
            ..tiny_config()
        };
        let before = recon_error(&Vae::new(32, config.seed, &device), &test);
        let mut epochs_seen = Vec::new();
        let (model, m) = train_vae(
            &config,
            &train,
            &test,
            &device,
            &mut |p| epochs_seen.push(p.epoch),
            None,
        )
        .unwrap();
        assert_eq!(epochs_seen, vec![1, 2, 3, 4]);
        assert_eq!(m.epochs, 4);
        let (first, last) = (
            m.train_loss_history[0],
            *m.train_loss_history.last().unwrap(),
        );
        assert!(last < 0.8 * first, "train loss {first} -> {last}");
        assert!(
            m.test_loss < m.test_loss_history[0],
            "{:?}",
            m.test_loss_history
        );
        let after = recon_error(&model, &test);
        assert!(
            after < 0.7 * before,
            "reconstruction MSE {before} -> {after}"
        );
        assert!(m.images_per_s > 0.0);
    }

    #[test]
    fn same_seed_same_weights_and_losses_whatever_the_thread_count() {
        let device = Device::flex();
        let x = images_to_tensor(&synthetic_images(2, 5), None, &device);
        let a = to_vec(Vae::new(32, 4, &device).encode(x.clone()).0).unwrap();
        let b = to_vec(Vae::new(32, 4, &device).encode(x.clone()).0).unwrap();
        let c = to_vec(Vae::new(32, 5, &device).encode(x).0).unwrap();
        assert_eq!(a, b);
        assert_ne!(a, c);

        let train = synthetic_images(32, 1);
        let test = synthetic_images(8, 2);
        let config = VaeConfig {
            max_epochs: 2,
            flip_augmentation: true,
            ..tiny_config()
        };
        let run = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            pool.install(|| {
                train_vae(&config, &train, &test, &device, &mut |_| {}, None)
                    .unwrap()
                    .1
            })
        };
        let one = run(1);
        let two = run(2);
        let again = run(2);
        assert_eq!(two.train_loss_history, again.train_loss_history);
        assert_eq!(two.test_loss_history, again.test_loss_history);
        assert_eq!(
            one.train_loss_history, two.train_loss_history,
            "1 vs 2 threads"
        );
    }

    #[test]
    fn checkpoint_round_trip_and_mismatch_errors() {
        let device = Device::flex();
        let dir = std::env::temp_dir().join(format!("wm-vae-ckpt-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let config = VaeConfig::default();
        let vae = Vae::new(32, 9, &device);
        save_vae(&vae, &dir, "v", &config, None).unwrap();
        let img = synthetic_images(2, 7);
        let (loaded, info) = load_vae(&dir, "v", Some(32), &device).unwrap();
        assert_eq!(info.architecture, ARCHITECTURE);
        assert_eq!(
            info.tensors.get("enc1.weight"),
            Some(&vec![32, 3, 4, 4]),
            "{:?}",
            info.tensors.keys()
        );
        assert_eq!(
            info.tensors.get("dec1.weight"),
            Some(&vec![1024, 128, 5, 5])
        );
        assert_eq!(info.tensors.len(), 22);
        assert_eq!(
            vae.encode_images(&img, 2).unwrap(),
            loaded.encode_images(&img, 2).unwrap()
        );
        assert_eq!(
            vae.reconstruct_images(&img).unwrap(),
            loaded.reconstruct_images(&img).unwrap()
        );

        // A latent-16 VAE cannot be loaded as a latent-32 one.
        let small = Vae::new(16, 9, &device);
        save_vae(
            &small,
            &dir,
            "small",
            &VaeConfig {
                latent_dim: 16,
                ..config.clone()
            },
            None,
        )
        .unwrap();
        let err = load_vae(&dir, "small", Some(32), &device)
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("small.safetensors") && err.contains("latent_dim"),
            "{err}"
        );
        // Without an expectation it loads with the file's own size.
        assert_eq!(
            load_vae(&dir, "small", None, &device)
                .unwrap()
                .0
                .latent_dim(),
            16
        );

        // A truncated weights file is an error, not a panic.
        let w = checkpoint::weights_path(&dir, "v");
        let bytes = std::fs::read(&w).unwrap();
        std::fs::write(&w, &bytes[..bytes.len() / 2]).unwrap();
        let err = load_vae(&dir, "v", Some(32), &device)
            .unwrap_err()
            .to_string();
        assert!(err.contains("v.safetensors"), "{err}");

        // Missing file and missing directory.
        let err = load_vae(&dir, "nope", None, &device)
            .unwrap_err()
            .to_string();
        assert!(err.contains("nope.json"), "{err}");
        let err = load_vae(&dir.join("absent"), "v", None, &device)
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("absent") && err.contains("does not exist"),
            "{err}"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn resume_continues_exactly_where_it_stopped() {
        let device = Device::flex();
        let dir = std::env::temp_dir().join(format!("wm-vae-resume-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let train = synthetic_images(32, 1);
        let test = synthetic_images(8, 2);
        let full = VaeConfig {
            max_epochs: 3,
            ..tiny_config()
        };
        let (_, straight) = train_vae(&full, &train, &test, &device, &mut |_| {}, None).unwrap();
        let first = VaeConfig {
            max_epochs: 2,
            ..full.clone()
        };
        train_vae(&first, &train, &test, &device, &mut |_| {}, Some(&dir)).unwrap();
        assert!(checkpoint::exists(&dir, "vae") && checkpoint::exists(&dir, "vae_last"));
        let resumed_cfg = VaeConfig {
            resume: true,
            ..full
        };
        let (_, resumed) = train_vae(
            &resumed_cfg,
            &train,
            &test,
            &device,
            &mut |_| {},
            Some(&dir),
        )
        .unwrap();
        assert_eq!(resumed.resumed_from_epoch, 2);
        assert_eq!(resumed.epochs, 3);
        assert_eq!(resumed.train_loss_history.len(), 3);
        // Weights, Adam state and the random streams are all restored, so the third epoch
        // matches the uninterrupted run.
        let (a, b) = (
            straight.train_loss_history[2],
            resumed.train_loss_history[2],
        );
        assert!(
            (a - b).abs() <= 1e-6 * a.abs(),
            "epoch 3: straight {a}, resumed {b}"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn config_validation_and_unknown_fields() {
        assert!(
            VaeConfig {
                batch_size: 0,
                ..VaeConfig::default()
            }
            .validate()
            .is_err()
        );
        assert!(
            VaeConfig {
                learning_rate: f64::NAN,
                ..VaeConfig::default()
            }
            .validate()
            .is_err()
        );
        assert!(serde_json::from_str::<VaeConfig>(r#"{"latent": 3}"#).is_err());
        let c: VaeConfig = serde_json::from_str(r#"{"latent_dim": 16}"#).unwrap();
        assert_eq!(c.latent_dim, 16);
        assert_eq!(c.batch_size, 32);
        let device = Device::flex();
        let err = train_vae(
            &VaeConfig::default(),
            &[],
            &synthetic_images(1, 0),
            &device,
            &mut |_| {},
            None,
        );
        assert!(err.is_err());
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
}
