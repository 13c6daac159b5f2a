//! A plausible fake run directory, for testing the report and looking at it without running
//! the study (the tests and the `synthetic_report` example share this file): every file of the run-directory contract, with learning curves shaped like the
//! study's (keypoints above pixels, the RNN making little difference), held-out evaluations
//! after every iteration (held-out scores below the training ones), and small drawn images.

use std::path::Path;

use image::{Rgb, RgbImage};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use report::ReportError;
use report::io::png_bytes;
use runformat::rundir::{EvalController, EvalRecord, append_eval, write as write_atomic};
use runformat::stats::mean_ci95;
use runformat::variants::{STUDY_VARIANTS, VARIANTS, by_id as variant_info};

/// What the fake run contains. Defaults: all seven variants, seeds 0 and 1, 3 iterations of
/// 10 generations, 6 candidates of 4 rollouts of 100 steps, 300 random rollouts up front,
/// held-out evaluations on 3 cloth variations, a finished run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SyntheticSpec {
    /// Variant ids to write.
    pub variants: Vec<String>,
    /// Seeds to write.
    pub seeds: Vec<u64>,
    /// Iterations (loops) per variant.
    pub iterations: u32,
    /// CMA-ES generations per iteration.
    pub generations_per_iteration: u32,
    /// Candidates per generation.
    pub population: u32,
    /// Rollouts per candidate.
    pub rollouts_per_candidate: u32,
    /// Env steps per rollout.
    pub horizon_steps: u32,
    /// Random rollouts collected before training (variants that train V or M).
    pub random_rollouts: u32,
    /// Whether to write `oracle.json` and its images.
    pub oracle: bool,
    /// Held-out cloth variations per evaluation; 0 writes no `eval.jsonl`.
    pub heldout_variations: u32,
    /// Whether `run.json` has a finish time (one hour after the start).
    pub finished: bool,
}

impl Default for SyntheticSpec {
    fn default() -> Self {
        Self {
            // The study's seven: the synthetic records are CMA-ES generations in the real env.
            variants: VARIANTS[..STUDY_VARIANTS]
                .iter()
                .map(|v| v.id.to_string())
                .collect(),
            seeds: vec![0, 1],
            iterations: 3,
            generations_per_iteration: 10,
            population: 6,
            rollouts_per_candidate: 4,
            horizon_steps: 100,
            random_rollouts: 300,
            oracle: true,
            heldout_variations: 3,
            finished: true,
        }
    }
}

/// Performance model of a fake variant: asymptote, rate per generation, controller size.
fn model(id: &str) -> (f64, f64, u64) {
    match id {
        "kp-wm" => (0.62, 0.12, 2_680),
        "kp-rnn-untrained" => (0.60, 0.11, 2_680),
        "kp-only" => (0.57, 0.15, 632),
        "rgb-wm" => (0.40, 0.09, 2_312),
        "rgb-rnn-untrained" => (0.38, 0.09, 2_312),
        "vae-only" => (0.36, 0.10, 264),
        _ => (0.18, 0.06, 3_352),
    }
}

/// Return of a rollout with normalised performance `p` (a linear map, like the task's).
fn return_of(p: f64) -> f64 {
    -60.0 + 55.0 * p
}

/// Writes the default synthetic run (all seven variants, seeds 0 and 1) into `dir`; `seed`
/// drives all the noise, so the same seed gives the same files.
pub fn write_synthetic_run(dir: &Path, seed: u64) -> Result<(), ReportError> {
    write_synthetic_run_with(dir, seed, &SyntheticSpec::default())
}

/// Writes a synthetic run as described by `spec`.
pub fn write_synthetic_run_with(
    dir: &Path,
    seed: u64,
    spec: &SyntheticSpec,
) -> Result<(), ReportError> {
    let run = serde_json::json!({
        "clothwm_version": "0.1.0",
        "preset": "synthetic",
        "variants": spec.variants,
        "seeds": spec.seeds,
        "config_toml": "# synthetic run written by the report's tests\n",
        "started_unix_s": 1.8e9,
        "finished_unix_s": if spec.finished { Some(1.8e9 + 3600.0) } else { None },
    });
    write_atomic(&dir.join("run.json"), run.to_string().as_bytes())?;
    if spec.oracle {
        let oracle = serde_json::json!({
            "return": return_of(0.88),
            "normalized_performance": 0.88,
            "final_png": "oracle/final.png",
            "gif": "oracle/rollout.gif",
        });
        write_atomic(&dir.join("oracle.json"), oracle.to_string().as_bytes())?;
        write_png(
            &dir.join("oracle/final.png"),
            &cloth_frame(256, 0.88, (90, 90, 90)),
        )?;
        write_gif(&dir.join("oracle/rollout.gif"), 0.88, (90, 90, 90))?;
    }
    for (vi, id) in spec.variants.iter().enumerate() {
        for &s in &spec.seeds {
            let mut rng = ChaCha8Rng::seed_from_u64(seed ^ ((vi as u64) << 32) ^ s);
            write_seed(dir, id, s, spec, &mut rng)?;
        }
    }
    Ok(())
}

