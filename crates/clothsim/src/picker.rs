//! Sphere pickers: clipping their motion, grasping and releasing particles.

use glam::Vec3A;

/// An axis-aligned box, metres.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Aabb {
    /// Minimum corner.
    pub min: Vec3A,
    /// Maximum corner.
    pub max: Vec3A,
}

impl Aabb {
    /// The box shrunk by `margin_m` on every side; an axis that would invert collapses to
    /// its midpoint.
    pub fn shrunk(&self, margin_m: f32) -> Self {
        let mid = 0.5 * (self.min + self.max);
        let min = (self.min + Vec3A::splat(margin_m)).min(mid);
        let max = (self.max - Vec3A::splat(margin_m)).max(mid);
        Self { min, max }
    }

    /// The point of the box nearest to `p`. Never panics; a non-finite coordinate of `p`
    /// becomes the box's minimum along that axis (and a non-finite box leaves `p` as is).
    pub fn clip(&self, p: Vec3A) -> Vec3A {
        let c = |v: f32, lo: f32, hi: f32| {
            let v = if v.is_finite() { v } else { lo };
            let v = v.max(lo).min(hi);
            if v.is_finite() { v } else { 0.0 }
        };
        Vec3A::new(
            c(p.x, self.min.x, self.max.x),
            c(p.y, self.min.y, self.max.y),
            c(p.z, self.min.z, self.max.z),
        )
    }
}

/// A sphere picker: a solid sphere that pushes the cloth and can hold one particle.
#[derive(Clone, Debug, PartialEq)]
pub struct Picker {
    /// Centre, metres.
    pub pos: Vec3A,
    /// The box the centre is clipped to (the box given to `Sim::add_picker`, already shrunk
    /// by the picker radius).
    pub bounds: Aabb,
    /// The particle held, if any.
    pub held: Option<usize>,
}

/// What a picker does during one frame.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct PickerCommand {
    /// Desired displacement of the centre this frame, metres (clipped to the picker's bounds).
    pub delta_m: Vec3A,
    /// Pick flag: grasp (if holding nothing) or keep holding while true; release when false.
    pub pick: bool,
}

/// The particle nearest to `centre` within `reach_m` that is not in `taken`; ties go to
/// the lower index.
pub(crate) fn nearest_free_particle(
    pos: &[Vec3A],
    centre: Vec3A,
    reach_m: f32,
    taken: &[usize],
) -> Option<usize> {
    let reach_sq = reach_m * reach_m;
    let mut best: Option<(usize, f32)> = None;
    for (i, p) in pos.iter().enumerate() {
        let d2 = p.distance_squared(centre);
        if d2 <= reach_sq && best.is_none_or(|(_, b)| d2 < b) && !taken.contains(&i) {
            best = Some((i, d2));
        }
    }
    best.map(|(i, _)| i)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shrunk_box_clips_and_collapses() {
        let b = Aabb {
            min: Vec3A::new(-1.0, 0.0, -0.4),
            max: Vec3A::new(1.0, 0.5, -0.35),
        }
        .shrunk(0.05);
        assert_eq!(b.min.x, -0.95);
        assert_eq!(b.max.y, 0.45);
        assert!((b.min.z - (-0.375)).abs() < 1e-6 && b.min.z == b.max.z);
        assert_eq!(
            b.clip(Vec3A::new(2.0, -1.0, 0.0)),
            Vec3A::new(0.95, 0.05, b.min.z)
        );
        assert_eq!(b.clip(Vec3A::new(f32::NAN, 0.2, f32::INFINITY)).x, -0.95);
    }

    #[test]
    fn nearest_free_particle_skips_taken_and_far() {
        let pos = [
            Vec3A::ZERO,
            Vec3A::new(0.1, 0.0, 0.0),
            Vec3A::new(0.2, 0.0, 0.0),
        ];
        let c = Vec3A::new(0.04, 0.0, 0.0);
        assert_eq!(nearest_free_particle(&pos, c, 0.1, &[]), Some(0));
        assert_eq!(nearest_free_particle(&pos, c, 0.1, &[0]), Some(1));
        assert_eq!(nearest_free_particle(&pos, c, 0.01, &[]), None);
    }
}
