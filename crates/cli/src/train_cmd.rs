//! `clothwm train vae|mdrnn|controller|dynamics`: train V, M or C on its own, outside the
//! study, or the learned cloth model.

use std::path::PathBuf;

use anyhow::Result;
use clap::{Args, Subcommand};
use indicatif::{ProgressBar, ProgressDrawTarget};
use study::train::{self, ControllerOptions, EpochProgress, MemorySource, StateSource};

use crate::{ConfigArgs, print_result, with_threads};

/// The model to train.
#[derive(Subcommand)]
pub enum TrainCommand {
    /// V: the convolutional VAE, on every image of a dataset, whole rollouts held out (the
    /// config's `study.holdout_fraction`). Images stream from the files, `vae.stream_buffer`
    /// rollouts at a time, so memory does not grow with the dataset. Writes the checkpoint (vae.safetensors + vae.json,
    /// vae_last.* to resume), losses.csv (one row per epoch) and reconstructions.png
    /// (held-out frames over their reconstructions) into --out.
    Vae(VaeArgs),
    /// M: the MDN-RNN, on a dataset's episodes with states from a trained VAE (vae:DIR) or
    /// standardised keypoints (the standardizer is saved as standardizer.json in --out).
    /// Reports train_nll, test_nll and baseline_nll (the "next state = this state" predictor
    /// M must beat).
    Mdrnn(MdrnnArgs),
    /// C: CMA-ES on the controller in the real environment (the config's env). Writes
    /// metrics.csv/metrics.jsonl (per generation: every candidate's mean return, best-so-far,
    /// mean and 95% CI), best.json (best parameters) and state.json (the CMA-ES state, saved
    /// every generation so --resume continues exactly).
    Controller(ControllerArgs),
    /// The learned cloth model: a mesh graph network over the particles of rollouts
    /// collected with `clothwm collect --particles` (one cloth, no variations), settings in
    /// [dynamics]. Holds out the last rollouts (dynamics.holdout_fraction) and reports the
    /// open-loop error at each of dynamics.horizons against "nothing moves" (with --json,
    /// `open_loop`: `{steps, model, nothing_moves}`, mean squared position errors in m²).
    /// Writes dynamics.json (the model), training.json (losses per epoch, open-loop
    /// errors) and model_vs_simulator.gif and .png (the first held-out rollout, simulator beside the
    /// model rolled forward on its own) into --out.
    Dynamics(DynamicsArgs),
}

/// Arguments of `clothwm train dynamics`.
#[derive(Args)]
pub struct DynamicsArgs {
    /// Dataset directory (rollout_*.npz with particles).
    #[arg(long, value_name = "DIR")]
    data: PathBuf,
    /// Epochs (default: the config's dynamics.epochs).
    #[arg(long)]
    epochs: Option<usize>,
    #[command(flatten)]
    run: Run,
}

/// What `clothwm train dynamics` reports.
#[derive(serde::Serialize)]
struct DynamicsSummary {
    rollouts: usize,
    heldout_rollouts: usize,
    particles: usize,
    edges: usize,
    parameters: usize,
    epochs: Vec<study::train::dynamics::DynamicsEpoch>,
    open_loop: Vec<study::train::dynamics::OpenLoopError>,
    env_steps_per_s: f64,
    wall_s: f64,
    model: PathBuf,
    /// The first held-out rollout, simulator beside model, open loop from its start.
    gif: PathBuf,
}

/// Writes a GIF of held-out rollout `r`: the simulator (left) beside the model rolled
/// forward on its own from the same start with the same pickers (right), one frame per env
/// step for up to `steps` steps; and the same as a PNG beside it, the frames at each of
/// `stills` steps stacked top to bottom.
fn model_vs_simulator_gif(
    path: &std::path::Path,
    config: &study::Config,
    trained: &study::train::dynamics::TrainedDynamics,
    r: &dataset::Rollout,
    steps: usize,
    stills: &[usize],
) -> Result<()> {
    use glam::Vec3A;
    let rest = r.particles_at(0).unwrap_or_default();
    let grid = study::train::dynamics::graph::grid_of(rest)
        .ok_or_else(|| anyhow::anyhow!("the rollout's first state is not a flat cloth grid"))?;
    let predicted = study::train::dynamics::open_loop(&trained.model, &trained.graph, r, 0, steps)?;
    let mut renderer = render::Renderer::new(&config.env.render)?;
    let side = 256;
    let mut gif = render::GifWriter::create(path, 2 * side, side, 16)?;
    let points = |v: &[f32]| -> Vec<Vec3A> {
        v.chunks_exact(3)
            .map(|p| Vec3A::new(p[0], p[1], p[2]))
            .collect()
    };
    let stills: Vec<usize> = std::iter::once(0)
        .chain(stills.iter().copied().filter(|&t| t <= predicted.len()))
        .collect();
    let mut png = render::Frame::filled(2 * side, side * stills.len(), [255, 255, 255]);
    for t in 0..=predicted.len() {
        let pickers = points(r.pickers_at(t).unwrap_or_default());
        let mut frame = render::Frame::filled(2 * side, side, [255, 255, 255]);
        let model = if t == 0 { rest } else { &predicted[t - 1] };
        for (x0, positions) in [(0, r.particles_at(t).unwrap_or_default()), (side, model)] {
            let positions = points(positions);
            let scene = render::Scene {
                positions: &positions,
                grid,
                pickers: &pickers,
                picker_radius_m: config.env.sim.picker.radius_m,
            };
            frame.blit(&renderer.render_frame_size(&scene, side, side)?, x0, 0);
        }
        gif.push(&frame)?;
        if let Some(row) = stills.iter().position(|&s| s == t) {
            png.blit(&frame, 0, row * side);
        }
    }
    gif.finish()?;
    render::write_png(path.with_extension("png"), &png)?;
    Ok(())
}

