//! Scene-level tests of the simulator: rest, hanging, folding, robustness, picking,
//! determinism and parameter validation.

use glam::Vec3A;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::*;
use crate::fold::{FoldParams, FoldScript, PickerLayout};
use crate::{ClothParams, SolverParams};

fn params(nx: usize, nz: usize) -> SimParams {
    SimParams {
        cloth: ClothParams {
            grid: Some([nx, nz]),
            ..ClothParams::default()
        },
        ..SimParams::default()
    }
}

fn hold(sim: &Sim, target_y: f32) -> Vec<PickerCommand> {
    sim.pickers()
        .iter()
        .map(|p| PickerCommand {
            delta_m: Vec3A::new(0.0, (target_y - p.pos.y).clamp(-0.01, 0.01), 0.0),
            pick: true,
        })
        .collect()
}

/// One command per picker with its pick flag: a random move of up to 1 cm along each axis.
fn random_commands(rng: &mut ChaCha8Rng, pick: &[bool; 2]) -> Vec<PickerCommand> {
    pick.iter()
        .map(|&pick| PickerCommand {
            delta_m: Vec3A::new(
                rng.random_range(-0.01..=0.01),
                rng.random_range(-0.01..=0.01),
                rng.random_range(-0.01..=0.01),
            ),
            pick,
        })
        .collect()
}

/// How far outside the pickers' box a particle can be: (1 + tether slack) × the cloth's
/// diagonal from a held particle, which is within grasp reach of its picker.
fn scene_reach(sim: &Sim) -> f32 {
    let size = sim.params().cloth.size_m;
    1.1 * (size[0] * size[0] + size[1] * size[1]).sqrt() + sim.grasp_reach_m()
}

/// Asserts that every particle is finite, at or above `floor` and within `reach` of picker
/// 0's box.
fn assert_in_scene(sim: &Sim, frame: usize, floor: f32, reach: f32) {
    let b = sim.pickers()[0].bounds;
    for p in sim.positions() {
        assert!(p.is_finite(), "frame {frame}");
        assert!(p.y >= floor, "frame {frame}: below the floor {p}");
        assert!(p.y <= b.max.y + reach, "frame {frame}: too high {p}");
        assert!(
            p.x >= b.min.x - reach && p.x <= b.max.x + reach,
            "frame {frame}: left the scene {p}"
        );
        assert!(
            p.z >= b.min.z - reach && p.z <= b.max.z + reach,
            "frame {frame}: left the scene {p}"
        );
    }
}

/// The mean distance between mirrored particles (columns `c` and `nx - 1 - c` of a row)
/// over the flat cloth's.
fn mirror_gap_ratio(sim: &Sim) -> f32 {
    let [nx, nz] = sim.grid();
    let (pos, init) = (sim.positions(), sim.initial_positions());
    let (mut gap, mut gap0) = (0.0, 0.0);
    for row in 0..nz {
        for col in 0..nx / 2 {
            let (a, b) = (row * nx + col, row * nx + nx - 1 - col);
            gap += pos[a].distance(pos[b]);
            gap0 += init[a].distance(init[b]);
        }
    }
    gap / gap0
}

/// Particles of the A half (`a`), those of them within horizontal distance `r` of a B
/// particle (`stacked`), such (A, B) pairs (`pairs`) and those with A the upper one
/// (`a_on_top`): `(a, stacked, pairs, a_on_top)`.
fn a_over_b(sim: &Sim, r: f32) -> (usize, usize, usize, usize) {
    let [nx, _] = sim.grid();
    let pos = sim.positions();
    let (mut a_count, mut stacked, mut pairs, mut a_on_top) = (0, 0, 0, 0);
    for a in (0..pos.len()).filter(|&i| i % nx < nx / 2) {
        a_count += 1;
        let mut over_b = false;
        for b in (0..pos.len()).filter(|&i| i % nx >= nx - nx / 2) {
            let d = pos[a] - pos[b];
            if d.x * d.x + d.z * d.z < r * r {
                over_b = true;
                pairs += 1;
                a_on_top += usize::from(d.y > 0.0);
            }
        }
        stacked += usize::from(over_b);
    }
    (a_count, stacked, pairs, a_on_top)
}

/// The picker box 2 m wide and deep, from the floor up to `top` metres.
fn floor_box(top: f32) -> Aabb {
    Aabb {
        min: Vec3A::new(-1.0, 0.0, -1.0),
        max: Vec3A::new(1.0, top, 1.0),
    }
}

