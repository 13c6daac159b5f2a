//! M: the MDN-RNN. An LSTM over `[state, action]` and a mixture-density head with `K`
//! diagonal Gaussians over the next state, plus reward (regression) and done (logit) heads.
//!
//! The state is either a VAE latent (32-d) or a standardised keypoint vector (78-d): the
//! dimension is a parameter ([`MdrnnConfig::latent_dim`]).
//!
//! Loss of one step, as in ctallec's `mdrnn.py`:
//! `(gmm_nll + reward_weight · mse + done_weight · bce) / (latent_dim + 2)`, where `gmm_nll`
//! is the negative log-likelihood of the next state under the mixture (log-sum-exp over the
//! components, summed over the state dimensions). Dividing by `latent_dim + 2` normalises the
//! loss per predicted dimension so the learning rate does not depend on the state size.
//! Metrics report the GMM NLL per state dimension (nats), comparable across state sizes.
//!
//! By default ([`MdrnnConfig::residual`]) the mixture means are offsets from the current
//! state, so M learns the change of the state rather than copying it; the means it reports
//! ([`MdnOutput::mus`], [`Mixture::means`]) are absolute either way.
//!
//! The weights live in a burn module ([`Mdrnn`]: initialisation, checkpoints, GPUs); on the
//! CPU, training runs a fused host pass over the same weights and rollouts a plain-Rust copy
//! of them ([`MdrnnCell`]), which steps a few states without tensor overheads.
//!
//! Files by role:
//! - this file: the burn module, its forward pass ([`Mdrnn::forward`]) and loss
//!   ([`gmm_nll`]), which run on GPUs and define what the host passes compute; saving and
//!   loading;
//! - `lstm.rs`: the LSTM cell on host buffers, shared by the two host passes;
//! - `head.rs`: the layout of the head's output (shared with the module) and the mixture's
//!   log-density on the host;
//! - `train_step.rs`: on the CPU, the training step and held-out loss as one fused forward
//!   and backward pass (BPTT) over a batch of windows;
//! - `cell.rs`: the single step for rollouts ([`MdrnnCell`]) and [`sample_next`];
//! - `train.rs`: the training ([`train_mdrnn`]) in the shared loop of [`crate::train`]:
//!   windows, batches, steps (`train_step.rs` on the CPU, burn's autodiff elsewhere),
//!   gradient clipping, evaluation and baselines.

use crate::checkpoint::{self, CheckpointInfo};
use crate::data::to_vec;
use crate::init::{linear, param, uniform};
use crate::{Result, WmError};
use burn::module::{Module, Param};
use burn::nn::Linear;
use burn::optim::GradientsParams;
use burn::tensor::activation::{log_softmax, relu, sigmoid, tanh};
use burn::tensor::{Device, Tensor, TensorData};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::path::Path;

mod cell;
mod head;
mod lstm;
mod train;
mod train_step;

pub use cell::{LstmState, MdrnnCell, Mixture, OpenLoopError, sample_next};
pub(crate) use head::HALF_LN_2PI;
use head::HeadLayout;
pub use head::LOG_SIGMA_LIMIT;
use lstm::SIGMOID_GATES;
pub use train::{MdrnnMetrics, train_mdrnn};
pub(crate) use train::{assemble, train_step};
pub(crate) use train_step::HostWeights;

/// Architecture id written into checkpoints.
pub const ARCHITECTURE: &str = "mdrnn-lstm-gmm-v1";

