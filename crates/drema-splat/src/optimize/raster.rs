//! The differentiable CPU rasteriser: [`forward`] renders [`Params`] from one pinhole camera
//! (colour, alpha, expected depth) and records a [`Tape`]; [`backward`] takes the loss's
//! gradients with respect to those three images and returns its gradients with respect to
//! every parameter, analytically (the 3DGS derivation, and the ray–plane one for 2DGS).
//!
//! The rules are the reference renderer's ([`crate::render`]), in f64 and scalar: splats are
//! projected (3DGS: EWA with the 0.3 px² dilation and the Jacobian clamped at 1.3× the field of
//! view; 2DGS: the camera-frame surfel, bounded by its 3σ disc), culled as there, sorted front
//! to back (ties in cloud order) and binned into 16 × 16 tiles; each pixel composites its
//! tile's list front to back, skipping alpha < 1/255, capping alpha at 0.99 and stopping before
//! a contribution that would take transmittance below 10⁻⁴. Pixel (u, v) samples the image
//! point (u, v). Depth is z in the camera frame (the ray–surfel intersection's for 2DGS), and
//! the expected depth is the weights' mean (0 where alpha is 0).
//!
//! Parallel without atomics: tiles are composited in parallel, and the backward pass gives
//! each worker its own gradient buffer over the view's splats (a worker owns a fixed set of
//! tiles), summed at the end; the projection's backward pass then runs per Gaussian.

// Index loops over small fixed-size arrays read as the formulas they implement.
#![allow(clippy::needless_range_loop)]

use drema_core::camera::{CameraFrame, Distortion};
use nalgebra::{Matrix2, Matrix2x3, Matrix3, Quaternion, UnitQuaternion, Vector3};
use rayon::prelude::*;

use super::Params;
use crate::SplatError;
use crate::cloud::SplatKind;
use crate::sh;

/// Screen tile side, pixels (the reference renderer's).
const TILE: usize = 16;
/// Contributions below this alpha are skipped.
const MIN_ALPHA: f64 = 1.0 / 255.0;
/// Alpha cap.
const MAX_ALPHA: f64 = 0.99;
/// Compositing stops before transmittance would fall below this.
const MIN_TRANSMITTANCE: f64 = 1e-4;
/// Screen-space dilation of every 2D covariance, px².
const DILATION: f64 = 0.3;

/// Rendering settings of the differentiable rasteriser.
#[derive(Debug, Clone, PartialEq)]
pub struct RasterOptions {
    /// Near plane, metres along the optical axis.
    pub near: f64,
    /// Far plane, metres.
    pub far: f64,
    /// Colour behind everything, RGB 0–1.
    pub background: [f64; 3],
    /// SH degree evaluated (≤ the parameters' degree; the rest of the coefficients get zero
    /// gradient): the progressive growth of 3DGS.
    pub sh_degree: usize,
}

impl Default for RasterOptions {
    fn default() -> Self {
        Self {
            near: 0.01,
            far: 100.0,
            background: [0.0; 3],
            sh_degree: 3,
        }
    }
}

/// One rendered view, row-major `width × height`.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    /// Width, pixels.
    pub width: usize,
    /// Height, pixels.
    pub height: usize,
    /// Colour over the background, RGB 0–1.
    pub color: Vec<[f64; 3]>,
    /// Accumulated opacity 1 − T, 0–1.
    pub alpha: Vec<f64>,
    /// Expected z-depth (the weights' mean), metres; 0 where alpha is 0.
    pub depth: Vec<f64>,
    /// 2DGS: the surfels' unit normals (camera frame, each turned to face the camera)
    /// composited with the colours' weights, not normalised (its length is at most alpha);
    /// empty for 3DGS. 2DGS's depth–normal consistency compares it with the normals of the
    /// depth map ([`super::loss::normal_consistency`]).
    pub normal: Vec<[f64; 3]>,
}

/// The loss's gradients with respect to a [`Frame`]'s images (same shapes).
#[derive(Debug, Clone, PartialEq)]
pub struct FrameGrad {
    /// ∂L/∂colour.
    pub color: Vec<[f64; 3]>,
    /// ∂L/∂alpha.
    pub alpha: Vec<f64>,
    /// ∂L/∂depth.
    pub depth: Vec<f64>,
    /// ∂L/∂normal (2DGS); empty: zero.
    pub normal: Vec<[f64; 3]>,
}

impl FrameGrad {
    /// All zeros for a `width × height` frame.
    pub fn zeros(width: usize, height: usize) -> Self {
        let n = width * height;
        Self {
            color: vec![[0.0; 3]; n],
            alpha: vec![0.0; n],
            depth: vec![0.0; n],
            normal: Vec::new(),
        }
    }
}

/// A pinhole camera's constants.
#[derive(Debug, Clone)]
pub(super) struct Camera {
    /// World → camera rotation and translation.
    w: Matrix3<f64>,
    t: Vector3<f64>,
    /// Camera centre, world frame.
    eye: Vector3<f64>,
    pub(super) fx: f64,
    pub(super) fy: f64,
    pub(super) cx: f64,
    pub(super) cy: f64,
    pub(super) width: usize,
    pub(super) height: usize,
    /// The Jacobian's x/z and y/z clamp.
    lx: (f64, f64),
    ly: (f64, f64),
}