/// Adds a picker 2 mm clear of the cloth above `particle`, in the box up to 0.7 m.
fn add_picker_over(sim: &mut Sim, particle: Vec3A) {
    let above = sim.params().picker.radius_m + sim.particle_radius_m() + 0.002;
    sim.add_picker(particle + Vec3A::new(0.0, above, 0.0), floor_box(0.7));
}

/// The picker box of the cube from −1 m to 1 m along every axis.
fn cube() -> Aabb {
    Aabb {
        min: Vec3A::splat(-1.0),
        max: Vec3A::splat(1.0),
    }
}

#[test]
fn cloth_at_rest_stays_at_rest() {
    let mut sim = Sim::new(&params(20, 12)).unwrap();
    for _ in 0..200 {
        sim.step_frame(&[]);
    }
    let moved = sim
        .positions()
        .iter()
        .zip(sim.initial_positions())
        .map(|(p, q)| p.distance(*q))
        .fold(0.0f32, f32::max);
    assert!(moved < 1e-5, "moved {moved} m");
    let r = sim.particle_radius_m();
    assert!(sim.positions().iter().all(|p| p.y >= r - 1e-6));
}

/// Two pickers grab the corners of the row-0 edge and lift the cloth clear of the floor.
fn hanging_strain(nx: usize, nz: usize) -> (f32, Sim) {
    let mut sim = Sim::new(&params(nx, nz)).unwrap();
    let p = sim.initial_positions().to_vec();
    for corner in [p[0], p[nx - 1]] {
        add_picker_over(&mut sim, corner);
    }
    for _ in 0..400 {
        let c = hold(&sim, 0.6);
        sim.step_frame(&c);
    }
    assert!(sim.pickers().iter().all(|p| p.held.is_some()));
    let top = sim.positions()[0].y;
    let lowest = sim.positions().iter().map(|p| p.y).fold(f32::MAX, f32::min);
    assert!(
        lowest > 0.05 && top - lowest > 0.3,
        "not hanging: {lowest}..{top}"
    );
    (sim.stretch_strain().1, sim)
}

#[test]
fn cloth_held_by_two_corners_stretches_little() {
    // The default resolution and SoftGym's (1.4 % and 3.6 % now).
    for (nx, nz) in [(49, 30), (96, 58)] {
        let (strain, _) = hanging_strain(nx, nz);
        assert!(strain <= 0.05, "{nx} x {nz}: max edge strain {strain}");
    }
}

#[test]
fn scripted_fold_keeps_layers_apart_and_folds_a_over_b() {
    let mut sim = Sim::new(&SimParams::default()).unwrap();
    PickerLayout::default().add_pickers(&mut sim);
    let mut script = FoldScript::new(&sim, &FoldParams::default());
    let cd = sim.collision_distance_m();
    let mut frames = 0;
    while let Some(c) = script.next_commands(&sim) {
        sim.step_frame(&c);
        frames += 1;
        let closest = sim.closest_colliding_pair_m();
        assert!(
            closest >= 0.8 * cd,
            "frame {frames}: pair at {closest} < 0.8 × {cd}"
        );
        assert!(frames < 1000, "script did not finish");
    }
    // Wherever an A particle and a B particle are within a spacing of each other
    // horizontally, the A particle is the upper one.
    let (a_count, stacked, pairs, a_on_top) = a_over_b(&sim, sim.spacing_m()[0]);
    assert!(
        2 * stacked > a_count,
        "only {stacked} of {a_count} A particles over B"
    );
    assert!(
        a_on_top as f32 >= 0.99 * pairs as f32,
        "A on top in {a_on_top} of {pairs}"
    );
    // The A half lies over its mirror image: the mean distance between mirrored particles
    // is under 30% of the flat cloth's (a perfect fold would make it ~ one layer).
    let gap = mirror_gap_ratio(&sim);
    assert!(gap < 0.3, "mean A-B distance {gap} of the flat cloth's");
    assert!(sim.pickers().iter().all(|p| p.held.is_none()));
}