fn write_seed(
    dir: &Path,
    id: &str,
    seed: u64,
    spec: &SyntheticSpec,
    rng: &mut ChaCha8Rng,
) -> Result<(), ReportError> {
    let (asymptote, rate, params) = model(id);
    let asymptote = asymptote + rng.random_range(-0.04..0.04);
    let iterative = matches!(
        id,
        "kp-wm" | "rgb-wm" | "kp-rnn-untrained" | "rgb-rnn-untrained"
    );
    let needs_random = iterative || id == "vae-only";
    let rgb = !id.starts_with("kp");
    let steps_per_gen =
        u64::from(spec.population * spec.rollouts_per_candidate * spec.horizon_steps);
    let mut env_steps = if needs_random {
        u64::from(spec.random_rollouts * spec.horizon_steps)
    } else {
        0
    };
    let mut wall_s = if needs_random { 30.0 } else { 0.0 };
    let (mut best_ret, mut best_norm) = (f64::NEG_INFINITY, f64::NEG_INFINITY);
    let mut lines = String::new();
    let mut evals = Vec::new();
    // The evaluations draw from their own stream, so the metrics do not depend on them.
    let mut eval_rng = rng.clone();
    eval_rng.set_stream(1);
    let mut g_total = 0u32;
    for it in 0..spec.iterations {
        if iterative || (it == 0 && id == "vae-only") {
            wall_s += if rgb { 40.0 } else { 15.0 };
        }
        for g in 0..spec.generations_per_iteration {
            let level = asymptote * (1.0 - (-rate * f64::from(g_total + 1)).exp());
            let perfs: Vec<f64> = (0..spec.population)
                .map(|_| level * rng.random_range(0.55..1.05) + rng.random_range(-0.03..0.03))
                .collect();
            let returns: Vec<f64> = perfs
                .iter()
                .map(|&p| return_of(p) + rng.random_range(-1.5..1.5))
                .collect();
            let (bi, &gen_best) = returns
                .iter()
                .enumerate()
                .max_by(|a, b| a.1.total_cmp(b.1))
                .unwrap_or((0, &f64::NAN));
            best_ret = best_ret.max(gen_best);
            best_norm = best_norm.max(perfs[bi]);
            let ci = mean_ci95(&returns);
            env_steps += steps_per_gen;
            wall_s += if rgb { 6.0 } else { 2.5 } * rng.random_range(0.9..1.1);
            let rec = serde_json::json!({
                "variant": id, "seed": seed, "iteration": it, "generation": g,
                "candidate_returns": returns,
                "mean_return": ci.map_or(f64::NAN, |c| c.mean),
                "ci95_low": ci.map_or(f64::NAN, |c| c.low),
                "ci95_high": ci.map_or(f64::NAN, |c| c.high),
                "best_return": gen_best,
                "best_so_far_return": best_ret,
                "best_normalized_performance": perfs[bi],
                "best_so_far_normalized_performance": best_norm,
                "env_steps": env_steps,
                "wall_s": wall_s,
                "param_count": params,
            });
            lines.push_str(&rec.to_string());
            lines.push('\n');
            g_total += 1;
        }
        if spec.heldout_variations > 0 {
            let level = asymptote * (1.0 - (-rate * f64::from(g_total)).exp());
            for (controller, centre) in [
                (EvalController::Best, best_norm * 0.8),
                (EvalController::Mean, level * 0.75),
            ] {
                evals.push(eval_record(
                    id,
                    seed,
                    (u64::from(it), u64::from(g_total), env_steps),
                    controller,
                    centre,
                    spec.heldout_variations,
                    &mut eval_rng,
                ));
            }
        }
    }
    let sdir = dir.join(id).join(format!("seed-{seed}"));
    write_atomic(&sdir.join("metrics.jsonl"), lines.as_bytes())?;
    for e in &evals {
        append_eval(&sdir, e)?;
    }
    let colour = variant_info(id).map_or((128, 128, 128), |v| v.rgb);
    write_png(
        &sdir.join("best/final.png"),
        &cloth_frame(256, best_norm, colour),
    )?;
    write_gif(&sdir.join("best/rollout.gif"), best_norm, colour)?;
    if matches!(id, "rgb-wm" | "rgb-rnn-untrained" | "vae-only") {
        write_png(
            &sdir.join("vae/reconstructions.png"),
            &strip(2, colour, rng),
        )?;
    }
    if matches!(id, "kp-wm" | "rgb-wm") {
        write_png(&sdir.join("mdrnn/predictions.png"), &strip(3, colour, rng))?;
    }
    Ok(())
}

