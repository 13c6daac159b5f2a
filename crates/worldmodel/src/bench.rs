//! Throughput benchmarks of V, M and C on synthetic data (`clothwm bench models --json`).

use crate::Result;
use crate::adam::{AdamParams, HostAdam};
use crate::controller::{CnnController, CnnControllerConfig, LinearController};
use crate::data::{IMAGE_LEN, SequenceEpisode};
use crate::mdrnn::{Mdrnn, MdrnnCell, MdrnnConfig};
use crate::vae::Vae;
use burn::tensor::Device;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::time::Instant;

/// What to run. Sizes are small enough for seconds on 2 cores.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BenchConfig {
    /// VAE training batches timed, after one warm-up batch (default 8).
    pub vae_train_batches: usize,
    /// VAE training batch size (default 32).
    pub vae_batch_size: usize,
    /// Images encoded for the encode benchmark (default 512, in batches of 256).
    pub vae_encode_images: usize,
    /// MDN-RNN training batches timed, after one warm-up batch (default 8).
    pub mdrnn_train_batches: usize,
    /// MDN-RNN shape and batch (default: `MdrnnConfig::default()`, 32-d latent).
    pub mdrnn: MdrnnConfig,
    /// Single LSTM steps timed at batch 1 (default 2 000).
    pub lstm_steps: usize,
    /// Linear controller steps timed (default 100 000).
    pub controller_steps: usize,
    /// CNN controller steps timed (default 500).
    pub cnn_controller_steps: usize,
    /// Seed of the synthetic data (default 0).
    pub seed: u64,
}

impl Default for BenchConfig {
    fn default() -> Self {
        Self {
            vae_train_batches: 8,
            vae_batch_size: 32,
            vae_encode_images: 512,
            mdrnn_train_batches: 8,
            mdrnn: MdrnnConfig::default(),
            lstm_steps: 2000,
            controller_steps: 100_000,
            cnn_controller_steps: 500,
            seed: 0,
        }
    }
}

/// Measured throughputs.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BenchReport {
    /// Device the burn parts ran on.
    pub device: String,
    /// Rayon threads available.
    pub threads: usize,
    /// VAE training (forward + backward + Adam), images per second.
    pub vae_train_img_per_s: f64,
    /// VAE encoding (latent means, no autodiff), images per second.
    pub vae_encode_img_per_s: f64,
    /// MDN-RNN training (BPTT over `seq_len` steps + Adam), sequences per second.
    pub mdrnn_train_seq_per_s: f64,
    /// One plain-Rust MDN-RNN step (LSTM + mixture head) at batch 1, microseconds.
    pub lstm_step_us: f64,
    /// One linear controller step on `[z, h]` (32 + 256 inputs), microseconds.
    pub controller_step_us: f64,
    /// One CNN controller step on a 64 × 64 × 3 image, microseconds.
    pub cnn_controller_step_us: f64,
    /// Parameters of the linear controller on `[z, h]`.
    pub linear_controller_params: usize,
    /// Parameters of the CNN controller.
    pub cnn_controller_params: usize,
}

/// Synthetic u8 HWC images: a coloured rectangle (sides 12 to 27 pixels) at a random position
/// on a grey floor.
pub fn synthetic_images(n: usize, seed: u64) -> Vec<u8> {
    synthetic_images_sized(n, 12..28, seed)
}

/// Like [`synthetic_images`] with rectangle sides drawn from `sides` (pixels, within 1..64).
pub fn synthetic_images_sized(n: usize, sides: std::ops::Range<usize>, seed: u64) -> Vec<u8> {
    let sides = sides.start.clamp(1, 63)..sides.end.clamp(2, 64).max(sides.start.clamp(1, 63) + 1);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut out = vec![0u8; n * IMAGE_LEN];
    for img in out.chunks_mut(IMAGE_LEN) {
        let (w, h) = (
            rng.random_range(sides.clone()),
            rng.random_range(sides.clone()),
        );
        let (x0, y0) = (rng.random_range(0..64 - w), rng.random_range(0..64 - h));
        let colour = [
            rng.random_range(150..=255u8),
            rng.random_range(0..120u8),
            rng.random_range(0..200u8),
        ];
        for y in 0..64 {
            for x in 0..64 {
                let p = (y * 64 + x) * 3;
                let inside = x >= x0 && x < x0 + w && y >= y0 && y < y0 + h;
                let c = if inside { colour } else { [90, 90, 90] };
                img[p..p + 3].copy_from_slice(&c);
            }
        }
    }
    out
}

