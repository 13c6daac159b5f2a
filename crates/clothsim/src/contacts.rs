//! Contacts of the particles with the floor (with friction) and the picker spheres, and the
//! per-chunk loop of the substep's contacts pass that applies them together with the
//! self-collision corrections and derives the velocities (see
//! `Sim::contacts_and_velocities`).

use glam::Vec3A;

use crate::collision::Corrections;
use crate::grid::Grid;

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

// Where a substep's self-collision corrections come from (see [`ChunkContacts::chunk`]).
/// None: self-collision is off.
pub(crate) const NO_CORRECTIONS: u8 = 0;
/// The particles' own pass ([`Corrections`]).
pub(crate) const OWN_PASS: u8 = 1;
/// Spread back from the refined collision points.
pub(crate) const REFINED_POINTS: u8 = 2;

/// What the contacts pass needs besides the particles (see
/// `Sim::contacts_and_velocities`).
pub(crate) struct ChunkContacts<'a> {
    pub(crate) corrections: Option<Corrections<'a>>,
    /// Per-particle corrections from the refined points' contacts (refined grids only).
    pub(crate) delta: &'a [Vec3A],
    /// Each picker sphere's centre and the particle it holds (`usize::MAX`: none).
    pub(crate) spheres: Vec<(Vec3A, usize)>,
    pub(crate) grid: Grid,
    pub(crate) radius: f32,
    /// Picker radius + particle radius.
    pub(crate) reach: f32,
    pub(crate) friction: f32,
    pub(crate) max_speed: f32,
    pub(crate) inv_h: f32,
}

impl ChunkContacts<'_> {
    /// The contacts pass on the chunk of particles starting at `first`, with corrections
    /// from `MODE` ([`NO_CORRECTIONS`], [`OWN_PASS`] or [`REFINED_POINTS`], so the loop
    /// carries no test of it); returns the largest |x|, |y| and |z| of a move and the
    /// number of non-finite positions it replaced by the previous ones.
    #[inline(always)]
    pub(crate) fn chunk<const MODE: u8>(
        &self,
        first: usize,
        pos: &mut [Vec3A],
        vel: &mut [Vec3A],
        prev: &[Vec3A],
        w: &[f32],
    ) -> (Vec3A, u32) {
        let (radius, reach) = (self.radius, self.reach);
        // One length for all, so the loop needs no bounds checks.
        let n = pos.len();
        let (vel, prev, w) = (&mut vel[..n], &prev[..n], &w[..n]);
        // Kept in registers: the chunks' slots share cache lines.
        let mut chunk_longest = Vec3A::ZERO;
        let mut chunk_non_finite = 0u32;
        for k in 0..n {
            let i = first + k;
            let mut p = pos[k];
            if MODE == OWN_PASS
                && let Some(c) = &self.corrections
            {
                // SAFETY: each item takes its own particles' corrections (a held
                // particle's too, dropped: its sums must be cleared).
                let d = unsafe { c.take(i) };
                if w[k] > 0.0 {
                    p += d;
                }
            }
            if w[k] > 0.0 {
                if MODE == REFINED_POINTS {
                    p += self.delta[i];
                }
                for &(centre, held) in &self.spheres {
                    // The cloth within `reach` (rest distance) of the held particle
                    // is in the picker's grip: the sphere cannot push it out to
                    // `reach` while the held particle sits inside it, so it does not
                    // push it at all (see `contacts_and_velocities`).
                    // (The cheap test first: most particles are far from it.)
                    if p.distance_squared(centre) >= reach * reach {
                        continue;
                    }
                    let gripped =
                        held != usize::MAX && self.grid.rest_distance_sq(i, held) < reach * reach;
                    if !gripped {
                        sphere_contact(&mut p, centre, reach);
                    }
                }
                floor_contact(&mut p, prev[k], radius, self.friction);
            } else {
                p.y = p.y.max(radius);
            }
            if !p.is_finite() {
                // Counted and reported (FrameStats); replaced so the lists stay sound.
                p = prev[k];
                chunk_non_finite += 1;
            }
            pos[k] = p;
            let mut motion = p - prev[k];
            chunk_longest = chunk_longest.max(motion.abs());
            // On refined grids a tangle left by extreme actions (layers pulled through
            // each other) is pushed at forever; with elastic pushes that kept a 9 × 6
            // cloth moving at the speed limit. So refined contacts are perfectly
            // inelastic: a push stops the approach but leaves no velocity along itself.
            if MODE == REFINED_POINTS && self.delta[i] != Vec3A::ZERO {
                let normal = self.delta[i].normalize();
                motion -= normal * motion.dot(normal).max(0.0);
            }
            vel[k] = (motion * self.inv_h).clamp_length_max(self.max_speed);
        }
        (chunk_longest, chunk_non_finite)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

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
}
