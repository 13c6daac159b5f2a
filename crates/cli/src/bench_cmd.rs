//! `clothwm bench models`: throughput of V, M and C.

use anyhow::Result;
use clap::{Args, Subcommand};
use indicatif::ProgressBar;
use study::Config;
use study::train::{self, BenchConfig};

use crate::{print_result, with_threads};

/// What to benchmark.
#[derive(Subcommand)]
pub enum BenchCommand {
    /// V, M and C: VAE training and encoding (images/s), MDN-RNN training (sequences/s) and
    /// one LSTM step (µs) on synthetic data, and env steps per second of linear keypoint
    /// controllers rolling out in the smoke preset's environment.
    Models(ModelsArgs),
}

/// Arguments of `clothwm bench models`.
#[derive(Args)]
pub struct ModelsArgs {
    /// Compute device: cpu, wgpu[:N] (`--features wgpu`) or cuda:N (`--features cuda`);
    /// default: the smoke preset's study.device.
    #[arg(long)]
    device: Option<String>,
    /// Rayon threads (default: all cores).
    #[arg(long)]
    threads: Option<usize>,
    /// Controller rollouts timed in the environment.
    #[arg(long, default_value_t = 16)]
    rollouts: usize,
    /// Print one JSON object on stdout.
    #[arg(long)]
    json: bool,
}

/// Runs `clothwm bench ...`.
pub fn run(cmd: BenchCommand) -> Result<()> {
    let BenchCommand::Models(a) = cmd;
    let config = Config::preset("smoke")?;
    let device = train::parse_device(a.device.as_deref().unwrap_or(&config.study.device))?;
    let spinner = ProgressBar::new_spinner().with_message("benchmarking V, M and C");
    if a.json {
        spinner.set_draw_target(indicatif::ProgressDrawTarget::hidden());
    }
    spinner.enable_steady_tick(std::time::Duration::from_millis(200));
    let r = with_threads(a.threads, || {
        train::bench_models(&config, &BenchConfig::default(), a.rollouts, &device)
    })??;
    spinner.finish_and_clear();
    print_result(a.json, &r, |r| {
        let m = &r.models;
        println!(
            "device {} ({} threads)\n  V train   {:>10.1} images/s\n  V encode  {:>10.1} images/s\n  M train   {:>10.1} sequences/s\n  LSTM step {:>10.1} µs\n  C rollout {:>10.1} env steps/s ({} linear keypoint rollouts, smoke env)",
            m.device,
            m.threads,
            m.vae_train_img_per_s,
            m.vae_encode_img_per_s,
            m.mdrnn_train_seq_per_s,
            m.lstm_step_us,
            r.controller_rollout_steps_per_s,
            r.controller_rollouts
        );
    })
}
