//! The software rasteriser. Per frame:
//!
//! 1. copy the cached floor/sky background (ray-cast once per image size) into the sample
//!    buffers,
//! 2. project and shade the cloth vertices (two Lambert intensities per vertex, one per side),
//! 3. rasterise two triangles per grid cell with integer edge functions and a z-buffer,
//! 4. ray-cast the picker spheres inside their screen boxes,
//! 5. box-filter the supersamples in linear light and gamma-encode through a lookup table.
//!
//! The sample buffers hold a surface id and an intensity per sample (colour = albedo[id] ·
//! intensity), which keeps them small and doubles as the coverage buffer tests inspect.

use glam::Vec3A;

use crate::RenderError;
use crate::camera::Camera;
use crate::frame::Frame;
use crate::params::RenderParams;

/// Sub-pixel precision of the integer rasteriser: 8 bits (1/256 of a sample).
const SUBPIXEL_BITS: u32 = 8;
const SUBPIXEL: i64 = 1 << SUBPIXEL_BITS;
/// Vertices farther than this many samples outside the image drop their triangles (keeps
/// the fixed-point arithmetic in range; cloth triangles that far out are invisible anyway).
const GUARD_SAMPLES: f32 = 16384.0;
/// Entries of the sqrt-indexed gamma lookup table.
const LUT_SIZE: usize = 4096;
/// Largest output side accepted by [`Renderer::render_size`].
const MAX_SIDE_PX: usize = 16384;

/// What a supersample shows. The cloth ids say which geometric side faces the camera and
/// whether the sample lies in the orientation band (which swaps the colours).
#[repr(u8)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Surface {
    /// Nothing: beyond the horizon.
    Sky = 0,
    /// Floor, main checker colour.
    Floor = 1,
    /// Floor, alternate checker colour.
    FloorChecker = 2,
    /// Cloth, front side towards the camera (orange).
    ClothFront = 3,
    /// Cloth, back side towards the camera (pink).
    ClothBack = 4,
    /// Cloth band, front side towards the camera (drawn pink).
    ClothFrontBand = 5,
    /// Cloth band, back side towards the camera (drawn orange).
    ClothBackBand = 6,
    /// A picker sphere.
    Picker = 7,
}

const SURFACE_COUNT: usize = 8;

impl Surface {
    /// True for every cloth id.
    pub fn is_cloth(self) -> bool {
        matches!(
            self,
            Surface::ClothFront
                | Surface::ClothBack
                | Surface::ClothFrontBand
                | Surface::ClothBackBand
        )
    }
}

/// The plain data one frame needs: the cloth particle grid and the picker spheres.
///
/// Cloth geometry: particle index = row · nx + col with `grid = [nx, nz]`. Each cell is two
/// triangles. The **front** side is the one the normal (p[r+1, c] − p[r, c]) × (p[r, c+1] −
/// p[r, c]) points to; for a sheet laid out with columns along +x and rows along +z (the
/// simulator's layout) that is +y, so a cloth lying flat shows its front (orange) from above,
/// and a half folded over onto the other shows its back (pink).
#[derive(Debug, Clone, Copy)]
pub struct Scene<'a> {
    /// Cloth particle positions in metres, `nx * nz` of them.
    pub positions: &'a [Vec3A],
    /// `[nx, nz]`: particles per row and number of rows.
    pub grid: [usize; 2],
    /// Picker sphere centres in metres.
    pub pickers: &'a [Vec3A],
    /// Picker sphere radius in metres.
    pub picker_radius_m: f32,
}

impl Scene<'_> {
    /// Checks that the positions match the grid. [`Renderer::render`] draws no cloth for a
    /// scene that fails this (it never panics); call it where a mismatch should be an error.
    pub fn validate(&self) -> Result<(), RenderError> {
        let [nx, nz] = self.grid;
        if nx.checked_mul(nz) != Some(self.positions.len()) {
            return Err(RenderError::InvalidInput(format!(
                "scene grid {nx}×{nz} does not match {} positions",
                self.positions.len()
            )));
        }
        Ok(())
    }
}

/// Cached floor/sky samples for one supersampled size.
struct Background {
    sw: usize,
    sh: usize,
    surface: Vec<Surface>,
    intensity: Vec<f32>,
    inv_depth: Vec<f32>,
}

