//! The simulation state and its step: XPBD with small substeps.
//!
//! State is flat arrays (`pos`, `prev_pos`, `vel`, `inv_mass`), constraints are flat
//! index/rest-length arrays (see [`crate::constraints`]). One frame is
//!
//! ```text
//! update pickers (release / grasp, clip the move)
//! repeat substeps:
//!     integrate            gravity, damping, speed limit; held particles follow their picker
//!     solve constraints    stretch → shear → bend, block Gauss–Seidel
//!     solve self-collision Jacobi pass over the Verlet neighbour lists
//!     contacts, velocities floor with friction, picker spheres, v = (x − x_prev) / h
//! ```
//!
//! Each stage is a pass over fixed parts of the cloth (chunks of particles, blocks of
//! rows, groups of pairs) run by the frame's [`crate::team`]; a part's result never
//! depends on which thread ran it.

use glam::Vec3A;

use crate::SimParams;
use crate::collision::{self, CHUNK, Corrections, SelfCollision};
use crate::constraints::Constraints;
use crate::contacts::{ChunkContacts, NO_CORRECTIONS, OWN_PASS, REFINED_POINTS};
use crate::grid::Grid;
use crate::picker::nearest_free_particle;
pub use crate::picker::{Aabb, Picker, PickerCommand};
use crate::refine::Refinement;
use crate::team::{SplitMut, Team, with_team};

/// Particles per thread of a frame, at least: smaller shares make too few parallel items
/// per pass to pay for the hand-offs (two threads stepped the `quick` preset's 31 × 19
/// cloth at 469 env steps/s against 528 on one, 49 × 30 at 277 against 240).
const TEAM_MIN_PARTICLES: usize = 2 * CHUNK;

/// Errors building a simulation from parameters.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// A parameter is out of its valid range.
    #[error("invalid simulation parameter `{name}`: {reason}")]
    InvalidParam {
        /// Dotted config path of the parameter, e.g. `cloth.mass_kg`.
        name: &'static str,
        /// What is wrong and what is allowed.
        reason: String,
    },
}

/// A cloth scene: particles, constraints, pickers. A clone continues exactly as the original
/// would (it carries the neighbour lists and frame counter too).
#[derive(Clone)]
pub struct Sim {
    params: SimParams,
    grid: Grid,
    /// Particle radius, metres (floor and sphere contact, grasp reach).
    radius_m: f32,
    pos: Vec<Vec3A>,
    prev_pos: Vec<Vec3A>,
    vel: Vec<Vec3A>,
    inv_mass: Vec<f32>,
    /// Inverse mass of a free particle (all particles have the same mass).
    free_inv_mass: f32,
    initial_pos: Vec<Vec3A>,
    constraints: Constraints,
    /// The self-collision points (the particle grid refined for coarse cloths).
    refinement: Refinement,
    /// Collision points' positions, previous positions and inverse masses (refined only).
    collision_points: CollisionPoints,
    self_collision: SelfCollision,
    pickers: Vec<Picker>,
    frames: u64,
    /// Non-finite positions replaced since construction (see [`FrameStats`]).
    non_finite_positions: u64,
    clock: StageClock,
    /// Most threads one frame may use (0: as many as the cloth's size pays for).
    max_threads: usize,
}

/// What a frame did that its resulting state does not show (see [`Sim::step_frame`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct FrameStats {
    /// Particle positions that came out of a substep NaN or infinite, summed over the
    /// frame's substeps. Each was put back where the particle was before that substep, so
    /// one bad particle cannot poison the neighbour lists, but it means the simulation blew
    /// up: 0 in a healthy one.
    pub non_finite_positions: u64,
}

/// Scratch buffers of the refined self-collision points.
#[derive(Clone, Debug, Default)]
struct CollisionPoints {
    pos: Vec<Vec3A>,
    prev: Vec<Vec3A>,
    /// Per-particle correction from the points' contacts.
    delta: Vec<Vec3A>,
    count: Vec<u32>,
}

/// Stages of a substep, for profiling.
#[derive(Clone, Copy, Debug)]
enum Stage {
    Integrate,
    Constraints,
    Tethers,
    NeighbourLists,
    SelfCollision,
    Contacts,
}

