//! V's encoder on the CPU without tensors: [`VaeEncoder`].
//!
//! Encoding is what the study does most with V: every frame of every rollout that C, M or
//! the report sees. burn's CPU backend converts a batch to NCHW and runs each convolution as
//! one product over the whole batch, whose im2col buffer (100 MB for 256 images at the
//! second layer) does not stay in cache. Here images stay channels-last (as they come from
//! the renderer), are cut into groups of [`GROUP`] images, and each group runs all four
//! convolutions (im2col of its own rows, one product each, bias and ReLU) and the mean head
//! as one task. Groups do not depend on the thread count, so neither does any bit of the
//! result; products go through `gemm` ([`crate::host`]).
//!
//! Side by side with PyTorch 2.15 on 2 cores (`clothwm bench models --threads 2` against
//! `bench/pytorch_reference.py --threads 2`, 256 images): 4 960–5 075 images/s against
//! 1 814–2 748 (1.8–2.8×); burn's module gave 1 250–1 565.

use super::Vae;
use crate::data::{IMAGE_LEN, IMAGE_SIZE, image_count, to_vec};
use crate::host::{matmul, rm};
use crate::{Result, WmError};
use burn::nn::conv::Conv2d;
use burn::tensor::Device;
use rayon::prelude::*;

/// Images per task. Large enough that the products have hundreds of rows (the last layer
/// has 4 per image) and that packing the weights is paid once per group, small enough that a
/// group's buffers stay in the caches (≈ 3 MB at the second layer).
const GROUP: usize = 8;

/// Images per batch of [`VaeEncoder::Module`] (a GPU's batch).
const ENCODE_BATCH: usize = 256;

/// Kernel side and stride of the encoder's convolutions.
const KERNEL: usize = 4;
const STRIDE: usize = 2;

/// One convolution as a product: weights `[(ky · 4 + kx) · C_in + c_in, C_out]`, the order
/// of a channels-last patch.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
struct HostConv {
    cin: usize,
    cout: usize,
    weight: Vec<f32>,
    bias: Vec<f32>,
}

impl HostConv {
    fn of(conv: &Conv2d) -> Result<Self> {
        let [cout, cin, kh, kw] = conv.weight.dims();
        if (kh, kw) != (KERNEL, KERNEL) {
            return Err(WmError::Data(format!(
                "the host encoder needs {KERNEL}x{KERNEL} kernels, got {kh}x{kw}"
            )));
        }
        let w = to_vec(conv.weight.val())?;
        let mut weight = vec![0.0f32; KERNEL * KERNEL * cin * cout];
        for co in 0..cout {
            for ci in 0..cin {
                for ky in 0..KERNEL {
                    for kx in 0..KERNEL {
                        let src = ((co * cin + ci) * KERNEL + ky) * KERNEL + kx;
                        weight[((ky * KERNEL + kx) * cin + ci) * cout + co] = w[src];
                    }
                }
            }
        }
        let bias = match &conv.bias {
            Some(b) => to_vec(b.val())?,
            None => vec![0.0; cout],
        };
        Ok(Self {
            cin,
            cout,
            weight,
            bias,
        })
    }

    /// Applies the convolution and ReLU to `g` channels-last images of side `side`; returns
    /// the `g` outputs channels-last and their side. `cols` is scratch for the patches.
    fn forward(&self, x: &[f32], g: usize, side: usize, cols: &mut Vec<f32>) -> (Vec<f32>, usize) {
        let out_side = (side - KERNEL) / STRIDE + 1;
        let (cin, patch) = (self.cin, KERNEL * KERNEL * self.cin);
        let rows = g * out_side * out_side;
        cols.resize(rows * patch, 0.0);
        // A patch is four runs of 4 · C_in contiguous values, one per kernel row.
        let run = KERNEL * cin;
        for (r, dst) in cols.chunks_exact_mut(patch).enumerate() {
            let (img, pix) = (r / (out_side * out_side), r % (out_side * out_side));
            let (oy, ox) = (pix / out_side, pix % out_side);
            for ky in 0..KERNEL {
                let src = ((img * side + oy * STRIDE + ky) * side + ox * STRIDE) * cin;
                dst[ky * run..(ky + 1) * run].copy_from_slice(&x[src..src + run]);
            }
        }
        let mut out: Vec<f32> = self.bias.repeat(rows);
        matmul(
            &mut out,
            (rows, self.cout, patch),
            rm(cols, patch),
            rm(&self.weight, self.cout),
            true,
            false,
        );
        out.iter_mut().for_each(|v| *v = v.max(0.0));
        (out, out_side)
    }
}

/// V's encoder to latent means, on host buffers (see the module documentation). Built once
/// from a VAE with [`Vae::encoder`] and reused for every batch.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct HostEncoder {
    convs: Vec<HostConv>,
    /// Mean head `[1024, L]`, rows in channels-last order of the last feature map.
    mu_weight: Vec<f32>,
    mu_bias: Vec<f32>,
    latent_dim: usize,
}