/// A projected, shaded cloth vertex.
#[derive(Clone, Copy, Default)]
struct ScreenVertex {
    /// Fixed-point sample coordinates.
    x: i64,
    y: i64,
    /// 1 / view depth (interpolates linearly in screen space).
    inv_z: f32,
    /// Lambert intensity of the front and the back side.
    shade: [f32; 2],
    valid: bool,
}

/// Draws [`Scene`]s into RGB images. Keeps its sample buffers, the background for each image
/// size it has drawn and the vertex buffer, so rendering allocates nothing after the first
/// frame of a size.
pub struct Renderer {
    params: RenderParams,
    camera: Camera,
    light: Vec3A,
    /// Linear albedo per [`Surface`].
    albedo: [[f32; 3]; SURFACE_COUNT],
    /// Lambert intensity of an upward-facing surface (the floor).
    floor_shade: f32,
    /// Gamma encoding indexed by sqrt(linear value).
    lut: Vec<u8>,
    backgrounds: Vec<Background>,
    /// Current output and sample sizes.
    width: usize,
    height: usize,
    ss: usize,
    surface: Vec<Surface>,
    intensity: Vec<f32>,
    inv_depth: Vec<f32>,
    verts: Vec<ScreenVertex>,
    rgb: Vec<u8>,
}

impl Renderer {
    /// Validates `params` and builds a renderer for them.
    pub fn new(params: &RenderParams) -> Result<Self, RenderError> {
        let camera = Camera::new(&params.camera)?;
        let bad = |what: String| Err(RenderError::InvalidParams(what));
        if params.width == 0 || params.height == 0 || params.width.max(params.height) > MAX_SIDE_PX
        {
            return bad(format!(
                "image size must be 1..={MAX_SIDE_PX}, got {}×{}",
                params.width, params.height
            ));
        }
        if params.supersample == 0 || params.supersample > 16 {
            return bad(format!(
                "supersample must be 1..=16, got {}",
                params.supersample
            ));
        }
        if params.max_supersampled_px == 0 {
            return bad("max_supersampled_px must be positive".into());
        }
        let light = Vec3A::from_array(params.light_dir);
        if !light.is_finite() || light.length_squared() == 0.0 {
            return bad(format!(
                "light_dir must be finite and non-zero, got {:?}",
                params.light_dir
            ));
        }
        if !(0.0..=1.0).contains(&params.ambient) {
            return bad(format!("ambient must be in [0, 1], got {}", params.ambient));
        }
        if !(params.gamma > 0.0 && params.gamma.is_finite()) {
            return bad(format!("gamma must be positive, got {}", params.gamma));
        }
        if !(params.floor_checker_size_m > 0.0 && params.floor_checker_size_m.is_finite()) {
            return bad(format!(
                "floor_checker_size_m must be positive, got {}",
                params.floor_checker_size_m
            ));
        }
        if !(params.band_start_fraction >= 0.0 && params.band_start_fraction <= 1.0) {
            return bad(format!(
                "band_start_fraction must be in [0, 1], got {}",
                params.band_start_fraction
            ));
        }
        let colours = [
            params.sky_rgb,
            params.floor_rgb,
            params.floor_checker_rgb,
            params.cloth_front_rgb,
            params.cloth_back_rgb,
            params.cloth_back_rgb,
            params.cloth_front_rgb,
            params.picker_rgb,
        ];
        let mut albedo = [[0.0; 3]; SURFACE_COUNT];
        for (dst, src) in albedo.iter_mut().zip(colours) {
            for (d, &s) in dst.iter_mut().zip(&src) {
                if !(0.0..=1.0).contains(&s) {
                    return bad(format!("colours must lie in [0, 1], got {src:?}"));
                }
                *d = s.powf(params.gamma);
            }
        }
        let light = light.normalize();
        let lut = (0..LUT_SIZE)
            .map(|i| {
                let root = i as f32 / (LUT_SIZE - 1) as f32;
                let linear = root * root;
                (linear.powf(1.0 / params.gamma) * 255.0).round() as u8
            })
            .collect();
        let mut renderer = Self {
            params: params.clone(),
            camera,
            light,
            albedo,
            floor_shade: 0.0,
            lut,
            backgrounds: Vec::new(),
            width: 0,
            height: 0,
            ss: 1,
            surface: Vec::new(),
            intensity: Vec::new(),
            inv_depth: Vec::new(),
            verts: Vec::new(),
            rgb: Vec::new(),
        };
        renderer.floor_shade = renderer.lambert(Vec3A::Y);
        Ok(renderer)
    }

