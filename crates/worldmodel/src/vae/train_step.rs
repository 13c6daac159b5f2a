//! V's training step on the CPU as one hand-written forward and backward pass over a batch,
//! on host buffers ([`loss_and_grads`]), and V's held-out loss on the CPU: the same forward
//! pass and loss without the backward pass ([`loss`]).
//!
//! burn's CPU backend runs each convolution channels-first with its own im2col and, for the
//! backward pass, several more passes over tensors the size of the batch; about two thirds
//! of a step went to the backward pass. Here every layer is one of the host layers of
//! [`crate::host::conv`] (those V's encoder runs), over the whole batch on rayon's threads:
//! one matrix product per layer plus a gather or scatter of patches. The result does not
//! depend on the thread count (tested), and it agrees with burn's autodiff of
//! [`Vae::forward`] and [`vae_loss`](super::vae_loss) to rounding (tested).
//!
//! Side by side with PyTorch 2.15 on 2 cores (`clothwm bench models --threads 2` against
//! `bench/pytorch_reference.py --threads 2`, batch 32, Adam included): 350–357 images/s
//! against 267–306 (1.14–1.34×); burn's autodiff gave 184–191. [`HostTrainer`] keeps the
//! weights and Adam's moments in this layout across steps; copying them out of and back
//! into burn's module every step held it at 257–271.

use super::Vae;
use super::encoder::{HostEncoder, feature_map};
use crate::Result;
use crate::adam::{HostAdam, adam_update};
use crate::data::{CHANNELS, IMAGE_LEN, IMAGE_SIZE, unit_images};
use crate::host::conv::{ConvLayer, Dense, Saved, Threads};
use crate::host::sigmoid;
use burn::module::{Module, ModuleMapper, Param, ParamId};
use burn::tensor::{Tensor, TensorData};
use rayon::prelude::*;
use std::collections::HashMap;

/// V's weights on the host, in the layouts of [`crate::host::conv`]; also the layout of
/// their gradients and of Adam's moments.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct HostVae {
    /// The four convolutions and the mean head (V's encoder for rollouts).
    encoder: HostEncoder,
    /// Log-variance head, reading the last feature map as the mean head does.
    logvar: Dense,
    fc_dec: Dense,
    /// `dec1` (a transposed convolution of a 1 × 1 input) and the three after it.
    decoder: Vec<ConvLayer>,
}

/// Loss of a batch: per-image means of the summed squared error and of the KL divergence
/// (each image's at least the floor).
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct HostVaeLoss {
    pub total: f64,
    pub recon: f64,
    pub kl: f64,
}

impl HostVae {
    /// V's weights read from the module.
    pub fn of(vae: &Vae) -> Result<Self> {
        let encoder = HostEncoder::of(vae)?;
        let decoder = [&vae.dec1, &vae.dec2, &vae.dec3, &vae.dec4]
            .into_iter()
            .map(ConvLayer::deconv_of)
            .collect::<Result<Vec<_>>>()?;
        Ok(Self {
            logvar: Dense::of(&vae.fc_logvar, Some(feature_map(&encoder.convs)?))?,
            fc_dec: Dense::of(&vae.fc_dec, None)?,
            encoder,
            decoder,
        })
    }

    /// Zeros in this shape (for gradients).
    pub fn zeros_like(&self) -> Self {
        Self {
            encoder: HostEncoder {
                convs: self
                    .encoder
                    .convs
                    .iter()
                    .map(ConvLayer::zeros_like)
                    .collect(),
                mu: self.encoder.mu.zeros_like(),
            },
            logvar: self.logvar.zeros_like(),
            fc_dec: self.fc_dec.zeros_like(),
            decoder: self.decoder.iter().map(ConvLayer::zeros_like).collect(),
        }
    }

