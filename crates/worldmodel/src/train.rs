//! The training loop V and M share: resume from the last checkpoint, one random stream per
//! epoch, the learning-rate plateau schedule and early stopping, best and last checkpoints,
//! and a progress report after every epoch.
//!
//! A model plugs in through the crate's `Training` trait: it trains one epoch, evaluates on
//! held-out data and builds its metrics; the loop (`run`) does everything around that.
//! Checkpoints of a model called `name` (`vae`, `mdrnn`) in the checkpoint directory:
//! - `name.*`: the model with the best held-out loss so far, written whenever it improves;
//! - `name_last.*`: the model after the latest epoch with its Adam state and [`TrainState`],
//!   written after every epoch, from which a run with `resume` continues.

use crate::Result;
use crate::adam::{AdamParams, HostAdam};
use crate::checkpoint::{self, CheckpointInfo};
use burn::module::Module;
use burn::tensor::Device;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::path::Path;
use std::time::Instant;

/// Progress of a training run, passed to the caller's callback after every epoch.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct EpochProgress {
    /// Epoch just finished, counted from 1.
    pub epoch: usize,
    /// Maximum number of epochs of the run.
    pub max_epochs: usize,
    /// Mean training loss of the epoch (per image for V, per sequence step for M).
    pub train_loss: f64,
    /// Held-out loss after the epoch, same unit as `train_loss`.
    pub test_loss: f64,
    /// Learning rate used in the epoch.
    pub learning_rate: f64,
    /// Wall-clock seconds the epoch took.
    pub epoch_s: f64,
}

/// Training progress stored in resumable checkpoints, and the plateau / early-stopping logic.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainState {
    /// Epochs completed.
    pub epoch: usize,
    /// Current learning rate.
    pub learning_rate: f64,
    /// Best held-out loss so far (infinite before the first epoch).
    pub best_loss: f64,
    /// Epoch (from 1) of the best held-out loss.
    pub best_epoch: usize,
    /// Epochs since the best held-out loss (early stopping counter).
    pub epochs_since_best: usize,
    /// Epochs without improvement since the last learning-rate change (plateau counter).
    pub plateau_count: usize,
}

impl TrainState {
    /// Fresh state at learning rate `lr`.
    pub fn new(lr: f64) -> Self {
        Self {
            epoch: 0,
            learning_rate: lr,
            best_loss: f64::INFINITY,
            best_epoch: 0,
            epochs_since_best: 0,
            plateau_count: 0,
        }
    }

    /// Records an epoch's held-out loss; returns true when it is a new best. After more than
    /// `patience` epochs without improvement the learning rate is multiplied by `factor`
    /// (PyTorch `ReduceLROnPlateau` semantics, mode min, threshold 0).
    pub fn record(&mut self, loss: f64, patience: usize, factor: f64) -> bool {
        if loss < self.best_loss {
            self.best_loss = loss;
            self.best_epoch = self.epoch;
            self.epochs_since_best = 0;
            self.plateau_count = 0;
            true
        } else {
            self.epochs_since_best += 1;
            self.plateau_count += 1;
            if self.plateau_count > patience {
                self.learning_rate *= factor;
                self.plateau_count = 0;
            }
            false
        }
    }
}

/// Seed of the random stream of epoch `epoch` (counted from 0): a resumed run draws exactly
/// what an uninterrupted one would.
pub(crate) fn epoch_seed(seed: u64, epoch: usize) -> u64 {
    seed ^ (0x9E37_79B9_7F4A_7C15u64.wrapping_mul(epoch as u64 + 1))
}

/// How long a run trains and how its learning rate falls (the fields of the model's config).
#[derive(Clone, Copy, Debug)]
pub(crate) struct Schedule {
    /// Learning rate at the start.
    pub learning_rate: f64,
    /// Maximum number of epochs.
    pub max_epochs: usize,
    /// Epochs without a new best before the learning rate is multiplied by `lr_decay_factor`.
    pub plateau_patience: usize,
    /// Factor applied to the learning rate on a plateau.
    pub lr_decay_factor: f64,
    /// Epochs without a new best before training stops.
    pub early_stop_patience: usize,
    /// Seed of the per-epoch random streams.
    pub seed: u64,
    /// Continue from the last checkpoint when there is one.
    pub resume: bool,
}

/// The [`Schedule`] of a model config: `VaeConfig` and `MdrnnConfig` name these fields alike.
macro_rules! schedule_of {
    ($config:expr) => {{
        let c = $config;
        $crate::train::Schedule {
            learning_rate: c.learning_rate,
            max_epochs: c.max_epochs,
            plateau_patience: c.plateau_patience,
            lr_decay_factor: c.lr_decay_factor,
            early_stop_patience: c.early_stop_patience,
            seed: c.seed,
            resume: c.resume,
        }
    }};
}
pub(crate) use schedule_of;