    /// The parameters this renderer was built with.
    pub fn params(&self) -> &RenderParams {
        &self.params
    }

    /// The camera (for projecting keypoints into frames).
    pub fn camera(&self) -> &Camera {
        &self.camera
    }

    fn lambert(&self, normal: Vec3A) -> f32 {
        let a = self.params.ambient;
        a + (1.0 - a) * normal.dot(self.light).max(0.0)
    }

    /// Renders at the configured size: RGB bytes, row-major, top row first.
    pub fn render(&mut self, scene: &Scene) -> &[u8] {
        let (w, h) = (self.params.width, self.params.height);
        self.draw(scene, w, h);
        &self.rgb
    }

    /// Renders at any size (videos at 256 or 720 px). The supersample factor is lowered so the
    /// supersampled image stays within `max_supersampled_px`.
    pub fn render_size(
        &mut self,
        scene: &Scene,
        width: usize,
        height: usize,
    ) -> Result<&[u8], RenderError> {
        if width == 0 || height == 0 || width.max(height) > MAX_SIDE_PX {
            return Err(RenderError::InvalidInput(format!(
                "image size must be 1..={MAX_SIDE_PX}, got {width}×{height}"
            )));
        }
        self.draw(scene, width, height);
        Ok(&self.rgb)
    }

    /// [`render`](Self::render) into an owned [`Frame`].
    pub fn render_frame(&mut self, scene: &Scene) -> Frame {
        self.render(scene);
        self.last_frame()
    }

    /// [`render_size`](Self::render_size) into an owned [`Frame`].
    pub fn render_frame_size(
        &mut self,
        scene: &Scene,
        width: usize,
        height: usize,
    ) -> Result<Frame, RenderError> {
        self.render_size(scene, width, height)?;
        Ok(self.last_frame())
    }

    fn last_frame(&self) -> Frame {
        Frame {
            width: self.width,
            height: self.height,
            rgb: self.rgb.clone(),
        }
    }

    /// The supersample factor of the last frame (samples per pixel side).
    pub fn last_supersample(&self) -> usize {
        self.ss
    }

    /// Surface id of every supersample of the last frame, row-major,
    /// `(width · s) × (height · s)` with s = [`last_supersample`](Self::last_supersample).
    pub fn surfaces(&self) -> &[Surface] {
        &self.surface
    }

    /// Fraction of each output pixel's samples in the last frame that show a surface for
    /// which `pred` holds (e.g. [`Surface::is_cloth`]), row-major. Allocates: for tests and
    /// analysis, not the hot loop.
    pub fn coverage(&self, pred: impl Fn(Surface) -> bool) -> Vec<f32> {
        let (s, sw) = (self.ss, self.width * self.ss);
        let mut out = vec![0.0; self.width * self.height];
        for (k, c) in out.iter_mut().enumerate() {
            let (x, y) = (k % self.width, k / self.width);
            let mut n = 0;
            for sy in 0..s {
                let row = (y * s + sy) * sw + x * s;
                n += self.surface[row..row + s]
                    .iter()
                    .filter(|&&id| pred(id))
                    .count();
            }
            *c = n as f32 / (s * s) as f32;
        }
        out
    }

    fn draw(&mut self, scene: &Scene, width: usize, height: usize) {
        let ss = self
            .params
            .supersample
            .min(self.params.max_supersampled_px / width.max(height))
            .max(1);
        self.width = width;
        self.height = height;
        self.ss = ss;
        let (sw, sh) = (width * ss, height * ss);
        self.load_background(sw, sh);
        if scene.validate().is_ok() {
            self.draw_cloth(scene, sw, sh);
        }
        self.draw_pickers(scene, sw, sh);
        self.resolve();
    }

    fn load_background(&mut self, sw: usize, sh: usize) {
        let k = match self
            .backgrounds
            .iter()
            .position(|b| b.sw == sw && b.sh == sh)
        {
            Some(k) => k,
            None => {
                let bg = self.make_background(sw, sh);
                self.backgrounds.push(bg);
                self.backgrounds.len() - 1
            }
        };
        let bg = &self.backgrounds[k];
        self.surface.clear();
        self.surface.extend_from_slice(&bg.surface);
        self.intensity.clear();
        self.intensity.extend_from_slice(&bg.intensity);
        self.inv_depth.clear();
        self.inv_depth.extend_from_slice(&bg.inv_depth);
    }

