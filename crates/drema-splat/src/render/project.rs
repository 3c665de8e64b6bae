//! Projection of a cloud into every camera of a render call at once, 16 Gaussians at a time as
//! SIMD lanes: each Gaussian's centre, covariance and spherical-harmonic coefficients are read
//! once for all the views (the coefficients are most of the cloud's bytes), then per view the
//! 2D covariance (EWA, with the usual 0.3 px² low-pass dilation), the footprint box, the
//! view-dependent colour and the culls run element-wise over the lanes (code the compiler
//! vectorizes, dispatched by `pulp` to the widest instruction set the CPU has; multiply-adds are
//! `mul_add`, so every instruction set gives the same bits). What survives is written straight
//! into the 64-byte records compositing reads, with a 16-byte entry per record (depth, where
//! the record is, the tiles it meets) that is radix-sorted by depth per view.

// Lane loops index their arrays with the lane number, the form that vectorizes.
#![allow(clippy::needless_range_loop)]

use drema_core::camera::{CameraFrame, Distortion};
use nalgebra::{Point3, Quaternion, UnitQuaternion, Vector3};
use rayon::prelude::*;

use super::api::{DILATION, MIN_ALPHA, RenderOptions, TILE};
use crate::cloud::{GaussianCloud, SplatKind};
use crate::sh;

/// Gaussians per lane group.
const LANES: usize = 16;
/// `[f32; 16]`: one value per Gaussian of a lane group.
type Lanes = [f32; LANES];
/// Gaussians per parallel task (a power of two: a splat's index within the call is its
/// task's number shifted by this, plus its position in the task's output).
const CHUNK_BITS: u32 = 10;
const CHUNK: usize = 1 << CHUNK_BITS;

/// What does not depend on the camera: the 3D covariance, opacity and a bounding radius.
pub(crate) struct Prepared {
    /// Upper triangle of Σ: xx, xy, xz, yy, yz, zz (m²).
    pub(crate) cov: [f32; 6],
    /// World-frame tangent axes scaled by σ (2DGS surfels only).
    pub(crate) tangents: [[f32; 3]; 2],
    /// 3·σ_max, metres: no pixel farther than this (projected) from the centre is touched.
    pub(crate) extent: f32,
    pub(crate) opacity: f32,
    /// log₂ of the opacity (compositing's alpha is a power of two).
    log2_opacity: f32,
    /// ln(1/255 / opacity): the Gaussian's exponent where alpha falls to 1/255.
    log_cutoff: f32,
}

fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

pub(crate) fn prepare(cloud: &GaussianCloud) -> Vec<Prepared> {
    (0..cloud.len())
        .into_par_iter()
        .map(|i| {
            let [qx, qy, qz, qw] = cloud.rotations[i].map(|v| v as f64);
            let r = UnitQuaternion::new_normalize(Quaternion::new(qw, qx, qy, qz))
                .to_rotation_matrix()
                .into_inner();
            let s = cloud.log_scales[i].map(|v| (v as f64).exp());
            let s3 = if cloud.kind == SplatKind::Surfel2d {
                [s[0], s[1], 0.0]
            } else {
                s
            };
            let rs = r * nalgebra::Matrix3::from_diagonal(&Vector3::from(s3));
            let c = rs * rs.transpose();
            let axis = |k: usize| {
                let v = rs.column(k);
                [v[0] as f32, v[1] as f32, v[2] as f32]
            };
            let opacity = sigmoid(cloud.opacity_logits[i]);
            Prepared {
                tangents: [axis(0), axis(1)],
                cov: [
                    c[(0, 0)],
                    c[(0, 1)],
                    c[(0, 2)],
                    c[(1, 1)],
                    c[(1, 2)],
                    c[(2, 2)],
                ]
                .map(|v| v as f32),
                extent: 3.0 * s3.iter().fold(0.0f64, |m, v| m.max(*v)) as f32,
                opacity,
                log2_opacity: opacity.log2(),
                log_cutoff: (MIN_ALPHA / opacity).ln(),
            }
        })
        .collect()
}

