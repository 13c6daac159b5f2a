//! Contacts: the floor (with friction), the picker spheres and self-collision.
//!
//! Self-collision keeps non-neighbouring particles at least the collision distance apart.
//! Candidate pairs are kept as Verlet lists: every pair within collision distance + skin
//! (a thinner skin while the cloth lies still), rebuilt only once the particles have
//! moved relative to each other by more than the skin since the last build; pairs near
//! each other in the grid come from fixed offsets (stored as runs of consecutive pairs,
//! skipped while they cannot touch), the others (where the cloth folds onto itself) from
//! cached pairs of particle patches found on a grid of cells. Pairs closer than the
//! collision distance in the rest shape are never candidates. The contacts are solved as
//! a Jacobi pass (each particle averages the pushes of its contacts, reading the positions
//! from before the pass), pair by pair in list order, in a fixed number of groups of
//! pairs summed per particle. The groups are fixed by the grid, so the result depends
//! neither on the thread count nor on when the lists were rebuilt (nor on the skins).

use glam::{Vec3A, Vec4};

use crate::grid::Grid;
use crate::team::{SplitMut, Team};

/// Particles per parallel work item; the result does not depend on it.
pub(crate) const CHUNK: usize = 512;

/// Pushes a particle above the floor plane y = `radius_m` and applies Coulomb friction to
/// its horizontal motion this substep (`prev` → `p`): motion shorter than
/// `friction` × penetration is cancelled, longer motion is shortened by that much.
#[inline]
pub(crate) fn floor_contact(p: &mut Vec3A, prev: Vec3A, radius_m: f32, friction: f32) {
    let penetration = radius_m - p.y;
    if penetration <= 0.0 {
        return;
    }
    p.y = radius_m;
    let slide = Vec3A::new(p.x - prev.x, 0.0, p.z - prev.z);
    let slide_len = slide.length();
    let limit = friction * penetration;
    if slide_len <= limit {
        *p -= slide;
    } else {
        *p -= slide * (limit / slide_len);
    }
}

/// Pushes a particle out of a solid sphere (centre, `reach_m` = sphere + particle radius).
#[inline]
pub(crate) fn sphere_contact(p: &mut Vec3A, centre: Vec3A, reach_m: f32) {
    let d = *p - centre;
    let d2 = d.length_squared();
    if d2 >= reach_m * reach_m {
        return;
    }
    let len = d2.sqrt();
    *p = if len > 1e-9 {
        centre + d * (reach_m / len)
    } else {
        centre + Vec3A::new(0.0, reach_m, 0.0)
    };
}

/// Self-collision state: neighbour lists and the positions they were built from.
#[derive(Clone, Debug, Default)]
pub(crate) struct SelfCollision {
    /// Minimum distance of non-neighbouring particles, metres.
    pub distance_m: f32,
    /// Extra search radius of the neighbour lists, metres.
    pub skin_m: f32,
    /// Extra search radius of the lists while the cloth lies still, metres (see
    /// [`Self::refresh`]).
    pub rest_skin_m: f32,
    /// The extra search radius the current lists were built with, metres.
    built_skin_m: f32,
    /// The farthest any particle moved in the last substep, metres (infinite: unknown).
    /// Set before each [`Self::refresh`]; it decides whether the cloth lies still.
    pub max_move_m: f32,
    /// Positions when the lists were built.
    built_at: Vec<Vec3A>,
    /// The largest distance of a displacement since then from the centre of their box,
    /// at the last refresh, metres: no two particles have moved by more than twice this
    /// relative to each other.
    spread_m: f32,
    /// Extra search radius of the cached patch pairs, metres (see [`Self::refresh`]).
    pub patch_skin_m: f32,
    /// Cached pairs of patches (p < q, ascending) that may hold far pairs: boxes within
    /// the search radius + `patch_skin_m` when built.
    patch_pairs: Vec<[u32; 2]>,
    /// The gap between the boxes of each cached patch pair when cached, metres.
    patch_gaps: Vec<f32>,
    /// Positions when `patch_pairs` was built.
    patch_built_at: Vec<Vec3A>,
    /// Number of patch-pair searches so far (for diagnostics and benchmarks).
    pub patch_rebuilds: u64,
    /// The candidate pairs: near pairs by row (as runs of consecutive pairs), then far
    /// pairs by chunk of patch pairs.
    near_runs: Vec<Vec<Run>>,
    far_pairs: Vec<Vec<[u32; 2]>>,
    /// The pairs split into [`PASS_GROUPS`] groups, each a range of near rows and a range
    /// of far lists: equal numbers of near rows and of first patches of far pairs.
    groups: Vec<[std::ops::Range<usize>; 2]>,
    /// The sums of the last pass, one per group, until [`Self::corrections`] takes them
    /// (all zero then).
    group_sums: [Vec<Vec4>; PASS_GROUPS],
    /// Over-relaxation of the last pass.
    relaxation: f32,

    /// Pairs closer than this in the rest shape never collide, metres.
    pub filter_m: f32,
    /// Number of list rebuilds so far (for diagnostics and benchmarks).
    pub rebuilds: u64,
    /// Refinement factor of the points' grid (1: the particles). Refined points are
    /// grouped by the particle cell they interpolate, and only points of cells at least
    /// two cells apart (sharing no particle) are candidates: the grid constraints keep
    /// the others apart.
    pub cell_factor: usize,
}

impl SelfCollision {
    /// Empty state for `n` particles; lists are built on first use.
    pub fn new(n: usize, distance_m: f32, skin_m: f32, filter_m: f32) -> Self {
        Self {
            distance_m,
            skin_m,
            rest_skin_m: skin_m,
            max_move_m: f32::INFINITY,
            filter_m: filter_m.max(distance_m),
            group_sums: std::array::from_fn(|_| vec![Vec4::ZERO; n]),
            cell_factor: 1,
            ..Self::default()
        }
    }