    /// Ray-casts the floor plane y = 0 through every sample centre.
    fn make_background(&self, sw: usize, sh: usize) -> Background {
        let n = sw * sh;
        let mut bg = Background {
            sw,
            sh,
            surface: Vec::with_capacity(n),
            intensity: Vec::with_capacity(n),
            inv_depth: Vec::with_capacity(n),
        };
        let cam = &self.camera;
        let inv_size = 1.0 / self.params.floor_checker_size_m;
        for y in 0..sh {
            for x in 0..sw {
                let dir = cam.ray_dir(x as f32 + 0.5, y as f32 + 0.5, sw, sh);
                // The ray parameter is the view depth (dir · forward = 1).
                let t = -cam.position.y / dir.y;
                if dir.y < 0.0 && t > cam.near_m && t.is_finite() {
                    let hit = cam.position + dir * t;
                    let cell =
                        (hit.x * inv_size).floor() as i64 + (hit.z * inv_size).floor() as i64;
                    let id = if cell.rem_euclid(2) == 0 {
                        Surface::Floor
                    } else {
                        Surface::FloorChecker
                    };
                    bg.surface.push(id);
                    bg.intensity.push(self.floor_shade);
                    bg.inv_depth.push(1.0 / t);
                } else {
                    bg.surface.push(Surface::Sky);
                    bg.intensity.push(1.0);
                    bg.inv_depth.push(0.0);
                }
            }
        }
        bg
    }

    fn draw_cloth(&mut self, scene: &Scene, sw: usize, sh: usize) {
        let [nx, nz] = scene.grid;
        if nx < 2 || nz < 2 {
            return;
        }
        self.project_vertices(scene, sw, sh);
        let band_start = ((nx - 1) as f32 * self.params.band_start_fraction) as usize;
        let band_end = band_start + self.params.band_width_cells;
        for row in 0..nz - 1 {
            for col in 0..nx - 1 {
                let i00 = row * nx + col;
                let (i01, i10, i11) = (i00 + 1, i00 + nx, i00 + nx + 1);
                let band = col >= band_start && col < band_end;
                // Both triangles have front normal (b − a) × (c − a) along the grid's front.
                self.triangle(i00, i10, i01, band, sw, sh);
                self.triangle(i01, i10, i11, band, sw, sh);
            }
        }
    }

    /// Projects every particle into fixed-point sample coordinates and computes the Lambert
    /// intensity of both sides from a smooth (central-difference) normal.
    fn project_vertices(&mut self, scene: &Scene, sw: usize, sh: usize) {
        let [nx, nz] = scene.grid;
        let p = scene.positions;
        let cam = &self.camera;
        let focal = cam.focal_px(sh);
        let (cx, cy) = (sw as f32 * 0.5, sh as f32 * 0.5);
        let guard = GUARD_SAMPLES + sw.max(sh) as f32;
        let ambient = self.params.ambient;
        let diffuse = 1.0 - ambient;
        self.verts.resize(nx * nz, ScreenVertex::default());
        for row in 0..nz {
            let (r0, r1) = (row.saturating_sub(1), (row + 1).min(nz - 1));
            for col in 0..nx {
                let i = row * nx + col;
                let (c0, c1) = (col.saturating_sub(1), (col + 1).min(nx - 1));
                let along_row = p[r1 * nx + col] - p[r0 * nx + col];
                let along_col = p[row * nx + c1] - p[row * nx + c0];
                let n = along_row.cross(along_col).normalize_or_zero();
                let ndl = n.dot(self.light);
                let d = p[i] - cam.position;
                let depth = d.dot(cam.forward);
                let inv_z = 1.0 / depth;
                let sx = cx + focal * inv_z * d.dot(cam.right);
                let sy = cy - focal * inv_z * d.dot(cam.up);
                let valid = depth.is_finite()
                    && depth >= cam.near_m
                    && sx.abs() < guard
                    && sy.abs() < guard
                    && ndl.is_finite();
                // Snapping truncates towards zero: any fixed rule works, as long as a shared
                // vertex snaps once for all its triangles (that is what keeps the mesh
                // watertight), and `as` avoids a libm call per vertex.
                self.verts[i] = if valid {
                    ScreenVertex {
                        x: (sx * SUBPIXEL as f32) as i64,
                        y: (sy * SUBPIXEL as f32) as i64,
                        inv_z,
                        shade: [
                            ambient + diffuse * ndl.max(0.0),
                            ambient + diffuse * (-ndl).max(0.0),
                        ],
                        valid,
                    }
                } else {
                    ScreenVertex::default()
                };
            }
        }
    }