fn time_it<F: FnMut() -> Result<()>>(reps: usize, mut f: F) -> Result<f64> {
    f()?; // warm-up
    let t0 = Instant::now();
    for _ in 0..reps {
        f()?;
    }
    Ok(t0.elapsed().as_secs_f64() / reps.max(1) as f64)
}

/// Runs every benchmark on `device` (threads: the current rayon pool).
pub fn bench_models(config: &BenchConfig, device: &Device) -> Result<BenchReport> {
    config.mdrnn.validate()?;
    let ad = device.clone().autodiff();
    let bs = config.vae_batch_size.max(1);

    // V training.
    let images = synthetic_images(bs, config.seed);
    let mut vae = Vae::new(32, config.seed, &ad);
    let mut optim = HostAdam::new(AdamParams::default());
    let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
    let mut steps = crate::vae::VaeSteps::start(&vae, &optim, &ad, 0.0)?;
    let vae_step_s = time_it(config.vae_train_batches, || {
        let eps: Vec<f32> = (0..bs * 32).map(|_| rng.random_range(-1.0..1.0)).collect();
        let (next, _) = steps.step(vae.clone(), &mut optim, 1e-3, (&images, None, &eps), &ad)?;
        vae = next;
        Ok(())
    })?;
    std::hint::black_box(steps.finish(vae, &mut optim));

    // V encoding.
    let enc_images = synthetic_images(config.vae_encode_images.max(1), config.seed + 1);
    let vae_inf = Vae::new(32, config.seed, device);
    let enc_s = time_it(1, || vae_inf.encode_images(&enc_images, 256).map(|_| ()))?;

    // M training.
    let mc = &config.mdrnn;
    let arch = mc.arch();
    let t = mc.seq_len;
    let mut rng = ChaCha8Rng::seed_from_u64(config.seed + 2);
    let ep = SequenceEpisode {
        states: (0..(t + 1) * mc.latent_dim)
            .map(|_| rng.random_range(-1.0..1.0))
            .collect(),
        actions: (0..t * mc.action_dim)
            .map(|_| rng.random_range(-1.0..1.0))
            .collect(),
        rewards: vec![0.0; t],
        dones: vec![0.0; t],
    };
    // The training step itself (fused on the CPU), on one batch of copies of the episode.
    let mut mdrnn = Mdrnn::new(arch, config.seed, &ad);
    let mut optim = HostAdam::new(AdamParams::default());
    let episodes = vec![ep.clone(); mc.batch_size];
    let windows: Vec<_> = (0..mc.batch_size).map(|e| (e, 0)).collect();
    let batch = crate::mdrnn::assemble(&episodes, &windows, mc);
    let b = mc.batch_size;
    let mdrnn_step_s = time_it(config.mdrnn_train_batches, || {
        let (next, _, _) =
            crate::mdrnn::train_step(mdrnn.clone(), &mut optim, 1e-3, &batch, mc, &ad)?;
        mdrnn = next;
        Ok(())
    })?;

    // M single step, plain Rust.
    let cell = MdrnnCell::untrained(arch, config.seed)?;
    let mut state = cell.initial_state(1);
    let z = &ep.states[..mc.latent_dim];
    let a = &ep.actions[..mc.action_dim];
    let lstm_s = time_it(config.lstm_steps, || {
        let (mix, next) = cell.step(z, a, &state)?;
        std::hint::black_box(&mix);
        state = next;
        Ok(())
    })?;

    // C.
    let lin = LinearController::random(mc.latent_dim + mc.hidden_dim, config.seed);
    let h = state.h.clone();
    let ctrl_s = time_it(config.controller_steps, || {
        std::hint::black_box(lin.act_zh(std::hint::black_box(z), &h));
        Ok(())
    })?;
    let cnn = CnnController::random(CnnControllerConfig::default(), config.seed)?;
    let cnn_s = time_it(config.cnn_controller_steps, || {
        std::hint::black_box(cnn.act(&enc_images[..IMAGE_LEN])?);
        Ok(())
    })?;

    Ok(BenchReport {
        device: format!("{device:?}"),
        threads: rayon::current_num_threads(),
        vae_train_img_per_s: bs as f64 / vae_step_s,
        vae_encode_img_per_s: enc_images.len() as f64 / IMAGE_LEN as f64 / enc_s,
        mdrnn_train_seq_per_s: b as f64 / mdrnn_step_s,
        lstm_step_us: lstm_s * 1e6,
        controller_step_us: ctrl_s * 1e6,
        cnn_controller_step_us: cnn_s * 1e6,
        linear_controller_params: lin.num_params(),
        cnn_controller_params: cnn.num_params(),
    })
}