/// What one epoch of training gives back.
pub(crate) struct EpochLoss {
    /// Mean training loss of the epoch.
    pub loss: f64,
    /// Items trained on (images, sequences), for the throughput.
    pub items: usize,
}

/// The state of a run, from which a model builds its metrics.
pub(crate) struct Run<M, E> {
    /// Epoch counter, learning rate, best loss and the plateau counters.
    pub state: TrainState,
    /// The best model so far (without autodiff) and its held-out details.
    best: Option<(M, E)>,
    /// Mean training loss of the last epoch run (NaN before the first).
    pub last_train_loss: f64,
    /// Per-epoch training losses, including those before a resume.
    pub train_loss_history: Vec<f64>,
    /// Per-epoch held-out losses, including those before a resume.
    pub test_loss_history: Vec<f64>,
    /// Items trained on in this run.
    pub items: usize,
    /// Seconds spent training (without evaluation) in this run.
    pub train_s: f64,
    /// Epoch the run resumed from (0 when it started from scratch).
    pub resumed_from: usize,
}

impl<M, E> Run<M, E> {
    /// Held-out details of the best model so far.
    pub fn best_eval(&self) -> Option<&E> {
        self.best.as_ref().map(|b| &b.1)
    }

    /// Training throughput of this run, items per second.
    pub fn items_per_s(&self) -> f64 {
        self.items as f64 / self.train_s.max(1e-9)
    }
}

/// A model as [`run`] trains it.
pub(crate) trait Training {
    /// The burn module trained.
    type Model: Module;
    /// The model's training configuration, stored in checkpoints.
    type Config: Serialize;
    /// Held-out details of an evaluation, kept with the best model.
    type Eval: Clone;
    /// Metrics written into the checkpoints and returned.
    type Metrics: Serialize;

    /// Checkpoint name of the best model; the last one is `{NAME}_last`.
    const NAME: &'static str;
    /// Architecture id written into checkpoints.
    const ARCHITECTURE: &'static str;

    /// The training configuration.
    fn config(&self) -> &Self::Config;
    /// The schedule from the configuration ([`schedule_of`]).
    fn schedule(&self) -> Schedule;
    /// The shape-defining config stored in checkpoints and checked on resume.
    fn arch_json(&self) -> serde_json::Value;
    /// A freshly initialised model on `device` (also the shape a checkpoint loads into).
    fn new_model(&self, device: &Device) -> Self::Model;
    /// Held-out details of a best model loaded on resume, from its sidecar.
    fn resumed_eval(&self, info: &CheckpointInfo) -> Self::Eval;
    /// Trains epoch `epoch` (counted from 0) on `device` (with autodiff) at learning rate
    /// `lr`, drawing from the epoch's stream `rng`.
    fn train_epoch(
        &mut self,
        model: Self::Model,
        optim: &mut HostAdam,
        lr: f64,
        rng: &mut ChaCha8Rng,
        epoch: usize,
        device: &Device,
    ) -> Result<(Self::Model, EpochLoss)>;
    /// Held-out loss of `model` after `epoch` epochs (counted from 1) and its details.
    fn evaluate(
        &mut self,
        model: &Self::Model,
        epoch: usize,
        device: &Device,
    ) -> Result<(f64, Self::Eval)>;
    /// The metrics of the run so far.
    fn metrics(&self, run: &Run<Self::Model, Self::Eval>) -> Self::Metrics;
}

