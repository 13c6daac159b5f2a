//! Whole-renderer tests: footprint, colours, pickers, determinism, anti-aliasing.

use glam::Vec3A;

use crate::{Camera, RenderParams, Renderer, Scene, Surface, SyntheticCloth};

fn render(params: &RenderParams, cloth: &SyntheticCloth, pickers: &[Vec3A]) -> (Vec<u8>, Renderer) {
    let positions = cloth.positions();
    let scene = cloth.scene(&positions, pickers);
    let mut r = Renderer::new(params).unwrap();
    let rgb = r.render(&scene).to_vec();
    (rgb, r)
}

/// Pixel centres inside the convex polygon `poly` (given in order, either winding).
fn polygon_mask(poly: &[(f32, f32)], w: usize, h: usize) -> Vec<bool> {
    let mut out = vec![false; w * h];
    for (k, m) in out.iter_mut().enumerate() {
        let (px, py) = ((k % w) as f32 + 0.5, (k / w) as f32 + 0.5);
        let signs: Vec<f32> = (0..poly.len())
            .map(|i| {
                let (a, b) = (poly[i], poly[(i + 1) % poly.len()]);
                (b.0 - a.0) * (py - a.1) - (b.1 - a.1) * (px - a.0)
            })
            .collect();
        *m = signs.iter().all(|&s| s >= 0.0) || signs.iter().all(|&s| s <= 0.0);
    }
    out
}

fn iou(a: &[bool], b: &[bool]) -> f32 {
    let inter = a.iter().zip(b).filter(|(x, y)| **x && **y).count();
    let union = a.iter().zip(b).filter(|(x, y)| **x || **y).count();
    inter as f32 / union.max(1) as f32
}

fn corners_px(cloth: &SyntheticCloth, cam: &Camera, w: usize, h: usize) -> Vec<(f32, f32)> {
    let p = cloth.positions();
    let (nx, nz) = (cloth.nx, cloth.nz);
    [0, nx - 1, nx * nz - 1, nx * (nz - 1)]
        .iter()
        .map(|&i| {
            let (x, y, _) = cam.project(p[i], w, h).unwrap();
            (x, y)
        })
        .collect()
}

#[test]
fn footprint_matches_projected_corners() {
    for (size, rotation_deg, nx, nz) in [
        (64, 0.0f32, 49, 30),
        (64, 30.0, 96, 58),
        (128, -40.0, 49, 30),
    ] {
        let params = RenderParams {
            width: size,
            height: size,
            ..RenderParams::default()
        };
        let cloth = SyntheticCloth {
            rotation_y_rad: rotation_deg.to_radians(),
            ..SyntheticCloth::flat(nx, nz)
        };
        let (_, r) = render(&params, &cloth, &[]);
        let mask: Vec<bool> = r
            .coverage(Surface::is_cloth)
            .iter()
            .map(|&c| c >= 0.5)
            .collect();
        let poly = polygon_mask(&corners_px(&cloth, r.camera(), size, size), size, size);
        let score = iou(&mask, &poly);
        let area = poly.iter().filter(|&&m| m).count();
        assert!(
            area > size * size / 10,
            "cloth covers a good part of the image: {area}"
        );
        assert!(
            score >= 0.95,
            "IoU {score} at {size}px, rotation {rotation_deg}°"
        );
    }
}

#[test]
fn cloth_fills_middle_of_image_width() {
    let (_, r) = render(&RenderParams::default(), &SyntheticCloth::flat(49, 30), &[]);
    let cov = r.coverage(Surface::is_cloth);
    let centre_row: Vec<f32> = cov[32 * 64..33 * 64].to_vec();
    let covered = centre_row.iter().filter(|&&c| c >= 0.5).count();
    // 0.6 m at 1.16 m depth with a 45° fov: 0.6 / (2 · 1.16 · tan 22.5°) = 62% of the width.
    assert!(
        (36..=44).contains(&covered),
        "cloth spans {covered} of 64 px"
    );
}

#[derive(Default, Debug)]
struct Counts {
    orange: usize,
    pink: usize,
    grey: usize,
}

fn classify(rgb: &[u8]) -> Counts {
    let mut c = Counts::default();
    for p in rgb.chunks(3) {
        let (r, g, b) = (p[0] as i32, p[1] as i32, p[2] as i32);
        if r > 170 && g < 110 && b < 60 {
            c.orange += 1;
        } else if r > 150 && b > 100 && g < 130 && r > g + 60 {
            c.pink += 1;
        } else if (r - g).abs() < 12 && (g - b).abs() < 12 && r > 120 {
            c.grey += 1;
        }
    }
    c
}