/// Configuration of the MDN-RNN and its training.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MdrnnConfig {
    /// State dimension: 32 for VAE latents, 78 for keypoints (default 32).
    pub latent_dim: usize,
    /// Action dimension (default 8).
    pub action_dim: usize,
    /// LSTM hidden size (default 256).
    pub hidden_dim: usize,
    /// Gaussians in the mixture (default 5).
    pub gaussians: usize,
    /// Steps per training sequence, the BPTT length (default 32).
    pub seq_len: usize,
    /// Sequences per batch (default 16).
    pub batch_size: usize,
    /// Start offsets of the sequences cut from an episode are `0, stride, 2·stride, ...`
    /// (default 8).
    pub window_stride: usize,
    /// Adam learning rate at the start (default 1e-3).
    pub learning_rate: f64,
    /// Maximum number of epochs (default 30).
    pub max_epochs: usize,
    /// Epochs without a new best test loss before the learning rate is multiplied by
    /// `lr_decay_factor` (default 5).
    pub plateau_patience: usize,
    /// Factor applied to the learning rate on a plateau (default 0.5).
    pub lr_decay_factor: f64,
    /// Epochs without a new best test loss before training stops (default 30).
    pub early_stop_patience: usize,
    /// Weight of the reward MSE in the loss (default 1.0).
    pub reward_weight: f64,
    /// Weight of the done BCE in the loss (default 1.0).
    pub done_weight: f64,
    /// Seed of initialisation and shuffling (default 0).
    pub seed: u64,
    /// Continue from `mdrnn_last.*` in the checkpoint directory when present (default false).
    pub resume: bool,
    /// Predict the next state as a residual of the current one: the mixture means are
    /// `z_t + head output` instead of the head output itself (default true). States change
    /// little per step, so the untrained model already starts at the "next = this" baseline
    /// and the network only has to learn the change; predicting absolute states, it must
    /// first learn to copy every dimension to within a step's change, and on keypoints it
    /// ends above that baseline. Stored in the checkpoint's architecture
    /// ([`MdrnnArch::residual`]).
    pub residual: bool,
    /// Gradients are rescaled so that their global L2 norm (over every parameter) is at most
    /// this before each Adam step, as PyTorch's `clip_grad_norm_`; 0 turns clipping off
    /// (default 1.0). Steps where the cloth rests give near-zero state changes, M answers
    /// with very narrow components, and the next moving step then gives a huge gradient:
    /// unclipped, the loss jumps back up every few epochs (VAE latents of the 200-rollout
    /// random dataset: held-out NLL −2.31 nats/dim unclipped, −3.23 clipped at 1.0).
    pub grad_clip_norm: f64,
}

impl Default for MdrnnConfig {
    fn default() -> Self {
        Self {
            latent_dim: 32,
            action_dim: crate::ACTION_DIM,
            hidden_dim: 256,
            gaussians: 5,
            seq_len: 32,
            batch_size: 16,
            window_stride: 8,
            learning_rate: 1e-3,
            max_epochs: 30,
            plateau_patience: 5,
            lr_decay_factor: 0.5,
            early_stop_patience: 30,
            reward_weight: 1.0,
            done_weight: 1.0,
            seed: 0,
            resume: false,
            residual: true,
            grad_clip_norm: 1.0,
        }
    }
}

impl MdrnnConfig {
    /// Checks every value is in range.
    pub fn validate(&self) -> Result<()> {
        let bad = |m: &str| Err(WmError::Config(format!("mdrnn: {m}")));
        if self.latent_dim == 0
            || self.action_dim == 0
            || self.hidden_dim == 0
            || self.gaussians == 0
        {
            return bad("latent_dim, action_dim, hidden_dim and gaussians must be > 0");
        }
        if self.seq_len == 0 || self.batch_size == 0 || self.window_stride == 0 {
            return bad("seq_len, batch_size and window_stride must be > 0");
        }
        if !(self.learning_rate.is_finite() && self.learning_rate > 0.0) {
            return bad("learning_rate must be finite and > 0");
        }
        if !(self.lr_decay_factor > 0.0 && self.lr_decay_factor <= 1.0) {
            return bad("lr_decay_factor must be in (0, 1]");
        }
        if !(self.reward_weight.is_finite() && self.done_weight.is_finite()) {
            return bad("loss weights must be finite");
        }
        if !(self.grad_clip_norm.is_finite() && self.grad_clip_norm >= 0.0) {
            return bad("grad_clip_norm must be finite and >= 0");
        }
        Ok(())
    }

    /// Shape-defining part, stored in checkpoints.
    pub fn arch(&self) -> MdrnnArch {
        MdrnnArch {
            latent_dim: self.latent_dim,
            action_dim: self.action_dim,
            hidden_dim: self.hidden_dim,
            gaussians: self.gaussians,
            residual: self.residual,
        }
    }
}