    /// The same with cached patch pairs of skin `patch_skin_m` (see [`Self::refresh`]).
    pub fn with_patch_skin(self, patch_skin_m: f32) -> Self {
        Self {
            patch_skin_m: patch_skin_m.max(0.0),
            ..self
        }
    }

    /// The same with lists of skin `rest_skin_m` while the cloth lies still (see
    /// [`Self::refresh`]).
    pub fn with_rest_skin(self, rest_skin_m: f32) -> Self {
        Self {
            rest_skin_m: rest_skin_m.max(0.0),
            ..self
        }
    }

    /// The same for points of a grid refined by `cell_factor` (see the field).
    pub fn with_cell_factor(self, cell_factor: usize) -> Self {
        Self {
            cell_factor: cell_factor.max(1),
            ..self
        }
    }

    /// Number of candidate pairs.
    pub fn candidate_count(&self) -> usize {
        let near: usize = self
            .near_runs
            .iter()
            .flatten()
            .map(|r| r.len as usize)
            .sum();
        near + self.far_pairs.iter().map(Vec::len).sum::<usize>()
    }

    /// The candidate pairs in order: near pairs by row, then far pairs.
    fn pairs(&self) -> impl Iterator<Item = [u32; 2]> + '_ {
        let near = self.near_runs.iter().flatten().flat_map(|r| r.pairs());
        near.chain(self.far_pairs.iter().flatten().copied())
    }

    /// Rebuilds the neighbour lists if they are missing or the particles have moved
    /// relative to each other by more than the skin since they were built.
    ///
    /// With d_i the displacement of particle i since the build and t any vector, a pair's
    /// distance has changed by at most |d_i − d_j| ≤ |d_i − t| + |d_j − t|; taking t as the
    /// centre of the displacements' bounding box, the lists stay valid while every
    /// |d_i − t| ≤ skin / 2. A cloth carried as a whole does not trigger rebuilds, and
    /// half of it carried over the other half triggers them half as often as a bound on
    /// |d_i| alone would.
    ///
    /// The same bound lets the pass skip the near runs whose pairs were all farther apart
    /// than the collision distance + twice that spread when built (see [`Run::gap`]).
    ///
    /// While the cloth lies still (no particle moved in the last substep by more than
    /// half the rest skin / (2 × [`REST_SUBSTEPS`]): thinner lists would last that many
    /// substeps, see [`Self::max_move_m`]), the lists are built with the rest skin, which
    /// leaves out most pairs; once the cloth moves they go stale and are built with the
    /// full skin again.
    ///
    /// The far pairs (see [`Self::rebuild`]) are searched among cached patch pairs: pairs
    /// of patches whose boxes came within the search radius + `patch_skin_m` when the
    /// cache was built. By the same argument the cache stays complete while every
    /// particle's displacement since then is within `patch_skin_m` / 2 of a common
    /// centre; it is searched anew (on a grid of cells) only when that fails, so most list
    /// rebuilds only test the cached patch pairs.
    pub fn refresh(&mut self, team: &Team, pos: &[Vec3A], grid: &Grid) {
        // Lists of the rest skin would last REST_SUBSTEPS substeps at this speed at least.
        let at_rest = 2.0 * self.max_move_m * REST_SUBSTEPS <= 0.5 * self.rest_skin_m;
        let skin = if at_rest {
            self.rest_skin_m
        } else {
            self.skin_m
        };
        let stale = self.built_at.len() != pos.len() || skin < self.built_skin_m || {
            let spread_sq = displacement_spread_sq(team, pos, &self.built_at);
            self.spread_m = spread_sq.sqrt();
            let limit = 0.5 * self.built_skin_m;
            spread_sq > limit * limit
        };
        if stale {
            self.spread_m = 0.0;
            self.built_skin_m = skin;
            let spread = if self.patch_built_at.len() == pos.len() {
                displacement_spread_sq(team, pos, &self.patch_built_at).sqrt()
            } else {
                f32::INFINITY
            };
            self.rebuild(team, pos, grid, spread);
        }
    }

    /// Builds the neighbour lists in two parts that never overlap:
    ///
    /// 1. pairs at most [`NEAR_CELLS`] grid steps apart (Chebyshev distance): a fixed set
    ///    of grid offsets, tested directly, as runs of consecutive pairs;
    /// 2. pairs farther apart in the grid, which can only meet where the cloth folds onto
    ///    itself: 2 × 2 particle patches are put on a grid of cells by their box centres,
    ///    and only patch pairs at least two patches apart whose boxes come within the
    ///    search radius are tested particle by particle.
    ///
    /// Pairs whose rest distance is below the filter distance are skipped in both. The
    /// patch pairs of part 2 come from the cache, searched anew first if `spread` (the
    /// largest distance of a displacement since the cache was built from the centre of
    /// their box) exceeds half the patch skin.
    fn rebuild(&mut self, team: &Team, pos: &[Vec3A], grid: &Grid, mut spread: f32) {
        let radius = self.distance_m + self.built_skin_m;
        let radius_sq = radius * radius;
        let filter_sq = self.filter_m * self.filter_m;
        let (nx, nz) = (grid.nx, grid.nz);
        let [sx, sz] = grid.spacing_m;
        let rest_sq = |dr: usize, dc: usize| {
            let (x, z) = (dc as f32 * sx, dr as f32 * sz);
            x * x + z * z
        };
        let near_cells = NEAR_CELLS as isize;
        // Offsets in the half plane (dr > 0, or dr == 0 and dc > 0): each pair once.
        let offsets: Vec<(isize, isize)> = (0..=near_cells)
            .flat_map(|dr| (-near_cells..=near_cells).map(move |dc| (dr, dc)))
            .filter(|&(dr, dc)| {
                (dr > 0 || dc > 0) && rest_sq(dr as usize, dc.unsigned_abs()) >= filter_sq
            })
            .collect();
        let refined = self.cell_factor > 1;
        let near_rows = if refined { 0 } else { nz };
        // Pair buffers are kept between rebuilds (their capacity, not their contents).
        let (mut near, mut far) = (
            std::mem::take(&mut self.near_runs),
            std::mem::take(&mut self.far_pairs),
        );
        near.resize_with(near_rows, Vec::new);
        let near_rows_out = SplitMut::new(&mut near);
        team.for_each_chunk(near_rows, CHUNK.div_ceil(nx), |rows| {
            for row in rows {
                // SAFETY: each item takes its own rows.
                let runs = unsafe { near_rows_out.item(row) };
                // Offset by offset, so that each test walks two contiguous row slices.
                runs.clear();
                for &(dr, dc) in &offsets {
                    let r = row + dr as usize;
                    if r >= nz || dc.unsigned_abs() >= nx {
                        continue;
                    }
                    let (c0, c1) = (dc.min(0).unsigned_abs(), nx - dc.max(0) as usize);
                    let first = row * nx + c0;
                    let a = &pos[first..row * nx + c1];
                    let other = (r * nx + c0) as isize + dc;
                    let b = &pos[other as usize..other as usize + a.len()];
                    push_runs(a, b, radius_sq, |k, len, gap_sq| {
                        runs.push(Run {
                            i: (first + k) as u32,
                            j: (other as usize + k) as u32,
                            len: len as u32,
                            gap: gap_sq.sqrt(),
                        })
                    });
                }
            }
        });
        let patches = Patches::new(pos, grid, self.cell_factor);
        if spread > 0.5 * self.patch_skin_m {
            // Searched for the full skin always: the cache serves lists of either skin.
            let search_m = self.distance_m + self.skin_m + self.patch_skin_m;
            (self.patch_pairs, self.patch_gaps) = patches.close_pairs(team, search_m);
            spread = 0.0;
            self.patch_built_at.clear();
            self.patch_built_at.extend_from_slice(pos);
            self.patch_rebuilds += 1;
        }
        // The far lists: chunks of the cached patch pairs, cut where the pass groups
        // change (group g takes the pairs whose first patch p is in g × patches / groups
        // up to (g + 1) × patches / groups).
        let (patch_pairs, patch_gaps) = (&self.patch_pairs, &self.patch_gaps);
        let mut chunks = Vec::new();
        let mut first_list = vec![0];
        for g in 0..PASS_GROUPS {
            let cut = |g: usize| {
                let first = (g * patches.len() / PASS_GROUPS) as u32;
                patch_pairs.partition_point(|&[p, _]| p < first)
            };
            let (start, end) = (cut(g), cut(g + 1));
            chunks.extend(
                (start..end)
                    .step_by(FAR_CHUNK)
                    .map(|k| k..(k + FAR_CHUNK).min(end)),
            );
            first_list.push(chunks.len());
        }
        far.resize_with(chunks.len(), Vec::new);
        let limit4 = glam::Vec4::splat(radius_sq * (1.0 + 1e-5));
        let far_out = SplitMut::new(&mut far);
        team.for_each(chunks.len(), |list| {
            // SAFETY: each item takes its own list.
            let pairs = unsafe { far_out.item(list) };
            let r = chunks[list].clone();
            let (chunk, gaps) = (&patch_pairs[r.clone()], &patch_gaps[r]);
            pairs.clear();
            // The boxes were `gap` apart when cached, and no two particles have moved
            // by more than 2 × spread relative to each other since: most cached pairs
            // stop there, without reading the boxes.
            let reach = radius * (1.0 + 1e-5) + 2.0 * spread;
            for (&[p, q], &gap) in chunk.iter().zip(gaps) {
                if gap >= reach {
                    continue;
                }
                let (p, q) = (p as usize, q as usize);
                if patches.box_gap_sq(p, q) >= radius_sq {
                    continue;
                }
                let mut test = |[ri, ci, i]: [u32; 3], [rj, cj, j]: [u32; 3]| {
                    let (dr, dc) = (ri.abs_diff(rj) as usize, ci.abs_diff(cj) as usize);
                    if (refined || dr.max(dc) > NEAR_CELLS)
                        && pos[i as usize].distance_squared(pos[j as usize]) < radius_sq
                        && rest_sq(dr, dc) >= filter_sq
                    {
                        pairs.push([i, j]);
                    }
                };
                let (mp, mq) = (patches.members(p), patches.members(q));
                if let &[q0, q1, q2, q3] = mq {
                    // Four partners at once (SIMD), then the exact test of the close.
                    let at = |m: [u32; 3]| pos[m[2] as usize];
                    let pq = [at(q0), at(q1), at(q2), at(q3)];
                    for &i in mp {
                        let pi = at(i);
                        let d = [pi - pq[0], pi - pq[1], pi - pq[2], pi - pq[3]];
                        let mut close = close_mask(d, limit4);
                        while close != 0 {
                            test(i, mq[close.trailing_zeros() as usize]);
                            close &= close - 1;
                        }
                    }
                } else {
                    for &i in mp {
                        for &j in mq {
                            test(i, j);
                        }
                    }
                }
            }
        });
        (self.near_runs, self.far_pairs) = (near, far);
        // Groups fixed by the grid alone: the near rows cut into equal parts, the far pairs
        // by the first patch likewise. They never follow the lists' lengths, so the sums
        // (and the result) do not depend on when the lists were last rebuilt.
        self.groups = (0..PASS_GROUPS)
            .map(|g| {
                [
                    g * near_rows / PASS_GROUPS..(g + 1) * near_rows / PASS_GROUPS,
                    first_list[g]..first_list[g + 1],
                ]
            })
            .collect();
        self.built_at.clear();
        self.built_at.extend_from_slice(pos);
        self.rebuilds += 1;
    }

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

