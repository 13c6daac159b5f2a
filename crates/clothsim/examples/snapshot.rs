//! Debug images of the cloth: a top view and a side view of the particles after resting,
//! hanging from two corners, and a scripted fold, written as PNGs.
//!
//! `cargo run -p clothsim --release --example snapshot -- [nx nz] [out_dir]`

use clothsim::fold::{FoldParams, FoldScript, PickerLayout};
use clothsim::{ClothParams, PickerCommand, Sim, SimParams};
use glam::Vec3A;
use image::{Rgb, RgbImage};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let grid = match (args.first(), args.get(1)) {
        (Some(a), Some(b)) => Some([a.parse()?, b.parse()?]),
        _ => None,
    };
    let out = args
        .get(2)
        .cloned()
        .unwrap_or_else(|| "target/snapshots".into());
    std::fs::create_dir_all(&out)?;
    let params = SimParams {
        cloth: ClothParams {
            grid,
            ..ClothParams::default()
        },
        ..SimParams::default()
    };

    // Fold.
    let mut sim = Sim::new(&params)?;
    PickerLayout::default().add_pickers(&mut sim);
    let mut script = FoldScript::new(&sim, &FoldParams::default());
    let mut min_sep = f32::MAX;
    let mut frame = 0;
    while let Some(c) = script.next_commands(&sim) {
        sim.step_frame(&c);
        min_sep = min_sep.min(sim.closest_colliding_pair_m());
        frame += 1;
        if frame % 40 == 0 {
            save(&sim, &format!("{out}/fold_{frame:04}.png"))?;
        }
    }
    println!(
        "fold: {frame} frames, min separation {:.4} m = {:.2} x collision distance {:.4}",
        min_sep,
        min_sep / sim.collision_distance_m(),
        sim.collision_distance_m()
    );
    save(&sim, &format!("{out}/fold_final.png"))?;

    // Hang from the two corners of the column-0 edge.
    let mut sim = Sim::new(&params)?;
    PickerLayout::default().add_pickers(&mut sim);
    let mut script = FoldScript::new(&sim, &FoldParams::default());
    while script.phase() < 3 {
        let c = script.next_commands(&sim).ok_or("script ended early")?;
        sim.step_frame(&c);
    }
    for _ in 0..400 {
        let c: Vec<PickerCommand> = sim
            .pickers()
            .iter()
            .map(|p| PickerCommand {
                delta_m: Vec3A::new(0.0, (0.45 - p.pos.y).clamp(-0.01, 0.01), 0.0),
                pick: true,
            })
            .collect();
        sim.step_frame(&c);
    }
    let (mean, max) = sim.stretch_strain();
    println!("hang: strain mean {mean:.4} max {max:.4}");
    save(&sim, &format!("{out}/hang.png"))?;
    Ok(())
}

/// Top view (x right, z down) left, side view (x right, y up) right; colour by column half.
fn save(sim: &Sim, path: &str) -> Result<(), Box<dyn std::error::Error>> {
    let (w, h) = (400u32, 400u32);
    let mut img = RgbImage::from_pixel(2 * w, h, Rgb([20, 20, 20]));
    let scale = 400.0 / 0.9;
    let [nx, _] = sim.grid();
    let mut draw = |x: f32, y: f32, off: u32, c: Rgb<u8>| {
        let px = (x * scale + w as f32 / 2.0) as i64;
        let py = (y * scale + h as f32 / 2.0) as i64;
        if (0..w as i64).contains(&px) && (0..h as i64).contains(&py) {
            img.put_pixel(px as u32 + off, py as u32, c);
        }
    };
    for (i, p) in sim.positions().iter().enumerate() {
        let c = if i % nx < nx / 2 {
            Rgb([255, 60, 0])
        } else {
            Rgb([230, 80, 150])
        };
        draw(p.x, p.z, 0, c);
        draw(p.x, 0.35 - 2.0 * p.y, w, c);
    }
    for p in sim.pickers() {
        for a in 0..64 {
            let t = a as f32 / 64.0 * std::f32::consts::TAU;
            let r = sim.params().picker.radius_m;
            draw(
                p.pos.x + r * t.cos(),
                p.pos.z + r * t.sin(),
                0,
                Rgb([200, 200, 200]),
            );
            draw(
                p.pos.x + r * t.cos(),
                0.35 - 2.0 * (p.pos.y + r * t.sin()),
                w,
                Rgb([200, 200, 200]),
            );
        }
    }
    let tmp = format!("{path}.tmp.png");
    img.save(&tmp)?;
    std::fs::rename(&tmp, path)?;
    Ok(())
}
