//! The study: random data, then for each variant and seed the iterative procedure
//! (variants 1–4) or the one-shot loops (variants 5–7, see `procedure.rs`), metrics after
//! every generation and pictures of the best controllers, all in a run directory
//! ([`crate::rundir`]).

pub mod agent;
pub mod dream;
pub mod engine;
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
use foldenv::ClothFoldEnv;
use foldenv::config::ObservationMode;
use serde::Serialize;
use worldmodel::{Device, Standardizer};

use crate::assemble::{Models, mdrnn_config_for};
use crate::config::Config;
use crate::rundir::{self, RunDirError, RunMeta, SeedState};
use crate::seeds;
use crate::variants::{Procedure, StateKind, Variant};
pub use engine::{Engine, GenerationKind};
pub(crate) use procedure::carried_over;
pub use rollouts::{Evaluation, Local, RandomCollection, RolloutRunner};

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
    /// Total units of work of the run: the real env steps its plan counts (random data and
    /// every variant's search, all seeds; [`crate::plan::Plan::seed_env_steps`]).
    fn set_total(&self, total: u64);
    /// `n` units of work (real env steps) done.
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
        if !same_results_config(&old.config_toml, config) {
            return Err(ExperimentError::Config(format!(
                "{} was started with a different configuration; resume it with the same preset/config, or choose another --out",
                out.display()
            )));
        }
        meta.started_unix_s = old.started_unix_s;
        // A resume may run more seeds, or only some variants (`--until-decided`): the run
        // holds what either call ran.
        let mut variants = old.variants.clone();
        variants.extend(
            meta.variants
                .iter()
                .filter(|v| !old.variants.contains(v))
                .cloned(),
        );
        variants.sort_by_key(|id| runformat::variants::order(id));
        meta.variants = variants;
        meta.seeds
            .extend(old.seeds.iter().filter(|s| !seeds.contains(s)));
        meta.seeds.sort_unstable();
    }
    meta.save(out)?;

    // The bar counts real env steps, stage by stage as the plan lists them.
    let plan = crate::plan::Plan::new(config, &opts.preset, &opts.variants, seeds.len())?;
    progress.set_total(plan.seed_env_steps() * seeds.len() as u64);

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

/// Whether a run started with the config in `old_toml` may be resumed with `config`: the
/// same in everything but what only chooses which runs to do (`study.variants`,
/// `[study.until_decided]`), so that a resume may run more variants or decide more
/// findings.
fn same_results_config(old_toml: &str, config: &Config) -> bool {
    let settings = |c: &Config| {
        let mut c = c.clone();
        c.study.variants = crate::config::StudyConfig::default().variants;
        c.study.until_decided = Default::default();
        c.to_toml()
    };
    Config::from_toml(old_toml, "the run's config")
        .is_ok_and(|old| settings(&old) == settings(config))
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

/// A variant's schedule: its iterations (or loops), the generations of each (a planning
/// variant's generation is one real episode), and the real env steps after which its
/// search ends (`study.max_env_steps`). The procedure walks it; the plan walks it too, so
/// the two cannot disagree.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Schedule {
    /// Iterations (variants 1–4 and those beyond the study) or loops (5–7).
    pub iterations: usize,
    /// Generations per iteration.
    pub generations_per_iteration: usize,
    /// Real env steps, random data included, after which no generation starts.
    pub max_env_steps: Option<u64>,
}

/// Where a run stands in its [`Schedule`].
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Position {
    /// The iteration in progress.
    pub iteration: usize,
    /// Generations finished within it.
    pub generation_in_iteration: usize,
    /// Real env steps so far, random data included.
    pub env_steps: u64,
}

impl Position {
    /// Where `state` stands.
    pub fn of(state: &SeedState) -> Self {
        Self {
            iteration: state.iteration,
            generation_in_iteration: state.generation_in_iteration,
            env_steps: state.env_steps,
        }
    }
}

impl Schedule {
    /// The schedule of `variant` under `config`.
    pub fn of(config: &Config, variant: &Variant) -> Self {
        let s = &config.study;
        let (iterations, generations_per_iteration) = match variant.procedure {
            Procedure::Iterative => (s.iterations, s.generations_per_iteration),
            Procedure::OneShot => (s.loops, s.generations_per_iteration),
            Procedure::Dream => (
                config.dream.iterations,
                config.dream.generations_per_iteration,
            ),
            Procedure::Plan => (config.plan.iterations, config.plan.episodes_per_iteration),
        };
        Self {
            iterations,
            generations_per_iteration,
            max_env_steps: s.max_env_steps,
        }
    }

    /// Generations the schedule runs when no budget ends it early.
    pub fn total_generations(&self) -> usize {
        self.iterations * self.generations_per_iteration
    }

    /// Whether `env_steps` have used the budget.
    pub fn budget_spent(&self, env_steps: u64) -> bool {
        self.max_env_steps.is_some_and(|max| env_steps >= max)
    }

    /// Whether the iteration at `at` runs: one is left, and it has begun or the budget is
    /// not spent (an iteration ends early once the budget is spent; one not begun is not
    /// started).
    pub fn runs_iteration(&self, at: Position) -> bool {
        at.iteration < self.iterations
            && !(self.budget_spent(at.env_steps) && at.generation_in_iteration == 0)
    }