impl Camera {
    fn new(camera: &CameraFrame) -> Result<Self, SplatError> {
        let k = &camera.intrinsics;
        if !matches!(k.distortion, Distortion::None) {
            return Err(SplatError::Invalid {
                file: camera.name.clone(),
                problem: "the differentiable rasteriser takes pinhole cameras only \
                          (undistort the images first)"
                    .into(),
            });
        }
        let world_to_camera = camera.t_world_camera.inverse();
        let (width, height) = (camera.width as f64, camera.height as f64);
        Ok(Self {
            w: world_to_camera.rotation.to_rotation_matrix().into_inner(),
            t: world_to_camera.translation.vector,
            eye: camera.t_world_camera.translation.vector,
            fx: k.fx,
            fy: k.fy,
            cx: k.cx,
            cy: k.cy,
            width: camera.width as usize,
            height: camera.height as usize,
            lx: (
                (-k.cx - 0.3 * width) / k.fx,
                (width - k.cx + 0.3 * width) / k.fx,
            ),
            ly: (
                (-k.cy - 0.3 * height) / k.fy,
                (height - k.cy + 0.3 * height) / k.fy,
            ),
        })
    }

    /// The ray through pixel (x, y), camera frame, z = 1.
    fn ray(&self, x: f64, y: f64) -> Vector3<f64> {
        Vector3::new((x - self.cx) / self.fx, (y - self.cy) / self.fy, 1.0)
    }
}

/// One Gaussian projected into the camera.
#[derive(Debug, Clone, Copy)]
pub(super) struct Splat {
    /// The Gaussian.
    pub(super) index: usize,
    /// Image position, pixels.
    pub(super) mean: [f64; 2],
    /// Conic (a, b, c) of `a dx² + 2 b dx dy + c dy²` (3DGS).
    pub(super) conic: [f64; 3],
    /// Camera-frame z of the centre, metres.
    pub(super) depth: f64,
    pub(super) opacity: f64,
    pub(super) color: [f64; 3],
    /// Footprint box in whole pixels, inclusive: x0, y0, x1, y1 (clamped to the image).
    pub(super) bounds: [i64; 4],
    /// 2DGS: camera-frame centre, σ-scaled tangents and their cross product.
    pub(super) p: Vector3<f64>,
    pub(super) a: Vector3<f64>,
    pub(super) b: Vector3<f64>,
    pub(super) n: Vector3<f64>,
    /// 2DGS: the unit normal turned to face the camera (`±n / |n|`, camera frame).
    pub(super) normal: Vector3<f64>,
}

/// What [`backward`] needs of a [`forward`] call.
#[derive(Debug, Clone)]
pub struct Tape {
    pub(super) camera: Camera,
    pub(super) options: RasterOptions,
    pub(super) kind: SplatKind,
    /// Projected splats, front to back.
    pub(super) splats: Vec<Splat>,
    /// Tile t's splats (positions in `splats`) are `list[start[t]..start[t + 1]]`.
    pub(super) start: Vec<usize>,
    pub(super) list: Vec<u32>,
    /// Per pixel: how many of its tile's list entries were read up to its last contribution,
    /// its final transmittance and its weighted depth sum.
    pub(super) last: Vec<u32>,
    pub(super) trans: Vec<f64>,
    pub(super) depth_sum: Vec<f64>,
}

impl Tape {
    /// Splats drawn in this view (after the culls).
    pub fn splat_count(&self) -> usize {
        self.splats.len()
    }

    /// Each drawn Gaussian's index and footprint box in whole pixels (x0, y0, x1, y1,
    /// inclusive, clamped to the image): no pixel outside it is touched.
    pub fn footprints(&self) -> impl Iterator<Item = (usize, [i64; 4])> + '_ {
        self.splats.iter().map(|s| (s.index, s.bounds))
    }
}

fn sigmoid(x: f64) -> f64 {
    1.0 / (1.0 + (-x).exp())
}

/// The unit quaternion of `q` (x, y, z, w) as a rotation matrix.
fn rotation(q: &[f64; 4]) -> Matrix3<f64> {
    UnitQuaternion::new_normalize(Quaternion::new(q[3], q[0], q[1], q[2]))
        .to_rotation_matrix()
        .into_inner()
}

/// Σ-scaled axes `R diag(σ)` (columns) of Gaussian `i`; the third is zero for surfels.
fn scaled_axes(params: &Params, i: usize) -> (Matrix3<f64>, Matrix3<f64>, [f64; 3]) {
    let r = rotation(&params.rotations[i]);
    let mut s = params.log_scales[i].map(f64::exp);
    if params.kind == SplatKind::Surfel2d {
        s[2] = 0.0;
    }
    (r * Matrix3::from_diagonal(&Vector3::from(s)), r, s)
}

/// The SH colour of Gaussian `i` seen from `eye`, before the clamp at 0, and the direction.
fn raw_color(
    params: &Params,
    i: usize,
    eye: &Vector3<f64>,
    degree: usize,
) -> ([f64; 3], Vector3<f64>) {
    let v = Vector3::from(params.means[i]) - eye;
    let d = v / v.norm();
    let basis = sh::basis(degree, &d);
    let k = params.coefficients();
    let coeffs = &params.sh[i * k..(i + 1) * k];
    let mut c = [0.5; 3];
    for (b, coeff) in basis.iter().zip(coeffs) {
        for ch in 0..3 {
            c[ch] += b * coeff[ch];
        }
    }
    (c, d)
}

/// The 2D covariance J W Σ Wᵀ Jᵀ + dilation and its parts.
struct Footprint {
    /// Camera-frame centre.
    p: Vector3<f64>,
    /// J W (2 × 3).
    jw: Matrix2x3<f64>,
    /// Whether x/z, y/z were clamped, and their (clamped) values.
    clamped: [bool; 2],
    ratio: [f64; 2],
    cov2: Matrix2<f64>,
}

