//! `clothwm env …`: run one episode, measure the environment's speed, or soak it.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand};
use foldenv::{
    ClothFoldEnv, PolicyKind, Recorder, VideoEvery, VideoRecorder,
    bench::bench_env,
    make_policy, run_episode,
    soak::{SoakReport, SoakSettings, SoakTotals, soak},
};
use indicatif::ProgressBar;
use render::{GifWriter, write_png};
use serde::Serialize;

use crate::{ConfigArgs, print_result, progress_bar, with_threads};

/// Commands on the ClothFold environment.
#[derive(Subcommand)]
pub enum EnvCommand {
    /// Run one episode of a built-in policy and report how well it folded.
    Rollout(RolloutArgs),
    /// Measure env steps per second (physics; rendering once observations are images).
    Bench(BenchArgs),
    /// Run many env steps of random policies over many seeds and report what a blow-up would
    /// leave behind: non-finite positions, particle speed, edge strain (its maximum, its
    /// 99.9th percentile over frames, how often an edge is over twice its rest length).
    Soak(SoakArgs),
}

/// Arguments of `clothwm env rollout`.
#[derive(Args)]
pub struct RolloutArgs {
    /// Policy: random (uniform actions), brownian (random walk), zero (idle), pick-drag
    /// (grasp a random particle, drag it along a random arc, release, settle; settings in
    /// [policy.pick_drag]), scripted (the hand-written fold) or cem-oracle (SoftGym's dynamics oracle: CEM over action
    /// sequences scored by the simulator itself, settings in [policy.cem]; slow: each step
    /// simulates iterations × population × horizon steps).
    #[arg(long, default_value = "scripted", value_parser = parse_policy)]
    policy: PolicyKind,
    /// Episode seed: picks the variation (when enabled) and seeds random policies.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    #[command(flatten)]
    source: ConfigArgs,
    /// Rayon threads for the physics (default: all cores). Results do not depend on it.
    #[arg(long)]
    threads: Option<usize>,
    /// Print one JSON object on stdout instead of a human-readable summary.
    #[arg(long)]
    json: bool,
    /// Write the episode as an animated GIF here.
    #[arg(long, value_name = "PATH")]
    gif: Option<PathBuf>,
    /// Write the last frame as a PNG here.
    #[arg(long, value_name = "PATH")]
    final_png: Option<PathBuf>,
    /// Side of the GIF / PNG frames in pixels (the observation stays at its configured size).
    #[arg(long, value_name = "PX", default_value_t = 256)]
    size: usize,
    /// GIF frame rate: `frame` takes every physics frame, `step` one frame per env step.
    #[arg(long, value_name = "EVERY", default_value = "step", value_parser = ["frame", "step"])]
    gif_every: String,
    /// Draw the 24 keypoints (cyan) and the pickers' centres (yellow) on the frames.
    #[arg(long)]
    keypoints: bool,
}

/// Arguments of `clothwm env bench`.
#[derive(Args)]
pub struct BenchArgs {
    #[command(flatten)]
    source: ConfigArgs,
    /// Rayon threads for the physics (default: all cores).
    #[arg(long)]
    threads: Option<usize>,
    /// Env steps to time (episodes of the policy repeat as needed).
    #[arg(long, default_value_t = 200)]
    steps: usize,
    /// Timed runs of those steps; the fastest is reported (other work on the machine
    /// only ever slows a run down), every run's env steps/s too.
    #[arg(long, default_value_t = 3)]
    repeats: usize,
    /// Policy driving the cloth while timed.
    #[arg(long, default_value = "scripted", value_parser = parse_policy)]
    policy: PolicyKind,
    /// Time the physics alone, without rendering observations.
    #[arg(long)]
    no_render: bool,
    /// Print one JSON object on stdout.
    #[arg(long)]
    json: bool,
}

/// Arguments of `clothwm env soak`.
#[derive(Args)]
pub struct SoakArgs {
    #[command(flatten)]
    source: ConfigArgs,
    /// Env steps in total, split evenly between the policies, each share into episodes of
    /// the configured horizon (the last one cut short).
    #[arg(long, default_value_t = 1_000_000)]
    steps: u64,
    /// Base seed: episode e of the p-th policy is reset with a seed derived from it, p and e,
    /// so a soak is reproducible whatever the thread count.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Policies to run, comma-separated (random: uniform actions, pick flags re-drawn every
    /// step; brownian: a random walk, pick flags held for a while).
    #[arg(long, value_delimiter = ',', default_value = "random,brownian", value_parser = parse_policy)]
    policies: Vec<PolicyKind>,
    /// Rayon threads for the episodes (default: all cores). Results do not depend on it.
    #[arg(long)]
    threads: Option<usize>,
    /// An edge longer than this many times its rest length counts as over-stretched; the
    /// soak reports the fraction of physics frames with such an edge.
    #[arg(long, value_name = "RATIO", default_value_t = SoakSettings::default().overstretch_ratio)]
    overstretch_ratio: f32,
    /// Quantile of the frames' largest edge strains to report (0.999: the 99.9th percentile).
    #[arg(long, value_name = "Q", default_value_t = SoakSettings::default().strain_quantile)]
    strain_quantile: f64,
    /// Print one JSON object on stdout instead of a human-readable summary.
    #[arg(long)]
    json: bool,
}

