//! Index sets derived from the particle grid: the fold's A/B pairs, keypoints, corners.

use glam::Vec3A;

use crate::config::{KeypointLayout, KeypointOrigin, ObservationConfig};
use crate::env::NUM_PICKERS;

/// Particle index of (row, col) in an `nx`-wide grid (row along z, col along x).
pub fn index(nx: usize, row: usize, col: usize) -> usize {
    row * nx + col
}

/// The fold's pairs `(a, b)`: group A is the left half of the columns, group B the right
/// half mirrored (column `nx − 1 − c` pairs with column `c`), row by row. With an odd `nx`
/// the middle column belongs to neither.
pub fn fold_pairs(grid: [usize; 2]) -> Vec<(usize, usize)> {
    let [nx, nz] = grid;
    let mut pairs = Vec::with_capacity(nz * (nx / 2));
    for row in 0..nz {
        for c in 0..nx / 2 {
            pairs.push((index(nx, row, c), index(nx, row, nx - 1 - c)));
        }
    }
    pairs
}

/// The four corners `[row 0 col 0, row nz−1 col 0, row 0 col nx−1, row nz−1 col nx−1]`:
/// the A side's two corners, then the B side's in the same row order.
pub fn corners(grid: [usize; 2]) -> [usize; 4] {
    let [nx, nz] = grid;
    [
        index(nx, 0, 0),
        index(nx, nz - 1, 0),
        index(nx, 0, nx - 1),
        index(nx, nz - 1, nx - 1),
    ]
}

/// The particles whose positions form the keypoint observation, in order.
pub fn keypoint_indices(grid: [usize; 2], config: &ObservationConfig) -> Vec<usize> {
    let [nx, nz] = grid;
    match config.keypoints {
        KeypointLayout::Grid => {
            let [kc, kr] = config.keypoint_grid;
            let spread = |k: usize, n: usize, i: usize| -> usize {
                if k <= 1 {
                    (n - 1) / 2
                } else {
                    ((i * (n - 1)) as f64 / (k - 1) as f64).round() as usize
                }
            };
            let mut out = Vec::with_capacity(kc * kr);
            for r in 0..kr {
                for c in 0..kc {
                    out.push(index(nx, spread(kr, nz, r), spread(kc, nx, c)));
                }
            }
            out
        }
        // SoftGym's `_get_key_point_idx` order: two corners of one edge, then the other two.
        KeypointLayout::Corners => vec![
            index(nx, 0, 0),
            index(nx, 0, nx - 1),
            index(nx, nz - 1, 0),
            index(nx, nz - 1, nx - 1),
        ],
    }
}

/// The keypoints as a row-major grid of columns × rows: the configured grid, or 2 × 2 for
/// the corners.
pub fn keypoint_mesh(config: &ObservationConfig) -> [usize; 2] {
    match config.keypoints {
        KeypointLayout::Grid => config.keypoint_grid,
        KeypointLayout::Corners => [2, 2],
    }
}

/// Length of a keypoint vector of `k` keypoints written with `origin`: 3 × (k + pickers),
/// or 3 × (pickers × k + pickers) with the keypoints seen from each picker.
pub fn keypoint_vector_len(k: usize, origin: KeypointOrigin) -> usize {
    match origin {
        KeypointOrigin::World | KeypointOrigin::Cloth => 3 * (k + NUM_PICKERS),
        KeypointOrigin::Pickers => 3 * (NUM_PICKERS * k + NUM_PICKERS),
    }
}

/// The `k` keypoints' and then the pickers' positions in a keypoint vector written with
/// `origin`: world positions for `world`, positions from the cloth's centre otherwise (for
/// `pickers`, picker 0's offsets plus its position from the centre). `None` when the
/// vector's length is not the one `origin` writes for `k` keypoints.
pub fn keypoint_positions(vector: &[f32], k: usize, origin: KeypointOrigin) -> Option<Vec<Vec3A>> {
    if vector.len() != keypoint_vector_len(k, origin) {
        return None;
    }
    let at = |i: usize| Vec3A::new(vector[3 * i], vector[3 * i + 1], vector[3 * i + 2]);
    // Where the pickers' positions start, and what turns the first k values into
    // positions: nothing, or picker 0's position from the centre (its offsets come first).
    let (pickers, shift) = match origin {
        KeypointOrigin::World | KeypointOrigin::Cloth => (k, Vec3A::ZERO),
        KeypointOrigin::Pickers => (NUM_PICKERS * k, at(NUM_PICKERS * k)),
    };
    let keypoints = (0..k).map(|i| at(i) + shift);
    Some(
        keypoints
            .chain((pickers..pickers + NUM_PICKERS).map(at))
            .collect(),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pairs_mirror_columns_row_by_row() {
        let pairs = fold_pairs([5, 2]);
        assert_eq!(pairs, vec![(0, 4), (1, 3), (5, 9), (6, 8)]);
    }

    #[test]
    fn keypoint_grid_includes_corners_and_is_even() {
        let cfg = ObservationConfig::default();
        let idx = keypoint_indices([49, 30], &cfg);
        assert_eq!(idx.len(), 24);
        for c in corners([49, 30]) {
            assert!(idx.contains(&c), "corner {c} missing");
        }
        // Columns of the first row are evenly spaced (rounded): 0, 10 (9.6), 19, 29, 38, 48.
        let cols: Vec<usize> = idx[..6].iter().map(|i| i % 49).collect();
        assert_eq!(cols, vec![0, 10, 19, 29, 38, 48]);
        let mut sorted = idx.clone();
        sorted.sort_unstable();
        sorted.dedup();
        assert_eq!(sorted.len(), 24, "keypoints must be distinct");
    }

    #[test]
    fn corner_layout_has_four_points() {
        let cfg = ObservationConfig {
            keypoints: KeypointLayout::Corners,
            ..Default::default()
        };
        assert_eq!(keypoint_indices([10, 6], &cfg), vec![0, 9, 50, 59]);
    }
}
