//! Training V and M on rollouts stored on disk.

use std::path::{Path, PathBuf};

use dataset::Rollout;
use worldmodel::{
    Device, EpochProgress, Mdrnn, MdrnnConfig, SequenceEpisode, Standardizer, Vae, VaeConfig,
    load_mdrnn, load_vae, train_mdrnn, train_vae,
};
use worldmodel::{IMAGE_LEN as LEN, holdout_split};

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

/// Every image of the rollouts (the initial observation and one per step), `N × 64 × 64 × 3`.
pub fn all_images(rollouts: &[Rollout]) -> Vec<u8> {
    let mut out = Vec::new();
    for r in rollouts {
        out.extend_from_slice(&r.initial_observation);
        out.extend_from_slice(&r.observations);
    }
    out
}

fn split_images(images: &[u8], fraction: f64, seed: u64) -> (Vec<u8>, Vec<u8>) {
    let n = images.len() / LEN;
    let (train, test) = holdout_split(n, fraction, seed);
    let gather = |idx: &[usize]| -> Vec<u8> {
        idx.iter()
            .flat_map(|&i| images[i * LEN..(i + 1) * LEN].iter().copied())
            .collect()
    };
    (gather(&train), gather(&test))
}

/// Trains V on the rollouts' images into `dir` (created if missing; checkpoint `vae`), or
/// loads it when `dir` already holds a finished one. Each epoch is a status line starting
/// with `tag`.
pub fn train_or_load_vae(
    config: &VaeConfig,
    rollouts: &[Rollout],
    holdout: f64,
    device: &Device,
    dir: &Path,
    (progress, tag): (&dyn Progress, &str),
) -> Result<Vae, ExperimentError> {
    std::fs::create_dir_all(dir).map_err(|e| ExperimentError::io(dir, e))?;
    if rundir::is_done(dir) {
        return Ok(load_vae(dir, VAE_CHECKPOINT, Some(config.latent_dim), device)?.0);
    }
    let images = all_images(rollouts);
    if images.is_empty() {
        return Err(ExperimentError::MissingImage);
    }
    let (train, test) = split_images(&images, holdout, config.seed);
    let mut on_epoch = |p: &EpochProgress| {
        progress.status(&format!(
            "{tag}: V epoch {}/{}: test loss {:.1}",
            p.epoch, p.max_epochs, p.test_loss
        ))
    };
    let (vae, _metrics) = train_vae(config, &train, &test, device, &mut on_epoch, Some(dir))?;
    // Keep exactly what a later resume would load.
    worldmodel::save_vae(&vae, dir, VAE_CHECKPOINT, config, None)?;
    rundir::mark_done(dir)?;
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
        .map(|r| match &encoder {
            Some(v) => Ok(SequenceEpisode::from_states(v.encode_rollout(r)?, r)?),
            None => Ok(SequenceEpisode::from_keypoints(r, standardizer)?),
        })
        .collect()
}

/// Trains M on the episodes into `dir` (created if missing; checkpoint `mdrnn`), or loads it
/// when done. Each epoch is a status line starting with `tag`.
pub fn train_or_load_mdrnn(
    config: &MdrnnConfig,
    episodes: &[SequenceEpisode],
    holdout: f64,
    device: &Device,
    dir: &Path,
    (progress, tag): (&dyn Progress, &str),
) -> Result<Mdrnn, ExperimentError> {
    std::fs::create_dir_all(dir).map_err(|e| ExperimentError::io(dir, e))?;
    if rundir::is_done(dir) {
        return Ok(load_mdrnn(dir, MDRNN_CHECKPOINT, config.arch(), device)?.0);
    }
    let (train_idx, test_idx) = holdout_split(episodes.len(), holdout, config.seed);
    let pick = |idx: &[usize]| -> Vec<SequenceEpisode> {
        idx.iter().map(|&i| episodes[i].clone()).collect()
    };
    let mut on_epoch = |p: &EpochProgress| {
        progress.status(&format!(
            "{tag}: M epoch {}/{}: test loss {:.3}",
            p.epoch, p.max_epochs, p.test_loss
        ))
    };
    let (model, _metrics) = train_mdrnn(
        config,
        &pick(&train_idx),
        &pick(&test_idx),
        device,
        &mut on_epoch,
        Some(dir),
    )?;
    worldmodel::save_mdrnn(&model, config, dir, MDRNN_CHECKPOINT, None)?;
    rundir::mark_done(dir)?;
    Ok(load_mdrnn(dir, MDRNN_CHECKPOINT, config.arch(), device)?.0)
}
