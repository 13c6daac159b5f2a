//! The study: random data, then for each variant and seed the iterative procedure
//! (variants 1–4) or the one-shot loops (variants 5–7, see `procedure.rs`), metrics after
//! every generation and pictures of the best controllers, all in a run directory
//! ([`crate::rundir`]).

pub mod agent;
pub mod dream;
mod heldout;
pub mod models;
pub mod pictures;
pub mod planner;
pub mod pool;
mod procedure;
pub mod rollouts;

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::{Mutex, PoisonError};
use std::time::Instant;

use dataset::{DatasetWriter, WriteMode};
use foldenv::config::ObservationMode;
use foldenv::{ClothFoldEnv, EnvConfig};
use serde::Serialize;
use worldmodel::{Device, Standardizer};

use crate::assemble::{Models, mdrnn_config_for};
use crate::config::Config;
use crate::rundir::{self, GenerationRecord, RunDirError, RunMeta, SeedState};
use crate::seeds;
use crate::stats::mean_ci95;
use crate::variants::{Procedure, StateKind, Variant};
pub use rollouts::{Local, RolloutRunner};

/// Errors of a study run. Each names what failed and, where it helps, the file.
#[derive(Debug, thiserror::Error)]
pub enum ExperimentError {
    /// A file or directory could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The path.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// A file of a run is unreadable.
    #[error("{0}: {1}; delete it (or the run directory) to start afresh")]
    Corrupt(PathBuf, String),
    /// A file of the run directory could not be read or written.
    #[error(transparent)]
    Run(#[from] RunDirError),
    /// The run directory holds a run; `--resume` continues it.
    #[error("{0} already holds a run; pass --resume to continue it, or choose another --out")]
    RunExists(PathBuf),
    /// The configuration cannot be run.
    #[error("invalid study config: {0}")]
    Config(String),
    /// The run stopped early on request (`stop_after_generations`).
    #[error("stopped early as asked; continue with --resume --out {0}")]
    Interrupted(PathBuf),
    /// An RGB variant ran on observations without images.
    #[error("an RGB variant needs image observations, and one had none")]
    MissingImage,
    /// The environment failed.
    #[error(transparent)]
    Env(#[from] foldenv::EnvError),
    /// Collecting the random data failed.
    #[error(transparent)]
    Collect(#[from] foldenv::collect::CollectError),
    /// A dataset could not be read or written.
    #[error(transparent)]
    Dataset(#[from] dataset::DatasetError),
    /// A world-model part failed.
    #[error(transparent)]
    Model(#[from] worldmodel::WmError),
    /// The evolution strategy failed.
    #[error(transparent)]
    Cmaes(#[from] cmaes::CmaesError),
    /// Rendering or writing a picture failed.
    #[error(transparent)]
    Render(#[from] render::RenderError),
    /// The MPI ranks that run the rollouts failed.
    #[error(transparent)]
    Pool(#[from] pool::PoolError),
}

impl ExperimentError {
    fn io(path: &Path, source: std::io::Error) -> Self {
        Self::Io {
            path: path.to_path_buf(),
            source,
        }
    }
}

impl From<std::io::Error> for ExperimentError {
    fn from(source: std::io::Error) -> Self {
        Self::Io {
            path: PathBuf::new(),
            source,
        }
    }
}

/// What to run.
#[derive(Clone, Debug)]
pub struct ExperimentOptions {
    /// Name of the preset the config came from (for run.json).
    pub preset: String,
    /// Variants to train, in the study's order.
    pub variants: Vec<Variant>,
    /// Number of seeds.
    pub seeds: usize,
    /// Run directory.
    pub out: PathBuf,
    /// Continue a run in `out`.
    pub resume: bool,
    /// Stop (as if interrupted) once this many generations have run in this call; for
    /// testing `resume`. `None` runs to the end.
    pub stop_after_generations: Option<u64>,
    /// (variant, seed) runs trained at once (1: one after the other). With rollouts spread
    /// over MPI ranks, several runs keep more ranks busy than one generation can; the
    /// results do not depend on it.
    pub parallel_runs: usize,
}

/// Receives progress: one line per generation, and ticks of the whole run.
pub trait Progress: Sync {
    /// Total units of work (generations) of the run.
    fn set_total(&self, total: u64);
    /// `n` units of work done.
    fn advance(&self, n: u64);
    /// A line worth printing (a generation's summary, a training stage).
    fn line(&self, text: &str);
    /// What is being done right now.
    fn status(&self, text: &str);
}

/// What a finished run produced.
#[derive(Clone, Debug, Serialize)]
pub struct RunSummary {
    /// The run directory.
    pub dir: PathBuf,
    /// Generations run by this call (fewer after a resume).
    pub generations_run: u64,
    /// Wall time of this call, seconds.
    pub wall_s: f64,
}

/// Runs the study into its run directory (the report is written from it afterwards), every
/// rollout in this process.
pub fn run_experiment(
    config: &Config,
    opts: &ExperimentOptions,
    progress: &dyn Progress,
) -> Result<RunSummary, ExperimentError> {
    run_experiment_with(config, opts, progress, &Local)
}

/// [`run_experiment`] with the random data, the generations' rollouts and the held-out
/// evaluations run by `runner` (the other MPI ranks, say).
pub fn run_experiment_with(
    config: &Config,
    opts: &ExperimentOptions,
    progress: &dyn Progress,
    runner: &dyn RolloutRunner,
) -> Result<RunSummary, ExperimentError> {
    validate(config, opts)?;
    let start = Instant::now();
    let out = &opts.out;
    let meta_path = out.join(rundir::RUN_JSON);
    if meta_path.exists() && !opts.resume {
        return Err(ExperimentError::RunExists(out.clone()));
    }
    let device = worldmodel::parse_device(&config.study.device)?;
    std::fs::create_dir_all(out).map_err(|e| ExperimentError::io(out, e))?;
    let seeds: Vec<u64> = (0..opts.seeds as u64)
        .map(|k| config.study.base_seed + k)
        .collect();
    let mut meta = RunMeta {
        clothwm_version: env!("CARGO_PKG_VERSION").to_string(),
        preset: opts.preset.clone(),
        variants: opts.variants.iter().map(|v| v.id.to_string()).collect(),
        seeds: seeds.clone(),
        config_toml: config.to_toml(),
        started_unix_s: unix_now(),
        finished_unix_s: None,
    };
    if opts.resume
        && let Some(old) = RunMeta::load(out)?
    {
        if old.config_toml != meta.config_toml {
            return Err(ExperimentError::Config(format!(
                "{} was started with a different configuration; resume it with the same preset/config, or choose another --out",
                out.display()
            )));
        }
        meta.started_unix_s = old.started_unix_s;
    }
    meta.save(out)?;

    let per_seed: u64 = opts
        .variants
        .iter()
        .map(|v| total_generations(config, v) as u64)
        .sum();
    progress.set_total(per_seed * seeds.len() as u64);

    pictures::oracle(config, out, progress)?;
    if opts
        .variants
        .iter()
        .any(|v| matches!(v.procedure, Procedure::Dream | Procedure::Plan))
    {
        pictures::cem_oracle(config, out, progress)?;
    }
    let budget = Budget::new(opts.stop_after_generations);
    let shared: Vec<Shared> = seeds
        .iter()
        .map(|&seed| Shared::prepare(config, opts, out, seed, &device, progress, runner))
        .collect::<Result<_, _>>()?;
    // Every (seed, variant) run, in the study's order; `parallel_runs` threads take them in
    // turn.
    let runs: Vec<(usize, &Variant)> = (0..seeds.len())
        .flat_map(|s| opts.variants.iter().map(move |v| (s, v)))
        .collect();
    let next = AtomicUsize::new(0);
    let generations_run = AtomicU64::new(0);
    let first_error: Mutex<Option<ExperimentError>> = Mutex::new(None);
    let work = || {
        while let Some(&(s, variant)) = runs.get(next.fetch_add(1, Ordering::SeqCst)) {
            if budget.exhausted() {
                return;
            }
            let done = procedure::run_variant(
                config, variant, seeds[s], &shared[s], out, &device, progress, runner, &budget,
            );
            match done {
                Ok(n) => {
                    generations_run.fetch_add(n, Ordering::SeqCst);
                }
                Err(e) => {
                    // The other runs stop after their current generation.
                    budget.stop();
                    first_error
                        .lock()
                        .unwrap_or_else(PoisonError::into_inner)
                        .get_or_insert(e);
                    return;
                }
            }
        }
    };
    std::thread::scope(|scope| {
        for _ in 1..opts.parallel_runs.clamp(1, runs.len()) {
            scope.spawn(work);
        }
        work();
    });
    if let Some(e) = first_error
        .into_inner()
        .unwrap_or_else(PoisonError::into_inner)
    {
        return Err(e);
    }
    if budget.exhausted() {
        return Err(ExperimentError::Interrupted(out.clone()));
    }
    let generations_run = generations_run.into_inner();
    meta.finished_unix_s = Some(unix_now());
    meta.save(out)?;
    Ok(RunSummary {
        dir: out.clone(),
        generations_run,
        wall_s: start.elapsed().as_secs_f64(),
    })
}

fn validate(config: &Config, opts: &ExperimentOptions) -> Result<(), ExperimentError> {
    if opts.variants.is_empty() {
        return Err(ExperimentError::Config("no variants to run".into()));
    }
    // A config built in code has not been through the loader's checks.
    config
        .validate()
        .and_then(|()| config.validate_experiment(opts.seeds))
        .map_err(ExperimentError::Config)?;
    ClothFoldEnv::new(config.env.clone())?;
    Ok(())
}

/// A variant's schedule: its iterations (or loops) and the generations of each (a
/// planning variant's generation is one real episode).
pub fn schedule(config: &Config, variant: &Variant) -> (usize, usize) {
    let s = &config.study;
    match variant.procedure {
        Procedure::Iterative => (s.iterations, s.generations_per_iteration),
        Procedure::OneShot => (s.loops, s.generations_per_iteration),
        Procedure::Dream => (
            config.dream.iterations,
            config.dream.generations_per_iteration,
        ),
        Procedure::Plan => (config.plan.iterations, config.plan.episodes_per_iteration),
    }
}

/// Generations a variant runs in total.
pub fn total_generations(config: &Config, variant: &Variant) -> usize {
    let (outer, per) = schedule(config, variant);
    outer * per
}

/// What the variants of one seed share: the random data, its keypoint statistics, and V
/// trained on it.
struct Shared {
    random: Vec<PathBuf>,
    random_steps: u64,
    standardizer: Standardizer,
    vae0_dir: PathBuf,
}

impl Shared {
    fn prepare(
        config: &Config,
        opts: &ExperimentOptions,
        out: &Path,
        seed: u64,
        device: &Device,
        progress: &dyn Progress,
        runner: &dyn RolloutRunner,
    ) -> Result<Self, ExperimentError> {
        let random_dir = rundir::random_dir(out, seed);
        let n = config.study.random_rollouts;
        let complete = dataset::Dataset::open(&random_dir)
            .ok()
            .filter(|d| d.manifest().is_some() && d.len() == n);
        if complete.is_none() {
            progress.status(&format!("seed {seed}: collecting {n} random rollouts"));
            std::fs::create_dir_all(&random_dir)
                .map_err(|e| ExperimentError::io(&random_dir, e))?;
            let writer = DatasetWriter::create(&random_dir, WriteMode::Overwrite)?;
            let mut env = config.env.clone();
            env.observation.mode = ObservationMode::Both;
            runner.collect_random(&env, &config.policy, n, seed, writer, &|| {})?;
        }
        let data = dataset::Dataset::open(&random_dir)?;
        let random: Vec<PathBuf> = data.paths().to_vec();
        // V reads the images from the files; the rest needs only keypoints and lengths.
        let rollouts = models::load_rollouts_without_images(&random)?;
        let standardizer = Standardizer::fit_rollouts(&rollouts)?;
        let random_steps = rollouts.iter().map(|r| r.len() as u64).sum();
        let vae0_dir = rundir::shared_vae_dir(out, seed);
        if opts.variants.iter().any(|v| v.state == StateKind::Vae) {
            progress.status(&format!("seed {seed}: training V on the random rollouts"));
            let cfg = vae_config(config, seed, 0);
            models::train_or_load_vae_from_files(
                &cfg,
                &random,
                config.study.holdout_fraction,
                device,
                &vae0_dir,
                (progress, &format!("seed {seed}")),
            )?;
        }
        Ok(Self {
            random,
            random_steps,
            standardizer,
            vae0_dir,
        })
    }
}

fn vae_config(config: &Config, seed: u64, iteration: usize) -> worldmodel::VaeConfig {
    let mut c = config.vae.clone();
    c.seed = seeds::vae(seed, iteration);
    c.resume = false;
    c
}

/// M's configuration for a variant trained by `procedure` (with its `[dream.mdrnn]` or
/// `[plan.mdrnn]` overrides), seeded for `iteration`.
fn mdrnn_config(
    config: &Config,
    procedure: Procedure,
    seed: u64,
    iteration: usize,
    latent_dim: usize,
) -> worldmodel::MdrnnConfig {
    let mut c = mdrnn_config_for(&config.mdrnn_for(procedure), latent_dim);
    c.seed = seeds::mdrnn(seed, iteration);
    c.resume = false;
    c
}

/// How many more generations may run before the run stops as if interrupted, shared by
/// the runs trained at once.
struct Budget {
    /// Generations left; `u64::MAX` for no limit.
    left: AtomicU64,
}

impl Budget {
    fn new(limit: Option<u64>) -> Self {
        Self {
            left: AtomicU64::new(limit.unwrap_or(u64::MAX)),
        }
    }
    fn exhausted(&self) -> bool {
        self.left.load(Ordering::SeqCst) == 0
    }
    /// Takes one generation from the budget; `false` if none is left.
    fn spend(&self) -> bool {
        self.left
            .fetch_update(Ordering::SeqCst, Ordering::SeqCst, |n| match n {
                0 => None,
                u64::MAX => Some(u64::MAX),
                n => Some(n - 1),
            })
            .is_ok()
    }
    /// Lets no more generations start.
    fn stop(&self) {
        self.left.store(0, Ordering::SeqCst);
    }
}

/// How C's search samples candidates and restarts: the part of `study` a generation needs.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Search {
    /// Rollouts per candidate (`study.rollouts_per_candidate`).
    pub rollouts_per_candidate: usize,
    /// Restarts allowed (`study.max_restarts`).
    pub max_restarts: usize,
    /// λ growth per restart (`study.restart_popsize_factor`).
    pub restart_popsize_factor: f64,
    /// σ0's scale for C's weights on h (`study.memory_sigma_scale`).
    pub memory_sigma_scale: f64,
    /// The first run's step size (`cmaes.sigma0`), which every restart starts from.
    pub sigma0: f64,
    /// σ0's factor of a local restart, if restarts may be local
    /// (`study.local_restart_sigma_factor`).
    pub local_restart_sigma_factor: Option<f64>,
    /// The best normalised performance from which a restart is local
    /// (`study.local_restart_above`).
    pub local_restart_above: f64,
}

impl Search {
    /// The config's search settings; an error if one is out of range.
    pub fn of(config: &Config) -> Result<Self, ExperimentError> {
        let study = &config.study;
        study.validate_search().map_err(ExperimentError::Config)?;
        Ok(Self {
            rollouts_per_candidate: study.rollouts_per_candidate,
            max_restarts: study.max_restarts,
            restart_popsize_factor: study.restart_popsize_factor,
            memory_sigma_scale: study.memory_sigma_scale,
            sigma0: config.cmaes.sigma0,
            local_restart_sigma_factor: study.local_restart_sigma_factor,
            local_restart_above: study.local_restart_above,
        })
    }
}

/// Runs one CMA-ES generation in the real env and folds it into `state`: asks for
/// candidates, runs `search.rollouts_per_candidate` rollouts of each (seeded from
/// (generation, candidate, rollout)) on `runner`, tells the returns, updates the bests,
/// step and time counters and returns the generation's record, with the rollouts if
/// `record`. A search that has stopped is first restarted if restarts are left
/// ([`restart_if_stopped`]). `tag` is the (variant id, iteration) the record carries.
#[allow(clippy::too_many_arguments)]
pub fn run_generation(
    env_config: &EnvConfig,
    models: &Models,
    state: &mut SeedState,
    seed: u64,
    search: &Search,
    tag: (&str, usize),
    runner: &dyn RolloutRunner,
    record: bool,
) -> Result<(GenerationRecord, Vec<dataset::Rollout>), ExperimentError> {
    let t0 = Instant::now();
    let g = state.generations;
    let k = search.rollouts_per_candidate;
    let (restarts, candidates, params) = ask(state, models, seed, search)?;
    let seeds_g: Vec<u64> = (0..params.len() * k)
        .map(|i| seeds::evaluation(seed, g, i / k, i % k))
        .collect();
    let episodes = runner.evaluate(env_config, models, &params, k, &seeds_g, record)?;
    let (outcomes, rollouts): (Vec<agent::EpisodeOutcome>, Vec<Option<dataset::Rollout>>) =
        episodes.into_iter().map(|e| (e.outcome, e.rollout)).unzip();
    let rollouts: Vec<dataset::Rollout> = rollouts.into_iter().flatten().collect();
    let mean_of = |f: &dyn Fn(&agent::EpisodeOutcome) -> f64| -> Vec<f64> {
        outcomes
            .chunks(k)
            .map(|c| c.iter().map(f).sum::<f64>() / k as f64)
            .collect()
    };
    let returns = mean_of(&|o| o.episode_return);
    let norms = mean_of(&|o| f64::from(o.final_normalized_performance));
    state.es.tell(&candidates, &returns)?;
    let best = best_index(&returns)?;
    if returns[best] > state.best_return {
        state.best_return = returns[best];
        state.best_params = params[best].clone();
    }
    state.best_normalized_performance = norms
        .iter()
        .copied()
        .fold(state.best_normalized_performance, f64::max);
    state.env_steps += outcomes.iter().map(|o| o.steps as u64).sum::<u64>();
    state.wall_s += t0.elapsed().as_secs_f64();
    let record = GenerationResult {
        best_return: returns[best],
        best_normalized_performance: norms[best],
        returns,
        non_finite_positions: outcomes.iter().map(|o| o.non_finite_positions).sum(),
        restarts,
        param_count: state.es.dim() as u64,
        dream_return: None,
    }
    .record(state, seed, tag, g);
    Ok((record, rollouts))
}

/// The candidates of the next generation, after restarting the search if it has stopped
/// ([`restart_if_stopped`]; restarting here rather than after the last generation's tell
/// leaves a finished search's state, and its held-out evaluation of the mean, with the run
/// that stopped): the restarts so far, CMA-ES's candidates and C's parameters of each.
#[allow(clippy::type_complexity)]
pub(crate) fn ask(
    state: &mut SeedState,
    models: &Models,
    seed: u64,
    search: &Search,
) -> Result<(u64, Vec<Vec<f64>>, Vec<Vec<f32>>), ExperimentError> {
    restart_if_stopped(state, models, seed, search)?;
    let candidates = state.es.ask();
    let params = candidates
        .iter()
        .map(|c| c.iter().map(|&v| v as f32).collect())
        .collect();
    Ok((state.restarts as u64, candidates, params))
}

/// The candidate with the best return.
pub(crate) fn best_index(returns: &[f64]) -> Result<usize, ExperimentError> {
    (0..returns.len())
        .max_by(|&a, &b| returns[a].total_cmp(&returns[b]))
        .ok_or_else(|| ExperimentError::Config("CMA-ES proposed no candidates".into()))
}

/// What a generation found, before it becomes its [`GenerationRecord`]: the fields that
/// differ between the procedures.
pub(crate) struct GenerationResult {
    /// The candidates' returns, as told to CMA-ES (a dream generation's are dream returns;
    /// a planned episode is a single candidate).
    pub returns: Vec<f64>,
    /// The generation's best return (a dream generation's: its real rollout's, or the best
    /// so far without one).
    pub best_return: f64,
    /// Its normalised performance.
    pub best_normalized_performance: f64,
    /// Non-finite positions of the generation's real rollouts.
    pub non_finite_positions: u64,
    /// Restarts of the search before the generation.
    pub restarts: u64,
    /// C's parameter count (0 for a planner).
    pub param_count: u64,
    /// The dream return of the candidate run in the real env, if any.
    pub dream_return: Option<f64>,
}

impl GenerationResult {
    /// The record of generation `generation`, with `state`'s bests, counters and time after
    /// it; `tag` is the (variant id, iteration) it carries.
    pub(crate) fn record(
        self,
        state: &SeedState,
        seed: u64,
        tag: (&str, usize),
        generation: usize,
    ) -> GenerationRecord {
        let ci = mean_ci95(&self.returns);
        GenerationRecord {
            variant: tag.0.to_string(),
            seed,
            iteration: tag.1 as u64,
            generation: generation as u64,
            mean_return: ci.as_ref().map_or(f64::NAN, |c| c.mean),
            ci95_low: ci.as_ref().map_or(f64::NAN, |c| c.low),
            ci95_high: ci.as_ref().map_or(f64::NAN, |c| c.high),
            candidate_returns: self.returns,
            best_return: self.best_return,
            best_so_far_return: state.best_return,
            best_normalized_performance: self.best_normalized_performance,
            best_so_far_normalized_performance: state.best_normalized_performance,
            env_steps: state.env_steps,
            wall_s: state.wall_s,
            param_count: self.param_count,
            non_finite_positions: self.non_finite_positions,
            restarts: self.restarts,
            model_steps: state.model_steps,
            dream_return: self.dream_return,
        }
    }
}

/// IPOP-CMA-ES's restart: when the search has met one of its local stopping criteria
/// (`cmaes.stop`) and fewer than `search.max_restarts` restarts were made, replaces it with
/// a new run from a freshly drawn controller (the k-th restart's own seeds), λ multiplied by
/// `search.restart_popsize_factor`, the rest of the configuration unchanged. With
/// `search.local_restart_sigma_factor` set and a best normalised performance so far of at
/// least `search.local_restart_above`, the restart is local instead: from the best
/// controller so far, σ0 times that factor, λ unchanged. The best controller so far stays
/// in `state`. Returns why the old run stopped, if it was replaced.
pub fn restart_if_stopped(
    state: &mut SeedState,
    models: &Models,
    seed: u64,
    search: &Search,
) -> Result<Option<cmaes::StopReason>, ExperimentError> {
    if state.restarts >= search.max_restarts {
        return Ok(None);
    }
    let Some(reason) = state.es.should_stop().filter(|r| r.is_local()) else {
        return Ok(None);
    };
    let k = state.restarts + 1;
    let (init_seed, cmaes_seed) = seeds::restart(seed, k);
    let mut config = state.es.config().clone();
    config.seed = cmaes_seed;
    config.sigma0 = search.sigma0;
    let local = search
        .local_restart_sigma_factor
        .filter(|_| state.best_normalized_performance >= search.local_restart_above);
    let x0: Vec<f64> = match local {
        Some(factor) => {
            config.sigma0 *= factor;
            config.popsize = Some(state.es.popsize());
            state.best_params.iter().map(|&v| f64::from(v)).collect()
        }
        None => {
            config.popsize =
                Some((state.es.popsize() as f64 * search.restart_popsize_factor).round() as usize);
            models
                .brain
                .initial_params(init_seed)?
                .into_iter()
                .map(f64::from)
                .collect()
        }
    };
    let stds = models.initial_stds(search.memory_sigma_scale);
    state.es = cmaes::Cmaes::with_stds(&x0, &stds, config)?;
    state.restarts = k;
    Ok(Some(reason))
}

fn unix_now() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}