fn footprint(camera: &Camera, mean: &[f64; 3], cov: &Matrix3<f64>) -> Footprint {
    let p = camera.w * Vector3::from(*mean) + camera.t;
    let z = p.z;
    let (rx, ry) = (p.x / z, p.y / z);
    let cx = rx.clamp(camera.lx.0, camera.lx.1);
    let cy = ry.clamp(camera.ly.0, camera.ly.1);
    let j = Matrix2x3::new(
        camera.fx / z,
        0.0,
        -camera.fx * cx / z,
        0.0,
        camera.fy / z,
        -camera.fy * cy / z,
    );
    let jw = j * camera.w;
    let cov2 = jw * cov * jw.transpose() + Matrix2::identity() * DILATION;
    Footprint {
        p,
        jw,
        clamped: [cx != rx, cy != ry],
        ratio: [cx, cy],
        cov2,
    }
}

/// Projects Gaussian `i`, or `None` when the reference renderer would cull it.
fn project(params: &Params, i: usize, camera: &Camera, options: &RasterOptions) -> Option<Splat> {
    let (m, _, s) = scaled_axes(params, i);
    let cov = m * m.transpose();
    let f = footprint(camera, &params.means[i], &cov);
    let (p, z) = (f.p, f.p.z);
    if !(z >= options.near && z <= options.far) {
        return None;
    }
    let u = camera.fx * p.x / z + camera.cx;
    let v = camera.fy * p.y / z + camera.cy;
    let (width, height) = (camera.width as f64, camera.height as f64);
    let extent = 3.0 * s.iter().fold(0.0f64, |a, &b| a.max(b));
    let reach = camera.fx.max(camera.fy) * extent / z + 2.0;
    if u + reach < 0.0 || v + reach < 0.0 || u - reach >= width || v - reach >= height {
        return None;
    }
    let (a, b, c) = (f.cov2[(0, 0)], f.cov2[(0, 1)], f.cov2[(1, 1)]);
    let det = a * c - b * b;
    if !(det > 0.0 && det.is_finite()) {
        return None;
    }
    let conic = [c / det, -b / det, a / det];
    let opacity = sigmoid(params.opacity_logits[i]);
    let surfel = params.kind == SplatKind::Surfel2d;
    let half = if surfel {
        let mid = 0.5 * (a + c);
        let d = (mid * mid - det).max(0.1);
        let r = (3.0 * (mid + d.sqrt()).sqrt()).ceil().max(reach);
        [r, r]
    } else {
        let q = -2.0 * (MIN_ALPHA / opacity).ln();
        if q <= 0.0 {
            return None;
        }
        [(q * a).sqrt() * 1.001 + 1e-2, (q * c).sqrt() * 1.001 + 1e-2]
    };
    if u + half[0] < 0.0 || v + half[1] < 0.0 || u - half[0] >= width || v - half[1] >= height {
        return None;
    }
    let bounds = [
        ((u - half[0]).ceil() as i64).max(0),
        ((v - half[1]).ceil() as i64).max(0),
        ((u + half[0]).floor() as i64).min(camera.width as i64 - 1),
        ((v + half[1]).floor() as i64).min(camera.height as i64 - 1),
    ];
    if bounds[2] < bounds[0] || bounds[3] < bounds[1] {
        return None;
    }
    let degree = options.sh_degree.min(params.sh_degree);
    let (raw, _) = raw_color(params, i, &camera.eye, degree);
    let (ta, tb) = if surfel {
        (camera.w * m.column(0), camera.w * m.column(1))
    } else {
        (Vector3::zeros(), Vector3::zeros())
    };
    let n = ta.cross(&tb);
    Some(Splat {
        index: i,
        mean: [u, v],
        conic,
        depth: z,
        opacity,
        color: raw.map(|c| c.max(0.0)),
        bounds,
        p,
        a: ta,
        b: tb,
        n,
        normal: facing(&n, &p),
    })
}

/// `n / |n|` turned to face a camera at the origin looking at `p` (zero for a zero `n`).
fn facing(n: &Vector3<f64>, p: &Vector3<f64>) -> Vector3<f64> {
    let len = n.norm();
    if len == 0.0 {
        return Vector3::zeros();
    }
    if n.dot(p) > 0.0 { -n / len } else { n / len }
}

/// The splat's alpha and depth at pixel (x, y), or `None` outside its box or below the
/// alpha threshold. For 2DGS also whether the ray–plane value (not the low-pass) won.
fn evaluate(s: &Splat, surfel: bool, x: i64, y: i64, camera: &Camera) -> Option<Hit> {
    let [x0, y0, x1, y1] = s.bounds;
    if x < x0 || x > x1 || y < y0 || y > y1 {
        return None;
    }
    let (px, py) = (x as f64, y as f64);
    let (dx, dy) = (px - s.mean[0], py - s.mean[1]);
    let (value, depth, plane) = if surfel {
        let r = camera.ray(px, py);
        let denom = s.n.dot(&r);
        let screen = (-(dx * dx + dy * dy)).exp();
        let (g, t) = if denom.abs() > 1e-12 {
            let t = s.n.dot(&s.p) / denom;
            let d = r * t - s.p;
            let u = d.dot(&s.a) / s.a.norm_squared();
            let v = d.dot(&s.b) / s.b.norm_squared();
            ((-0.5 * (u * u + v * v)).exp(), t)
        } else {
            (0.0, s.depth)
        };
        if screen > g {
            (screen, s.depth, false)
        } else {
            (g, t, true)
        }
    } else {
        let [a, b, c] = s.conic;
        let power = -0.5 * (a * dx * dx + c * dy * dy) - b * dx * dy;
        (power.exp(), s.depth, false)
    };
    let raw = s.opacity * value;
    let alpha = raw.min(MAX_ALPHA);
    (alpha >= MIN_ALPHA).then_some(Hit {
        alpha,
        depth,
        value,
        capped: raw > MAX_ALPHA,
        plane,
    })
}

pub(super) struct Hit {
    alpha: f64,
    depth: f64,
    /// The Gaussian's value (alpha before opacity and cap).
    value: f64,
    capped: bool,
    plane: bool,
}

