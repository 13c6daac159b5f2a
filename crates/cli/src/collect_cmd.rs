//! `clothwm collect`: write a dataset of rollouts.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::Args;
use dataset::{DatasetWriter, WriteMode};
use foldenv::PolicyKind;
use foldenv::collect::collect;

use crate::{ConfigArgs, progress_bar, with_threads};

/// Arguments of `clothwm collect`.
#[derive(Args)]
pub struct CollectArgs {
    /// Policy generating the rollouts: random (uniform actions, the study's), brownian,
    /// zero, pick-drag (grasps a random particle, drags it along a random arc, releases:
    /// data in which the cloth is pulled, settings in [policy.pick_drag]), scripted or
    /// cem-oracle.
    #[arg(long, default_value = "random", value_parser = |s: &str| s.parse::<PolicyKind>())]
    policy: PolicyKind,
    /// Number of rollouts to write.
    #[arg(long, default_value_t = 200)]
    rollouts: usize,
    /// Directory to write `rollout_NNNNNN.npz` files and `manifest.json` into.
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
    /// Dataset seed; rollout i is seeded from (seed, i), whatever the thread count.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    #[command(flatten)]
    source: ConfigArgs,
    /// Rayon threads (default: all cores). The dataset does not depend on it.
    #[arg(long)]
    threads: Option<usize>,
    /// Add rollouts to an existing dataset in DIR.
    #[arg(long, conflicts_with = "overwrite")]
    append: bool,
    /// Replace an existing dataset in DIR.
    #[arg(long)]
    overwrite: bool,
    /// Store every particle's position and what each picker holds (npz keys `particles`,
    /// (T+1) × N × 3, and `held`, T × 2), for a learned particle model, instead of images:
    /// the same as `--set env.observation.mode=particles`.
    #[arg(long)]
    particles: bool,
    /// Print a JSON summary on stdout.
    #[arg(long)]
    json: bool,
}

/// Runs `clothwm collect`.
pub fn run(args: CollectArgs) -> Result<()> {
    let mut config = args.source.load()?;
    if args.particles {
        config.env.observation.mode = foldenv::config::ObservationMode::Particles;
    }
    if args.rollouts == 0 {
        bail!("--rollouts must be at least 1");
    }
    let mode = match (args.append, args.overwrite) {
        (true, _) => WriteMode::Append,
        (_, true) => WriteMode::Overwrite,
        _ => WriteMode::New,
    };
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("cannot create the output directory {}", args.out.display()))?;
    let writer = DatasetWriter::create(&args.out, mode)?;
    let bar = progress_bar(
        args.rollouts as u64,
        "{spinner} collecting [{bar:30}] {pos}/{len} rollouts  {per_sec}  ETA {eta}",
    );
    if args.json {
        bar.set_draw_target(indicatif::ProgressDrawTarget::hidden());
    }
    let start = std::time::Instant::now();
    let summary = with_threads(args.threads, || {
        collect(
            &config.env,
            args.policy,
            &config.policy,
            args.rollouts,
            args.seed,
            writer,
            &|| bar.inc(1),
        )
    })??;
    bar.finish_and_clear();
    let secs = start.elapsed().as_secs_f64();
    let bytes: u64 = std::fs::read_dir(&args.out)?
        .filter_map(|e| e.ok()?.metadata().ok())
        .map(|m| m.len())
        .sum();
    if args.json {
        let mut v = serde_json::to_value(&summary)?;
        v["wall_s"] = secs.into();
        v["rollouts_per_s"] = (summary.rollouts as f64 / secs).into();
        v["bytes_on_disk"] = bytes.into();
        v["threads"] = with_threads(args.threads, rayon::current_num_threads)?.into();
        println!("{v}");
    } else {
        println!(
            "wrote {} rollouts ({} in {}) in {:.1} s: {:.2} rollouts/s, {:.1} MB on disk; mean normalized performance {:.3}; a picker holds a particle after {:.1} % of the steps",
            summary.rollouts,
            summary.total_rollouts,
            args.out.display(),
            secs,
            summary.rollouts as f64 / secs,
            bytes as f64 / 1e6,
            summary.mean_final_normalized_performance,
            100.0 * summary.grasp_fraction
        );
    }
    Ok(())
}
