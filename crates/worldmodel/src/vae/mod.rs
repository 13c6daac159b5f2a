//! V: the convolutional VAE of World Models (Ha & Schmidhuber; ctallec's PyTorch layout).
//!
//! Encoder: four 4 × 4 stride-2 convolutions (3→32→64→128→256 channels, ReLU), 64 → 31 → 14 →
//! 6 → 2 pixels, flattened to 1 024 values; two dense heads give the mean `mu` and the
//! log-variance `logvar` (= 2 · log σ) of a diagonal Gaussian over the latent.
//! Decoder: dense latent → 1 024 (ReLU), reshaped to 1 024 × 1 × 1, then four stride-2
//! transposed convolutions with kernels 5, 5, 6, 6 (1 024→128→64→32→3 channels, ReLU between,
//! sigmoid at the end), 1 → 5 → 13 → 30 → 64 pixels.
//! Loss per image: summed squared error over the 64 · 64 · 3 values + KL divergence to N(0, I).
//!
//! Files by role:
//! - this file: the burn module (initialisation, checkpoints, [`Vae::forward`] and
//!   [`vae_loss`], which run on GPUs and define what the CPU path computes), saving and
//!   loading;
//! - `encoder.rs`: V's encoder for rollouts ([`VaeEncoder`]): on the CPU the host layers of
//!   [`crate::host::conv`] ([`HostEncoder`]), elsewhere the module;
//! - `train_step.rs`: on the CPU, the training step (a hand-written forward and backward
//!   pass on the same host layers, weights and Adam's moments kept on the host) and the
//!   held-out loss;
//! - `train.rs`: the training ([`train_vae`]) in the shared loop of [`crate::train`]:
//!   batches, steps (`train_step.rs` on the CPU, burn's autodiff elsewhere) and evaluation.

use crate::checkpoint::{self, CheckpointInfo};
use crate::data::to_vec;
use crate::host::on_host;
use crate::init::{linear, torch_uniform};
use crate::{Result, WmError};
use burn::module::Module;
use burn::nn::Initializer;
use burn::nn::Linear;
use burn::nn::conv::{Conv2d, Conv2dConfig, ConvTranspose2d, ConvTranspose2dConfig};
use burn::tensor::activation::{relu, sigmoid};
use burn::tensor::{Device, Tensor, TensorData};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::path::Path;

mod encoder;
mod train;
pub(crate) mod train_step;

use crate::data::{IMAGE_LEN, IMAGE_SIZE, image_count, images_to_tensor, tensor_to_images};
pub use encoder::{HostEncoder, VaeEncoder};
pub(crate) use train::VaeSteps;
pub use train::{ImageSource, VaeMetrics, evaluate_vae, train_vae, train_vae_streaming};

/// Architecture id written into checkpoints.
pub const ARCHITECTURE: &str = "vae-conv64-v1";