/// The pixels of one screen tile (clipped to the image), numbered row-major within it.
struct TileArea {
    x0: usize,
    y0: usize,
    x1: usize,
    y1: usize,
    width: usize,
}

impl TileArea {
    fn new(t: usize, tiles_x: usize, width: usize, height: usize) -> Self {
        let (tx, ty) = (t % tiles_x, t / tiles_x);
        Self {
            x0: tx * TILE,
            y0: ty * TILE,
            x1: ((tx + 1) * TILE).min(width),
            y1: ((ty + 1) * TILE).min(height),
            width,
        }
    }

    fn len(&self) -> usize {
        (self.x1 - self.x0) * (self.y1 - self.y0)
    }

    /// The image index of the tile's pixel `j`.
    fn index(&self, j: usize) -> usize {
        let tw = self.x1 - self.x0;
        (self.y0 + j / tw) * self.width + self.x0 + j % tw
    }

    /// The tile's pixels inside `bounds` (x0, y0, x1, y1 inclusive): (j, x, y).
    fn pixels_of(&self, bounds: &[i64; 4]) -> impl Iterator<Item = (usize, i64, i64)> + '_ {
        let tw = self.x1 - self.x0;
        let xa = (bounds[0].max(self.x0 as i64)) as usize;
        let ya = (bounds[1].max(self.y0 as i64)) as usize;
        let xb = (bounds[2] + 1).clamp(0, self.x1 as i64) as usize;
        let yb = (bounds[3] + 1).clamp(0, self.y1 as i64) as usize;
        (ya..yb.max(ya)).flat_map(move |y| {
            (xa..xb.max(xa)).map(move |x| ((y - self.y0) * tw + x - self.x0, x as i64, y as i64))
        })
    }
}

/// Where the per-pixel work of the rasteriser runs — compositing the binned splats front to
/// back and its backward pass, the O(pixels × depth) part — while projection, sorting and
/// binning (and their backward pass) stay on the CPU: [`CpuCompositor`] (rayon) or
/// [`super::gpu::WgpuCompositor`] (WGSL compute passes, f32). Both follow the same rules and
/// are tested against each other.
pub trait Compositor: Send + Sync {
    /// Composites `tape`'s binned splats and records each pixel's last contribution, final
    /// transmittance and weighted depth sum in it; returns the frame.
    fn composite(&self, tape: &mut Tape) -> Result<Frame, SplatError>;
    /// The gradients of the loss with respect to each drawn splat's image-space quantities
    /// (colour, opacity, depth, image position, conic; 2DGS: the camera-frame surfel), given
    /// its gradients `grad` with respect to the frame.
    fn composite_backward(&self, tape: &Tape, grad: &FrameGrad) -> Result<SplatGrads, SplatError>;
    /// The compositor in words ("CPU", "wgpu on llvmpipe (Vulkan, Cpu)").
    fn describe(&self) -> String;
}

/// Per drawn splat (in the tape's front-to-back order), the loss's gradients with respect to
/// its image-space quantities: what [`Compositor::composite_backward`] returns and
/// [`backward_with`] takes back to the parameters.
#[derive(Debug, Clone, PartialEq)]
pub struct SplatGrads(pub(super) Vec<[f64; SLOTS]>);

/// The reference compositor: tiles in parallel on rayon's threads, f64.
#[derive(Debug, Clone, Copy, Default)]
pub struct CpuCompositor;

/// One composited pixel: its index, colour, alpha, expected depth, the list entries read up
/// to its last contribution, final transmittance, weighted depth sum and normal sum.
type Composited = (usize, [f64; 3], f64, f64, u32, f64, f64, [f64; 3]);

/// Renders `params` from `camera` (`T_world_camera`, pinhole) and records what [`backward`]
/// needs, compositing on the CPU. Errors name the camera when it has lens distortion, or the
/// cloud when its arrays disagree in length.
pub fn forward(
    params: &Params,
    camera: &CameraFrame,
    options: &RasterOptions,
) -> Result<(Frame, Tape), SplatError> {
    forward_with(params, camera, options, &CpuCompositor)
}

/// [`forward`] with the compositing done by `compositor`.
pub fn forward_with(
    params: &Params,
    camera: &CameraFrame,
    options: &RasterOptions,
    compositor: &dyn Compositor,
) -> Result<(Frame, Tape), SplatError> {
    check(params)?;
    let cam = Camera::new(camera)?;
    let mut splats: Vec<Splat> = (0..params.len())
        .into_par_iter()
        .filter_map(|i| project(params, i, &cam, options))
        .collect();
    // Front to back; ties in cloud order (a stable sort of cloud-ordered splats).
    splats.sort_by(|a, b| a.depth.total_cmp(&b.depth));
    let (w, h) = (cam.width, cam.height);
    let tiles_x = w.div_ceil(TILE);
    let tiles = tiles_x * h.div_ceil(TILE);
    let tiles_of = |s: &Splat| {
        let [x0, y0, x1, y1] = s.bounds.map(|v| v as usize / TILE);
        (y0..=y1).flat_map(move |ty| (x0..=x1).map(move |tx| ty * tiles_x + tx))
    };
    let mut start = vec![0usize; tiles + 1];
    for s in &splats {
        for t in tiles_of(s) {
            start[t + 1] += 1;
        }
    }
    for t in 0..tiles {
        start[t + 1] += start[t];
    }
    let mut fill = start.clone();
    let mut list = vec![0u32; start[tiles]];
    for (k, s) in splats.iter().enumerate() {
        for t in tiles_of(s) {
            list[fill[t]] = k as u32;
            fill[t] += 1;
        }
    }
    let n = w * h;
    let mut tape = Tape {
        camera: cam,
        options: options.clone(),
        kind: params.kind,
        splats,
        start,
        list,
        last: vec![0; n],
        trans: vec![1.0; n],
        depth_sum: vec![0.0; n],
    };
    let frame = compositor.composite(&mut tape)?;
    Ok((frame, tape))
}

