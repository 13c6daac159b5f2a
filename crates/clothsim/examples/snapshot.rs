//! Debug images of the cloth: a top view and a side view of the particles after resting,
//! hanging from two corners, and a scripted fold, written as PNGs.
//!
//! `cargo run -p clothsim --release --example snapshot -- [nx nz] [out_dir] [key=value..]`
//! (overrides: substeps, iterations, block_rows, tether_slack, tethers).

use clothsim::fold::{FoldParams, FoldScript, PickerLayout};
use clothsim::{Aabb, ClothParams, PickerCommand, Sim, SimParams};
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
    let mut params = SimParams {
        cloth: ClothParams {
            grid,
            ..ClothParams::default()
        },
        ..SimParams::default()
    };
    let mut fold = FoldParams::default();
    for kv in args.iter().skip(3) {
        let (key, value) = kv.split_once('=').ok_or("expected key=value")?;
        let s = &mut params.solver;
        match key {
            "release_drop_m" => fold.release_drop_m = value.parse()?,
            "carry_inset_m" => fold.carry_inset_m = value.parse()?,
            "arc_height_factor" => fold.arc_height_factor = value.parse()?,
            "substeps" => s.substeps = value.parse()?,
            "iterations" => s.iterations = value.parse()?,
            "block_rows" => s.block_rows = value.parse()?,
            "tether_slack" => s.tether_slack = value.parse()?,
            "tethers" => s.tethers = value.parse()?,
            _ => return Err(format!("unknown solver override {key}").into()),
        }
    }

    // Fold.
    let mut sim = Sim::new(&params)?;
    PickerLayout::default().add_pickers(&mut sim);
    let mut script = FoldScript::new(&sim, &fold);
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

    // Hang from the two corners of the row-0 edge, lifted clear of the floor.
    let mut sim = Sim::new(&params)?;
    let [nx, _] = sim.grid();
    let p = sim.initial_positions().to_vec();
    let bounds = Aabb {
        min: Vec3A::new(-1.0, 0.0, -1.0),
        max: Vec3A::new(1.0, 0.7, 1.0),
    };
    let above = sim.params().picker.radius_m + sim.particle_radius_m() + 0.002;
    for corner in [p[0], p[nx - 1]] {
        sim.add_picker(corner + Vec3A::new(0.0, above, 0.0), bounds);
    }
    for _ in 0..400 {
        let c: Vec<PickerCommand> = sim
            .pickers()
            .iter()
            .map(|p| PickerCommand {
                delta_m: Vec3A::new(0.0, (0.6 - p.pos.y).clamp(-0.01, 0.01), 0.0),
                pick: true,
            })
            .collect();
        sim.step_frame(&c);
    }
    let (mean, max) = sim.stretch_strain();
    let pos = sim.positions();
    let [sx, sz] = sim.spacing_m();
    let nz = pos.len() / nx;
    let mut worst = (0.0f32, 0, 0);
    for r in 0..nz {
        for c in 0..nx {
            let i = r * nx + c;
            let e = [
                (c + 1 < nx).then(|| pos[i].distance(pos[i + 1]) / sx - 1.0),
                (r + 1 < nz).then(|| pos[i].distance(pos[i + nx]) / sz - 1.0),
            ];
            for e in e.into_iter().flatten() {
                if e > worst.0 {
                    worst = (e, r, c);
                }
            }
        }
    }
    println!(
        "hang: strain mean {mean:.4} max {max:.4} (at row {}, column {})",
        worst.1, worst.2
    );
    save(&sim, &format!("{out}/hang.png"))?;
    Ok(())
}

/// Top view (x right, z down) left, side view (x right, y up, floor at the bottom) right,
/// 0.9 m across; A half (columns < nx / 2) orange, B half pink, pickers grey.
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
        draw(p.x, 0.3 - p.y, w, c);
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
                0.3 - (p.pos.y + r * t.sin()),
                w,
                Rgb([200, 200, 200]),
            );
        }
    }
    let mut png = std::io::Cursor::new(Vec::new());
    img.write_to(&mut png, image::ImageFormat::Png)?;
    atomicio::write(path, png.into_inner())?;
    Ok(())
}