/// Candidate pairs (i + k, j + k) for k < len: consecutive pairs of one grid offset.
#[derive(Clone, Copy, Debug)]
struct Run {
    i: u32,
    j: u32,
    len: u32,
    /// The smallest distance of the run's pairs when the lists were built, metres.
    gap: f32,
}

impl Run {
    fn pairs(self) -> impl Iterator<Item = [u32; 2]> {
        (0..self.len).map(move |k| [self.i + k, self.j + k])
    }
}

/// Bits of the four pairs with differences `d` whose squared length is below `limit`
/// (each lane); see [`GroupPass::list_contacts`].
#[inline]
fn close_mask(d: [Vec3A; 4], limit: glam::Vec4) -> u32 {
    dist_sq4(d).cmplt(limit).bitmask()
}

/// The squared lengths of four differences, (x² + y²) + z² as [`Vec3A::length_squared`].
#[inline]
fn dist_sq4(d: [Vec3A; 4]) -> glam::Vec4 {
    let [x, y, z] = transpose3(d);
    x * x + y * y + z * z
}

/// Calls `push(k, len, gap_sq)` for each maximal run `k..k + len` of indices where
/// `a[k]` and `b[k]` are closer than `limit` (squared), in order, with the run's smallest
/// squared distance. Runs are also cut where a section of [`RUN_SECTION`] indices begins,
/// so that the pass can skip the sections of a long run that are far from touching.
#[inline]
fn push_runs(a: &[Vec3A], b: &[Vec3A], limit_sq: f32, mut push: impl FnMut(usize, usize, f32)) {
    let limit = glam::Vec4::splat(limit_sq);
    let mut cutter = RunCutter {
        start: None,
        least: f32::MAX,
        limit_sq,
    };
    let (a4, b4) = (a.chunks_exact(4), b.chunks_exact(4));
    let done = a.len() - a4.remainder().len();
    for (q, (a, b)) in a4.zip(b4).enumerate() {
        let d2 = dist_sq4([a[0] - b[0], a[1] - b[1], a[2] - b[2], a[3] - b[3]]);
        let mask = d2.cmplt(limit).bitmask();
        let k = 4 * q;
        // Most quads lie wholly inside or outside a run.
        let inside = cutter.start.is_some();
        if !k.is_multiple_of(RUN_SECTION) && mask == if inside { 0b1111 } else { 0 } {
            if inside {
                cutter.least = cutter.least.min(d2.min_element());
            }
            continue;
        }
        for (lane, d2) in d2.to_array().into_iter().enumerate() {
            cutter.step(k + lane, d2, &mut push);
        }
    }
    for k in done..a.len() {
        cutter.step(k, a[k].distance_squared(b[k]), &mut push);
    }
    cutter.step(a.len(), f32::INFINITY, &mut push);
}