/// Wall-clock seconds spent in each stage of the substeps since profiling was turned on
/// (see [`Sim::set_profiling`]).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct StageTimes {
    /// Gravity, damping and prediction.
    pub integrate_s: f64,
    /// Stretch, shear and bending constraints.
    pub constraints_s: f64,
    /// Long-range attachments to held particles.
    pub tethers_s: f64,
    /// Checking and rebuilding the self-collision neighbour lists.
    pub neighbour_lists_s: f64,
    /// The self-collision pass.
    pub self_collision_s: f64,
    /// Floor, spheres and velocity update.
    pub contacts_s: f64,
}

/// Accumulates [`StageTimes`] when enabled.
#[derive(Clone, Debug, Default)]
struct StageClock {
    enabled: bool,
    last: Option<std::time::Instant>,
    times: StageTimes,
}

impl StageClock {
    fn start(&mut self) {
        if self.enabled {
            self.last = Some(std::time::Instant::now());
        }
    }

    fn lap(&mut self, stage: Stage) {
        let Some(last) = self.last else { return };
        let now = std::time::Instant::now();
        let dt = (now - last).as_secs_f64();
        self.last = Some(now);
        let t = &mut self.times;
        *match stage {
            Stage::Integrate => &mut t.integrate_s,
            Stage::Constraints => &mut t.constraints_s,
            Stage::Tethers => &mut t.tethers_s,
            Stage::NeighbourLists => &mut t.neighbour_lists_s,
            Stage::SelfCollision => &mut t.self_collision_s,
            Stage::Contacts => &mut t.contacts_s,
        } += dt;
    }
}

impl Sim {
    /// Builds a flat cloth on the floor, centred at the origin and rotated about y by
    /// `params.cloth.rotation_rad`, with no pickers. Particle centres rest at
    /// y = [`Sim::particle_radius_m`], touching the floor y = 0.
    pub fn new(params: &SimParams) -> Result<Self, SimError> {
        params.validate()?;
        let grid = Grid::new(&params.cloth);
        let s = &params.solver;
        let refinement = Refinement::new(grid, s.collision_max_spacing_m);
        if refinement.fine.nx.saturating_mul(refinement.fine.nz) > crate::params::MAX_PARTICLES {
            return Err(SimError::InvalidParam {
                name: "solver.collision_max_spacing_m",
                reason: format!(
                    "refines the grid to more than {} collision points",
                    crate::params::MAX_PARTICLES
                ),
            });
        }
        let collision_distance_m = s.collision_distance_factor * refinement.fine.min_spacing_m();
        let n_points = refinement.fine.len();
        let radius_m = s.particle_radius_factor * collision_distance_m;
        let pos = grid.rest_positions(radius_m, params.cloth.rotation_rad);
        let n = pos.len();
        let free_inv_mass = n as f32 / params.cloth.mass_kg;
        Ok(Self {
            params: params.clone(),
            grid,
            radius_m,
            prev_pos: pos.clone(),
            vel: vec![Vec3A::ZERO; n],
            inv_mass: vec![free_inv_mass; n],
            free_inv_mass,
            initial_pos: pos.clone(),
            pos,
            constraints: grid.constraints(s.block_rows as usize),
            self_collision: SelfCollision::new(
                n_points,
                collision_distance_m,
                s.collision_skin_factor * collision_distance_m,
                s.collision_filter_factor * refinement.fine.min_spacing_m(),
            )
            .with_patch_skin(s.collision_patch_skin_factor * collision_distance_m)
            .with_rest_skin(s.collision_rest_skin_factor * collision_distance_m)
            .with_cell_factor(refinement.factor),
            refinement,
            collision_points: CollisionPoints::default(),
            pickers: Vec::new(),
            frames: 0,
            non_finite_positions: 0,
            clock: StageClock::default(),
            max_threads: 0,
        })
    }

