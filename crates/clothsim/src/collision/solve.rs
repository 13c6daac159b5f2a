//! The self-collision contact solve: the touching candidates found four at a time, batched
//! and resolved by a four-lane kernel into per-group sums, taken per particle as
//! corrections; and the contacts of refined collision points.

use glam::{Vec3A, Vec4};

use super::{PASS_GROUPS, Run, SelfCollision};
use crate::team::{SplitMut, Team};

impl SelfCollision {
    /// Computes the corrections (see [`Self::corrections`]): for each particle, the mean
    /// push over its contacts closer than the collision distance, each push split by
    /// inverse mass.
    ///
    /// Friction (Coulomb, position-based as in FleX): the relative tangential motion of a
    /// touching pair during this substep (`pos − prev`) is cancelled up to `friction` ×
    /// penetration.
    pub fn solve(
        &mut self,
        team: &Team,
        pos: &[Vec3A],
        prev: &[Vec3A],
        inv_mass: &[f32],
        relaxation: f32,
        friction: f32,
    ) {
        let d_min = self.distance_m;
        assert!(self.group_sums.iter().all(|g| g.len() == pos.len()));
        self.relaxation = relaxation;
        // Each group sums its pairs' pushes per particle, in pair order.
        let group_sums = SplitMut::new(&mut self.group_sums);
        let (groups, near_runs, far_pairs) = (&self.groups, &self.near_runs, &self.far_pairs);
        // A run whose pairs were all this far apart at build cannot touch yet (with room
        // for rounding): it is skipped, which changes nothing but the time.
        let near_reach = d_min * (1.0 + 1e-4) + 2.0 * self.spread_m;
        team.for_each(groups.len(), |g| {
            let [rows, lists] = &groups[g];
            // SAFETY: each item takes its own group's sums.
            let sums = unsafe { group_sums.item(g) };
            let mut pass = GroupPass {
                kernel: ContactKernel {
                    pos,
                    prev,
                    inv_mass,
                    d_min,
                    friction,
                },
                batch: ContactBatch::default(),
                sums,
            };
            for row in &near_runs[rows.clone()] {
                for &run in row {
                    if run.gap < near_reach {
                        pass.runs_contacts(run);
                    }
                }
            }
            for list in &far_pairs[lists.clone()] {
                pass.list_contacts(list);
            }
            pass.flush();
        });
    }

    /// The corrections of the last pass, to be taken particle by particle.
    pub fn corrections(&mut self) -> Corrections<'_> {
        let len = self.group_sums[0].len();
        let sums = self.group_sums.each_mut().map(|g| {
            assert_eq!(g.len(), len);
            SplitMut::new(g)
        });
        Corrections {
            sums,
            len,
            relaxation: self.relaxation,
        }
    }
}

/// Pairs found close enough to touch, waiting to be resolved together (see
/// [`ContactKernel::resolve`]).
struct ContactBatch {
    pairs: [[u32; 2]; CONTACT_BATCH],
    len: usize,
}

/// Pairs resolved at once by the self-collision pass: enough to fill the four lanes
/// nearly always, few enough to stay in registers and L1.
const CONTACT_BATCH: usize = 32;

impl Default for ContactBatch {
    fn default() -> Self {
        Self {
            pairs: [[0; 2]; CONTACT_BATCH],
            len: 0,
        }
    }
}

impl ContactBatch {
    /// Adds the pairs of `quad` whose bit is set in `mask`, in order (without branches:
    /// whether a pair touches is as good as random).
    #[inline]
    fn push_masked(&mut self, quad: [[u32; 2]; 4], mask: u32) {
        for (lane, pair) in quad.into_iter().enumerate() {
            self.pairs[self.len] = pair;
            self.len += (mask >> lane & 1) as usize;
        }
    }

    /// The pairs added since the last take, emptying the batch.
    #[inline]
    fn take(&mut self) -> &[[u32; 2]] {
        let len = std::mem::take(&mut self.len);
        &self.pairs[..len]
    }
}

/// One group's part of a self-collision pass: finds its touching candidates four at a
/// time, batches them, and resolves each batch into the group's sums, in list order.
struct GroupPass<'a> {
    kernel: ContactKernel<'a>,
    batch: ContactBatch,
    sums: &'a mut [Vec4],
}