/// One evaluation: `centre` ± noise on each of `k` held-out cloths, the training start state
/// a little above the centre. `at` is (iteration, generations, env steps).
fn eval_record(
    id: &str,
    seed: u64,
    at: (u64, u64, u64),
    controller: EvalController,
    centre: f64,
    k: u32,
    rng: &mut ChaCha8Rng,
) -> EvalRecord {
    let perfs: Vec<f64> = (0..k)
        .map(|_| centre + rng.random_range(-0.08..0.08))
        .collect();
    let train_start = centre * 1.2 + rng.random_range(-0.02..0.02);
    EvalRecord {
        variant: id.to_string(),
        seed,
        iteration: at.0,
        generations: at.1,
        env_steps: at.2,
        controller,
        train_start_return: return_of(train_start),
        train_start_normalized_performance: train_start,
        heldout_returns: perfs.iter().map(|&p| return_of(p)).collect(),
        heldout_normalized_performance: perfs.iter().sum::<f64>() / f64::from(k),
        heldout_normalized_performances: perfs,
    }
}

/// A top view of a cloth folded by `fold` (0 flat, 1 folded in half): a light table, the cloth
/// rectangle whose far half is folded over the near half.
fn cloth_frame(size: u32, fold: f64, colour: (u8, u8, u8)) -> RgbImage {
    let fold = fold.clamp(0.0, 1.0);
    let mut img = RgbImage::from_pixel(size, size, Rgb([232, 228, 218]));
    let s = f64::from(size);
    let (x0, x1) = (0.2 * s, 0.8 * s);
    let (y0, y1) = (0.2 * s, 0.8 * s);
    let top = y0 + fold * 0.5 * (y1 - y0);
    let base = Rgb([colour.0, colour.1, colour.2]);
    let dark = Rgb([
        (f64::from(colour.0) * 0.7) as u8,
        (f64::from(colour.1) * 0.7) as u8,
        (f64::from(colour.2) * 0.7) as u8,
    ]);
    // The flap (the far half, lifted and laid over the near half) is drawn darker.
    let flap_end = top + fold * 0.5 * (y1 - y0);
    for (x, y, px) in img.enumerate_pixels_mut() {
        let (fx, fy) = (f64::from(x) + 0.5, f64::from(y) + 0.5);
        if fx >= x0 && fx < x1 && fy >= top && fy < y1 {
            *px = if fy < flap_end { dark } else { base };
        }
    }
    img
}

fn write_png(path: &Path, img: &RgbImage) -> Result<(), ReportError> {
    let bytes = png_bytes(img).map_err(|message| ReportError::Figure {
        name: path.display().to_string(),
        message,
    })?;
    Ok(write_atomic(path, &bytes)?)
}

/// An 8-frame 64 px GIF folding the cloth from flat to `fold`.
fn write_gif(path: &Path, fold: f64, colour: (u8, u8, u8)) -> Result<(), ReportError> {
    let err = |e: gif::EncodingError| ReportError::Figure {
        name: path.display().to_string(),
        message: e.to_string(),
    };
    let mut bytes = Vec::new();
    {
        let mut enc = gif::Encoder::new(&mut bytes, 64, 64, &[]).map_err(err)?;
        enc.set_repeat(gif::Repeat::Infinite).map_err(err)?;
        for k in 0..8 {
            let frame_img = cloth_frame(64, fold * f64::from(k) / 7.0, colour);
            let mut frame = gif::Frame::from_rgb(64, 64, frame_img.as_raw());
            frame.delay = 12;
            enc.write_frame(&frame).map_err(err)?;
        }
    }
    Ok(write_atomic(path, &bytes)?)
}

/// Rows × 4 tiles of 64 px: row 0 "ground truth" frames, later rows noisier copies.
fn strip(rows: u32, colour: (u8, u8, u8), rng: &mut ChaCha8Rng) -> RgbImage {
    let mut img = RgbImage::new(4 * 64, rows * 64);
    for r in 0..rows {
        for c in 0..4 {
            let tile = cloth_frame(64, f64::from(c) / 3.0, colour);
            for (x, y, px) in tile.enumerate_pixels() {
                let noise = if r == 0 {
                    0
                } else {
                    rng.random_range(0..(24 * r as i32)) - 12 * r as i32
                };
                let shift = |v: u8| (i32::from(v) + noise).clamp(0, 255) as u8;
                img.put_pixel(
                    c * 64 + x,
                    r * 64 + y,
                    Rgb([shift(px[0]), shift(px[1]), shift(px[2])]),
                );
            }
        }
    }
    img
}