    /// Adds a picker at `pos` (clipped to `bounds`, shrunk by the picker radius).
    ///
    /// The stored [`Picker::bounds`] is the shrunk box: `bounds.min + r` to `bounds.max − r`
    /// on every axis (an axis narrower than 2r collapses to its midpoint), so the whole
    /// sphere stays inside `bounds`.
    pub fn add_picker(&mut self, pos: Vec3A, bounds: Aabb) {
        let bounds = bounds.shrunk(self.params.picker.radius_m);
        self.pickers.push(Picker {
            pos: bounds.clip(pos),
            bounds,
            held: None,
        });
    }

    /// Advances one frame (`solver.frame_dt_s`), applying one command per picker
    /// (`commands[k]` drives picker k; a missing command means "stay, release"), and
    /// reports what the frame hid in its state ([`FrameStats`]).
    ///
    /// Uses threads of the current rayon pool (the global pool outside one) as one team
    /// for the whole frame (see the crate's `team` module), one per 1 024 particles at
    /// most (a smaller cloth steps on the calling thread alone); the result does not
    /// depend on the number of threads.
    pub fn step_frame(&mut self, commands: &[PickerCommand]) -> FrameStats {
        let mut threads = self.pos.len().div_ceil(TEAM_MIN_PARTICLES);
        if self.max_threads > 0 {
            threads = threads.min(self.max_threads);
        }
        let stats = if threads <= 1 {
            self.step_frame_with(&Team::solo(), commands)
        } else {
            with_team(threads, |team| self.step_frame_with(team, commands))
        };
        self.non_finite_positions += stats.non_finite_positions;
        stats
    }

    /// The frame itself; see the module docs for the stages.
    fn step_frame_with(&mut self, team: &Team, commands: &[PickerCommand]) -> FrameStats {
        let mut stats = FrameStats::default();
        let moves = self.update_pickers(commands);
        let s = &self.params.solver;
        let substeps = s.substeps;
        let h = s.frame_dt_s / substeps as f32;
        let alpha_tilde = self.alpha_tilde(h);
        let starts: Vec<Vec3A> = self.pickers.iter().map(|p| p.pos).collect();
        self.clock.start();
        for step in 0..substeps {
            let fraction = (step + 1) as f32 / substeps as f32;
            let centres: Vec<Vec3A> = starts
                .iter()
                .zip(&moves)
                .map(|(&p, &m)| p + m * fraction)
                .collect();
            self.integrate(team, h, &moves, substeps as f32);
            self.clock.lap(Stage::Integrate);
            for _ in 0..self.params.solver.iterations {
                self.constraints
                    .solve(team, &mut self.pos, &self.inv_mass, alpha_tilde);
            }
            self.clock.lap(Stage::Constraints);
            self.solve_tethers(team);
            self.clock.lap(Stage::Tethers);
            if self.params.solver.self_collision {
                self.solve_self_collision(team);
            }
            stats.non_finite_positions += self.contacts_and_velocities(team, h, &centres);
            self.clock.lap(Stage::Contacts);
        }
        for (picker, (start, m)) in self.pickers.iter_mut().zip(starts.iter().zip(&moves)) {
            picker.pos = *start + *m;
        }
        self.clock.last = None;
        self.frames += 1;
        stats
    }

    /// Self-collision: refreshes the neighbour lists and computes the corrections, on the
    /// particles or on the refined collision points (whose corrections are spread back to
    /// the particles).
    fn solve_self_collision(&mut self, team: &Team) {
        let s = &self.params.solver;
        let (relaxation, friction) = (s.collision_relaxation, s.self_friction);
        if self.refinement.factor == 1 {
            self.self_collision.refresh(team, &self.pos, &self.grid);
            self.clock.lap(Stage::NeighbourLists);
            self.self_collision.solve(
                team,
                &self.pos,
                &self.prev_pos,
                &self.inv_mass,
                relaxation,
                friction,
            );
            self.clock.lap(Stage::SelfCollision);
            return;
        }
        let (r, c) = (&self.refinement, &mut self.collision_points);
        r.interpolate(&self.pos, &mut c.pos);
        r.interpolate(&self.prev_pos, &mut c.prev);
        self.self_collision.refresh(team, &c.pos, &r.fine);
        self.clock.lap(Stage::NeighbourLists);
        c.delta.resize(self.pos.len(), Vec3A::ZERO);
        self.self_collision.solve_refined(
            &c.pos,
            &c.prev,
            &self.inv_mass,
            r,
            relaxation,
            friction,
            &mut c.delta,
            &mut c.count,
        );
        self.clock.lap(Stage::SelfCollision);
    }