/// Pixels of the last frame at least half covered by cloth.
fn cloth_pixels(r: &Renderer) -> usize {
    r.coverage(Surface::is_cloth)
        .iter()
        .filter(|&&v| v >= 0.5)
        .count()
}

#[test]
fn flat_cloth_is_orange_with_pink_band() {
    let params = RenderParams::default();
    let (rgb, r) = render(&params, &SyntheticCloth::flat(96, 58), &[]);
    let c = classify(&rgb);
    let cloth_px = cloth_pixels(&r);
    assert!(
        c.orange as f32 > 0.8 * cloth_px as f32,
        "{c:?} of {cloth_px}"
    );
    // The band is 5 of 95 cells: about 5% of the cloth, plus its blended edges.
    assert!(
        c.pink > 0 && (c.pink as f32) < 0.12 * cloth_px as f32,
        "{c:?}"
    );
    assert!(c.grey > 64 * 64 / 3, "floor visible: {c:?}");
    let ids = r.surfaces();
    assert!(!ids.contains(&Surface::ClothBack) && !ids.contains(&Surface::ClothBackBand));
    assert!(ids.contains(&Surface::ClothFrontBand));
    // The band sits in the left part of the cloth (columns 11..16 of 96, at −x).
    let band_cov = r.coverage(|s| s == Surface::ClothFrontBand);
    let (mut sum, mut n) = (0.0, 0.0);
    for (k, &v) in band_cov.iter().enumerate() {
        sum += v * (k % 64) as f32;
        n += v;
    }
    let mean_x = sum / n;
    assert!(
        mean_x > 14.0 && mean_x < 24.0,
        "band centre at x = {mean_x}"
    );
}

#[test]
fn fold_shows_both_sides() {
    let params = RenderParams::default();
    let folded = SyntheticCloth {
        fold: 1.0,
        ..SyntheticCloth::flat(96, 58)
    };
    let (rgb, r) = render(&params, &folded, &[]);
    let c = classify(&rgb);
    let cloth_px = cloth_pixels(&r);
    assert!(
        c.pink as f32 > 0.6 * cloth_px as f32,
        "top layer shows its back: {c:?} of {cloth_px}"
    );
    assert!(c.orange > 20, "the band now shows orange: {c:?}");
    let ids = r.surfaces();
    assert!(ids.contains(&Surface::ClothBack) && ids.contains(&Surface::ClothBackBand));

    // Past upright the lifted half leans over and shows its back to the camera.
    let half = SyntheticCloth {
        fold: 0.75,
        ..SyntheticCloth::flat(96, 58)
    };
    let (rgb, _) = render(&params, &half, &[]);
    let c = classify(&rgb);
    assert!(c.orange > 80 && c.pink > 80, "mid-fold shows both: {c:?}");
}

fn is_light_grey(p: [u8; 3]) -> bool {
    let (r, g, b) = (p[0] as i32, p[1] as i32, p[2] as i32);
    (r - g).abs() < 10 && (g - b).abs() < 10 && r > 170
}

#[test]
fn pickers_are_visible_and_depth_tested() {
    let params = RenderParams::default();
    // SoftGym's reset: above the column-0 edge, ±0.1 m along z, 0.1 m up.
    let above = [
        Vec3A::new(-0.3, 0.1, -0.1),
        Vec3A::new(-0.3, 0.1, 0.1),
        Vec3A::new(0.05, 0.06, 0.0),
    ];
    let cloth = SyntheticCloth::flat(49, 30);
    let (rgb, r) = render(&params, &cloth, &above);
    let frame = crate::Frame::new(64, 64, rgb).unwrap();
    for p in above {
        let (x, y, _) = r.camera().project(p, 64, 64).unwrap();
        let px = frame.pixel(x as usize, y as usize).unwrap();
        assert!(
            is_light_grey(px),
            "picker at {p:?} -> ({x}, {y}) shows {px:?}"
        );
    }
    // The third picker sits over the middle of the cloth, which is orange without it.
    let (bare, _) = render(&params, &cloth, &[]);
    let (x, y, _) = r.camera().project(above[2], 64, 64).unwrap();
    let bare = crate::Frame::new(64, 64, bare).unwrap();
    assert!(!is_light_grey(bare.pixel(x as usize, y as usize).unwrap()));

    // A picker under a raised cloth is hidden by it.
    let raised = SyntheticCloth {
        offset_m: [0.0, 0.2, 0.0],
        ..cloth
    };
    let below = [Vec3A::new(0.0, 0.1, 0.0)];
    let (rgb, r) = render(&params, &raised, &below);
    let (x, y, _) = r.camera().project(below[0], 64, 64).unwrap();
    let px = crate::Frame::new(64, 64, rgb)
        .unwrap()
        .pixel(x as usize, y as usize)
        .unwrap();
    assert!(
        !is_light_grey(px) && px[0] > 170,
        "hidden behind the cloth: {px:?}"
    );
    assert!(!r.surfaces().contains(&Surface::Picker));
}

