//! Write/read speed and file size of one typical rollout (T = 100, 64 × 64 × 3 images,
//! A = 8, K = 78), for several deflate levels and for two kinds of image content:
//! `scene` (flat-shaded floor/cloth/pickers like the renderer's frames) and `noise` (random
//! bytes, the incompressible worst case).
//!
//! `cargo run -p dataset --release --example npz_bench [OUT_DIR]` — keeps the files in
//! OUT_DIR (default: a temporary directory) so that they can be inspected, e.g. with numpy.

use std::path::PathBuf;
use std::time::Instant;

use dataset::{NpzOptions, Rollout};

const T: usize = 100;
const HW: usize = 64;
const A: usize = 8;
const K: usize = 78;
const REPEATS: usize = 20;

/// A frame resembling the renderer's: black sky, grey checker floor, an orange
/// quadrilateral cloth that slides with `t`, two grey pickers, soft edges.
fn scene_frame(t: usize) -> Vec<u8> {
    let mut img = vec![0u8; HW * HW * 3];
    let shift = t as f32 * 0.2;
    for y in 0..HW {
        for x in 0..HW {
            let (fx, fy) = (x as f32, y as f32);
            let mut rgb = if y < 14 {
                [0.0, 0.0, 0.0]
            } else {
                let checker = ((x / 8 + y / 8) % 2) as f32 * 0.03;
                let shade = 0.75 + 0.1 * fy / HW as f32 + checker;
                [shade, shade, shade]
            };
            // Cloth: a trapezoid (perspective), anti-aliased left/right edges.
            let half_width = 12.0 + 0.25 * (fy - 20.0);
            let cx = 32.0 + shift * 0.3;
            if (22.0..52.0).contains(&fy) {
                let cover = (half_width - (fx - cx).abs()).clamp(0.0, 1.0);
                let light = 0.8 + 0.2 * ((fx + fy) * 0.05).sin();
                let cloth = [1.0 * light, 0.17 * light, 0.0];
                for c in 0..3 {
                    rgb[c] = rgb[c] * (1.0 - cover) + cloth[c] * cover;
                }
            }
            // Pickers.
            for px in [20.0 + shift, 44.0 - shift * 0.5] {
                let d = ((fx - px).powi(2) + (fy - 18.0).powi(2)).sqrt();
                let cover = (3.5 - d).clamp(0.0, 1.0);
                for v in &mut rgb {
                    *v = *v * (1.0 - cover) + 0.85 * cover;
                }
            }
            for c in 0..3 {
                img[(y * HW + x) * 3 + c] = (rgb[c].powf(1.0 / 2.2) * 255.0).round() as u8;
            }
        }
    }
    img
}

fn rollout(images: &str) -> Rollout {
    let mut state = 0x2545_f491_4f6c_dd1du64;
    let mut next = move || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        state
    };
    let observations: Vec<u8> = match images {
        "scene" => (0..T).flat_map(scene_frame).collect(),
        _ => (0..T * HW * HW * 3).map(|_| next() as u8).collect(),
    };
    let mut floats = |n: usize| -> Vec<f32> {
        (0..n)
            .map(|_| (next() >> 40) as f32 / (1u64 << 24) as f32 * 2.0 - 1.0)
            .collect()
    };
    Rollout {
        initial_observation: observations[..HW * HW * 3].to_vec(),
        observations,
        image_hw: [HW, HW],
        actions: floats(T * A),
        action_dim: A,
        rewards: floats(T),
        terminals: (0..T).map(|t| t == T - 1).collect(),
        keypoints: floats(T * K),
        initial_keypoints: floats(K),
        keypoint_dim: K,
        performance: floats(T),
        normalized_performance: floats(T),
        ..Rollout::default()
    }
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let tmp = tempfile_dir();
    let out = std::env::args().nth(1).map(PathBuf::from).unwrap_or(tmp);
    std::fs::create_dir_all(&out)?;
    println!(
        "T={T}, {HW}x{HW}x3 images, A={A}, K={K}; mean of {REPEATS} runs; write includes fsync"
    );
    println!(
        "{:<6} {:<12} {:>10} {:>10} {:>10} {:>10}",
        "images", "codec", "size KiB", "ratio", "write ms", "read ms"
    );
    for images in ["scene", "noise"] {
        let r = rollout(images);
        let raw_bytes = r.observations.len()
            + r.initial_observation.len()
            + 4 * (r.actions.len() + r.rewards.len() + r.keypoints.len())
            + 4 * (r.initial_keypoints.len()
                + r.performance.len()
                + r.normalized_performance.len())
            + r.terminals.len();
        for (codec, options) in [
            (
                "stored",
                NpzOptions {
                    compress: false,
                    deflate_level: 0,
                },
            ),
            (
                "deflate-1",
                NpzOptions {
                    compress: true,
                    deflate_level: 1,
                },
            ),
            (
                "deflate-6",
                NpzOptions {
                    compress: true,
                    deflate_level: 6,
                },
            ),
            (
                "deflate-9",
                NpzOptions {
                    compress: true,
                    deflate_level: 9,
                },
            ),
        ] {
            let path = out.join(format!("{images}_{codec}.npz"));
            let start = Instant::now();
            for _ in 0..REPEATS {
                r.write_npz_with(&path, &options)?;
            }
            let write_ms = start.elapsed().as_secs_f64() * 1e3 / REPEATS as f64;
            let start = Instant::now();
            for _ in 0..REPEATS {
                let back = Rollout::read_npz(&path)?;
                assert_eq!(back.observations.len(), r.observations.len());
            }
            let read_ms = start.elapsed().as_secs_f64() * 1e3 / REPEATS as f64;
            let size = std::fs::metadata(&path)?.len() as f64;
            println!(
                "{images:<6} {codec:<12} {:>10.1} {:>10.2} {write_ms:>10.2} {read_ms:>10.2}",
                size / 1024.0,
                raw_bytes as f64 / size
            );
        }
    }
    println!("files in {}", out.display());
    Ok(())
}

fn tempfile_dir() -> PathBuf {
    std::env::temp_dir().join(format!("clothwm_npz_bench_{}", std::process::id()))
}