    /// Releases and grasps as the pick flags say (grasping from the centre before this
    /// frame's move) and returns each picker's clipped displacement for this frame.
    fn update_pickers(&mut self, commands: &[PickerCommand]) -> Vec<Vec3A> {
        let reach = self.params.picker.radius_m + self.radius_m + self.params.picker.grasp_margin_m;
        let mut moves = Vec::with_capacity(self.pickers.len());
        for k in 0..self.pickers.len() {
            let command = commands.get(k).copied().unwrap_or_default();
            match (command.pick, self.pickers[k].held) {
                (false, Some(i)) => {
                    self.inv_mass[i] = self.free_inv_mass;
                    self.pickers[k].held = None;
                }
                (true, None) => {
                    let taken: Vec<usize> = self.pickers.iter().filter_map(|p| p.held).collect();
                    let grabbed =
                        nearest_free_particle(&self.pos, self.pickers[k].pos, reach, &taken);
                    if let Some(i) = grabbed {
                        self.inv_mass[i] = 0.0;
                        self.vel[i] = Vec3A::ZERO;
                    }
                    self.pickers[k].held = grabbed;
                }
                _ => {}
            }
            let picker = &self.pickers[k];
            let delta = Vec3A::select(
                command.delta_m.is_finite_mask(),
                command.delta_m,
                Vec3A::ZERO,
            );
            moves.push(picker.bounds.clip(picker.pos + delta) - picker.pos);
        }
        moves
    }

    /// XPBD compliance over h² for each constraint kind; bending compliance is scaled with
    /// (spacing / reference)⁴ (see [`crate::SolverParams::bend_compliance_m_per_n`]).
    fn alpha_tilde(&self, h: f32) -> [f32; 3] {
        let s = &self.params.solver;
        let bend_scale = (self.grid.min_spacing_m() / s.bend_reference_spacing_m).powi(4);
        [
            s.stretch_compliance_m_per_n,
            s.shear_compliance_m_per_n,
            s.bend_compliance_m_per_n * bend_scale,
        ]
        .map(|alpha| alpha / (h * h))
    }

    /// Predicts positions: v += g h, damping, speed limit, x += v h. Held particles move
    /// by their picker's displacement for this substep.
    fn integrate(&mut self, team: &Team, h: f32, moves: &[Vec3A], substeps: f32) {
        let s = &self.params.solver;
        let gravity = Vec3A::new(0.0, s.gravity_mps2 * h, 0.0);
        let damping = (1.0 - s.damping_per_s * h).max(0.0);
        let max_speed = s.max_speed_mps;
        let n = self.pos.len();
        let (pos, prev, vel) = (
            SplitMut::new(&mut self.pos),
            SplitMut::new(&mut self.prev_pos),
            SplitMut::new(&mut self.vel),
        );
        let inv_mass = &self.inv_mass;
        team.for_each_chunk(n, CHUNK, |r| {
            // SAFETY: each item takes its own chunk.
            let (pos, prev, vel) = unsafe {
                (
                    pos.part(r.clone()),
                    prev.part(r.clone()),
                    vel.part(r.clone()),
                )
            };
            let w = &inv_mass[r];
            for k in 0..pos.len() {
                prev[k] = pos[k];
                if w[k] > 0.0 {
                    let v = ((vel[k] + gravity) * damping).clamp_length_max(max_speed);
                    vel[k] = v;
                    pos[k] += v * h;
                }
            }
        });
        for (picker, m) in self.pickers.iter().zip(moves) {
            if let Some(i) = picker.held {
                self.pos[i] += *m / substeps;
            }
        }
    }