fn train_dynamics(args: &DynamicsArgs) -> Result<()> {
    use anyhow::Context;
    let a = &args.run;
    let mut config = a.source.load()?;
    if let Some(e) = args.epochs {
        config.dynamics.epochs = e;
        config.validate().map_err(anyhow::Error::msg)?;
    }
    let data = dataset::Dataset::open(&args.data)?;
    let rollouts = data
        .paths()
        .iter()
        .map(dataset::Rollout::read_npz)
        .collect::<std::result::Result<Vec<_>, _>>()?;
    std::fs::create_dir_all(&a.out)
        .with_context(|| format!("cannot create the output directory {}", a.out.display()))?;
    let bar = progress_bar(
        config.dynamics.epochs,
        "training the cloth model",
        "epoch",
        a.json,
    );
    let start = std::time::Instant::now();
    let trained = with_threads(a.threads, || {
        study::train::dynamics::train_dynamics(&rollouts, &config.dynamics, &mut |e| {
            bar.set_position(e.epoch as u64);
            bar.set_message(format!(
                "loss {:.4}  held-out 1-step error {:.2e} m²",
                e.train_loss, e.heldout_one_step
            ));
        })
    })??;
    bar.finish_and_clear();
    let wall_s = start.elapsed().as_secs_f64();
    let model = a.out.join("dynamics.json");
    trained.model.save(&model)?;
    let gif = a.out.join("model_vs_simulator.gif");
    let longest = config.dynamics.horizons.iter().copied().max().unwrap_or(1);
    let first_heldout = &rollouts[trained.heldout[0]];
    let horizons = &config.dynamics.horizons;
    model_vs_simulator_gif(&gif, &config, &trained, first_heldout, longest, horizons)?;
    let train_steps: usize = rollouts[..trained.heldout[0]].iter().map(|r| r.len()).sum();
    let summary = DynamicsSummary {
        rollouts: rollouts.len(),
        heldout_rollouts: trained.heldout.len(),
        particles: trained.graph.nodes,
        edges: trained.graph.edges(),
        parameters: trained.model.params.len(),
        env_steps_per_s: (train_steps * config.dynamics.epochs) as f64
            / trained
                .epochs
                .last()
                .map_or(wall_s, |e| e.seconds)
                .max(1e-9),
        epochs: trained.epochs,
        open_loop: trained.open_loop,
        wall_s,
        model,
        gif,
    };
    let json = serde_json::to_vec_pretty(&summary)?;
    atomicio::write(a.out.join("training.json"), json)
        .with_context(|| format!("cannot write {}", a.out.join("training.json").display()))?;
    print_result(a.json, &summary, |s| {
        println!(
            "cloth model: {} particles, {} edges, {} parameters; {} epochs on {} rollouts ({} held out) in {:.1} s ({:.0} env steps/s); {}",
            s.particles,
            s.edges,
            s.parameters,
            s.epochs.len(),
            s.rollouts - s.heldout_rollouts,
            s.heldout_rollouts,
            s.wall_s,
            s.env_steps_per_s,
            s.model.display()
        );
        println!(
            "  {} (and .png, at steps 0 and each horizon): the first held-out rollout, simulator (left) beside the model (right)",
            s.gif.display()
        );
        for e in &s.open_loop {
            println!(
                "  open loop, {:>2} steps ahead: mean squared position error {:.3e} m² (nothing moves: {:.3e}, ratio {:.2})",
                e.steps,
                e.model,
                e.nothing_moves,
                e.model / e.nothing_moves.max(f64::MIN_POSITIVE)
            );
        }
    })
}

