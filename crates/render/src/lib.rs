//! `render`: a perspective camera and a small software rasteriser that draws the cloth
//! scene (floor, two-sided cloth, picker spheres) into RGB images, plus PNG/GIF output and
//! overlay helpers. No physics inside: it takes plain particle positions and a grid size.
//!
//! ```
//! use render::{RenderParams, Renderer, Scene, SyntheticCloth};
//! let cloth = SyntheticCloth::flat(49, 30);
//! let positions = cloth.positions();
//! let scene = Scene { positions: &positions, grid: cloth.grid(), pickers: &[], picker_radius_m: 0.05 };
//! let mut renderer = Renderer::new(&RenderParams::default()).unwrap();
//! let rgb = renderer.render(&scene);
//! assert_eq!(rgb.len(), 64 * 64 * 3);
//! ```

#![warn(missing_docs)]

mod camera;
mod error;
mod frame;
mod output;
mod params;
mod raster;
mod synthetic;

pub use camera::Camera;
pub use error::RenderError;
pub use frame::{Frame, draw_points, draw_world_points, montage};
pub use output::{GIF_QUANTISE_SPEED, GifWriter, write_png};
pub use params::{CameraParams, RenderParams};
pub use raster::{Renderer, Scene, Surface};
pub use synthetic::{PICKER_RADIUS_M, SyntheticCloth};

#[cfg(test)]
mod tests;