/// A 2DGS surfel in one camera's frame: centre `p`, tangents `a`, `b` scaled by σ and normal
/// `a × b` (metres).
#[derive(Debug, Clone, Copy)]
pub(crate) struct Surfel {
    pub(crate) p: Vector3<f32>,
    pub(crate) a: Vector3<f32>,
    pub(crate) b: Vector3<f32>,
    pub(crate) n: Vector3<f32>,
}

/// What compositing reads of a projected splat, in one cache line: tiles visit their splats in
/// depth order, scattered over the projection's output, so the size of this is what memory
/// traffic costs. Image coordinates are pixels of the (supersampled) view, depth metres.
#[derive(Debug, Clone, Copy)]
#[repr(C, align(64))]
pub(crate) struct Hot {
    pub(crate) mean: [f32; 2],
    /// The exponent in base 2 with the opacity folded in, as a quadratic in (dx, dy):
    /// `log2(alpha) = ka dx² + kb dx dy + kc dy² + log2 o`, i.e. `ka = −½ a log2 e`,
    /// `kb = −b log2 e`, `kc = −½ c log2 e` of the conic (a, b, c).
    pub(crate) k: [f32; 3],
    pub(crate) log2_opacity: f32,
    /// Where along a row the exponent peaks: at dx = `vertex[0]` · dy (−kb / 2ka); along a
    /// column at dy = `vertex[1]` · dx (−kb / 2kc).
    pub(crate) vertex: [f32; 2],
    pub(crate) depth: f32,
    pub(crate) opacity: f32,
    pub(crate) color: [f32; 3],
    /// The footprint box in whole pixels: x0, y0, x1, y1 (inclusive), clamped to ±32767.
    pub(crate) bounds: [i16; 4],
    pub(crate) label: u16,
    pub(crate) surfel: bool,
}

const _: () = assert!(std::mem::size_of::<Hot>() == 64);

impl Hot {
    /// The record of a splat centred at `mean` with conic (a, b, c) (the inverse of its
    /// dilated 2D covariance, of `a x² + 2 b x y + c y²`), footprint half-extents `half`
    /// (pixels), at `depth`.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn new(
        mean: [f32; 2],
        conic: [f32; 3],
        half: [f32; 2],
        depth: f32,
        opacity: f32,
        log2_opacity: f32,
        color: [f32; 3],
        label: u16,
        surfel: bool,
    ) -> Self {
        let [hx, hy] = half;
        let [a, b, c] = conic;
        let l = std::f32::consts::LOG2_E;
        // Whole pixels, clamped to what an i16 holds (the f32 → i16 cast of a clamped value
        // is exact).
        let clamp = |v: f32| v.clamp(-(i16::MAX as f32), i16::MAX as f32) as i16;
        Self {
            mean,
            k: [-0.5 * a * l, -b * l, -0.5 * c * l],
            log2_opacity,
            vertex: [-b / a, -b / c],
            depth,
            opacity,
            color,
            bounds: [
                clamp((mean[0] - hx).ceil()),
                clamp((mean[1] - hy).ceil()),
                clamp((mean[0] + hx).floor()),
                clamp((mean[1] + hy).floor()),
            ],
            label,
            surfel,
        }
    }
}

/// A projected splat's place in the depth order: its depth bits (the sort key), where its
/// record is (see [`Sorted::splats`]) and the screen tiles its footprint box meets (for
/// binning, read in order): columns `tiles[0]..=tiles[2]`, rows `tiles[1]..=tiles[3]`.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Entry {
    depth: u32,
    at: u32,
    pub(crate) tiles: [u16; 4],
}

impl Entry {
    /// Where the splat's record is: `at >> CHUNK_BITS` is its part, the rest its position.
    #[inline(always)]
    pub(crate) fn at(&self) -> u32 {
        self.at
    }

    /// Calls `f` with the row-major index of every tile the splat meets in a view
    /// `tiles_x` tiles wide (most splats meet one).
    #[inline(always)]
    pub(crate) fn for_each_tile(&self, tiles_x: usize, mut f: impl FnMut(usize)) {
        let [x0, y0, x1, y1] = self.tiles.map(usize::from);
        if x0 == x1 && y0 == y1 {
            f(y0 * tiles_x + x0);
            return;
        }
        for ty in y0..=y1 {
            (ty * tiles_x + x0..=ty * tiles_x + x1).for_each(&mut f);
        }
    }
}