/// Configuration of the VAE and its training. Defaults follow ctallec's `trainvae.py`.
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
    /// Rollouts read into memory at a time when V trains from rollouts on disk
    /// ([`train_vae_streaming`]): each epoch visits the rollouts in a shuffled order this
    /// many at a time and shuffles the images within them (default 64: about 80 MB of
    /// 100-step rollouts).
    pub stream_buffer: usize,
    /// Free bits of the KL term (Ha & Schmidhuber's `kl_tolerance`): each image's KL
    /// divergence counts as at least `kl_tolerance · latent_dim` nats, so the first that many
    /// nats of information about an image cost nothing and V can spend them on small things
    /// (the pickers) that cost little squared error. 0.5 in their World Models code; default
    /// 0, the plain KL of the study's VAE.
    pub kl_tolerance: f64,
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
            stream_buffer: 64,
            kl_tolerance: 0.0,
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
        if self.batch_size == 0 || self.eval_batch_size == 0 || self.stream_buffer == 0 {
            return bad("batch sizes and stream_buffer must be > 0");
        }
        if !(self.lr_decay_factor > 0.0 && self.lr_decay_factor <= 1.0) {
            return bad("lr_decay_factor must be in (0, 1]");
        }
        if !(0.0..1.0).contains(&self.test_fraction) {
            return bad("test_fraction must be in [0, 1)");
        }
        if !(self.kl_tolerance.is_finite() && self.kl_tolerance >= 0.0) {
            return bad("kl_tolerance must be finite and >= 0");
        }
        Ok(())
    }

    /// The least KL divergence an image counts with in the loss: `kl_tolerance · latent_dim`.
    pub fn kl_floor(&self) -> f64 {
        self.kl_tolerance * self.latent_dim as f64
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

    /// The training forward pass: encodes `images` `[B, 3, 64, 64]`, draws the latent by the
    /// reparameterisation `z = mu + exp(logvar / 2) · eps` from the standard-normal noise `eps`
    /// `[B, latent]` (drawn by the caller, who owns the random stream) and decodes it.
    /// Returns `(reconstruction, mu, logvar)`, what [`vae_loss`] takes. This is what V
    /// trains with on GPUs; on the CPU, training and the held-out loss run the same pass on
    /// host buffers (`train_step.rs`), which tests hold to this one's autodiff.
    pub fn forward(&self, images: Tensor<4>, eps: Tensor<2>) -> (Tensor<4>, Tensor<2>, Tensor<2>) {
        let (mu, logvar) = self.encode(images);
        let z = mu.clone() + logvar.clone().mul_scalar(0.5).exp() * eps;
        (self.decode(z), mu, logvar)
    }

    /// Encodes u8 HWC images (`N × 64 × 64 × 3`, as in `Rollout::observations`) to their
    /// latent means, `N × latent` row-major, in batches of `batch_size` on a GPU. On the CPU
    /// this is [`HostEncoder`], whose groups of images do not depend on `batch_size`; to
    /// encode many batches, build it once with [`Vae::encoder`].
    pub fn encode_images(&self, images: &[u8], batch_size: usize) -> Result<Vec<f32>> {
        if on_host(&self.device()) {
            return HostEncoder::of(self)?.encode_images(images);
        }
        self.encode_images_on_device(images, batch_size)
    }

    /// V's encoder for repeated use: host buffers on the CPU, this module on a GPU.
    pub fn encoder(&self) -> Result<VaeEncoder> {
        Ok(if on_host(&self.device()) {
            VaeEncoder::Host(HostEncoder::of(self)?)
        } else {
            VaeEncoder::Module(Box::new(self.clone()))
        })
    }

    /// [`Vae::encode_images`] through burn's tensors on this module's device.
    fn encode_images_on_device(&self, images: &[u8], batch_size: usize) -> Result<Vec<f32>> {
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
        self.encode_images(&rollout_images(rollout)?, batch_size)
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

/// A rollout's initial observation and its observations after each step, `(T + 1)` u8 HWC
/// images of 64 × 64.
fn rollout_images(rollout: &dataset::Rollout) -> Result<Vec<u8>> {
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
    Ok(images)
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

/// Per-image loss terms of a batch: `(total, reconstruction, kl)`, each a scalar tensor
/// averaged over the batch of per-image sums; each image's KL divergence counts as at least
/// `kl_floor` nats ([`VaeConfig::kl_floor`]; 0: the plain KL).
pub fn vae_loss(
    recon: Tensor<4>,
    target: Tensor<4>,
    mu: Tensor<2>,
    logvar: Tensor<2>,
    kl_floor: f64,
) -> (Tensor<1>, Tensor<1>, Tensor<1>) {
    let [b, _, _, _] = recon.dims();
    let inv_b = 1.0 / b as f64;
    let rec = (recon - target).square().sum().mul_scalar(inv_b);
    let per_image = (logvar.clone().add_scalar(1.0) - mu.square() - logvar.exp())
        .sum_dim(1)
        .mul_scalar(-0.5);
    let per_image = if kl_floor > 0.0 {
        per_image.clamp_min(kl_floor)
    } else {
        per_image
    };
    let kl = per_image.sum().mul_scalar(inv_b);
    (rec.clone() + kl.clone(), rec, kl)
}

/// Saves a trained VAE (weights + JSON sidecar) as `dir/name.safetensors` + `dir/name.json`.
pub fn save_vae(
    model: &Vae,
    dir: &Path,
    name: &str,
    config: &VaeConfig,
    metrics: Option<&VaeMetrics>,
) -> Result<()> {
    let arch = model.arch();
    checkpoint::save_trained(model, dir, name, ARCHITECTURE, &arch, config, metrics)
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
mod tests;