/// Shape-defining configuration of an MDN-RNN.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct MdrnnArch {
    /// State dimension.
    pub latent_dim: usize,
    /// Action dimension.
    pub action_dim: usize,
    /// LSTM hidden size.
    pub hidden_dim: usize,
    /// Mixture components.
    pub gaussians: usize,
    /// Mixture means are offsets from the current state ([`MdrnnConfig::residual`]). Not a
    /// shape, but it changes what the weights mean, so it is part of the architecture that a
    /// checkpoint must match. Written only when true: sidecars from before this field
    /// (absolute means) read as false and keep their exact JSON.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub residual: bool,
}

impl MdrnnArch {
    /// Width of the head output: `(2 · latent + 1) · gaussians + 2`.
    pub fn head_dim(&self) -> usize {
        HeadLayout::of(*self).width()
    }
}

/// One LSTM layer with fused gate weights, gate order (input, forget, output, cell), as the
/// host cell of `lstm.rs`.
#[derive(Module, Debug)]
pub struct FusedLstm {
    /// Input weights `[input, 4 · hidden]`.
    w_ih: Param<Tensor<2>>,
    /// Recurrent weights `[hidden, 4 · hidden]`.
    w_hh: Param<Tensor<2>>,
    /// Gate bias `[4 · hidden]`.
    bias: Param<Tensor<1>>,
}

/// The MDN-RNN as a burn module (for training).
#[derive(Module, Debug)]
pub struct Mdrnn {
    lstm: FusedLstm,
    head: Linear,
    /// Means are offsets from the current state ([`MdrnnArch::residual`]); not a weight.
    residual: bool,
}

/// Head outputs for `N` steps.
#[derive(Clone, Debug)]
pub struct MdnOutput {
    /// Component means `[N, K, L]` (absolute: a residual model's offsets already have the
    /// current state added).
    pub mus: Tensor<3>,
    /// Component log-sigmas `[N, K, L]` (clamped to ±[`LOG_SIGMA_LIMIT`]).
    pub log_sigmas: Tensor<3>,
    /// Log mixture weights `[N, K]` (log-softmax of the logits).
    pub log_pi: Tensor<2>,
    /// Predicted reward `[N]`.
    pub reward: Tensor<1>,
    /// Done logit `[N]`.
    pub done_logit: Tensor<1>,
}

