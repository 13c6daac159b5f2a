//! Training V, M and C one at a time, outside the study: what `clothwm train vae|mdrnn|controller`
//! and `clothwm bench models` run. Agents are put together by the study's own builder
//! ([`crate::assemble`]) from the same glue ([`crate::experiment::models`],
//! [`crate::experiment::agent`], [`crate::rundir`]), so a model trained here is the one the
//! study trains with the same config and seed.
//!
//! Output directory layouts:
//! ```text
//! vae:        vae.{safetensors,json} (best), vae_last.* (resume), losses.csv, reconstructions.png, done
//! mdrnn:      mdrnn.{safetensors,json}, mdrnn_last.*, losses.csv, state_source.json, standardizer.json (keypoints), done
//! controller: metrics.{csv,jsonl}, state.json (CMA-ES, resumable), options.json, best.json,
//!             standardizer.json (keypoints)
//! ```

use std::path::{Path, PathBuf};
use std::time::Instant;

use dataset::Dataset;
use foldenv::config::ObservationMode;
use foldenv::{ACTION_DIM, ClothFoldEnv};
use serde::{Deserialize, Serialize};
use worldmodel::checkpoint;
use worldmodel::{IMAGE_LEN, ImageSource, gather_images, holdout_split};
use worldmodel::{MdrnnArch, MdrnnCell, Standardizer, Vae};

use crate::assemble::{MemoryPart, Models, mdrnn_config_for};

pub use worldmodel::dynamics;
pub use worldmodel::{BenchConfig, BenchReport, Device, EpochProgress, parse_device};

use crate::config::Config;
use crate::experiment::ExperimentError;
use crate::experiment::agent::{Actuation, Brain, Memory, Perception, evaluate};
use crate::experiment::{
    Engine, GenerationKind, Local, Position, Schedule, Search, models, pictures,
};
use crate::rundir::{
    self, BEST_JSON, LOSSES_CSV, MDRNN_CHECKPOINT, OPTIONS_JSON, STANDARDIZER_JSON,
    STATE_SOURCE_JSON, SeedState, VAE_CHECKPOINT,
};

/// Errors of the training commands: bad input (named file or directory and what is wrong),
/// or a failure of the study's parts.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    /// The input cannot be used; the message names the file or option.
    #[error("{0}")]
    Input(String),
    /// A part of the study failed.
    #[error(transparent)]
    Study(#[from] ExperimentError),
}

impl From<rundir::RunDirError> for TrainError {
    fn from(e: rundir::RunDirError) -> Self {
        Self::Study(e.into())
    }
}

macro_rules! via_experiment {
    ($($t:ty),*) => {$(
        impl From<$t> for TrainError {
            fn from(e: $t) -> Self {
                Self::Study(e.into())
            }
        }
    )*};
}
via_experiment!(
    worldmodel::WmError,
    dataset::DatasetError,
    cmaes::CmaesError,
    foldenv::EnvError,
    render::RenderError
);

/// Result type of this module.
pub type Result<T> = std::result::Result<T, TrainError>;

/// Where the controller's (or M's) state z comes from, as written on the command line
/// (`vae:DIR`, `keypoints`, `pixels`).
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum StateSource {
    /// V's latent mean, from the VAE checkpoint in the directory.
    Vae(PathBuf),
    /// Standardised keypoints.
    Keypoints,
    /// Raw pixels (controllers only: the CNN controller).
    Pixels,
}

/// `s` as one of the two `words`, or as `PREFIX:DIR` (a non-empty DIR) made by `with_dir`.
fn parse_source<T>(
    s: &str,
    words: [(&str, T); 2],
    prefix: &str,
    with_dir: fn(PathBuf) -> T,
) -> Option<T> {
    match s.strip_prefix(prefix) {
        Some(dir) if !dir.is_empty() => Some(with_dir(PathBuf::from(dir))),
        _ => words.into_iter().find(|(w, _)| *w == s).map(|(_, t)| t),
    }
}

impl std::str::FromStr for StateSource {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        let words = [("keypoints", Self::Keypoints), ("pixels", Self::Pixels)];
        parse_source(s, words, "vae:", Self::Vae).ok_or_else(|| {
            format!("`{s}` is not a state; use vae:DIR (a trained VAE), keypoints or pixels")
        })
    }
}

