//! Training V and M on rollouts stored on disk.

use std::path::{Path, PathBuf};

use dataset::Rollout;
use worldmodel::{
    Device, EpochProgress, Mdrnn, MdrnnConfig, MdrnnMetrics, OpenLoopError, SequenceEpisode,
    Standardizer, Vae, VaeConfig, VaeEncoder, VaeMetrics, load_mdrnn, load_vae, train_mdrnn,
};
use worldmodel::{ImageSource, WmError, holdout_split, train_vae_streaming};

use super::{ExperimentError, Progress};
use crate::rundir::{self, MDRNN_CHECKPOINT, VAE_CHECKPOINT};

/// Loads the rollouts at `paths`.
pub fn load_rollouts(paths: &[PathBuf]) -> Result<Vec<Rollout>, ExperimentError> {
    use rayon::prelude::*;
    Ok(paths
        .par_iter()
        .map(Rollout::read_npz)
        .collect::<Result<_, _>>()?)
}

/// Loads the rollouts at `paths` without their images (keypoints, actions and rewards),
/// one rollout per thread in memory at a time.
pub fn load_rollouts_without_images(paths: &[PathBuf]) -> Result<Vec<Rollout>, ExperimentError> {
    use rayon::prelude::*;
    Ok(paths
        .par_iter()
        .map(|p| {
            Rollout::read_npz(p).map(|mut r| {
                r.initial_observation = Vec::new();
                r.observations = Vec::new();
                r
            })
        })
        .collect::<Result<_, _>>()?)
}

/// V's images read from rollout files one file at a time: each unit is a rollout, its
/// initial observation and one image per step.
pub struct RolloutImages<'a> {
    /// The rollout files.
    pub paths: &'a [PathBuf],
}

impl ImageSource for RolloutImages<'_> {
    fn units(&self) -> usize {
        self.paths.len()
    }

    fn images(&self, i: usize) -> Result<Vec<u8>, WmError> {
        let rollout = read_with_images(&self.paths[i])?;
        Ok(all_images(std::slice::from_ref(&rollout)))
    }
}

impl RolloutImages<'_> {
    /// Reads every file once (in parallel, one rollout per thread in memory) and returns the
    /// number of images of each; an error names the first file without 64 × 64 images.
    pub fn image_counts(&self) -> Result<Vec<usize>, WmError> {
        use rayon::prelude::*;
        self.paths
            .par_iter()
            .map(|p| read_with_images(p).map(|r| r.len() + 1))
            .collect()
    }
}

/// Reads a rollout that must have V's 64 × 64 RGB images.
fn read_with_images(path: &Path) -> Result<Rollout, WmError> {
    let rollout = Rollout::read_npz(path).map_err(|e| WmError::Data(e.to_string()))?;
    if !rollout.has_images() || rollout.image_hw != [64, 64] {
        return Err(WmError::Data(format!(
            "{}: images are {}×{}, the VAE needs 64×64 RGB observations (collect with an RGB observation mode and 64-pixel images)",
            path.display(),
            rollout.image_hw[0],
            rollout.image_hw[1]
        )));
    }
    Ok(rollout)
}

/// Every image of the rollouts (the initial observation and one per step), `N × 64 × 64 × 3`.
pub fn all_images(rollouts: &[Rollout]) -> Vec<u8> {
    let mut out = Vec::new();
    for r in rollouts {
        out.extend_from_slice(&r.initial_observation);
        out.extend_from_slice(&r.observations);
    }
    out
}

/// V trained on the images of rollout files, and how the files were split.
pub struct VaeFit {
    /// V, the best on the held-out images.
    pub vae: Vae,
    /// Its training metrics.
    pub metrics: VaeMetrics,
    /// Indices of the files V trained on.
    pub train: Vec<usize>,
    /// Indices of the files held out.
    pub test: Vec<usize>,
}

