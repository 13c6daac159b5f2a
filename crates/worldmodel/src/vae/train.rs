//! Training V: one epoch of minibatches, the held-out evaluation, and [`train_vae`], which
//! runs them in the shared loop ([`crate::train`]).

use super::train_step::{self, HostTrainer, HostVae};
use super::{ARCHITECTURE, Vae, VaeArch, VaeConfig, vae_loss};
use crate::adam::HostAdam;
use crate::checkpoint::CheckpointInfo;
use crate::data::{IMAGE_LEN, IMAGE_SIZE, image_count, images_to_tensor};
use crate::host::on_host;
use crate::train::{self, EpochLoss, EpochProgress, Run, Schedule, Training, schedule_of};
use crate::{Result, WmError};
use burn::module::Module;
use burn::optim::GradientsParams;
use burn::tensor::{Device, Tensor, TensorData};
use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};
use std::path::Path;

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

/// Images that V trains on without holding them all in memory: a list of units (rollouts)
/// whose images are read one unit at a time.
pub trait ImageSource: Sync {
    /// Number of units.
    fn units(&self) -> usize;
    /// The u8 HWC images of unit `i` (`n × 64 × 64 × 3`).
    fn images(&self, i: usize) -> Result<Vec<u8>>;
}

/// Where V's training images come from.
enum Images<'a> {
    /// All in memory, shuffled image by image.
    Memory(&'a [u8]),
    /// Read `buffer` units at a time: units in a shuffled order, images shuffled within the
    /// buffer.
    Stream {
        source: &'a dyn ImageSource,
        buffer: usize,
    },
}

/// Reads units `ids` of `source` (in parallel) into one buffer, in the order given.
fn read_units(source: &dyn ImageSource, ids: &[usize]) -> Result<Vec<u8>> {
    use rayon::prelude::*;
    let parts: Vec<Vec<u8>> = ids
        .par_iter()
        .map(|&i| {
            let images = source.images(i)?;
            image_count(&images)?;
            Ok(images)
        })
        .collect::<Result<_>>()?;
    Ok(parts.concat())
}

fn standard_normal(rng: &mut ChaCha8Rng, n: usize) -> Vec<f32> {
    (0..n).map(|_| StandardNormal.sample(rng)).collect()
}