/// The controller's memory h, as written on the command line (`mdrnn:DIR`, `untrained`, `none`).
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum MemorySource {
    /// The trained MDN-RNN in the directory.
    Mdrnn(PathBuf),
    /// An MDN-RNN at its seeded random initialisation (the config's architecture).
    Untrained,
    /// No memory.
    None,
}

impl std::str::FromStr for MemorySource {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        let words = [("untrained", Self::Untrained), ("none", Self::None)];
        parse_source(s, words, "mdrnn:", Self::Mdrnn).ok_or_else(|| {
            format!("`{s}` is not a memory; use mdrnn:DIR (a trained MDN-RNN), untrained or none")
        })
    }
}

/// The rollout files of the dataset in `dir`; an error when there is none.
pub fn dataset_paths(dir: &Path) -> Result<Vec<PathBuf>> {
    if !dir.is_dir() {
        return Err(TrainError::Input(format!(
            "dataset directory {} does not exist",
            dir.display()
        )));
    }
    let ds = Dataset::open(dir)?;
    if ds.is_empty() {
        return Err(TrainError::Input(format!(
            "{} holds no rollouts (rollout_*.npz)",
            dir.display()
        )));
    }
    Ok(ds.paths().to_vec())
}

/// Errors with [`ExperimentError::RunExists`] when `out` holds checkpoint `name` and the
/// caller did not ask to resume.
fn check_fresh(out: &Path, names: &[&str], resume: bool) -> Result<()> {
    if !resume && names.iter().any(|n| out.join(n).exists()) {
        return Err(ExperimentError::RunExists(out.to_path_buf()).into());
    }
    std::fs::create_dir_all(out).map_err(|e| io(out, e))
}

fn io(path: &Path, source: std::io::Error) -> TrainError {
    ExperimentError::Io {
        path: path.to_path_buf(),
        source,
    }
    .into()
}

fn to_json<T: Serialize>(path: &Path, value: &T) -> Result<()> {
    Ok(rundir::write_json_pretty(path, value)?)
}

fn from_json<T: for<'de> Deserialize<'de>>(path: &Path) -> Result<T> {
    Ok(rundir::read_json(path)?)
}

/// The per-epoch loss log `losses.csv`, rewritten atomically after every epoch. On a resume
/// the rows of epochs before the resumed one are kept.
struct LossLog {
    path: PathBuf,
    rows: Vec<(usize, String)>,
}

impl LossLog {
    const HEADER: &'static str = "epoch,train_loss,test_loss,learning_rate,epoch_s\n";

    fn open(out: &Path, resume: bool) -> Self {
        let path = out.join(LOSSES_CSV);
        let rows = if resume {
            std::fs::read_to_string(&path)
                .unwrap_or_default()
                .lines()
                .skip(1)
                .filter_map(|l| Some((l.split(',').next()?.parse().ok()?, format!("{l}\n"))))
                .collect()
        } else {
            Vec::new()
        };
        Self { path, rows }
    }

    /// Runs `train` with an epoch callback that records each epoch in `out`'s log before
    /// `progress` hears of it; a failed write is the error once training has ended.
    fn around<T>(
        out: &Path,
        resume: bool,
        progress: &mut dyn FnMut(&EpochProgress),
        train: impl FnOnce(&mut dyn FnMut(&EpochProgress)) -> std::result::Result<T, ExperimentError>,
    ) -> Result<T> {
        let mut log = Self::open(out, resume);
        let mut log_err = None;
        let value = train(&mut |p| {
            if let Err(e) = log.record(p) {
                log_err.get_or_insert(e);
            }
            progress(p)
        })?;
        log_err.map_or(Ok(value), Err)
    }

    fn record(&mut self, p: &EpochProgress) -> Result<()> {
        self.rows.retain(|(e, _)| *e < p.epoch);
        self.rows.push((
            p.epoch,
            format!(
                "{},{},{},{},{:.3}\n",
                p.epoch, p.train_loss, p.test_loss, p.learning_rate, p.epoch_s
            ),
        ));
        let mut text = String::from(Self::HEADER);
        self.rows.iter().for_each(|(_, r)| text.push_str(r));
        Ok(rundir::write(&self.path, text.as_bytes())?)
    }
}