/// Substeps the lists of the rest skin should last at the current speed, at least, for
/// the cloth to count as lying still (see [`SelfCollision::refresh`]).
const REST_SUBSTEPS: f32 = 256.0;

/// Pairs per section of the near runs (see [`push_runs`]); a multiple of 4.
const RUN_SECTION: usize = 16;

/// The run being cut by [`push_runs`].
struct RunCutter {
    /// Its first index, if one is open.
    start: Option<usize>,
    /// Its smallest squared distance so far.
    least: f32,
    limit_sq: f32,
}

impl RunCutter {
    /// Takes pair `k` at squared distance `d2`.
    #[inline]
    fn step(&mut self, k: usize, d2: f32, push: &mut impl FnMut(usize, usize, f32)) {
        let close = d2 < self.limit_sq;
        if let Some(s) = self.start
            && (!close || k.is_multiple_of(RUN_SECTION))
        {
            push(s, k - s, self.least);
            self.start = None;
        }
        if close {
            if self.start.is_none() {
                self.start = Some(k);
                self.least = d2;
            } else {
                self.least = self.least.min(d2);
            }
        }
    }
}

/// The closest pair of particles whose rest distance is at least `min_rest_m`, among
/// pairs closer than `search_m`: (i, j, distance) with i < j, or `None`.
pub(crate) fn closest_pair(
    pos: &[Vec3A],
    grid: &Grid,
    min_rest_m: f32,
    search_m: f32,
) -> Option<(usize, usize, f32)> {
    let hash = SpatialHash::new(pos, search_m);
    let min_rest_sq = min_rest_m * min_rest_m;
    let mut best: Option<(usize, usize, f32)> = None;
    for (i, &p) in pos.iter().enumerate() {
        hash.for_each_near_entry(p, |e| {
            let j = hash.entries[e] as usize;
            let d2 = p.distance_squared(pos[j]);
            if j > i
                && d2 < search_m * search_m
                && grid.rest_distance_sq(i, j) >= min_rest_sq
                && best.is_none_or(|b| d2 < b.2)
            {
                best = Some((i, j, d2));
            }
        });
    }
    best.map(|(i, j, d2)| (i, j, d2.sqrt()))
}

/// Grid steps (Chebyshev distance) up to which candidate pairs come from fixed offsets
/// rather than the patch search; particles of neighbouring 2 × 2 patches (the last row and
/// column of an odd grid: 1 wide) are at most this far apart, so the two parts of a
/// rebuild cover every pair exactly once.
pub(crate) const NEAR_CELLS: usize = 3;

/// Particle patches of the grid with their bounding boxes: 2 × 2 particles, or for a
/// grid refined by f > 1 the f × f points of each particle cell (the last row and column
/// of cells also take the grid's last line). Smaller patches of refined grids (2 × 2
/// points in a cell) found the same pairs 1.7× slower at 16 × 10.
struct Patches {
    /// Patch row and column of each patch.
    coords: Vec<[u32; 2]>,
    /// Points per patch along each axis.
    size: usize,
    /// Patches along z and x.
    count: [usize; 2],
    /// Refinement factor (1: particles, patches are not tied to cells).
    cell_factor: usize,
    /// Points of patch p: `members[start[p]..start[p + 1]]`, each (row, column, index).
    start: Vec<u32>,
    members: Vec<[u32; 3]>,
    min: Vec<Vec3A>,
    max: Vec<Vec3A>,
    centre: Vec<Vec3A>,
    /// Largest box diagonal, metres.
    max_diagonal_m: f32,
}

