//! Pictures a run leaves for the report: the scripted oracle's fold, each variant's best
//! rollout, V's reconstructions and M's one-step predictions.

use std::path::Path;

use dataset::Rollout;
use foldenv::{
    ClothFoldEnv, EnvConfig, EpisodeSummary, PolicyKind, VideoEvery, VideoRecorder, layout,
    make_policy, run_episode,
};
use glam::Vec3A;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use render::{Camera, Frame, GifWriter, montage, write_png};
use serde_json::json;
use worldmodel::IMAGE_LEN as LEN;
use worldmodel::{Mdrnn, Standardizer, Vae, sample_next};

use super::agent::evaluate;
use super::planner::{Planner, evaluate_planner};
use super::{ExperimentError, Progress};
use crate::assemble::Models;
use crate::config::Config;
use crate::rundir::{self, FINAL_PNG, ORACLE_DIR, OracleRecord, ROLLOUT_GIF};
use crate::seeds;

fn gif_delay_cs(env: &EnvConfig) -> u16 {
    (env.sim.solver.frame_dt_s * env.action_repeat as f32 * 100.0)
        .round()
        .clamp(2.0, 1000.0) as u16
}

fn mkdir(dir: &Path) -> Result<(), ExperimentError> {
    std::fs::create_dir_all(dir).map_err(|e| ExperimentError::io(dir, e))
}

/// Runs one episode of the policy `kind` from the study's base seed into `dir`: its GIF
/// ([`ROLLOUT_GIF`]) and last frame ([`FINAL_PNG`]).
fn record_policy(
    config: &Config,
    kind: PolicyKind,
    dir: &Path,
) -> Result<EpisodeSummary, ExperimentError> {
    mkdir(dir)?;
    let size = config.study.video_size_px;
    let mut env = ClothFoldEnv::new(config.env.clone())?;
    let gif = GifWriter::create(dir.join(ROLLOUT_GIF), size, size, gif_delay_cs(&config.env))?;
    let mut recorder = VideoRecorder::new(Some(gif), size, VideoEvery::Step, false);
    let mut policy = make_policy(kind, &config.policy);
    let s = run_episode(
        &mut env,
        policy.as_mut(),
        config.study.base_seed,
        &mut recorder,
    )?;
    if let Some(frame) = recorder.finish()? {
        write_png(dir.join(FINAL_PNG), &frame)?;
    }
    Ok(s)
}

/// The scripted fold, the ceiling of every plot: `RUN/oracle.json` and `RUN/oracle/`.
pub fn oracle(config: &Config, out: &Path, progress: &dyn Progress) -> Result<(), ExperimentError> {
    if out.join(rundir::ORACLE_JSON).exists() {
        return Ok(());
    }
    progress.status("recording the scripted oracle");
    let s = record_policy(config, PolicyKind::Scripted, &out.join(ORACLE_DIR))?;
    OracleRecord::new(s.episode_return, s.final_normalized_performance.into()).save(out)?;
    Ok(())
}

/// CEM scored by the simulator (`[policy.cem]`): the planner's ceiling, for runs with a
/// dream or planning variant: `RUN/cem_oracle.json` and `RUN/cem_oracle/`.
pub fn cem_oracle(
    config: &Config,
    out: &Path,
    progress: &dyn Progress,
) -> Result<(), ExperimentError> {
    if out.join(rundir::CEM_ORACLE_JSON).exists() {
        return Ok(());
    }
    let c = &config.policy.cem;
    progress.status(&format!(
        "recording the CEM dynamics oracle ({} × {} sequences of {} steps per env step)",
        c.iterations, c.population, c.horizon
    ));
    let t0 = std::time::Instant::now();
    let s = record_policy(
        config,
        PolicyKind::CemOracle,
        &out.join(rundir::CEM_ORACLE_DIR),
    )?;
    let record = rundir::CemOracleRecord {
        final_png: format!("{}/{FINAL_PNG}", rundir::CEM_ORACLE_DIR),
        gif: format!("{}/{ROLLOUT_GIF}", rundir::CEM_ORACLE_DIR),
        normalized_performance: s.final_normalized_performance.into(),
        return_: s.episode_return,
        sim_steps_per_step: c.episode_model_steps(s.steps) as f64 / s.steps.max(1) as f64,
        wall_s: t0.elapsed().as_secs_f64(),
    };
    let json = serde_json::to_string_pretty(&record)
        .map_err(|e| ExperimentError::Corrupt(out.join(rundir::CEM_ORACLE_JSON), e.to_string()))?;
    rundir::write(&out.join(rundir::CEM_ORACLE_JSON), json.as_bytes())?;
    Ok(())
}

