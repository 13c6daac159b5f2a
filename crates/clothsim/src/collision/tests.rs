//! Tests of the self-collision lists and pass.

use super::lists::CellGrid;
use super::*;
use crate::ClothParams;
use crate::grid::Grid;
use crate::team::Team;

#[test]
fn the_cell_grid_visits_every_point_within_its_reach() {
    // A dense clump and a few far outliers, which make the cells grow past the size
    // asked for.
    let mut rng = 0x9e37_79b9_7f4a_7c15u64;
    let mut uniform = move || {
        rng ^= rng << 13;
        rng ^= rng >> 7;
        rng ^= rng << 17;
        (rng % 10_000) as f32 / 10_000.0
    };
    let clump: Vec<Vec3A> = (0..400)
        .map(|_| Vec3A::new(uniform(), 0.2 * uniform(), uniform()) * 0.3)
        .collect();
    let mut spread = clump.clone();
    spread.extend([Vec3A::new(40.0, 0.0, 0.0), Vec3A::new(-3.0, 9.0, 25.0)]);
    // (points, reach, fewest cells expected)
    for (points, reach, cells) in [(&clump, 0.04, 500), (&clump, 0.1, 50), (&spread, 0.02, 1)] {
        let grid = CellGrid::new(points, reach);
        assert!(grid.cell_m * CellGrid::SPAN as f32 >= reach);
        assert!(grid.first.len() > cells, "{} cells", grid.first.len() - 1);
        for &p in points {
            let mut seen = vec![0; points.len()];
            grid.for_each_near_run(p, |run| {
                for &e in &grid.entries[run] {
                    seen[e as usize] += 1;
                }
            });
            for (q, &n) in points.iter().zip(&seen) {
                assert!(n <= 1, "a point visited twice");
                assert!(
                    n == 1 || p.distance(*q) > reach,
                    "missed a point {} away (cells of {})",
                    p.distance(*q),
                    grid.cell_m
                );
            }
        }
    }
}

#[test]
fn neighbour_lists_find_exactly_the_close_non_neighbours() {
    // Two stacked 6 x 6 sheets built as one 6 x 12 grid folded onto itself.
    let (grid, s, pos) = folded_grid([0.05, 0.11], [6, 12], 1.5);
    for filter_factor in [0.0, 2.9] {
        let mut sc = SelfCollision::new(pos.len(), 1.8 * s, 0.5 * 1.8 * s, filter_factor * s);
        sc.refresh(&Team::solo(), &pos, &grid);
        let r = sc.distance_m + sc.skin_m;
        let want = |i: usize, j: usize| {
            i != j
                && pos[i].distance_squared(pos[j]) < r * r
                && grid.rest_distance_sq(i, j) >= sc.filter_m * sc.filter_m
        };
        assert_lists_exactly(&sc, pos.len(), want, &format!("filter {filter_factor}"));
    }
    let mut sc = SelfCollision::new(pos.len(), 1.8 * s, 0.5 * 1.8 * s, 2.9 * s);
    sc.refresh(&Team::solo(), &pos, &grid);
    // The layers overlap within the collision distance, so the pass pushes them apart.
    let w = vec![1.0; pos.len()];
    sc.solve(&Team::solo(), &pos, &pos, &w, 1.0, 0.0);
    let delta = take_corrections(&mut sc, pos.len());
    let top = grid.index(8, 2);
    assert!(delta[top].y > 0.0);
    assert!(delta[grid.index(3, 2)].y < 0.0);
}

/// A grid of `n` = [columns, rows] particles over `size_m` metres.
fn sized_grid(size_m: [f32; 2], n: [usize; 2]) -> Grid {
    Grid::new(&ClothParams {
        size_m,
        grid: Some(n),
        ..ClothParams::default()
    })
}

/// A grid of `n` = [columns, rows] particles over `size_m` folded onto itself: the upper half
/// of the rows lies mirrored over the lower half, `lift` spacings above it. Returns the grid,
/// its spacing and the positions.
fn folded_grid(size_m: [f32; 2], n: [usize; 2], lift: f32) -> (Grid, f32, Vec<Vec3A>) {
    let grid = sized_grid(size_m, n);
    let s = grid.spacing_m[0];
    let mut pos = grid.rest_positions(0.0, 0.0);
    let [cols, rows] = n;
    for row in rows / 2..rows {
        for col in 0..cols {
            let mirror = pos[grid.index(rows - 1 - row, col)];
            pos[grid.index(row, col)] = mirror + Vec3A::new(0.0, lift * s, 0.0);
        }
    }
    (grid, s, pos)
}

