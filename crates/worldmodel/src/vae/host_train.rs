//! V's training step on the CPU as one hand-written forward and backward pass over a batch,
//! on host buffers: [`loss_and_grads`].
//!
//! burn's CPU backend runs each convolution channels-first with its own im2col and, for the
//! backward pass, several more passes over tensors the size of the batch; about two thirds
//! of a step went to the backward pass. Here every layer is one matrix product over the
//! batch's rows (pixels, channels-last) plus a gather (im2col) or scatter (col2im) of
//! patches:
//!
//! - convolution forward: im2col, `cols · W`; backward: `colsᵀ · dY` for the weights,
//!   `dY · Wᵀ` and a scatter of the patches for the input;
//! - transposed convolution forward: `X · W` gives every input pixel's patch, scattered into
//!   the output; backward: a gather of the output gradient's patches, `Xᵀ · dP` for the
//!   weights, `dP · Wᵀ` for the input.
//!
//! Products go through `gemm` ([`crate::host`]); gathers and scatters run image by image in
//! parallel, each image's output its own; sums over rows run in a fixed order. So the result
//! does not depend on the thread count (tested), and it agrees with burn's autodiff of
//! [`Vae::forward`] and [`vae_loss`](super::vae_loss) to rounding (tested).
//!
//! Side by side with PyTorch 2.15 on 2 cores (`clothwm bench models --threads 2` against
//! `bench/pytorch_reference.py --threads 2`, batch 32, Adam included): 350–357 images/s
//! against 267–306 (1.14–1.34×); burn's autodiff gave 184–191. [`HostTrainer`] keeps the
//! weights and Adam's moments in this layout across steps; copying them out of and back
//! into burn's module every step held it at 257–271.

use super::Vae;
use crate::adam::{HostAdam, adam_update};
use crate::data::{CHANNELS, IMAGE_LEN, IMAGE_SIZE, to_vec};
use crate::host::{add_column_sums, matmul, rm, tr};
use crate::{Result, WmError};
use burn::module::{Module, ModuleMapper, Param, ParamId};
use burn::tensor::{Tensor, TensorData};
use rayon::prelude::*;
use std::collections::HashMap;

const STRIDE: usize = 2;

/// A convolution (`transposed: false`, weights `[(ky · k + kx) · C_in + c_in, C_out]`, the
/// order of a channels-last patch) or a transposed convolution (`transposed: true`, weights
/// `[C_in, (ky · k + kx) · C_out + c_out]`, one output patch per input pixel), stride 2, no
/// padding.
#[derive(Clone, Debug, PartialEq)]
struct Layer {
    cin: usize,
    cout: usize,
    k: usize,
    transposed: bool,
    weight: Vec<f32>,
    bias: Vec<f32>,
}

impl Layer {
    fn out_side(&self, side: usize) -> usize {
        if self.transposed {
            (side - 1) * STRIDE + self.k
        } else {
            (side - self.k) / STRIDE + 1
        }
    }

    /// The patch grid of the layer for input side `side`: `(pixels side, patch side)` where
    /// the patches sit (the output of a convolution, the input of a transposed one) and the
    /// side of the image they index into.
    fn grid(&self, side: usize) -> (usize, usize) {
        if self.transposed {
            (side, self.out_side(side))
        } else {
            (self.out_side(side), side)
        }
    }
}

/// `patches[(img, py, px), (ky, kx, c)] = image[img, py · 2 + ky, px · 2 + kx, c]` for `g`
/// channels-last images of side `side` with `c` channels, a `grid × grid` patch grid.
fn gather(image: &[f32], patches: &mut [f32], (side, grid, k, c): (usize, usize, usize, usize)) {
    let per_image = grid * grid * k * k * c;
    let run = k * c;
    patches
        .par_chunks_mut(per_image)
        .zip(image.par_chunks(side * side * c))
        .for_each(|(dst, img)| {
            for (r, patch) in dst.chunks_exact_mut(k * run).enumerate() {
                let (py, px) = (r / grid, r % grid);
                for ky in 0..k {
                    let src = ((py * STRIDE + ky) * side + px * STRIDE) * c;
                    patch[ky * run..(ky + 1) * run].copy_from_slice(&img[src..src + run]);
                }
            }
        });
}