impl Patches {
    fn new(pos: &[Vec3A], grid: &Grid, cell_factor: usize) -> Self {
        let f = cell_factor.max(1);
        let (size, px, pz) = if f > 1 {
            let n = |n: usize| ((n - 1) / f).max(1);
            (f, n(grid.nx), n(grid.nz))
        } else {
            (2, grid.nx.div_ceil(2), grid.nz.div_ceil(2))
        };
        let mut patches = Self {
            coords: (0..px * pz)
                .map(|p| [(p / px) as u32, (p % px) as u32])
                .collect(),
            size,
            count: [pz, px],
            cell_factor: f,
            start: Vec::with_capacity(px * pz + 1),
            members: Vec::with_capacity(pos.len()),
            min: Vec::with_capacity(px * pz),
            max: Vec::with_capacity(px * pz),
            centre: Vec::with_capacity(px * pz),
            max_diagonal_m: 0.0,
        };
        patches.start.push(0);
        for p in 0..px * pz {
            let (mut lo, mut hi) = (Vec3A::splat(f32::MAX), Vec3A::splat(f32::MIN));
            for (r, c) in patches.cells(p, grid) {
                let i = r * grid.nx + c;
                lo = lo.min(pos[i]);
                hi = hi.max(pos[i]);
                patches.members.push([r as u32, c as u32, i as u32]);
            }
            patches.start.push(patches.members.len() as u32);
            patches.min.push(lo);
            patches.max.push(hi);
            patches.centre.push(0.5 * (lo + hi));
            patches.max_diagonal_m = patches.max_diagonal_m.max(lo.distance(hi));
        }
        patches
    }

    fn len(&self) -> usize {
        self.centre.len()
    }

    /// Pairs (p, q), p < q, ascending, of patches at least two patches apart (for a
    /// refined grid: in cells at least two cells apart) whose boxes come within
    /// `radius_m`, and the gaps between their boxes.
    fn close_pairs(&self, team: &Team, radius_m: f32) -> (Vec<[u32; 2]>, Vec<f32>) {
        let cells = CellGrid::new(&self.centre, self.max_diagonal_m + radius_m);
        let radius_sq = radius_m * radius_m;
        let refined = self.cell_factor > 1;
        // What the filters read of each patch, in the grid's entry order, so that the
        // patches of neighbouring cells lie next to each other in memory.
        let packed: Vec<PackedPatch> = cells
            .entries
            .iter()
            .map(|&q| {
                let q = q as usize;
                let ([r, c], [cr, cc]) = (self.coords[q], self.cell(q));
                PackedPatch {
                    index: q as u32,
                    coords: [r, c, cr as u32, cc as u32],
                    min: self.min[q],
                    max: self.max[q],
                }
            })
            .collect();
        let mut per_chunk = vec![(Vec::new(), Vec::new()); self.len().div_ceil(SEARCH_CHUNK)];
        let per_chunk_out = SplitMut::new(&mut per_chunk);
        team.for_each_chunk(self.len(), SEARCH_CHUNK, |chunk| {
            // The partners of one patch as bits, read out in index order.
            // Room for the partners of a folded cloth up front: growing the lists on the
            // way, and freeing them on another thread, made the search 1.5× slower on
            // two threads.
            let room = SEARCH_ROOM_PER_PATCH * chunk.len();
            let (mut out, mut gaps) = (Vec::with_capacity(room), Vec::with_capacity(room));
            let mut near = vec![0u64; self.len().div_ceil(64)];
            let mut gap_to = vec![0.0f32; self.len()];
            for p in chunk.clone() {
                let [pr, pc] = self.coords[p];
                let [cr, cc] = self.cell(p).map(|c| c as u32);
                let (lo, hi) = (self.min[p], self.max[p]);
                let (mut first, mut last) = (near.len(), 0);
                cells.for_each_near_run(self.centre[p], |run| {
                    for q in &packed[run] {
                        let [qr, qc, dr, dc] = q.coords;
                        if q.index as usize <= p
                            || pr.abs_diff(qr).max(pc.abs_diff(qc)) < 2
                            || (refined && cr.abs_diff(dr).max(cc.abs_diff(dc)) < 2)
                        {
                            continue;
                        }
                        let gap_sq = (lo - q.max)
                            .max(q.min - hi)
                            .max(Vec3A::ZERO)
                            .length_squared();
                        if gap_sq < radius_sq {
                            gap_to[q.index as usize] = gap_sq;
                            let w = q.index as usize / 64;
                            near[w] |= 1 << (q.index % 64);
                            (first, last) = (first.min(w), last.max(w));
                        }
                    }
                });
                for (w, word) in near.iter_mut().enumerate().take(last + 1).skip(first) {
                    let mut bits = std::mem::take(word);
                    while bits != 0 {
                        let q = (w * 64) as u32 + bits.trailing_zeros();
                        out.push([p as u32, q]);
                        gaps.push(gap_to[q as usize].sqrt());
                        bits &= bits - 1;
                    }
                }
            }
            // SAFETY: each item takes its own chunk's output.
            *unsafe { per_chunk_out.item(chunk.start / SEARCH_CHUNK) } = (out, gaps);
        });
        let (pairs, gaps): (Vec<Vec<_>>, Vec<Vec<_>>) = per_chunk.into_iter().unzip();
        (pairs.concat(), gaps.concat())
    }

    /// Patch row and column.
    fn coords(&self, p: usize) -> [usize; 2] {
        let [r, c] = self.coords[p];
        [r as usize, c as usize]
    }