/// Splats projected into one camera, front to back: the depth order and the records it
/// points into, left where the projection wrote them (in cloud order, one part per task),
/// so sorting moves 16-byte entries, never the 64-byte records.
pub(crate) struct Sorted {
    pub(crate) entries: Vec<Entry>,
    parts: Vec<std::sync::Arc<Part>>,
    /// Entries per screen tile (row-major), counted while the entries were gathered, for
    /// binning.
    pub(crate) tile_counts: Vec<u32>,
}

impl Sorted {
    /// The union of two front-to-back lists of the same camera, front to back; at equal
    /// depths `a`'s splats come first (as if `b`'s cloud were appended to `a`'s).
    pub(crate) fn merge(a: &Sorted, b: &Sorted) -> Sorted {
        let shift = (a.parts.len() as u32) << CHUNK_BITS;
        let mut entries = Vec::with_capacity(a.entries.len() + b.entries.len());
        let (mut i, mut j) = (0, 0);
        while i < a.entries.len() || j < b.entries.len() {
            if j >= b.entries.len()
                || (i < a.entries.len() && a.entries[i].depth <= b.entries[j].depth)
            {
                entries.push(a.entries[i]);
                i += 1;
            } else {
                let e = b.entries[j];
                entries.push(Entry {
                    at: e.at + shift,
                    ..e
                });
                j += 1;
            }
        }
        debug_assert_eq!(a.tile_counts.len(), b.tile_counts.len(), "one camera");
        let tile_counts = a
            .tile_counts
            .iter()
            .zip(&b.tile_counts)
            .map(|(x, y)| x + y)
            .collect();
        Sorted {
            entries,
            parts: a.parts.iter().chain(&b.parts).cloned().collect(),
            tile_counts,
        }
    }

    /// The records, to look up by [`Entry::at`].
    pub(crate) fn splats(&self) -> Splats<'_> {
        Splats {
            hot: self.parts.iter().map(|p| p.hot.as_slice()).collect(),
            surfels: self.parts.iter().map(|p| p.surfels.as_slice()).collect(),
        }
    }
}

/// The records of a [`Sorted`], by part.
pub(crate) struct Splats<'a> {
    hot: Vec<&'a [Hot]>,
    surfels: Vec<&'a [Surfel]>,
}

impl Splats<'_> {
    /// The record at `at` (an [`Entry::at`]).
    #[inline(always)]
    pub(crate) fn hot(&self, at: u32) -> &Hot {
        &self.hot[(at >> CHUNK_BITS) as usize][(at as usize) & (CHUNK - 1)]
    }

    /// The surfel at `at` (2DGS clouds only).
    #[inline(always)]
    pub(crate) fn surfel(&self, at: u32) -> &Surfel {
        &self.surfels[(at >> CHUNK_BITS) as usize][(at as usize) & (CHUNK - 1)]
    }
}

/// One camera's constants, f32.
struct View<'a> {
    /// World → camera rotation, row-major, and translation.
    w: [[f32; 3]; 3],
    t: [f32; 3],
    /// Camera centre, world frame.
    eye: [f32; 3],
    fx: f32,
    fy: f32,
    cx: f32,
    cy: f32,
    width: f32,
    height: f32,
    near: f32,
    far: f32,
    /// The Jacobian's x/z and y/z clamp (1.3× the field of view, as in 3DGS/gsplat, which
    /// keeps Gaussians far outside the image from exploding).
    lx: (f32, f32),
    ly: (f32, f32),
    /// The camera, when its lens distorts (centres are then projected through it, scalar).
    distorted: Option<&'a CameraFrame>,
    /// The surfel tangents' rotation, for 2DGS clouds.
    rotation: nalgebra::Matrix3<f32>,
}

