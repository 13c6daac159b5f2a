//! A scripted two-picker fold, and SoftGym's picker layout: the reference trajectory that
//! proves the simulator can fold (used by tests, benchmarks and debug images).
//!
//! Waypoints (picker k goes to A corner k, then to the mirrored B corner k; the A side is
//! column 0, the B side column nx − 1; corner 0 is row 0, corner 1 row nz − 1):
//!
//! 1. approach: above the A corner at `hover_height_m`, pick off;
//! 2. descend: to `grasp_clearance` above the corner particle (distance picker radius +
//!    particle radius + half the grasp margin: within reach, but not pushing it), pick off;
//! 3. grasp: one frame with the pick flag on;
//! 4. carry: along a half ellipse over the fold line (the column midway between the
//!    corners) in `arc_segments` straight pieces, as if turning the A half over like a
//!    page: horizontal semi-axis = half the A–B corner distance (less `carry_inset_m`,
//!    so the crease is not dragged), height `arc_height_factor` × that; the arc ends
//!    with the held particle `release_drop_m` above its final place, one collision
//!    distance above the (inset) B corner;
//! 5. release: one frame with the pick flag off;
//! 6. retreat: straight up to `hover_height_m` (at least 3 cm above the release point),
//!    then wait `settle_frames`.
//!
//! [`FoldScript::phase`] counts these waypoints from 0: approach 0, descend 1, grasp 2,
//! arc pieces 3 ..= 2 + `arc_segments`, release, retreat.
//!
//! Each frame a picker moves towards its waypoint by at most `max_step_m` per axis.

use glam::Vec3A;
use serde::{Deserialize, Serialize};

use crate::{Aabb, PickerCommand, Sim};

/// SoftGym's picker layout: two pickers above the midpoint of the cloth's column-0 edge.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PickerLayout {
    /// Height of both picker centres at reset, metres. Default 0.1.
    pub height_m: f32,
    /// Offset of the pickers along z from the edge midpoint (−, +), metres. Default 0.1.
    pub offset_z_m: f32,
    /// Half extent of the clip box along x and z around the edge midpoint, metres.
    /// Default [0.7, 0.4].
    pub half_box_m: [f32; 2],
    /// Range of the clip box along y, metres. Default [0, 0.5].
    pub y_range_m: [f32; 2],
}

impl Default for PickerLayout {
    fn default() -> Self {
        Self {
            height_m: 0.1,
            offset_z_m: 0.1,
            half_box_m: [0.7, 0.4],
            y_range_m: [0.0, 0.5],
        }
    }
}

impl PickerLayout {
    /// Adds the two pickers to `sim`, placed relative to the midpoint of its initial
    /// column-0 edge (the box is axis-aligned, not rotated with the cloth).
    pub fn add_pickers(&self, sim: &mut Sim) {
        let [nx, nz] = sim.grid();
        let p = sim.initial_positions();
        let mid = 0.5 * (p[0] + p[(nz - 1) * nx]);
        let bounds = Aabb {
            min: Vec3A::new(
                mid.x - self.half_box_m[0],
                self.y_range_m[0],
                mid.z - self.half_box_m[1],
            ),
            max: Vec3A::new(
                mid.x + self.half_box_m[0],
                self.y_range_m[1],
                mid.z + self.half_box_m[1],
            ),
        };
        for dz in [-self.offset_z_m, self.offset_z_m] {
            sim.add_picker(Vec3A::new(mid.x, self.height_m, mid.z + dz), bounds);
        }
    }
}

/// Parameters of the scripted fold.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FoldParams {
    /// Largest picker move per axis per frame, metres. Default 0.01 (the action limit).
    pub max_step_m: f32,
    /// Height of the picker centres when approaching and after retreating, metres.
    /// Default 0.1.
    pub hover_height_m: f32,
    /// Height of the carrying arc over its horizontal semi-axis. Default 1.0 (a half
    /// circle: the A half stays taut from the crease to the corner, so neither drags the
    /// B half along the floor nor falls in a heap).
    pub arc_height_factor: f32,
    /// Straight pieces of the carrying arc. Default 12.
    pub arc_segments: u32,
    /// Height above its final layer position (one collision distance over the B corner)
    /// at which the held particle is let go, metres. Dropping from a little above keeps
    /// the picker sphere from pressing the cloth near the corner into the layer below.
    /// Default 0.02.
    pub release_drop_m: f32,
    /// How far short of the B corner (towards the A corner) each held corner is carried,
    /// metres: the crease of the fold uses up some cloth, and carrying the corner all the
    /// way would drag the lower half along the floor. Default 0.03.
    pub carry_inset_m: f32,
    /// Frames to wait after the retreat. Default 60.
    pub settle_frames: u32,
}

