//! The self-collision points: the particle grid refined by an integer factor.
//!
//! A coarse cloth's particles are far apart, and point-to-point collision keeps two layers
//! apart only if the collision distance is a good part of the spacing (a layer slips
//! through a cell otherwise), which makes a coarse cloth thick. Colliding points of a
//! finer grid instead, bilinearly interpolated from the particles, keeps a thin cloth's
//! thickness at any resolution. A contact between two points is a constraint on the
//! corners of their cells (see `SelfCollision::solve_refined`).

use glam::Vec3A;

use crate::grid::Grid;

/// A grid refined by `factor` (1: the particles themselves).
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct Refinement {
    /// Refinement factor along both axes (at least 1).
    pub factor: usize,
    /// The particle grid.
    pub coarse: Grid,
    /// The collision-point grid: (n − 1) · factor + 1 points per axis.
    pub fine: Grid,
}

impl Refinement {
    /// Refines `coarse` so that the smaller point spacing is at most `max_spacing_m`.
    pub fn new(coarse: Grid, max_spacing_m: f32) -> Self {
        let ratio = f64::from(coarse.min_spacing_m()) / f64::from(max_spacing_m);
        // A few parts per million of slack, so that a spacing equal to the limit (up to
        // rounding) is not refined.
        let factor = (ratio * (1.0 - 1e-6)).ceil().clamp(1.0, 1e6) as usize;
        let fine = Grid {
            nx: (coarse.nx - 1) * factor + 1,
            nz: (coarse.nz - 1) * factor + 1,
            spacing_m: coarse.spacing_m.map(|s| s / factor as f32),
        };
        Self {
            factor,
            coarse,
            fine,
        }
    }

    /// The cell (row, col of its first corner) and in-cell fractions of fine index `i`
    /// along one axis of `n` coarse points.
    fn axis(&self, fine_index: usize, n: usize) -> (usize, f32) {
        let cell = (fine_index / self.factor).min(n - 2);
        let t = (fine_index - cell * self.factor) as f32 / self.factor as f32;
        (cell, t)
    }

    /// Corner indices and bilinear weights of collision point `u`.
    #[inline]
    pub fn weights(&self, u: usize) -> [(usize, f32); 4] {
        let (row, tz) = self.axis(u / self.fine.nx, self.coarse.nz);
        let (col, tx) = self.axis(u % self.fine.nx, self.coarse.nx);
        let i = row * self.coarse.nx + col;
        let nx = self.coarse.nx;
        [
            (i, (1.0 - tz) * (1.0 - tx)),
            (i + 1, (1.0 - tz) * tx),
            (i + nx, tz * (1.0 - tx)),
            (i + nx + 1, tz * tx),
        ]
    }

    /// Interpolates particle positions `x` at every collision point into `out`.
    pub fn interpolate(&self, x: &[Vec3A], out: &mut Vec<Vec3A>) {
        out.clear();
        out.extend((0..self.fine.len()).map(|u| {
            let [a, b, c, d] = self.weights(u);
            x[a.0] * a.1 + x[b.0] * b.1 + x[c.0] * c.1 + x[d.0] * d.1
        }));
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grid::grid;

    #[test]
    fn refined_points_lie_on_the_finer_rest_grid() {
        let r = Refinement::new(grid(16, 10), 0.0125);
        assert_eq!(r.factor, 4);
        assert_eq!([r.fine.nx, r.fine.nz], [61, 37]);
        let coarse = r.coarse.rest_positions(0.01, 0.2);
        let want = r.fine.rest_positions(0.01, 0.2);
        let mut got = Vec::new();
        r.interpolate(&coarse, &mut got);
        let err = got
            .iter()
            .zip(&want)
            .map(|(a, b)| a.distance(*b))
            .fold(0.0f32, f32::max);
        assert!(err < 1e-5, "max error {err} m");
        assert_eq!(Refinement::new(grid(49, 30), 0.0125).factor, 1);
    }
}