impl<'a> View<'a> {
    fn new(camera: &'a CameraFrame, options: &RenderOptions) -> Self {
        let k = &camera.intrinsics;
        let world_to_camera = camera.t_world_camera.inverse();
        let rotation: nalgebra::Matrix3<f32> = world_to_camera
            .rotation
            .to_rotation_matrix()
            .into_inner()
            .cast();
        let t: Vector3<f32> = world_to_camera.translation.vector.cast();
        let eye: Vector3<f32> = camera.t_world_camera.translation.vector.cast();
        let (fx, fy, cx, cy) = (k.fx as f32, k.fy as f32, k.cx as f32, k.cy as f32);
        let (width, height) = (camera.width as f32, camera.height as f32);
        Self {
            w: [0, 1, 2].map(|r| [0, 1, 2].map(|c| rotation[(r, c)])),
            t: [t.x, t.y, t.z],
            eye: [eye.x, eye.y, eye.z],
            fx,
            fy,
            cx,
            cy,
            width,
            height,
            near: options.near as f32,
            far: options.far as f32,
            lx: ((-cx - 0.3 * width) / fx, (width - cx + 0.3 * width) / fx),
            ly: ((-cy - 0.3 * height) / fy, (height - cy + 0.3 * height) / fy),
            distorted: (!matches!(k.distortion, Distortion::None)).then_some(camera),
            rotation,
        }
    }

    /// The image size in whole pixels.
    fn pixels(&self) -> (i32, i32) {
        (self.width as i32, self.height as i32)
    }
}

/// One task's output for one view: its splats in cloud order (and surfels for 2DGS).
#[derive(Default)]
struct Part {
    hot: Vec<Hot>,
    surfels: Vec<Surfel>,
    /// The records' entries (`at` their position here).
    entries: Vec<Entry>,
}

/// The cloud projected into every camera (each at the resolution it is composited at), front
/// to back per camera. Depths are positive (≥ the near plane), so their IEEE bits order like
/// the values, and the stable radix sort on them keeps ties in cloud order, for determinism.
pub(crate) fn project_sorted(
    cloud: &GaussianCloud,
    prepared: &[Prepared],
    cameras: &[CameraFrame],
    options: &RenderOptions,
) -> Vec<Sorted> {
    project_with(pulp::Arch::new(), cloud, prepared, cameras, options).sort()
}

/// The first half of [`project_sorted`]: every camera's records and entries, in cloud order.
pub(crate) struct Projected<'a> {
    views: Vec<View<'a>>,
    /// Per view, the parallel tasks' parts in cloud order.
    by_view: Vec<Vec<std::sync::Arc<Part>>>,
}

/// Projects the cloud into every camera on the instruction set `arch` (the records and
/// entries of [`project_sorted`], not yet in depth order; tests compare instruction sets).
pub(crate) fn project_with<'a>(
    arch: pulp::Arch,
    cloud: &GaussianCloud,
    prepared: &[Prepared],
    cameras: &'a [CameraFrame],
    options: &RenderOptions,
) -> Projected<'a> {
    let views: Vec<View> = cameras.iter().map(|c| View::new(c, options)).collect();
    let parts: Vec<Vec<Part>> = (0..cloud.len().div_ceil(CHUNK))
        .into_par_iter()
        .map(|c| {
            let range = c * CHUNK..((c + 1) * CHUNK).min(cloud.len());
            arch.dispatch(ProjectJob {
                cloud,
                prepared,
                views: &views,
                range,
            })
        })
        .collect();
    let mut by_view: Vec<Vec<std::sync::Arc<Part>>> = views.iter().map(|_| Vec::new()).collect();
    for chunk in parts {
        for (v, part) in chunk.into_iter().enumerate() {
            by_view[v].push(std::sync::Arc::new(part));
        }
    }
    Projected { views, by_view }
}

impl Projected<'_> {
    /// The second half of [`project_sorted`]: per view, the entries gathered (counting the
    /// tiles each meets) and radix-sorted by depth.
    pub(crate) fn sort(self) -> Vec<Sorted> {
        self.by_view
            .into_par_iter()
            .zip(&self.views)
            .map(|(parts, view)| {
                let n: usize = parts.iter().map(|p| p.entries.len()).sum();
                let mut entries: Vec<Entry> = Vec::with_capacity(n);
                let (w, h) = view.pixels();
                let tiles_x = (w as usize).div_ceil(TILE);
                let mut tile_counts = vec![0u32; tiles_x * (h as usize).div_ceil(TILE)];
                for (c, p) in parts.iter().enumerate() {
                    let base = (c as u32) << CHUNK_BITS;
                    for e in &p.entries {
                        entries.push(Entry {
                            at: base | e.at,
                            ..*e
                        });
                        e.for_each_tile(tiles_x, |t| tile_counts[t] += 1);
                    }
                }
                radsort::sort_by_key(&mut entries, |e| e.depth);
                Sorted {
                    entries,
                    parts,
                    tile_counts,
                }
            })
            .collect()
    }
}