/// The adjoint of [`gather`]: adds every patch back into `image` (zeroed first).
fn scatter(patches: &[f32], image: &mut [f32], (side, grid, k, c): (usize, usize, usize, usize)) {
    let per_image = grid * grid * k * k * c;
    let run = k * c;
    image
        .par_chunks_mut(side * side * c)
        .zip(patches.par_chunks(per_image))
        .for_each(|(img, src)| {
            img.fill(0.0);
            for (r, patch) in src.chunks_exact(k * run).enumerate() {
                let (py, px) = (r / grid, r % grid);
                for ky in 0..k {
                    let dst = ((py * STRIDE + ky) * side + px * STRIDE) * c;
                    img[dst..dst + run]
                        .iter_mut()
                        .zip(&patch[ky * run..(ky + 1) * run])
                        .for_each(|(o, v)| *o += v);
                }
            }
        });
}

impl Layer {
    /// Pre-activation output of `g` images of side `side`, and (for a convolution) the
    /// input's patches, which the backward pass needs.
    fn forward(&self, input: &[f32], g: usize, side: usize) -> (Vec<f32>, Vec<f32>) {
        let (grid, image_side) = self.grid(side);
        let (k, patch) = (self.k, self.k * self.k);
        let out_side = self.out_side(side);
        let rows = g * grid * grid;
        if self.transposed {
            let mut cols = vec![0.0f32; rows * patch * self.cout];
            matmul(
                &mut cols,
                (rows, patch * self.cout, self.cin),
                rm(input, self.cin),
                rm(&self.weight, patch * self.cout),
                false,
                true,
            );
            let mut out = vec![0.0f32; g * out_side * out_side * self.cout];
            scatter(&cols, &mut out, (image_side, grid, k, self.cout));
            for px in out.chunks_exact_mut(self.cout) {
                px.iter_mut().zip(&self.bias).for_each(|(o, b)| *o += b);
            }
            (out, Vec::new())
        } else {
            let mut cols = vec![0.0f32; rows * patch * self.cin];
            gather(input, &mut cols, (image_side, grid, k, self.cin));
            let mut out: Vec<f32> = self.bias.repeat(rows);
            matmul(
                &mut out,
                (rows, self.cout, patch * self.cin),
                rm(&cols, patch * self.cin),
                rm(&self.weight, self.cout),
                true,
                true,
            );
            (out, cols)
        }
    }

    /// Given the gradient of the pre-activation output, and the forward pass's `input` (of
    /// side `side`) and patches, writes the weight and bias gradients into `grad` and
    /// returns the input's gradient when `want_input`.
    #[allow(clippy::too_many_arguments)]
    fn backward(
        &self,
        d_out: &[f32],
        (input, cols, side): (&[f32], &[f32], usize),
        g: usize,
        grad: &mut Layer,
        want_input: bool,
    ) -> Option<Vec<f32>> {
        let (grid, image_side) = self.grid(side);
        let (k, patch) = (self.k, self.k * self.k);
        let rows = g * grid * grid;
        grad.bias.fill(0.0);
        add_column_sums(&mut grad.bias, d_out);
        if self.transposed {
            let mut d_cols = vec![0.0f32; rows * patch * self.cout];
            gather(d_out, &mut d_cols, (image_side, grid, k, self.cout));
            matmul(
                &mut grad.weight,
                (self.cin, patch * self.cout, rows),
                tr(input, self.cin),
                rm(&d_cols, patch * self.cout),
                false,
                true,
            );
            want_input.then(|| {
                let mut d_in = vec![0.0f32; rows * self.cin];
                matmul(
                    &mut d_in,
                    (rows, self.cin, patch * self.cout),
                    rm(&d_cols, patch * self.cout),
                    tr(&self.weight, patch * self.cout),
                    false,
                    true,
                );
                d_in
            })
        } else {
            let width = patch * self.cin;
            matmul(
                &mut grad.weight,
                (width, self.cout, rows),
                tr(cols, width),
                rm(d_out, self.cout),
                false,
                true,
            );
            want_input.then(|| {
                let mut d_cols = vec![0.0f32; rows * width];
                matmul(
                    &mut d_cols,
                    (rows, width, self.cout),
                    rm(d_out, self.cout),
                    tr(&self.weight, self.cout),
                    false,
                    true,
                );
                let mut d_in = vec![0.0f32; g * image_side * image_side * self.cin];
                scatter(&d_cols, &mut d_in, (image_side, grid, k, self.cin));
                d_in
            })
        }
    }
}

