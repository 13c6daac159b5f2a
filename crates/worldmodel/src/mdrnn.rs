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
//! Training uses a burn module with its own fused LSTM ([`Mdrnn`]); rollouts use a plain-Rust
//! copy of the weights ([`MdrnnCell`]), which steps batch 1 without tensor overheads.

use crate::adam::{AdamParams, HostAdam};
use crate::checkpoint::{self, CheckpointInfo, TrainState};
use crate::init::{param, uniform};
use crate::vae::{linear, to_vec};
use crate::{EpochProgress, Result, WmError};
use burn::module::{Module, ModuleVisitor, Param};
use burn::nn::Linear;
use burn::optim::GradientsParams;
use burn::tensor::activation::{log_softmax, relu, sigmoid, tanh};
use burn::tensor::{Device, Tensor, TensorData};
use rand::seq::SliceRandom;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};
use std::path::Path;
use std::time::Instant;

/// Architecture id written into checkpoints.
pub const ARCHITECTURE: &str = "mdrnn-lstm-gmm-v1";
/// Log-sigmas are clamped to `[-LOG_SIGMA_LIMIT, LOG_SIGMA_LIMIT]` (σ between 9e-4 and 1 100)
/// so the log-likelihood stays finite in f32 whatever the network outputs.
pub const LOG_SIGMA_LIMIT: f32 = 7.0;
const HALF_LN_2PI: f32 = 0.918_938_5;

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
        (2 * self.latent_dim + 1) * self.gaussians + 2
    }
}