fn parse_policy(s: &str) -> Result<PolicyKind, String> {
    s.parse()
}

/// Runs an `env` subcommand.
pub fn run(cmd: EnvCommand) -> Result<()> {
    match cmd {
        EnvCommand::Rollout(args) => rollout(args),
        EnvCommand::Bench(args) => bench(args),
        EnvCommand::Soak(args) => soak_cmd(args),
    }
}

fn soak_cmd(args: SoakArgs) -> Result<()> {
    let config = args.source.load()?;
    if args.steps == 0 {
        bail!("--steps must be at least 1");
    }
    if args.policies.is_empty() {
        bail!("--policies needs at least one policy");
    }
    let settings = SoakSettings {
        total_steps: args.steps,
        base_seed: args.seed,
        overstretch_ratio: args.overstretch_ratio,
        strain_quantile: args.strain_quantile,
    };
    if let Some(reason) = settings.problem() {
        bail!("--overstretch-ratio / --strain-quantile: {reason}");
    }
    let bar = progress_bar(
        args.steps,
        "{spinner} soaking [{bar:30}] {pos}/{len} env steps  {per_sec}  ETA {eta}",
    );
    let report = with_threads(args.threads, || {
        soak(
            &config.env,
            &config.policy,
            &args.policies,
            &settings,
            &|n| bar.inc(n),
        )
    })?
    .context("the soak failed")?;
    bar.finish_and_clear();
    print_result(args.json, &report, print_soak)
}

/// The soak's figures as a table: all policies together, then each one.
fn print_soak(report: &SoakReport) {
    println!(
        "{} env steps on {} particles, {} thread(s), base seed {}: {:.1} env steps/s in {:.1} s",
        report.totals.steps,
        report.particles,
        report.threads,
        report.base_seed,
        report.steps_per_s,
        report.wall_s
    );
    let over = format!("over {}× rest", report.overstretch_ratio);
    let quantile = format!("strain q{}", report.strain_quantile);
    println!(
        "  {:<10} {:>9} {:>9} {:>10} {:>11} {:>10} {:>16} {:>13} {:>12}",
        "policy",
        "steps",
        "episodes",
        "non-finite",
        "max speed",
        "max strain",
        quantile,
        over,
        "both holding"
    );
    let row = |name: &str, t: &SoakTotals| {
        println!(
            "  {:<10} {:>9} {:>9} {:>10} {:>7.2} m/s {:>10.3} {:>16.3} {:>12.4}% {:>11.1}%",
            name,
            t.steps,
            t.episodes,
            t.non_finite_positions,
            t.max_particle_speed_mps,
            t.max_edge_strain,
            t.edge_strain_quantile,
            100.0 * t.overstretched_frame_fraction,
            100.0 * t.both_holding_fraction
        );
    };
    row("all", &report.totals);
    for p in &report.policies {
        row(&p.policy, &p.totals);
    }
}

#[derive(Serialize)]
struct RolloutReport {
    policy: &'static str,
    seed: u64,
    particles: usize,
    grid: [usize; 2],
    variation: usize,
    #[serde(flatten)]
    summary: foldenv::EpisodeSummary,
    wall_s: f64,
    /// Env steps the planner simulated (cem-oracle only).
    #[serde(skip_serializing_if = "Option::is_none")]
    planning_sim_steps: Option<u64>,
}