impl Mdrnn {
    /// A freshly initialised MDN-RNN (PyTorch-style uniform init, `±1/sqrt(hidden)` for the
    /// LSTM, drawn from `seed`). This is also the "untrained" M of the ablations.
    pub fn new(arch: MdrnnArch, seed: u64, device: &Device) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let (i, h) = (arch.latent_dim + arch.action_dim, arch.hidden_dim);
        let b = 1.0 / (h as f32).sqrt();
        let w_ih = param(uniform(&mut rng, i * 4 * h, b), [i, 4 * h], device);
        let w_hh = param(uniform(&mut rng, h * 4 * h, b), [h, 4 * h], device);
        // PyTorch has two bias vectors per gate; their sum is one vector in [-2b, 2b].
        let bias = param(
            (0..4 * h)
                .map(|_| rng.random_range(-b..b) + rng.random_range(-b..b))
                .collect(),
            [4 * h],
            device,
        );
        let head = linear(&mut rng, h, arch.head_dim(), device);
        Self {
            lstm: FusedLstm { w_ih, w_hh, bias },
            head,
            residual: arch.residual,
        }
    }

    /// Shape-defining configuration, read from the weights (and the residual flag).
    pub fn arch(&self, action_dim: usize) -> MdrnnArch {
        let [i, _] = self.lstm.w_ih.dims();
        let [h, _] = self.lstm.w_hh.dims();
        let [_, out] = self.head.weight.dims();
        let gaussians = (out - 2) / (2 * (i - action_dim) + 1);
        MdrnnArch {
            latent_dim: i - action_dim,
            action_dim,
            hidden_dim: h,
            gaussians,
            residual: self.residual,
        }
    }

    /// Runs the LSTM over sequences from a zero state: states `[B, T, L]`, actions
    /// `[B, T, A]`; returns the head outputs for the `B · T` steps (row `b · T + t`), with
    /// the current state added to the means of a residual model. This is what M trains
    /// with on GPUs; on the CPU, training and the held-out loss run the fused host pass of
    /// `train_step.rs`, which tests hold to this one's autodiff.
    pub fn forward(&self, states: Tensor<3>, actions: Tensor<3>, arch: MdrnnArch) -> MdnOutput {
        let [b, t, l] = states.dims();
        let current = self
            .residual
            .then(|| states.clone().detach().reshape([b * t, 1, l]));
        let h_dim = arch.hidden_dim;
        let device = states.device();
        // The inputs carry no gradient, so slicing them per step is a plain copy; projecting
        // each step separately keeps every tracked tensor small (slicing one big projection
        // of all steps costs a full-size zero fill per step in the backward pass).
        let x = Tensor::cat(vec![states, actions], 2).detach();
        let in_dim = arch.latent_dim + arch.action_dim;
        let w_ih = self.lstm.w_ih.val();
        let bias = self.lstm.bias.val().unsqueeze_dim::<2>(0);
        let w_hh = self.lstm.w_hh.val();
        let mut h = Tensor::<2>::zeros([b, h_dim], &device);
        let mut c = Tensor::<2>::zeros([b, h_dim], &device);
        let mut hs = Vec::with_capacity(t);
        for step in 0..t {
            let x_t = x.clone().narrow(1, step, 1).reshape([b, in_dim]);
            let gates = x_t.matmul(w_ih.clone()) + bias.clone() + h.matmul(w_hh.clone());
            let ifo = sigmoid(gates.clone().narrow(1, 0, SIGMOID_GATES * h_dim));
            let g = tanh(gates.narrow(1, SIGMOID_GATES * h_dim, h_dim));
            let i = ifo.clone().narrow(1, 0, h_dim);
            let f = ifo.clone().narrow(1, h_dim, h_dim);
            let o = ifo.narrow(1, 2 * h_dim, h_dim);
            c = f * c + i * g;
            h = o * tanh(c.clone());
            hs.push(h.clone());
        }
        let hs: Tensor<3> = Tensor::stack(hs, 1);
        let mut out = self.head_outputs(hs.reshape([b * t, h_dim]), arch);
        if let Some(z) = current {
            out.mus = out.mus + z;
        }
        out
    }

    fn head_outputs(&self, h: Tensor<2>, arch: MdrnnArch) -> MdnOutput {
        let [n, _] = h.dims();
        let (k, l) = (arch.gaussians, arch.latent_dim);
        let head = HeadLayout::of(arch);
        let out = self.head.forward(h);
        let part = |r: std::ops::Range<usize>| out.clone().narrow(1, r.start, r.len());
        let mus = part(head.means()).reshape([n, k, l]);
        let log_sigmas = part(head.log_sigmas())
            .reshape([n, k, l])
            .clamp(-LOG_SIGMA_LIMIT, LOG_SIGMA_LIMIT);
        let log_pi = log_softmax(part(head.logits()), 1);
        let reward = part(head.reward()..head.reward() + 1).reshape([n]);
        let done_logit = part(head.done()..head.done() + 1).reshape([n]);
        MdnOutput {
            mus,
            log_sigmas,
            log_pi,
            reward,
            done_logit,
        }
    }

    /// A plain-Rust copy of the weights for fast single-step inference in rollouts.
    pub fn to_cell(&self, action_dim: usize) -> Result<MdrnnCell> {
        let w = self.host_weights()?;
        Ok(MdrnnCell {
            arch: self.arch(action_dim),
            w_ih: w.w_ih,
            w_hh: w.w_hh,
            bias: w.bias,
            head_w: w.head_w,
            head_b: w.head_b,
        })
    }

    /// The weights as host buffers, in the layout of [`HostWeights`].
    pub(crate) fn host_weights(&self) -> Result<HostWeights> {
        let head_b = match &self.head.bias {
            Some(b) => to_vec(b.val())?,
            None => vec![0.0; self.head.weight.dims()[1]],
        };
        Ok(HostWeights {
            w_ih: to_vec(self.lstm.w_ih.val())?,
            w_hh: to_vec(self.lstm.w_hh.val())?,
            bias: to_vec(self.lstm.bias.val())?,
            head_w: to_vec(self.head.weight.val())?,
            head_b,
        })
    }

    /// Host gradients in the layout of [`HostWeights`] as the gradients of this module's
    /// parameters, on `device`, for the optimizer.
    pub(crate) fn gradients_of(&self, g: HostWeights, device: &Device) -> GradientsParams {
        fn put<const D: usize>(
            grads: &mut GradientsParams,
            param: &Param<Tensor<D>>,
            values: Vec<f32>,
            device: &Device,
        ) {
            let data = TensorData::new(values, param.dims());
            grads.register(param.id, Tensor::<D>::from_data(data, device));
        }
        let mut grads = GradientsParams::new();
        put(&mut grads, &self.lstm.w_ih, g.w_ih, device);
        put(&mut grads, &self.lstm.w_hh, g.w_hh, device);
        put(&mut grads, &self.lstm.bias, g.bias, device);
        put(&mut grads, &self.head.weight, g.head_w, device);
        if let Some(b) = &self.head.bias {
            put(&mut grads, b, g.head_b, device);
        }
        grads
    }
}