/// What `train vae` reports.
#[derive(Clone, Debug, Serialize)]
pub struct VaeSummary {
    /// Mean training loss of the last epoch (per image: summed squared error + KL).
    pub train_loss: f64,
    /// Held-out loss of the best model.
    pub test_loss: f64,
    /// Epochs run in total (including those before a resume).
    pub epochs: usize,
    /// Training throughput, images per second.
    pub images_per_s: f64,
    /// Training and held-out images.
    pub train_images: usize,
    /// Held-out images.
    pub test_images: usize,
    /// The best model's checkpoint (`vae.safetensors`).
    pub checkpoint: PathBuf,
    /// Originals vs reconstructions of held-out frames.
    pub reconstructions: PathBuf,
    /// Wall time of this call, seconds.
    pub wall_s: f64,
}

/// Trains V on every image of the dataset in `data` (held-out split by
/// `config.study.holdout_fraction`) into `out`.
pub fn train_vae(
    config: &Config,
    data: &Path,
    out: &Path,
    resume: bool,
    device: &Device,
    progress: &mut dyn FnMut(&EpochProgress),
) -> Result<VaeSummary> {
    let t0 = Instant::now();
    let paths = dataset_paths(data)?;
    // Every file is checked (and its images counted) before any training.
    let counts = models::RolloutImages { paths: &paths }
        .image_counts()
        .map_err(ExperimentError::from)?;
    check_fresh(out, &["vae_last.json", "vae.json"], resume)?;
    let mut cfg = config.vae.clone();
    cfg.resume = resume;
    // Whole rollouts are held out; V reads the images from the files a buffer at a time.
    let (_, held_out_files) = holdout_split(paths.len(), config.study.holdout_fraction, cfg.seed);
    if held_out_files.is_empty() {
        return Err(TrainError::Input(format!(
            "{} holds {} rollout(s): V needs at least 2, one of them held out",
            data.display(),
            paths.len()
        )));
    }
    let holdout = config.study.holdout_fraction;
    let fit = LossLog::around(out, resume, progress, |on_epoch| {
        models::fit_vae(&cfg, &paths, holdout, device, out, on_epoch)
    })?;
    let (vae, metrics) = (fit.vae, fit.metrics);
    // Eight held-out images, evenly spread over the first held-out rollout.
    let first = models::RolloutImages {
        paths: &paths[fit.test[0]..=fit.test[0]],
    }
    .images(0)?;
    let n = first.len() / IMAGE_LEN;
    let held_out: Vec<usize> = (0..8).map(|i| i * (n - 1) / 7).collect();
    pictures::image_reconstructions(&vae, &gather_images(&first, &held_out), out)?;
    rundir::mark_done(out)?;
    let count = |idx: &[usize]| -> usize { idx.iter().map(|&i| counts[i]).sum() };
    let (train_idx, test_idx) = (fit.train, fit.test);
    Ok(VaeSummary {
        train_loss: metrics.train_loss,
        test_loss: metrics.test_loss,
        epochs: metrics.epochs,
        images_per_s: metrics.images_per_s,
        train_images: count(&train_idx),
        test_images: count(&test_idx),
        checkpoint: checkpoint::weights_path(out, VAE_CHECKPOINT),
        reconstructions: out.join(rundir::RECONSTRUCTIONS_PNG),
        wall_s: t0.elapsed().as_secs_f64(),
    })
}

/// Loads the VAE checkpoint `vae` in `dir`; the error names the file, and says so when the
/// directory holds another model.
pub fn load_vae_dir(dir: &Path, device: &Device) -> Result<Vae> {
    if !dir.is_dir() {
        return Err(TrainError::Input(format!(
            "VAE directory {} does not exist",
            dir.display()
        )));
    }
    let sidecar = checkpoint::info_path(dir, VAE_CHECKPOINT);
    if !sidecar.exists() {
        let other = ["mdrnn", "mdrnn_last"]
            .iter()
            .map(|n| checkpoint::info_path(dir, n))
            .find(|p| p.exists());
        return Err(TrainError::Input(match other {
            Some(p) => format!(
                "{} is missing: {} holds an MDN-RNN checkpoint ({}), not a VAE; pass the directory of `clothwm train vae`",
                sidecar.display(),
                dir.display(),
                p.display()
            ),
            None => format!(
                "{} is missing: {} holds no VAE checkpoint; train one with `clothwm train vae`",
                sidecar.display(),
                dir.display()
            ),
        }));
    }
    Ok(worldmodel::load_vae(dir, VAE_CHECKPOINT, None, device)?.0)
}