/// [`project_chunk`] as a [`pulp::WithSimd`] operation, compiled once per instruction set.
struct ProjectJob<'a> {
    cloud: &'a GaussianCloud,
    prepared: &'a [Prepared],
    views: &'a [View<'a>],
    range: std::ops::Range<usize>,
}

impl pulp::WithSimd for ProjectJob<'_> {
    type Output = Vec<Part>;

    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, _simd: S) -> Vec<Part> {
        project_chunk(self.cloud, self.prepared, self.views, self.range)
    }
}

/// Projects the Gaussians `range` of the cloud into every view, 16 at a time.
#[inline(always)]
fn project_chunk(
    cloud: &GaussianCloud,
    prepared: &[Prepared],
    views: &[View],
    range: std::ops::Range<usize>,
) -> Vec<Part> {
    let mut parts: Vec<Part> = views
        .iter()
        .map(|_| Part {
            hot: Vec::with_capacity(range.len()),
            surfels: Vec::new(),
            entries: Vec::with_capacity(range.len()),
        })
        .collect();
    let surfel = cloud.kind == SplatKind::Surfel2d;
    let coeffs = cloud.coefficients();
    let mut sh_lanes = [[[0.0f32; LANES]; 3]; 16];
    let mut g = range.start;
    while g < range.end {
        let count = (range.end - g).min(LANES);
        // The group's Gaussians as lanes (the last group repeats its last Gaussian; those
        // lanes are never kept).
        // (No array `map`/`from_fn` closures in here: functions that are not inlined would
        // be compiled without the instruction set this runs on.)
        let (mut m, mut cov) = ([[0.0; LANES]; 3], [[0.0; LANES]; 6]);
        let (mut extent, mut log_cutoff) = ([0.0; LANES], [0.0; LANES]);
        for i in 0..LANES {
            let j = g + i.min(count - 1);
            let pre = &prepared[j];
            for a in 0..3 {
                m[a][i] = cloud.means[j][a];
            }
            for a in 0..6 {
                cov[a][i] = pre.cov[a];
            }
            extent[i] = pre.extent;
            log_cutoff[i] = pre.log_cutoff;
            let sh = cloud.sh_of(j);
            for k in 0..coeffs.min(16) {
                for ch in 0..3 {
                    sh_lanes[k][ch][i] = sh[k][ch];
                }
            }
        }
        for (view, part) in views.iter().zip(&mut parts) {
            let lanes = project_lanes(view, &m, &cov, &extent, &log_cutoff, surfel);
            let color = sh::eval_lanes(
                cloud.sh_degree,
                &sh_lanes,
                &lanes.dir[0],
                &lanes.dir[1],
                &lanes.dir[2],
            );
            for i in 0..count {
                let (u, v) = match view.distorted {
                    None if lanes.keep[i] => (lanes.u[i], lanes.v[i]),
                    None => continue,
                    Some(camera) => {
                        // Through the lens model (the footprint keeps the pinhole Jacobian).
                        let p = &lanes.p;
                        let projected = camera.intrinsics.project(&Point3::new(
                            p[0][i] as f64,
                            p[1][i] as f64,
                            p[2][i] as f64,
                        ));
                        let Some(uv) = projected.filter(|_| lanes.shape_ok[i]) else {
                            continue;
                        };
                        let (u, v) = (uv.x as f32, uv.y as f32);
                        let (reach, hx, hy) = (lanes.reach[i], lanes.half[0][i], lanes.half[1][i]);
                        let misses = |r: f32, s: f32| {
                            u + r < 0.0
                                || v + s < 0.0
                                || u - r >= view.width
                                || v - s >= view.height
                        };
                        if misses(reach, reach) || misses(hx, hy) {
                            continue;
                        }
                        (u, v)
                    }
                };
                let pre = &prepared[g + i];
                let hot = Hot::new(
                    [u, v],
                    [lanes.conic[0][i], lanes.conic[1][i], lanes.conic[2][i]],
                    [lanes.half[0][i], lanes.half[1][i]],
                    lanes.p[2][i],
                    pre.opacity,
                    pre.log2_opacity,
                    [color[0][i], color[1][i], color[2][i]],
                    cloud.labels.as_ref().map_or(0, |l| l[g + i]),
                    surfel,
                );
                // The tiles its whole-pixel box meets (none: it draws nothing).
                let [x0, y0, x1, y1] = hot.bounds.map(i32::from);
                let (w, h) = view.pixels();
                if x1 < 0 || y1 < 0 || x0 >= w || y0 >= h || x1 < x0 || y1 < y0 {
                    continue;
                }
                let tile = |v: i32, size: i32| (v.clamp(0, size - 1) as usize / TILE) as u16;
                part.entries.push(Entry {
                    depth: hot.depth.to_bits(),
                    at: part.hot.len() as u32,
                    tiles: [tile(x0, w), tile(y0, h), tile(x1, w), tile(y1, h)],
                });
                part.hot.push(hot);
                if surfel {
                    let a = view.rotation * Vector3::from(pre.tangents[0]);
                    let b = view.rotation * Vector3::from(pre.tangents[1]);
                    part.surfels.push(Surfel {
                        p: Vector3::new(lanes.p[0][i], lanes.p[1][i], lanes.p[2][i]),
                        a,
                        b,
                        n: a.cross(&b),
                    });
                }
            }
        }
        g += count;
    }
    parts
}