    /// Points of patch `p`: (row, column, index).
    fn members(&self, p: usize) -> &[[u32; 3]] {
        &self.members[self.start[p] as usize..self.start[p + 1] as usize]
    }

    /// Grid (row, column) of the particles of patch `p`.
    fn cells(&self, p: usize, grid: &Grid) -> impl Iterator<Item = (usize, usize)> + use<> {
        let [pr, pc] = self.coords(p);
        let size = self.size;
        let span = |k: usize, count: usize, n: usize| {
            let end = if k + 1 == count {
                n
            } else {
                (size * (k + 1)).min(n)
            };
            size * k..end
        };
        let rows = span(pr, self.count[0], grid.nz);
        let cols = span(pc, self.count[1], grid.nx);
        rows.flat_map(move |r| cols.clone().map(move |c| (r, c)))
    }

    /// The particle cell (row, column) a patch of a refined grid lies in.
    fn cell(&self, p: usize) -> [usize; 2] {
        let [pr, pc] = self.coords(p);
        [
            pr * self.size / self.cell_factor,
            pc * self.size / self.cell_factor,
        ]
    }

    /// Squared gap between the boxes of patches `p` and `q` (0 if they overlap).
    fn box_gap_sq(&self, p: usize, q: usize) -> f32 {
        let gap = (self.min[p] - self.max[q])
            .max(self.min[q] - self.max[p])
            .max(Vec3A::ZERO);
        gap.length_squared()
    }
}

/// Cached patch pairs per parallel work item of a list rebuild; the result does not
/// depend on it.
const FAR_CHUNK: usize = 256;

/// The largest squared distance of a displacement `pos − built_at` from the centre of
/// their bounding box (see [`SelfCollision::refresh`]).
fn displacement_spread_sq(team: &Team, pos: &[Vec3A], built_at: &[Vec3A]) -> f32 {
    let n = pos.len().min(built_at.len());
    let mut parts = vec![(Vec3A::splat(f32::MAX), Vec3A::splat(f32::MIN)); n.div_ceil(CHUNK)];
    let out = SplitMut::new(&mut parts);
    team.for_each_chunk(n, CHUNK, |r| {
        let item = displacement_box(&pos[r.clone()], &built_at[r.clone()]);
        // SAFETY: each item takes its own chunk's box.
        *unsafe { out.item(r.start / CHUNK) } = item;
    });
    let (lo, hi) = parts
        .iter()
        .fold((Vec3A::splat(f32::MAX), Vec3A::splat(f32::MIN)), |a, b| {
            (a.0.min(b.0), a.1.max(b.1))
        });
    let centre = 0.5 * (lo + hi);
    let mut maxima = vec![0.0f32; n.div_ceil(CHUNK)];
    let out = SplitMut::new(&mut maxima);
    team.for_each_chunk(n, CHUNK, |r| {
        let (p, q) = (&pos[r.clone()], &built_at[r.clone()]);
        // Four running maxima, so that the loop is not one long dependency chain.
        let mut m = [0.0f32; 4];
        let (p4, q4) = (p.chunks_exact(4), q.chunks_exact(4));
        let (pr, qr) = (p4.remainder(), q4.remainder());
        for (p, q) in p4.zip(q4) {
            for k in 0..4 {
                m[k] = m[k].max((p[k] - q[k] - centre).length_squared());
            }
        }
        for (p, q) in pr.iter().zip(qr) {
            m[0] = m[0].max((*p - *q - centre).length_squared());
        }
        // SAFETY: each item takes its own chunk's maximum.
        *unsafe { out.item(r.start / CHUNK) } = m[0].max(m[1]).max(m[2].max(m[3]));
    });
    maxima.into_iter().fold(0.0, f32::max)
}

/// The bounding box of the displacements `pos − built_at`.
fn displacement_box(pos: &[Vec3A], built_at: &[Vec3A]) -> (Vec3A, Vec3A) {
    let mut lo = [Vec3A::splat(f32::MAX); 4];
    let mut hi = [Vec3A::splat(f32::MIN); 4];
    let (p4, q4) = (pos.chunks_exact(4), built_at.chunks_exact(4));
    let (pr, qr) = (p4.remainder(), q4.remainder());
    for (p, q) in p4.zip(q4) {
        for k in 0..4 {
            let d = p[k] - q[k];
            lo[k] = lo[k].min(d);
            hi[k] = hi[k].max(d);
        }
    }
    for (p, q) in pr.iter().zip(qr) {
        let d = *p - *q;
        lo[0] = lo[0].min(d);
        hi[0] = hi[0].max(d);
    }
    (
        lo[0].min(lo[1]).min(lo[2].min(lo[3])),
        hi[0].max(hi[1]).max(hi[2].max(hi[3])),
    )
}

/// What the patch-pair search reads of a patch: its index, patch row and column, its
/// cell's row and column (refined grids), and its box.
struct PackedPatch {
    index: u32,
    coords: [u32; 4],
    min: Vec3A,
    max: Vec3A,
}

/// Runs of candidate pairs the self-collision pass sums separately (in parallel) and then
/// adds up per particle. Part of the result's definition (it fixes the order of the
/// sums), so it does not follow the thread count.
const PASS_GROUPS: usize = 2;

/// Patches per parallel work item of the patch-pair search; the result does not depend
/// on it. (At 96 × 58 on two threads, 64 searched 1.3× slower than 128 to 512.)
const SEARCH_CHUNK: usize = 128;

/// Partners per patch the patch-pair search makes room for at once (a folded 96 × 58
/// cloth has about 45 within the default search radius).
const SEARCH_ROOM_PER_PATCH: usize = 64;

