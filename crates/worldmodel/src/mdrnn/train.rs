//! Training M: windows cut from episodes, batches, the loss, the held-out evaluation and the
//! "next = this" baselines, gradient clipping, and [`train_mdrnn`], which runs them in the
//! shared loop ([`crate::train`]).

use super::train_step::{self, BatchRef, HostWeights, LossWeights};
use super::{ARCHITECTURE, Mdrnn, MdrnnConfig, bce_with_logits, gmm_nll};
use crate::adam::HostAdam;
use crate::checkpoint::CheckpointInfo;
use crate::data::{SequenceEpisode, to_vec};
use crate::host::on_host;
use crate::train::{self, EpochLoss, EpochProgress, Run, Schedule, Training, schedule_of};
use crate::{Result, WmError};
use burn::module::{Module, ModuleVisitor, Param};
use burn::optim::GradientsParams;
use burn::tensor::{Device, Tensor, TensorData};
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::path::Path;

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
pub(crate) type Window = (usize, usize);

pub(crate) fn windows(episodes: &[SequenceEpisode], seq_len: usize, stride: usize) -> Vec<Window> {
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
pub(crate) struct Batch {
    states: Vec<f32>,
    actions: Vec<f32>,
    next: Vec<f32>,
    rewards: Vec<f32>,
    dones: Vec<f32>,
    b: usize,
}

impl Batch {
    pub(super) fn as_ref(&self, seq_len: usize) -> BatchRef<'_> {
        BatchRef {
            states: &self.states,
            actions: &self.actions,
            next: &self.next,
            rewards: &self.rewards,
            dones: &self.dones,
            batch: self.b,
            seq_len,
        }
    }
}

fn loss_weights(cfg: &MdrnnConfig) -> LossWeights {
    LossWeights {
        reward: cfg.reward_weight,
        done: cfg.done_weight,
    }
}

/// One optimisation step on `batch`: the loss and its gradient (fused on the host, or by
/// burn's autodiff on other devices), gradient clipping and Adam. Returns the updated model,
/// the loss and the GMM NLL (summed over the state dimensions).
pub(crate) fn train_step(
    model: Mdrnn,
    optim: &mut HostAdam,
    lr: f64,
    batch: &Batch,
    cfg: &MdrnnConfig,
    device: &Device,
) -> Result<(Mdrnn, f64, f64)> {
    let (mut grads, loss, nll) = if on_host(device) {
        let w = model.host_weights()?;
        let mut g = HostWeights::zeros(cfg.arch());
        let l = train_step::loss_and_grads(
            &w,
            cfg.arch(),
            &batch.as_ref(cfg.seq_len),
            loss_weights(cfg),
            Some(&mut g),
        );
        finite(l.total)?;
        (
            model.gradients_of(g, &device.clone().inner()),
            l.total,
            l.nll,
        )
    } else {
        let BatchLoss { total, nll, .. } = batch_loss(&model, batch, cfg, device, false);
        let (loss, nll) = (scalar(total.clone())?, scalar(nll)?);
        (
            GradientsParams::from_grads(total.backward(), &model),
            loss,
            nll,
        )
    };
    if cfg.grad_clip_norm > 0.0 {
        clip_grad_norm(&model, &mut grads, cfg.grad_clip_norm)?;
    }
    Ok((optim.step(lr, model, grads)?, loss, nll))
}