/// A dense layer `y = x · W + b`, `W` `[in, out]` row-major (burn's layout).
#[derive(Clone, Debug, PartialEq)]
struct Dense {
    weight: Vec<f32>,
    bias: Vec<f32>,
}

impl Dense {
    fn dims(&self) -> (usize, usize) {
        let out = self.bias.len();
        (self.weight.len() / out.max(1), out)
    }

    fn forward(&self, x: &[f32]) -> Vec<f32> {
        let (i, o) = self.dims();
        let rows = x.len() / i;
        let mut y: Vec<f32> = self.bias.repeat(rows);
        matmul(
            &mut y,
            (rows, o, i),
            rm(x, i),
            rm(&self.weight, o),
            true,
            true,
        );
        y
    }

    /// Weight and bias gradients into `grad`; adds the input's gradient to `d_in`.
    fn backward(&self, x: &[f32], d_y: &[f32], grad: &mut Dense, d_in: &mut [f32]) {
        let (i, o) = self.dims();
        let rows = x.len() / i;
        matmul(
            &mut grad.weight,
            (i, o, rows),
            tr(x, i),
            rm(d_y, o),
            false,
            true,
        );
        grad.bias.fill(0.0);
        add_column_sums(&mut grad.bias, d_y);
        matmul(
            d_in,
            (rows, i, o),
            rm(d_y, o),
            tr(&self.weight, o),
            true,
            true,
        );
    }
}

/// V's weights on the host, in the layouts above; also the layout of their gradients.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct HostVae {
    encoder: Vec<Layer>,
    /// Mean and log-variance heads, input rows in channels-last order of the last feature
    /// map.
    mu: Dense,
    logvar: Dense,
    fc_dec: Dense,
    /// `dec1` (a transposed convolution of a 1 × 1 input) and the three after it.
    decoder: Vec<Layer>,
    /// Side of the encoder's last feature map.
    enc_side: usize,
}

/// Loss of a batch: per-image means of the summed squared error and of the KL divergence
/// (each image's at least the floor).
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct HostVaeLoss {
    pub total: f64,
    pub recon: f64,
    pub kl: f64,
}

fn host(t: Tensor<1>) -> Result<Vec<f32>> {
    to_vec(t)
}

/// Where each value of a host layout comes from in burn's layout, and back: index maps
/// `host index → burn index` and `burn index → host index`, both applied as parallel
/// gathers.
struct Perm<F: Fn(usize) -> usize + Sync, G: Fn(usize) -> usize + Sync> {
    to_burn: F,
    to_host: G,
}

impl<F: Fn(usize) -> usize + Sync, G: Fn(usize) -> usize + Sync> Perm<F, G> {
    fn host_of(&self, burn: &[f32]) -> Vec<f32> {
        (0..burn.len())
            .into_par_iter()
            .map(|j| burn[(self.to_burn)(j)])
            .collect()
    }

    fn burn_of(&self, host: &[f32]) -> Vec<f32> {
        (0..host.len())
            .into_par_iter()
            .map(|i| host[(self.to_host)(i)])
            .collect()
    }
}