impl Compositor for CpuCompositor {
    fn composite(&self, tape: &mut Tape) -> Result<Frame, SplatError> {
        let cam = &tape.camera;
        let (w, h) = (cam.width, cam.height);
        let tiles_x = w.div_ceil(TILE);
        let tiles = tape.start.len() - 1;
        let surfel = tape.kind == SplatKind::Surfel2d;
        let bg = tape.options.background;
        let (splats, start, list) = (&tape.splats, &tape.start, &tape.list);
        let per_tile: Vec<Vec<Composited>> = (0..tiles)
            .into_par_iter()
            .map(|t| {
                let area = TileArea::new(t, tiles_x, w, h);
                let entries = &list[start[t]..start[t + 1]];
                // Splat by splat, front to back, over the pixels of its box in this tile (the
                // same per-pixel order as a loop over the list per pixel; a pixel that
                // saturates takes nothing more).
                let m = area.len();
                let (mut trans, mut color, mut dsum) =
                    (vec![1.0; m], vec![[0.0; 3]; m], vec![0.0; m]);
                let mut normal = vec![[0.0; 3]; m];
                let (mut last, mut done) = (vec![0u32; m], vec![false; m]);
                for (k, &e) in entries.iter().enumerate() {
                    let s = &splats[e as usize];
                    for (j, x, y) in area.pixels_of(&s.bounds) {
                        if done[j] {
                            continue;
                        }
                        let Some(hit) = evaluate(s, surfel, x, y, cam) else {
                            continue;
                        };
                        let next = trans[j] * (1.0 - hit.alpha);
                        if next < MIN_TRANSMITTANCE {
                            done[j] = true;
                            continue;
                        }
                        let weight = hit.alpha * trans[j];
                        for ch in 0..3 {
                            color[j][ch] += s.color[ch] * weight;
                        }
                        dsum[j] += hit.depth * weight;
                        if surfel {
                            for ch in 0..3 {
                                normal[j][ch] += s.normal[ch] * weight;
                            }
                        }
                        trans[j] = next;
                        last[j] = k as u32 + 1;
                    }
                }
                (0..m)
                    .map(|j| {
                        let alpha = 1.0 - trans[j];
                        let depth = if alpha > 0.0 { dsum[j] / alpha } else { 0.0 };
                        let c: [f64; 3] =
                            std::array::from_fn(|ch| color[j][ch] + trans[j] * bg[ch]);
                        let i = area.index(j);
                        (i, c, alpha, depth, last[j], trans[j], dsum[j], normal[j])
                    })
                    .collect()
            })
            .collect();
        let n = w * h;
        let mut frame = Frame {
            width: w,
            height: h,
            color: vec![[0.0; 3]; n],
            alpha: vec![0.0; n],
            depth: vec![0.0; n],
            normal: if surfel {
                vec![[0.0; 3]; n]
            } else {
                Vec::new()
            },
        };
        for (i, c, a, d, l, t, s, nn) in per_tile.into_iter().flatten() {
            frame.color[i] = c;
            frame.alpha[i] = a;
            frame.depth[i] = d;
            if surfel {
                frame.normal[i] = nn;
            }
            tape.last[i] = l;
            tape.trans[i] = t;
            tape.depth_sum[i] = s;
        }
        Ok(frame)
    }

    fn composite_backward(&self, tape: &Tape, grad: &FrameGrad) -> Result<SplatGrads, SplatError> {
        Ok(SplatGrads(composite_backward_cpu(tape, grad)))
    }

    fn describe(&self) -> String {
        "CPU".into()
    }
}

fn check(params: &Params) -> Result<(), SplatError> {
    let n = params.len();
    let ok = params.log_scales.len() == n
        && params.rotations.len() == n
        && params.opacity_logits.len() == n
        && params.sh.len() == n * params.coefficients()
        && params.sh_degree <= sh::MAX_DEGREE;
    if ok {
        Ok(())
    } else {
        Err(SplatError::Invalid {
            file: "optimised cloud".into(),
            problem: format!(
                "{n} means but {} scales, {} rotations, {} opacities and {} SH coefficients \
                 (degree {})",
                params.log_scales.len(),
                params.rotations.len(),
                params.opacity_logits.len(),
                params.sh.len(),
                params.sh_degree
            ),
        })
    }
}

/// Gradient slots per projected splat (the per-worker buffers): colour 0–2, opacity 3, the
/// centre's camera z 4, image position 5–6, conic 7–9 (3DGS); camera-frame centre 10–12,
/// σ-scaled tangents 13–15, 16–18 and the facing unit normal 19–21 (2DGS).
pub(super) const SLOTS: usize = 22;

