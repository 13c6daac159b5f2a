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
///
/// Built by [`Self::push`] and [`Self::push_block`], then [`Self::finish`], which checks
/// every index against its block's window once so that the sweep need not.
#[derive(Clone, Debug, Default, PartialEq)]
pub(crate) struct Constraints {
    /// First particle, relative to its block's window.
    a: Vec<u32>,
    /// Second particle, relative to its block's window.
    b: Vec<u32>,
    /// Rest length, metres.
    rest: Vec<f32>,
    /// At constraint k, how many runs of four constraints that share no particle (so each
    /// run can be solved at once) follow back to back before a constraint must go alone;
    /// stops at the end of k's range. Filled by [`Self::finish`].
    quad_runs: Vec<u32>,
    /// The blocks, in row order.
    blocks: Vec<Block>,
    /// Particles the blocks' windows reach (`0..particles`). Set by [`Self::finish`].
    particles: usize,
    /// Whether [`Self::finish`] ran after the last push.
    finished: bool,
}

impl Constraints {
    /// Number of constraints.
    pub fn len(&self) -> usize {
        self.rest.len()
    }

    /// The blocks, in row order.
    #[cfg(test)]
    pub fn blocks(&self) -> &[Block] {
        &self.blocks
    }

    /// Constraint k: window-relative particles and rest length.
    #[cfg(test)]
    pub fn get(&self, k: usize) -> (usize, usize, f32) {
        (self.a[k] as usize, self.b[k] as usize, self.rest[k])
    }

    /// Appends a constraint between window-relative particles `a`, `b`.
    pub fn push(&mut self, a: usize, b: usize, rest_m: f32) {
        self.a.push(a as u32);
        self.b.push(b as u32);
        self.rest.push(rest_m);
        self.finished = false;
    }

    /// Appends a block (its ranges index constraints pushed so far or later).
    pub fn push_block(&mut self, block: Block) {
        self.blocks.push(block);
        self.finished = false;
    }

    /// Checks that same-parity blocks write disjoint windows and every block's constraints
    /// lie in its window, and marks the runs of four constraints that share no particle;
    /// call once all are pushed.
    ///
    /// # Panics
    /// If blocks of one parity overlap, a range runs past the constraints or a constraint
    /// indexes past its window.
    pub fn finish(&mut self) {
        // Blocks of one parity must write disjoint windows, in order.
        let disjoint = |parity: usize| {
            let ends = self.blocks.iter().skip(parity).step_by(2);
            let starts = self.blocks.iter().skip(parity + 2).step_by(2);
            ends.zip(starts)
                .all(|(a, b)| a.end_particle <= b.first_particle)
        };
        assert!(disjoint(0) && disjoint(1), "constraint blocks overlap");
        self.particles = self
            .blocks
            .iter()
            .map(|b| b.end_particle)
            .max()
            .unwrap_or(0);
        let n = self.len();
        for block in &self.blocks {
            assert!(block.first_particle <= block.end_particle, "empty window");
            let window = block.end_particle - block.first_particle;
            for range in &block.ranges {
                assert!(
                    range.start <= range.end && range.end <= n,
                    "range {range:?}"
                );
                for k in range.clone() {
                    let (a, b) = (self.a[k] as usize, self.b[k] as usize);
                    assert!(
                        a < window && b < window,
                        "constraint {k} outside its window"
                    );
                }
            }
        }
        let independent4 = |k: usize| {
            let mut ids: Vec<u32> = self.a[k..k + 4]
                .iter()
                .chain(&self.b[k..k + 4])
                .copied()
                .collect();
            ids.sort_unstable();
            ids.dedup();
            ids.len() == 8
        };
        self.quad_runs = vec![0; n];
        for block in &self.blocks {
            for range in &block.ranges {
                // From the back, so each start sees the run after its quad.
                for k in range.clone().rev() {
                    if k + 4 <= range.end && independent4(k) {
                        let after = if k + 4 < range.end {
                            self.quad_runs[k + 4]
                        } else {
                            0
                        };
                        self.quad_runs[k] = after + 1;
                    }
                }
            }
        }
        self.finished = true;
    }