/// One LSTM layer with fused gate weights, gate order (input, forget, output, cell).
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
    /// the current state added to the means of a residual model.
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
            let ifo = sigmoid(gates.clone().narrow(1, 0, 3 * h_dim));
            let g = tanh(gates.narrow(1, 3 * h_dim, h_dim));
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
        let out = self.head.forward(h);
        let mus = out.clone().narrow(1, 0, k * l).reshape([n, k, l]);
        let log_sigmas = out
            .clone()
            .narrow(1, k * l, k * l)
            .reshape([n, k, l])
            .clamp(-LOG_SIGMA_LIMIT, LOG_SIGMA_LIMIT);
        let log_pi = log_softmax(out.clone().narrow(1, 2 * k * l, k), 1);
        let reward = out.clone().narrow(1, 2 * k * l + k, 1).reshape([n]);
        let done_logit = out.narrow(1, 2 * k * l + k + 1, 1).reshape([n]);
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
        Ok(MdrnnCell {
            arch: self.arch(action_dim),
            w_ih: to_vec(self.lstm.w_ih.val())?,
            w_hh: to_vec(self.lstm.w_hh.val())?,
            bias: to_vec(self.lstm.bias.val())?,
            head_w: to_vec(self.head.weight.val())?,
            head_b: match &self.head.bias {
                Some(b) => to_vec(b.val())?,
                None => vec![0.0; self.arch(action_dim).head_dim()],
            },
        })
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
fn bce_with_logits(logits: Tensor<1>, targets: Tensor<1>) -> Tensor<1> {
    let stable = logits.clone().abs().neg().exp().add_scalar(1.0).log();
    (relu(logits.clone()) - logits * targets + stable).mean()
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

    fn check(&self, l: usize, a: usize) -> Result<()> {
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

/// Result of [`train_mdrnn`]. NLLs are GMM negative log-likelihoods of the next state in nats
/// per state dimension (lower is better; can be negative for a sharp density).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MdrnnMetrics {
    /// Training GMM NLL per dimension, mean over the last epoch.
    pub train_nll: f64,
    /// Held-out GMM NLL per dimension of the returned (best) model.
    pub test_nll: f64,
    /// Held-out NLL per dimension of the baseline "next state = this state" under a diagonal
    /// Gaussian whose per-dimension variance is fitted to the training deltas.
    pub baseline_nll: f64,
    /// Held-out squared error per state dimension of the returned model's point prediction,
    /// the mixture mean `Σ_k π_k μ_k` (standardised units for keypoints).
    pub test_mean_sq_error: f64,
    /// The same for the prediction "next state = this state": the mean squared one-step
    /// change. Below it, M predicts how the state changes, not only how much it varies.
    pub baseline_sq_error: f64,
    /// Held-out total loss (the training objective) of the returned model.
    pub test_loss: f64,
    /// Held-out reward MSE of the returned model.
    pub test_reward_mse: f64,
    /// Epochs run in total, including those before a resume.
    pub epochs: usize,
    /// Epoch (from 1) of the best test loss.
    pub best_epoch: usize,
    /// Training throughput over this run, sequences per second.
    pub sequences_per_s: f64,
    /// Per-epoch training loss.
    pub train_loss_history: Vec<f64>,
    /// Per-epoch test loss.
    pub test_loss_history: Vec<f64>,
    /// Epoch the run resumed from (0 when it started from scratch).
    pub resumed_from_epoch: usize,
}

/// A window of an episode: (episode index, start step).
type Window = (usize, usize);

fn windows(episodes: &[SequenceEpisode], seq_len: usize, stride: usize) -> Vec<Window> {
    let mut out = Vec::new();
    for (e, ep) in episodes.iter().enumerate() {
        if ep.len() >= seq_len {
            let mut s = 0;
            while s + seq_len <= ep.len() {
                out.push((e, s));
                s += stride;
            }
        }
    }
    out
}

/// A batch assembled on the host.
struct Batch {
    states: Vec<f32>,
    actions: Vec<f32>,
    next: Vec<f32>,
    rewards: Vec<f32>,
    dones: Vec<f32>,
    b: usize,
}

fn assemble(episodes: &[SequenceEpisode], wins: &[Window], cfg: &MdrnnConfig) -> Batch {
    let (l, a, t) = (cfg.latent_dim, cfg.action_dim, cfg.seq_len);
    let b = wins.len();
    let mut batch = Batch {
        states: Vec::with_capacity(b * t * l),
        actions: Vec::with_capacity(b * t * a),
        next: Vec::with_capacity(b * t * l),
        rewards: Vec::with_capacity(b * t),
        dones: Vec::with_capacity(b * t),
        b,
    };
    for &(e, s) in wins {
        let ep = &episodes[e];
        batch
            .states
            .extend_from_slice(&ep.states[s * l..(s + t) * l]);
        batch
            .next
            .extend_from_slice(&ep.states[(s + 1) * l..(s + t + 1) * l]);
        batch
            .actions
            .extend_from_slice(&ep.actions[s * a..(s + t) * a]);
        batch.rewards.extend_from_slice(&ep.rewards[s..s + t]);
        batch.dones.extend_from_slice(&ep.dones[s..s + t]);
    }
    batch
}

/// Loss terms of a batch.
struct BatchLoss {
    /// The training objective.
    total: Tensor<1>,
    /// GMM NLL summed over the state dimensions, mean over steps.
    nll: Tensor<1>,
    /// Reward MSE.
    reward_mse: Tensor<1>,
    /// Squared error of the mixture's mean `Σ_k π_k μ_k` against the next state, summed over
    /// the dimensions, mean over steps (only when asked for: held-out evaluation).
    mean_sq_error: Option<Tensor<1>>,
}

fn batch_loss(
    model: &Mdrnn,
    batch: &Batch,
    cfg: &MdrnnConfig,
    device: &Device,
    with_mean_error: bool,
) -> BatchLoss {
    let (l, a, t, b) = (cfg.latent_dim, cfg.action_dim, cfg.seq_len, batch.b);
    let arch = cfg.arch();
    let mk3 = |v: &[f32], d: usize| {
        Tensor::<3>::from_data(TensorData::new(v.to_vec(), [b, t, d]), device)
    };
    let out = model.forward(mk3(&batch.states, l), mk3(&batch.actions, a), arch);
    let next = Tensor::<2>::from_data(TensorData::new(batch.next.clone(), [b * t, l]), device);
    let rewards = Tensor::<1>::from_data(TensorData::new(batch.rewards.clone(), [b * t]), device);
    let dones = Tensor::<1>::from_data(TensorData::new(batch.dones.clone(), [b * t]), device);
    let mean_sq_error = with_mean_error.then(|| {
        let w = out.log_pi.clone().exp().unsqueeze_dim::<3>(2);
        let mean = (out.mus.clone() * w).sum_dim(1).reshape([b * t, l]);
        (mean - next.clone()).square().sum_dim(1).mean()
    });
    let nll = gmm_nll(next, out.mus, out.log_sigmas, out.log_pi);
    let mse = (out.reward - rewards).square().mean();
    let bce = bce_with_logits(out.done_logit, dones);
    let total =
        (nll.clone() + mse.clone().mul_scalar(cfg.reward_weight) + bce.mul_scalar(cfg.done_weight))
            .div_scalar((l + 2) as f64);
    BatchLoss {
        total,
        nll,
        reward_mse: mse,
        mean_sq_error,
    }
}

/// Held-out metrics of a model, averaged over windows.
#[derive(Clone, Copy, Debug)]
struct Eval {
    /// Total loss (the training objective).
    loss: f64,
    /// GMM NLL per state dimension.
    nll: f64,
    /// Reward MSE.
    reward_mse: f64,
    /// Squared error per state dimension of the mixture's mean prediction.
    mean_sq_error: f64,
}

/// Held-out metrics, averaged over windows.
fn evaluate(
    model: &Mdrnn,
    episodes: &[SequenceEpisode],
    wins: &[Window],
    cfg: &MdrnnConfig,
    device: &Device,
) -> Result<Eval> {
    let model = model.valid();
    let (mut tot, mut nll, mut mse, mut sq, mut n) = (0.0, 0.0, 0.0, 0.0, 0.0);
    for chunk in wins.chunks(cfg.batch_size.max(64)) {
        let batch = assemble(episodes, chunk, cfg);
        let loss = batch_loss(&model, &batch, cfg, device, true);
        let w = chunk.len() as f64;
        tot += scalar(loss.total)? * w;
        nll += scalar(loss.nll)? * w;
        mse += scalar(loss.reward_mse)? * w;
        if let Some(e) = loss.mean_sq_error {
            sq += scalar(e)? * w;
        }
        n += w;
    }
    let l = cfg.latent_dim as f64;
    Ok(Eval {
        loss: tot / n,
        nll: nll / n / l,
        reward_mse: mse / n,
        mean_sq_error: sq / n / l,
    })
}

fn scalar(t: Tensor<1>) -> Result<f64> {
    let v = t.into_scalar::<f32>() as f64;
    if v.is_finite() {
        Ok(v)
    } else {
        Err(WmError::Diverged(format!("mdrnn loss {v}")))
    }
}

/// Per-dimension variance of the one-step deltas over the training windows' steps.
fn delta_variance(episodes: &[SequenceEpisode], wins: &[Window], cfg: &MdrnnConfig) -> Vec<f64> {
    let l = cfg.latent_dim;
    let mut var = vec![0f64; l];
    let mut n = 0usize;
    for &(e, s) in wins {
        let st = &episodes[e].states;
        for step in s..s + cfg.seq_len {
            for d in 0..l {
                let delta = (st[(step + 1) * l + d] - st[step * l + d]) as f64;
                var[d] += delta * delta;
            }
            n += 1;
        }
    }
    var.iter()
        .map(|v| (v / n.max(1) as f64).max(1e-8))
        .collect()
}

/// NLL per dimension of "next = this" under N(0, var) deltas, over the windows' steps.
fn baseline_nll(
    episodes: &[SequenceEpisode],
    wins: &[Window],
    cfg: &MdrnnConfig,
    var: &[f64],
) -> f64 {
    let l = cfg.latent_dim;
    let (mut sum, mut n) = (0.0, 0usize);
    for &(e, s) in wins {
        let st = &episodes[e].states;
        for step in s..s + cfg.seq_len {
            for d in 0..l {
                let delta = (st[(step + 1) * l + d] - st[step * l + d]) as f64;
                sum += 0.5 * (2.0 * std::f64::consts::PI * var[d]).ln()
                    + delta * delta / (2.0 * var[d]);
            }
            n += 1;
        }
    }
    sum / (n.max(1) * l) as f64
}

/// Trains an MDN-RNN on sequences cut from `train` episodes, early-stopping on `test`.
///
/// Windows of `seq_len` steps start every `window_stride` steps of each episode (episodes
/// shorter than `seq_len` are skipped); each window runs from a zero LSTM state with full
/// backpropagation through time. Checkpoints as [`crate::train_vae`], with names `mdrnn`
/// (best) and `mdrnn_last` (resumable). Returns the best model (on `device`) and metrics.
pub fn train_mdrnn(
    config: &MdrnnConfig,
    train: &[SequenceEpisode],
    test: &[SequenceEpisode],
    device: &Device,
    progress: &mut dyn FnMut(&EpochProgress),
    checkpoint_dir: Option<&Path>,
) -> Result<(Mdrnn, MdrnnMetrics)> {
    config.validate()?;
    for ep in train.iter().chain(test) {
        ep.check(config.latent_dim, config.action_dim)?;
    }
    let train_w = windows(train, config.seq_len, config.window_stride);
    let test_w = windows(test, config.seq_len, config.window_stride);
    if train_w.is_empty() || test_w.is_empty() {
        return Err(WmError::Data(format!(
            "mdrnn training needs episodes of at least seq_len = {} steps in both splits (got {} and {} windows)",
            config.seq_len,
            train_w.len(),
            test_w.len()
        )));
    }
    let var = delta_variance(train, &train_w, config);
    let baseline = baseline_nll(test, &test_w, config, &var);
    let baseline_sq =
        delta_variance(test, &test_w, config).iter().sum::<f64>() / config.latent_dim as f64;

    let arch = config.arch();
    let arch_json = serde_json::to_value(arch).unwrap_or_default();
    let config_json = serde_json::to_value(config).unwrap_or_default();
    let ad_device = device.clone().autodiff();
    let mut model = Mdrnn::new(arch, config.seed, &ad_device);
    let mut optim = HostAdam::new(AdamParams::default());
    let mut state = TrainState::new(config.learning_rate);
    let mut best: Option<(Mdrnn, Eval)> = None;
    let mut history: (Vec<f64>, Vec<f64>) = (Vec::new(), Vec::new());

    if config.resume
        && let Some(dir) = checkpoint_dir
        && checkpoint::exists(dir, "mdrnn_last")
    {
        let (m, info) =
            checkpoint::load_module(model, dir, "mdrnn_last", ARCHITECTURE, &arch_json)?;
        model = m;
        optim = HostAdam::load(AdamParams::default(), &model, dir, "mdrnn_last")?;
        state = info.train_state.clone().unwrap_or(state);
        let hist = |k: &str| {
            info.metrics
                .get(k)
                .and_then(|v| serde_json::from_value(v.clone()).ok())
        };
        history.0 = hist("train_loss_history").unwrap_or_default();
        history.1 = hist("test_loss_history").unwrap_or_default();
        if checkpoint::exists(dir, "mdrnn") {
            let (b, binfo) = checkpoint::load_module(
                Mdrnn::new(arch, config.seed, device),
                dir,
                "mdrnn",
                ARCHITECTURE,
                &arch_json,
            )?;
            let get = |k: &str| {
                binfo
                    .metrics
                    .get(k)
                    .and_then(|v| v.as_f64())
                    .unwrap_or(f64::NAN)
            };
            let eval = Eval {
                loss: get("test_loss"),
                nll: get("test_nll"),
                reward_mse: get("test_reward_mse"),
                mean_sq_error: get("test_mean_sq_error"),
            };
            best = Some((b, eval));
        }
    }
    let resumed_from = state.epoch;
    let mut order = train_w.clone();
    let (mut seqs, mut train_s) = (0usize, 0.0f64);
    let mut last_nll = f64::NAN;

    let make_metrics = |state: &TrainState,
                        best: &Option<(Mdrnn, Eval)>,
                        last_nll: f64,
                        history: &(Vec<f64>, Vec<f64>),
                        seqs: usize,
                        train_s: f64| {
        let nan = Eval {
            loss: f64::NAN,
            nll: f64::NAN,
            reward_mse: f64::NAN,
            mean_sq_error: f64::NAN,
        };
        let eval = best.as_ref().map(|b| b.1).unwrap_or(nan);
        MdrnnMetrics {
            train_nll: last_nll,
            test_nll: eval.nll,
            baseline_nll: baseline,
            test_mean_sq_error: eval.mean_sq_error,
            baseline_sq_error: baseline_sq,
            test_loss: state.best_loss,
            test_reward_mse: eval.reward_mse,
            epochs: state.epoch,
            best_epoch: state.best_epoch,
            sequences_per_s: seqs as f64 / train_s.max(1e-9),
            train_loss_history: history.0.clone(),
            test_loss_history: history.1.clone(),
            resumed_from_epoch: resumed_from,
        }
    };

    while state.epoch < config.max_epochs
        && state.epochs_since_best < config.early_stop_patience.max(1)
    {
        let t0 = Instant::now();
        // Seeded per epoch, so a resumed run shuffles exactly as an uninterrupted one would.
        let mut rng = ChaCha8Rng::seed_from_u64(crate::vae::epoch_seed(config.seed, state.epoch));
        order.clone_from(&train_w);
        order.shuffle(&mut rng);
        let (mut sum_loss, mut sum_nll) = (0.0, 0.0);
        for chunk in order.chunks(config.batch_size) {
            let batch = assemble(train, chunk, config);
            let BatchLoss {
                total: loss, nll, ..
            } = batch_loss(&model, &batch, config, &ad_device, false);
            let w = chunk.len() as f64;
            sum_loss += scalar(loss.clone())? * w;
            sum_nll += scalar(nll)? * w;
            let mut grads = GradientsParams::from_grads(loss.backward(), &model);
            if config.grad_clip_norm > 0.0 {
                clip_grad_norm(&model, &mut grads, config.grad_clip_norm)?;
            }
            model = optim.step(state.learning_rate, model, grads)?;
        }
        train_s += t0.elapsed().as_secs_f64();
        seqs += order.len();
        state.epoch += 1;
        let n = order.len() as f64;
        last_nll = sum_nll / n / config.latent_dim as f64;
        let eval = evaluate(&model, test, &test_w, config, &ad_device)?;
        let test_loss = eval.loss;
        history.0.push(sum_loss / n);
        history.1.push(test_loss);
        let lr_used = state.learning_rate;
        let improved = state.record(test_loss, config.plateau_patience, config.lr_decay_factor);
        if improved || best.is_none() {
            best = Some((model.valid(), eval));
        }
        let metrics = make_metrics(&state, &best, last_nll, &history, seqs, train_s);
        if let Some(dir) = checkpoint_dir {
            let mj = serde_json::to_value(&metrics).unwrap_or_default();
            if improved && let Some((b, _)) = &best {
                let info = CheckpointInfo::new(
                    ARCHITECTURE,
                    arch_json.clone(),
                    config_json.clone(),
                    mj.clone(),
                    b,
                );
                checkpoint::save_module(b, dir, "mdrnn", &info)?;
            }
            let mut info = CheckpointInfo::new(
                ARCHITECTURE,
                arch_json.clone(),
                config_json.clone(),
                mj,
                &model,
            );
            info.train_state = Some(state.clone());
            checkpoint::save_module(&model, dir, "mdrnn_last", &info)?;
            optim.save(&model, dir, "mdrnn_last")?;
        }
        progress(&EpochProgress {
            epoch: state.epoch,
            max_epochs: config.max_epochs,
            train_loss: sum_loss / n,
            test_loss,
            learning_rate: lr_used,
            epoch_s: t0.elapsed().as_secs_f64(),
        });
    }
    let metrics = make_metrics(&state, &best, last_nll, &history, seqs, train_s);
    let model = best
        .map(|b| b.0)
        .unwrap_or_else(|| model.valid())
        .to_device(device);
    Ok((model, metrics))
}

/// Rescales `grads` in place so that their global L2 norm is at most `max_norm`. The norm is
/// summed on the host in f64 in the module's parameter order, so it does not depend on the
/// thread count.
fn clip_grad_norm<M: Module>(module: &M, grads: &mut GradientsParams, max_norm: f64) -> Result<()> {
    struct SquaredNorm<'a> {
        grads: &'a GradientsParams,
        sum: f64,
        error: Option<WmError>,
    }
    impl ModuleVisitor for SquaredNorm<'_> {
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            if let Some(g) = self.grads.get::<D>(param.id) {
                match to_vec(g) {
                    Ok(v) => self.sum += v.iter().map(|x| (*x as f64) * (*x as f64)).sum::<f64>(),
                    Err(e) => self.error = Some(e),
                }
            }
        }
    }
    struct Scale<'a> {
        grads: &'a mut GradientsParams,
        factor: f64,
    }
    impl ModuleVisitor for Scale<'_> {
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            if let Some(g) = self.grads.remove::<D>(param.id) {
                self.grads.register(param.id, g.mul_scalar(self.factor));
            }
        }
    }
    let mut norm = SquaredNorm {
        grads,
        sum: 0.0,
        error: None,
    };
    module.visit(&mut norm);
    if let Some(e) = norm.error {
        return Err(e);
    }
    let total = norm.sum.sqrt();
    if !total.is_finite() {
        return Err(WmError::Diverged(format!("mdrnn gradient norm {total}")));
    }
    if total > max_norm {
        module.visit(&mut Scale {
            grads,
            factor: max_norm / total,
        });
    }
    Ok(())
}

