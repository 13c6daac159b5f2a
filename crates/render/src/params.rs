//! Render configuration: image size, anti-aliasing, camera, light and colours.

use serde::{Deserialize, Serialize};

/// Everything that decides how a scene looks. Defaults reproduce SoftGym's ClothFold camera and
/// colours at the study's 64 × 64 observation size.
///
/// Colours are display (sRGB-like, gamma-encoded) values in `[0, 1]`: a surface lit head-on at
/// full strength shows exactly this colour. Shading happens in linear light (colour^`gamma`) and
/// the result is encoded back with 1/`gamma`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RenderParams {
    /// Output image width in pixels. Default 64 (the study's observation).
    pub width: usize,
    /// Output image height in pixels. Default 64.
    pub height: usize,
    /// Anti-aliasing: each output pixel is the box-filtered mean of `supersample` ×
    /// `supersample` samples (in linear light). Default 4: an edge that moves by a fraction of a
    /// pixel changes a pixel by at most 1/4 of the edge contrast, so small cloth motions do not
    /// flicker at 64 × 64.
    pub supersample: usize,
    /// Largest supersampled image side in samples. Large frames (videos at 720 px) lower the
    /// effective supersample factor to stay within it (never below 1). Default 2048.
    pub max_supersampled_px: usize,
    /// The perspective camera.
    pub camera: CameraParams,
    /// Direction towards the light (need not be normalised). Default (5, 15, 7.5), SoftGym's.
    pub light_dir: [f32; 3],
    /// Ambient share of the lighting: intensity = ambient + (1 − ambient) · max(0, n·l).
    /// Default 0.35.
    pub ambient: f32,
    /// Display gamma used to linearise the colours and encode the image. Default 2.2.
    pub gamma: f32,
    /// Colour of the cloth's front side (see [`crate::Scene`] for which side is the front).
    /// Default orange (1.0, 0.17, 0.0).
    pub cloth_front_rgb: [f32; 3],
    /// Colour of the cloth's back side. Default pink (0.92, 0.29, 0.59).
    pub cloth_back_rgb: [f32; 3],
    /// Width of the orientation band, in grid cells, drawn with the other side's colour.
    /// Default 5.
    pub band_width_cells: usize,
    /// The band starts at column floor((nx − 1) · `band_start_fraction`). Default 1/8.
    pub band_start_fraction: f32,
    /// Floor colour (the plane y = 0). Default light grey (0.8, 0.8, 0.8).
    pub floor_rgb: [f32; 3],
    /// Colour of the floor checker's alternate squares. Default (0.76, 0.76, 0.76): faint.
    pub floor_checker_rgb: [f32; 3],
    /// Side of one checker square in metres. Default 0.1 m.
    pub floor_checker_size_m: f32,
    /// Colour beyond the horizon. Default black.
    pub sky_rgb: [f32; 3],
    /// Colour of the picker spheres. Default light grey (0.88, 0.88, 0.88).
    pub picker_rgb: [f32; 3],
}

impl Default for RenderParams {
    fn default() -> Self {
        Self {
            width: 64,
            height: 64,
            supersample: 4,
            max_supersampled_px: 2048,
            camera: CameraParams::default(),
            light_dir: [5.0, 15.0, 7.5],
            ambient: 0.35,
            gamma: 2.2,
            cloth_front_rgb: [1.0, 0.17, 0.0],
            cloth_back_rgb: [0.92, 0.29, 0.59],
            band_width_cells: 5,
            band_start_fraction: 0.125,
            floor_rgb: [0.8, 0.8, 0.8],
            floor_checker_rgb: [0.76, 0.76, 0.76],
            floor_checker_size_m: 0.1,
            sky_rgb: [0.0, 0.0, 0.0],
            picker_rgb: [0.88, 0.88, 0.88],
        }
    }
}

/// A pinhole camera given by its position and viewing angles. Yaw 0 looks along −z; pitch turns
/// the view down. The image's x axis is the camera's right, its y axis points down.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CameraParams {
    /// Camera position in metres. Default (0, 0.82, 0.82), SoftGym's ClothFold camera.
    pub position_m: [f32; 3],
    /// Rotation about +y in degrees (positive turns the view from −z towards −x). Default 0.
    pub yaw_deg: f32,
    /// Downward tilt in degrees. Default 45, so the view axis passes through the origin.
    pub pitch_down_deg: f32,
    /// Vertical field of view in degrees. Default 45 (SoftGym).
    pub fov_y_deg: f32,
    /// Nearest visible depth along the view axis in metres. Default 0.01 m.
    pub near_m: f32,
}

impl Default for CameraParams {
    fn default() -> Self {
        Self {
            position_m: [0.0, 0.82, 0.82],
            yaw_deg: 0.0,
            pitch_down_deg: 45.0,
            fov_y_deg: 45.0,
            near_m: 0.01,
        }
    }
}