impl GroupPass<'_> {
    /// Queues the pairs of `quad` marked in `mask`, resolving the batch once it is full.
    #[inline]
    fn add(&mut self, quad: [[u32; 2]; 4], mask: u32) {
        if mask == 0 {
            return;
        }
        self.batch.push_masked(quad, mask);
        if self.batch.len > CONTACT_BATCH - 4 {
            self.flush();
        }
    }

    /// Resolves the queued pairs.
    #[inline]
    fn flush(&mut self) {
        self.kernel.resolve(self.batch.take(), self.sums);
    }

    /// The candidates closer than the collision distance (and a few within a relative
    /// 1e-5 above it: a prefilter, the kernel tests the distance itself) among the pairs
    /// of a run, read from two contiguous slices.
    #[inline]
    fn runs_contacts(&mut self, run: Run) {
        let pos = self.kernel.pos;
        let (i, j, len) = (run.i as usize, run.j as usize, run.len as usize);
        let (a, b) = (&pos[i..i + len], &pos[j..j + len]);
        let limit_sq = self.kernel.d_min * self.kernel.d_min * (1.0 + 1e-5);
        let limit = glam::Vec4::splat(limit_sq);
        let pair = |k: usize| [(i + k) as u32, (j + k) as u32];
        let (a4, b4) = (a.chunks_exact(4), b.chunks_exact(4));
        let done = len - a4.remainder().len();
        for (q, (a, b)) in a4.zip(b4).enumerate() {
            let d = [a[0] - b[0], a[1] - b[1], a[2] - b[2], a[3] - b[3]];
            let k = 4 * q;
            self.add(
                [pair(k), pair(k + 1), pair(k + 2), pair(k + 3)],
                close_mask(d, limit),
            );
        }
        let mut quad = [[0; 2]; 4];
        let mut mask = 0;
        for (lane, k) in (done..len).enumerate() {
            quad[lane] = pair(k);
            mask |= u32::from(a[k].distance_squared(b[k]) < limit_sq) << lane;
        }
        self.add(quad, mask);
    }

    /// [`Self::runs_contacts`] for a list of pairs (gathered four at a time).
    #[inline]
    fn list_contacts(&mut self, pairs: &[[u32; 2]]) {
        let pos = self.kernel.pos;
        let limit_sq = self.kernel.d_min * self.kernel.d_min * (1.0 + 1e-5);
        let limit = glam::Vec4::splat(limit_sq);
        let quads = pairs.chunks_exact(4);
        let rest = quads.remainder();
        let d = |[i, j]: [u32; 2]| pos[i as usize] - pos[j as usize];
        for quad in quads {
            let quad = [quad[0], quad[1], quad[2], quad[3]];
            self.add(quad, close_mask(quad.map(d), limit));
        }
        let mut quad = [[0; 2]; 4];
        let mut mask = 0;
        for (lane, &pair) in rest.iter().enumerate() {
            quad[lane] = pair;
            mask |= u32::from(d(pair).length_squared() < limit_sq) << lane;
        }
        self.add(quad, mask);
    }
}

/// One self-collision contact, evaluated for four pairs at once: each lane computes
/// exactly what the scalar definition below does, in the same order, so the result is
/// the same to the bit.
///
/// For a pair i, j closer than `d_min` (and not both fixed), with d = xᵢ − xⱼ, n = d / |d|
/// and penetration p = `d_min` − |d|, particle i is pushed by wᵢ / (wᵢ + wⱼ) × (p n − s t)
/// and j by −wⱼ / (wᵢ + wⱼ) × (p n − s t), where t is the part of the pair's relative
/// motion this substep (x − x_prev) across n and s = min(|t|, `friction` × p) / |t|
/// (Coulomb friction, position-based as in FleX; none when |t| ≤ 1e-12).
struct ContactKernel<'a> {
    pos: &'a [Vec3A],
    prev: &'a [Vec3A],
    inv_mass: &'a [f32],
    d_min: f32,
    friction: f32,
}