    /// These values in burn's layout, by parameter of `vae` (weights, gradients or moments
    /// alike).
    fn by_param(&self, vae: &Vae) -> Vec<(ParamId, Vec<f32>)> {
        let mut out = Vec::with_capacity(22);
        let mut put = |id: ParamId, values: Vec<f32>| out.push((id, values));
        let convs = [&vae.enc1, &vae.enc2, &vae.enc3, &vae.enc4];
        for (conv, l) in convs.into_iter().zip(&self.encoder.convs) {
            put(conv.weight.id, l.burn_weight(&l.weight));
            if let Some(b) = &conv.bias {
                put(b.id, l.bias.clone());
            }
        }
        let deconvs = [&vae.dec1, &vae.dec2, &vae.dec3, &vae.dec4];
        for (conv, l) in deconvs.into_iter().zip(&self.decoder) {
            put(conv.weight.id, l.burn_weight(&l.weight));
            if let Some(b) = &conv.bias {
                put(b.id, l.bias.clone());
            }
        }
        for (lin, d) in [
            (&vae.fc_mu, &self.encoder.mu),
            (&vae.fc_logvar, &self.logvar),
            (&vae.fc_dec, &self.fc_dec),
        ] {
            put(lin.weight.id, d.burn_weight(&d.weight));
            if let Some(b) = &lin.bias {
                put(b.id, d.bias.clone());
            }
        }
        out
    }

    /// Gradients in this layout as the gradients of `vae`'s parameters, on `device` (for
    /// comparing with burn's autodiff).
    #[cfg(test)]
    pub fn gradients_of(
        &self,
        vae: &Vae,
        device: &burn::tensor::Device,
    ) -> burn::optim::GradientsParams {
        use burn::module::ModuleVisitor;
        use burn::optim::GradientsParams;
        use burn::tensor::Device;
        struct Register<'a> {
            values: HashMap<ParamId, Vec<f32>>,
            grads: &'a mut GradientsParams,
            device: &'a Device,
        }
        impl ModuleVisitor for Register<'_> {
            fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
                if let Some(v) = self.values.remove(&param.id) {
                    let data = TensorData::new(v, param.dims());
                    self.grads
                        .register(param.id, Tensor::<D>::from_data(data, self.device));
                }
            }
        }
        let mut grads = GradientsParams::new();
        vae.visit(&mut Register {
            values: self.by_param(vae).into_iter().collect(),
            grads: &mut grads,
            device,
        });
        grads
    }

    /// The weight and bias vectors, in a fixed order.
    fn tensors_mut(&mut self) -> Vec<&mut Vec<f32>> {
        let mut out = Vec::with_capacity(22);
        let convs = self.encoder.convs.iter_mut();
        for l in convs.chain(self.decoder.iter_mut()) {
            out.push(&mut l.weight);
            out.push(&mut l.bias);
        }
        for d in [&mut self.encoder.mu, &mut self.logvar, &mut self.fc_dec] {
            out.push(&mut d.weight);
            out.push(&mut d.bias);
        }
        out
    }
}

/// V's training on the host across many steps: weights, Adam's moments and the gradient
/// buffer stay in the host layout from [`HostTrainer::start`] to [`HostTrainer::finish`],
/// so a step copies nothing into or out of burn's tensors. Adam's update is element-wise, so
/// it gives the same bits in either layout.
pub(crate) struct HostTrainer {
    kl_floor: f64,
    weights: HostVae,
    m: HostVae,
    v: HostVae,
    grad: HostVae,
}

impl HostTrainer {
    /// Reads the weights of `vae` and the moments `adam` holds for them; the loss counts each
    /// image's KL as at least `kl_floor`.
    pub fn start(vae: &Vae, adam: &HostAdam, kl_floor: f64) -> Result<Self> {
        let weights = HostVae::of(vae)?;
        let m = HostVae::of(&adam.moments_as(vae, false))?;
        let v = HostVae::of(&adam.moments_as(vae, true))?;
        let grad = weights.zeros_like();
        Ok(Self {
            kl_floor,
            weights,
            m,
            v,
            grad,
        })
    }