pub(crate) fn assemble(episodes: &[SequenceEpisode], wins: &[Window], cfg: &MdrnnConfig) -> Batch {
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
pub(super) struct BatchLoss {
    /// The training objective.
    pub total: Tensor<1>,
    /// GMM NLL summed over the state dimensions, mean over steps.
    pub nll: Tensor<1>,
    /// Reward MSE.
    pub reward_mse: Tensor<1>,
    /// Squared error of the mixture's mean `Σ_k π_k μ_k` against the next state, summed over
    /// the dimensions, mean over steps (only when asked for: held-out evaluation).
    pub mean_sq_error: Option<Tensor<1>>,
}

pub(super) fn batch_loss(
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
    let host = on_host(device).then(|| model.host_weights()).transpose()?;
    let model = model.valid();
    let (mut tot, mut nll, mut mse, mut sq, mut n) = (0.0, 0.0, 0.0, 0.0, 0.0);
    for chunk in wins.chunks(cfg.batch_size.max(64)) {
        let batch = assemble(episodes, chunk, cfg);
        let w = chunk.len() as f64;
        let (t, l, m, e) = match &host {
            Some(weights) => {
                let loss = train_step::loss_and_grads(
                    weights,
                    cfg.arch(),
                    &batch.as_ref(cfg.seq_len),
                    loss_weights(cfg),
                    None,
                );
                (
                    finite(loss.total)?,
                    loss.nll,
                    loss.reward_mse,
                    loss.mean_sq_error,
                )
            }
            None => {
                let loss = batch_loss(&model, &batch, cfg, device, true);
                let e = loss.mean_sq_error.map(scalar).transpose()?.unwrap_or(0.0);
                (
                    scalar(loss.total)?,
                    scalar(loss.nll)?,
                    scalar(loss.reward_mse)?,
                    e,
                )
            }
        };
        tot += t * w;
        nll += l * w;
        mse += m * w;
        sq += e * w;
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
    finite(t.into_scalar::<f32>() as f64)
}

fn finite(v: f64) -> Result<f64> {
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
/// backpropagation through time. Checkpoints as described in [`crate::train`], named `mdrnn`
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
    let mut training = MdrnnTraining {
        config,
        train,
        test,
        order: train_w.clone(),
        train_w,
        test_w,
        baseline,
        baseline_sq,
        last_nll: f64::NAN,
    };
    train::run(&mut training, device, progress, checkpoint_dir)
}

/// M in the shared training loop.
struct MdrnnTraining<'a> {
    config: &'a MdrnnConfig,
    train: &'a [SequenceEpisode],
    test: &'a [SequenceEpisode],
    /// Training windows in their fixed order.
    train_w: Vec<Window>,
    /// Held-out windows.
    test_w: Vec<Window>,
    /// Training windows shuffled for the epoch.
    order: Vec<Window>,
    /// Held-out NLL per dimension of "next = this" ([`MdrnnMetrics::baseline_nll`]).
    baseline: f64,
    /// Held-out squared error of "next = this" ([`MdrnnMetrics::baseline_sq_error`]).
    baseline_sq: f64,
    /// Training GMM NLL per dimension of the last epoch (NaN before the first).
    last_nll: f64,
}

impl Training for MdrnnTraining<'_> {
    type Model = Mdrnn;
    type Config = MdrnnConfig;
    type Eval = Eval;
    type Metrics = MdrnnMetrics;

    const NAME: &'static str = "mdrnn";
    const ARCHITECTURE: &'static str = ARCHITECTURE;

    fn config(&self) -> &MdrnnConfig {
        self.config
    }

    fn schedule(&self) -> Schedule {
        schedule_of!(self.config)
    }

    fn arch_json(&self) -> serde_json::Value {
        serde_json::to_value(self.config.arch()).unwrap_or_default()
    }

    fn new_model(&self, device: &Device) -> Mdrnn {
        Mdrnn::new(self.config.arch(), self.config.seed, device)
    }

    fn resumed_eval(&self, info: &CheckpointInfo) -> Eval {
        let get = |k: &str| {
            info.metrics
                .get(k)
                .and_then(|v| v.as_f64())
                .unwrap_or(f64::NAN)
        };
        Eval {
            loss: get("test_loss"),
            nll: get("test_nll"),
            reward_mse: get("test_reward_mse"),
            mean_sq_error: get("test_mean_sq_error"),
        }
    }

    fn train_epoch(
        &mut self,
        mut model: Mdrnn,
        optim: &mut HostAdam,
        lr: f64,
        rng: &mut ChaCha8Rng,
        _epoch: usize,
        device: &Device,
    ) -> Result<(Mdrnn, EpochLoss)> {
        let config = self.config;
        self.order.clone_from(&self.train_w);
        self.order.shuffle(rng);
        let (mut sum_loss, mut sum_nll) = (0.0, 0.0);
        for chunk in self.order.chunks(config.batch_size) {
            let batch = assemble(self.train, chunk, config);
            let (next, loss, nll) = train_step(model, optim, lr, &batch, config, device)?;
            model = next;
            let w = chunk.len() as f64;
            sum_loss += loss * w;
            sum_nll += nll * w;
        }
        let n = self.order.len() as f64;
        self.last_nll = sum_nll / n / config.latent_dim as f64;
        Ok((
            model,
            EpochLoss {
                loss: sum_loss / n,
                items: self.order.len(),
            },
        ))
    }

    fn evaluate(&mut self, model: &Mdrnn, _epoch: usize, device: &Device) -> Result<(f64, Eval)> {
        let eval = evaluate(model, self.test, &self.test_w, self.config, device)?;
        Ok((eval.loss, eval))
    }

    fn metrics(&self, run: &Run<Mdrnn, Eval>) -> MdrnnMetrics {
        let nan = Eval {
            loss: f64::NAN,
            nll: f64::NAN,
            reward_mse: f64::NAN,
            mean_sq_error: f64::NAN,
        };
        let eval = run.best_eval().copied().unwrap_or(nan);
        MdrnnMetrics {
            train_nll: self.last_nll,
            test_nll: eval.nll,
            baseline_nll: self.baseline,
            test_mean_sq_error: eval.mean_sq_error,
            baseline_sq_error: self.baseline_sq,
            test_loss: run.state.best_loss,
            test_reward_mse: eval.reward_mse,
            epochs: run.state.epoch,
            best_epoch: run.state.best_epoch,
            sequences_per_s: run.items_per_s(),
            train_loss_history: run.train_loss_history.clone(),
            test_loss_history: run.test_loss_history.clone(),
            resumed_from_epoch: run.resumed_from,
        }
    }
}

/// Rescales `grads` in place so that their global L2 norm is at most `max_norm`. The norm is
/// summed on the host in f64 in the module's parameter order, so it does not depend on the
/// thread count.
pub(super) fn clip_grad_norm<M: Module>(
    module: &M,
    grads: &mut GradientsParams,
    max_norm: f64,
) -> Result<()> {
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