/// Asserts that the lists of `sc` over `n` points pair exactly the `(i, j)` that `want`
/// says, each once, and some at all; `what` names the case.
fn assert_lists_exactly(
    sc: &SelfCollision,
    n: usize,
    want: impl Fn(usize, usize) -> bool,
    what: &str,
) {
    let mut n_listed = 0;
    for i in 0..n {
        let listed = &partners(sc, i);
        n_listed += listed.len();
        for j in 0..n {
            let count = listed.iter().filter(|&&k| k as usize == j).count();
            assert_eq!(count, usize::from(want(i, j)), "{what}: pair {i} {j}");
        }
    }
    assert!(n_listed > 0, "{what}: nothing listed");
}

/// The corrections of the last pass, taken one by one.
fn take_corrections(sc: &mut SelfCollision, n: usize) -> Vec<Vec3A> {
    let corrections = sc.corrections();
    // SAFETY: one particle at a time.
    (0..n).map(|i| unsafe { corrections.take(i) }).collect()
}

/// The candidate partners of point `i`, in list order.
fn partners(sc: &SelfCollision, i: usize) -> Vec<u32> {
    let i = i as u32;
    sc.pairs()
        .filter_map(|[a, b]| match (a == i, b == i) {
            (true, _) => Some(b),
            (_, true) => Some(a),
            _ => None,
        })
        .collect()
}

/// Asserts that the lists hold exactly the pairs within the search radius whose rest
/// distance passes the filter.
fn assert_lists_exact(sc: &SelfCollision, pos: &[Vec3A], grid: &Grid) {
    let r = sc.distance_m + sc.skin_m;
    for i in 0..pos.len() {
        let listed = &partners(sc, i);
        for j in 0..pos.len() {
            let want = i != j
                && pos[i].distance_squared(pos[j]) < r * r
                && grid.rest_distance_sq(i, j) >= sc.filter_m * sc.filter_m;
            let count = listed.iter().filter(|&&k| k as usize == j).count();
            assert_eq!(count, usize::from(want), "pair {i} {j}");
        }
    }
}

#[test]
fn the_pass_is_the_mean_push_of_each_particles_contacts() {
    // A 12 x 10 grid jittered and folded so that many pairs touch, some particles
    // fixed; the pass must match the definition evaluated pair by pair from each side.
    let grid = sized_grid([0.11, 0.09], [12, 10]);
    let s = grid.spacing_m[0];
    let mut rng = 0x2545_f491_4f6c_dd1du64;
    let mut jitter = move || {
        rng ^= rng << 13;
        rng ^= rng >> 7;
        rng ^= rng << 17;
        (rng % 1000) as f32 / 1000.0 - 0.5
    };
    let mut pos = grid.rest_positions(0.0, 0.0);
    for row in 5..10 {
        for col in 0..12 {
            pos[grid.index(row, col)] =
                pos[grid.index(9 - row, col)] + Vec3A::new(0.0, 1.2 * s, 0.0);
        }
    }
    for p in &mut pos {
        *p += Vec3A::new(jitter(), jitter(), jitter()) * (0.6 * s);
    }
    let prev: Vec<Vec3A> = pos
        .iter()
        .map(|p| *p + Vec3A::new(jitter(), 0.0, jitter()) * (0.2 * s))
        .collect();
    let w: Vec<f32> = (0..pos.len())
        .map(|i| {
            if i % 7 == 0 {
                0.0
            } else {
                1.0 + (i % 3) as f32
            }
        })
        .collect();
    let d_min = 1.8 * s;
    let mut sc = SelfCollision::new(pos.len(), d_min, 0.5 * d_min, 0.0);
    sc.refresh(&Team::solo(), &pos, &grid);
    assert_pass_matches_definition(&mut sc, &grid, &pos, &prev, &w);
    // Moved by less than the skin allows, without a rebuild: runs and pairs apart when
    // the lists were built may touch now, and must not be skipped.
    let (rebuilds, skin) = (sc.rebuilds, sc.skin_m);
    for p in &mut pos {
        *p += Vec3A::new(jitter(), jitter(), jitter()) * (0.5 * skin);
    }
    sc.refresh(&Team::solo(), &pos, &grid);
    assert_eq!(sc.rebuilds, rebuilds, "the lists were rebuilt");
    assert_pass_matches_definition(&mut sc, &grid, &pos, &prev, &w);
}