/// burn conv weights `[co, ci, k, k]` ↔ host `[(ky, kx, ci), co]`.
fn conv_perm(
    co: usize,
    ci: usize,
    k: usize,
) -> Perm<impl Fn(usize) -> usize + Sync, impl Fn(usize) -> usize + Sync> {
    Perm {
        to_burn: move |j| {
            let (row, o) = (j / co, j % co);
            let (kk, i) = (row / ci, row % ci);
            ((o * ci + i) * k + kk / k) * k + kk % k
        },
        to_host: move |src| {
            let (o, rest) = (src / (ci * k * k), src % (ci * k * k));
            let (i, kk) = (rest / (k * k), rest % (k * k));
            (kk * ci + i) * co + o
        },
    }
}

/// burn transposed-conv weights `[ci, co, k, k]` ↔ host `[ci, (ky, kx, co)]`.
fn deconv_perm(
    co: usize,
    k: usize,
) -> Perm<impl Fn(usize) -> usize + Sync, impl Fn(usize) -> usize + Sync> {
    Perm {
        to_burn: move |j| {
            let (i, rest) = (j / (k * k * co), j % (k * k * co));
            let (kk, o) = (rest / co, rest % co);
            (i * co + o) * k * k + kk
        },
        to_host: move |src| {
            let (i, rest) = (src / (co * k * k), src % (co * k * k));
            let (o, kk) = (rest / (k * k), rest % (k * k));
            i * (k * k * co) + kk * co + o
        },
    }
}

/// Dense weights `[c · s · s (channels-first), L]` ↔ rows in channels-last order.
fn flat_perm(
    c: usize,
    s: usize,
    l: usize,
) -> Perm<impl Fn(usize) -> usize + Sync, impl Fn(usize) -> usize + Sync> {
    Perm {
        to_burn: move |j| {
            let (row, col) = (j / l, j % l);
            let (p, ch) = (row / c, row % c);
            (ch * s * s + p) * l + col
        },
        to_host: move |src| {
            let (row, col) = (src / l, src % l);
            let (ch, p) = (row / (s * s), row % (s * s));
            (p * c + ch) * l + col
        },
    }
}

fn bias_of(b: &Option<Param<Tensor<1>>>, n: usize) -> Result<Vec<f32>> {
    match b {
        Some(b) => host(b.val()),
        None => Ok(vec![0.0; n]),
    }
}

impl HostVae {
    /// V's weights read from the module.
    pub fn of(vae: &Vae) -> Result<Self> {
        let mut encoder = Vec::new();
        for conv in [&vae.enc1, &vae.enc2, &vae.enc3, &vae.enc4] {
            let [co, ci, k, _] = conv.weight.dims();
            encoder.push(Layer {
                cin: ci,
                cout: co,
                k,
                transposed: false,
                weight: conv_perm(co, ci, k).host_of(&to_vec(conv.weight.val())?),
                bias: bias_of(&conv.bias, co)?,
            });
        }
        let mut decoder = Vec::new();
        for conv in [&vae.dec1, &vae.dec2, &vae.dec3, &vae.dec4] {
            let [ci, co, k, _] = conv.weight.dims();
            decoder.push(Layer {
                cin: ci,
                cout: co,
                k,
                transposed: true,
                weight: deconv_perm(co, k).host_of(&to_vec(conv.weight.val())?),
                bias: bias_of(&conv.bias, co)?,
            });
        }
        let mut enc_side = IMAGE_SIZE;
        for l in &encoder {
            enc_side = l.out_side(enc_side);
        }
        let channels = encoder.last().map_or(0, |l| l.cout);
        let dense = |lin: &burn::nn::Linear, perm: bool| -> Result<Dense> {
            let [i, o] = lin.weight.dims();
            let w = to_vec(lin.weight.val())?;
            let weight = if perm {
                if i != channels * enc_side * enc_side {
                    return Err(WmError::Data(format!(
                        "the encoder gives {channels} x {enc_side} x {enc_side} features, its heads take {i}"
                    )));
                }
                flat_perm(channels, enc_side, o).host_of(&w)
            } else {
                w
            };
            Ok(Dense {
                weight,
                bias: bias_of(&lin.bias, o)?,
            })
        };
        Ok(Self {
            mu: dense(&vae.fc_mu, true)?,
            logvar: dense(&vae.fc_logvar, true)?,
            fc_dec: dense(&vae.fc_dec, false)?,
            encoder,
            decoder,
            enc_side,
        })
    }

