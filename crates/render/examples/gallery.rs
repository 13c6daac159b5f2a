//! Renders the synthetic cloth flat, half-folded and folded at 64 and 256 px, with pickers and
//! keypoint overlays, and writes the PNGs plus a montage and a short GIF.
//!
//! `cargo run -p render --release --example gallery [OUT_DIR]` (default `target/render-gallery`).

use std::path::PathBuf;

use glam::Vec3A;
use render::{
    Frame, GifWriter, RenderError, RenderParams, Renderer, SyntheticCloth, draw_world_points,
    montage, write_png,
};

fn keypoints(cloth: &SyntheticCloth, positions: &[Vec3A]) -> Vec<Vec3A> {
    // The study's 6 × 4 evenly spaced keypoints, corners included.
    let mut out = Vec::new();
    for j in 0..4 {
        for i in 0..6 {
            let col = i * (cloth.nx - 1) / 5;
            let row = j * (cloth.nz - 1) / 3;
            out.push(positions[row * cloth.nx + col]);
        }
    }
    out
}

fn main() -> Result<(), RenderError> {
    let out_dir = PathBuf::from(
        std::env::args()
            .nth(1)
            .unwrap_or("target/render-gallery".into()),
    );
    std::fs::create_dir_all(&out_dir).map_err(|source| RenderError::Io {
        path: out_dir.clone(),
        source,
    })?;
    let mut renderer = Renderer::new(&RenderParams::default())?;
    let shapes = [
        ("flat", 0.0),
        ("half", 0.4),
        ("leaning", 0.7),
        ("folded", 1.0),
    ];
    let mut big = Vec::new();
    let mut small = Vec::new();
    for (name, fold) in shapes {
        let cloth = SyntheticCloth {
            fold,
            ..SyntheticCloth::default()
        };
        let p = cloth.positions();
        // Pickers: at the reset pose for the flat cloth, at the lifted corners otherwise.
        let pickers = if fold == 0.0 {
            [Vec3A::new(-0.3, 0.1, -0.1), Vec3A::new(-0.3, 0.1, 0.1)]
        } else {
            let lift = Vec3A::new(0.0, 0.05, 0.0);
            [p[0] + lift, p[(cloth.nz - 1) * cloth.nx] + lift]
        };
        let scene = cloth.scene(&p, &pickers);
        let f64 = renderer.render_frame(&scene);
        write_png(out_dir.join(format!("{name}_64.png")), &f64)?;
        let f256 = renderer.render_frame_size(&scene, 256, 256)?;
        write_png(out_dir.join(format!("{name}_256.png")), &f256)?;
        let mut overlay = f256.clone();
        draw_world_points(
            &mut overlay,
            renderer.camera(),
            &keypoints(&cloth, &p),
            [40, 200, 255],
            3.0,
        );
        write_png(out_dir.join(format!("{name}_256_keypoints.png")), &overlay)?;
        small.push(f64.upscale_nearest(4));
        big.push(f256);
    }
    let mut all: Vec<Frame> = big;
    all.extend(small);
    let m = montage(&all, shapes.len(), 4, [255, 255, 255])?;
    let path = out_dir.join("montage.png");
    write_png(&path, &m)?;
    println!("wrote {}", path.display());

    let rotated = SyntheticCloth {
        rotation_y_rad: 30f32.to_radians(),
        ..SyntheticCloth::default()
    };
    let p = rotated.positions();
    let scene = rotated.scene(&p, &[]);
    write_png(
        out_dir.join("rotated_256.png"),
        &renderer.render_frame_size(&scene, 256, 256)?,
    )?;
    let big720 = renderer.render_frame_size(&scene, 720, 720)?;
    write_png(out_dir.join("rotated_720.png"), &big720)?;

    let gif_path = out_dir.join("fold.gif");
    let mut gif = GifWriter::create(&gif_path, 256, 256, 4)?;
    for k in 0..=40 {
        let cloth = SyntheticCloth {
            fold: k as f32 / 40.0,
            ..SyntheticCloth::default()
        };
        let p = cloth.positions();
        let scene = cloth.scene(&p, &[]);
        gif.push(&renderer.render_frame_size(&scene, 256, 256)?)?;
    }
    println!("wrote {}", gif.finish()?.display());
    Ok(())
}