/// A grid of cubic cells over the bounding box of some points, holding the points by
/// cell (a counting sort, x fastest). The points within a reach of a point lie in the
/// cells within [`CellGrid::SPAN`] cells of its own: (2 SPAN + 1)² runs of 2 SPAN + 1
/// cells along x. Cells of reach / SPAN rather than reach test fewer points that are
/// farther than the reach (on a sheet, 25 cells of half the side cover 0.7 × the area of
/// 9 whole ones).
struct CellGrid {
    origin: Vec3A,
    /// Cell size, metres: at least reach / SPAN, larger if the box would otherwise hold
    /// more than [`CellGrid::MAX_CELLS_PER_POINT`] cells per point.
    cell_m: f32,
    dims: [usize; 3],
    /// Cell c holds `entries[first[c]..first[c + 1]]`.
    first: Vec<u32>,
    entries: Vec<u32>,
}

impl CellGrid {
    const MAX_CELLS_PER_POINT: usize = 8;
    /// 2: the patch-pair search at 96 × 58 took 0.43 / 0.39 / 0.46 ms per frame with 1, 2
    /// and 3.
    const SPAN: usize = 2;

    /// The grid for finding the points within `reach_m` of each other.
    fn new(points: &[Vec3A], reach_m: f32) -> Self {
        let min_cell_m = reach_m / Self::SPAN as f32;
        let (lo, hi) = points.iter().fold(
            (Vec3A::splat(f32::MAX), Vec3A::splat(f32::MIN)),
            |(lo, hi), p| (lo.min(*p), hi.max(*p)),
        );
        let extent = (hi - lo).max(Vec3A::ZERO);
        let max_cells = (Self::MAX_CELLS_PER_POINT * points.len()).max(1) as f32;
        // Cells of `min_cell_m`, or as many larger ones as the limit allows.
        let volume_cell = (extent + Vec3A::splat(min_cell_m)).element_product() / max_cells;
        let cell_m = min_cell_m.max(volume_cell.cbrt()).max(1e-6);
        let dims = (extent / cell_m).floor().to_array().map(|d| d as usize + 1);
        let mut grid = Self {
            origin: lo,
            cell_m,
            dims,
            first: vec![0; dims[0] * dims[1] * dims[2] + 1],
            entries: vec![0; points.len()],
        };
        let cells: Vec<u32> = points.iter().map(|&p| grid.cell(p) as u32).collect();
        counting_sort(&cells, &mut grid.first, &mut grid.entries);
        grid
    }

    /// Cell coordinates of `p`, clamped to the grid.
    fn coords(&self, p: Vec3A) -> [usize; 3] {
        let c = ((p - self.origin) / self.cell_m).floor().max(Vec3A::ZERO);
        let c = c.to_array();
        [0, 1, 2].map(|k| (c[k] as usize).min(self.dims[k] - 1))
    }

    fn cell(&self, p: Vec3A) -> usize {
        let [x, y, z] = self.coords(p);
        (z * self.dims[1] + y) * self.dims[0] + x
    }

    /// Calls `f` with the ranges in `entries` of the cells within [`Self::SPAN`] cells of
    /// `p`'s (fewer at the grid's faces), a run of cells along x at a time: every point
    /// within the reach of `p` is in one of them.
    fn for_each_near_run(&self, p: Vec3A, mut f: impl FnMut(std::ops::Range<usize>)) {
        let [x, y, z] = self.coords(p);
        let [nx, ny, nz] = self.dims;
        let span = |c: usize, n: usize| c.saturating_sub(Self::SPAN)..=(c + Self::SPAN).min(n - 1);
        let (x0, x1) = (x.saturating_sub(Self::SPAN), (x + Self::SPAN).min(nx - 1));
        for z in span(z, nz) {
            for y in span(y, ny) {
                let row = (z * ny + y) * nx;
                f(self.first[row + x0] as usize..self.first[row + x1 + 1] as usize);
            }
        }
    }
}

/// Sorts the indices of `keys` by key (stable): `entries[first[k]..first[k + 1]]` are the
/// indices whose key is k, ascending. `first` comes all zero, with one element per key
/// value (0 up to the largest key) and one more; `entries` has one element per key.
fn counting_sort(keys: &[u32], first: &mut [u32], entries: &mut [u32]) {
    for &k in keys {
        first[k as usize + 1] += 1;
    }
    for k in 1..first.len() {
        first[k] += first[k - 1];
    }
    let mut cursor = first.to_vec();
    for (i, &k) in keys.iter().enumerate() {
        entries[cursor[k as usize] as usize] = i as u32;
        cursor[k as usize] += 1;
    }
}

/// Müller's dense spatial hash: cells of `cell_m`, hashed into a table of 2n buckets,
/// filled by a counting sort.
struct SpatialHash {
    cell_m: f32,
    /// Bucket b holds `entries[first[b]..first[b + 1]]`.
    first: Vec<u32>,
    entries: Vec<u32>,
}

impl SpatialHash {
    fn new(pos: &[Vec3A], cell_m: f32) -> Self {
        let size = (2 * pos.len()).next_power_of_two();
        let mut hash = Self {
            cell_m,
            first: vec![0; size + 1],
            entries: vec![0; pos.len()],
        };
        let buckets: Vec<u32> = pos.iter().map(|&p| hash.bucket(hash.cell(p))).collect();
        counting_sort(&buckets, &mut hash.first, &mut hash.entries);
        hash
    }

    fn cell(&self, p: Vec3A) -> [i32; 3] {
        let c = (p / self.cell_m).floor();
        [c.x as i32, c.y as i32, c.z as i32]
    }

    fn bucket(&self, [x, y, z]: [i32; 3]) -> u32 {
        let h = (x as u32).wrapping_mul(92_837_111)
            ^ (y as u32).wrapping_mul(689_287_499)
            ^ (z as u32).wrapping_mul(283_923_481);
        h & (self.first.len() as u32 - 2)
    }