/// Saves an MDN-RNN as checkpoint `name` in `dir`.
pub fn save_mdrnn(
    model: &Mdrnn,
    config: &MdrnnConfig,
    dir: &Path,
    name: &str,
    metrics: Option<&MdrnnMetrics>,
) -> Result<()> {
    let info = CheckpointInfo::new(
        ARCHITECTURE,
        serde_json::to_value(config.arch()).unwrap_or_default(),
        serde_json::to_value(config).unwrap_or_default(),
        metrics
            .and_then(|m| serde_json::to_value(m).ok())
            .unwrap_or_default(),
        model,
    );
    checkpoint::save_module(model, dir, name, &info)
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

/// LSTM state of a batch of rollouts, plain Rust.
#[derive(Clone, Debug, PartialEq)]
pub struct LstmState {
    /// Hidden state `B × H`, row-major; this is the `h` the controller sees.
    pub h: Vec<f32>,
    /// Cell state `B × H`.
    pub c: Vec<f32>,
    /// Batch size `B`.
    pub batch: usize,
}

/// Mixture over the next state for one batch element.
#[derive(Clone, Debug, PartialEq)]
pub struct Mixture {
    /// Means `K × L`, absolute (a residual model's step adds the current state).
    pub means: Vec<f32>,
    /// Log-sigmas `K × L` (clamped to ±[`LOG_SIGMA_LIMIT`]).
    pub log_sigmas: Vec<f32>,
    /// Normalised log weights `K`.
    pub log_pi: Vec<f32>,
    /// Predicted reward.
    pub reward: f32,
    /// Done logit (done probability is its sigmoid).
    pub done_logit: f32,
}

impl Mixture {
    /// Negative log-likelihood of `z` (summed over dimensions), computed on the host with the
    /// same log-sum-exp as [`gmm_nll`].
    pub fn nll(&self, z: &[f32]) -> f32 {
        let l = z.len();
        let k = self.log_pi.len();
        let lls: Vec<f32> = (0..k)
            .map(|c| {
                let mut ll = self.log_pi[c] - HALF_LN_2PI * l as f32;
                let means = &self.means[c * l..(c + 1) * l];
                let log_sigmas = &self.log_sigmas[c * l..(c + 1) * l];
                for ((zd, m), ls) in z.iter().zip(means).zip(log_sigmas) {
                    let ls = ls.clamp(-LOG_SIGMA_LIMIT, LOG_SIGMA_LIMIT);
                    let s = (zd - m) * (-ls).exp();
                    ll += -0.5 * s * s - ls;
                }
                ll
            })
            .collect();
        let m = lls.iter().cloned().fold(f32::NEG_INFINITY, f32::max);
        -(m + lls.iter().map(|v| (v - m).exp()).sum::<f32>().ln())
    }
}

/// Plain-Rust MDN-RNN for single-step inference in rollouts (no burn, no allocation beyond
/// the outputs). Built from a trained [`Mdrnn`] with [`Mdrnn::to_cell`], or seeded random for
/// the "untrained" ablations with [`MdrnnCell::untrained`].
#[derive(Clone, Debug, PartialEq)]
pub struct MdrnnCell {
    arch: MdrnnArch,
    w_ih: Vec<f32>,
    w_hh: Vec<f32>,
    bias: Vec<f32>,
    head_w: Vec<f32>,
    head_b: Vec<f32>,
}

fn sigmoid_f(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

/// `out += x · W` for a row-major `W` of `x.len()` rows of `out.len()` columns.
///
/// Element-wise multiply-adds in a fixed order (no reduction is reordered and Rust never
/// fuses a multiply and an add), so the AVX2 build of this loop ([`rows_acc`]) gives
/// bit-identical results to the portable one; it only processes 8 lanes at a time.
#[inline(always)]
fn axpy_rows_portable(out: &mut [f32], x: &[f32], w: &[f32]) {
    let n = out.len();
    for (&xi, row) in x.iter().zip(w.chunks_exact(n)) {
        for (o, &wv) in out.iter_mut().zip(row) {
            *o += xi * wv;
        }
    }
}

/// [`axpy_rows_portable`] for four rows at once: keeps each output in a register across the
/// four multiply-adds, in the same order, so the result is bit-identical with a quarter of
/// the loads and stores of `out`.
#[inline(always)]
fn axpy4_portable(out: &mut [f32], x: [f32; 4], w: &[f32]) {
    let n = out.len();
    let (r0, rest) = w.split_at(n);
    let (r1, rest) = rest.split_at(n);
    let (r2, r3) = rest.split_at(n);
    let [x0, x1, x2, x3] = x;
    for ((((o, a), b), c), d) in out.iter_mut().zip(r0).zip(r1).zip(r2).zip(r3) {
        *o = *o + x0 * a + x1 * b + x2 * c + x3 * d;
    }
}

/// `out[b] += x[b][off..off + len] · W` for every batch row `b`, with `x` rows of `stride`
/// values and `W` row-major with `len` rows of `out.len() / B` columns. Each weight row is
/// loaded once and applied to all rows; per output the accumulation order is the same as
/// [`axpy_rows_portable`] on that row alone, so batching does not change any bit.
fn rows_acc(out: &mut [f32], x: &[f32], stride: usize, off: usize, len: usize, w: &[f32]) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU supports AVX2, checked just above.
        unsafe { rows_acc_avx2(out, x, stride, off, len, w) };
        return;
    }
    rows_acc_portable(out, x, stride, off, len, w);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn rows_acc_avx2(out: &mut [f32], x: &[f32], stride: usize, off: usize, len: usize, w: &[f32]) {
    rows_acc_portable(out, x, stride, off, len, w);
}

#[inline(always)]
fn rows_acc_portable(out: &mut [f32], x: &[f32], stride: usize, off: usize, len: usize, w: &[f32]) {
    let batch = x.len() / stride.max(1);
    let n = out.len() / batch.max(1);
    let blocks = len / 4;
    for blk in 0..blocks {
        let rows = &w[blk * 4 * n..(blk + 1) * 4 * n];
        for bi in 0..batch {
            let xs = &x[bi * stride + off + blk * 4..];
            axpy4_portable(
                &mut out[bi * n..(bi + 1) * n],
                [xs[0], xs[1], xs[2], xs[3]],
                rows,
            );
        }
    }
    for i in blocks * 4..len {
        let row = &w[i * n..(i + 1) * n];
        for bi in 0..batch {
            let xi = x[bi * stride + off + i];
            axpy_rows_portable(&mut out[bi * n..(bi + 1) * n], &[xi], row);
        }
    }
}

impl MdrnnCell {
    /// The MDN-RNN at its seeded random initialisation ("untrained" M), identical to
    /// `Mdrnn::new(arch, seed, ..).to_cell(..)`.
    pub fn untrained(arch: MdrnnArch, seed: u64) -> Result<Self> {
        Mdrnn::new(arch, seed, &Device::flex()).to_cell(arch.action_dim)
    }

    /// Shape of the model.
    pub fn arch(&self) -> MdrnnArch {
        self.arch
    }

    /// Zero state for `batch` rollouts.
    pub fn initial_state(&self, batch: usize) -> LstmState {
        let h = self.arch.hidden_dim;
        LstmState {
            h: vec![0.0; batch * h],
            c: vec![0.0; batch * h],
            batch,
        }
    }

    /// One step for a batch: states `z` (`B × L`), actions `a` (`B × A`). Returns the mixture
    /// over each next state and the new LSTM state (whose `h` is the controller's input).
    pub fn step(
        &self,
        z: &[f32],
        a: &[f32],
        state: &LstmState,
    ) -> Result<(Vec<Mixture>, LstmState)> {
        let MdrnnArch {
            latent_dim: l,
            action_dim: ad,
            hidden_dim: hd,
            gaussians: k,
            ..
        } = self.arch;
        let b = state.batch;
        if z.len() != b * l
            || a.len() != b * ad
            || state.h.len() != b * hd
            || state.c.len() != b * hd
        {
            return Err(WmError::Data(format!(
                "mdrnn step: expected {b}×{l} states, {b}×{ad} actions and {b}×{hd} LSTM state"
            )));
        }
        let mut next = LstmState {
            h: vec![0.0; b * hd],
            c: vec![0.0; b * hd],
            batch: b,
        };
        // Gate pre-activations of the whole batch, `B × 4H`; every weight row is read once
        // per step and applied to all batch elements.
        let mut gates: Vec<f32> = self.bias.repeat(b);
        rows_acc(&mut gates, z, l, 0, l, &self.w_ih[..l * 4 * hd]);
        rows_acc(&mut gates, a, ad, 0, ad, &self.w_ih[l * 4 * hd..]);
        rows_acc(&mut gates, &state.h, hd, 0, hd, &self.w_hh);
        for i in 0..b {
            let g_i = &gates[i * 4 * hd..(i + 1) * 4 * hd];
            let c_old = &state.c[i * hd..(i + 1) * hd];
            for j in 0..hd {
                let ig = sigmoid_f(g_i[j]);
                let fg = sigmoid_f(g_i[hd + j]);
                let og = sigmoid_f(g_i[2 * hd + j]);
                let g = g_i[3 * hd + j].tanh();
                let c = fg * c_old[j] + ig * g;
                next.c[i * hd + j] = c;
                next.h[i * hd + j] = og * c.tanh();
            }
        }
        let head_dim = self.arch.head_dim();
        let mut out: Vec<f32> = self.head_b.repeat(b);
        rows_acc(&mut out, &next.h, hd, 0, hd, &self.head_w);
        let mut mixtures = Vec::with_capacity(b);
        for (o, z_i) in out.chunks_exact(head_dim).zip(z.chunks_exact(l)) {
            let logits = &o[2 * k * l..2 * k * l + k];
            let m = logits.iter().cloned().fold(f32::NEG_INFINITY, f32::max);
            let lse = m + logits.iter().map(|v| (v - m).exp()).sum::<f32>().ln();
            let mut means = o[..k * l].to_vec();
            if self.arch.residual {
                for comp in means.chunks_exact_mut(l) {
                    comp.iter_mut().zip(z_i).for_each(|(m, zd)| *m += zd);
                }
            }
            mixtures.push(Mixture {
                means,
                log_sigmas: o[k * l..2 * k * l]
                    .iter()
                    .map(|v| v.clamp(-LOG_SIGMA_LIMIT, LOG_SIGMA_LIMIT))
                    .collect(),
                log_pi: logits.iter().map(|v| v - lse).collect(),
                reward: o[2 * k * l + k],
                done_logit: o[2 * k * l + k + 1],
            });
        }
        Ok((mixtures, next))
    }
}

/// Samples a next state from a mixture at temperature `tau` (World Models): component
/// weights `softmax(log_pi / tau)`, then the component's Gaussian with σ scaled by `sqrt(tau)`.
/// `tau = 0` (or below) returns the mean of the most likely component.
pub fn sample_next(mixture: &Mixture, tau: f32, rng: &mut ChaCha8Rng) -> Vec<f32> {
    let k = mixture.log_pi.len();
    let l = mixture.means.len() / k.max(1);
    let comp = if tau <= 0.0 || !tau.is_finite() {
        (0..k)
            .max_by(|&a, &b| mixture.log_pi[a].total_cmp(&mixture.log_pi[b]))
            .unwrap_or(0)
    } else {
        let scaled: Vec<f32> = mixture.log_pi.iter().map(|v| v / tau).collect();
        let m = scaled.iter().cloned().fold(f32::NEG_INFINITY, f32::max);
        let w: Vec<f32> = scaled.iter().map(|v| (v - m).exp()).collect();
        let total: f32 = w.iter().sum();
        let mut u = rng.random::<f32>() * total;
        let mut c = k - 1;
        for (i, wi) in w.iter().enumerate() {
            if u < *wi {
                c = i;
                break;
            }
            u -= wi;
        }
        c
    };
    let scale = if tau > 0.0 && tau.is_finite() {
        tau.sqrt()
    } else {
        0.0
    };
    (0..l)
        .map(|d| {
            let eps: f32 = StandardNormal.sample(rng);
            mixture.means[comp * l + d] + mixture.log_sigmas[comp * l + d].exp() * scale * eps
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn t2(v: Vec<f32>, s: [usize; 2]) -> Tensor<2> {
        Tensor::from_data(TensorData::new(v, s), &Device::flex())
    }
    fn t3(v: Vec<f32>, s: [usize; 3]) -> Tensor<3> {
        Tensor::from_data(TensorData::new(v, s), &Device::flex())
    }

    #[test]
    fn gmm_nll_matches_hand_computed_single_gaussian() {
        // z = 1.5, mu = 0.5, sigma = 2: NLL = ln(2π)/2 + ln 2 + 1/(2·4).
        let expected = 0.5 * (2.0 * std::f64::consts::PI).ln() + 2f64.ln() + 0.125;
        let nll = gmm_nll(
            t2(vec![1.5], [1, 1]),
            t3(vec![0.5], [1, 1, 1]),
            t3(vec![2f32.ln()], [1, 1, 1]),
            t2(vec![0.0], [1, 1]),
        );
        let v = nll.into_scalar::<f32>() as f64;
        assert!((v - expected).abs() < 1e-5, "{v} vs {expected}");
    }

    #[test]
    fn gmm_nll_matches_host_mixture_for_two_components() {
        let mix = Mixture {
            means: vec![0.0, 1.0, -1.0, 2.0],
            log_sigmas: vec![0.1, -0.3, 0.5, 0.0],
            log_pi: vec![0.3f32.ln(), 0.7f32.ln()],
            reward: 0.0,
            done_logit: 0.0,
        };
        let z = [0.4f32, 1.3];
        // Direct sum of the two weighted Gaussian densities.
        let dens = |c: usize| -> f64 {
            (0..2)
                .map(|d| {
                    let s = (mix.log_sigmas[c * 2 + d] as f64).exp();
                    let u = (z[d] as f64 - mix.means[c * 2 + d] as f64) / s;
                    (-0.5 * u * u).exp() / (s * (2.0 * std::f64::consts::PI).sqrt())
                })
                .product()
        };
        let expected = -(0.3 * dens(0) + 0.7 * dens(1)).ln();
        assert!((mix.nll(&z) as f64 - expected).abs() < 1e-5);
        let nll = gmm_nll(
            t2(z.to_vec(), [1, 2]),
            t3(mix.means.clone(), [1, 2, 2]),
            t3(mix.log_sigmas.clone(), [1, 2, 2]),
            t2(mix.log_pi.clone(), [1, 2]),
        );
        assert!((nll.into_scalar::<f32>() as f64 - expected).abs() < 1e-5);
    }

    #[test]
    fn gmm_nll_is_finite_for_extreme_values() {
        let logits = t2(vec![1e4, -1e4, 3e4, -3e4], [2, 2]);
        let log_pi = log_softmax(logits, 1);
        let mus = t3(vec![1e6, -1e6, 0.0, 5e5, 1e6, -1e6, 0.0, 5e5], [2, 2, 2]);
        let log_sigmas = t3(
            vec![-1e3, 1e3, -80.0, 80.0, 1e3, -1e3, 80.0, -80.0],
            [2, 2, 2],
        );
        let target = t2(vec![-1e6, 1e6, 3.0, -3.0], [2, 2]);
        let v = gmm_nll(target, mus, log_sigmas, log_pi).into_scalar::<f32>();
        assert!(v.is_finite(), "{v}");
        let mix = Mixture {
            means: vec![1e6, -1e6, 0.0, 5e5],
            log_sigmas: vec![-1e3, 1e3, -80.0, 80.0],
            log_pi: vec![0.0, -2e4],
            reward: 0.0,
            done_logit: 0.0,
        };
        assert!(mix.nll(&[-1e6, 1e6]).is_finite());
    }

    /// z_{t+1} = 0.8·z_t + A·a_t + small noise, with random actions (the decay keeps the state
    /// bounded, so held-out episodes stay in the training range).
    fn linear_system(episodes: usize, steps: usize, l: usize, seed: u64) -> Vec<SequenceEpisode> {
        let system = DrivenSystem {
            decay: 0.8,
            gain: 1.0,
            start: 1.0,
            matrix: 0.3,
            matrix_seed: 99,
            reward: 0.5,
            terminal: true,
        };
        system.episodes(episodes, steps, l, seed)
    }

    /// z_{t+1} = decay·z_t + gain·M·a_t + 0.01·noise with uniform random actions in [-1, 1],
    /// M uniform in ±`matrix` (from `matrix_seed`), starts uniform in ±`start`; every step
    /// rewarded `reward`, the last one done if `terminal`.
    struct DrivenSystem {
        decay: f32,
        gain: f32,
        start: f32,
        matrix: f32,
        matrix_seed: u64,
        reward: f32,
        terminal: bool,
    }

    impl DrivenSystem {
        fn episodes(
            &self,
            episodes: usize,
            steps: usize,
            l: usize,
            seed: u64,
        ) -> Vec<SequenceEpisode> {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let mut mrng = ChaCha8Rng::seed_from_u64(self.matrix_seed);
            let m = self.matrix;
            let m_mat: Vec<f32> = (0..l * 8).map(|_| mrng.random_range(-m..m)).collect();
            (0..episodes)
                .map(|_| {
                    let start = self.start;
                    let mut states: Vec<f32> =
                        (0..l).map(|_| rng.random_range(-start..start)).collect();
                    let mut actions = Vec::new();
                    for t in 0..steps {
                        let a: Vec<f32> = (0..8).map(|_| rng.random_range(-1.0..1.0)).collect();
                        for d in 0..l {
                            let drive: f32 = (0..8).map(|j| m_mat[d * 8 + j] * a[j]).sum();
                            let noise: f32 = StandardNormal.sample(&mut rng);
                            states.push(
                                self.decay * states[t * l + d] + self.gain * drive + 0.01 * noise,
                            );
                        }
                        actions.extend(a);
                    }
                    let last = |t: usize| self.terminal && t + 1 == steps;
                    SequenceEpisode {
                        states,
                        actions,
                        rewards: vec![self.reward; steps],
                        dones: (0..steps).map(|t| f32::from(u8::from(last(t)))).collect(),
                    }
                })
                .collect()
        }
    }

    fn small_config(l: usize) -> MdrnnConfig {
        MdrnnConfig {
            latent_dim: l,
            hidden_dim: 32,
            gaussians: 3,
            seq_len: 16,
            window_stride: 4,
            learning_rate: 3e-3,
            max_epochs: 6,
            seed: 3,
            ..MdrnnConfig::default()
        }
    }

    #[test]
    fn learns_a_linear_system_far_below_the_baseline() {
        let l = 4;
        let train = linear_system(64, 32, l, 1);
        let test = linear_system(16, 32, l, 2);
        let mut seen = 0;
        let cfg = MdrnnConfig {
            max_epochs: 15,
            hidden_dim: 64,
            ..small_config(l)
        };
        let (_, m) = train_mdrnn(
            &cfg,
            &train,
            &test,
            &Device::flex(),
            &mut |_| seen += 1,
            None,
        )
        .unwrap();
        assert_eq!(seen, m.epochs);
        assert!(m.baseline_nll.is_finite() && m.test_nll.is_finite());
        assert!(
            m.test_nll < m.baseline_nll - 1.0,
            "test {} vs baseline {}",
            m.test_nll,
            m.baseline_nll
        );
        assert!(m.train_loss_history.last().unwrap() < &m.train_loss_history[0]);
        assert!(
            m.test_mean_sq_error < 0.5 * m.baseline_sq_error,
            "mean prediction {} vs persistence {}",
            m.test_mean_sq_error,
            m.baseline_sq_error
        );
    }

    /// A random walk driven by the actions, `z_{t+1} = z_t + 0.1·B·a_t + 0.01·noise`, from
    /// starts spread over [-3, 3]: the state wanders far in units of one step, as keypoints
    /// do, and "next = this" is a strong baseline (its delta variance is the drive's).
    fn random_walk(episodes: usize, steps: usize, l: usize, seed: u64) -> Vec<SequenceEpisode> {
        let system = DrivenSystem {
            decay: 1.0,
            gain: 0.1,
            start: 3.0,
            matrix: 1.0,
            matrix_seed: 98,
            reward: 0.0,
            terminal: false,
        };
        system.episodes(episodes, steps, l, seed)
    }

    #[test]
    fn residual_model_beats_persistence_on_a_random_walk() {
        let l = 6;
        let train = random_walk(64, 32, l, 1);
        let test = random_walk(16, 32, l, 2);
        let fit = |residual: bool| {
            let cfg = MdrnnConfig {
                max_epochs: 8,
                hidden_dim: 64,
                residual,
                ..small_config(l)
            };
            train_mdrnn(&cfg, &train, &test, &Device::flex(), &mut |_| {}, None)
                .unwrap()
                .1
        };
        let residual = fit(true);
        assert!(
            residual.test_nll < residual.baseline_nll - 1.0,
            "residual: test {} vs baseline {}",
            residual.test_nll,
            residual.baseline_nll
        );
        assert!(
            residual.test_mean_sq_error < 0.5 * residual.baseline_sq_error,
            "mean prediction {} vs persistence {}",
            residual.test_mean_sq_error,
            residual.baseline_sq_error
        );
        // Predicting absolute states with the same budget does not get there: copying a
        // state spread over [-3, 3] to within a step's change is the hard part.
        let absolute = fit(false);
        assert!(
            absolute.test_nll > residual.test_nll + 1.0,
            "absolute {} vs residual {}",
            absolute.test_nll,
            residual.test_nll
        );
    }

    #[test]
    fn gradient_clipping_caps_the_global_norm_and_keeps_directions() {
        let device = Device::flex().autodiff();
        let arch = MdrnnConfig {
            latent_dim: 3,
            hidden_dim: 8,
            ..MdrnnConfig::default()
        }
        .arch();
        let model = Mdrnn::new(arch, 2, &device);
        let ep = &linear_system(1, 6, 3, 4)[0];
        let grads_of = |scale: f32| {
            let states: Vec<f32> = ep.states[..18].iter().map(|v| v * scale).collect();
            let out = model.forward(
                Tensor::from_data(TensorData::new(states, [1, 6, 3]), &device),
                Tensor::from_data(TensorData::new(ep.actions.clone(), [1, 6, 8]), &device),
                arch,
            );
            let loss = out.mus.square().sum() + out.log_sigmas.exp().sum();
            GradientsParams::from_grads(loss.backward(), &model)
        };
        let flat = |g: &GradientsParams| -> Vec<f32> {
            let mut v = to_vec(g.get::<2>(model.lstm.w_ih.id).unwrap()).unwrap();
            v.extend(to_vec(g.get::<1>(model.lstm.bias.id).unwrap()).unwrap());
            v
        };
        let norm = |g: &GradientsParams| {
            let mut sq = 0f64;
            let mut add = |v: Vec<f32>| sq += v.iter().map(|x| (*x as f64).powi(2)).sum::<f64>();
            add(to_vec(g.get::<2>(model.lstm.w_ih.id).unwrap()).unwrap());
            add(to_vec(g.get::<2>(model.lstm.w_hh.id).unwrap()).unwrap());
            add(to_vec(g.get::<1>(model.lstm.bias.id).unwrap()).unwrap());
            add(to_vec(g.get::<2>(model.head.weight.id).unwrap()).unwrap());
            add(to_vec(g.get::<1>(model.head.bias.as_ref().unwrap().id).unwrap()).unwrap());
            sq.sqrt()
        };
        let mut g = grads_of(50.0);
        let before = (norm(&g), flat(&g));
        assert!(before.0 > 2.0, "{}", before.0);
        clip_grad_norm(&model, &mut g, 2.0).unwrap();
        assert!((norm(&g) - 2.0).abs() < 1e-3, "{}", norm(&g));
        let ratio = 2.0 / before.0 as f32;
        for (a, b) in flat(&g).iter().zip(&before.1) {
            assert!(
                (a - b * ratio).abs() <= 1e-5 * b.abs().max(1e-3),
                "{a} vs {b}·{ratio}"
            );
        }
        // Below the cap nothing changes.
        let mut g = grads_of(50.0);
        clip_grad_norm(&model, &mut g, before.0 * 2.0).unwrap();
        assert_eq!(flat(&g), before.1);
    }

    #[test]
    fn residual_flag_is_in_the_checkpoint_arch_and_old_sidecars_read_as_absolute() {
        let config = MdrnnConfig::default();
        assert!(config.residual);
        let new = serde_json::to_value(config.arch()).unwrap();
        assert_eq!(new["residual"], serde_json::Value::Bool(true));
        // A sidecar written before the flag existed: absolute means, same JSON as today's
        // absolute arch, so old checkpoints load as what they are and not as residual ones.
        let old = serde_json::json!({
            "latent_dim": 32, "action_dim": 8, "hidden_dim": 256, "gaussians": 5
        });
        let read: MdrnnArch = serde_json::from_value(old.clone()).unwrap();
        assert!(!read.residual);
        let absolute = MdrnnArch {
            residual: false,
            ..config.arch()
        };
        assert_eq!(serde_json::to_value(absolute).unwrap(), old);
        assert_ne!(new, old);
        // A residual checkpoint does not load as an absolute one.
        let device = Device::flex();
        let dir = std::env::temp_dir().join(format!("wm-mdrnn-residual-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let small = MdrnnConfig {
            latent_dim: 4,
            hidden_dim: 8,
            ..MdrnnConfig::default()
        };
        save_mdrnn(
            &Mdrnn::new(small.arch(), 1, &device),
            &small,
            &dir,
            "m",
            None,
        )
        .unwrap();
        let as_absolute = MdrnnArch {
            residual: false,
            ..small.arch()
        };
        assert!(load_mdrnn(&dir, "m", as_absolute, &device).is_err());
        let (m, _) = load_mdrnn(&dir, "m", small.arch(), &device).unwrap();
        assert!(m.arch(8).residual && m.to_cell(8).unwrap().arch().residual);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn cell_matches_the_training_forward() {
        for residual in [false, true] {
            cell_matches_the_training_forward_for(residual);
        }
        // Same weights: the residual model's means are the absolute model's plus the state.
        let arch = |residual| MdrnnArch {
            latent_dim: 2,
            action_dim: 8,
            hidden_dim: 4,
            gaussians: 2,
            residual,
        };
        let z = [0.7f32, -1.9];
        let step = |r| {
            let cell = MdrnnCell::untrained(arch(r), 5).unwrap();
            cell.step(&z, &[0.1; 8], &cell.initial_state(1)).unwrap().0[0].clone()
        };
        let (abs, res) = (step(false), step(true));
        assert_eq!(abs.log_pi, res.log_pi);
        for (i, (a, r)) in abs.means.iter().zip(&res.means).enumerate() {
            assert!((a + z[i % 2] - r).abs() < 1e-6, "mean {i}: {a} + z vs {r}");
        }
    }

    fn cell_matches_the_training_forward_for(residual: bool) {
        let arch = MdrnnArch {
            latent_dim: 5,
            action_dim: 8,
            hidden_dim: 16,
            gaussians: 3,
            residual,
        };
        let device = Device::flex();
        let model = Mdrnn::new(arch, 7, &device);
        let ep = &linear_system(1, 6, 5, 4)[0];
        let out = model.forward(
            t3(ep.states[..6 * 5].to_vec(), [1, 6, 5]),
            t3(ep.actions.clone(), [1, 6, 8]),
            arch,
        );
        let mus = to_vec(out.mus).unwrap();
        let log_pi = to_vec(out.log_pi).unwrap();
        let reward = to_vec(out.reward).unwrap();
        let cell = model.to_cell(8).unwrap();
        assert_eq!(cell, MdrnnCell::untrained(arch, 7).unwrap());
        let mut state = cell.initial_state(1);
        for t in 0..6 {
            let (mix, next) = cell
                .step(
                    &ep.states[t * 5..(t + 1) * 5],
                    &ep.actions[t * 8..(t + 1) * 8],
                    &state,
                )
                .unwrap();
            state = next;
            for (a, b) in mix[0].means.iter().zip(&mus[t * 15..(t + 1) * 15]) {
                assert!((a - b).abs() < 1e-4, "step {t}: {a} vs {b}");
            }
            for (a, b) in mix[0].log_pi.iter().zip(&log_pi[t * 3..(t + 1) * 3]) {
                assert!((a - b).abs() < 1e-4);
            }
            assert!((mix[0].reward - reward[t]).abs() < 1e-4);
        }
        assert!(cell.step(&[0.0; 4], &[0.0; 8], &state).is_err());
    }

    #[test]
    fn batched_steps_equal_single_steps_and_sampling_follows_tau() {
        let arch = MdrnnArch {
            latent_dim: 3,
            action_dim: 8,
            hidden_dim: 8,
            gaussians: 2,
            residual: true,
        };
        let cell = MdrnnCell::untrained(arch, 1).unwrap();
        let z = [0.1, -0.2, 0.3, 1.0, 0.5, -0.5];
        let a: Vec<f32> = (0..16).map(|i| (i as f32 * 0.37).sin()).collect();
        let (mix2, st2) = cell.step(&z, &a, &cell.initial_state(2)).unwrap();
        let (mix1, st1) = cell.step(&z[3..], &a[8..], &cell.initial_state(1)).unwrap();
        assert_eq!(mix2[1], mix1[0]);
        assert_eq!(st2.h[8..], st1.h[..]);
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        let mean_comp = (0..2)
            .max_by(|&x, &y| mix1[0].log_pi[x].total_cmp(&mix1[0].log_pi[y]))
            .unwrap();
        assert_eq!(
            sample_next(&mix1[0], 0.0, &mut rng),
            mix1[0].means[mean_comp * 3..mean_comp * 3 + 3].to_vec()
        );
        let s1 = sample_next(&mix1[0], 1.0, &mut ChaCha8Rng::seed_from_u64(5));
        assert_eq!(
            s1,
            sample_next(&mix1[0], 1.0, &mut ChaCha8Rng::seed_from_u64(5))
        );
        assert!(s1.iter().all(|v| v.is_finite()));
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

    #[test]
    fn checkpoint_round_trip_and_wrong_model_errors() {
        let device = Device::flex();
        let dir = std::env::temp_dir().join(format!("wm-mdrnn-ckpt-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let config = MdrnnConfig {
            latent_dim: 6,
            hidden_dim: 16,
            ..MdrnnConfig::default()
        };
        let model = Mdrnn::new(config.arch(), 4, &device);
        save_mdrnn(&model, &config, &dir, "m", None).unwrap();
        let (loaded, _) = load_mdrnn(&dir, "m", config.arch(), &device).unwrap();
        assert_eq!(loaded.to_cell(8).unwrap(), model.to_cell(8).unwrap());
        // Another hidden size is refused, naming the mismatch.
        let other = MdrnnArch {
            hidden_dim: 32,
            ..config.arch()
        };
        let err = load_mdrnn(&dir, "m", other, &device)
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("m.safetensors") && err.contains("hidden_dim"),
            "{err}"
        );
        // An MDN-RNN file is not a VAE.
        let err = crate::vae::load_vae(&dir, "m", None, &device)
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("m.safetensors")
                && err.contains(ARCHITECTURE)
                && err.contains(crate::vae::ARCHITECTURE),
            "{err}"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn training_is_deterministic_and_resumes() {
        let l = 3;
        let train = linear_system(6, 20, l, 1);
        let test = linear_system(2, 20, l, 2);
        let cfg = MdrnnConfig {
            max_epochs: 3,
            ..small_config(l)
        };
        let device = Device::flex();
        let run = |threads: usize, cfg: &MdrnnConfig, dir: Option<&Path>| {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            pool.install(|| {
                train_mdrnn(cfg, &train, &test, &device, &mut |_| {}, dir)
                    .unwrap()
                    .1
            })
        };
        let a = run(2, &cfg, None);
        let b = run(2, &cfg, None);
        let c = run(1, &cfg, None);
        assert_eq!(a.train_loss_history, b.train_loss_history);
        assert_eq!(a.train_loss_history, c.train_loss_history, "1 vs 2 threads");
        let dir = std::env::temp_dir().join(format!("wm-mdrnn-resume-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        run(
            2,
            &MdrnnConfig {
                max_epochs: 2,
                ..cfg.clone()
            },
            Some(&dir),
        );
        let r = run(
            2,
            &MdrnnConfig {
                resume: true,
                ..cfg.clone()
            },
            Some(&dir),
        );
        assert_eq!(r.resumed_from_epoch, 2);
        let (x, y) = (a.train_loss_history[2], r.train_loss_history[2]);
        assert!(
            (x - y).abs() <= 1e-6 * x.abs(),
            "epoch 3: straight {x}, resumed {y}"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn rejects_bad_episodes() {
        let mut eps = linear_system(2, 20, 3, 1);
        eps[0].states[5] = f32::NAN;
        let r = train_mdrnn(
            &small_config(3),
            &eps,
            &eps,
            &Device::flex(),
            &mut |_| {},
            None,
        );
        assert!(matches!(r, Err(WmError::Data(_))));
        let short = linear_system(2, 5, 3, 1);
        assert!(
            train_mdrnn(
                &small_config(3),
                &short,
                &short,
                &Device::flex(),
                &mut |_| {},
                None
            )
            .is_err()
        );
    }
}

#[cfg(test)]
mod kernel_tests {
    #[test]
    fn vector_and_portable_axpy_agree_bitwise() {
        let (rows, cols) = (37, 1029);
        let x: Vec<f32> = (0..rows).map(|i| ((i * 7) as f32 * 0.31).sin()).collect();
        let w: Vec<f32> = (0..rows * cols)
            .map(|i| ((i * 13) as f32 * 0.017).cos())
            .collect();
        let mut a = vec![0.25f32; cols];
        let mut b = a.clone();
        super::rows_acc(&mut a, &x, rows, 0, rows, &w);
        super::axpy_rows_portable(&mut b, &x, &w);
        assert_eq!(a, b);
        assert!(a.iter().any(|v| *v != 0.25));
    }
}