/// Runs the best controller once more (or, given a planner, one more planned episode) and
/// keeps its final frame, GIF and parameters (or the planner's settings) in `dir`.
pub fn best_rollout(
    config: &Config,
    env_config: &EnvConfig,
    models: &Models,
    params: &[f32],
    planner: Option<Planner<'_>>,
    seed: u64,
    dir: &Path,
) -> Result<(), ExperimentError> {
    mkdir(dir)?;
    let size = config.study.video_size_px;
    let gif = GifWriter::create(dir.join(ROLLOUT_GIF), size, size, gif_delay_cs(env_config))?;
    let mut recorders = [VideoRecorder::new(Some(gif), size, VideoEvery::Step, false)];
    let episode_seed = seeds::best_rollout(seed);
    let outcome = match planner {
        Some(p) => {
            evaluate_planner(
                env_config,
                &models.perception,
                p,
                &[episode_seed],
                &mut recorders,
            )?
            .remove(0)
            .0
        }
        None => evaluate(
            env_config,
            &models.perception,
            &models.memory,
            &models.brain,
            &models.actuation,
            &[params.to_vec()],
            1,
            &[episode_seed],
            &mut recorders,
        )?
        .remove(0),
    };
    let [recorder] = recorders;
    if let Some(frame) = recorder.finish()? {
        write_png(dir.join(FINAL_PNG), &frame)?;
    }
    let mut v = json!({
        "episode_seed": episode_seed,
        "return": outcome.episode_return,
        "final_normalized_performance": outcome.final_normalized_performance,
    });
    match planner {
        Some(p) => v["planner"] = json!(p.cem),
        None => v["params"] = json!(params),
    }
    rundir::write(&dir.join(rundir::PARAMS_JSON), v.to_string().as_bytes())?;
    Ok(())
}

fn image_frame(rgb: &[u8]) -> Result<Frame, ExperimentError> {
    Ok(Frame::new(64, 64, rgb.to_vec())?)
}

/// Eight frames spread over the rollouts: originals (top row) and V's reconstructions
/// (bottom row), in `dir/reconstructions.png`.
pub fn vae_reconstructions(
    vae: &Vae,
    rollouts: &[Rollout],
    dir: &Path,
) -> Result<(), ExperimentError> {
    let images = super::models::all_images(rollouts);
    let n = images.len() / LEN;
    if n == 0 {
        return Ok(());
    }
    let picks: Vec<usize> = (0..8).map(|i| i * (n - 1) / 7).collect();
    let originals: Vec<u8> = picks
        .iter()
        .flat_map(|&i| images[i * LEN..(i + 1) * LEN].iter().copied())
        .collect();
    image_reconstructions(vae, &originals, dir)
}

/// `images` (64×64 RGB, one after another; at most 8 are shown) in the top row and V's
/// reconstructions of them in the bottom row, in `dir/reconstructions.png`.
pub fn image_reconstructions(vae: &Vae, images: &[u8], dir: &Path) -> Result<(), ExperimentError> {
    let originals = &images[..images.len().min(8 * LEN) / LEN * LEN];
    if originals.is_empty() {
        return Ok(());
    }
    let recon = vae.reconstruct_images(originals)?;
    let mut tiles = Vec::new();
    for src in [originals, &recon[..]] {
        for chunk in src.chunks(LEN) {
            tiles.push(image_frame(chunk)?.upscale_nearest(3));
        }
    }
    mkdir(dir)?;
    write_png(
        dir.join(rundir::RECONSTRUCTIONS_PNG),
        &montage(&tiles, originals.len() / LEN, 4, [255, 255, 255])?,
    )?;
    Ok(())
}