    /// Calls `f` with the position in `entries` of every point in the 27 cells around
    /// `p`. A point may be passed more than once when two of those cells share a bucket;
    /// callers deduplicate.
    fn for_each_near_entry(&self, p: Vec3A, mut f: impl FnMut(usize)) {
        self.for_each_near_bucket(p, |bucket| bucket.for_each(&mut f));
    }

    /// Calls `f` with the range in `entries` (points in index order) of each of the 27
    /// buckets around `p`; two of them may be the same bucket.
    fn for_each_near_bucket(&self, p: Vec3A, mut f: impl FnMut(std::ops::Range<usize>)) {
        let [cx, cy, cz] = self.cell(p);
        for dz in -1..=1 {
            for dy in -1..=1 {
                for dx in -1..=1 {
                    let b = self.bucket([
                        cx.wrapping_add(dx),
                        cy.wrapping_add(dy),
                        cz.wrapping_add(dz),
                    ]) as usize;
                    f(self.first[b] as usize..self.first[b + 1] as usize);
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ClothParams;

    #[test]
    fn floor_contact_lifts_and_holds_by_friction() {
        let mut p = Vec3A::new(0.001, -0.01, 0.0);
        floor_contact(&mut p, Vec3A::new(0.0, 0.0, 0.0), 0.005, 0.75);
        assert_eq!(p.y, 0.005);
        assert_eq!(p.x, 0.0, "short slide under large penetration is cancelled");
        let mut p = Vec3A::new(0.1, 0.004, 0.0);
        floor_contact(&mut p, Vec3A::new(0.0, 0.004, 0.0), 0.005, 0.75);
        assert!((p.x - (0.1 - 0.75 * 0.001)).abs() < 1e-6);
    }

    #[test]
    fn sphere_contact_pushes_to_the_surface() {
        let mut p = Vec3A::new(0.01, 0.0, 0.0);
        sphere_contact(&mut p, Vec3A::ZERO, 0.05);
        assert!((p.length() - 0.05).abs() < 1e-6 && p.x > 0.0);
        let mut q = Vec3A::new(0.1, 0.0, 0.0);
        sphere_contact(&mut q, Vec3A::ZERO, 0.05);
        assert_eq!(q, Vec3A::new(0.1, 0.0, 0.0));
    }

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
        let grid = Grid::new(&ClothParams {
            size_m: [0.05, 0.11],
            grid: Some([6, 12]),
            ..ClothParams::default()
        });
        let s = grid.spacing_m[0];
        let mut pos = grid.rest_positions(0.0, 0.0);
        for row in 6..12 {
            for col in 0..6 {
                let mirror = pos[grid.index(11 - row, col)];
                pos[grid.index(row, col)] = mirror + Vec3A::new(0.0, 1.5 * s, 0.0);
            }
        }
        for filter_factor in [0.0, 2.9] {
            let mut sc = SelfCollision::new(pos.len(), 1.8 * s, 0.5 * 1.8 * s, filter_factor * s);
            sc.refresh(&Team::solo(), &pos, &grid);
            let r = sc.distance_m + sc.skin_m;
            let mut n_listed = 0;
            for i in 0..pos.len() {
                let listed = &partners(&sc, i);
                n_listed += listed.len();
                for j in 0..pos.len() {
                    let want = i != j
                        && pos[i].distance_squared(pos[j]) < r * r
                        && grid.rest_distance_sq(i, j) >= sc.filter_m * sc.filter_m;
                    let count = listed.iter().filter(|&&k| k as usize == j).count();
                    assert_eq!(
                        count,
                        usize::from(want),
                        "pair {i} {j}, filter {filter_factor}"
                    );
                }
            }
            assert!(n_listed > 0);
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
        let grid = Grid::new(&ClothParams {
            size_m: [0.11, 0.09],
            grid: Some([12, 10]),
            ..ClothParams::default()
        });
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
        let grid = Grid::new(&ClothParams {
            size_m: [0.08, 0.06],
            grid: Some([9, 7]),
            ..ClothParams::default()
        });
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
                        let apart_at_rest =
                            grid.rest_distance_sq(i, j) >= sc.filter_m * sc.filter_m;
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
        let grid = Grid::new(&ClothParams {
            size_m: [0.16, 0.36],
            grid: Some([5, 10]),
            ..ClothParams::default()
        });
        let s = grid.spacing_m[0];
        let mut pos = grid.rest_positions(0.0, 0.0);
        for row in 5..10 {
            for col in 0..5 {
                let mirror = pos[grid.index(9 - row, col)];
                pos[grid.index(row, col)] = mirror + Vec3A::new(0.0, 0.4 * s, 0.0);
            }
        }
        for f in [2, 3] {
            let r = crate::refine::Refinement::new(grid, s / f as f32);
            assert_eq!(r.factor, f);
            let mut points = Vec::new();
            r.interpolate(&pos, &mut points);
            let fs = r.fine.min_spacing_m();
            let mut sc =
                SelfCollision::new(points.len(), 1.8 * fs, 0.9 * fs, 0.0).with_cell_factor(f);
            sc.refresh(&Team::solo(), &points, &r.fine);
            let radius = sc.distance_m + sc.skin_m;
            let cell = |u: usize| {
                let c = |k: usize, n: usize| (k / f).min(n - 2);
                [c(u / r.fine.nx, grid.nz), c(u % r.fine.nx, grid.nx)]
            };
            let mut n_listed = 0;
            for u in 0..points.len() {
                let listed = &partners(&sc, u);
                n_listed += listed.len();
                for v in 0..points.len() {
                    let ([a, b], [c, d]) = (cell(u), cell(v));
                    let want = points[u].distance_squared(points[v]) < radius * radius
                        && a.abs_diff(c).max(b.abs_diff(d)) >= 2;
                    let count = listed.iter().filter(|&&k| k as usize == v).count();
                    assert_eq!(count, usize::from(want), "factor {f}: pair {u} {v}");
                }
            }
            assert!(n_listed > 0);
        }
    }
}