/// Accumulates ∂L/∂(alpha, depth) of one splat at one pixel into its slots.
#[allow(clippy::too_many_arguments)]
fn pixel_backward(
    s: &Splat,
    surfel: bool,
    hit: &Hit,
    x: i64,
    y: i64,
    camera: &Camera,
    g_alpha: f64,
    g_depth: f64,
    acc: &mut [f64; SLOTS],
) {
    if !hit.capped {
        acc[3] += g_alpha * hit.value;
    }
    let g_value = if hit.capped { 0.0 } else { g_alpha * s.opacity };
    let (px, py) = (x as f64, y as f64);
    let (dx, dy) = (px - s.mean[0], py - s.mean[1]);
    if !surfel {
        // 3DGS: value = exp(−½(a dx² + c dy²) − b dx dy), depth the centre's z.
        let [a, b, c] = s.conic;
        let g_power = g_value * hit.value;
        acc[5] += (a * dx + b * dy) * g_power;
        acc[6] += (b * dx + c * dy) * g_power;
        acc[7] += -0.5 * dx * dx * g_power;
        acc[8] += -dx * dy * g_power;
        acc[9] += -0.5 * dy * dy * g_power;
        acc[4] += g_depth;
        return;
    }
    if !hit.plane {
        // The low-pass value exp(−(dx² + dy²)) won; depth is the centre's z.
        let g = g_value * hit.value;
        acc[5] += 2.0 * dx * g;
        acc[6] += 2.0 * dy * g;
        acc[4] += g_depth;
        return;
    }
    // value = exp(−½(u² + v²)) where the ray r meets the plane p + u a + v b at t r.
    let r = camera.ray(px, py);
    let (p, a, b, n) = (s.p, s.a, s.b, s.n);
    let denom = n.dot(&r);
    let t = n.dot(&p) / denom;
    let d = r * t - p;
    let (aa, bb) = (a.norm_squared(), b.norm_squared());
    let (u, v) = (d.dot(&a) / aa, d.dot(&b) / bb);
    let g_u = -u * hit.value * g_value;
    let g_v = -v * hit.value * g_value;
    let g_d = a * (g_u / aa) + b * (g_v / bb);
    let mut g_a = (d - a * (2.0 * u)) * (g_u / aa);
    let mut g_b = (d - b * (2.0 * v)) * (g_v / bb);
    let g_t = g_depth + g_d.dot(&r);
    let mut g_p = -g_d;
    let g_num = g_t / denom;
    let g_den = -g_t * t / denom;
    let g_n = p * g_num + r * g_den;
    g_p += n * g_num;
    g_a += b.cross(&g_n);
    g_b += g_n.cross(&a);
    for k in 0..3 {
        acc[10 + k] += g_p[k];
        acc[13 + k] += g_a[k];
        acc[16 + k] += g_b[k];
    }
}

/// The gradients of the loss with respect to every parameter of `params` (the cloud `tape`
/// was recorded for), given its gradients `grad` with respect to the frame's colour, alpha and
/// expected depth. Gaussians not drawn get zeros.
pub fn backward(params: &Params, tape: &Tape, grad: &FrameGrad) -> Params {
    backward_with_screen(params, tape, grad).0
}

/// [`backward`], and per drawn Gaussian (index, ‖∂L/∂centre‖ in normalised device
/// coordinates): the view-space gradient that 3DGS's densification thresholds (the image
/// position's gradient scaled by half the image size; for 2DGS that of the centre's
/// camera-frame x and y, scaled by z/f to pixels first).
pub fn backward_with_screen(
    params: &Params,
    tape: &Tape,
    grad: &FrameGrad,
) -> (Params, Vec<(usize, f64)>) {
    to_parameters(params, tape, &composite_backward_cpu(tape, grad))
}

/// [`backward_with_screen`] with the compositing's backward pass done by `compositor` (the
/// one that composited `tape`, or another: they follow the same rules).
pub fn backward_with(
    params: &Params,
    tape: &Tape,
    grad: &FrameGrad,
    compositor: &dyn Compositor,
) -> Result<(Params, Vec<(usize, f64)>), SplatError> {
    let slots = compositor.composite_backward(tape, grad)?;
    if slots.0.len() != tape.splats.len() {
        return Err(SplatError::Invalid {
            file: compositor.describe(),
            problem: format!(
                "{} splat gradients for {} drawn splats",
                slots.0.len(),
                tape.splats.len()
            ),
        });
    }
    Ok(to_parameters(params, tape, &slots.0))
}

/// Pixel `i`'s ∂L/∂(weighted depth sum) and ∂L/∂alpha in total (the expected depth is the
/// depth sum over alpha where alpha > 0).
pub(super) fn pixel_grads(tape: &Tape, grad: &FrameGrad, i: usize) -> (f64, f64) {
    let alpha = 1.0 - tape.trans[i];
    if alpha > 0.0 {
        let g = grad.depth[i];
        (
            g / alpha,
            grad.alpha[i] - g * tape.depth_sum[i] / (alpha * alpha),
        )
    } else {
        (0.0, grad.alpha[i])
    }
}

