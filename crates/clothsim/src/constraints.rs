//! XPBD distance constraints, solved block by block (Gauss–Seidel inside a block).
//!
//! For a constraint C = |x_b − x_a| − rest with compliance α and substep h, one XPBD
//! iteration from λ = 0 moves the pair along n = (x_b − x_a)/|x_b − x_a| by
//! Δλ = −C / (w_a + w_b + α/h²): x_a −= w_a Δλ n, x_b += w_b Δλ n.

use std::ops::Range;

use glam::{Mat4, Vec3A, Vec4};

use crate::team::{SplitMut, Team};

/// The three constraint families of the spring grid.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Kind {
    /// Grid neighbours.
    Stretch = 0,
    /// Cell diagonals.
    Shear = 1,
    /// Neighbours two apart along a row or column.
    Bend = 2,
}

impl Kind {
    /// Solve order within a block.
    pub const ALL: [Kind; 3] = [Kind::Stretch, Kind::Shear, Kind::Bend];
}

/// A group of rows solved sequentially. Particle indices of its constraints are relative to
/// `first_particle`; it touches only particles `first_particle..end_particle`.
#[derive(Clone, Debug, Default, PartialEq)]
pub(crate) struct Block {
    /// First particle of the window this block writes.
    pub first_particle: usize,
    /// One past the last particle of the window.
    pub end_particle: usize,
    /// Constraint ranges of each kind (indexed by `Kind as usize`).
    pub ranges: [Range<usize>; 3],
}

/// Distance constraints as flat arrays, ordered block by block and kind by kind.
#[derive(Clone, Debug, Default, PartialEq)]
pub(crate) struct Constraints {
    /// First particle, relative to its block's window.
    pub a: Vec<u32>,
    /// Second particle, relative to its block's window.
    pub b: Vec<u32>,
    /// Rest length, metres.
    pub rest: Vec<f32>,
    /// Whether constraints k..k + 4 share no particle (so they can be solved at once);
    /// filled by [`Self::finish`].
    independent4: Vec<bool>,
    /// The blocks, in row order.
    pub blocks: Vec<Block>,
}

impl Constraints {
    /// Number of constraints.
    pub fn len(&self) -> usize {
        self.rest.len()
    }

    /// Marks the runs of four constraints that share no particle; call once all are
    /// pushed.
    pub fn finish(&mut self) {
        self.independent4 = (0..self.len())
            .map(|k| {
                let end = (k + 4).min(self.len());
                let mut ids: Vec<u32> = self.a[k..end]
                    .iter()
                    .chain(&self.b[k..end])
                    .copied()
                    .collect();
                ids.sort_unstable();
                ids.dedup();
                end == k + 4 && ids.len() == 8
            })
            .collect();
    }

    /// Appends a constraint between window-relative particles `a`, `b`.
    pub fn push(&mut self, a: usize, b: usize, rest_m: f32) {
        self.a.push(a as u32);
        self.b.push(b as u32);
        self.rest.push(rest_m);
    }

    /// One Gauss–Seidel sweep over all constraints: even blocks in parallel, then odd ones.
    /// `alpha_tilde[kind]` is the compliance divided by h².
    pub fn solve(&self, team: &Team, pos: &mut [Vec3A], inv_mass: &[f32], alpha_tilde: [f32; 3]) {
        // Blocks of one parity must write disjoint windows, in order.
        let disjoint = |parity: usize| {
            let ends = self.blocks.iter().skip(parity).step_by(2);
            let starts = self.blocks.iter().skip(parity + 2).step_by(2);
            ends.zip(starts)
                .all(|(a, b)| a.end_particle <= b.first_particle)
        };
        assert!(disjoint(0) && disjoint(1), "constraint blocks overlap");
        let pos = SplitMut::new(pos);
        for parity in 0..2 {
            team.for_each((self.blocks.len() + 1 - parity) / 2, |k| {
                let block = &self.blocks[parity + 2 * k];
                let window = block.first_particle..block.end_particle;
                // SAFETY: the blocks of one parity write disjoint windows (checked above).
                let (window, w) = (unsafe { pos.part(window.clone()) }, &inv_mass[window]);
                for kind in Kind::ALL {
                    let range = block.ranges[kind as usize].clone();
                    self.solve_range(range, window, w, alpha_tilde[kind as usize]);
                }
            });
        }
    }

    /// Solves constraints `range` in order on one block's window: four at a time where
    /// four in a row share no particle (the same result as one by one, up to rounding),
    /// else one by one.
    fn solve_range(&self, range: Range<usize>, pos: &mut [Vec3A], w: &[f32], alpha_tilde: f32) {
        let mut k = range.start;
        while k < range.end {
            if k + 4 <= range.end && self.independent4.get(k) == Some(&true) {
                self.solve_four(k, pos, w, alpha_tilde);
                k += 4;
            } else {
                self.solve_one(k, pos, w, alpha_tilde);
                k += 1;
            }
        }
    }

    /// Solves constraint `k`.
    fn solve_one(&self, k: usize, pos: &mut [Vec3A], w: &[f32], alpha_tilde: f32) {
        let (a, b) = (self.a[k] as usize, self.b[k] as usize);
        let (wa, wb) = (w[a], w[b]);
        let w_sum = wa + wb;
        if w_sum == 0.0 {
            return;
        }
        let d = pos[b] - pos[a];
        let len = d.length();
        if len < 1e-9 {
            return;
        }
        // Δλ / len, so that d · s is the correction along n.
        let s = (len - self.rest[k]) / (len * (w_sum + alpha_tilde));
        pos[a] += d * (wa * s);
        pos[b] -= d * (wb * s);
    }

