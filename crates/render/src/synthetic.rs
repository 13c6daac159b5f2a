//! Synthetic cloth shapes for tests, benchmarks and pictures (no physics): a flat sheet and a
//! fold in progress, laid out like the simulator's grid (index = row · nx + col, columns
//! along +x, rows along +z, column 0 on the −x side).

use glam::Vec3A;
use serde::{Deserialize, Serialize};

/// SoftGym's picker radius in metres: the pickers of a [`SyntheticCloth::scene`].
pub const PICKER_RADIUS_M: f32 = 0.05;

/// A rectangular particle grid, optionally folded: the left half of the columns
/// (col < nx/2) rotates about the centre line x = 0 and comes to rest upside down on top of
/// the right half, `gap_m` above it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SyntheticCloth {
    /// Particles along x. Default 96 (SoftGym).
    pub nx: usize,
    /// Particles along z. Default 58 (SoftGym).
    pub nz: usize,
    /// Extent along x in metres. Default 0.6 m.
    pub size_x_m: f32,
    /// Extent along z in metres. Default 0.368 m.
    pub size_z_m: f32,
    /// Height of the flat sheet in metres. Default 0.005 m (resting on the floor).
    pub height_m: f32,
    /// Rotation of the whole sheet about +y through the origin, radians. Default 0.
    pub rotation_y_rad: f32,
    /// Fold progress: 0 flat, 0.5 left half standing upright, 1 folded flat on top. Default 0.
    pub fold: f32,
    /// Height of the folded layer above the lower one at fold = 1, metres. Default 0.01 m.
    pub gap_m: f32,
    /// Translation added after everything else, metres. Default zero.
    pub offset_m: [f32; 3],
    /// Amplitude of a smooth bump pattern added to y (crumpling for benchmarks), metres.
    /// Default 0.
    pub crumple_m: f32,
}

impl Default for SyntheticCloth {
    fn default() -> Self {
        Self {
            nx: 96,
            nz: 58,
            size_x_m: 0.6,
            size_z_m: 0.368,
            height_m: 0.005,
            rotation_y_rad: 0.0,
            fold: 0.0,
            gap_m: 0.01,
            offset_m: [0.0; 3],
            crumple_m: 0.0,
        }
    }
}

impl SyntheticCloth {
    /// A flat SoftGym-sized sheet with `nx` × `nz` particles.
    pub fn flat(nx: usize, nz: usize) -> Self {
        Self {
            nx,
            nz,
            ..Self::default()
        }
    }

    /// The scene of this cloth at `positions` (its [`Self::positions`]) with pickers of
    /// SoftGym's radius ([`PICKER_RADIUS_M`]) at `pickers`.
    pub fn scene<'a>(&self, positions: &'a [Vec3A], pickers: &'a [Vec3A]) -> crate::Scene<'a> {
        crate::Scene {
            positions,
            grid: self.grid(),
            pickers,
            picker_radius_m: PICKER_RADIUS_M,
        }
    }

    /// The grid dimensions `[nx, nz]` as [`crate::Scene`] wants them.
    pub fn grid(&self) -> [usize; 2] {
        [self.nx, self.nz]
    }

    /// Particle positions, row-major (index = row · nx + col).
    pub fn positions(&self) -> Vec<Vec3A> {
        let mut out = Vec::with_capacity(self.nx * self.nz);
        let dx = self.size_x_m / (self.nx.max(2) - 1) as f32;
        let dz = self.size_z_m / (self.nz.max(2) - 1) as f32;
        let angle = self.fold.clamp(0.0, 1.0) * std::f32::consts::PI;
        let (sin_a, cos_a) = angle.sin_cos();
        let (sin_r, cos_r) = self.rotation_y_rad.sin_cos();
        let axis_y = self.height_m + 0.5 * self.gap_m;
        let offset = Vec3A::from_array(self.offset_m);
        for row in 0..self.nz {
            for col in 0..self.nx {
                let mut x = -0.5 * self.size_x_m + col as f32 * dx;
                let z = -0.5 * self.size_z_m + row as f32 * dz;
                let mut y = self.height_m
                    + self.crumple_m * (x * 31.0).sin() * (z * 23.0).cos() * (x * z * 40.0).cos();
                if col < self.nx / 2 {
                    // Rotate (x, y − axis) about the fold line by −angle: the left half rises.
                    let ry = y - axis_y;
                    let (nx_, ny_) = (x * cos_a + ry * sin_a, -x * sin_a + ry * cos_a);
                    x = nx_;
                    y = ny_ + axis_y;
                }
                let p = Vec3A::new(x * cos_r + z * sin_r, y, -x * sin_r + z * cos_r);
                out.push(p + offset);
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn flat_sheet_has_size_and_centre() {
        let c = SyntheticCloth::flat(10, 6);
        let p = c.positions();
        assert_eq!(p.len(), 60);
        assert!((p[0] - Vec3A::new(-0.3, 0.005, -0.184)).length() < 1e-6);
        assert!((p[59] - Vec3A::new(0.3, 0.005, 0.184)).length() < 1e-6);
        assert!((p[1].x - p[0].x - 0.6 / 9.0).abs() < 1e-6, "col along +x");
        assert!(
            (p[10].z - p[0].z - 0.368 / 5.0).abs() < 1e-6,
            "row along +z"
        );
    }

    #[test]
    fn full_fold_mirrors_left_half_on_top() {
        let c = SyntheticCloth {
            nx: 10,
            nz: 4,
            fold: 1.0,
            ..SyntheticCloth::default()
        };
        let p = c.positions();
        for row in 0..4 {
            for col in 0..5 {
                let a = p[row * 10 + col];
                let b = p[row * 10 + 9 - col];
                assert!((a.x - b.x).abs() < 1e-5, "x mirrored: {a:?} {b:?}");
                assert!((a.y - b.y - 0.01).abs() < 1e-5, "gap above: {a:?} {b:?}");
            }
        }
        let half = SyntheticCloth { fold: 0.5, ..c }.positions();
        assert!(
            (half[0].y - (0.3 + 0.01)).abs() < 1e-5,
            "corner stands up: {:?}",
            half[0]
        );
    }
}