    /// One step on a batch ([`loss_and_grads`], then Adam with learning rate `lr`, counted
    /// in `adam`); returns the batch's loss.
    pub fn step(
        &mut self,
        adam: &mut HostAdam,
        lr: f64,
        (images, flips, eps): (&[u8], Option<&[bool]>, &[f32]),
    ) -> HostVaeLoss {
        let loss = loss_and_grads(
            &self.weights,
            images,
            flips,
            eps,
            self.kl_floor,
            &mut self.grad,
        );
        let (params, t) = adam.advance();
        let grads: Vec<&Vec<f32>> = {
            let g = &mut self.grad;
            g.tensors_mut().into_iter().map(|v| &*v).collect()
        };
        for (((p, m), v), g) in self
            .weights
            .tensors_mut()
            .into_iter()
            .zip(self.m.tensors_mut())
            .zip(self.v.tensors_mut())
            .zip(grads)
        {
            adam_update(params, t, lr as f32, p, (m, v), g);
        }
        loss
    }

    /// Writes the weights back into `vae` and the moments into `adam`.
    pub fn finish(self, vae: Vae, adam: &mut HostAdam) -> Vae {
        let moments = self.m.by_param(&vae).into_iter().zip(self.v.by_param(&vae));
        for ((id, m), (_, v)) in moments {
            adam.set_moments(id, m, v);
        }
        struct Set {
            values: HashMap<ParamId, Vec<f32>>,
        }
        impl ModuleMapper for Set {
            fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
                let Some(v) = self.values.remove(&param.id) else {
                    return param;
                };
                let (id, value, mapper) = param.consume();
                let data = TensorData::new(v, value.shape());
                let new = Tensor::<D>::from_data(data, &value.device()).require_grad();
                Param::from_mapped_value(id, new, mapper)
            }
        }
        let values = self.weights.by_param(&vae).into_iter().collect();
        vae.map(&mut Set { values })
    }
}

fn relu_in_place(v: &mut [f32]) {
    v.par_chunks_mut(1 << 14)
        .for_each(|c| c.iter_mut().for_each(|x| *x = x.max(0.0)));
}

/// `d` times the ReLU's derivative at its output `y`, in place.
fn relu_backward(d: &mut [f32], y: &[f32]) {
    d.par_chunks_mut(1 << 14)
        .zip(y.par_chunks(1 << 14))
        .for_each(|(d, y)| {
            d.iter_mut()
                .zip(y)
                .for_each(|(d, y)| *d = if *y > 0.0 { *d } else { 0.0 })
        });
}

/// What V's forward pass over a batch of `g` images keeps for the loss and the backward
/// pass.
struct Pass {
    g: usize,
    /// Encoder: `enc[i]` is layer i's input (`enc[0]` the images), `enc[i + 1]` its output
    /// (after the ReLU); `enc_cols[i]` layer i's input patches; `enc_sides[i]` the side of
    /// `enc[i]`.
    enc: Vec<Vec<f32>>,
    enc_cols: Vec<Vec<f32>>,
    enc_sides: Vec<usize>,
    mu: Vec<f32>,
    logvar: Vec<f32>,
    /// The sampled latent `mu + exp(logvar / 2) · eps`.
    z: Vec<f32>,
    /// Decoder: `dec[i]` is layer i's input (`dec[0]` fc_dec's output), the last one the
    /// reconstruction; `dec_sides[i]` the side of `dec[i]`.
    dec: Vec<Vec<f32>>,
    dec_sides: Vec<usize>,
}

/// The batch of u8 HWC `images` (mirrored left-right where `flips` says so) as f32
/// channels-last values in [0, 1].
fn host_images(images: &[u8], flips: Option<&[bool]>) -> Vec<f32> {
    unit_images(images, flips, |y, x, c| (y * IMAGE_SIZE + x) * CHANNELS + c)
}