/// How M's states were made, saved as `state_source.json` next to an MDN-RNN trained here.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MdrnnStateInfo {
    /// The state source M was trained on.
    pub state: StateSource,
    /// Dimension of the state.
    pub state_dim: usize,
}

/// What `train mdrnn` reports.
#[derive(Clone, Debug, Serialize)]
pub struct MdrnnSummary {
    /// Mean next-state negative log-likelihood per dimension on the training episodes.
    pub train_nll: f64,
    /// The same on held-out episodes.
    pub test_nll: f64,
    /// Held-out NLL per dimension of "next state = this state" under a diagonal Gaussian fitted
    /// to the training deltas: what M must beat.
    pub baseline_nll: f64,
    /// Held-out squared error per dimension of M's point prediction (the mixture mean).
    pub test_mean_sq_error: f64,
    /// The same for "next state = this state" (the mean squared one-step change).
    pub baseline_sq_error: f64,
    /// Epoch (from 1) of the returned model, the best on the held-out split.
    pub best_epoch: usize,
    /// Epochs run in total.
    pub epochs: usize,
    /// Training throughput, sequences per second.
    pub sequences_per_s: f64,
    /// Dimension of the state.
    pub state_dim: usize,
    /// The best model's checkpoint (`mdrnn.safetensors`).
    pub checkpoint: PathBuf,
    /// The returned model's open-loop prediction errors on the held-out episodes,
    /// `study.open_loop_steps` ahead.
    pub open_loop: Vec<worldmodel::OpenLoopError>,
    /// Wall time of this call, seconds.
    pub wall_s: f64,
}

/// Trains M on the dataset's episodes, with states from `state`, into `out`.
pub fn train_mdrnn(
    config: &Config,
    data: &Path,
    state: &StateSource,
    out: &Path,
    resume: bool,
    device: &Device,
    progress: &mut dyn FnMut(&EpochProgress),
) -> Result<MdrnnSummary> {
    let t0 = Instant::now();
    // The rollouts are read from the files as needed; only M's episodes stay in memory.
    let paths = dataset_paths(data)?;
    let vae = match state {
        StateSource::Vae(dir) => {
            models::RolloutImages { paths: &paths }
                .image_counts()
                .map_err(ExperimentError::from)?;
            Some(load_vae_dir(dir, device)?)
        }
        StateSource::Keypoints => None,
        StateSource::Pixels => {
            return Err(TrainError::Input(
                "the MDN-RNN needs a vector state: use --state vae:DIR or keypoints".into(),
            ));
        }
    };
    check_fresh(out, &["mdrnn_last.json", "mdrnn.json"], resume)?;
    let standardizer_path = out.join(STANDARDIZER_JSON);
    let standardizer = if vae.is_none() && resume && standardizer_path.exists() {
        from_json(&standardizer_path)?
    } else {
        Standardizer::fit_rollouts(&models::load_rollouts_without_images(&paths)?)?
    };
    if vae.is_none() {
        to_json(&standardizer_path, &standardizer)?;
    }
    let episodes = models::episodes_from_files(&paths, vae.as_ref(), &standardizer)?;
    let state_dim = match &vae {
        Some(v) => v.latent_dim(),
        None => standardizer.dim(),
    };
    let mut cfg = mdrnn_config_for(&config.mdrnn, state_dim);
    cfg.resume = resume;
    to_json(
        &out.join(STATE_SOURCE_JSON),
        &MdrnnStateInfo {
            state: state.clone(),
            state_dim,
        },
    )?;
    let holdout = config.study.holdout_fraction;
    let (model, metrics, test) = LossLog::around(out, resume, progress, |on_epoch| {
        models::fit_mdrnn(&cfg, &episodes, holdout, device, out, on_epoch)
    })?;
    rundir::mark_done(out)?;
    Ok(MdrnnSummary {
        train_nll: metrics.train_nll,
        test_nll: metrics.test_nll,
        baseline_nll: metrics.baseline_nll,
        test_mean_sq_error: metrics.test_mean_sq_error,
        baseline_sq_error: metrics.baseline_sq_error,
        best_epoch: metrics.best_epoch,
        epochs: metrics.epochs,
        sequences_per_s: metrics.sequences_per_s,
        state_dim,
        checkpoint: checkpoint::weights_path(out, MDRNN_CHECKPOINT),
        open_loop: models::open_loop_errors(&model, &test, config)?,
        wall_s: t0.elapsed().as_secs_f64(),
    })
}