/// Evaluates the mean per-image loss `(total, recon, kl)` on `images`, with sampling noise
/// drawn from `seed` (so the value is reproducible) and each image's KL counted as at least
/// `kl_floor` ([`VaeConfig::kl_floor`]). On the CPU this is the forward pass and loss of the
/// training step (`train_step.rs`), on other devices burn's [`Vae::forward`] and
/// [`vae_loss`].
pub fn evaluate_vae(
    model: &Vae,
    images: &[u8],
    batch_size: usize,
    seed: u64,
    kl_floor: f64,
) -> Result<(f64, f64, f64)> {
    let n = image_count(images)?;
    if n == 0 {
        return Err(WmError::Data("no images to evaluate".into()));
    }
    let device = model.device();
    let host = on_host(&device).then(|| HostVae::of(model)).transpose()?;
    let model = model.valid();
    let latent = model.latent_dim();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (mut tot, mut rec, mut kl) = (0.0, 0.0, 0.0);
    for start in (0..n).step_by(batch_size.max(1)) {
        let end = (start + batch_size.max(1)).min(n);
        let b = end - start;
        let batch = &images[start * IMAGE_LEN..end * IMAGE_LEN];
        let eps = standard_normal(&mut rng, b * latent);
        let (t, r, k) = match &host {
            Some(weights) => {
                let loss = train_step::loss(weights, batch, &eps, kl_floor);
                (loss.total, loss.recon, loss.kl)
            }
            None => {
                let x = images_to_tensor(batch, None, &device);
                let eps = Tensor::from_data(TensorData::new(eps, [b, latent]), &device);
                let (recon, mu, logvar) = model.forward(x.clone(), eps);
                let (t, r, k) = vae_loss(recon, x, mu, logvar, kl_floor);
                [t, r, k].map(|v| v.into_scalar::<f32>() as f64).into()
            }
        };
        let w = b as f64;
        tot += t * w;
        rec += r * w;
        kl += k * w;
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
    let mut training = VaeTraining {
        config,
        train_images: Images::Memory(train_images),
        test_images: Images::Memory(test_images),
        order: Vec::with_capacity(n_train),
        batch_buf: Vec::with_capacity(config.batch_size * IMAGE_LEN),
    };
    train::run(&mut training, device, progress, checkpoint_dir)
}

/// [`train_vae`] from images read a few units at a time: each epoch visits the `train`
/// units in an order shuffled by the seed, `config.stream_buffer` units at a time, and
/// shuffles the images within that buffer; the held-out loss is summed over the `test` units
/// the same way, in order. Memory holds one buffer, not the data set. Reproducible for a
/// seed, like [`train_vae`], but not the same minibatches as it.
pub fn train_vae_streaming(
    config: &VaeConfig,
    train: &dyn ImageSource,
    test: &dyn ImageSource,
    device: &Device,
    progress: &mut dyn FnMut(&EpochProgress),
    checkpoint_dir: Option<&Path>,
) -> Result<(Vae, VaeMetrics)> {
    config.validate()?;
    if train.units() == 0 || test.units() == 0 {
        return Err(WmError::Data(format!(
            "vae training needs train and test rollouts (got {} and {})",
            train.units(),
            test.units()
        )));
    }
    let buffer = config.stream_buffer.max(1);
    let mut training = VaeTraining {
        config,
        train_images: Images::Stream {
            source: train,
            buffer,
        },
        test_images: Images::Stream {
            source: test,
            buffer,
        },
        order: Vec::new(),
        batch_buf: Vec::with_capacity(config.batch_size * IMAGE_LEN),
    };
    train::run(&mut training, device, progress, checkpoint_dir)
}

/// V's optimisation steps, batch after batch: on the CPU the hand-written host step
/// ([`HostTrainer`], which keeps weights and moments on the host until [`VaeSteps::finish`]),
/// elsewhere burn's autodiff and [`HostAdam`].
pub(crate) struct VaeSteps {
    host: Option<HostTrainer>,
    kl_floor: f64,
}

impl VaeSteps {
    /// Starts stepping `model` with `optim` on `device`, each image's KL counted as at
    /// least `kl_floor` ([`VaeConfig::kl_floor`]).
    pub fn start(model: &Vae, optim: &HostAdam, device: &Device, kl_floor: f64) -> Result<Self> {
        Ok(Self {
            host: if on_host(device) {
                Some(HostTrainer::start(model, optim, kl_floor)?)
            } else {
                None
            },
            kl_floor,
        })
    }

    /// One step on a batch of u8 HWC `images` (mirrored where `flips` says so) with
    /// sampling noise `eps` (`B × latent`); returns the model (unchanged on the host until
    /// [`VaeSteps::finish`]) and the batch's mean loss per image.
    pub fn step(
        &mut self,
        model: Vae,
        optim: &mut HostAdam,
        lr: f64,
        (images, flips, eps): (&[u8], Option<&[bool]>, &[f32]),
        device: &Device,
    ) -> Result<(Vae, f64)> {
        let (model, value) = match &mut self.host {
            Some(host) => {
                let loss = host.step(optim, lr, (images, flips, eps));
                (model, loss.total)
            }
            None => {
                let b = images.len() / IMAGE_LEN;
                let x = images_to_tensor(images, flips, device);
                let eps = TensorData::new(eps.to_vec(), [b, eps.len() / b.max(1)]);
                let (recon, mu, logvar) = model.forward(x.clone(), Tensor::from_data(eps, device));
                let (loss, _, _) = vae_loss(recon, x, mu, logvar, self.kl_floor);
                let value = loss.clone().into_scalar::<f32>() as f64;
                let grads = GradientsParams::from_grads(loss.backward(), &model);
                (optim.step(lr, model, grads)?, value)
            }
        };
        if !value.is_finite() {
            return Err(WmError::Diverged(format!("vae loss {value}")));
        }
        Ok((model, value))
    }

    /// The model with every step applied (and the optimizer's moments up to date).
    pub fn finish(self, model: Vae, optim: &mut HostAdam) -> Vae {
        match self.host {
            Some(host) => host.finish(model, optim),
            None => model,
        }
    }
}

/// One pass of minibatches over `images` in an order shuffled by `rng` (kept in `order`),
/// adding each batch's loss times its size to `sum_loss`.
fn train_pass(
    mut model: Vae,
    (images, order, batch_buf): (&[u8], &mut Vec<usize>, &mut Vec<u8>),
    (optim, lr, rng, epoch, device): (&mut HostAdam, f64, &mut ChaCha8Rng, usize, &Device),
    config: &VaeConfig,
    sum_loss: &mut f64,
) -> Result<Vae> {
    let latent = config.latent_dim;
    order.clear();
    order.extend(0..images.len() / IMAGE_LEN);
    order.shuffle(rng);
    let mut steps = VaeSteps::start(&model, optim, device, config.kl_floor())?;
    for chunk in order.chunks(config.batch_size) {
        let b = chunk.len();
        batch_buf.clear();
        for &i in chunk {
            batch_buf.extend_from_slice(&images[i * IMAGE_LEN..(i + 1) * IMAGE_LEN]);
        }
        let flips: Option<Vec<bool>> = config.flip_augmentation.then(|| {
            (0..b)
                .map(|_| rand::RngExt::random_bool(rng, 0.5))
                .collect()
        });
        let eps = standard_normal(rng, b * latent);
        let (next, value) = steps
            .step(
                model,
                optim,
                lr,
                (batch_buf, flips.as_deref(), &eps),
                device,
            )
            .map_err(|e| match e {
                WmError::Diverged(m) => WmError::Diverged(format!("{m} in epoch {}", epoch + 1)),
                e => e,
            })?;
        model = next;
        *sum_loss += value * b as f64;
    }
    Ok(steps.finish(model, optim))
}

/// V in the shared training loop.
struct VaeTraining<'a> {
    config: &'a VaeConfig,
    train_images: Images<'a>,
    test_images: Images<'a>,
    /// Shuffled image order of the epoch (kept to reuse its allocation).
    order: Vec<usize>,
    /// The batch's images, gathered (kept to reuse its allocation).
    batch_buf: Vec<u8>,
}