impl Default for FoldParams {
    fn default() -> Self {
        Self {
            max_step_m: 0.01,
            hover_height_m: 0.1,
            arc_height_factor: 1.0,
            arc_segments: 12,
            release_drop_m: 0.02,
            carry_inset_m: 0.03,
            settle_frames: 60,
        }
    }
}

/// One waypoint for both pickers.
#[derive(Clone, Debug, PartialEq)]
struct Waypoint {
    targets: Vec<Vec3A>,
    pick: bool,
    /// Frames to stay once reached.
    wait_frames: u32,
}

/// The scripted fold as a frame-by-frame command source for a sim with two pickers.
#[derive(Clone, Debug, PartialEq)]
pub struct FoldScript {
    max_step_m: f32,
    waypoints: Vec<Waypoint>,
    current: usize,
    waited: u32,
}

impl FoldScript {
    /// Plans the fold for `sim`'s cloth from its initial layout.
    pub fn new(sim: &Sim, params: &FoldParams) -> Self {
        let [nx, nz] = sim.grid();
        let p = sim.initial_positions();
        let a = [p[0], p[(nz - 1) * nx]];
        let inset = |b: Vec3A, a: Vec3A| b + (a - b).normalize_or_zero() * params.carry_inset_m;
        let b = [inset(p[nx - 1], a[0]), inset(p[nz * nx - 1], a[1])];
        let clearance = sim.params().picker.radius_m
            + sim.particle_radius_m()
            + 0.5 * sim.params().picker.grasp_margin_m;
        let above = |c: [Vec3A; 2], y: f32| c.iter().map(|c| Vec3A::new(c.x, y, c.z)).collect();
        let at = |c: [Vec3A; 2], dy: f32| c.iter().map(|c| *c + Vec3A::new(0.0, dy, 0.0)).collect();
        let layer = sim.collision_distance_m() + params.release_drop_m;
        let w = |targets, pick, wait_frames| Waypoint {
            targets,
            pick,
            wait_frames,
        };
        let mut waypoints = vec![
            w(above(a, params.hover_height_m), false, 0),
            w(at(a, clearance), false, 0),
            w(at(a, clearance), true, 1),
        ];
        let n = params.arc_segments.max(1);
        for k in 1..=n {
            let t = k as f32 / n as f32;
            let (sin, cos) = (std::f32::consts::PI * t).sin_cos();
            let targets = a
                .iter()
                .zip(&b)
                .map(|(&a, &b)| {
                    let centre = 0.5 * (a + b);
                    let half = a - centre;
                    let rise = half.length() * params.arc_height_factor * sin;
                    centre + half * cos + Vec3A::new(0.0, rise + clearance + layer * t, 0.0)
                })
                .collect();
            waypoints.push(w(targets, true, 0));
        }
        waypoints.push(w(at(b, clearance + layer), false, 1));
        let retreat = params.hover_height_m.max(b[0].y + clearance + layer + 0.03);
        waypoints.push(w(above(b, retreat), false, params.settle_frames));
        Self {
            max_step_m: params.max_step_m,
            waypoints,
            current: 0,
            waited: 0,
        }
    }

    /// Whether the script has finished.
    pub fn done(&self) -> bool {
        self.current >= self.waypoints.len()
    }

    /// Index of the current waypoint (0-based, see the module docs), or the number of
    /// waypoints when done.
    pub fn phase(&self) -> usize {
        self.current
    }

    /// The commands for the next frame, or `None` when the script has finished.
    pub fn next_commands(&mut self, sim: &Sim) -> Option<Vec<PickerCommand>> {
        loop {
            let wp = self.waypoints.get(self.current)?;
            let reached = sim
                .pickers()
                .iter()
                .zip(&wp.targets)
                .all(|(p, t)| p.bounds.clip(*t).distance(p.pos) < 1e-6);
            if !reached {
                break;
            }
            if self.waited >= wp.wait_frames {
                self.current += 1;
                self.waited = 0;
                continue;
            }
            self.waited += 1;
            break;
        }
        let wp = &self.waypoints[self.current];
        let step = Vec3A::splat(self.max_step_m);
        Some(
            sim.pickers()
                .iter()
                .zip(&wp.targets)
                .map(|(p, t)| PickerCommand {
                    delta_m: (p.bounds.clip(*t) - p.pos).clamp(-step, step),
                    pick: wp.pick,
                })
                .collect(),
        )
    }
}