/// [`Vae::forward`] on the host: encodes the images, samples the latent with noise `eps`
/// (`B × L`) and decodes it.
fn forward(w: &HostVae, x: Vec<f32>, eps: &[f32]) -> Pass {
    let g = x.len() / IMAGE_LEN;
    let mut enc = vec![x];
    let mut enc_cols = Vec::with_capacity(w.encoder.convs.len());
    let mut enc_sides = vec![IMAGE_SIZE];
    for layer in &w.encoder.convs {
        let side = *enc_sides.last().unwrap_or(&IMAGE_SIZE);
        let mut cols = Vec::new();
        let input = enc.last().map_or(&[][..], |v| v);
        let mut y = layer.forward(input, g, side, &mut cols, Threads::Pool);
        relu_in_place(&mut y);
        enc.push(y);
        enc_cols.push(cols);
        enc_sides.push(layer.out_side(side));
    }
    let flat = enc.last().map_or(&[][..], |v| v);
    let mu = w.encoder.mu.forward(flat, Threads::Pool);
    let logvar = w.logvar.forward(flat, Threads::Pool);
    let z: Vec<f32> = mu
        .iter()
        .zip(&logvar)
        .zip(eps)
        .map(|((m, lv), e)| m + (0.5 * lv).exp() * e)
        .collect();

    // Decoder: fc_dec, then dec1 on a 1 × 1 map and the three transposed convolutions.
    let mut fc = w.fc_dec.forward(&z, Threads::Pool);
    relu_in_place(&mut fc);
    let mut dec = vec![fc];
    let mut dec_sides = vec![1];
    let last = w.decoder.len() - 1;
    let mut cols = Vec::new();
    for (i, layer) in w.decoder.iter().enumerate() {
        let side = *dec_sides.last().unwrap_or(&1);
        let input = dec.last().map_or(&[][..], |v| v);
        let mut y = layer.forward(input, g, side, &mut cols, Threads::Pool);
        if i == last {
            y.par_chunks_mut(1 << 14)
                .for_each(|c| c.iter_mut().for_each(|v| *v = sigmoid(*v)));
        } else {
            relu_in_place(&mut y);
        }
        dec.push(y);
        dec_sides.push(layer.out_side(side));
    }
    Pass {
        g,
        enc,
        enc_cols,
        enc_sides,
        mu,
        logvar,
        z,
        dec,
        dec_sides,
    }
}

impl Pass {
    fn recon(&self) -> &[f32] {
        &self.dec[self.dec.len() - 1]
    }

    /// The loss ([`vae_loss`](super::vae_loss), summed per image in a fixed order), and
    /// each image's KL weight in it: `1 / B`, or 0 for an image whose KL is below
    /// `kl_floor` (it counts as the floor and passes no gradient).
    fn loss(&self, kl_floor: f64) -> (HostVaeLoss, Vec<f32>) {
        let g = self.g;
        let inv_b = 1.0 / g as f32;
        let (recon, target) = (self.recon(), &self.enc[0]);
        let rec_sum: f64 = recon
            .par_chunks(IMAGE_LEN)
            .zip(target.par_chunks(IMAGE_LEN))
            .map(|(r, t)| {
                r.iter()
                    .zip(t)
                    .map(|(a, b)| ((a - b) * (a - b)) as f64)
                    .sum::<f64>()
            })
            .collect::<Vec<f64>>()
            .iter()
            .sum();
        let (mu, logvar) = (&self.mu, &self.logvar);
        let kl_images: Vec<f64> = mu
            .chunks(mu.len() / g)
            .zip(logvar.chunks(mu.len() / g))
            .map(|(m, lv)| {
                m.iter()
                    .zip(lv)
                    .map(|(m, lv)| (1.0 + lv - m * m - lv.exp()) as f64)
                    .sum::<f64>()
                    * -0.5
            })
            .collect();
        let floored = |k: f64| kl_floor > 0.0 && k <= kl_floor;
        let kl_sum: f64 = kl_images
            .iter()
            .map(|&k| if floored(k) { kl_floor } else { k })
            .sum();
        let kl_weights: Vec<f32> = kl_images
            .iter()
            .map(|&k| if floored(k) { 0.0 } else { inv_b })
            .collect();
        let (recon_loss, kl) = (rec_sum / g as f64, kl_sum / g as f64);
        let loss = HostVaeLoss {
            total: recon_loss + kl,
            recon: recon_loss,
            kl,
        };
        (loss, kl_weights)
    }
}

