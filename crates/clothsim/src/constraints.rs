//! XPBD distance constraints, solved block by block (Gauss–Seidel inside a block).
//!
//! For a constraint C = |x_b − x_a| − rest with compliance α and substep h, one XPBD
//! iteration from λ = 0 moves the pair along n = (x_b − x_a)/|x_b − x_a| by
//! Δλ = −C / (w_a + w_b + α/h²): x_a −= w_a Δλ n, x_b += w_b Δλ n.

use std::ops::Range;

use glam::Vec3A;
use rayon::prelude::*;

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
    /// The blocks, in row order.
    pub blocks: Vec<Block>,
}

impl Constraints {
    /// Number of constraints.
    pub fn len(&self) -> usize {
        self.rest.len()
    }

    /// Appends a constraint between window-relative particles `a`, `b`.
    pub fn push(&mut self, a: usize, b: usize, rest_m: f32) {
        self.a.push(a as u32);
        self.b.push(b as u32);
        self.rest.push(rest_m);
    }

    /// One Gauss–Seidel sweep over all constraints: even blocks in parallel, then odd ones.
    /// `alpha_tilde[kind]` is the compliance divided by h².
    pub fn solve(&self, pos: &mut [Vec3A], inv_mass: &[f32], alpha_tilde: [f32; 3]) {
        for parity in 0..2 {
            let mut windows = Vec::with_capacity(self.blocks.len() / 2 + 1);
            let mut rest: &mut [Vec3A] = pos;
            let mut consumed = 0;
            for block in self.blocks.iter().skip(parity).step_by(2) {
                let (_, tail) = rest.split_at_mut(block.first_particle - consumed);
                let (window, tail) = tail.split_at_mut(block.end_particle - block.first_particle);
                windows.push((block, window));
                rest = tail;
                consumed = block.end_particle;
            }
            windows.into_par_iter().for_each(|(block, window)| {
                let w = &inv_mass[block.first_particle..block.end_particle];
                for kind in Kind::ALL {
                    let range = block.ranges[kind as usize].clone();
                    self.solve_range(range, window, w, alpha_tilde[kind as usize]);
                }
            });
        }
    }

    /// Solves constraints `range` in order on one block's window.
    fn solve_range(&self, range: Range<usize>, pos: &mut [Vec3A], w: &[f32], alpha_tilde: f32) {
        let (a, b, rest) = (
            &self.a[range.clone()],
            &self.b[range.clone()],
            &self.rest[range],
        );
        for ((&a, &b), &rest) in a.iter().zip(b).zip(rest) {
            let (a, b) = (a as usize, b as usize);
            let (wa, wb) = (w[a], w[b]);
            let w_sum = wa + wb;
            if w_sum == 0.0 {
                continue;
            }
            let d = pos[b] - pos[a];
            let len = d.length();
            if len < 1e-9 {
                continue;
            }
            // Δλ / len, so that d · s is the correction along n.
            let s = (len - rest) / (len * (w_sum + alpha_tilde));
            pos[a] += d * (wa * s);
            pos[b] -= d * (wb * s);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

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
        c.solve(&mut pos, &[1.0, 1.0], [0.0; 3]);
        assert!((pos[0].distance(pos[1]) - 1.0).abs() < 1e-6);
        assert!(
            (pos[0].x + pos[1].x - 1.5).abs() < 1e-6,
            "centre of mass moved"
        );
        // A fixed particle does not move; a compliant constraint only goes part of the way.
        let mut pos = vec![Vec3A::ZERO, Vec3A::new(1.5, 0.0, 0.0)];
        c.solve(&mut pos, &[0.0, 1.0], [1.0, 0.0, 0.0]);
        assert_eq!(pos[0], Vec3A::ZERO);
        assert!((pos[1].x - 1.25).abs() < 1e-6);
    }
}