/// Checks the pass (relaxation 1.5, friction 0.3) on the current lists against its
/// definition, evaluated for every pair from each side; at least 20 particles touch.
fn assert_pass_matches_definition(
    sc: &mut SelfCollision,
    grid: &Grid,
    pos: &[Vec3A],
    prev: &[Vec3A],
    w: &[f32],
) {
    let (s, d_min) = (grid.spacing_m[0], sc.distance_m);
    let (relaxation, friction) = (1.5, 0.3);
    sc.solve(&Team::solo(), pos, prev, w, relaxation, friction);
    let delta = take_corrections(sc, pos.len());
    assert!(
        take_corrections(sc, pos.len())
            .iter()
            .all(|d| *d == Vec3A::ZERO),
        "taking the corrections did not clear them"
    );
    let mut touching = 0;
    for i in 0..pos.len() {
        let (mut sum, mut n) = (Vec3A::ZERO, 0);
        for j in 0..pos.len() {
            let d = pos[i] - pos[j];
            let len = d.length();
            if i == j
                || w[i] == 0.0
                || len >= d_min
                || grid.rest_distance_sq(i, j) < sc.filter_m * sc.filter_m
            {
                continue;
            }
            let (normal, penetration) = (d / len, d_min - len);
            let share = w[i] / (w[i] + w[j]);
            let slide = (pos[i] - prev[i]) - (pos[j] - prev[j]);
            let tangent = slide - normal * slide.dot(normal);
            let t_len = tangent.length();
            let mut push = normal * (penetration * share);
            if t_len > 1e-12 {
                push -= tangent * (t_len.min(friction * penetration) / t_len * share);
            }
            sum += push;
            n += 1;
        }
        let want = if n > 0 {
            sum * (relaxation / n as f32)
        } else {
            Vec3A::ZERO
        };
        touching += usize::from(n > 0);
        assert!(
            delta[i].distance(want) <= 1e-6 * s,
            "particle {i}: {} vs {want}",
            delta[i]
        );
    }
    assert!(touching > 20, "only {touching} particles in contact");
}

#[test]
fn cached_patch_pairs_keep_the_lists_exact_on_a_crumpling_grid() {
    // An odd 9 x 7 grid squeezed while its far rows are lifted, step by step: pairs
    // four columns apart come within the search radius, and the patch cache must
    // follow.
    let grid = sized_grid([0.08, 0.06], [9, 7]);
    let s = grid.spacing_m[0];
    let rest = grid.rest_positions(0.0, 0.0);
    let d = 1.8 * s;
    let mut lists: Vec<SelfCollision> = [0.0, 0.5, 2.0]
        .iter()
        .map(|&k| SelfCollision::new(rest.len(), d, 0.5 * d, 0.0).with_patch_skin(k * d))
        .collect();
    for step in 0..=20 {
        let t = step as f32 / 20.0;
        let pos: Vec<Vec3A> = rest
            .iter()
            .enumerate()
            .map(|(i, p)| {
                let row = i / grid.nx;
                let lift = if row >= 4 { t * 0.5 * d } else { 0.0 };
                Vec3A::new(p.x * (1.0 - 0.5 * t), p.y + lift, p.z * (1.0 - 0.6 * t))
            })
            .collect();
        for sc in &mut lists {
            let before = sc.rebuilds;
            sc.refresh(&Team::solo(), &pos, &grid);
            if sc.rebuilds > before {
                assert_lists_exact(sc, &pos, &grid);
            }
            // Between rebuilds every pair in contact is still listed.
            for i in 0..pos.len() {
                let listed = &partners(sc, i);
                for j in 0..pos.len() {
                    let apart_at_rest = grid.rest_distance_sq(i, j) >= sc.filter_m * sc.filter_m;
                    if i != j && apart_at_rest && pos[i].distance(pos[j]) < d {
                        assert!(listed.contains(&(j as u32)), "step {step}: {i} {j}");
                    }
                }
            }
        }
        // The cache changes when the far pairs are searched, never what is found.
        let pairs = |sc: &SelfCollision| -> Vec<[u32; 2]> { sc.pairs().collect() };
        assert_eq!(pairs(&lists[0]), pairs(&lists[2]), "step {step}");
        assert_eq!(pairs(&lists[1]), pairs(&lists[2]), "step {step}");
    }
    assert!(
        lists[2].patch_rebuilds < lists[2].rebuilds,
        "the cache was never reused"
    );
    assert!(lists[2].candidate_count() > 0);
}

#[test]
fn refined_neighbour_lists_pair_exactly_the_points_of_cells_two_apart() {
    // A 5 x 10 particle grid folded onto itself, refined 3x.
    let (grid, s, pos) = folded_grid([0.16, 0.36], [5, 10], 0.4);
    for f in [2, 3] {
        let r = crate::refine::Refinement::new(grid, s / f as f32);
        assert_eq!(r.factor, f);
        let mut points = Vec::new();
        r.interpolate(&pos, &mut points);
        let fs = r.fine.min_spacing_m();
        let mut sc = SelfCollision::new(points.len(), 1.8 * fs, 0.9 * fs, 0.0).with_cell_factor(f);
        sc.refresh(&Team::solo(), &points, &r.fine);
        let radius = sc.distance_m + sc.skin_m;
        let cell = |u: usize| {
            let c = |k: usize, n: usize| (k / f).min(n - 2);
            [c(u / r.fine.nx, grid.nz), c(u % r.fine.nx, grid.nx)]
        };
        let want = |u: usize, v: usize| {
            let ([a, b], [c, d]) = (cell(u), cell(v));
            points[u].distance_squared(points[v]) < radius * radius
                && a.abs_diff(c).max(b.abs_diff(d)) >= 2
        };
        assert_lists_exactly(&sc, points.len(), want, &format!("factor {f}"));
    }
}