/// V's loss on a batch of u8 HWC `images` with sampling noise `eps` (`B × L`): the forward
/// pass of [`loss_and_grads`] and its loss, no gradient.
pub(crate) fn loss(w: &HostVae, images: &[u8], eps: &[f32], kl_floor: f64) -> HostVaeLoss {
    forward(w, host_images(images, None), eps).loss(kl_floor).0
}

/// The loss of a batch of u8 HWC `images` (mirrored left-right where `flips` says so) with
/// sampling noise `eps` (`B × L`), and its gradient with respect to every weight in `grad`
/// (overwritten). The loss is [`vae_loss`](super::vae_loss) of [`Vae::forward`].
pub(crate) fn loss_and_grads(
    w: &HostVae,
    images: &[u8],
    flips: Option<&[bool]>,
    eps: &[f32],
    kl_floor: f64,
    grad: &mut HostVae,
) -> HostVaeLoss {
    let pass = forward(w, host_images(images, flips), eps);
    let (loss, kl_weights) = pass.loss(kl_floor);
    backward(w, &pass, eps, &kl_weights, grad);
    loss
}

/// The gradient of the loss of `pass` (noise `eps`, per-image KL weights `kl_weights`) with
/// respect to every weight, into `grad`.
fn backward(w: &HostVae, pass: &Pass, eps: &[f32], kl_weights: &[f32], grad: &mut HostVae) {
    let g = pass.g;
    let inv_b = 1.0 / g as f32;
    let (recon, target) = (pass.recon(), &pass.enc[0]);
    let (dec, dec_sides) = (&pass.dec, &pass.dec_sides);
    let (mu, logvar) = (&pass.mu, &pass.logvar);
    let l = mu.len() / g;
    let last = w.decoder.len() - 1;

    // Back through the decoder.
    let mut d: Vec<f32> = recon
        .iter()
        .zip(target)
        .map(|(r, t)| 2.0 * (r - t) * inv_b * r * (1.0 - r))
        .collect();
    for i in (0..w.decoder.len()).rev() {
        if i < last {
            relu_backward(&mut d, &dec[i + 1]);
        }
        let saved = Saved {
            input: &dec[i],
            cols: &[],
            side: dec_sides[i],
        };
        d = w.decoder[i]
            .backward(&d, saved, g, &mut grad.decoder[i], true)
            .unwrap_or_default();
    }
    relu_backward(&mut d, &dec[0]);
    let mut d_z = vec![0.0f32; g * l];
    w.fc_dec.backward(&pass.z, &d, &mut grad.fc_dec, &mut d_z);

    // The latent: reparameterisation and KL.
    let mut d_mu = vec![0.0f32; g * l];
    let mut d_lv = vec![0.0f32; g * l];
    for i in 0..g * l {
        let s = (0.5 * logvar[i]).exp();
        let kl_weight = kl_weights[i / l];
        d_mu[i] = d_z[i] + mu[i] * kl_weight;
        d_lv[i] = d_z[i] * eps[i] * 0.5 * s - 0.5 * (1.0 - logvar[i].exp()) * kl_weight;
    }
    let flat = pass.enc.last().map_or(&[][..], |v| v);
    let mut d_flat = vec![0.0f32; flat.len()];
    w.encoder
        .mu
        .backward(flat, &d_mu, &mut grad.encoder.mu, &mut d_flat);
    w.logvar
        .backward(flat, &d_lv, &mut grad.logvar, &mut d_flat);

    // Back through the encoder.
    let mut d = d_flat;
    for i in (0..w.encoder.convs.len()).rev() {
        relu_backward(&mut d, &pass.enc[i + 1]);
        let saved = Saved {
            input: &pass.enc[i],
            cols: &pass.enc_cols[i],
            side: pass.enc_sides[i],
        };
        d = w.encoder.convs[i]
            .backward(&d, saved, g, &mut grad.encoder.convs[i], i > 0)
            .unwrap_or_default();
    }
}
