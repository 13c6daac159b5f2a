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
//!
//! The neighbour lists are built in [`lists`], the contacts solved in [`solve`]; this module
//! holds their shared state.

use glam::{Vec3A, Vec4};

mod lists;
mod solve;
#[cfg(test)]
mod tests;

use lists::Run;
pub(crate) use lists::closest_pair;
pub(crate) use solve::Corrections;

/// Particles per parallel work item; the result does not depend on it.
pub(crate) const CHUNK: usize = 512;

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
}

/// Runs of candidate pairs the self-collision pass sums separately (in parallel) and then
/// adds up per particle. Part of the result's definition (it fixes the order of the
/// sums), so it does not follow the thread count.
const PASS_GROUPS: usize = 2;

/// Substeps the lists of the rest skin should last at the current speed, at least, for
/// the cloth to count as lying still (see [`SelfCollision::refresh`]).
const REST_SUBSTEPS: f32 = 256.0;