    /// Long-range attachments (tethers): a particle can be no farther from a held particle
    /// than their rest distance × (1 + `tether_slack`), since the geodesic distance on an
    /// inextensible cloth bounds the straight one. Held particles have infinite mass, so
    /// each particle is projected on its own (no pairs), which makes the hanging cloth
    /// converge far faster than the grid constraints alone.
    fn solve_tethers(&mut self, team: &Team) {
        let s = &self.params.solver;
        if !s.tethers {
            return;
        }
        let scale = 1.0 + s.tether_slack;
        let scale_sq = scale * scale;
        let grid = self.grid;
        // Every held particle with its grid row and column. Held particles do not move
        // here (infinite mass), so one pass applies the pickers' tethers in turn.
        let anchors: Vec<(Vec3A, f32, f32)> = self
            .pickers
            .iter()
            .filter_map(|picker| picker.held)
            .map(|a| (self.pos[a], (a / grid.nx) as f32, (a % grid.nx) as f32))
            .collect();
        if anchors.is_empty() {
            return;
        }
        let pos = SplitMut::new(&mut self.pos);
        let inv_mass = &self.inv_mass;
        let rows_per_item = CHUNK.div_ceil(grid.nx);
        team.for_each_chunk(grid.nz, rows_per_item, |rows| {
            for row in rows {
                let r = row * grid.nx..(row + 1) * grid.nx;
                // SAFETY: each item takes its own rows.
                let (pos, w) = (unsafe { pos.part(r.clone()) }, &inv_mass[r]);
                for &(anchor, ra, ca) in &anchors {
                    let dz = (row as f32 - ra) * grid.spacing_m[1];
                    for (col, (p, &w)) in pos.iter_mut().zip(w).enumerate() {
                        let dx = (col as f32 - ca) * grid.spacing_m[0];
                        let rest_sq = dx * dx + dz * dz;
                        let d = *p - anchor;
                        let d2 = d.length_squared();
                        // Most particles are well within reach: a test without the square
                        // root first (limit² is rest² × scale² up to rounding).
                        if w > 0.0 && d2 > rest_sq * scale_sq * (1.0 - 1e-5) {
                            let limit = rest_sq.sqrt() * scale;
                            if d2 > limit * limit {
                                *p = anchor + d * (limit / d2.sqrt());
                            }
                        }
                    }
                }
            }
        });
    }