    /// Whether another generation of the iteration at `at` runs: one is left in it and the
    /// budget is not spent (the search ends after the generation that reaches it).
    pub fn runs_generation(&self, at: Position) -> bool {
        at.generation_in_iteration < self.generations_per_iteration
            && !self.budget_spent(at.env_steps)
    }

    /// The generations each iteration runs, from `start_env_steps` real env steps, when
    /// generation `g` of an iteration takes `steps(g)`: the schedule as the procedure
    /// walks it, one entry per iteration begun.
    pub fn walk(&self, start_env_steps: u64, steps: impl Fn(usize) -> u64) -> Vec<usize> {
        let mut at = Position {
            env_steps: start_env_steps,
            ..Position::default()
        };
        let mut iterations = Vec::new();
        while self.runs_iteration(at) {
            while self.runs_generation(at) {
                at.env_steps += steps(at.generation_in_iteration);
                at.generation_in_iteration += 1;
            }
            iterations.push(at.generation_in_iteration);
            at.iteration += 1;
            at.generation_in_iteration = 0;
        }
        iterations
    }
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
        let kind = config.study.random_policy;
        // Data of another policy (`study.random_policy` changed on resume) is collected anew.
        let complete = dataset::Dataset::open(&random_dir).ok().filter(|d| {
            d.manifest()
                .is_some_and(|m| m.extra["policy"].as_str() == Some(kind.name()))
                && d.len() == n
        });
        if complete.is_none() {
            progress.status(&format!(
                "seed {seed}: collecting {n} rollouts of the {} policy",
                kind.name()
            ));
            std::fs::create_dir_all(&random_dir)
                .map_err(|e| ExperimentError::io(&random_dir, e))?;
            let writer = DatasetWriter::create(&random_dir, WriteMode::Overwrite)?;
            let mut env = config.env.clone();
            env.observation.mode = ObservationMode::Both;
            runner.collect_random(RandomCollection {
                env: &env,
                kind,
                policy: &config.policy,
                rollouts: n,
                seed,
                writer,
                on_done: &|| {},
            })?;
        }
        let data = dataset::Dataset::open(&random_dir)?;
        let random: Vec<PathBuf> = data.paths().to_vec();
        // V reads the images from the files; the rest needs only keypoints and lengths.
        let rollouts = models::load_rollouts_without_images(&random)?;
        let standardizer = Standardizer::fit_rollouts(&rollouts)?;
        let random_steps = rollouts.iter().map(|r| r.len() as u64).sum();
        progress.advance(random_steps);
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
                progress,
                &format!("seed {seed}"),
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
    /// The candidates of a generation share their start states
    /// (`study.common_start_states`).
    pub common_start_states: bool,
    /// IPOP's restarts allowed (`study.max_restarts`) and λ growth per restart
    /// (`study.restart_popsize_factor`).
    pub ipop: cmaes::IpopConfig,
    /// σ0's scale for C's weights on h (`study.memory_sigma_scale`).
    pub memory_sigma_scale: f64,
    /// σ0's scale for C's weights on z (`study.state_sigma_scale`).
    pub state_sigma_scale: f64,
    /// The scale of C's fresh initial parameters (`study.controller_init_scale`).
    pub controller_init_scale: f64,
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
            common_start_states: study.common_start_states,
            ipop: cmaes::IpopConfig {
                max_restarts: study.max_restarts,
                popsize_factor: study.restart_popsize_factor,
            },
            memory_sigma_scale: study.memory_sigma_scale,
            state_sigma_scale: study.state_sigma_scale,
            controller_init_scale: study.controller_init_scale,
            sigma0: config.cmaes.sigma0,
            local_restart_sigma_factor: study.local_restart_sigma_factor,
            local_restart_above: study.local_restart_above,
        })
    }
}

/// IPOP-CMA-ES's restart, by `cmaes`'s rule ([`cmaes::IpopConfig::restart_reason`]): when
/// the search has met one of its local stopping criteria (`cmaes.stop`) and fewer than
/// `search.ipop.max_restarts` restarts were made, replaces it with a new run from a freshly
/// drawn controller (the k-th restart's own seeds), λ multiplied by
/// `search.ipop.popsize_factor`, the rest of the configuration unchanged. With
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
    let Some(reason) = search.ipop.restart_reason(&state.es, state.restarts) else {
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
            config.popsize = Some(search.ipop.next_popsize(state.es.popsize()));
            models.initial_params(init_seed, search.controller_init_scale)?
        }
    };
    let stds = models.initial_stds(search.state_sigma_scale, search.memory_sigma_scale);
    state.es = cmaes::Cmaes::with_stds(&x0, &stds, config)?;
    state.restarts = k;
    Ok(Some(reason))
}

fn unix_now() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_run_resumes_with_other_variants_or_seed_rounds_but_not_other_settings() {
        let started = Config::preset("smoke").unwrap();
        let toml = started.to_toml();
        assert!(same_results_config(&toml, &started));
        let mut more = started.clone();
        more.set("study.variants", "\"kp-only\"").unwrap();
        more.set("study.until_decided.enabled", "true").unwrap();
        more.set("study.until_decided.max_seeds", "20").unwrap();
        assert!(same_results_config(&toml, &more));
        let mut other = started.clone();
        other.set("cmaes.popsize", "5").unwrap();
        assert!(!same_results_config(&toml, &other));
        assert!(!same_results_config("not toml [", &started));
    }
}