    /// Rasterises one cloth triangle (vertex indices a, b, c with front normal
    /// (b − a) × (c − a)) into the sample buffers with a z-test.
    #[inline]
    fn triangle(&mut self, a: usize, b: usize, c: usize, band: bool, sw: usize, sh: usize) {
        let (va, mut vb, mut vc) = (self.verts[a], self.verts[b], self.verts[c]);
        if !(va.valid && vb.valid && vc.valid) {
            return;
        }
        // Sample (i, j) has its centre at (i + 1/2, j + 1/2); most cloth triangles are about
        // one sample large, so reject those that contain no sample centre first.
        let half = SUBPIXEL / 2;
        let min_x = va.x.min(vb.x).min(vc.x);
        let max_x = va.x.max(vb.x).max(vc.x);
        let min_y = va.y.min(vb.y).min(vc.y);
        let max_y = va.y.max(vb.y).max(vc.y);
        let i0 = ((min_x - half + SUBPIXEL - 1) >> SUBPIXEL_BITS).max(0);
        let i1 = ((max_x - half) >> SUBPIXEL_BITS).min(sw as i64 - 1);
        let j0 = ((min_y - half + SUBPIXEL - 1) >> SUBPIXEL_BITS).max(0);
        let j1 = ((max_y - half) >> SUBPIXEL_BITS).min(sh as i64 - 1);
        if i0 > i1 || j0 > j1 {
            return;
        }

        // Signed area in screen space (y down): negative when the front faces the camera.
        let area = (vb.x - va.x) * (vc.y - va.y) - (vb.y - va.y) * (vc.x - va.x);
        if area == 0 {
            return;
        }
        let front = area < 0;
        if front {
            std::mem::swap(&mut vb, &mut vc);
        }
        let area = area.abs();
        let side = usize::from(!front);
        let id = match (front, band) {
            (true, false) => Surface::ClothFront,
            (false, false) => Surface::ClothBack,
            (true, true) => Surface::ClothFrontBand,
            (false, true) => Surface::ClothBackBand,
        };

        // Edge functions E(p) = (q.x − o.x)(p.y − o.y) − (q.y − o.y)(p.x − o.x) for the edge
        // o → q, positive inside. A sample exactly on an edge belongs to the triangle that owns
        // the edge (dy < 0, or dy = 0 and dx > 0), so shared edges are drawn exactly once.
        let edge = |o: &ScreenVertex, q: &ScreenVertex, px: i64, py: i64| -> (i64, i64, i64) {
            let (dx, dy) = (q.x - o.x, q.y - o.y);
            let owned = dy < 0 || (dy == 0 && dx > 0);
            let value = dx * (py - o.y) - dy * (px - o.x) - i64::from(!owned);
            (value, -dy * SUBPIXEL, dx * SUBPIXEL)
        };
        let (px0, py0) = (i0 * SUBPIXEL + half, j0 * SUBPIXEL + half);
        let (mut w0_row, w0_dx, w0_dy) = edge(&vb, &vc, px0, py0);
        let (mut w1_row, w1_dx, w1_dy) = edge(&vc, &va, px0, py0);
        let (mut w2_row, w2_dx, w2_dy) = edge(&va, &vb, px0, py0);

        let inv_area = 1.0 / area as f32;
        let (z0, z1, z2) = (va.inv_z, vb.inv_z, vc.inv_z);
        let (s0, s1, s2) = (va.shade[side], vb.shade[side], vc.shade[side]);
        let (dz1, dz2) = ((z1 - z0) * inv_area, (z2 - z0) * inv_area);
        let (ds1, ds2) = ((s1 - s0) * inv_area, (s2 - s0) * inv_area);

        for j in j0..=j1 {
            let base = j as usize * sw;
            let (mut w0, mut w1, mut w2) = (w0_row, w1_row, w2_row);
            for i in i0..=i1 {
                if (w0 | w1 | w2) >= 0 {
                    let (l1, l2) = (w1 as f32, w2 as f32);
                    let inv_z = z0 + l1 * dz1 + l2 * dz2;
                    let k = base + i as usize;
                    if inv_z > self.inv_depth[k] {
                        self.inv_depth[k] = inv_z;
                        self.intensity[k] = s0 + l1 * ds1 + l2 * ds2;
                        self.surface[k] = id;
                    }
                }
                w0 += w0_dx;
                w1 += w1_dx;
                w2 += w2_dx;
            }
            w0_row += w0_dy;
            w1_row += w1_dy;
            w2_row += w2_dy;
        }
    }