    /// Applies the self-collision corrections, the floor (with friction) and the picker
    /// spheres, then derives velocities from the substep's motion and bounds the longest
    /// move of a particle in it for the self-collision lists (see
    /// [`SelfCollision::max_move_m`]). Returns the number of non-finite positions it put
    /// back where they were before the substep ([`FrameStats::non_finite_positions`]).
    ///
    /// A held particle may sit deep inside its picker's sphere (it keeps its offset from
    /// the centre, and the floor stops it while the picker presses on down). A particle at
    /// rest distance r from it stays within about r of it, so the sphere can push it out to
    /// the contact distance (picker radius + particle radius) only if r is at least that
    /// distance: pushing the nearer ones stretched the edges around the grasp by 100 % and
    /// more, and the stored energy flung the cloth away on release (worst on coarse grids,
    /// where those edges are a large part of the cloth). So the sphere of a picker does not
    /// act on particles closer than the contact distance to its held particle in the rest
    /// shape (its grip).
    fn contacts_and_velocities(&mut self, team: &Team, h: f32, centres: &[Vec3A]) -> u64 {
        let s = &self.params.solver;
        let radius = self.radius_m;
        let friction = s.floor_friction;
        let max_speed = s.max_speed_mps;
        let reach = self.params.picker.radius_m + radius;
        let spheres: Vec<(Vec3A, usize)> = self
            .pickers
            .iter()
            .zip(centres)
            .map(|(p, &c)| (c, p.held.unwrap_or(usize::MAX)))
            .collect();
        // The self-collision corrections: of the particles' own pass, or spread back from
        // the refined points.
        let (corrections, delta): (Option<Corrections>, &[Vec3A]) =
            match (s.self_collision, self.refinement.factor) {
                (false, _) => (None, &[]),
                (true, 1) => (Some(self.self_collision.corrections()), &[]),
                (true, _) => (None, &self.collision_points.delta),
            };
        let contact = ChunkContacts {
            corrections,
            delta,
            spheres,
            grid: self.grid,
            radius,
            reach,
            friction,
            max_speed,
            inv_h: 1.0 / h,
        };
        let n = self.pos.len();
        let (pos, vel) = (SplitMut::new(&mut self.pos), SplitMut::new(&mut self.vel));
        let (prev_pos, inv_mass) = (&self.prev_pos, &self.inv_mass);
        // Per chunk, the largest |x|, |y| and |z| of a particle's move in this substep
        // (cheaper than lengths; their length bounds the longest move), and the number of
        // non-finite positions replaced.
        let mut moves = vec![(Vec3A::ZERO, 0u32); n.div_ceil(CHUNK)];
        let moves_out = SplitMut::new(&mut moves);
        team.for_each_chunk(n, CHUNK, |r| {
            // SAFETY: each item takes its own chunk (and its chunk's slot).
            let (pos, vel, slot) = unsafe {
                (
                    pos.part(r.clone()),
                    vel.part(r.clone()),
                    moves_out.item(r.start / CHUNK),
                )
            };
            let (prev, w) = (&prev_pos[r.clone()], &inv_mass[r.clone()]);
            *slot = match (contact.corrections.is_some(), contact.delta.is_empty()) {
                (true, _) => contact.chunk::<OWN_PASS>(r.start, pos, vel, prev, w),
                (false, false) => contact.chunk::<REFINED_POINTS>(r.start, pos, vel, prev, w),
                (false, true) => contact.chunk::<NO_CORRECTIONS>(r.start, pos, vel, prev, w),
            };
        });
        let longest = moves.iter().fold(Vec3A::ZERO, |a, &(m, _)| a.max(m));
        self.self_collision.max_move_m = longest.length();
        moves.iter().map(|&(_, c)| u64::from(c)).sum()
    }

    /// Particle positions, index = row * nx + col.
    pub fn positions(&self) -> &[Vec3A] {
        &self.pos
    }
    /// Particle velocities, m/s.
    pub fn velocities(&self) -> &[Vec3A] {
        &self.vel
    }
    /// Particle positions at construction (the rest layout).
    pub fn initial_positions(&self) -> &[Vec3A] {
        &self.initial_pos
    }
    /// Inverse masses (0 = held / infinite mass).
    pub fn inv_mass(&self) -> &[f32] {
        &self.inv_mass
    }
    /// The particle grid `[nx, nz]`.
    pub fn grid(&self) -> [usize; 2] {
        [self.grid.nx, self.grid.nz]
    }
    /// Caps the threads one frame may use (0: no cap), e.g. to step many scenes in parallel
    /// one thread each. The result does not depend on it.
    pub fn set_max_threads(&mut self, max_threads: usize) {
        self.max_threads = max_threads;
    }