#[test]
fn identical_states_give_identical_bytes() {
    let params = RenderParams::default();
    let pickers = [Vec3A::new(-0.3, 0.1, -0.1), Vec3A::new(-0.3, 0.1, 0.1)];
    let a = SyntheticCloth {
        fold: 0.6,
        crumple_m: 0.01,
        ..SyntheticCloth::flat(49, 30)
    };
    let b = SyntheticCloth {
        fold: 0.2,
        ..SyntheticCloth::flat(96, 58)
    };
    let (pa, pb) = (a.positions(), b.positions());
    let sa = a.scene(&pa, &pickers);
    let sb = b.scene(&pb, &[]);
    let mut r1 = Renderer::new(&params).unwrap();
    let mut r2 = Renderer::new(&params).unwrap();
    let first = r1.render(&sa).to_vec();
    r1.render(&sb);
    r1.render_size(&sa, 100, 70).unwrap();
    let again = r1.render(&sa).to_vec();
    assert_eq!(first, again, "buffer reuse leaks nothing between frames");
    assert_eq!(first, r2.render(&sa), "fresh renderer, same bytes");
    assert_ne!(first, r2.render(&sb), "different states differ");
}

#[test]
fn bad_scenes_do_not_panic() {
    let mut r = Renderer::new(&RenderParams::default()).unwrap();
    let empty = r
        .render(&Scene {
            positions: &[],
            grid: [0, 0],
            pickers: &[],
            picker_radius_m: 0.05,
        })
        .to_vec();
    let mut p = SyntheticCloth::flat(10, 6).positions();
    let short = Scene {
        positions: &p[..30],
        grid: [10, 6],
        pickers: &[],
        picker_radius_m: 0.05,
    };
    assert!(short.validate().is_err());
    assert_eq!(
        r.render(&short),
        &empty[..],
        "mismatched grid draws no cloth"
    );
    p[7] = Vec3A::splat(f32::NAN);
    p[8] = Vec3A::new(1e30, 0.0, 0.0);
    let nan_picker = [Vec3A::splat(f32::NAN), Vec3A::new(0.0, 0.82, 0.82)];
    let scene = Scene {
        positions: &p,
        grid: [10, 6],
        pickers: &nan_picker,
        picker_radius_m: f32::NAN,
    };
    assert_eq!(r.render(&scene).len(), 64 * 64 * 3);
    assert!(r.render_size(&scene, 0, 10).is_err());
    assert_eq!(
        r.render_size(&scene, 256, 256).unwrap().len(),
        256 * 256 * 3
    );
    assert!(
        Renderer::new(&RenderParams {
            supersample: 0,
            ..RenderParams::default()
        })
        .is_err()
    );
    assert!(
        Renderer::new(&RenderParams {
            gamma: f32::NAN,
            ..RenderParams::default()
        })
        .is_err()
    );
}

#[test]
fn cloth_partly_off_screen_is_clipped() {
    // Shifted right and towards the camera, the cloth leaves the image on two sides.
    let cloth = SyntheticCloth {
        offset_m: [0.35, 0.0, 0.45],
        ..SyntheticCloth::flat(49, 30)
    };
    let (_, r) = render(&RenderParams::default(), &cloth, &[]);
    let cov = r.coverage(Surface::is_cloth);
    let right_col: f32 = (0..64).map(|y| cov[y * 64 + 63]).sum();
    let bottom_row: f32 = cov[63 * 64..].iter().sum();
    assert!(
        right_col > 5.0 && bottom_row > 5.0,
        "cloth reaches the borders: {right_col} {bottom_row}"
    );
    let poly = polygon_mask(&corners_px(&cloth, r.camera(), 64, 64), 64, 64);
    let mask: Vec<bool> = cov.iter().map(|&c| c >= 0.5).collect();
    assert!(iou(&mask, &poly) >= 0.95, "IoU {}", iou(&mask, &poly));
}