/// Trains V on the images of the rollout files at `paths`, whole rollouts held out
/// (`holdout` of them, drawn by `config.seed`), with its checkpoints in `dir` (resumed
/// from there when `config.resume`). The images are read `config.stream_buffer` rollouts
/// at a time ([`train_vae_streaming`]), so memory holds one buffer of images, not the data
/// set. `on_epoch` hears every epoch. What `clothwm train vae` and the study both train.
pub fn fit_vae(
    config: &VaeConfig,
    paths: &[PathBuf],
    holdout: f64,
    device: &Device,
    dir: &Path,
    on_epoch: &mut dyn FnMut(&EpochProgress),
) -> Result<VaeFit, ExperimentError> {
    let (train, test) = holdout_split(paths.len(), holdout, config.seed);
    let pick = |idx: &[usize]| -> Vec<PathBuf> { idx.iter().map(|&i| paths[i].clone()).collect() };
    let (train_paths, test_paths) = (pick(&train), pick(&test));
    let mut failed = None;
    let (vae, metrics) = train_vae_streaming(
        config,
        &RolloutImages {
            paths: &train_paths,
        },
        &RolloutImages { paths: &test_paths },
        device,
        &mut logged_epochs(dir, "vae", on_epoch, &mut failed),
        Some(dir),
    )?;
    failed.map_or(Ok(()), Err)?;
    Ok(VaeFit {
        vae,
        metrics,
        train,
        test,
    })
}

/// Trains V on the images of the rollout files at `paths` into `dir` (created if missing;
/// checkpoint `vae`) by [`fit_vae`], or loads it when `dir` already holds a finished one.
/// Each epoch is a status line starting with `tag`.
pub fn train_or_load_vae_from_files(
    config: &VaeConfig,
    paths: &[PathBuf],
    holdout: f64,
    device: &Device,
    dir: &Path,
    progress: &dyn Progress,
    tag: &str,
) -> Result<Vae, ExperimentError> {
    std::fs::create_dir_all(dir).map_err(|e| ExperimentError::io(dir, e))?;
    if !rundir::is_done(dir) {
        let fit = fit_vae(config, paths, holdout, device, dir, &mut |p| {
            progress.status(&format!(
                "{tag}: V epoch {}/{}: test loss {:.1}",
                p.epoch, p.max_epochs, p.test_loss
            ))
        })?;
        // Keep exactly what a later resume would load.
        worldmodel::save_vae(&fit.vae, dir, VAE_CHECKPOINT, config, None)?;
        rundir::mark_done(dir)?;
    }
    Ok(load_vae(dir, VAE_CHECKPOINT, Some(config.latent_dim), device)?.0)
}

/// The states M learns on: V's latents of every observation, or standardised keypoints.
pub fn episodes(
    rollouts: &[Rollout],
    vae: Option<&Vae>,
    standardizer: &Standardizer,
) -> Result<Vec<SequenceEpisode>, ExperimentError> {
    let encoder = vae.map(Vae::encoder).transpose()?;
    rollouts
        .iter()
        .map(|r| episode_of(r, encoder.as_ref(), standardizer))
        .collect()
}

/// [`episodes`] of the rollout files at `paths`, each file read when its turn comes (one per
/// thread): the episodes stay in memory, the images do not.
pub fn episodes_from_files(
    paths: &[PathBuf],
    vae: Option<&Vae>,
    standardizer: &Standardizer,
) -> Result<Vec<SequenceEpisode>, ExperimentError> {
    use rayon::prelude::*;
    let encoder = vae.map(Vae::encoder).transpose()?;
    paths
        .par_iter()
        .map(|p| episode_of(&Rollout::read_npz(p)?, encoder.as_ref(), standardizer))
        .collect()
}

fn episode_of(
    rollout: &Rollout,
    encoder: Option<&VaeEncoder>,
    standardizer: &Standardizer,
) -> Result<SequenceEpisode, ExperimentError> {
    Ok(match encoder {
        Some(v) => SequenceEpisode::from_states(v.encode_rollout(rollout)?, rollout)?,
        None => SequenceEpisode::from_keypoints(rollout, standardizer)?,
    })
}

/// The episodes M trains on and those it holds out: whole episodes, `holdout` of them,
/// drawn by `seed` (M's).
pub fn split_episodes(
    episodes: &[SequenceEpisode],
    holdout: f64,
    seed: u64,
) -> (Vec<SequenceEpisode>, Vec<SequenceEpisode>) {
    let (train, test) = holdout_split(episodes.len(), holdout, seed);
    let pick = |idx: &[usize]| -> Vec<SequenceEpisode> {
        idx.iter().map(|&i| episodes[i].clone()).collect()
    };
    (pick(&train), pick(&test))
}