    /// Ray-casts each picker sphere over its screen bounding box, z-tested against the cloth.
    fn draw_pickers(&mut self, scene: &Scene, sw: usize, sh: usize) {
        let r = scene.picker_radius_m;
        if !(r > 0.0 && r.is_finite()) {
            return;
        }
        let cam = self.camera.clone();
        for &centre in scene.pickers {
            let Some((x0, y0, x1, y1)) = sphere_bbox(&cam, centre, r, sw, sh) else {
                continue;
            };
            let oc = cam.position - centre;
            let c_term = oc.length_squared() - r * r;
            for y in y0..y1 {
                for x in x0..x1 {
                    let dir = cam.ray_dir(x as f32 + 0.5, y as f32 + 0.5, sw, sh);
                    let a = dir.length_squared();
                    let b = oc.dot(dir);
                    let disc = b * b - a * c_term;
                    if disc < 0.0 {
                        continue;
                    }
                    let t = (-b - disc.sqrt()) / a;
                    let k = y * sw + x;
                    if t > cam.near_m && 1.0 / t > self.inv_depth[k] {
                        let normal = (oc + dir * t) / r;
                        self.inv_depth[k] = 1.0 / t;
                        self.intensity[k] = self.lambert(normal);
                        self.surface[k] = Surface::Picker;
                    }
                }
            }
        }
    }

    /// Box-filters the samples in linear light and gamma-encodes them into `rgb`.
    fn resolve(&mut self) {
        let (w, h, s) = (self.width, self.height, self.ss);
        let sw = w * s;
        let norm = 1.0 / (s * s) as f32;
        let lut_max = (LUT_SIZE - 1) as f32;
        self.rgb.clear();
        self.rgb.resize(w * h * 3, 0);
        let albedo = self.albedo.map(Vec3A::from_array);
        for y in 0..h {
            for x in 0..w {
                let mut acc = Vec3A::ZERO;
                for sy in 0..s {
                    let row = (y * s + sy) * sw + x * s;
                    let ids = &self.surface[row..row + s];
                    let shades = &self.intensity[row..row + s];
                    for (&id, &shade) in ids.iter().zip(shades) {
                        acc += albedo[id as usize] * shade;
                    }
                }
                let o = (y * w + x) * 3;
                let v = (acc * norm).clamp(Vec3A::ZERO, Vec3A::ONE).to_array();
                for (dst, v) in self.rgb[o..o + 3].iter_mut().zip(v) {
                    *dst = self.lut[(v.sqrt() * lut_max + 0.5) as usize];
                }
            }
        }
    }
}

/// Sample-index box `[x0, x1) × [y0, y1)` that contains the sphere's image: the box around the
/// projections of its bounding cube's corners (the projection of a convex set lies in the
/// convex hull of the projected corners). The whole image when a corner is behind the near
/// plane; `None` when the box misses the image or the input is not finite.
fn sphere_bbox(
    cam: &Camera,
    centre: Vec3A,
    r: f32,
    sw: usize,
    sh: usize,
) -> Option<(usize, usize, usize, usize)> {
    if !centre.is_finite() {
        return None;
    }
    let (mut lo_x, mut lo_y, mut hi_x, mut hi_y) = (f32::MAX, f32::MAX, f32::MIN, f32::MIN);
    for k in 0..8 {
        let corner = centre
            + Vec3A::new(
                if k & 1 == 0 { -r } else { r },
                if k & 2 == 0 { -r } else { r },
                if k & 4 == 0 { -r } else { r },
            );
        let Some((x, y, _)) = cam.project(corner, sw, sh) else {
            return Some((0, 0, sw, sh));
        };
        (lo_x, lo_y, hi_x, hi_y) = (lo_x.min(x), lo_y.min(y), hi_x.max(x), hi_y.max(y));
    }
    let x0 = lo_x.floor().clamp(0.0, sw as f32) as usize;
    let y0 = lo_y.floor().clamp(0.0, sh as f32) as usize;
    let x1 = (hi_x.ceil() + 1.0).clamp(0.0, sw as f32) as usize;
    let y1 = (hi_y.ceil() + 1.0).clamp(0.0, sh as f32) as usize;
    (x0 < x1 && y0 < y1).then_some((x0, y0, x1, y1))
}