/// Options every training command takes.
#[derive(Args)]
pub struct Run {
    /// Output directory (created if missing).
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
    /// Rayon threads (default: all cores). Results do not depend on it.
    #[arg(long)]
    threads: Option<usize>,
    /// Print one JSON object with the results on stdout (and no progress bar).
    #[arg(long)]
    json: bool,
    #[command(flatten)]
    source: ConfigArgs,
}

/// Options of the commands that train V, M or C: [`Run`]'s, a checkpoint to resume and a
/// device.
#[derive(Args)]
pub struct Common {
    #[command(flatten)]
    run: Run,
    /// Continue the run in --out from its last checkpoint.
    #[arg(long)]
    resume: bool,
    /// Compute device: cpu, wgpu[:N] (`--features wgpu`) or cuda:N (`--features cuda`);
    /// default: the config's study.device.
    #[arg(long)]
    device: Option<String>,
}

impl std::ops::Deref for Common {
    type Target = Run;
    fn deref(&self) -> &Run {
        &self.run
    }
}

impl Common {
    /// The device to train on: `--device`, else the config's `study.device`.
    fn device(&self, config: &study::Config) -> Result<train::Device> {
        Ok(train::parse_device(
            self.device.as_deref().unwrap_or(&config.study.device),
        )?)
    }
}

/// Arguments of `clothwm train vae`.
#[derive(Args)]
pub struct VaeArgs {
    /// Dataset directory (rollout_*.npz with 64×64 RGB observations).
    #[arg(long, value_name = "DIR")]
    data: PathBuf,
    /// Maximum epochs (default: the config's vae.max_epochs); early stopping may end sooner.
    #[arg(long)]
    epochs: Option<usize>,
    #[command(flatten)]
    common: Common,
}

/// Arguments of `clothwm train mdrnn`.
#[derive(Args)]
pub struct MdrnnArgs {
    /// Dataset directory (rollout_*.npz).
    #[arg(long, value_name = "DIR")]
    data: PathBuf,
    /// The state M models: vae:DIR (latents of the VAE trained into DIR) or keypoints.
    #[arg(long, value_name = "vae:DIR|keypoints")]
    state: StateSource,
    /// Maximum epochs (default: the config's mdrnn.max_epochs).
    #[arg(long)]
    epochs: Option<usize>,
    #[command(flatten)]
    common: Common,
}

/// Arguments of `clothwm train controller`.
#[derive(Args)]
pub struct ControllerArgs {
    /// The state z: vae:DIR, keypoints (standardised; see --data) or pixels (CNN controller).
    #[arg(long, value_name = "vae:DIR|keypoints|pixels")]
    state: StateSource,
    /// The memory h: mdrnn:DIR (trained by `train mdrnn`), untrained (random MDN-RNN) or none.
    #[arg(long, value_name = "mdrnn:DIR|untrained|none", default_value = "none")]
    memory: MemorySource,
    /// Dataset to fit the keypoint standardizer on, for --state keypoints; with --memory
    /// mdrnn:DIR the MDN-RNN's own standardizer (DIR/standardizer.json) is used instead.
    #[arg(long, value_name = "DIR")]
    data: Option<PathBuf>,
    /// Generations to run (in total, when resuming); the config's `study.max_env_steps`,
    /// if set, ends the search once that many real env steps are spent.
    #[arg(long, default_value_t = 20)]
    generations: usize,
    /// Candidates per generation (default: the config's cmaes.popsize, else CMA-ES's
    /// 4 + 3 ln(parameters)).
    #[arg(long)]
    popsize: Option<usize>,
    /// Rollouts per candidate (default: the config's study.rollouts_per_candidate).
    #[arg(long)]
    rollouts_per_candidate: Option<usize>,
    /// Seed of the search: initial parameters, CMA-ES and evaluation episodes.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    #[command(flatten)]
    common: Common,
}

/// A progress bar over `total` units (`epoch`, `generation`) of `what`; hidden with `--json`.
fn progress_bar(total: usize, what: &str, unit: &str, json: bool) -> ProgressBar {
    let bar = crate::progress_bar(
        total as u64,
        &format!("{{spinner}} {what} [{{bar:30}}] {unit} {{pos}}/{{len}}  {{msg}}  ETA {{eta}}"),
    );
    if json {
        bar.set_draw_target(ProgressDrawTarget::hidden());
    }
    bar.enable_steady_tick(std::time::Duration::from_millis(200));
    bar
}

fn on_epoch(bar: &ProgressBar) -> impl FnMut(&EpochProgress) + '_ {
    move |p| {
        bar.set_length(p.max_epochs as u64);
        bar.set_position(p.epoch as u64);
        bar.set_message(format!(
            "train {:.4}  test {:.4}  lr {:.1e}",
            p.train_loss, p.test_loss, p.learning_rate
        ));
    }
}