#[test]
fn random_commands_never_break_the_cloth() {
    let mut sim = Sim::new(&params(12, 8)).unwrap();
    PickerLayout::default().add_pickers(&mut sim);
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let mut pick = [false; 2];
    // A free cloth stops by friction.
    let reach = scene_reach(&sim);
    for frame in 0..3000 {
        if frame % 8 == 0 {
            pick = [rng.random_bool(0.5), rng.random_bool(0.5)];
        }
        let c = random_commands(&mut rng, &pick);
        let stats = sim.step_frame(&c);
        assert_eq!(stats.non_finite_positions, 0, "frame {frame}");
        assert_in_scene(&sim, frame, 0.0, reach);
    }
    assert!(
        sim.velocities()
            .iter()
            .all(|v| v.length() <= sim.params().solver.max_speed_mps + 1e-3)
    );
}

#[test]
/// A grid fine enough that the grasp reach spans more than a spacing.
fn picking_grabs_the_nearest_free_particle_in_reach() {
    let mut sim = Sim::new(&params(24, 16)).unwrap();
    let p = sim.initial_positions().to_vec();
    let bounds = cube();
    let reach = sim.grasp_reach_m();
    // Picker 0 just within reach of particle 11, nearer to it than to any other.
    let dir = Vec3A::new(0.0, 1.0, 0.0);
    sim.add_picker(p[11] + dir * (reach * 0.99), bounds);
    // Picker 1 out of reach of everything.
    sim.add_picker(Vec3A::new(0.0, 0.5, 0.0), bounds);
    let grab = [PickerCommand {
        delta_m: Vec3A::ZERO,
        pick: true,
    }; 2];
    sim.step_frame(&grab);
    assert_eq!(sim.pickers()[0].held, Some(11));
    assert_eq!(sim.pickers()[1].held, None);
    assert_eq!(sim.inv_mass()[11], 0.0);
    // Picker 1 moves next to particle 11 (held by picker 0): it gets the nearest other one.
    let target = p[11] + dir * (reach * 0.5);
    let mut c = grab;
    c[1] = PickerCommand {
        delta_m: target - sim.pickers()[1].pos,
        pick: false,
    };
    // The move is larger than one action, but the sim clips only to bounds.
    sim.step_frame(&c);
    // The grasp test uses the positions before the frame (the spheres move the cloth during it).
    let before = sim.positions().to_vec();
    sim.step_frame(&grab);
    let held1 = sim.pickers()[1].held.expect("picker 1 grabbed nothing");
    assert_ne!(held1, 11);
    let centre = sim.pickers()[1].pos;
    let d = |i: usize| before[i].distance(centre);
    for i in (0..p.len()).filter(|&i| i != 11 && i != held1) {
        assert!(d(held1) <= d(i), "particle {i} is nearer than {held1}");
    }
    // Releasing restores the inverse mass.
    let release = [PickerCommand::default(); 2];
    sim.step_frame(&release);
    assert!(sim.pickers().iter().all(|p| p.held.is_none()));
    let free = sim.inv_mass()[0];
    assert!(free > 0.0);
    assert_eq!(sim.inv_mass()[11], free);
    assert_eq!(sim.inv_mass()[held1], free);
}

#[test]
fn held_particle_follows_the_picker_displacement() {
    let mut sim = Sim::new(&params(10, 6)).unwrap();
    let p = sim.initial_positions().to_vec();
    let bounds = cube();
    sim.add_picker(
        p[0] + Vec3A::new(0.0, sim.grasp_reach_m() * 0.9, 0.0),
        bounds,
    );
    let c = [PickerCommand {
        delta_m: Vec3A::new(0.004, 0.01, -0.003),
        pick: true,
    }];
    sim.step_frame(&c);
    let offset = sim.positions()[0] - sim.pickers()[0].pos;
    for _ in 0..20 {
        sim.step_frame(&c);
    }
    let now = sim.positions()[0] - sim.pickers()[0].pos;
    assert!(
        now.distance(offset) < 1e-5,
        "held particle drifted: {offset} -> {now}"
    );
}

fn fold_hash(nx: usize, nz: usize, frames: usize) -> u64 {
    fold_sim(&params(nx, nz), frames).state_hash()
}

/// The scene after `frames` frames of the scripted fold (or its end).
fn fold_sim(params: &SimParams, frames: usize) -> Sim {
    let mut sim = Sim::new(params).unwrap();
    PickerLayout::default().add_pickers(&mut sim);
    let mut script = FoldScript::new(&sim, &FoldParams::default());
    for _ in 0..frames {
        let Some(c) = script.next_commands(&sim) else {
            break;
        };
        sim.step_frame(&c);
    }
    sim
}