/// True when two state sources are the same (VAE directories compared as canonical paths).
fn same_state(a: &StateSource, b: &StateSource) -> bool {
    match (a, b) {
        (StateSource::Vae(x), StateSource::Vae(y)) => {
            let canon = |p: &Path| p.canonicalize().unwrap_or_else(|_| p.to_path_buf());
            canon(x) == canon(y)
        }
        _ => a == b,
    }
}

/// Loads the MDN-RNN `mdrnn` in `dir` as a step-by-step cell (architecture from its sidecar).
fn load_mdrnn_cell(dir: &Path, device: &Device) -> Result<MdrnnCell> {
    let info = checkpoint::read_info(dir, MDRNN_CHECKPOINT)?;
    let sidecar = checkpoint::info_path(dir, MDRNN_CHECKPOINT);
    checkpoint::check_architecture(
        &info,
        dir,
        MDRNN_CHECKPOINT,
        worldmodel::mdrnn::ARCHITECTURE,
    )?;
    let arch: MdrnnArch = serde_json::from_value(info.arch.clone())
        .map_err(|e| ExperimentError::Corrupt(sidecar, format!("bad mdrnn arch: {e}")))?;
    let (m, _) = worldmodel::load_mdrnn(dir, MDRNN_CHECKPOINT, arch, device)?;
    Ok(m.to_cell(ACTION_DIM)?)
}

/// What `train controller` searches with.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ControllerOptions {
    /// The state z.
    pub state: StateSource,
    /// The memory h.
    pub memory: MemorySource,
    /// Dataset to fit the keypoint standardizer on (keypoint state without an MDN-RNN dir).
    pub data: Option<PathBuf>,
    /// Generations to run in total.
    pub generations: usize,
    /// Candidates per generation (`None`: the config's `cmaes.popsize`, else CMA-ES's default
    /// 4 + 3 ln n).
    pub popsize: Option<usize>,
    /// Rollouts per candidate; a candidate's fitness is its mean return.
    pub rollouts_per_candidate: usize,
    /// Seed of the search (initial parameters, CMA-ES, evaluation episodes).
    pub seed: u64,
}

/// One generation, as `train controller` reports it.
#[derive(Clone, Debug, Serialize)]
pub struct GenerationSummary {
    /// Generation index (0-based).
    pub generation: usize,
    /// Total generations.
    pub generations: usize,
    /// Mean over candidates of their mean return.
    pub mean_return: f64,
    /// Best candidate's mean return this generation.
    pub best_return: f64,
    /// Best mean return so far.
    pub best_so_far_return: f64,
}

/// What `train controller` reports.
#[derive(Clone, Debug, Serialize)]
pub struct ControllerSummary {
    /// Generations run in total.
    pub generations: usize,
    /// Generations run by this call.
    pub generations_run: usize,
    /// Best mean return of any candidate.
    pub best_return: f64,
    /// Best mean final normalised performance of any candidate.
    pub best_normalized_performance: f64,
    /// Mean return of the last generation.
    pub last_mean_return: f64,
    /// Controller parameters.
    pub param_count: usize,
    /// Real env steps taken.
    pub env_steps: u64,
    /// Restarts of the search (`study.max_restarts`).
    pub restarts: usize,
    /// The best parameters (`best.json`).
    pub best_params: PathBuf,
    /// Wall time, seconds (all calls).
    pub wall_s: f64,
}

fn perception_for(
    options: &ControllerOptions,
    out: &Path,
    resume: bool,
    device: &Device,
) -> Result<Perception> {
    Ok(match &options.state {
        StateSource::Vae(dir) => Perception::vae(load_vae_dir(dir, device)?)?,
        StateSource::Pixels => Perception::Pixels,
        StateSource::Keypoints => {
            let own = out.join(STANDARDIZER_JSON);
            // M must see the states it was trained on, so its standardizer comes first.
            let from_mdrnn = match &options.memory {
                MemorySource::Mdrnn(dir) => Some(dir.join(STANDARDIZER_JSON)),
                _ => None,
            };
            let s: Standardizer = if resume && own.exists() {
                from_json(&own)?
            } else if let Some(p) = from_mdrnn.as_ref().filter(|p| p.exists()) {
                from_json(p)?
            } else if let Some(p) = from_mdrnn {
                return Err(TrainError::Input(format!(
                    "{} is missing: the MDN-RNN was not trained on keypoints",
                    p.display()
                )));
            } else if let Some(data) = &options.data {
                Standardizer::fit_rollouts(&models::load_rollouts_without_images(&dataset_paths(
                    data,
                )?)?)?
            } else {
                return Err(TrainError::Input(
                    "a keypoint state needs --data DIR (or --memory mdrnn:DIR trained on keypoints) for the standardizer".into(),
                ));
            };
            to_json(&own, &s)?;
            Perception::Keypoints(s)
        }
    })
}