/// GMM negative log-likelihood of `target` `[N, L]` under the mixtures (`mus`, `log_sigmas`
/// `[N, K, L]`, `log_pi` `[N, K]` normalised log weights), summed over the `L` dimensions and
/// averaged over the `N` rows. Log-sum-exp over the components subtracts the (detached)
/// maximum, so extreme log-likelihoods neither overflow nor give NaN.
pub fn gmm_nll(
    target: Tensor<2>,
    mus: Tensor<3>,
    log_sigmas: Tensor<3>,
    log_pi: Tensor<2>,
) -> Tensor<1> {
    let [n, l] = target.dims();
    let [_, k, _] = mus.dims();
    let z = target.unsqueeze_dim::<3>(1);
    let log_sigmas = log_sigmas.clamp(-LOG_SIGMA_LIMIT, LOG_SIGMA_LIMIT);
    let scaled = (z - mus) * log_sigmas.clone().neg().exp();
    // Per-component log-likelihood [N, K]: sum over dims of -s²/2 - log σ - ln(2π)/2.
    let ll = (scaled.square().mul_scalar(-0.5) - log_sigmas)
        .sum_dim(2)
        .reshape([n, k])
        .sub_scalar(HALF_LN_2PI * l as f32);
    let x = ll + log_pi;
    let m = x.clone().max_dim(1).detach();
    let lse = (x - m.clone()).exp().sum_dim(1).log() + m;
    lse.mean().neg()
}

/// Binary cross-entropy with logits, averaged: `max(x,0) − x·y + ln(1 + e^{−|x|})`.
pub(crate) fn bce_with_logits(logits: Tensor<1>, targets: Tensor<1>) -> Tensor<1> {
    let stable = logits.clone().abs().neg().exp().add_scalar(1.0).log();
    (relu(logits.clone()) - logits * targets + stable).mean()
}

/// Saves an MDN-RNN as checkpoint `name` in `dir`.
pub fn save_mdrnn(
    model: &Mdrnn,
    config: &MdrnnConfig,
    dir: &Path,
    name: &str,
    metrics: Option<&MdrnnMetrics>,
) -> Result<()> {
    let arch = config.arch();
    checkpoint::save_trained(model, dir, name, ARCHITECTURE, &arch, config, metrics)
}

/// Loads an MDN-RNN checkpoint that must have the shape `expected`.
pub fn load_mdrnn(
    dir: &Path,
    name: &str,
    expected: MdrnnArch,
    device: &Device,
) -> Result<(Mdrnn, CheckpointInfo)> {
    let arch_json = serde_json::to_value(expected).unwrap_or_default();
    checkpoint::load_module(
        Mdrnn::new(expected, 0, device),
        dir,
        name,
        ARCHITECTURE,
        &arch_json,
    )
}

#[cfg(test)]
mod tests;