/// The compositing's backward pass on the CPU: per drawn splat, its slots.
fn composite_backward_cpu(tape: &Tape, grad: &FrameGrad) -> Vec<[f64; SLOTS]> {
    let cam = &tape.camera;
    let (w, h) = (cam.width, cam.height);
    let tiles_x = w.div_ceil(TILE);
    let tiles = tape.start.len() - 1;
    let surfel = tape.kind == SplatKind::Surfel2d;
    let bg = tape.options.background;
    let with_normal = surfel && !grad.normal.is_empty();
    let workers = rayon::current_num_threads().max(1);
    // Worker k owns tiles k, k + workers, …: its own buffer, no atomics.
    (0..workers)
        .into_par_iter()
        .map(|k| {
            let mut acc = vec![[0.0; SLOTS]; tape.splats.len()];
            for t in (k..tiles).step_by(workers) {
                let area = TileArea::new(t, tiles_x, w, h);
                let entries = &tape.list[tape.start[t]..tape.start[t + 1]];
                let m = area.len();
                // Per pixel: transmittance behind the current splat, the colour and depth
                // composited behind it, and ∂L/∂(depth sum), ∂L/∂alpha of the pixel.
                let mut trans = vec![0.0; m];
                let mut after_c = vec![[0.0; 3]; m];
                let mut after_d = vec![0.0; m];
                let mut after_n = vec![[0.0; 3]; m];
                let mut g_pixel = vec![(0.0, 0.0); m];
                let mut last = vec![0usize; m];
                for j in 0..m {
                    let i = area.index(j);
                    let t_final = tape.trans[i];
                    trans[j] = t_final;
                    after_c[j] = bg.map(|b| b * t_final);
                    last[j] = tape.last[i] as usize;
                    g_pixel[j] = pixel_grads(tape, grad, i);
                }
                let deepest = last.iter().copied().max().unwrap_or(0);
                // Splat by splat, back to front, over the pixels it contributed to.
                for kk in (0..deepest).rev() {
                    let e = entries[kk] as usize;
                    let s = &tape.splats[e];
                    let a = &mut acc[e];
                    for (j, x, y) in area.pixels_of(&s.bounds) {
                        if kk >= last[j] {
                            continue;
                        }
                        let Some(hit) = evaluate(s, surfel, x, y, cam) else {
                            continue;
                        };
                        let i = area.index(j);
                        let (g_dsum, g_alpha_total) = g_pixel[j];
                        let t_final = tape.trans[i];
                        let gc = grad.color[i];
                        let one_minus = 1.0 - hit.alpha;
                        let before = trans[j] / one_minus;
                        let weight = hit.alpha * before;
                        let mut g_a = g_alpha_total * t_final / one_minus;
                        for ch in 0..3 {
                            a[ch] += gc[ch] * weight;
                            g_a += gc[ch] * (s.color[ch] * before - after_c[j][ch] / one_minus);
                            after_c[j][ch] += s.color[ch] * weight;
                        }
                        g_a += g_dsum * (hit.depth * before - after_d[j] / one_minus);
                        after_d[j] += hit.depth * weight;
                        if with_normal {
                            let gn = grad.normal[i];
                            for ch in 0..3 {
                                a[19 + ch] += gn[ch] * weight;
                                g_a +=
                                    gn[ch] * (s.normal[ch] * before - after_n[j][ch] / one_minus);
                                after_n[j][ch] += s.normal[ch] * weight;
                            }
                        }
                        pixel_backward(s, surfel, &hit, x, y, cam, g_a, g_dsum * weight, a);
                        trans[j] = before;
                    }
                }
            }
            acc
        })
        .reduce_with(|mut a, b| {
            for (x, y) in a.iter_mut().zip(&b) {
                for (u, v) in x.iter_mut().zip(y) {
                    *u += v;
                }
            }
            a
        })
        .unwrap_or_else(|| vec![[0.0; SLOTS]; tape.splats.len()])
}

/// From the splats' slots back to every parameter, and the densification's view-space
/// gradients.
fn to_parameters(
    params: &Params,
    tape: &Tape,
    slots: &[[f64; SLOTS]],
) -> (Params, Vec<(usize, f64)>) {
    let cam = &tape.camera;
    let (w, h) = (cam.width, cam.height);
    let surfel = tape.kind == SplatKind::Surfel2d;
    let per_splat: Vec<(usize, Params1)> = tape
        .splats
        .par_iter()
        .zip(slots)
        .map(|(s, acc)| (s.index, project_backward(params, s, acc, tape)))
        .collect();
    let (half_w, half_h) = (0.5 * w as f64, 0.5 * h as f64);
    let screen = tape
        .splats
        .iter()
        .zip(slots)
        .map(|(s, acc)| {
            let (gu, gv) = if surfel {
                let z = s.p.z;
                (acc[5] + acc[10] * z / cam.fx, acc[6] + acc[11] * z / cam.fy)
            } else {
                (acc[5], acc[6])
            };
            (s.index, (gu * half_w).hypot(gv * half_h))
        })
        .collect();
    let mut out = params.zeros_like();
    let k = params.coefficients();
    for (i, g) in per_splat {
        for a in 0..3 {
            out.means[i][a] += g.mean[a];
            out.log_scales[i][a] += g.log_scale[a];
        }
        for a in 0..4 {
            out.rotations[i][a] += g.rotation[a];
        }
        out.opacity_logits[i] += g.opacity_logit;
        for (slot, v) in out.sh[i * k..(i + 1) * k].iter_mut().zip(&g.sh) {
            for ch in 0..3 {
                slot[ch] += v[ch];
            }
        }
    }
    (out, screen)
}

/// One Gaussian's parameter gradients.
struct Params1 {
    mean: [f64; 3],
    log_scale: [f64; 3],
    rotation: [f64; 4],
    opacity_logit: f64,
    sh: Vec<[f64; 3]>,
}