    /// One Gauss–Seidel sweep over all constraints: even blocks in parallel, then odd ones.
    /// `alpha_tilde[kind]` is the compliance divided by h².
    pub fn solve(&self, team: &Team, pos: &mut [Vec3A], inv_mass: &[f32], alpha_tilde: [f32; 3]) {
        assert!(self.finished, "constraints not finished");
        assert!(
            self.particles <= pos.len() && self.particles <= inv_mass.len(),
            "fewer particles than constraints use"
        );
        let pos = SplitMut::new(pos);
        for parity in 0..2 {
            team.for_each((self.blocks.len() + 1 - parity) / 2, |k| {
                let block = &self.blocks[parity + 2 * k];
                let window = block.first_particle..block.end_particle;
                // SAFETY: the blocks of one parity write disjoint windows (checked by
                // `finish`).
                let (window, w) = (unsafe { pos.part(window.clone()) }, &inv_mass[window]);
                // Without held particles every inverse mass is the same (the usual case).
                let uniform = w.iter().fold(true, |same, &x| same & (x == w[0]));
                for kind in Kind::ALL {
                    let range = block.ranges[kind as usize].clone();
                    let alpha = alpha_tilde[kind as usize];
                    if uniform {
                        self.solve_range::<true>(range, window, w, alpha);
                    } else {
                        self.solve_range::<false>(range, window, w, alpha);
                    }
                }
            });
        }
    }