    /// Rest spacing between grid neighbours along x and z, metres.
    pub fn spacing_m(&self) -> [f32; 2] {
        self.grid.spacing_m
    }
    /// The pickers.
    pub fn pickers(&self) -> &[Picker] {
        &self.pickers
    }
    /// The parameters this scene was built from.
    pub fn params(&self) -> &SimParams {
        &self.params
    }
    /// Minimum distance kept between non-neighbouring particles (self-collision), metres.
    pub fn collision_distance_m(&self) -> f32 {
        self.self_collision.distance_m
    }
    /// Particle radius, metres: the flat cloth rests at this height, the floor and picker
    /// spheres push particle centres to this distance, and it is part of the grasp reach.
    pub fn particle_radius_m(&self) -> f32 {
        self.radius_m
    }
    /// Distance from a picker's centre within which it can grasp a particle, metres
    /// (picker radius + particle radius + grasp margin).
    pub fn grasp_reach_m(&self) -> f32 {
        self.params.picker.radius_m + self.radius_m + self.params.picker.grasp_margin_m
    }
    /// Strain of the stretch constraints, |x_b − x_a| / rest − 1: (mean, max).
    pub fn stretch_strain(&self) -> (f32, f32) {
        let (mut sum, mut max, mut n) = (0.0f64, f32::MIN, 0usize);
        self.for_each_stretch_strain(|e| {
            sum += f64::from(e);
            max = max.max(e);
            n += 1;
        });
        ((sum / n as f64) as f32, max)
    }
    /// The largest strain of a stretch constraint either way, |len − rest| / rest (0 for a
    /// cloth at rest).
    pub fn max_stretch_strain(&self) -> f32 {
        let mut max = 0.0f32;
        self.for_each_stretch_strain(|e| max = max.max(e.abs()));
        max
    }
    /// Calls `f` with |x_b − x_a| / rest − 1 of every stretch edge, row by row.
    fn for_each_stretch_strain(&self, mut f: impl FnMut(f32)) {
        let (nx, nz) = (self.grid.nx, self.grid.nz);
        let [sx, sz] = self.grid.spacing_m;
        for row in 0..nz {
            for col in 0..nx {
                let i = self.grid.index(row, col);
                if col + 1 < nx {
                    f(self.pos[i].distance(self.pos[i + 1]) / sx - 1.0);
                }
                if row + 1 < nz {
                    f(self.pos[i].distance(self.pos[i + nx]) / sz - 1.0);
                }
            }
        }
    }
    /// The closest pair of self-collision points (the particles, or the refined points of
    /// a coarse grid, see [`crate::SolverParams::collision_max_spacing_m`]) whose rest
    /// distance is at least the collision distance (the pairs FleX would collide), among
    /// pairs closer than the collision distance: (i, j, distance in metres) with i < j, or `None` if no such pair is closer
    /// than the collision distance. A diagnostic (spatial hash, O(n)), not used by the step.
    pub fn closest_colliding_pair(&self) -> Option<(usize, usize, f32)> {
        let d = self.collision_distance_m();
        let mut points = Vec::new();
        self.refinement.interpolate(&self.pos, &mut points);
        collision::closest_pair(&points, &self.refinement.fine, d, d)
    }
    /// Distance of [`Sim::closest_colliding_pair`], or the collision distance if there is
    /// none, metres.
    pub fn closest_colliding_pair_m(&self) -> f32 {
        self.closest_colliding_pair()
            .map_or(self.collision_distance_m(), |(_, _, d)| d)
    }
    /// Turns per-stage timing on or off (off by default; it only reads the clock a few
    /// times per substep and never changes the results). Turning it on resets the times.
    pub fn set_profiling(&mut self, enabled: bool) {
        self.clock = StageClock {
            enabled,
            ..StageClock::default()
        };
    }
    /// Time spent per stage since profiling was turned on.
    pub fn stage_times(&self) -> StageTimes {
        self.clock.times
    }
    /// Frames stepped so far.
    pub fn frames(&self) -> u64 {
        self.frames
    }
    /// Non-finite positions replaced so far, summed over every frame since construction
    /// (see [`FrameStats::non_finite_positions`]): 0 unless the simulation blew up.
    pub fn non_finite_positions(&self) -> u64 {
        self.non_finite_positions
    }
    /// Self-collision neighbour-list rebuilds so far and the current number of candidate
    /// pairs, for benchmarks.
    pub fn self_collision_stats(&self) -> (u64, usize) {
        (
            self.self_collision.rebuilds,
            self.self_collision.candidate_count(),
        )
    }
    /// Searches of the self-collision patch pairs (spatial hash) so far, for benchmarks.
    pub fn self_collision_patch_searches(&self) -> u64 {
        self.self_collision.patch_rebuilds
    }
    /// A 64-bit hash of the positions' bytes (FNV-1a), for determinism checks: x, y, z of
    /// each particle as little-endian f32, in index order.
    pub fn state_hash(&self) -> u64 {
        let mut h: u64 = 0xcbf2_9ce4_8422_2325;
        for p in &self.pos {
            for v in [p.x, p.y, p.z] {
                for byte in v.to_le_bytes() {
                    h ^= u64::from(byte);
                    h = h.wrapping_mul(0x0000_0100_0000_01b3);
                }
            }
        }
        h
    }
}

#[cfg(test)]
mod tests;