impl Training for VaeTraining<'_> {
    type Model = Vae;
    type Config = VaeConfig;
    /// Reconstruction and KL parts of the held-out loss.
    type Eval = (f64, f64);
    type Metrics = VaeMetrics;

    const NAME: &'static str = "vae";
    const ARCHITECTURE: &'static str = ARCHITECTURE;

    fn config(&self) -> &VaeConfig {
        self.config
    }

    fn schedule(&self) -> Schedule {
        schedule_of!(self.config)
    }

    fn arch_json(&self) -> serde_json::Value {
        serde_json::to_value(VaeArch {
            latent_dim: self.config.latent_dim,
            image_size: IMAGE_SIZE,
        })
        .unwrap_or_default()
    }

    fn new_model(&self, device: &Device) -> Vae {
        Vae::new(self.config.latent_dim, self.config.seed, device)
    }

    /// The loss terms of a best model from before a resume are not kept: NaN until the next
    /// improvement.
    fn resumed_eval(&self, _info: &CheckpointInfo) -> (f64, f64) {
        (f64::NAN, f64::NAN)
    }

    fn train_epoch(
        &mut self,
        mut model: Vae,
        optim: &mut HostAdam,
        lr: f64,
        rng: &mut ChaCha8Rng,
        epoch: usize,
        device: &Device,
    ) -> Result<(Vae, EpochLoss)> {
        let config = self.config;
        let (mut sum_loss, mut n_train) = (0.0, 0);
        // A stream's units in the epoch's order, drawn before any batch.
        let units = match self.train_images {
            Images::Memory(_) => Vec::new(),
            Images::Stream { source, .. } => {
                let mut units: Vec<usize> = (0..source.units()).collect();
                units.shuffle(rng);
                units
            }
        };
        let mut pass = |model: Vae, images: &[u8]| {
            n_train += images.len() / IMAGE_LEN;
            train_pass(
                model,
                (images, &mut self.order, &mut self.batch_buf),
                (optim, lr, &mut *rng, epoch, device),
                config,
                &mut sum_loss,
            )
        };
        match self.train_images {
            Images::Memory(images) => model = pass(model, images)?,
            Images::Stream { source, buffer } => {
                for ids in units.chunks(buffer) {
                    model = pass(model, &read_units(source, ids)?)?;
                }
            }
        }
        Ok((
            model,
            EpochLoss {
                loss: sum_loss / n_train.max(1) as f64,
                items: n_train,
            },
        ))
    }

    fn evaluate(
        &mut self,
        model: &Vae,
        epoch: usize,
        _device: &Device,
    ) -> Result<(f64, (f64, f64))> {
        let eval_seed = self.config.seed ^ 0xE7A1_0000 ^ epoch as u64;
        let batch = self.config.eval_batch_size;
        let kl_floor = self.config.kl_floor();
        let (test_loss, test_rec, test_kl) = match self.test_images {
            Images::Memory(images) => evaluate_vae(model, images, batch, eval_seed, kl_floor)?,
            Images::Stream { source, buffer } => {
                // Buffer by buffer, each with its own noise seed, weighted by its images.
                let ids: Vec<usize> = (0..source.units()).collect();
                let (mut sums, mut n) = ([0.0; 3], 0usize);
                for (k, ids) in ids.chunks(buffer).enumerate() {
                    let images = read_units(source, ids)?;
                    let m = images.len() / IMAGE_LEN;
                    if m == 0 {
                        continue;
                    }
                    let seed = eval_seed ^ ((k as u64) << 32);
                    let (t, r, kl) = evaluate_vae(model, &images, batch, seed, kl_floor)?;
                    for (s, v) in sums.iter_mut().zip([t, r, kl]) {
                        *s += v * m as f64;
                    }
                    n += m;
                }
                if n == 0 {
                    return Err(WmError::Data("no held-out images to evaluate".into()));
                }
                let n = n as f64;
                (sums[0] / n, sums[1] / n, sums[2] / n)
            }
        };
        Ok((test_loss, (test_rec, test_kl)))
    }

    fn metrics(&self, run: &Run<Vae, (f64, f64)>) -> VaeMetrics {
        let (test_recon, test_kl) = run.best_eval().copied().unwrap_or((f64::NAN, f64::NAN));
        VaeMetrics {
            train_loss: run.last_train_loss,
            test_loss: run.state.best_loss,
            test_recon,
            test_kl,
            epochs: run.state.epoch,
            best_epoch: run.state.best_epoch,
            images_per_s: run.items_per_s(),
            final_learning_rate: run.state.learning_rate,
            train_loss_history: run.train_loss_history.clone(),
            test_loss_history: run.test_loss_history.clone(),
            resumed_from_epoch: run.resumed_from,
        }
    }
}
