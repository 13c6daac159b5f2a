//! V's encoder on the CPU without tensors: [`VaeEncoder`].
//!
//! Encoding is what the study does most with V: every frame of every rollout that C, M or
//! the report sees. burn's CPU backend converts a batch to NCHW and runs each convolution as
//! one product over the whole batch, whose im2col buffer (100 MB for 256 images at the
//! second layer) does not stay in cache. Here images stay channels-last (as they come from
//! the renderer), are cut into groups of [`GROUP`] images, and each group runs all four
//! convolutions (the host layers of [`crate::host::conv`], each in the calling thread:
//! im2col of the group's rows, one product, bias and ReLU) and the mean head as one task.
//! Groups do not depend on the thread count, so neither does any bit of the result. V's
//! training step (`train_step.rs`) runs the same layers over a whole batch.
//!
//! Side by side with PyTorch 2.15 on 2 cores (`clothwm bench models --threads 2` against
//! `bench/pytorch_reference.py --threads 2`, 256 images): 4 960–5 075 images/s against
//! 1 814–2 748 (1.8–2.8×); burn's module gave 1 250–1 565.

use super::Vae;
use crate::data::{IMAGE_LEN, IMAGE_SIZE, image_count};
use crate::host::conv::{ConvLayer, Dense, Threads};
use crate::{Result, WmError};
use rayon::prelude::*;

/// Images per task. Large enough that the products have hundreds of rows (the last layer
/// has 4 per image) and that packing the weights is paid once per group, small enough that a
/// group's buffers stay in the caches (≈ 3 MB at the second layer).
const GROUP: usize = 8;

/// Images per batch of [`VaeEncoder::Module`] (a GPU's batch).
const ENCODE_BATCH: usize = 256;

/// V's encoder to latent means, on host buffers (see the module documentation). Built once
/// from a VAE with [`Vae::encoder`] and reused for every batch.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct HostEncoder {
    /// The four convolutions.
    pub(super) convs: Vec<ConvLayer>,
    /// Mean head, reading the last feature map channels-last.
    pub(super) mu: Dense,
}

impl HostEncoder {
    /// The encoder's convolutions and mean head read from `vae`.
    pub(super) fn of(vae: &Vae) -> Result<Self> {
        let convs = [&vae.enc1, &vae.enc2, &vae.enc3, &vae.enc4]
            .into_iter()
            .map(ConvLayer::conv_of)
            .collect::<Result<Vec<_>>>()?;
        let mu = Dense::of(&vae.fc_mu, Some(feature_map(&convs)?))?;
        Ok(Self { convs, mu })
    }

    /// Latent dimension.
    pub fn latent_dim(&self) -> usize {
        self.mu.bias.len()
    }

    /// Encodes u8 HWC images (`N × 64 × 64 × 3`) to their latent means, `N × latent`
    /// row-major.
    pub fn encode_images(&self, images: &[u8]) -> Result<Vec<f32>> {
        let n = image_count(images)?;
        let l = self.latent_dim();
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
            x = conv.forward(&x, g, side, &mut cols, Threads::Caller);
            x.iter_mut().for_each(|v| *v = v.max(0.0));
            side = conv.out_side(side);
        }
        let mu = self.mu.forward(&x, Threads::Caller);
        out.copy_from_slice(&mu[..real * self.latent_dim()]);
    }
}

/// `(channels, side)` of the feature map that `convs` make of a 64 × 64 image.
pub(super) fn feature_map(convs: &[ConvLayer]) -> Result<(usize, usize)> {
    let mut side = IMAGE_SIZE;
    for conv in convs {
        if side < conv.k {
            return Err(WmError::Data(format!(
                "a {side} x {side} feature map is smaller than the next {k} x {k} kernel",
                k = conv.k
            )));
        }
        side = conv.out_side(side);
    }
    Ok((convs.last().map_or(0, |c| c.cout), side))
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