    /// Zeros in this shape (for gradients).
    pub fn zeros_like(&self) -> Self {
        let zeros = |v: &[f32]| vec![0.0f32; v.len()];
        let layer = |l: &Layer| Layer {
            weight: zeros(&l.weight),
            bias: zeros(&l.bias),
            ..*l
        };
        let dense = |d: &Dense| Dense {
            weight: zeros(&d.weight),
            bias: zeros(&d.bias),
        };
        Self {
            encoder: self.encoder.iter().map(layer).collect(),
            mu: dense(&self.mu),
            logvar: dense(&self.logvar),
            fc_dec: dense(&self.fc_dec),
            decoder: self.decoder.iter().map(layer).collect(),
            enc_side: self.enc_side,
        }
    }

    /// These values in burn's layout, by parameter of `vae` (weights, gradients or moments
    /// alike).
    fn by_param(&self, vae: &Vae) -> Vec<(ParamId, Vec<f32>)> {
        let mut out = Vec::with_capacity(22);
        let mut put = |id: ParamId, values: Vec<f32>| out.push((id, values));
        let convs = [&vae.enc1, &vae.enc2, &vae.enc3, &vae.enc4];
        for (conv, l) in convs.into_iter().zip(&self.encoder) {
            put(
                conv.weight.id,
                conv_perm(l.cout, l.cin, l.k).burn_of(&l.weight),
            );
            if let Some(b) = &conv.bias {
                put(b.id, l.bias.clone());
            }
        }
        let deconvs = [&vae.dec1, &vae.dec2, &vae.dec3, &vae.dec4];
        for (conv, l) in deconvs.into_iter().zip(&self.decoder) {
            put(conv.weight.id, deconv_perm(l.cout, l.k).burn_of(&l.weight));
            if let Some(b) = &conv.bias {
                put(b.id, l.bias.clone());
            }
        }
        let channels = self.encoder.last().map_or(0, |l| l.cout);
        for (lin, d, perm) in [
            (&vae.fc_mu, &self.mu, true),
            (&vae.fc_logvar, &self.logvar, true),
            (&vae.fc_dec, &self.fc_dec, false),
        ] {
            let (_, o) = d.dims();
            let w = if perm {
                flat_perm(channels, self.enc_side, o).burn_of(&d.weight)
            } else {
                d.weight.clone()
            };
            put(lin.weight.id, w);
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
        for l in self.encoder.iter_mut().chain(self.decoder.iter_mut()) {
            out.push(&mut l.weight);
            out.push(&mut l.bias);
        }
        for d in [&mut self.mu, &mut self.logvar, &mut self.fc_dec] {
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
    let g = images.len() / IMAGE_LEN;
    let inv_b = 1.0 / g as f32;
    const S: usize = IMAGE_SIZE;
    let mut x = vec![0.0f32; g * IMAGE_LEN];
    x.par_chunks_mut(IMAGE_LEN)
        .zip(images.par_chunks(IMAGE_LEN))
        .enumerate()
        .for_each(|(i, (dst, src))| {
            let mirror = flips.is_some_and(|f| f.get(i).copied().unwrap_or(false));
            for y in 0..S {
                for xx in 0..S {
                    let sx = if mirror { S - 1 - xx } else { xx };
                    for c in 0..CHANNELS {
                        dst[(y * S + xx) * CHANNELS + c] =
                            src[(y * S + sx) * CHANNELS + c] as f32 * (1.0 / 255.0);
                    }
                }
            }
        });

    // Encoder: `enc[i]` is layer i's input (`enc[0]` the images), `enc[i + 1]` its output.
    let mut enc = vec![x];
    let mut enc_cols = Vec::with_capacity(w.encoder.len());
    let mut enc_sides = vec![IMAGE_SIZE];
    for layer in &w.encoder {
        let side = *enc_sides.last().unwrap_or(&IMAGE_SIZE);
        let (mut y, cols) = layer.forward(enc.last().map_or(&[][..], |v| v), g, side);
        relu_in_place(&mut y);
        enc.push(y);
        enc_cols.push(cols);
        enc_sides.push(layer.out_side(side));
    }
    let flat = enc.last().map_or(&[][..], |v| v);
    let mu = w.mu.forward(flat);
    let logvar = w.logvar.forward(flat);
    let l = mu.len() / g;
    let z: Vec<f32> = mu
        .iter()
        .zip(&logvar)
        .zip(eps)
        .map(|((m, lv), e)| m + (0.5 * lv).exp() * e)
        .collect();

    // Decoder: fc_dec, then dec1 on a 1 × 1 map and the three transposed convolutions;
    // `dec[i]` is layer i's input, the last one the reconstruction.
    let mut fc = w.fc_dec.forward(&z);
    relu_in_place(&mut fc);
    let mut dec = vec![fc];
    let mut dec_sides = vec![1];
    let last = w.decoder.len() - 1;
    for (i, layer) in w.decoder.iter().enumerate() {
        let side = *dec_sides.last().unwrap_or(&1);
        let (mut y, _) = layer.forward(dec.last().map_or(&[][..], |v| v), g, side);
        if i == last {
            y.par_chunks_mut(1 << 14)
                .for_each(|c| c.iter_mut().for_each(|v| *v = 1.0 / (1.0 + (-*v).exp())));
        } else {
            relu_in_place(&mut y);
        }
        dec.push(y);
        dec_sides.push(layer.out_side(side));
    }
    let (recon, target) = (&dec[dec.len() - 1], &enc[0]);

    // Loss, summed per image in a fixed order.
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
    // Each image's KL; with a floor, one below it counts as the floor and passes no
    // gradient (`kl_weights`, the KL's weight in the loss per image).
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

    // Backward through the decoder.
    let mut d: Vec<f32> = recon
        .iter()
        .zip(target)
        .map(|(r, t)| 2.0 * (r - t) * inv_b * r * (1.0 - r))
        .collect();
    for i in (0..w.decoder.len()).rev() {
        if i < last {
            relu_backward(&mut d, &dec[i + 1]);
        }
        d = w.decoder[i]
            .backward(
                &d,
                (&dec[i], &[], dec_sides[i]),
                g,
                &mut grad.decoder[i],
                true,
            )
            .unwrap_or_default();
    }
    relu_backward(&mut d, &dec[0]);
    let mut d_z = vec![0.0f32; g * l];
    w.fc_dec.backward(&z, &d, &mut grad.fc_dec, &mut d_z);

    // The latent: reparameterisation and KL.
    let mut d_mu = vec![0.0f32; g * l];
    let mut d_lv = vec![0.0f32; g * l];
    for i in 0..g * l {
        let s = (0.5 * logvar[i]).exp();
        let kl_weight = kl_weights[i / l];
        d_mu[i] = d_z[i] + mu[i] * kl_weight;
        d_lv[i] = d_z[i] * eps[i] * 0.5 * s - 0.5 * (1.0 - logvar[i].exp()) * kl_weight;
    }
    let mut d_flat = vec![0.0f32; flat.len()];
    w.mu.backward(flat, &d_mu, &mut grad.mu, &mut d_flat);
    w.logvar
        .backward(flat, &d_lv, &mut grad.logvar, &mut d_flat);

    // Backward through the encoder.
    let mut d = d_flat;
    for i in (0..w.encoder.len()).rev() {
        relu_backward(&mut d, &enc[i + 1]);
        d = w.encoder[i]
            .backward(
                &d,
                (&enc[i], &enc_cols[i], enc_sides[i]),
                g,
                &mut grad.encoder[i],
                i > 0,
            )
            .unwrap_or_default();
    }
    HostVaeLoss {
        total: recon_loss + kl,
        recon: recon_loss,
        kl,
    }
}