/// M's one-step predictions against the truth on a rollout, in `dir/predictions.png`: for
/// RGB, the true next frame (top) over V's decoding of M's most likely next latent (bottom);
/// for keypoints, the true (green) and predicted (magenta) keypoint meshes.
pub fn mdrnn_predictions(
    model: &Mdrnn,
    vae: Option<&Vae>,
    standardizer: &Standardizer,
    rollouts: &[Rollout],
    config: &Config,
    dir: &Path,
) -> Result<(), ExperimentError> {
    let Some(rollout) = rollouts.iter().find(|r| r.len() >= 8) else {
        return Ok(());
    };
    let episode =
        super::models::episodes(std::slice::from_ref(rollout), vae, standardizer)?.remove(0);
    let cell = model.to_cell(foldenv::ACTION_DIM)?;
    let l = cell.arch().latent_dim;
    let a = foldenv::ACTION_DIM;
    let mut state = cell.initial_state(1);
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let t_show: Vec<usize> = (0..6).map(|i| i * (episode.len() - 1) / 5).collect();
    let mut predicted: Vec<(usize, Vec<f32>)> = Vec::new();
    for t in 0..episode.len() {
        let z = &episode.states[t * l..(t + 1) * l];
        let (mix, next) = cell.step(z, &episode.actions[t * a..(t + 1) * a], &state)?;
        state = next;
        if t_show.contains(&t) {
            predicted.push((t, sample_next(&mix[0], 0.0, &mut rng)));
        }
    }
    let mut tiles = Vec::new();
    match vae {
        Some(v) => {
            for (t, _) in &predicted {
                tiles.push(
                    image_frame(&rollout.observations[t * LEN..(t + 1) * LEN])?.upscale_nearest(3),
                );
            }
            let z: Vec<f32> = predicted
                .iter()
                .flat_map(|(_, z)| z.iter().copied())
                .collect();
            for img in v.decode_latents(&z)?.chunks(LEN) {
                tiles.push(image_frame(img)?.upscale_nearest(3));
            }
        }
        None => {
            let camera = Camera::new(&config.env.render.camera)?;
            let observation = &config.env.observation;
            let grid = layout::keypoint_mesh(observation);
            let positions = |mut state: Vec<f32>| {
                standardizer.invert_in_place(&mut state);
                layout::keypoint_positions(&state, grid[0] * grid[1], observation.keypoint_origin)
                    .ok_or(ExperimentError::Config(format!(
                        "M's states have {} values, not a keypoint vector of the configured layout",
                        state.len()
                    )))
            };
            for (t, z) in &predicted {
                let truth = positions(episode.states[(t + 1) * l..(t + 2) * l].to_vec())?;
                let pred = positions(z.clone())?;
                let mut frame = Frame::filled(192, 192, [235, 235, 235]);
                draw_mesh(&mut frame, &camera, &truth, grid, [0, 160, 60]);
                draw_mesh(&mut frame, &camera, &pred, grid, [220, 0, 200]);
                tiles.push(frame);
            }
        }
    }
    let columns = predicted.len();
    mkdir(dir)?;
    write_png(
        dir.join(rundir::PREDICTIONS_PNG),
        &montage(&tiles, columns, 4, [255, 255, 255])?,
    )?;
    Ok(())
}

/// Draws the keypoint grid (`cols × rows` points, row-major, then pickers) as a mesh.
fn draw_mesh(
    frame: &mut Frame,
    camera: &Camera,
    keypoints: &[Vec3A],
    grid: [usize; 2],
    colour: [u8; 3],
) {
    let [cols, rows] = grid;
    let (w, h) = (frame.width, frame.height);
    let px = |i: usize| -> Option<(f32, f32)> {
        camera.project(keypoints[i], w, h).map(|(x, y, _)| (x, y))
    };
    for r in 0..rows {
        for c in 0..cols {
            let i = r * cols + c;
            let neighbours = [
                (c + 1 < cols).then_some(i + 1),
                (r + 1 < rows).then_some(i + cols),
            ];
            for j in neighbours.into_iter().flatten() {
                if let (Some(a), Some(b)) = (px(i), px(j)) {
                    draw_line(frame, a, b, colour);
                }
            }
        }
    }
    let points: Vec<(f32, f32)> = (0..rows * cols).filter_map(px).collect();
    render::draw_points(frame, &points, colour, 2.0);
}

fn draw_line(frame: &mut Frame, a: (f32, f32), b: (f32, f32), colour: [u8; 3]) {
    let steps = (b.0 - a.0)
        .abs()
        .max((b.1 - a.1).abs())
        .ceil()
        .clamp(1.0, 4096.0) as usize;
    for s in 0..=steps {
        let t = s as f32 / steps as f32;
        let (x, y) = (a.0 + (b.0 - a.0) * t, a.1 + (b.1 - a.1) * t);
        if x >= 0.0 && y >= 0.0 && (x as usize) < frame.width && (y as usize) < frame.height {
            let i = 3 * ((y as usize) * frame.width + x as usize);
            frame.rgb[i..i + 3].copy_from_slice(&colour);
        }
    }
}