/// Back from one splat's slots to its Gaussian's parameters: through the SH colour, the
/// opacity's sigmoid, the projection and (3DGS) the conic, and the covariance's scales and
/// quaternion (2DGS: the tangents).
fn project_backward(params: &Params, s: &Splat, acc: &[f64; SLOTS], tape: &Tape) -> Params1 {
    let cam = &tape.camera;
    let i = s.index;
    let (m, r, sc) = scaled_axes(params, i);
    // Colour: c = max(0, 0.5 + Σ Y_k(d) sh_k), d = (μ − eye)/|μ − eye|.
    let degree = tape.options.sh_degree.min(params.sh_degree);
    let (raw, dir) = raw_color(params, i, &cam.eye, degree);
    let g_c: [f64; 3] = std::array::from_fn(|ch| if raw[ch] > 0.0 { acc[ch] } else { 0.0 });
    let basis = sh::basis(degree, &dir);
    let basis_grad = sh::basis_gradient(degree, &dir);
    let k = params.coefficients();
    let coeffs = &params.sh[i * k..(i + 1) * k];
    let mut g_sh = vec![[0.0; 3]; k];
    let mut g_dir = Vector3::zeros();
    for (kk, (b, bg)) in basis.iter().zip(&basis_grad).enumerate() {
        let mut dot = 0.0;
        for ch in 0..3 {
            g_sh[kk][ch] = b * g_c[ch];
            dot += g_c[ch] * coeffs[kk][ch];
        }
        g_dir += Vector3::from(*bg) * dot;
    }
    let v = Vector3::from(params.means[i]) - cam.eye;
    let len = v.norm();
    let mut g_mean = (g_dir - dir * dir.dot(&g_dir)) / len;
    // Opacity.
    let o = s.opacity;
    let opacity_logit = acc[3] * o * (1.0 - o);
    // The camera-frame centre: depth z and image position (u, v).
    let p = s.p;
    let z = p.z;
    let mut g_p = Vector3::new(0.0, 0.0, acc[4]);
    g_p += Vector3::new(cam.fx / z, 0.0, -cam.fx * p.x / (z * z)) * acc[5];
    g_p += Vector3::new(0.0, cam.fy / z, -cam.fy * p.y / (z * z)) * acc[6];
    let mut g_m = Matrix3::zeros(); // ∂L/∂(R diag σ)
    if tape.kind == SplatKind::Surfel2d {
        for a in 0..3 {
            g_p[a] += acc[10 + a];
        }
        let mut ga = Vector3::new(acc[13], acc[14], acc[15]);
        let mut gb = Vector3::new(acc[16], acc[17], acc[18]);
        // The facing normal ±c/|c|, c = a × b (camera frame): through the normalisation and
        // the cross product to the tangents.
        let g_normal = Vector3::new(acc[19], acc[20], acc[21]);
        let len = s.n.norm();
        if len > 0.0 && g_normal != Vector3::zeros() {
            let unit = s.n / len;
            let g_unit = if s.normal.dot(&unit) < 0.0 {
                -g_normal
            } else {
                g_normal
            };
            let g_c = (g_unit - unit * unit.dot(&g_unit)) / len;
            ga += s.b.cross(&g_c);
            gb += g_c.cross(&s.a);
        }
        let ga = cam.w.transpose() * ga;
        let gb = cam.w.transpose() * gb;
        g_m.set_column(0, &ga);
        g_m.set_column(1, &gb);
    } else {
        // conic = cov2⁻¹: ∂L/∂cov2 = −C G C with G the conic's symmetric gradient.
        let cov = m * m.transpose();
        let f = footprint(cam, &params.means[i], &cov);
        let c = Matrix2::new(s.conic[0], s.conic[1], s.conic[1], s.conic[2]);
        let g_conic = Matrix2::new(acc[7], 0.5 * acc[8], 0.5 * acc[8], acc[9]);
        let g_cov2 = -c * g_conic * c;
        // cov2 = T Σ Tᵀ + dilation with T = J W.
        let g_cov = f.jw.transpose() * g_cov2 * f.jw;
        let g_t = 2.0 * g_cov2 * f.jw * cov;
        let g_j = g_t * cam.w.transpose();
        // J = [[fx/z, 0, −fx rx/z], [0, fy/z, −fy ry/z]], rx = clamp(x/z).
        g_p.z += -g_j[(0, 0)] * cam.fx / (z * z) - g_j[(1, 1)] * cam.fy / (z * z);
        for (row, f_) in [(0usize, cam.fx), (1, cam.fy)] {
            let g = g_j[(row, 2)];
            if f.clamped[row] {
                g_p.z += g * f_ * f.ratio[row] / (z * z);
            } else {
                g_p[row] += -g * f_ / (z * z);
                g_p.z += g * 2.0 * f_ * p[row] / (z * z * z);
            }
        }
        // Σ = M Mᵀ.
        g_m = 2.0 * g_cov * m;
    }
    g_mean += cam.w.transpose() * g_p;
    // M = R diag(σ): ∂L/∂R = G_M diag(σ), ∂L/∂σ_j = (Rᵀ G_M)_jj.
    let g_r = g_m * Matrix3::from_diagonal(&Vector3::from(sc));
    let rt_gm = r.transpose() * g_m;
    let mut log_scale = [0.0; 3];
    for j in 0..3 {
        log_scale[j] = rt_gm[(j, j)] * sc[j];
    }
    let rotation = quaternion_backward(&params.rotations[i], &g_r);
    Params1 {
        mean: [g_mean.x, g_mean.y, g_mean.z],
        log_scale,
        rotation,
        opacity_logit,
        sh: g_sh,
    }
}

/// ∂L/∂q (x, y, z, w, unnormalised) from ∂L/∂R of R = R(q / |q|).
fn quaternion_backward(q: &[f64; 4], g: &Matrix3<f64>) -> [f64; 4] {
    let norm = q.iter().map(|v| v * v).sum::<f64>().sqrt();
    let [x, y, z, w] = q.map(|v| v / norm);
    let gx = 2.0
        * (y * g[(0, 1)] + z * g[(0, 2)] + y * g[(1, 0)] - 2.0 * x * g[(1, 1)] - w * g[(1, 2)]
            + z * g[(2, 0)]
            + w * g[(2, 1)]
            - 2.0 * x * g[(2, 2)]);
    let gy = 2.0
        * (-2.0 * y * g[(0, 0)] + x * g[(0, 1)] + w * g[(0, 2)] + x * g[(1, 0)] + z * g[(1, 2)]
            - w * g[(2, 0)]
            + z * g[(2, 1)]
            - 2.0 * y * g[(2, 2)]);
    let gz = 2.0
        * (-2.0 * z * g[(0, 0)] - w * g[(0, 1)] + x * g[(0, 2)] + w * g[(1, 0)]
            - 2.0 * z * g[(1, 1)]
            + y * g[(1, 2)]
            + x * g[(2, 0)]
            + y * g[(2, 1)]);
    let gw = 2.0
        * (-z * g[(0, 1)] + y * g[(0, 2)] + z * g[(1, 0)] - x * g[(1, 2)] - y * g[(2, 0)]
            + x * g[(2, 1)]);
    let gn = [gx, gy, gz, gw];
    let qn = [x, y, z, w];
    let dot: f64 = gn.iter().zip(&qn).map(|(a, b)| a * b).sum();
    std::array::from_fn(|k| (gn[k] - qn[k] * dot) / norm)
}

#[cfg(test)]
mod tests;