#[test]
fn sky_appears_only_above_the_horizon() {
    let (rgb, r) = render(&RenderParams::default(), &SyntheticCloth::flat(10, 6), &[]);
    assert!(
        !r.surfaces().contains(&Surface::Sky),
        "45° down with a 45° fov sees only floor"
    );
    assert!(
        rgb[..64 * 3].iter().all(|&v| v > 100),
        "top row is light floor"
    );
    let mut params = RenderParams::default();
    params.camera.pitch_down_deg = 10.0;
    let (rgb, _) = render(&params, &SyntheticCloth::flat(10, 6), &[]);
    assert!(
        rgb[..64 * 3].iter().all(|&v| v == 0),
        "top row is black sky"
    );
    assert!(
        rgb[63 * 64 * 3..].iter().all(|&v| v > 100),
        "bottom row is floor"
    );
}

#[test]
fn params_round_trip_through_serde() {
    let params = RenderParams::default();
    let json = serde_json::to_string(&params).unwrap();
    let back: RenderParams = serde_json::from_str(&json).unwrap();
    assert_eq!(params, back);
    let partial: RenderParams = serde_json::from_str(r#"{"width": 256}"#).unwrap();
    assert_eq!((partial.width, partial.height), (256, 64));
    assert!(serde_json::from_str::<RenderParams>(r#"{"widht": 256}"#).is_err());
}

/// Linear-light value of an encoded byte.
fn decode(v: u8, gamma: f32) -> f32 {
    (v as f32 / 255.0).powf(gamma)
}

struct Flicker {
    max_mean: f32,
    max_pixel: f32,
    total: f32,
}

/// Renders the flat cloth moving along +x by `step_m` per frame and measures frame-to-frame
/// changes in linear light.
fn translate_sequence(params: &RenderParams, step_m: f32, frames: usize) -> Flicker {
    let mut r = Renderer::new(params).unwrap();
    let mut prev: Option<Vec<f32>> = None;
    let mut out = Flicker {
        max_mean: 0.0,
        max_pixel: 0.0,
        total: 0.0,
    };
    for k in 0..=frames {
        let cloth = SyntheticCloth {
            offset_m: [k as f32 * step_m, 0.0, 0.0],
            ..SyntheticCloth::flat(49, 30)
        };
        let p = cloth.positions();
        let scene = cloth.scene(&p, &[]);
        let lin: Vec<f32> = r
            .render(&scene)
            .iter()
            .map(|&v| decode(v, params.gamma))
            .collect();
        if let Some(prev) = prev {
            let diffs: Vec<f32> = lin.iter().zip(&prev).map(|(a, b)| (a - b).abs()).collect();
            let mean = diffs.iter().sum::<f32>() / diffs.len() as f32;
            out.max_mean = out.max_mean.max(mean);
            out.max_pixel = out.max_pixel.max(diffs.iter().cloned().fold(0.0, f32::max));
            out.total += mean;
        }
        prev = Some(lin);
    }
    out
}

#[test]
fn anti_aliasing_prevents_flicker() {
    let params = RenderParams::default();
    let (w, h, s) = (params.width, params.height, params.supersample);
    let (step_m, frames) = (0.0005, 40);
    let cloth = SyntheticCloth::flat(49, 30);
    let cam = Camera::new(&params.camera).unwrap();

    // How far an edge moves per frame, in pixels: at most step · focal / nearest depth.
    let p = cloth.positions();
    let z_min = p
        .iter()
        .map(|&q| (q - cam.position).dot(cam.forward))
        .fold(f32::MAX, f32::min);
    let d_px = step_m * cam.focal_px(h) / z_min;
    assert!(
        d_px * (s as f32) < 1.0,
        "the test wants sub-sample steps: {d_px} px"
    );

    // Largest linear contrast between any two surfaces an edge separates (floor, checker,
    // orange, pink; the flat cloth and the floor have the same shading).
    // Both face up: intensity = ambient + (1 − ambient) · l_y.
    let shade =
        params.ambient + (1.0 - params.ambient) * Vec3A::from_array(params.light_dir).normalize().y;
    let colours = [
        params.floor_rgb,
        params.floor_checker_rgb,
        params.cloth_front_rgb,
        params.cloth_back_rgb,
    ];
    let mut contrast = [0.0f32; 3];
    for a in colours {
        for b in colours {
            for c in 0..3 {
                let d = (a[c].powf(params.gamma) - b[c].powf(params.gamma)).abs() * shade;
                contrast[c] = contrast[c].max(d);
            }
        }
    }
    let c_max = contrast.iter().cloned().fold(0.0, f32::max);
    // Byte rounding, seen in linear light: half a level times the largest slope of decode.
    let quantisation = 0.5 / 255.0 * params.gamma * 2.0;

    // In each supersample row the edge sweeps d·s < 1 samples, so it flips at most one sample
    // per sample row: a pixel's coverage changes by at most s / s² = 1/s per frame.
    let max_bound = c_max / s as f32 + quantisation;
    // Only pixels on the 4 moving edges (two cloth sides, two band sides) change, at most one
    // pixel per edge per image row, each by at most the bound above.
    let corners = corners_px(&cloth, &cam, w, h);
    let rows = corners.iter().map(|c| c.1).fold(f32::MIN, f32::max).ceil()
        - corners.iter().map(|c| c.1).fold(f32::MAX, f32::min).floor();
    let per_channel: f32 = contrast
        .iter()
        .map(|c| c / s as f32 + quantisation)
        .sum::<f32>()
        / 3.0;
    let mean_bound = 4.0 * rows * per_channel / (w * h) as f32;

    let aa = translate_sequence(&params, step_m, frames);
    assert!(aa.total > 0.0, "the cloth moves");
    assert!(
        aa.max_pixel <= max_bound,
        "max change {} > bound {max_bound}",
        aa.max_pixel
    );
    assert!(
        aa.max_mean <= mean_bound,
        "mean change {} > bound {mean_bound}",
        aa.max_mean
    );

    // Without supersampling whole pixels flip between floor and cloth.
    let no_aa = translate_sequence(
        &RenderParams {
            supersample: 1,
            ..params.clone()
        },
        step_m,
        frames,
    );
    assert!(
        no_aa.max_pixel > max_bound,
        "supersample 1 must flicker: max change {} vs bound {max_bound}",
        no_aa.max_pixel
    );
}

#[test]
fn picker_silhouette_has_the_projected_size() {
    // A sphere's image seen head-on is a disc of radius f · r / sqrt(d² − r²) (d = distance).
    let params = RenderParams {
        width: 128,
        height: 128,
        ..RenderParams::default()
    };
    let cam = Camera::new(&params.camera).unwrap();
    let mut r = Renderer::new(&params).unwrap();
    for centre in [
        Vec3A::new(0.0, 0.06, 0.0),
        Vec3A::new(0.25, 0.06, 0.3),
        Vec3A::new(-0.45, 0.06, -0.2),
    ] {
        let pickers = [centre];
        let scene = Scene {
            positions: &[],
            grid: [0, 0],
            pickers: &pickers,
            picker_radius_m: 0.05,
        };
        r.render(&scene);
        let area_px: f32 = r.coverage(|s| s == Surface::Picker).iter().sum();
        let d = (centre - cam.position).length();
        let radius_px = cam.focal_px(128) * 0.05 / (d * d - 0.05 * 0.05).sqrt();
        // Off-axis spheres project to slightly larger ellipses (by up to 1/cos of the angle).
        let cos_off = (centre - cam.position).normalize().dot(cam.forward);
        let disc = std::f32::consts::PI * radius_px * radius_px;
        assert!(
            area_px > 0.97 * disc && area_px < 1.03 * disc / cos_off.powi(3),
            "sphere at {centre:?}: {area_px} px² vs disc {disc}"
        );
    }
}

#[test]
fn keypoint_overlay_lands_on_projected_points() {
    let params = RenderParams::default();
    let cloth = SyntheticCloth::flat(49, 30);
    let (rgb, r) = render(&params, &cloth, &[]);
    let mut frame = crate::Frame::new(64, 64, rgb).unwrap();
    let p = cloth.positions();
    let points = [p[0], p[48], p[49 * 29]];
    crate::draw_world_points(&mut frame, r.camera(), &points, [0, 0, 255], 1.5);
    for q in points {
        let (x, y, _) = r.camera().project(q, 64, 64).unwrap();
        let px = frame.pixel(x as usize, y as usize).unwrap();
        assert!(px[2] > 200 && px[0] < 60, "marker at ({x}, {y}): {px:?}");
    }
}

#[test]
fn large_frames_lower_the_supersample_factor() {
    let params = RenderParams::default();
    let cloth = SyntheticCloth::flat(49, 30);
    let p = cloth.positions();
    let scene = cloth.scene(&p, &[]);
    let mut r = Renderer::new(&params).unwrap();
    r.render_size(&scene, 256, 256).unwrap();
    assert_eq!(r.last_supersample(), 4);
    assert_eq!(r.surfaces().len(), 1024 * 1024);
    r.render_size(&scene, 720, 720).unwrap();
    assert_eq!(r.last_supersample(), 2, "720 · 2 ≤ 2048 < 720 · 3");
    let frame = r.render_frame_size(&scene, 720, 720).unwrap();
    assert_eq!(
        (frame.width, frame.height, frame.rgb.len()),
        (720, 720, 720 * 720 * 3)
    );
}
