//! The particle grid: rest layout and the constraints built from it.
//!
//! Particle index = row * nx + col; columns run along x, rows along z. The constraints are
//! FleX's "spring grid": stretch between grid neighbours, shear across the diagonals of
//! each cell, bending between particles two apart along a row or column.

use glam::Vec3A;

use crate::ClothParams;
use crate::constraints::{Block, Constraints, Kind};

/// Grid dimensions and spacing of a cloth.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Grid {
    /// Particles per row (along x).
    pub nx: usize,
    /// Rows (along z).
    pub nz: usize,
    /// Rest spacing along x and z, metres: size / (n − 1).
    pub spacing_m: [f32; 2],
}

impl Grid {
    /// The grid of validated cloth parameters.
    pub fn new(cloth: &ClothParams) -> Self {
        let [nx, nz] = cloth.grid_dims();
        Self {
            nx,
            nz,
            spacing_m: [
                cloth.size_m[0] / (nx - 1) as f32,
                cloth.size_m[1] / (nz - 1) as f32,
            ],
        }
    }

    /// Number of particles.
    pub fn len(&self) -> usize {
        self.nx * self.nz
    }

    /// The smaller of the two spacings, metres.
    pub fn min_spacing_m(&self) -> f32 {
        self.spacing_m[0].min(self.spacing_m[1])
    }

    /// Index of the particle at `row`, `col`.
    pub fn index(&self, row: usize, col: usize) -> usize {
        row * self.nx + col
    }

    /// Flat rest layout at height `y_m`, centred at the origin and rotated about +y by
    /// `rotation_rad` (x' = x cos θ + z sin θ, z' = −x sin θ + z cos θ).
    pub fn rest_positions(&self, y_m: f32, rotation_rad: f32) -> Vec<Vec3A> {
        let (sin, cos) = rotation_rad.sin_cos();
        let half = [
            0.5 * self.spacing_m[0] * (self.nx - 1) as f32,
            0.5 * self.spacing_m[1] * (self.nz - 1) as f32,
        ];
        let mut out = Vec::with_capacity(self.len());
        for row in 0..self.nz {
            for col in 0..self.nx {
                let x = col as f32 * self.spacing_m[0] - half[0];
                let z = row as f32 * self.spacing_m[1] - half[1];
                out.push(Vec3A::new(x * cos + z * sin, y_m, -x * sin + z * cos));
            }
        }
        out
    }

    /// Squared distance of two particles in the flat rest shape, m².
    pub fn rest_distance_sq(&self, i: usize, j: usize) -> f32 {
        let dc = (i % self.nx).abs_diff(j % self.nx) as f32 * self.spacing_m[0];
        let dr = (i / self.nx).abs_diff(j / self.nx) as f32 * self.spacing_m[1];
        dc * dc + dr * dr
    }

    /// Stretch, shear and bending constraints, grouped into blocks of `block_rows` rows.
    ///
    /// A constraint belongs to the block of its lower row, so block b touches its own rows
    /// and the two below it; with at least 2 rows per block, blocks b and b + 2 share no
    /// particle and can be solved at the same time.
    pub fn constraints(&self, block_rows: usize) -> Constraints {
        let (nx, nz) = (self.nx, self.nz);
        let [sx, sz] = self.spacing_m;
        let diag = (sx * sx + sz * sz).sqrt();
        let mut c = Constraints::default();
        let mut first_row = 0;
        while first_row < nz {
            let end_row = (first_row + block_rows).min(nz);
            let window_end_row = (end_row + 2).min(nz);
            let offset = first_row * nx;
            let mut block = Block {
                first_particle: offset,
                end_particle: window_end_row * nx,
                ranges: Default::default(),
            };
            for kind in Kind::ALL {
                let start = c.len();
                for row in first_row..end_row {
                    let id = |r: usize, col: usize| self.index(r, col) - offset;
                    match kind {
                        Kind::Stretch => {
                            for col in independent_order(nx - 1, 1) {
                                c.push(id(row, col), id(row, col + 1), sx);
                            }
                            if row + 1 < nz {
                                for col in 0..nx {
                                    c.push(id(row, col), id(row + 1, col), sz);
                                }
                            }
                        }
                        Kind::Shear if row + 1 < nz => {
                            for col in 0..nx - 1 {
                                c.push(id(row, col), id(row + 1, col + 1), diag);
                            }
                            for col in 0..nx - 1 {
                                c.push(id(row, col + 1), id(row + 1, col), diag);
                            }
                        }
                        Kind::Shear => {}
                        Kind::Bend => {
                            for col in independent_order(nx.saturating_sub(2), 2) {
                                c.push(id(row, col), id(row, col + 2), 2.0 * sx);
                            }
                            if row + 2 < nz {
                                for col in 0..nx {
                                    c.push(id(row, col), id(row + 2, col), 2.0 * sz);
                                }
                            }
                        }
                    }
                }
                block.ranges[kind as usize] = start..c.len();
            }
            c.push_block(block);
            first_row = end_row;
        }
        c.finish();
        c
    }
}

/// Columns `0..n` of constraints spanning `span` columns, ordered so that consecutive ones
/// share no particle (first the columns c with (c / span) even, then the odd ones). The
/// sweep is still Gauss–Seidel, but the processor can overlap neighbouring constraints
/// instead of waiting for each square root and division in turn.
fn independent_order(n: usize, span: usize) -> impl Iterator<Item = usize> {
    let phase = move |p: usize| (0..n).filter(move |c| (c / span) % 2 == p);
    phase(0).chain(phase(1))
}

/// A grid of `nx` × `nz` particles with the default cloth otherwise, for the tests here and
/// in [`crate::refine`].
#[cfg(test)]
pub(crate) fn grid(nx: usize, nz: usize) -> Grid {
    Grid::new(&ClothParams {
        grid: Some([nx, nz]),
        ..ClothParams::default()
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn constraint_counts_match_the_spring_grid() {
        let (nx, nz) = (7, 5);
        let c = grid(nx, nz).constraints(2);
        let count =
            |k: Kind| -> usize { c.blocks().iter().map(|b| b.ranges[k as usize].len()).sum() };
        assert_eq!(count(Kind::Stretch), (nx - 1) * nz + nx * (nz - 1));
        assert_eq!(count(Kind::Shear), 2 * (nx - 1) * (nz - 1));
        assert_eq!(count(Kind::Bend), (nx - 2) * nz + nx * (nz - 2));
    }

    #[test]
    fn rest_lengths_match_the_rest_layout() {
        let g = grid(6, 4);
        let rest = g.rest_positions(0.01, 0.3);
        let c = g.constraints(2);
        for b in c.blocks() {
            for k in 0..c.len() {
                if b.ranges.iter().any(|r| r.contains(&k)) {
                    let (a, b_, rest_m) = c.get(k);
                    let (i, j) = (a + b.first_particle, b_ + b.first_particle);
                    assert!(i < b.end_particle && j < b.end_particle);
                    let d = rest[i].distance(rest[j]);
                    assert!((d - rest_m).abs() < 1e-5, "constraint {k}: {d} vs {rest_m}");
                    assert!((g.rest_distance_sq(i, j) - d * d).abs() < 1e-6);
                }
            }
        }
    }

    #[test]
    fn same_parity_blocks_share_no_particle() {
        let c = grid(5, 11).constraints(2);
        for (b, x) in c.blocks().iter().enumerate() {
            if let Some(y) = c.blocks().get(b + 2) {
                assert!(x.end_particle <= y.first_particle);
            }
        }
    }
}