fn memory_for(
    options: &ControllerOptions,
    state_dim: usize,
    device: &Device,
) -> Result<MemoryPart> {
    if options.state == StateSource::Pixels && options.memory != MemorySource::None {
        return Err(TrainError::Input(
            "the pixel (CNN) controller takes no memory: use --memory none".into(),
        ));
    }
    Ok(match &options.memory {
        MemorySource::None => MemoryPart::None,
        MemorySource::Untrained => MemoryPart::Untrained,
        MemorySource::Mdrnn(dir) => {
            let info_path = dir.join(STATE_SOURCE_JSON);
            if info_path.exists() {
                let info: MdrnnStateInfo = from_json(&info_path)?;
                if !same_state(&info.state, &options.state) {
                    return Err(TrainError::Input(format!(
                        "{}: the MDN-RNN was trained on state {:?}, but --state is {:?}",
                        info_path.display(),
                        info.state,
                        options.state
                    )));
                }
            }
            let cell = load_mdrnn_cell(dir, device)?;
            if cell.arch().latent_dim != state_dim {
                return Err(TrainError::Input(format!(
                    "{}: the MDN-RNN takes states of dimension {}, but --state gives {state_dim}; train it on the same state",
                    checkpoint::weights_path(dir, MDRNN_CHECKPOINT).display(),
                    cell.arch().latent_dim
                )));
            }
            MemoryPart::Trained(cell)
        }
    })
}

/// Runs CMA-ES on C in the real environment (the config's env) into `out`, or continues
/// it with `resume`. `progress` hears about every generation.
pub fn train_controller(
    config: &Config,
    options: &ControllerOptions,
    out: &Path,
    resume: bool,
    device: &Device,
    progress: &mut dyn FnMut(&GenerationSummary),
) -> Result<ControllerSummary> {
    if options.generations == 0
        || options.popsize.is_some_and(|p| p < 2)
        || options.rollouts_per_candidate == 0
    {
        return Err(TrainError::Input(
            "need --generations >= 1, --popsize >= 2 and --rollouts-per-candidate >= 1".into(),
        ));
    }
    check_fresh(out, &[rundir::STATE_JSON], resume)?;
    let options_path = out.join(OPTIONS_JSON);
    if resume && options_path.exists() {
        let mut saved: ControllerOptions = from_json(&options_path)?;
        saved.generations = options.generations;
        saved.data = options.data.clone();
        if &saved != options {
            return Err(TrainError::Input(format!(
                "{} was written with other options ({saved:?}); resume with the same --state, --memory, --popsize, --rollouts-per-candidate and --seed",
                options_path.display()
            )));
        }
    }
    let search = Search {
        rollouts_per_candidate: options.rollouts_per_candidate,
        ..Search::of(config)?
    };
    to_json(&options_path, options)?;
    let perception = perception_for(options, out, resume, device)?;
    let memory = memory_for(options, perception.state_dim(), device)?;
    let seed = options.seed;
    let models = Models::assemble(config, seed, perception, memory)?;
    let param_count = models.brain.num_params()?;
    let env_config = models.env_config(config);
    let mut state = match SeedState::load(out)? {
        Some(s) if resume => s,
        _ => models.fresh_state(config, seed, options.popsize)?,
    };
    // Drop rows written after the last saved state (an interrupted generation).
    rundir::truncate_records(out, state.generations)?;
    let mut generations_run = 0;
    let mut last_mean = f64::NAN;
    // One iteration of the asked generations, ended early by `study.max_env_steps` as in
    // the study.
    let schedule = Schedule {
        iterations: 1,
        generations_per_iteration: options.generations,
        max_env_steps: config.study.max_env_steps,
    };
    let engine = Engine {
        config,
        env: &env_config,
        models: &models,
        seed,
        search,
        runner: &Local,
        dir: out,
        variant: "controller",
        record_rollouts: false,
    };
    while schedule.runs_generation(Position::of(&state)) {
        let record = engine.step(&mut state, GenerationKind::Real)?;
        let g = record.generation;
        last_mean = record.mean_return;
        to_json(
            &out.join(BEST_JSON),
            &serde_json::json!({
                "generation": g,
                "best_return": state.best_return,
                "param_count": param_count,
                "params": state.best_params,
            }),
        )?;
        state.finished = !schedule.runs_generation(Position::of(&state));
        state.save(out)?;
        generations_run += 1;
        progress(&GenerationSummary {
            generation: g as usize,
            generations: options.generations,
            mean_return: last_mean,
            best_return: record.best_return,
            best_so_far_return: state.best_return,
        });
    }
    Ok(ControllerSummary {
        generations: state.generations,
        generations_run,
        best_return: state.best_return,
        best_normalized_performance: state.best_normalized_performance,
        last_mean_return: last_mean,
        param_count,
        env_steps: state.env_steps,
        restarts: state.restarts,
        best_params: out.join(BEST_JSON),
        wall_s: state.wall_s,
    })
}