    /// Solves constraints `k..k + 4`, which share no particle, at once (SIMD lanes).
    fn solve_four(&self, k: usize, pos: &mut [Vec3A], w: &[f32], alpha_tilde: f32) {
        let (a, b) = (&self.a[k..k + 4], &self.b[k..k + 4]);
        let (a0, a1, a2, a3) = (a[0] as usize, a[1] as usize, a[2] as usize, a[3] as usize);
        let (b0, b1, b2, b3) = (b[0] as usize, b[1] as usize, b[2] as usize, b[3] as usize);
        let (pa0, pa1, pa2, pa3) = (pos[a0], pos[a1], pos[a2], pos[a3]);
        let (pb0, pb1, pb2, pb3) = (pos[b0], pos[b1], pos[b2], pos[b3]);
        let (d0, d1, d2, d3) = (pb0 - pa0, pb1 - pa1, pb2 - pa2, pb3 - pa3);
        // Rows of the transpose: x, y and z of the four differences.
        let t = Mat4::from_cols(
            d0.extend(0.0),
            d1.extend(0.0),
            d2.extend(0.0),
            d3.extend(0.0),
        )
        .transpose();
        let len = (t.x_axis * t.x_axis + t.y_axis * t.y_axis + t.z_axis * t.z_axis).sqrt();
        let wa = Vec4::new(w[a0], w[a1], w[a2], w[a3]);
        let wb = Vec4::new(w[b0], w[b1], w[b2], w[b3]);
        let w_sum = wa + wb;
        let rest = Vec4::from_slice(&self.rest[k..k + 4]);
        let s = (len - rest) / (len * (w_sum + Vec4::splat(alpha_tilde)));
        let skip = w_sum.cmpeq(Vec4::ZERO) | len.cmplt(Vec4::splat(1e-9));
        let s = Vec4::select(skip, Vec4::ZERO, s);
        let (sa, sb) = (wa * s, wb * s);
        pos[a0] = pa0 + d0 * sa.x;
        pos[b0] = pb0 - d0 * sb.x;
        pos[a1] = pa1 + d1 * sa.y;
        pos[b1] = pb1 - d1 * sb.y;
        pos[a2] = pa2 + d2 * sa.z;
        pos[b2] = pb2 - d2 * sb.z;
        pos[a3] = pa3 + d3 * sa.w;
        pos[b3] = pb3 - d3 * sb.w;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn four_at_once_match_one_by_one() {
        // Four disjoint pairs (stretched, compressed, one fixed end, both fixed) then a
        // fifth sharing a particle, which must go one by one after them.
        let mut c = Constraints::default();
        for (a, b, rest) in [
            (0, 1, 1.0),
            (2, 3, 0.5),
            (4, 5, 2.0),
            (6, 7, 1.0),
            (1, 2, 1.0),
        ] {
            c.push(a, b, rest);
        }
        c.blocks.push(Block {
            first_particle: 0,
            end_particle: 8,
            ranges: [0..5, 5..5, 5..5],
        });
        c.finish();
        assert_eq!(c.independent4[..2], [true, false]);
        let pos: Vec<Vec3A> = (0..8)
            .map(|i| Vec3A::new(i as f32 * 0.7, (i * i) as f32 * 0.1, 0.3 - i as f32 * 0.2))
            .collect();
        let w = [1.0, 0.5, 1.0, 2.0, 0.0, 1.0, 0.0, 0.0];
        let mut together = pos.clone();
        c.solve(&Team::solo(), &mut together, &w, [0.1, 0.0, 0.0]);
        let mut single = pos.clone();
        for k in 0..5 {
            c.solve_one(k, &mut single, &w, 0.1);
        }
        for (t, s) in together.iter().zip(&single) {
            assert!(t.distance(*s) < 1e-6, "{t} vs {s}");
        }
        assert_ne!(together, pos, "nothing moved");
        assert_eq!(together[6..], pos[6..], "fixed particles moved");
    }

    #[test]
    fn a_stretched_pair_returns_to_rest_length() {
        let mut c = Constraints::default();
        c.push(0, 1, 1.0);
        c.blocks.push(Block {
            first_particle: 0,
            end_particle: 2,
            ranges: [0..1, 1..1, 1..1],
        });
        let mut pos = vec![Vec3A::ZERO, Vec3A::new(1.5, 0.0, 0.0)];
        c.solve(&Team::solo(), &mut pos, &[1.0, 1.0], [0.0; 3]);
        assert!((pos[0].distance(pos[1]) - 1.0).abs() < 1e-6);
        assert!(
            (pos[0].x + pos[1].x - 1.5).abs() < 1e-6,
            "centre of mass moved"
        );
        // A fixed particle does not move; a compliant constraint only goes part of the way.
        let mut pos = vec![Vec3A::ZERO, Vec3A::new(1.5, 0.0, 0.0)];
        c.solve(&Team::solo(), &mut pos, &[0.0, 1.0], [1.0, 0.0, 0.0]);
        assert_eq!(pos[0], Vec3A::ZERO);
        assert!((pos[1].x - 1.25).abs() < 1e-6);
    }
}