/// Trains V or M with a progress bar over its epochs and prints its summary (`text`):
/// `epochs`, when given, replaces the config's maximum, the setting `max_epochs` picks.
fn train_net<S: serde::Serialize + Send>(
    c: &Common,
    epochs: Option<usize>,
    max_epochs: fn(&mut study::Config) -> &mut usize,
    what: &str,
    train: impl FnOnce(
        &study::Config,
        &train::Device,
        &mut dyn FnMut(&EpochProgress),
    ) -> train::Result<S>
    + Send,
    text: impl FnOnce(&S) -> String,
) -> Result<()> {
    let mut config = c.source.load()?;
    if let Some(e) = epochs {
        *max_epochs(&mut config) = e;
    }
    let device = c.device(&config)?;
    let bar = progress_bar(*max_epochs(&mut config), what, "epoch", c.json);
    let s = with_threads(c.threads, || train(&config, &device, &mut on_epoch(&bar)))??;
    bar.finish_and_clear();
    print_result(c.json, &s, |s| println!("{}", text(s)))
}

/// Runs `clothwm train ...`.
pub fn run(cmd: TrainCommand) -> Result<()> {
    match cmd {
        TrainCommand::Dynamics(a) => train_dynamics(&a)?,
        TrainCommand::Vae(a) => {
            let c = &a.common;
            train_net(
                c,
                a.epochs,
                |config| &mut config.vae.max_epochs,
                "training V",
                |config, device, progress| {
                    train::train_vae(config, &a.data, &c.out, c.resume, device, progress)
                },
                |s| {
                    format!(
                        "V: {} epochs, train loss {:.2}, test loss {:.2}, {:.0} images/s ({} train / {} held-out images); {} and {} in {:.1} s",
                        s.epochs,
                        s.train_loss,
                        s.test_loss,
                        s.images_per_s,
                        s.train_images,
                        s.test_images,
                        s.checkpoint.display(),
                        s.reconstructions.display(),
                        s.wall_s
                    )
                },
            )?;
        }
        TrainCommand::Mdrnn(a) => {
            let c = &a.common;
            train_net(
                c,
                a.epochs,
                |config| &mut config.mdrnn.max_epochs,
                "training M",
                |config, device, progress| {
                    train::train_mdrnn(
                        config, &a.data, &a.state, &c.out, c.resume, device, progress,
                    )
                },
                |s| {
                    format!(
                    "M: {} epochs on {}-dim states, NLL train {:.4}, test {:.4} (next = this baseline {:.4}), mean squared error {:.4} (baseline {:.4}), {:.1} sequences/s; {} in {:.1} s",
                    s.epochs,
                    s.state_dim,
                    s.train_nll,
                    s.test_nll,
                    s.baseline_nll,
                    s.test_mean_sq_error,
                    s.baseline_sq_error,
                    s.sequences_per_s,
                    s.checkpoint.display(),
                    s.wall_s
                ) + &s
                    .open_loop
                    .iter()
                    .map(|e| {
                        format!(
                            "\n  open loop, {:>2} steps ahead: mean squared error {:.4} (nothing moves: {:.4}), reward error {:.4} ({} windows)",
                            e.k, e.mse, e.copy_mse, e.reward_mae, e.windows
                        )
                    })
                    .collect::<String>()
                },
            )?;
        }
        TrainCommand::Controller(a) => {
            let c = &a.common;
            let config = c.source.load()?;
            let device = c.device(&config)?;
            let options = ControllerOptions {
                state: a.state.clone(),
                memory: a.memory.clone(),
                data: a.data.clone(),
                generations: a.generations,
                popsize: a.popsize,
                rollouts_per_candidate: a
                    .rollouts_per_candidate
                    .unwrap_or(config.study.rollouts_per_candidate),
                seed: a.seed,
            };
            let bar = progress_bar(a.generations, "CMA-ES", "generation", c.json);
            let s = with_threads(c.threads, || {
                train::train_controller(&config, &options, &c.out, c.resume, &device, &mut |g| {
                    bar.set_position(g.generation as u64 + 1);
                    bar.set_message(format!(
                        "mean {:.3}  best {:.3}  best so far {:.3}",
                        g.mean_return, g.best_return, g.best_so_far_return
                    ));
                })
            })??;
            bar.finish_and_clear();
            print_result(c.json, &s, |s| {
                println!(
                    "C: {} generations ({} this call), {} parameters, best mean return {:.4} (normalized performance {:.3}), last generation's mean {:.4}, {} env steps; {} in {:.1} s",
                    s.generations,
                    s.generations_run,
                    s.param_count,
                    s.best_return,
                    s.best_normalized_performance,
                    s.last_mean_return,
                    s.env_steps,
                    s.best_params.display(),
                    s.wall_s
                )
            })?;
        }
    }
    Ok(())
}