/// What `bench models` reports: V, M and C throughputs plus a real-env controller rollout.
#[derive(Clone, Debug, Serialize)]
pub struct ModelsBench {
    /// V and M on synthetic data ([`worldmodel::bench_models`]).
    #[serde(flatten)]
    pub models: BenchReport,
    /// Env steps per second of linear keypoint controllers rolling out in the env
    /// (through [`evaluate`], the study's lockstep evaluation).
    pub controller_rollout_steps_per_s: f64,
    /// Rollouts run for that figure.
    pub controller_rollouts: usize,
}

/// Measures [`ModelsBench`]: `rollouts` linear keypoint-controller rollouts in `config`'s env.
pub fn bench_models(
    config: &Config,
    bench: &BenchConfig,
    rollouts: usize,
    device: &Device,
) -> Result<ModelsBench> {
    let models = worldmodel::bench_models(bench, device)?;
    let mut env_config = config.env.clone();
    env_config.observation.mode = ObservationMode::Keypoints;
    let (obs, _) = ClothFoldEnv::new(env_config.clone())?.reset(0)?;
    let standardizer = Standardizer::fit(&obs.keypoints, obs.keypoints.len())?;
    let brain = Brain::Linear {
        input_dim: standardizer.dim(),
    };
    let perception = Perception::Keypoints(standardizer);
    let n = rollouts.max(1);
    let params: Vec<Vec<f32>> = (0..n)
        .map(|i| brain.initial_params(i as u64))
        .collect::<std::result::Result<_, ExperimentError>>()?;
    let seeds_r: Vec<u64> = (0..n as u64).collect();
    let mut recorders = vec![(); n];
    let t0 = Instant::now();
    let outcomes = evaluate(
        &env_config,
        &perception,
        &Memory::None,
        &brain,
        &Actuation::Picker,
        &params,
        1,
        &seeds_r,
        &mut recorders,
    )?;
    let steps: usize = outcomes.iter().map(|o| o.steps).sum();
    Ok(ModelsBench {
        models,
        controller_rollout_steps_per_s: steps as f64 / t0.elapsed().as_secs_f64(),
        controller_rollouts: n,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sources_parse_and_reject() {
        assert_eq!("keypoints".parse(), Ok(StateSource::Keypoints));
        assert_eq!("vae:a/b".parse(), Ok(StateSource::Vae("a/b".into())));
        assert!("vae:".parse::<StateSource>().is_err());
        assert!("latent".parse::<StateSource>().is_err());
        assert_eq!("mdrnn:m".parse(), Ok(MemorySource::Mdrnn("m".into())));
        assert_eq!("none".parse(), Ok(MemorySource::None));
        assert!("rnn".parse::<MemorySource>().is_err());
    }

    #[test]
    fn missing_vae_dir_is_a_clear_error() {
        let dir = tempfile::tempdir().unwrap();
        let err = load_vae_dir(&dir.path().join("nope"), &parse_device("cpu").unwrap())
            .err()
            .unwrap()
            .to_string();
        assert!(
            err.contains("nope") && err.contains("does not exist"),
            "{err}"
        );
        std::fs::write(dir.path().join("mdrnn.json"), "{}").unwrap();
        let err = load_vae_dir(dir.path(), &parse_device("cpu").unwrap())
            .err()
            .unwrap()
            .to_string();
        assert!(err.contains("vae.json") && err.contains("MDN-RNN"), "{err}");
    }
}