fn rollout(args: RolloutArgs) -> Result<()> {
    let config = args.source.load()?;
    if !(8..=4096).contains(&args.size) {
        bail!(
            "--size must be between 8 and 4096 pixels, not {}",
            args.size
        );
    }
    let report = with_threads(args.threads, || -> Result<RolloutReport> {
        let mut env =
            ClothFoldEnv::new(config.env.clone()).context("cannot build the environment")?;
        let mut policy = make_policy(args.policy, &config.policy);
        let start = std::time::Instant::now();
        // A bar for the planner, whose episodes take minutes; other policies finish in
        // seconds.
        let mut bar = StepBar(
            (args.policy == PolicyKind::CemOracle && !args.json).then(|| {
                progress_bar(
                    config.env.horizon as u64,
                    "{spinner} planning [{bar:30}] {pos}/{len} env steps  ETA {eta}",
                )
            }),
        );
        let summary = if args.gif.is_some() || args.final_png.is_some() {
            let gif = match &args.gif {
                Some(path) => Some(GifWriter::create(
                    path,
                    args.size,
                    args.size,
                    gif_delay_cs(&args, &config),
                )?),
                None => None,
            };
            let every = if args.gif_every == "frame" {
                VideoEvery::Frame
            } else {
                VideoEvery::Step
            };
            let recorder = VideoRecorder::new(gif, args.size, every, args.keypoints);
            let mut both = (recorder, &mut bar);
            let summary = run_episode(&mut env, policy.as_mut(), args.seed, &mut both)?;
            let last = both.0.finish()?;
            if let (Some(path), Some(frame)) = (&args.final_png, last) {
                write_png(path, &frame)?;
            }
            summary
        } else {
            run_episode(&mut env, policy.as_mut(), args.seed, &mut bar)?
        };
        if let Some(b) = &bar.0 {
            b.finish_and_clear();
        }
        Ok(RolloutReport {
            policy: args.policy.name(),
            seed: args.seed,
            particles: env.sim().positions().len(),
            grid: env.sim().grid(),
            variation: env.info().variation,
            planning_sim_steps: (args.policy == PolicyKind::CemOracle)
                .then(|| config.policy.cem.episode_model_steps(summary.steps)),
            summary,
            wall_s: start.elapsed().as_secs_f64(),
        })
    })??;
    print_result(args.json, &report, |report| {
        let s = &report.summary;
        println!(
            "{} policy, seed {}, {}×{} cloth ({} particles), {} steps in {:.2} s",
            report.policy,
            report.seed,
            report.grid[0],
            report.grid[1],
            report.particles,
            s.steps,
            report.wall_s
        );
        println!("  return                  {:.3}", s.episode_return);
        println!("  final performance       {:.4}", s.final_performance);
        println!(
            "  normalized performance  {:.3} (best {:.3})",
            s.final_normalized_performance, s.max_normalized_performance
        );
        println!("  state hash              {}", s.state_hash);
        if let Some(sim) = report.planning_sim_steps {
            println!(
                "  planning                {sim} simulated steps ({:.0} per real step)",
                sim as f64 / s.steps.max(1) as f64
            );
        }
        println!("  non-finite positions    {}", s.non_finite_positions);
        println!(
            "  steps with a grasp      {} of {} ({:.1} %)",
            s.grasp_steps,
            s.steps,
            100.0 * s.grasp_steps as f64 / s.steps.max(1) as f64
        );
    })
}

/// Ticks a progress bar once per env step.
struct StepBar(Option<ProgressBar>);

impl Recorder for StepBar {
    fn on_step(
        &mut self,
        _env: &mut ClothFoldEnv,
        _action: &foldenv::Action,
        _step: &foldenv::Step,
    ) -> Result<(), foldenv::EnvError> {
        if let Some(b) = &self.0 {
            b.inc(1);
        }
        Ok(())
    }
}

/// GIF frame delay so the video plays at simulated speed (GIF delays are in 1/100 s).
fn gif_delay_cs(args: &RolloutArgs, config: &study::Config) -> u16 {
    let frame_s = config.env.sim.solver.frame_dt_s;
    let per_image_s = if args.gif_every == "frame" {
        frame_s
    } else {
        frame_s * config.env.action_repeat as f32
    };
    (per_image_s * 100.0).round().clamp(2.0, 1000.0) as u16
}

fn bench(args: BenchArgs) -> Result<()> {
    let mut config = args.source.load()?;
    if args.no_render {
        config.env.observation.mode = foldenv::config::ObservationMode::Keypoints;
    }
    let report = with_threads(args.threads, || -> Result<_> {
        let mut env =
            ClothFoldEnv::new(config.env.clone()).context("cannot build the environment")?;
        Ok(bench_env(
            &mut env,
            args.policy,
            &config.policy,
            args.steps.max(1),
            args.repeats.max(1),
        )?)
    })??;
    print_result(args.json, &report, |report| {
        println!(
            "{} particles, {} thread(s), {} policy, rendering {}: {:.1} env steps/s (fastest of {} runs: {}), {:.0} frames/s, {:.1} ns per particle-substep ({:.2} ms per step); render 64 px {:.2} ms, 256 px {:.2} ms",
            report.particles,
            report.threads,
            report.policy,
            if report.render { "on" } else { "off" },
            report.env_steps_per_s,
            report.repeats,
            report
                .env_steps_per_s_runs
                .iter()
                .map(|r| format!("{r:.1}"))
                .collect::<Vec<_>>()
                .join(", "),
            report.frames_per_s,
            report.ns_per_particle_substep,
            report.step_ms,
            report.render_ms_64,
            report.render_ms_256
        );
    })
}