#[test]
fn the_neighbour_list_skins_change_the_speed_never_the_result() {
    // The lists' skins only decide when the candidate pairs are searched; the contacts,
    // and the order in which their pushes are summed, must not depend on them.
    let with_skins = |skin: f32, patch_skin: f32, rest_skin: f32| {
        let mut p = params(40, 25);
        p.solver.collision_skin_factor = skin;
        p.solver.collision_patch_skin_factor = patch_skin;
        p.solver.collision_rest_skin_factor = rest_skin;
        let sim = fold_sim(&p, 260);
        (sim.state_hash(), sim.self_collision_stats().0)
    };
    let (hash, rebuilds) = with_skins(0.5, 2.0, 0.05);
    for (skin, patch_skin, rest_skin) in [
        (0.15, 2.0, 0.05),
        (1.5, 2.0, 0.05),
        (0.5, 0.0, 0.05),
        (0.5, 6.0, 0.05),
        (0.5, 2.0, 0.5),
        (0.5, 2.0, 0.0),
    ] {
        let (other, other_rebuilds) = with_skins(skin, patch_skin, rest_skin);
        let skins = format!("skin {skin}, patch skin {patch_skin}, rest skin {rest_skin}");
        assert_eq!(other, hash, "{skins}");
        if patch_skin == 2.0 {
            assert_ne!(other_rebuilds, rebuilds, "{skins}: rebuilt as often");
        }
    }
}

#[test]
fn a_cloth_at_rest_keeps_thin_neighbour_lists() {
    // Flat and still, no two non-filtered particles are closer than 2 spacings = 1.11 ×
    // the collision distance: the rest skin (0.05) lists none of them, the full skin
    // (0.5) all pairs two apart along a row or column. Lifting a corner makes the lists
    // thick again.
    let candidates = |rest_skin: f32| {
        // Fine enough for the particles themselves to collide (no refined points).
        let mut p = params(49, 30);
        p.solver.collision_rest_skin_factor = rest_skin;
        let mut sim = Sim::new(&p).unwrap();
        let corner = sim.initial_positions()[0];
        add_picker_over(&mut sim, corner);
        for _ in 0..20 {
            sim.step_frame(&[]);
        }
        let at_rest = sim.self_collision_stats().1;
        for _ in 0..20 {
            sim.step_frame(&hold(&sim, 0.3));
        }
        (at_rest, sim.self_collision_stats().1)
    };
    let (thin, lifted) = candidates(0.05);
    assert_eq!(thin, 0, "pairs listed at rest");
    assert!(lifted > 0, "no pairs listed while lifted");
    let (thick, _) = candidates(0.5);
    assert!(thick > 2 * 49 * 30, "only {thick} pairs with the full skin");
}

#[test]
fn same_commands_give_the_same_state_whatever_the_threads() {
    // 48 × 30 particles: enough for the frame to be shared among the threads.
    const { assert!(48 * 30 >= super::TEAM_MIN_PARTICLES) };
    let run = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| fold_hash(48, 30, 110))
    };
    let one = run(1);
    assert_eq!(one, run(1));
    assert_eq!(one, run(2));
    assert_eq!(one, run(3));
    assert_ne!(
        one,
        Sim::new(&params(48, 30)).unwrap().state_hash(),
        "nothing moved"
    );
}

#[test]
fn state_hash_is_fnv1a_of_the_xyz_bytes() {
    let sim = Sim::new(&params(3, 2)).unwrap();
    let mut bytes = Vec::new();
    for p in sim.positions() {
        for v in [p.x, p.y, p.z] {
            bytes.extend_from_slice(&v.to_le_bytes());
        }
    }
    let mut h: u64 = 0xcbf29ce484222325;
    for b in bytes {
        h = (h ^ u64::from(b)).wrapping_mul(0x100000001b3);
    }
    assert_eq!(sim.state_hash(), h);
}

