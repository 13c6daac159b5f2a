//! The self-collision points: the particle grid refined by an integer factor.
//!
//! A coarse cloth's particles are far apart, and point-to-point collision keeps two layers
//! apart only if the collision distance is a good part of the spacing (a layer slips
//! through a cell otherwise), which makes a coarse cloth thick. Colliding points of a
//! finer grid instead, bilinearly interpolated from the particles, keeps a thin cloth's
//! thickness at any resolution. A collision point u at weights b_k over the corners k of
//! its cell moves by δ_u; each particle moves by the weighted mean Σ b_ku δ_u / Σ b_ku over
//! the points in contact around it, which moves a layer pushed uniformly by exactly δ.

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
    /// Refines `coarse` so that the point spacing is at most `max_spacing_m`.
    pub fn new(coarse: Grid, max_spacing_m: f32) -> Self {
        let ratio =
            f64::from(coarse.spacing_m[0].max(coarse.spacing_m[1])) / f64::from(max_spacing_m);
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

    /// Interpolates per-particle values `x` at every collision point into `out`.
    pub fn interpolate<T>(&self, x: &[T], out: &mut Vec<T>)
    where
        T: Copy + std::ops::Mul<f32, Output = T> + std::ops::Add<Output = T>,
    {
        out.clear();
        out.extend((0..self.fine.len()).map(|u| {
            let [a, b, c, d] = self.weights(u);
            x[a.0] * a.1 + x[b.0] * b.1 + x[c.0] * c.1 + x[d.0] * d.1
        }));
    }

    /// Generalised inverse mass of each collision point, Σ b_k² w_k (the inverse mass a
    /// point moved through its corners responds with), into `out`.
    pub fn point_inv_mass(&self, inv_mass: &[f32], out: &mut Vec<f32>) {
        out.clear();
        out.extend((0..self.fine.len()).map(|u| {
            self.weights(u)
                .iter()
                .map(|&(k, b)| b * b * inv_mass[k])
                .sum::<f32>()
        }));
    }

    /// Spreads the collision points' corrections `delta` back to the particles. A point u
    /// with generalised inverse mass W_u = Σ b² w moves by δ_u when its corner k moves by
    /// w_k b_ku / W_u · δ_u; each particle takes the mean of these over the points in
    /// contact around it (`out` has one entry per particle; `count` is scratch).
    pub fn spread(
        &self,
        delta: &[Vec3A],
        point_inv_mass: &[f32],
        inv_mass: &[f32],
        out: &mut [Vec3A],
        count: &mut Vec<f32>,
    ) {
        count.clear();
        count.resize(out.len(), 0.0);
        out.fill(Vec3A::ZERO);
        for (u, d) in delta.iter().enumerate() {
            let w_u = point_inv_mass[u];
            if *d == Vec3A::ZERO || w_u <= 0.0 {
                continue;
            }
            for (k, b) in self.weights(u) {
                if b > 0.0 {
                    out[k] += *d * (inv_mass[k] * b / w_u);
                    count[k] += 1.0;
                }
            }
        }
        for (o, &n) in out.iter_mut().zip(count.iter()) {
            if n > 0.0 {
                *o /= n;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ClothParams;

    fn grid(nx: usize, nz: usize) -> Grid {
        Grid::new(&ClothParams {
            grid: Some([nx, nz]),
            ..ClothParams::default()
        })
    }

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
        assert_eq!(Refinement::new(grid(96, 58), 0.0125).factor, 1);
    }

    #[test]
    fn a_push_on_one_point_moves_that_point_by_it() {
        let r = Refinement::new(grid(6, 4), 0.04);
        assert!(r.factor > 1);
        let coarse = r.coarse.rest_positions(0.0, 0.0);
        let w = vec![2.0; r.coarse.len()];
        let mut wp = Vec::new();
        r.point_inv_mass(&w, &mut wp);
        let push = Vec3A::new(0.0, 0.003, 0.001);
        // A point inside a cell, off its centre.
        let u = (r.factor + 1) * r.fine.nx + 2 * r.factor + 1;
        let mut delta = vec![Vec3A::ZERO; r.fine.len()];
        delta[u] = push;
        let mut out = vec![Vec3A::ZERO; r.coarse.len()];
        r.spread(&delta, &wp, &w, &mut out, &mut Vec::new());
        let moved: Vec<Vec3A> = coarse.iter().zip(&out).map(|(p, d)| *p + *d).collect();
        let (mut a, mut b) = (Vec::new(), Vec::new());
        r.interpolate(&coarse, &mut a);
        r.interpolate(&moved, &mut b);
        assert!((b[u] - a[u]).distance(push) < 1e-7, "moved {}", b[u] - a[u]);
        assert_eq!(out.iter().filter(|d| **d != Vec3A::ZERO).count(), 4);
    }
}