/// A lane group seen from one view.
struct ViewLanes {
    /// Centres in the camera frame, metres.
    p: [Lanes; 3],
    /// Pinhole image position, pixels.
    u: Lanes,
    v: Lanes,
    /// Conic (a, b, c): the inverse of the dilated 2D covariance, px⁻².
    conic: [Lanes; 3],
    /// Footprint half-extents, pixels.
    half: [Lanes; 2],
    /// The cheap cull's reach, pixels.
    reach: Lanes,
    /// Unit directions from the camera centre to the Gaussians, world frame.
    dir: [Lanes; 3],
    /// Between the near and far planes, with a valid footprint (positive-definite covariance,
    /// a cutoff that is reached).
    shape_ok: [bool; LANES],
    /// Everything holds and the footprint meets the image (pinhole position).
    keep: [bool; LANES],
}

/// The per-view part of the projection, element-wise over the lanes.
#[inline(always)]
fn project_lanes(
    view: &View,
    m: &[Lanes; 3],
    cov: &[Lanes; 6],
    extent: &Lanes,
    log_cutoff: &Lanes,
    surfel: bool,
) -> ViewLanes {
    let mut o = ViewLanes {
        p: [[0.0; LANES]; 3],
        u: [0.0; LANES],
        v: [0.0; LANES],
        conic: [[0.0; LANES]; 3],
        half: [[0.0; LANES]; 2],
        reach: [0.0; LANES],
        dir: [[0.0; LANES]; 3],
        shape_ok: [false; LANES],
        keep: [false; LANES],
    };
    let w = &view.w;
    let (fx, fy, cx, cy) = (view.fx, view.fy, view.cx, view.cy);
    let (width, height) = (view.width, view.height);
    let fmax = fx.max(fy);
    let clamp = |v: f32, lo: f32, hi: f32| {
        if v < lo {
            lo
        } else if v > hi {
            hi
        } else {
            v
        }
    };
    for i in 0..LANES {
        let (mx, my, mz) = (m[0][i], m[1][i], m[2][i]);
        let mut p = [0.0; 3];
        for r in 0..3 {
            p[r] = w[r][0].mul_add(mx, w[r][1].mul_add(my, w[r][2].mul_add(mz, view.t[r])));
        }
        let z = p[2];
        let u = fx * p[0] / z + cx;
        let v = fy * p[1] / z + cy;
        let reach = fmax * extent[i] / z + 2.0;
        let depth_ok = (z >= view.near) & (z <= view.far);
        let seen =
            !((u + reach < 0.0) | (v + reach < 0.0) | (u - reach >= width) | (v - reach >= height));
        // Σ_cam = W Σ Wᵀ (symmetric: six entries), through T = W Σ.
        const SYM: [[usize; 3]; 3] = [[0, 1, 2], [1, 3, 4], [2, 4, 5]];
        let mut t = [[0.0f32; 3]; 3];
        for r in 0..3 {
            for q in 0..3 {
                let s = |k: usize| cov[SYM[k][q]][i];
                t[r][q] = w[r][0].mul_add(s(0), w[r][1].mul_add(s(1), w[r][2] * s(2)));
            }
        }
        let cc = |r: usize, q: usize| {
            t[r][0].mul_add(w[q][0], t[r][1].mul_add(w[q][1], t[r][2] * w[q][2]))
        };
        let (c00, c01, c02) = (cc(0, 0), cc(0, 1), cc(0, 2));
        let (c11, c12, c22) = (cc(1, 1), cc(1, 2), cc(2, 2));
        let tx = clamp(p[0] / z, view.lx.0, view.lx.1) * z;
        let ty = clamp(p[1] / z, view.ly.0, view.ly.1) * z;
        let (j00, j11) = (fx / z, fy / z);
        let (j02, j12) = (-fx * tx / (z * z), -fy * ty / (z * z));
        // cov2 = J Σ_cam Jᵀ + dilation.
        let m0 = [
            j00.mul_add(c00, j02 * c02),
            j00.mul_add(c01, j02 * c12),
            j00.mul_add(c02, j02 * c22),
        ];
        let m1 = [j11.mul_add(c11, j12 * c12), j11.mul_add(c12, j12 * c22)];
        let dil = DILATION as f32;
        let a = m0[0].mul_add(j00, m0[2].mul_add(j02, dil));
        let b = m0[1].mul_add(j11, m0[2] * j12);
        let cq = m1[0].mul_add(j11, m1[1].mul_add(j12, dil));
        let det = a * cq - b * b;
        let det_ok = (det > 0.0) & det.is_finite();
        let conic = [cq / det, -b / det, a / det];
        let (half, footprint_ok) = if surfel {
            // A surfel's footprint is bounded by its 3σ disc (plus the low-pass filter).
            let mid = 0.5 * (a + cq);
            let d = mid * mid - det;
            let lambda = mid + (if d > 0.1 { d } else { 0.1 }).sqrt();
            let r = (3.0 * lambda.sqrt()).ceil();
            let r = if reach > r { reach } else { r };
            ([r, r], true)
        } else {
            // Exactly the pixels where alpha ≥ 1/255: they satisfy dᵀ A d ≤ q with A the
            // conic and q = −2 ln(1/(255 o)), so |dx| ≤ √(q (A⁻¹)xx), |dy| ≤ √(q (A⁻¹)yy).
            // For an opaque splat that is gsplat's 3.33σ box; faint ones get much smaller
            // boxes. A⁻¹ is taken from the f32 conic compositing evaluates (in f64); the
            // margin covers rounding.
            let q = -2.0 * log_cutoff[i] as f64;
            let (a, b, c) = (conic[0] as f64, conic[1] as f64, conic[2] as f64);
            let det_conic = a * c - b * b;
            let ok = (q > 0.0) & (det_conic > 0.0) & det_conic.is_finite();
            let bound = |m: f64| ((q * m / det_conic).sqrt() * 1.001 + 1e-2) as f32;
            ([bound(c), bound(a)], ok)
        };
        let [hx, hy] = half;
        let inside = !((u + hx < 0.0) | (v + hy < 0.0) | (u - hx >= width) | (v - hy >= height));
        let d = [mx - view.eye[0], my - view.eye[1], mz - view.eye[2]];
        let norm = d[0].mul_add(d[0], d[1].mul_add(d[1], d[2] * d[2])).sqrt();
        for a in 0..3 {
            o.p[a][i] = p[a];
            o.dir[a][i] = d[a] / norm;
        }
        for a in 0..3 {
            o.conic[a][i] = conic[a];
        }
        o.u[i] = u;
        o.v[i] = v;
        o.half[0][i] = hx;
        o.half[1][i] = hy;
        o.reach[i] = reach;
        o.shape_ok[i] = depth_ok & det_ok & footprint_ok;
        o.keep[i] = depth_ok & seen & det_ok & footprint_ok & inside;
    }
    o
}