impl ContactKernel<'_> {
    /// Adds the pushes of `pairs` (pushes (x, y, z) and a count of one in w) to `sums`, in
    /// pair order; pairs that turn out not to touch add nothing.
    #[inline]
    fn resolve(&self, pairs: &[[u32; 2]], sums: &mut [Vec4]) {
        for quad in pairs.chunks(4) {
            // A short last quad repeats its last pair in the unused lanes.
            let lane = |k: usize| {
                let [i, j] = quad[k.min(quad.len() - 1)];
                (i as usize, j as usize)
            };
            let mut d = [Vec3A::ZERO; 4];
            let mut slide = [Vec3A::ZERO; 4];
            let (mut wi, mut wj) = ([0.0; 4], [0.0; 4]);
            for k in 0..4 {
                let (i, j) = lane(k);
                d[k] = self.pos[i] - self.pos[j];
                slide[k] = (self.pos[i] - self.prev[i]) - (self.pos[j] - self.prev[j]);
                (wi[k], wj[k]) = (self.inv_mass[i], self.inv_mass[j]);
            }
            let [dx, dy, dz] = transpose3(d);
            let [sx, sy, sz] = transpose3(slide);
            let (wi4, wj4) = (Vec4::from_array(wi), Vec4::from_array(wj));
            let d2 = dx * dx + dy * dy + dz * dz;
            let w = wi4 + wj4;
            let apart = d2.cmpge(Vec4::splat(self.d_min * self.d_min))
                | d2.cmplt(Vec4::splat(1e-18))
                | w.cmpeq(Vec4::ZERO);
            let len = d2.sqrt();
            let (nx, ny, nz) = (dx / len, dy / len, dz / len);
            let penetration = Vec4::splat(self.d_min) - len;
            let along = sx * nx + sy * ny + sz * nz;
            let (tx, ty, tz) = (sx - nx * along, sy - ny * along, sz - nz * along);
            let t_len = (tx * tx + ty * ty + tz * tz).sqrt();
            let slips = t_len.cmpgt(Vec4::splat(1e-12));
            let slip = t_len.min(Vec4::splat(self.friction) * penetration) / t_len;
            // Each lane's push as a column (x, y, z and a count of one).
            let push = |share: Vec4, sign: f32| {
                let (a, b) = (penetration * share, slip * share);
                let (px, py, pz) = (nx * a, ny * a, nz * a);
                let (qx, qy, qz) = (px - tx * b, py - ty * b, pz - tz * b);
                let sign = Vec4::splat(sign);
                glam::Mat4::from_cols(
                    Vec4::select(slips, qx, px) * sign,
                    Vec4::select(slips, qy, py) * sign,
                    Vec4::select(slips, qz, pz) * sign,
                    Vec4::ONE,
                )
                .transpose()
            };
            let push_i = push(wi4 / w, 1.0);
            let push_j = push(wj4 / w, -1.0);
            let apart = apart.bitmask();
            for (k, &[i, j]) in quad.iter().enumerate() {
                if apart & (1 << k) != 0 {
                    continue;
                }
                if wi[k] > 0.0 {
                    sums[i as usize] += push_i.col(k);
                }
                if wj[k] > 0.0 {
                    sums[j as usize] += push_j.col(k);
                }
            }
        }
    }
}

/// The x, y and z components of four vectors, as four-lane rows.
#[inline]
fn transpose3(v: [Vec3A; 4]) -> [Vec4; 3] {
    let t = glam::Mat4::from_cols(
        v[0].extend(0.0),
        v[1].extend(0.0),
        v[2].extend(0.0),
        v[3].extend(0.0),
    )
    .transpose();
    [t.x_axis, t.y_axis, t.z_axis]
}

/// The corrections of a self-collision pass: per particle, `relaxation` × the mean of
/// its contacts' pushes, summed group by group (0 + group 0 + group 1 + ...). Taking a
/// particle's correction clears its sums for the next pass, so the pass itself never
/// touches the particles without contacts.
pub(crate) struct Corrections<'a> {
    /// Each group's sums per particle: the pushes (x, y, z) and the number of contacts
    /// (w).
    sums: [SplitMut<'a, Vec4>; PASS_GROUPS],
    len: usize,
    relaxation: f32,
}