    /// Solves constraints `range` of a block in order on its window: four at a time where
    /// four in a row share no particle (the same result as one by one, up to rounding),
    /// else one by one. `UNIFORM`: every inverse mass of the window is `w[0]`.
    fn solve_range<const UNIFORM: bool>(
        &self,
        range: Range<usize>,
        pos: &mut [Vec3A],
        w: &[f32],
        alpha_tilde: f32,
    ) {
        let mut k = range.start;
        while k < range.end {
            for _ in 0..self.quad_runs[k] {
                // SAFETY: `finish` checked that the constraints of this block's ranges
                // index its window, which `pos` and `w` are.
                unsafe { self.solve_four::<UNIFORM>(k, pos, w, alpha_tilde) };
                k += 4;
            }
            if k < range.end {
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
    ///
    /// # Safety
    /// Their particles must index `pos` and `w`, and with `UNIFORM` every one of their
    /// inverse masses must equal `w[0]`.
    #[inline(always)]
    unsafe fn solve_four<const UNIFORM: bool>(
        &self,
        k: usize,
        pos: &mut [Vec3A],
        w: &[f32],
        alpha_tilde: f32,
    ) {
        // SAFETY (all unchecked accesses): k..k + 4 is a quad run of the constraints
        // (`quad_runs`), whose particles index `pos` and `w` (the caller's contract).
        let (a, b, rest) = unsafe {
            (
                self.a.get_unchecked(k..k + 4),
                self.b.get_unchecked(k..k + 4),
                self.rest.get_unchecked(k..k + 4),
            )
        };
        let (a0, a1, a2, a3) = (a[0] as usize, a[1] as usize, a[2] as usize, a[3] as usize);
        let (b0, b1, b2, b3) = (b[0] as usize, b[1] as usize, b[2] as usize, b[3] as usize);
        let p = |i: usize| unsafe { *pos.get_unchecked(i) };
        let (pa0, pa1, pa2, pa3) = (p(a0), p(a1), p(a2), p(a3));
        let (pb0, pb1, pb2, pb3) = (p(b0), p(b1), p(b2), p(b3));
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
        let (wa, wb) = if UNIFORM {
            let w0 = Vec4::splat(w[0]);
            (w0, w0)
        } else {
            let m = |i: usize| unsafe { *w.get_unchecked(i) };
            (
                Vec4::new(m(a0), m(a1), m(a2), m(a3)),
                Vec4::new(m(b0), m(b1), m(b2), m(b3)),
            )
        };
        let w_sum = wa + wb;
        let rest = Vec4::from_slice(rest);
        let s = (len - rest) / (len * (w_sum + Vec4::splat(alpha_tilde)));
        let skip = w_sum.cmpeq(Vec4::ZERO) | len.cmplt(Vec4::splat(1e-9));
        let s = Vec4::select(skip, Vec4::ZERO, s);
        let (sa, sb) = (wa * s, wb * s);
        let mut set = |i: usize, v: Vec3A| unsafe { *pos.get_unchecked_mut(i) = v };
        set(a0, pa0 + d0 * sa.x);
        set(b0, pb0 - d0 * sb.x);
        set(a1, pa1 + d1 * sa.y);
        set(b1, pb1 - d1 * sb.y);
        set(a2, pa2 + d2 * sa.z);
        set(b2, pb2 - d2 * sb.z);
        set(a3, pa3 + d3 * sa.w);
        set(b3, pb3 - d3 * sb.w);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn four_at_once_match_one_by_one() {
        // Two runs of four disjoint pairs (stretched, compressed, one fixed end, both
        // fixed), a ninth sharing a particle, which must go alone, then a run of four in
        // the next kind's range.
        let mut c = Constraints::default();
        for (a, b, rest) in [
            (0, 1, 1.0),
            (2, 3, 0.5),
            (4, 5, 2.0),
            (6, 7, 1.0),
            (8, 9, 0.3),
            (10, 11, 0.5),
            (12, 13, 2.0),
            (14, 15, 0.1),
            (1, 2, 1.0),
            (3, 4, 1.0),
            (5, 6, 0.2),
            (7, 8, 1.5),
            (9, 10, 1.0),
        ] {
            c.push(a, b, rest);
        }
        c.push_block(Block {
            first_particle: 0,
            end_particle: 16,
            ranges: [0..9, 9..13, 13..13],
        });
        c.finish();
        assert_eq!((c.quad_runs[0], c.quad_runs[4], c.quad_runs[8]), (2, 1, 0));
        assert_eq!(c.quad_runs[9], 1);
        let pos: Vec<Vec3A> = (0..16)
            .map(|i| Vec3A::new(i as f32 * 0.7, (i * i) as f32 * 0.1, 0.3 - i as f32 * 0.2))
            .collect();
        let mixed = [
            1.0, 0.5, 1.0, 2.0, 0.0, 1.0, 0.0, 0.0, 1.0, 1.0, 0.5, 1.0, 1.0, 2.0, 1.0, 1.0,
        ];
        // All inverse masses equal: the sweep takes its uniform path.
        for w in [&mixed, &[0.7; 16]] {
            let mut together = pos.clone();
            c.solve(&Team::solo(), &mut together, w, [0.1, 0.05, 0.0]);
            let mut single = pos.clone();
            for k in 0..13 {
                c.solve_one(k, &mut single, w, if k < 9 { 0.1 } else { 0.05 });
            }
            for (t, s) in together.iter().zip(&single) {
                assert!(t.distance(*s) < 1e-6, "{t} vs {s}");
            }
            assert_ne!(together, pos, "nothing moved");
        }
        let mut together = pos.clone();
        c.solve(&Team::solo(), &mut together, &mixed, [0.1, 0.05, 0.0]);
        assert_eq!(together[6..8], pos[6..8], "fixed particles moved");
    }

    /// One stretch constraint between `a` and `b` (rest length 1) in a block of two
    /// particles, finished.
    fn one_pair(a: usize, b: usize) -> Constraints {
        let mut c = Constraints::default();
        c.push(a, b, 1.0);
        c.push_block(Block {
            first_particle: 0,
            end_particle: 2,
            ranges: [0..1, 1..1, 1..1],
        });
        c.finish();
        c
    }

    #[test]
    #[should_panic(expected = "outside its window")]
    fn a_constraint_outside_its_window_is_refused() {
        one_pair(0, 2);
    }

    #[test]
    #[should_panic(expected = "blocks overlap")]
    fn overlapping_blocks_of_one_parity_are_refused() {
        let mut c = Constraints::default();
        // Blocks 0 and 2 run at the same time, so they must not share particle 3.
        for (first, end) in [(0, 4), (2, 6), (3, 8)] {
            c.push_block(Block {
                first_particle: first,
                end_particle: end,
                ranges: [0..0, 0..0, 0..0],
            });
        }
        c.finish();
    }

    #[test]
    fn a_stretched_pair_returns_to_rest_length() {
        let c = one_pair(0, 1);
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