impl HostEncoder {
    pub(super) fn of(vae: &Vae) -> Result<Self> {
        let convs = [&vae.enc1, &vae.enc2, &vae.enc3, &vae.enc4]
            .into_iter()
            .map(HostConv::of)
            .collect::<Result<Vec<_>>>()?;
        let [flat, latent_dim] = vae.fc_mu.weight.dims();
        let w = to_vec(vae.fc_mu.weight.val())?;
        let channels = convs.last().map_or(0, |c| c.cout);
        let mut side = IMAGE_SIZE;
        for _ in &convs {
            side = (side - KERNEL) / STRIDE + 1;
        }
        if channels * side * side != flat {
            return Err(WmError::Data(format!(
                "the encoder gives {channels} x {side} x {side} features, its mean head takes {flat}"
            )));
        }
        // burn flattens channels-first (c, y, x); the host feature map is (y, x, c).
        let mut mu_weight = vec![0.0f32; flat * latent_dim];
        for c in 0..channels {
            for p in 0..side * side {
                let (src, dst) = (c * side * side + p, p * channels + c);
                mu_weight[dst * latent_dim..(dst + 1) * latent_dim]
                    .copy_from_slice(&w[src * latent_dim..(src + 1) * latent_dim]);
            }
        }
        let mu_bias = match &vae.fc_mu.bias {
            Some(b) => to_vec(b.val())?,
            None => vec![0.0; latent_dim],
        };
        Ok(Self {
            convs,
            mu_weight,
            mu_bias,
            latent_dim,
        })
    }

    /// Latent dimension.
    pub fn latent_dim(&self) -> usize {
        self.latent_dim
    }

    /// Encodes u8 HWC images (`N × 64 × 64 × 3`) to their latent means, `N × latent`
    /// row-major.
    pub fn encode_images(&self, images: &[u8]) -> Result<Vec<f32>> {
        let n = image_count(images)?;
        let l = self.latent_dim;
        let mut out = vec![0.0f32; n * l];
        out.par_chunks_mut(GROUP * l)
            .zip(images.par_chunks(GROUP * IMAGE_LEN))
            .for_each(|(out, images)| self.encode_group(images, out));
        Ok(out)
    }

    /// Encodes up to [`GROUP`] images into `out`. A partial group is padded with black
    /// images, so every product has the shape of a full group's: the matrix products block
    /// their sums by shape, and an image's latent then does not depend on how many images
    /// share its batch (the study's rollouts run together in one process or apart on MPI
    /// ranks, with the same result).
    fn encode_group(&self, images: &[u8], out: &mut [f32]) {
        let real = images.len() / IMAGE_LEN;
        let g = GROUP;
        let mut x: Vec<f32> = images.iter().map(|&v| v as f32 * (1.0 / 255.0)).collect();
        x.resize(g * IMAGE_LEN, 0.0);
        let mut side = IMAGE_SIZE;
        let mut cols = Vec::new();
        for conv in &self.convs {
            (x, side) = conv.forward(&x, g, side, &mut cols);
        }
        let flat = self.mu_weight.len() / self.latent_dim;
        let mut mu: Vec<f32> = self.mu_bias.repeat(g);
        matmul(
            &mut mu,
            (g, self.latent_dim, flat),
            rm(&x, flat),
            rm(&self.mu_weight, self.latent_dim),
            true,
            false,
        );
        out.copy_from_slice(&mu[..real * self.latent_dim]);
    }
}

/// V's encoder for rollouts: [`HostEncoder`] on the CPU, the burn module on other devices.
#[derive(Clone, Debug)]
pub enum VaeEncoder {
    /// Host buffers, on the CPU backend.
    Host(HostEncoder),
    /// The burn module, on a GPU.
    Module(Box<Vae>),
}

impl VaeEncoder {
    /// Latent dimension.
    pub fn latent_dim(&self) -> usize {
        match self {
            Self::Host(h) => h.latent_dim(),
            Self::Module(v) => v.latent_dim(),
        }
    }

    /// Encodes u8 HWC images to latent means, `N × latent` row-major.
    pub fn encode_images(&self, images: &[u8]) -> Result<Vec<f32>> {
        match self {
            Self::Host(h) => h.encode_images(images),
            Self::Module(v) => v.encode_images_on_device(images, ENCODE_BATCH),
        }
    }

    /// Latent means of a rollout's initial observation and of each observation after a
    /// step, as [`Vae::encode_rollout`].
    pub fn encode_rollout(&self, rollout: &dataset::Rollout) -> Result<Vec<f32>> {
        self.encode_images(&super::rollout_images(rollout)?)
    }
}

/// Whether `device` is burn's CPU backend, where the host encoder runs.
pub(super) fn on_host(device: &Device) -> bool {
    device.clone().inner() == Device::flex()
}