impl Corrections<'_> {
    /// Takes the correction of particle `i`.
    ///
    /// # Safety
    /// Concurrent calls must be for different particles.
    #[inline]
    pub unsafe fn take(&self, i: usize) -> Vec3A {
        assert!(i < self.len);
        let mut sum = Vec4::ZERO;
        for group in &self.sums {
            // SAFETY: in bounds (checked), and particle i is this caller's alone (the
            // contract).
            let group = unsafe { group.get_unchecked(i) };
            // A group without contacts of i holds zeros (its count is 0 and every push
            // came with a count), so adding it unconditionally changes nothing.
            sum += std::mem::take(group);
        }
        if sum.w > 0.0 {
            Vec3A::from_vec4(sum) * (self.relaxation / sum.w)
        } else {
            Vec3A::ZERO
        }
    }
}

impl SelfCollision {
    /// The contacts of refined collision points (see [`crate::refine`]) as constraints on
    /// the particles: for a pair u, v closer than the collision distance along n, corner k
    /// has gradient g_k = b_ku n or −b_kv n (pairs sharing a corner are skipped), and
    /// moves by w_k g_k · penetration / Σ w |g|²; friction likewise along the relative
    /// slide, up to `friction` × penetration. Each particle takes `relaxation` × the mean
    /// of the moves its contacts ask for (Jacobi), written to `out` (one per particle;
    /// `count` is scratch). Sequential, in list order: deterministic.
    #[allow(clippy::too_many_arguments)]
    pub fn solve_refined(
        &self,
        points: &[Vec3A],
        points_prev: &[Vec3A],
        inv_mass: &[f32],
        refinement: &crate::refine::Refinement,
        relaxation: f32,
        friction: f32,
        out: &mut [Vec3A],
        count: &mut Vec<u32>,
    ) {
        let d_min = self.distance_m;
        out.fill(Vec3A::ZERO);
        count.clear();
        count.resize(out.len(), 0);
        let mut corners: Vec<(usize, f32)> = Vec::with_capacity(8);
        for [u, v] in self.pairs() {
            let (u, v) = (u as usize, v as usize);
            let d = points[u] - points[v];
            let d2 = d.length_squared();
            if d2 >= d_min * d_min || d2 < 1e-18 {
                continue;
            }
            let len = d2.sqrt();
            let normal = d / len;
            let penetration = d_min - len;
            corners.clear();
            for (k, b) in refinement.weights(u) {
                if b != 0.0 {
                    corners.push((k, b));
                }
            }
            let mut shared = false;
            for (k, b) in refinement.weights(v) {
                if b == 0.0 {
                    continue;
                }
                shared |= corners.iter().any(|c| c.0 == k);
                corners.push((k, -b));
            }
            if shared {
                // Points of one cell, or of cells sharing a particle: the grid
                // constraints keep those apart; pushing them through shared corners
                // amplifies the push and fed in-plane oscillations.
                continue;
            }
            let denom: f32 = corners.iter().map(|&(k, g)| inv_mass[k] * g * g).sum();
            if denom <= 1e-12 {
                continue;
            }
            let slide = (points[u] - points_prev[u]) - (points[v] - points_prev[v]);
            let tangent = slide - normal * slide.dot(normal);
            let t_len = tangent.length();
            let mut step = normal * penetration;
            if t_len > 1e-12 {
                step -= tangent * (t_len.min(friction * penetration) / t_len);
            }
            let step = step / denom;
            for &(k, g) in &corners {
                if inv_mass[k] > 0.0 && g != 0.0 {
                    out[k] += step * (inv_mass[k] * g);
                    count[k] += 1;
                }
            }
        }
        for (o, &n) in out.iter_mut().zip(count.iter()) {
            if n > 0 {
                *o *= relaxation / n as f32;
            }
        }
    }
}
/// Bits of the four pairs with differences `d` whose squared length is below `limit`
/// (each lane); see [`GroupPass::list_contacts`].
#[inline]
pub(super) fn close_mask(d: [Vec3A; 4], limit: glam::Vec4) -> u32 {
    dist_sq4(d).cmplt(limit).bitmask()
}

/// The squared lengths of four differences, (x² + y²) + z² as [`Vec3A::length_squared`].
#[inline]
pub(super) fn dist_sq4(d: [Vec3A; 4]) -> glam::Vec4 {
    let [x, y, z] = transpose3(d);
    x * x + y * y + z * z
}