#[test]
fn bad_params_are_errors_naming_the_key() {
    type Edit = fn(&mut SimParams);
    let cases: Vec<(&str, Edit)> = vec![
        ("cloth.mass_kg", |p| p.cloth.mass_kg = 0.0),
        ("cloth.mass_kg", |p| p.cloth.mass_kg = f32::NAN),
        ("cloth.size_m", |p| p.cloth.size_m = [-1.0, 0.3]),
        ("cloth.size_m", |p| p.cloth.size_m = [0.6, f32::INFINITY]),
        ("cloth.spacing_m", |p| p.cloth.spacing_m = 0.0),
        ("cloth.spacing_m", |p| p.cloth.spacing_m = 1e-9),
        ("cloth.grid", |p| p.cloth.grid = Some([1, 5])),
        ("cloth.grid", |p| p.cloth.grid = Some([usize::MAX, 5])),
        ("cloth.rotation_rad", |p| p.cloth.rotation_rad = f32::NAN),
        ("picker.radius_m", |p| p.picker.radius_m = -0.05),
        ("picker.grasp_margin_m", |p| {
            p.picker.grasp_margin_m = f32::NAN
        }),
        ("solver.frame_dt_s", |p| p.solver.frame_dt_s = 0.0),
        ("solver.gravity_mps2", |p| p.solver.gravity_mps2 = f32::NAN),
        ("solver.substeps", |p| p.solver.substeps = 0),
        ("solver.iterations", |p| p.solver.iterations = 0),
        ("solver.stretch_compliance_m_per_n", |p| {
            p.solver.stretch_compliance_m_per_n = -1.0
        }),
        ("solver.max_speed_mps", |p| p.solver.max_speed_mps = 0.0),
        ("solver.collision_distance_factor", |p| {
            p.solver.collision_distance_factor = f32::NAN
        }),
        ("solver.block_rows", |p| p.solver.block_rows = 1),
    ];
    for (key, edit) in cases {
        let mut p = SimParams::default();
        edit(&mut p);
        match Sim::new(&p) {
            Err(SimError::InvalidParam { name, .. }) => assert_eq!(name, key),
            Ok(_) => panic!("{key}: accepted {p:?}"),
        }
    }
    assert!(Sim::new(&SimParams::default()).is_ok());
    assert_eq!(SolverParams::default().frame_dt_s, 0.01);
}

#[test]
fn bad_commands_and_bounds_do_not_panic() {
    let mut sim = Sim::new(&params(6, 4)).unwrap();
    sim.add_picker(
        Vec3A::new(f32::NAN, 0.1, 0.0),
        Aabb {
            min: Vec3A::new(1.0, f32::NAN, -1.0),
            max: Vec3A::new(-1.0, 0.5, 1.0),
        },
    );
    let c = [PickerCommand {
        delta_m: Vec3A::new(f32::INFINITY, f32::NAN, 1e30),
        pick: true,
    }];
    for _ in 0..5 {
        sim.step_frame(&c);
    }
    assert!(sim.positions().iter().all(|p| p.is_finite()));
    assert_eq!(sim.non_finite_positions(), 0, "no position was repaired");
    assert!(sim.pickers()[0].pos.is_finite());
}

#[test]
fn smallest_grids_step_without_trouble() {
    for grid in [[2, 2], [2, 7], [7, 2], [3, 3]] {
        let mut sim = Sim::new(&params(grid[0], grid[1])).unwrap();
        PickerLayout::default().add_pickers(&mut sim);
        let c = [PickerCommand {
            delta_m: Vec3A::new(0.0, -0.01, 0.0),
            pick: true,
        }; 2];
        for _ in 0..60 {
            sim.step_frame(&c);
        }
        assert!(
            sim.positions().iter().all(|p| p.is_finite() && p.y >= 0.0),
            "{grid:?}"
        );
        assert_eq!(sim.non_finite_positions(), 0, "{grid:?}");
    }
}

/// Runs `frames` of commands from `next` on a 16 × 10 cloth (0.04 m spacing) with SoftGym's
/// pickers and checks every frame that the cloth stays in the scene: finite, never below
/// the floor by more than 1 mm, within the pickers' reach of their box, and (with
/// `check_strain`, for commands that do not pull two held particles apart) without edges
/// stretched by more than 30 %.
/// With `above_corners` the pickers start 5 cm above the A corners instead of SoftGym's
/// places.
fn coarse_run(
    check_strain: bool,
    above_corners: bool,
    mut next: impl FnMut(&Sim, usize) -> Option<Vec<PickerCommand>>,
) -> Sim {
    let mut sim = Sim::new(&params(16, 10)).unwrap();
    if above_corners {
        let [nx, nz] = sim.grid();
        let p = sim.initial_positions().to_vec();
        let bounds = floor_box(0.5);
        for corner in [p[0], p[(nz - 1) * nx]] {
            sim.add_picker(corner + Vec3A::new(0.0, 0.05, 0.0), bounds);
        }
    } else {
        PickerLayout::default().add_pickers(&mut sim);
    }
    let reach = scene_reach(&sim);
    let mut frame = 0;
    while let Some(c) = next(&sim, frame) {
        let stats = sim.step_frame(&c);
        frame += 1;
        assert_eq!(stats.non_finite_positions, 0, "frame {frame}");
        assert_in_scene(&sim, frame, -1e-3, reach);
        if check_strain {
            let (_, strain) = sim.stretch_strain();
            assert!(strain < 0.3, "frame {frame}: edge strain {strain}");
        }
    }
    sim
}

