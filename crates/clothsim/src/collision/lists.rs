//! The self-collision neighbour lists: near pairs as runs of consecutive pairs of fixed
//! grid offsets, far pairs from cached pairs of particle patches, found on a grid of cells
//! (a counting sort); and the spatial hash of the closest-pair diagnostic.

use glam::Vec3A;

use super::solve::{close_mask, dist_sq4};
use super::{CHUNK, PASS_GROUPS, REST_SUBSTEPS, SelfCollision};
use crate::grid::Grid;
use crate::team::{SplitMut, Team};

impl SelfCollision {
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
}

/// Candidate pairs (i + k, j + k) for k < len: consecutive pairs of one grid offset.
#[derive(Clone, Copy, Debug)]
pub(super) struct Run {
    pub(super) i: u32,
    pub(super) j: u32,
    pub(super) len: u32,
    /// The smallest distance of the run's pairs when the lists were built, metres.
    pub(super) gap: f32,
}

impl Run {
    pub(super) fn pairs(self) -> impl Iterator<Item = [u32; 2]> {
        (0..self.len).map(move |k| [self.i + k, self.j + k])
    }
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
pub(super) struct CellGrid {
    origin: Vec3A,
    /// Cell size, metres: at least reach / SPAN, larger if the box would otherwise hold
    /// more than [`CellGrid::MAX_CELLS_PER_POINT`] cells per point.
    pub(super) cell_m: f32,
    dims: [usize; 3],
    /// Cell c holds `entries[first[c]..first[c + 1]]`.
    pub(super) first: Vec<u32>,
    pub(super) entries: Vec<u32>,
}

impl CellGrid {
    const MAX_CELLS_PER_POINT: usize = 8;
    /// 2: the patch-pair search at 96 × 58 took 0.43 / 0.39 / 0.46 ms per frame with 1, 2
    /// and 3.
    pub(super) const SPAN: usize = 2;

    /// The grid for finding the points within `reach_m` of each other.
    pub(super) fn new(points: &[Vec3A], reach_m: f32) -> Self {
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
    pub(super) fn for_each_near_run(&self, p: Vec3A, mut f: impl FnMut(std::ops::Range<usize>)) {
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
