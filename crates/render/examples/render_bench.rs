//! Times the renderer: ms per frame at 64 × 64 (the observation) and 256 × 256 (videos) for
//! SoftGym's 96 × 58 cloth and a coarse 49 × 30 one, flat and crumpled, single-threaded; and
//! the GIF encoder at 256 px.
//!
//! `cargo run -p render --release --example render_bench` (all), `... --example render_bench obs [FRAMES]`
//! (only the 64 px observation at 96 × 58, for profilers).

use std::time::Instant;

use glam::Vec3A;
use render::{GifWriter, RenderParams, Renderer, Scene, SyntheticCloth};

/// Milliseconds per call of `f`: the fastest of 7 batches of `frames` calls (the machine may
/// be shared; the minimum is the least disturbed estimate).
fn time_ms(frames: usize, mut f: impl FnMut()) -> f64 {
    for _ in 0..frames.min(10) {
        f();
    }
    (0..7)
        .map(|_| {
            let start = Instant::now();
            for _ in 0..frames {
                f();
            }
            start.elapsed().as_secs_f64() * 1e3 / frames as f64
        })
        .fold(f64::INFINITY, f64::min)
}

/// The pickers of every benchmark scene: above the A side of the cloth.
const PICKERS: [Vec3A; 2] = [Vec3A::new(-0.3, 0.1, -0.1), Vec3A::new(-0.3, 0.1, 0.1)];

/// A scene of `cloth` at `positions` (its positions, computed once by the caller) with the
/// two pickers.
fn bench_scene<'a>(cloth: &SyntheticCloth, positions: &'a [Vec3A]) -> Scene<'a> {
    cloth.scene(positions, &PICKERS)
}

fn main() -> Result<(), render::RenderError> {
    let mut renderer = Renderer::new(&RenderParams::default())?;
    if std::env::args().nth(1).as_deref() == Some("obs") {
        // Only the 64 px observation of the 96 × 58 cloth, for profilers and counters.
        let cloth = SyntheticCloth::default();
        let p = cloth.positions();
        let scene = bench_scene(&cloth, &p);
        let frames = std::env::args()
            .nth(2)
            .and_then(|s| s.parse().ok())
            .unwrap_or(1000);
        let ms = time_ms(frames, || {
            std::hint::black_box(renderer.render(&scene));
        });
        println!("96x58 flat 64px: {ms:.3} ms/frame");
        return Ok(());
    }
    println!(
        "{:<10} {:<10} {:>10} {:>10}",
        "cloth", "shape", "64px ms", "256px ms"
    );
    for (nx, nz) in [(96, 58), (49, 30)] {
        for (shape, cloth) in [
            ("flat", SyntheticCloth::flat(nx, nz)),
            (
                "crumpled",
                SyntheticCloth {
                    crumple_m: 0.02,
                    fold: 0.6,
                    ..SyntheticCloth::flat(nx, nz)
                },
            ),
        ] {
            let p = cloth.positions();
            let scene = bench_scene(&cloth, &p);
            let small = time_ms(300, || {
                std::hint::black_box(renderer.render(&scene));
            });
            let big = time_ms(30, || {
                std::hint::black_box(renderer.render_size(&scene, 256, 256).ok());
            });
            println!(
                "{:<10} {:<10} {:>10.3} {:>10.3}",
                format!("{nx}x{nz}"),
                shape,
                small,
                big
            );
        }
    }

    let cloth = SyntheticCloth::default();
    let p = cloth.positions();
    let scene = bench_scene(&cloth, &p);
    let t720 = time_ms(3, || {
        std::hint::black_box(renderer.render_size(&scene, 720, 720).ok());
    });
    println!("96x58 flat at 720px: {t720:.2} ms/frame");

    let path = std::env::temp_dir().join(format!("render-bench-{}.gif", std::process::id()));
    let mut gif = GifWriter::create(&path, 256, 256, 4)?;
    let frames = 50;
    let start = Instant::now();
    for k in 0..frames {
        let cloth = SyntheticCloth {
            fold: k as f32 / frames as f32,
            ..SyntheticCloth::default()
        };
        let p = cloth.positions();
        let scene = bench_scene(&cloth, &p);
        gif.push(&renderer.render_frame_size(&scene, 256, 256)?)?;
    }
    gif.finish()?;
    let ms = start.elapsed().as_secs_f64() * 1e3 / frames as f64;
    println!("GIF 256px (render + quantise + encode): {ms:.2} ms/frame");
    let _ = std::fs::remove_file(&path);
    Ok(())
}