#[test]
fn coarse_cloth_folds_without_tearing_or_leaving_the_scene() {
    let mut script: Option<FoldScript> = None;
    let sim = coarse_run(true, false, |sim, _| {
        script
            .get_or_insert_with(|| FoldScript::new(sim, &FoldParams::default()))
            .next_commands(sim)
    });
    let gap = mirror_gap_ratio(&sim);
    assert!(gap < 0.5, "mean A-B distance {gap} of the flat cloth's");
    let [nx, nz] = sim.grid();
    let pos = sim.positions();
    // The folded cloth is as thin as a fine one's (two layers of a 1–2 cm collision
    // distance), not two layers of 1.8 × the 4 cm spacing (the A half at ~11 cm).
    let a_height = (0..pos.len())
        .filter(|i| i % nx < nx / 2)
        .map(|i| pos[i].y)
        .sum::<f32>()
        / (nz * (nx / 2)) as f32;
    assert!(a_height < 0.045, "A half at a mean height of {a_height} m");
    // The thin layers did not pass through each other: over B, A is on top.
    let (_, _, pairs, a_on_top) = a_over_b(&sim, 0.5 * sim.spacing_m()[0]);
    assert!(
        pairs > 0 && a_on_top == pairs,
        "A on top in {a_on_top} of {pairs}"
    );
}

#[test]
fn coarse_cloth_grasped_by_a_pressing_picker_is_not_torn() {
    // Both pickers descend onto the A corners with the pick flag on and keep pressing down
    // to the bottom of their box (the held corners stop at the floor, deep inside the
    // spheres), then lift the cloth. (A picker pressed to the floor where it holds nothing
    // still carves a hole of its contact radius into the cloth.)
    coarse_run(true, true, |sim, frame| {
        if frame >= 60 {
            return None;
        }
        let [nx, nz] = sim.grid();
        let p = sim.initial_positions();
        Some(
            sim.pickers()
                .iter()
                .zip([p[0], p[(nz - 1) * nx]])
                .map(|(picker, corner)| {
                    let target = if frame < 30 {
                        Vec3A::new(corner.x, 0.0, corner.z)
                    } else {
                        Vec3A::new(corner.x, 0.3, corner.z)
                    };
                    PickerCommand {
                        delta_m: (target - picker.pos)
                            .clamp(Vec3A::splat(-0.01), Vec3A::splat(0.01)),
                        pick: true,
                    }
                })
                .collect(),
        )
    });
}

#[test]
fn coarse_cloth_survives_random_commands() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let mut pick = [false; 2];
    // No strain bound here: a picker pressed down to the floor beside the cloth still
    // carves a hole of its contact radius into it.
    coarse_run(false, false, |_, frame| {
        if frame >= 2400 {
            return None;
        }
        if frame % 8 == 0 {
            pick = [rng.random_bool(0.5), rng.random_bool(0.5)];
        }
        Some(random_commands(&mut rng, &pick))
    });
}

/// A blow-up is counted, not hidden: a particle given an infinite velocity turns NaN in
/// the next substep (the speed limit divides infinity by infinity), its neighbours follow
/// through the constraints, and each such position is put back and counted.
#[test]
fn non_finite_positions_are_counted() {
    let mut sim = Sim::new(&params(8, 5)).unwrap();
    for _ in 0..3 {
        assert_eq!(sim.step_frame(&[]).non_finite_positions, 0);
    }
    assert_eq!(sim.non_finite_positions(), 0);
    sim.vel[17] = Vec3A::new(f32::INFINITY, 0.0, 0.0);
    let stats = sim.step_frame(&[]);
    assert!(stats.non_finite_positions > 0, "{stats:?}");
    assert_eq!(sim.non_finite_positions(), stats.non_finite_positions);
    assert!(sim.positions().iter().all(|p| p.is_finite()), "put back");
}