/// Trains `training`'s model from scratch, or from `{NAME}_last` in `checkpoint_dir` when the
/// schedule says resume and it exists, until `max_epochs` or early stopping. Calls `progress`
/// after every epoch. Returns the model with the best held-out loss (on `device`, without
/// autodiff) and the final metrics.
pub(crate) fn run<T: Training>(
    training: &mut T,
    device: &Device,
    progress: &mut dyn FnMut(&EpochProgress),
    checkpoint_dir: Option<&Path>,
) -> Result<(T::Model, T::Metrics)> {
    let schedule = training.schedule();
    let last_name = format!("{}_last", T::NAME);
    let arch_json = training.arch_json();
    let config_json = serde_json::to_value(training.config()).unwrap_or_default();
    let ad_device = device.clone().autodiff();
    let mut model = training.new_model(&ad_device);
    let mut optim = HostAdam::new(AdamParams::default());
    let mut run = Run {
        state: TrainState::new(schedule.learning_rate),
        best: None,
        last_train_loss: f64::NAN,
        train_loss_history: Vec::new(),
        test_loss_history: Vec::new(),
        items: 0,
        train_s: 0.0,
        resumed_from: 0,
    };

    if schedule.resume
        && let Some(dir) = checkpoint_dir
        && checkpoint::exists(dir, &last_name)
    {
        let (m, info) =
            checkpoint::load_module(model, dir, &last_name, T::ARCHITECTURE, &arch_json)?;
        model = m;
        optim = HostAdam::load(AdamParams::default(), &model, dir, &last_name)?;
        if let Some(state) = &info.train_state {
            run.state = state.clone();
        }
        let hist = |k: &str| {
            info.metrics
                .get(k)
                .and_then(|v| serde_json::from_value(v.clone()).ok())
        };
        run.train_loss_history = hist("train_loss_history").unwrap_or_default();
        run.test_loss_history = hist("test_loss_history").unwrap_or_default();
        if checkpoint::exists(dir, T::NAME) {
            let (b, binfo) = checkpoint::load_module(
                training.new_model(device),
                dir,
                T::NAME,
                T::ARCHITECTURE,
                &arch_json,
            )?;
            let eval = training.resumed_eval(&binfo);
            run.best = Some((b, eval));
        }
    }
    run.resumed_from = run.state.epoch;

    while run.state.epoch < schedule.max_epochs
        && run.state.epochs_since_best < schedule.early_stop_patience.max(1)
    {
        let t0 = Instant::now();
        let mut rng = ChaCha8Rng::seed_from_u64(epoch_seed(schedule.seed, run.state.epoch));
        let lr_used = run.state.learning_rate;
        let (m, epoch) = training.train_epoch(
            model,
            &mut optim,
            lr_used,
            &mut rng,
            run.state.epoch,
            &ad_device,
        )?;
        model = m;
        run.train_s += t0.elapsed().as_secs_f64();
        run.items += epoch.items;
        run.state.epoch += 1;
        run.last_train_loss = epoch.loss;
        let (test_loss, eval) = training.evaluate(&model, run.state.epoch, &ad_device)?;
        run.train_loss_history.push(epoch.loss);
        run.test_loss_history.push(test_loss);
        let improved = run.state.record(
            test_loss,
            schedule.plateau_patience,
            schedule.lr_decay_factor,
        );
        if improved || run.best.is_none() {
            run.best = Some((model.valid(), eval));
        }
        if let Some(dir) = checkpoint_dir {
            let metrics_json = serde_json::to_value(training.metrics(&run)).unwrap_or_default();
            if improved && let Some((b, _)) = &run.best {
                let info = CheckpointInfo::new(
                    T::ARCHITECTURE,
                    arch_json.clone(),
                    config_json.clone(),
                    metrics_json.clone(),
                    b,
                );
                checkpoint::save_module(b, dir, T::NAME, &info)?;
            }
            let mut info = CheckpointInfo::new(
                T::ARCHITECTURE,
                arch_json.clone(),
                config_json.clone(),
                metrics_json,
                &model,
            );
            info.train_state = Some(run.state.clone());
            checkpoint::save_module(&model, dir, &last_name, &info)?;
            optim.save(&model, dir, &last_name)?;
        }
        progress(&EpochProgress {
            epoch: run.state.epoch,
            max_epochs: schedule.max_epochs,
            train_loss: epoch.loss,
            test_loss,
            learning_rate: lr_used,
            epoch_s: t0.elapsed().as_secs_f64(),
        });
    }
    let metrics = training.metrics(&run);
    let model = run
        .best
        .map(|b| b.0)
        .unwrap_or_else(|| model.valid())
        .to_device(device);
    Ok((model, metrics))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plateau_multiplies_the_rate_after_patience_epochs_without_a_new_best() {
        // PyTorch ReduceLROnPlateau (mode min, threshold 0, patience 1, factor 0.5), by hand:
        // an equal loss is no improvement; the second epoch in a row without one halves the
        // rate and restarts the count.
        let mut s = TrainState::new(1.0);
        let mut improved = Vec::new();
        let mut rates = Vec::new();
        for loss in [3.0, 2.0, 2.5, 2.0, 2.1, 1.0, 1.5] {
            s.epoch += 1;
            improved.push(s.record(loss, 1, 0.5));
            rates.push(s.learning_rate);
        }
        assert_eq!(improved, [true, true, false, false, false, true, false]);
        assert_eq!(rates, [1.0, 1.0, 1.0, 0.5, 0.5, 0.5, 0.5]);
        assert_eq!(
            (
                s.best_epoch,
                s.best_loss,
                s.epochs_since_best,
                s.plateau_count
            ),
            (6, 1.0, 1, 1)
        );
    }
}