/// Trains M on `episodes`, split by [`split_episodes`], with its checkpoints in `dir`
/// (resumed from there when `config.resume`); `on_epoch` hears every epoch. Returns M,
/// its metrics and the held-out episodes. What `clothwm train mdrnn` and the study both
/// train.
pub fn fit_mdrnn(
    config: &MdrnnConfig,
    episodes: &[SequenceEpisode],
    holdout: f64,
    device: &Device,
    dir: &Path,
    on_epoch: &mut dyn FnMut(&EpochProgress),
) -> Result<(Mdrnn, MdrnnMetrics, Vec<SequenceEpisode>), ExperimentError> {
    let (train, test) = split_episodes(episodes, holdout, config.seed);
    let mut failed = None;
    let (model, metrics) = train_mdrnn(
        config,
        &train,
        &test,
        device,
        &mut logged_epochs(dir, "mdrnn", on_epoch, &mut failed),
        Some(dir),
    )?;
    failed.map_or(Ok(()), Err)?;
    Ok((model, metrics, test))
}

/// `on_epoch`, with every epoch also appended to the TensorBoard file of the model's
/// directory `dir` as `name/train_loss`, `name/test_loss` and `name/learning_rate`; the
/// first write that fails is kept in `failed` (training goes on; the caller reports it).
fn logged_epochs<'a>(
    dir: &'a Path,
    name: &'a str,
    on_epoch: &'a mut dyn FnMut(&EpochProgress),
    failed: &'a mut Option<rundir::RunDirError>,
) -> impl FnMut(&EpochProgress) + 'a {
    move |p: &EpochProgress| {
        let scalars = rundir::EpochScalars {
            epoch: p.epoch,
            train_loss: p.train_loss,
            test_loss: p.test_loss,
            learning_rate: p.learning_rate,
        };
        if let Err(e) = rundir::append_epoch(dir, name, &scalars) {
            failed.get_or_insert(e);
        }
        on_epoch(p)
    }
}

/// Trains M on the episodes into `dir` (created if missing; checkpoint `mdrnn`) by
/// [`fit_mdrnn`], or loads it when done. Each epoch is a status line starting with `tag`.
pub fn train_or_load_mdrnn(
    config: &MdrnnConfig,
    episodes: &[SequenceEpisode],
    holdout: f64,
    device: &Device,
    dir: &Path,
    progress: &dyn Progress,
    tag: &str,
) -> Result<Mdrnn, ExperimentError> {
    std::fs::create_dir_all(dir).map_err(|e| ExperimentError::io(dir, e))?;
    if !rundir::is_done(dir) {
        let (model, _, _) = fit_mdrnn(config, episodes, holdout, device, dir, &mut |p| {
            progress.status(&format!(
                "{tag}: M epoch {}/{}: test loss {:.3}",
                p.epoch, p.max_epochs, p.test_loss
            ))
        })?;
        worldmodel::save_mdrnn(&model, config, dir, MDRNN_CHECKPOINT, None)?;
        rundir::mark_done(dir)?;
    }
    Ok(load_mdrnn(dir, MDRNN_CHECKPOINT, config.arch(), device)?.0)
}

/// M's open-loop prediction errors on the held-out episodes `test`,
/// `study.open_loop_steps` ahead (every `study.open_loop_stride` steps).
pub fn open_loop_errors(
    m: &Mdrnn,
    test: &[SequenceEpisode],
    config: &crate::config::Config,
) -> Result<Vec<OpenLoopError>, ExperimentError> {
    Ok(m.to_cell(foldenv::ACTION_DIM)?.open_loop_errors(
        test,
        &config.study.open_loop_steps,
        config.study.open_loop_stride,
    )?)
}

/// Measures M's open-loop prediction errors ([`open_loop_errors`]) on the episodes its
/// training held out, and writes those with a window to `path` (kept when it exists: a
/// resumed run measured them already).
pub fn write_open_loop_errors(
    m: &Mdrnn,
    episodes: &[SequenceEpisode],
    holdout: f64,
    mdrnn: &MdrnnConfig,
    config: &crate::config::Config,
    path: &Path,
) -> Result<(), ExperimentError> {
    if path.exists() {
        return Ok(());
    }
    let (_, test) = split_episodes(episodes, holdout, mdrnn.seed);
    let record = rundir::open_loop_record(test.len(), &open_loop_errors(m, &test, config)?);
    let json = serde_json::to_string_pretty(&record)
        .map_err(|e| ExperimentError::Corrupt(path.to_path_buf(), e.to_string()))?;
    rundir::write(path, json.as_bytes())?;
    Ok(())
}
