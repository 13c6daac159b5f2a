//! The perspective camera: world points to pixel coordinates and pixel rays back into the world.

use glam::Vec3A;

use crate::RenderError;
use crate::params::CameraParams;

/// A pinhole camera with an orthonormal basis. Pixel coordinates have their origin at the
/// top-left corner of the image, x to the right and y down; pixel (i, j) covers
/// [i, i+1) × [j, j+1), so its centre is (i + 0.5, j + 0.5).
#[derive(Debug, Clone, PartialEq)]
pub struct Camera {
    /// Camera centre in metres.
    pub position: Vec3A,
    /// Unit view direction.
    pub forward: Vec3A,
    /// Unit vector along the image's +x.
    pub right: Vec3A,
    /// Unit vector along the image's −y (up on screen).
    pub up: Vec3A,
    /// tan(vertical fov / 2).
    pub tan_half_fov_y: f32,
    /// Nearest visible depth along `forward` in metres.
    pub near_m: f32,
}

impl Camera {
    /// Builds the camera, rejecting non-finite values, fov outside (0°, 180°) and near ≤ 0.
    pub fn new(params: &CameraParams) -> Result<Self, RenderError> {
        let finite = params.position_m.iter().all(|v| v.is_finite())
            && params.yaw_deg.is_finite()
            && params.pitch_down_deg.is_finite();
        if !finite {
            return Err(RenderError::InvalidParams(format!(
                "camera position and angles must be finite, got {params:?}"
            )));
        }
        if !(params.fov_y_deg > 0.0 && params.fov_y_deg < 180.0) {
            return Err(RenderError::InvalidParams(format!(
                "camera fov_y_deg must be in (0, 180), got {}",
                params.fov_y_deg
            )));
        }
        if !(params.near_m > 0.0 && params.near_m.is_finite()) {
            return Err(RenderError::InvalidParams(format!(
                "camera near_m must be positive, got {}",
                params.near_m
            )));
        }
        let (sy, cy) = params.yaw_deg.to_radians().sin_cos();
        let (sp, cp) = params.pitch_down_deg.to_radians().sin_cos();
        let forward = Vec3A::new(-sy * cp, -sp, -cy * cp);
        let right = Vec3A::new(cy, 0.0, -sy);
        let up = right.cross(forward);
        Ok(Self {
            position: Vec3A::from_array(params.position_m),
            forward,
            right,
            up,
            tan_half_fov_y: (params.fov_y_deg.to_radians() * 0.5).tan(),
            near_m: params.near_m,
        })
    }

    /// Focal length in pixels for an image `height_px` tall (square pixels).
    pub fn focal_px(&self, height_px: usize) -> f32 {
        height_px as f32 * 0.5 / self.tan_half_fov_y
    }

    /// Projects a world point into a `width` × `height` image: (x px, y px, depth m), depth
    /// measured along the view axis. `None` for points nearer than `near_m` (or behind the
    /// camera) and for non-finite input. Points outside the image are returned as they are.
    pub fn project(&self, world: Vec3A, width: usize, height: usize) -> Option<(f32, f32, f32)> {
        let d = world - self.position;
        let depth = d.dot(self.forward);
        if !(depth.is_finite() && depth >= self.near_m) {
            return None;
        }
        let f = self.focal_px(height) / depth;
        let x = width as f32 * 0.5 + f * d.dot(self.right);
        let y = height as f32 * 0.5 - f * d.dot(self.up);
        (x.is_finite() && y.is_finite()).then_some((x, y, depth))
    }

    /// The (unnormalised) ray direction through pixel position (x, y) of a `width` × `height`
    /// image. Its component along `forward` is 1, so the ray parameter of a hit is its depth.
    pub fn ray_dir(&self, x: f32, y: f32, width: usize, height: usize) -> Vec3A {
        let inv_f = 1.0 / self.focal_px(height);
        let u = (x - width as f32 * 0.5) * inv_f;
        let v = (height as f32 * 0.5 - y) * inv_f;
        self.forward + self.right * u + self.up * v
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn camera() -> Camera {
        Camera::new(&CameraParams::default()).expect("default camera is valid")
    }

    #[test]
    fn origin_projects_to_centre() {
        let (x, y, depth) = camera()
            .project(Vec3A::ZERO, 64, 64)
            .expect("origin visible");
        assert!((x - 32.0).abs() < 1e-4, "x = {x}");
        assert!(
            (y - 32.0).abs() < 1e-4,
            "y = {y}: the view axis passes through the origin"
        );
        let expected = (0.82f32 * 0.82 * 2.0).sqrt();
        assert!((depth - expected).abs() < 1e-5, "depth = {depth}");
    }

    #[test]
    fn directions_map_to_image_axes() {
        let cam = camera();
        let (cx, cy, _) = cam.project(Vec3A::ZERO, 100, 80).unwrap();
        assert!((cx - 50.0).abs() < 1e-4 && (cy - 40.0).abs() < 1e-4);
        let (ux, uy, _) = cam.project(Vec3A::new(0.0, 0.1, 0.0), 100, 80).unwrap();
        assert!(
            uy < cy - 1.0,
            "a point above the floor projects higher: {uy} vs {cy}"
        );
        assert!((ux - cx).abs() < 1e-4, "and stays on the centre column");
        let (rx, _, _) = cam.project(Vec3A::new(0.1, 0.0, 0.0), 100, 80).unwrap();
        assert!(rx > cx + 1.0, "+x is to the right: {rx} vs {cx}");
        let (_, fy, _) = cam.project(Vec3A::new(0.0, 0.0, -0.1), 100, 80).unwrap();
        assert!(fy < cy - 1.0, "farther along −z is higher on screen: {fy}");
        let (lx, _, _) = cam.project(Vec3A::new(-0.1, 0.0, 0.0), 100, 80).unwrap();
        assert!((lx - cx + (rx - cx)).abs() < 1e-3, "symmetric about x = 0");
    }

    #[test]
    fn behind_and_invalid_points_are_rejected() {
        let cam = camera();
        assert!(cam.project(Vec3A::new(0.0, 1.0, 1.0), 64, 64).is_none());
        assert!(
            cam.project(Vec3A::new(f32::NAN, 0.0, 0.0), 64, 64)
                .is_none()
        );
        assert!(
            Camera::new(&CameraParams {
                fov_y_deg: 0.0,
                ..Default::default()
            })
            .is_err()
        );
        assert!(
            Camera::new(&CameraParams {
                near_m: f32::NAN,
                ..Default::default()
            })
            .is_err()
        );
    }

    #[test]
    fn fov_edge_lands_on_image_border() {
        // A point at the top of the field of view projects to y = 0.
        let cam = camera();
        let half = (45.0f32 * 0.5).to_radians();
        let dir = cam.forward * half.cos() + cam.up * half.sin();
        let (_, y, _) = cam.project(cam.position + dir, 64, 64).unwrap();
        assert!(y.abs() < 1e-3, "y = {y}");
    }

    #[test]
    fn ray_dir_inverts_project() {
        let cam = camera();
        let p = Vec3A::new(0.13, 0.02, -0.07);
        let (x, y, depth) = cam.project(p, 64, 48).unwrap();
        let back = cam.position + cam.ray_dir(x, y, 64, 48) * depth;
        assert!((back - p).length() < 1e-5, "{back:?} vs {p:?}");
    }
}
