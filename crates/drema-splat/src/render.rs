//! The CPU reference renderer: 3DGS EWA splatting (with the usual 0.3 px² low-pass dilation)
//! in 16×16 screen tiles rendered in parallel with rayon, front-to-back alpha compositing with
//! early stop, for any pinhole camera (principal point anywhere, near plane configurable).
//! Outputs colour, alpha, expected and median depth and a per-pixel label. It is the
//! specification the wgpu backend is tested against: clear before clever.
//!
//! Speed comes from layout, not from shortcuts: all views are projected in one pass over the
//! cloud (16 Gaussians at a time as SIMD lanes, in `project.rs`), each view's splats are
//! radix-sorted by depth and binned into tiles, and each 4×4 block's 16 pixels are composited
//! together as SIMD lanes (element-wise code that the compiler vectorizes, run on the widest
//! instruction set the CPU has through `pulp`'s runtime dispatch; the same bits on every one,
//! tested). A tile reads its depth-ordered list in segments of 64, culls each segment against
//! the blocks that are not yet saturated, and stops reading once all 16 are.
//!
//! 2DGS surfels are rendered by ray–surfel intersection (the exact Gaussian value where the
//! pixel's ray meets the surfel's plane, with 2DGS's screen-space low-pass filter for surfels
//! seen edge-on), and their depth is that of the intersection point.
//!
//! Pixel (u, v) samples the image point (u, v), i.e. pixel centres sit at integer coordinates as
//! in OpenCV (gsplat samples at u + 0.5: shift cx, cy by 0.5 to compare).

use drema_core::camera::CameraFrame;
use drema_core::image::{DepthImage, MaskImage, RgbImage};
use nalgebra::Vector3;
use rayon::prelude::*;

use crate::SplatError;
use crate::cloud::GaussianCloud;
pub(crate) use crate::project::prepare;
use crate::project::{Hot, Prepared, Sorted, Splats, Surfel, project_sorted};

/// Screen tile size, pixels (as in 3DGS): 4 × 4 blocks of 4 × 4 pixels, a block's 16 pixels
/// being the 16 lanes of the compositing loop.
pub(crate) const TILE: usize = 16;
/// Contributions below this alpha are skipped (as in 3DGS).
pub(crate) const MIN_ALPHA: f32 = 1.0 / 255.0;
/// Alpha is capped so that no single Gaussian is fully opaque (as in 3DGS).
const MAX_ALPHA: f32 = 0.99;
/// Compositing stops once transmittance falls below this.
const MIN_TRANSMITTANCE: f32 = 1e-4;
/// Screen-space low-pass dilation added to every 2D covariance, px².
pub(crate) const DILATION: f64 = 0.3;

/// Rendering settings.
#[derive(Debug, Clone)]
pub struct RenderOptions {
    /// Gaussians nearer than this (metres along the optical axis) are not drawn. Small by
    /// default so that a wrist camera sees what is in front of it (DreMa used 0.2 m).
    pub near: f64,
    /// Gaussians farther than this are not drawn, metres.
    pub far: f64,
    /// Colour behind everything, RGB in 0–1.
    pub background: [f32; 3],
    /// Render at `supersample ×` the resolution and area-average down (1 = off; 4 by default,
    /// as DESIGN.md asks — the original DreMa stride-subsampled instead).
    pub supersample: u32,
}

impl Default for RenderOptions {
    fn default() -> Self {
        Self {
            near: 0.01,
            far: 100.0,
            background: [0.0; 3],
            supersample: 4,
        }
    }
}

impl RenderOptions {
    /// The defaults without supersampling: one sample per pixel, at its centre.
    pub fn native() -> Self {
        Self {
            supersample: 1,
            ..Self::default()
        }
    }
}

/// One rendered view; all buffers row-major, `width × height`.
#[derive(Debug, Clone, PartialEq)]
pub struct RenderOutput {
    /// Width, pixels.
    pub width: u32,
    /// Height, pixels.
    pub height: u32,
    /// Colour including the background, RGB in 0–1.
    pub color: Vec<[f32; 3]>,
    /// Accumulated opacity, 0–1.
    pub alpha: Vec<f32>,
    /// Opacity-weighted mean z-depth of the contributions, metres (0 where alpha is 0).
    pub depth_expected: Vec<f32>,
    /// z-depth where transmittance crosses ½, metres (0 where it never does).
    pub depth_median: Vec<f32>,
    /// Label of the strongest contribution (0 where none or unlabelled).
    pub labels: Vec<u16>,
}

impl RenderOutput {
    /// A `width × height` output with every value zero.
    fn blank(width: u32, height: u32) -> Self {
        let n = width as usize * height as usize;
        Self {
            width,
            height,
            color: vec![[0.0; 3]; n],
            alpha: vec![0.0; n],
            depth_expected: vec![0.0; n],
            depth_median: vec![0.0; n],
            labels: vec![0; n],
        }
    }

    /// Sets pixel `i` (row-major).
    fn set(&mut self, i: usize, (c, a, de, dm, l): Pixel) {
        self.color[i] = c;
        self.alpha[i] = a;
        self.depth_expected[i] = de;
        self.depth_median[i] = dm;
        self.labels[i] = l;
    }

    /// RGB (8-bit), median depth (metres, 0 = none) and labels as drema images.
    pub fn to_images(&self) -> (RgbImage, DepthImage, MaskImage) {
        let rgb = self
            .color
            .iter()
            .flat_map(|c| c.map(|v| (v.clamp(0.0, 1.0) * 255.0).round() as u8))
            .collect();
        (
            RgbImage::new(self.width, self.height, rgb).expect("sized"),
            DepthImage::new(self.width, self.height, self.depth_median.clone()).expect("sized"),
            MaskImage::new(self.width, self.height, self.labels.clone()).expect("sized"),
        )
    }
}

/// One composited pixel: colour, alpha, expected depth, median depth, label.
type Pixel = ([f32; 3], f32, f32, f32, u16);

/// `[f32; TILE]`: one value per pixel of a 4×4 block (or per block of a tile).
type Lanes = [f32; TILE];

/// Compositing state of one 4×4 pixel block, a lane per pixel. All updates are element-wise
/// over the 16 lanes, with no branches, so the compiler turns them into one to four vector
/// instructions each (AVX-512, AVX2 or SSE2: see [`composite`]); every lane computes exactly
/// what a scalar loop over the pixel would, in the same order, so the result does not depend
/// on the width.
#[derive(Clone, Copy)]
struct BlockState {
    /// Transmittance, stored negated (−T) once the lane is saturated: the sign is the flag.
    trans: Lanes,
    color: [Lanes; 3],
    depth_sum: Lanes,
    median: Lanes,
    best: Lanes,
    label: [u32; TILE],
}

impl BlockState {
    const EMPTY: Self = Self {
        trans: [1.0; TILE],
        color: [[0.0; TILE]; 3],
        depth_sum: [0.0; TILE],
        median: [0.0; TILE],
        best: [0.0; TILE],
        label: [0; TILE],
    };

    /// Composites one splat behind what is there: `alpha` and `depth` per lane. A lane takes
    /// the contribution when alpha ≥ 1/255 and it is not saturated; a contribution that would
    /// take transmittance below [`MIN_TRANSMITTANCE`] saturates the lane instead of being added
    /// (as in 3DGS).
    #[inline(always)]
    fn blend(&mut self, alpha: &Lanes, depth: &Lanes, color: &[f32; 3], label: u16) {
        let label = label as u32;
        for i in 0..TILE {
            let t = self.trans[i];
            let a = alpha[i];
            let next = (-t).mul_add(a, t);
            // `&`, not `&&`: no branches, so the loop vectorizes.
            let valid = (a >= MIN_ALPHA) & (t > 0.0);
            let saturate = valid & (next < MIN_TRANSMITTANCE);
            let take = valid & !saturate;
            let weight = if take { a * t } else { 0.0 };
            self.color[0][i] = color[0].mul_add(weight, self.color[0][i]);
            self.color[1][i] = color[1].mul_add(weight, self.color[1][i]);
            self.color[2][i] = color[2].mul_add(weight, self.color[2][i]);
            self.depth_sum[i] = depth[i].mul_add(weight, self.depth_sum[i]);
            self.median[i] = if take & (t > 0.5) & (next <= 0.5) {
                depth[i]
            } else {
                self.median[i]
            };
            // Weights are ≥ 0, so their bits order like their values: an integer max is one
            // instruction (a float max must also handle NaN), and neither it nor the label's
            // arithmetic blend is a select of the stored value, which the compiler would turn
            // into a masked store and keep the state in memory instead of registers.
            let better = weight > self.best[i];
            self.best[i] = f32::from_bits(self.best[i].to_bits().max(weight.to_bits()));
            self.label[i] ^= (label ^ self.label[i]) & (better as u32).wrapping_neg();
            self.trans[i] = if take {
                next
            } else if saturate {
                -t
            } else {
                t
            };
        }
    }

    /// True when every lane is saturated.
    #[inline(always)]
    fn saturated(&self) -> bool {
        // The sign bits ANDed (integer operations reassociate into a short tree; a float
        // max would be a chain of 16).
        self.trans.iter().fold(u32::MAX, |m, &t| m & t.to_bits()) >> 31 == 1
    }

    /// Lane i's pixel: colour over `background`, alpha, expected depth (the weighted mean;
    /// 0 where nothing was drawn), median depth, label.
    #[inline(always)]
    fn pixel(&self, i: usize, background: [f32; 3]) -> Pixel {
        let trans = self.trans[i].abs();
        let mut c = [self.color[0][i], self.color[1][i], self.color[2][i]];
        for (acc, b) in c.iter_mut().zip(background) {
            *acc += trans * b;
        }
        // The weights sum to 1 − T (up to rounding).
        let alpha = 1.0 - trans;
        let expected = if alpha > 0.0 {
            self.depth_sum[i] / alpha
        } else {
            0.0
        };
        (c, alpha, expected, self.median[i], self.label[i] as u16)
    }
}

/// The smallest exponent [`exp2_lanes`] evaluates.
const EXP2_FLOOR: f32 = -32.0;

/// `2^x` per lane for x ≤ 0: x = n + f with n an integer and |f| ≤ ½, a degree-5 polynomial
/// for 2^f (a least-squares fit on Chebyshev nodes, relative error 2.2e−7, i.e. 2 ulp), 2ⁿ
/// put into the exponent bits. Values below −32 are taken at −32: 2^−32 ≈ 2.3e−10 is far
/// below any alpha that counts (1/255), and, unlike values near 2^−126, its products with a
/// transmittance stay normal numbers — denormal results cost a microcode assist of ~100
/// cycles each, even in lanes that are masked off.
#[inline(always)]
fn exp2_lanes(x: &Lanes) -> Lanes {
    // 1.5 · 2²³: adding it rounds to an integer held in the low mantissa bits.
    const MAGIC: f32 = 12_582_912.0;
    const C: [f32; 6] = [
        1.000_000_1,
        0.693_146_94,
        0.240_221_22,
        0.055_507_425,
        0.009_675_46,
        0.001_326_697,
    ];
    let mut out = [0.0; TILE];
    for i in 0..TILE {
        let v = if x[i] < EXP2_FLOOR { EXP2_FLOOR } else { x[i] };
        let m = v + MAGIC;
        let f = v - (m - MAGIC);
        let p = C[5]
            .mul_add(f, C[4])
            .mul_add(f, C[3])
            .mul_add(f, C[2])
            .mul_add(f, C[1])
            .mul_add(f, C[0]);
        // bits(m) − bits(MAGIC) = n; 2ⁿ has the biased exponent n + 127.
        let scale = f32::from_bits(
            m.to_bits()
                .wrapping_sub(MAGIC.to_bits() - 127)
                .wrapping_shl(23),
        );
        out[i] = p * scale;
    }
    out
}

/// Side of the square pixel blocks whose 16 pixels are composited together as lanes.
const BLOCK: usize = 4;
/// Blocks per tile side.
const BLOCKS: usize = TILE / BLOCK;
const _: () = assert!(BLOCK * BLOCK == TILE && BLOCKS * BLOCKS == TILE);

/// `[i / div mod m]` for the lanes i = 0…15.
const fn lanes_of(div: usize, m: usize) -> Lanes {
    let mut v = [0.0; TILE];
    let mut i = 0;
    while i < TILE {
        v[i] = (i / div % m) as f32;
        i += 1;
    }
    v
}

/// Lane i's pixel offset in its block: x = i mod 4, y = i div 4.
const LANE_X: Lanes = lanes_of(1, BLOCK);
const LANE_Y: Lanes = lanes_of(BLOCK, BLOCK);

/// Alpha of a 3DGS splat at 16 pixels, one per lane: `min(0.99, o · exp(−½(a dx² + c dy²) −
/// b dx dy))`, evaluated as a power of two. `mean` is the splat's centre and `(x, y)[lane]` the
/// pixels, relative to the same origin (the tile's corner, so that the per-block values are
/// constants and the centre is read once per tile). The exponent is ≤ 0 up to rounding; a
/// value rounded above 0 gives 2^e ≥ 1, which the 0.99 cap takes, as it would 1.
#[inline(always)]
fn ewa_lanes(s: &Hot, mean: [f32; 2], x: &Lanes, y: &Lanes) -> Lanes {
    let [ka, kb, kc] = s.k;
    let mut power = [0.0; TILE];
    for i in 0..TILE {
        // log2 alpha = (ka dx + kb dy) dx + kc dy² + log2 o.
        let (dx, dy) = (x[i] - mean[0], y[i] - mean[1]);
        power[i] = ka
            .mul_add(dx, kb * dy)
            .mul_add(dx, (kc * dy).mul_add(dy, s.log2_opacity));
    }
    let mut g = exp2_lanes(&power);
    for v in &mut g {
        *v = min(*v, MAX_ALPHA);
    }
    g
}

/// One 4×4 block of a tile: its top-left pixel (image), its 16 pixels relative to the tile's
/// corner (lanes) and the camera's (fx, fy, cx, cy) for surfel rays.
struct BlockAt {
    px: f32,
    py: f32,
    x: Lanes,
    y: Lanes,
    ray: (f32, f32, f32, f32),
}

/// Alpha and depth of splat `s`, centred at `mean` relative to the tile's corner, at the 16
/// pixels of `block` (for 2DGS, with its surfel at `at` of `splats`).
#[inline(always)]
fn splat_lanes(
    s: &Hot,
    mean: [f32; 2],
    at: u32,
    splats: &Splats,
    block: &BlockAt,
) -> (Lanes, Lanes) {
    let BlockAt { px, py, x, y, ray } = block;
    let (px, py, ray) = (*px, *py, *ray);
    if !s.surfel {
        return (ewa_lanes(s, mean, x, y), [s.depth; TILE]);
    }
    let surfel = splats.surfel(at);
    // Ray–surfel intersection per pixel (scalar); only inside the footprint box (at grazing
    // angles the plane intersection can be close to the centre for rays far outside it).
    let mut alpha = [0.0; TILE];
    let mut depth = [s.depth; TILE];
    let [bx0, by0, bx1, by1] = s.bounds.map(i32::from);
    for (i, (a, d)) in alpha.iter_mut().zip(&mut depth).enumerate() {
        let (x, y) = ((px + LANE_X[i]) as i32, (py + LANE_Y[i]) as i32);
        if x < bx0 || x > bx1 || y < by0 || y > by1 {
            continue;
        }
        if let Some((value, z)) = ray_surfel(s, surfel, x as f32, y as f32, ray) {
            *a = (s.opacity * value).min(MAX_ALPHA);
            *d = z;
        }
    }
    (alpha, depth)
}

/// A 2DGS surfel's value where pixel (px, py)'s ray meets its plane (or the screen-space
/// low-pass value, whichever is larger) and the depth of that point. `ray` is (fx, fy, cx, cy).
#[inline]
fn ray_surfel(
    s: &Hot,
    surfel: &Surfel,
    px: f32,
    py: f32,
    ray: (f32, f32, f32, f32),
) -> Option<(f32, f32)> {
    let (dx, dy) = (px - s.mean[0], py - s.mean[1]);
    // The pixel's ray r (z = 1) meets the surfel plane at t·r.
    let r = Vector3::new((px - ray.2) / ray.0, (py - ray.3) / ray.1, 1.0);
    let denom = surfel.n.dot(&r);
    let screen = (-(dx * dx + dy * dy)).exp();
    let (g, z) = if denom.abs() > 1e-12 {
        let t = surfel.n.dot(&surfel.p) / denom;
        let d = r * t - surfel.p;
        let u = d.dot(&surfel.a) / surfel.a.norm_squared();
        let v = d.dot(&surfel.b) / surfel.b.norm_squared();
        ((-0.5 * (u * u + v * v)).exp(), t)
    } else {
        (0.0, s.depth)
    };
    // 2DGS's low-pass filter: never thinner than ~1 px on screen.
    Some(if screen > g {
        (screen, s.depth)
    } else {
        (g, z)
    })
}

/// Bins the front-to-back `sorted` splats into tiles of `camera` (the view at `k ×` its
/// resolution) and composites them; returns the view area-averaged down by `k`.
fn composite(
    sorted: &Sorted,
    camera: &CameraFrame,
    options: &RenderOptions,
    k: usize,
) -> RenderOutput {
    composite_with(pulp::Arch::new(), sorted, camera, options, k)
}

/// [`composite`] on the instruction set `arch` (tests compare them).
fn composite_with(
    arch: pulp::Arch,
    sorted: &Sorted,
    camera: &CameraFrame,
    options: &RenderOptions,
    k: usize,
) -> RenderOutput {
    composite_bins(arch, sorted, &Bins::new(sorted, camera), camera, options, k)
}

/// Every tile's splats, front to back, as one flat array: tile t's are
/// `binned[start[t]..start[t + 1]]` ([`Entry::at`](crate::project::Entry::at) values),
/// tiles row-major.
pub(crate) struct Bins {
    start: Vec<usize>,
    binned: Vec<u32>,
}

impl Bins {
    /// Bins the front-to-back `sorted` splats into the tiles of `camera` (the view at the
    /// resolution it is composited at): the counts per tile (taken while the entries were
    /// gathered), prefix sums, then a fill in depth order. Most splats meet one tile.
    pub(crate) fn new(sorted: &Sorted, camera: &CameraFrame) -> Self {
        let tiles_x = (camera.width as usize).div_ceil(TILE);
        let tiles = sorted.tile_counts.len();
        let mut start = vec![0usize; tiles + 1];
        for t in 0..tiles {
            start[t + 1] = start[t] + sorted.tile_counts[t] as usize;
        }
        let mut binned = vec![0u32; start[tiles]];
        let mut fill = start.clone();
        for e in &sorted.entries {
            e.for_each_tile(tiles_x, |t| {
                binned[fill[t]] = e.at();
                fill[t] += 1;
            });
        }
        Self { start, binned }
    }
}

/// Composites the binned splats of `sorted` tile by tile (in parallel) and returns the view
/// area-averaged down by `k`.
pub(crate) fn composite_bins(
    arch: pulp::Arch,
    sorted: &Sorted,
    bins: &Bins,
    camera: &CameraFrame,
    options: &RenderOptions,
    k: usize,
) -> RenderOutput {
    let k = k.max(1);
    if TILE % k != 0 {
        // Tiles do not split into whole output pixels: downsample the full image.
        let big = composite_bins(arch, sorted, bins, camera, options, 1);
        let (w, h) = (camera.width / k as u32, camera.height / k as u32);
        return downsample(big, k, w, h);
    }
    let (w, h) = (camera.width as usize, camera.height as usize);
    let intr = &camera.intrinsics;
    let ray = (
        intr.fx as f32,
        intr.fy as f32,
        intr.cx as f32,
        intr.cy as f32,
    );
    let tiles_x = w.div_ceil(TILE);
    let splats = sorted.splats();
    let bins: Vec<&[u32]> = (0..bins.start.len() - 1)
        .map(|t| &bins.binned[bins.start[t]..bins.start[t + 1]])
        .collect();
    // Runtime dispatch: the tile loop is compiled for AVX-512, AVX2 and the baseline, and
    // runs on `arch` (the widest this CPU has). The results are the same on each: the lane
    // code is element-wise, and its multiply-adds are `mul_add`, rounded once on every
    // instruction set (a libm call where the CPU has no FMA).
    let background = options.background;
    let tile_results: Vec<(usize, Vec<Pixel>)> = bins
        .par_iter()
        .enumerate()
        .map_init(TileScratch::default, |scratch, (t, list)| {
            let (tx, ty) = (t % tiles_x, t / tiles_x);
            let (x0, y0) = (tx * TILE, ty * TILE);
            let (x1, y1) = ((x0 + TILE).min(w), (y0 + TILE).min(h));
            let tile = Tile {
                x0,
                y0,
                x1,
                y1,
                ray,
                background,
            };
            let pixels = arch.dispatch(TileJob {
                tile: &tile,
                list,
                splats: &splats,
                scratch,
            });
            if k == 1 {
                return (t, pixels);
            }
            // Each k × k block of the tile is one output pixel.
            let tw = x1 - x0;
            let (ow, oh) = (tw / k, (y1 - y0) / k);
            let mut reduced = Vec::with_capacity(ow * oh);
            for oy in 0..oh {
                for ox in 0..ow {
                    let block = (0..k * k).map(|s| pixels[(oy * k + s / k) * tw + ox * k + s % k]);
                    reduced.push(reduce_block(block, k * k, &mut scratch.counts));
                }
            }
            (t, reduced)
        })
        .collect();
    let (w, h) = (w / k, h / k);
    let mut result = RenderOutput::blank(w as u32, h as u32);
    let tile = TILE / k;
    for (t, pixels) in tile_results {
        let (tx, ty) = (t % tiles_x, t / tiles_x);
        let mut it = pixels.into_iter();
        for y in ty * tile..((ty + 1) * tile).min(h) {
            for x in tx * tile..((tx + 1) * tile).min(w) {
                result.set(y * w + x, it.next().expect("one value per pixel"));
            }
        }
    }
    result
}

/// One screen tile: its pixel range `[x0, x1) × [y0, y1)` (image pixels), the camera's
/// (fx, fy, cx, cy) for surfel rays and the background colour.
struct Tile {
    x0: usize,
    y0: usize,
    x1: usize,
    y1: usize,
    ray: (f32, f32, f32, f32),
    background: [f32; 3],
}

/// [`composite_tile`] as a [`pulp::WithSimd`] operation: `with_simd` is compiled once per
/// instruction set, with the tile loop inlined into each.
struct TileJob<'a> {
    tile: &'a Tile,
    /// The tile's splats front to back, as [`Entry::at`].
    list: &'a [u32],
    splats: &'a Splats<'a>,
    scratch: &'a mut TileScratch,
}

impl pulp::WithSimd for TileJob<'_> {
    type Output = Vec<Pixel>;

    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, _simd: S) -> Vec<Pixel> {
        composite_tile(self.tile, self.list, self.splats, self.scratch)
    }
}

/// Per-worker buffers of [`composite_tile`], reused from tile to tile.
#[derive(Default)]
struct TileScratch {
    /// The current segment's splats, copied in depth order (sequential reads in the block
    /// loops).
    splats: Vec<Hot>,
    /// Their centres relative to the tile's corner, pixels.
    means: Vec<[f32; 2]>,
    /// Label counts of the supersampling reduction.
    counts: Vec<(u16, usize)>,
}

/// Splats a tile takes at a time: each segment's splats are culled against the blocks that
/// are not yet saturated, then every such block composites the ones that reach it. A tile
/// stops reading its list once all its blocks are saturated.
const SEGMENT: usize = 64;

/// Lane b: the pixel offset (x, y) of block b's top-left pixel in its tile.
const BLOCK_X: Lanes = lanes_of_blocks(true);
const BLOCK_Y: Lanes = lanes_of_blocks(false);

const fn lanes_of_blocks(x: bool) -> Lanes {
    let mut v = [0.0; TILE];
    let mut b = 0;
    while b < TILE {
        v[b] = (if x { b % BLOCKS } else { b / BLOCKS } * BLOCK) as f32;
        b += 1;
    }
    v
}

/// `max(a, b)` and `min(a, b)` as single instructions (`f32::max` and `f32::min` also handle
/// NaN, which costs two more per lane; no value here is NaN).
#[inline(always)]
fn max(a: f32, b: f32) -> f32 {
    if a > b { a } else { b }
}

#[inline(always)]
fn min(a: f32, b: f32) -> f32 {
    if a < b { a } else { b }
}

/// Which 4×4 blocks of a tile (lane 4·by + bx) 3DGS splat `s`, centred at `mean` relative to
/// the tile's corner, reaches with alpha ≥ 1/255 at some pixel, all 16 blocks at once as
/// lanes. The exponent is a concave quadratic, so over a block's pixel-centre box it peaks at
/// the splat's centre when that is inside, and otherwise on an edge that faces the centre (on
/// the segment from any other point to the centre the exponent only grows, and that segment
/// crosses such an edge), at that edge's own peak clamped to the edge. Both candidate edges
/// pass through the box point nearest the centre, so two evaluations cover every case.
/// Conservative by 1e−3 in log2 alpha (the per-pixel test decides exactly).
#[inline(always)]
fn ellipse_blocks(s: &Hot, mean: [f32; 2]) -> [bool; TILE] {
    let [ka, kb, kc] = s.k;
    let [vx, vy] = s.vertex;
    let floor = MIN_ALPHA.log2() - 1e-3 - s.log2_opacity;
    let [mx, my] = mean;
    let f = |dx: f32, dy: f32| ka.mul_add(dx, kb * dy).mul_add(dx, kc * dy * dy);
    let clamp = |v: f32, lo: f32, hi: f32| min(max(v, lo), hi);
    let mut hit = [false; TILE];
    for b in 0..TILE {
        let (xa, ya) = (BLOCK_X[b] - mx, BLOCK_Y[b] - my);
        let (xb, yb) = (xa + (BLOCK - 1) as f32, ya + (BLOCK - 1) as f32);
        // The box point nearest the centre, then the peak along its column and its row.
        let (xe, ye) = (clamp(0.0, xa, xb), clamp(0.0, ya, yb));
        let column = f(xe, clamp(vy * xe, ya, yb));
        let row = f(clamp(vx * ye, xa, xb), ye);
        hit[b] = max(column, row) >= floor;
    }
    hit
}

/// Which 4×4 blocks of the tile at image (x0, y0) splat `s`'s footprint box meets (lanes as
/// in [`ellipse_blocks`]).
#[inline(always)]
fn box_blocks(s: &Hot, x0: usize, y0: usize) -> [bool; TILE] {
    let [bx0, by0, bx1, by1] = s.bounds.map(i32::from);
    let mut hit = [false; TILE];
    for (b, h) in hit.iter_mut().enumerate() {
        let x = (x0 + (b % BLOCKS) * BLOCK) as i32;
        let y = (y0 + (b / BLOCKS) * BLOCK) as i32;
        let w = BLOCK as i32 - 1;
        *h = x <= bx1 && x + w >= bx0 && y <= by1 && y + w >= by0;
    }
    hit
}

/// Composites one tile: its splats (front to back) in segments of [`SEGMENT`]; each 4×4
/// block's 16 pixels are a [`BlockState`] that takes, in order, the splats of the segment
/// whose footprint reaches the block, until all 16 are saturated. Returns the tile's pixels
/// in row-major order.
#[inline(always)]
fn composite_tile(
    tile: &Tile,
    list: &[u32],
    splats: &Splats,
    scratch: &mut TileScratch,
) -> Vec<Pixel> {
    let Tile {
        x0,
        y0,
        x1,
        y1,
        ray,
        background,
    } = *tile;
    let (tw, th) = (x1 - x0, y1 - y0);
    // Blocks inside the image and not yet saturated (bit 4·by + bx).
    let mut live = (0..TILE)
        .filter(|b| (b % BLOCKS) * BLOCK < tw && (b / BLOCKS) * BLOCK < th)
        .fold(0u32, |m, b| m | (1 << b));
    let inside = live;
    let mut states = [BlockState::EMPTY; TILE];
    for segment in list.chunks(SEGMENT) {
        if live == 0 {
            break;
        }
        // One tight gather of the segment's splats (they are scattered in memory, so this is
        // where the cache misses are; independent loads overlap), then everything reads the
        // copy.
        scratch.splats.clear();
        scratch
            .splats
            .extend(segment.iter().map(|&at| *splats.hot(at)));
        // Their centres relative to the tile's corner.
        scratch.means.clear();
        scratch.means.extend(
            scratch
                .splats
                .iter()
                .map(|s| [s.mean[0] - x0 as f32, s.mean[1] - y0 as f32]),
        );
        // Per block, the segment's splats that reach it (bit j for splat j).
        let mut reach = [0u64; TILE];
        let open: [bool; TILE] = std::array::from_fn(|b| live >> b & 1 == 1);
        for (j, (s, &mean)) in scratch.splats.iter().zip(&scratch.means).enumerate() {
            let hit = if s.surfel {
                box_blocks(s, x0, y0)
            } else {
                ellipse_blocks(s, mean)
            };
            let bit = 1u64 << j;
            for b in 0..TILE {
                reach[b] |= if hit[b] & open[b] { bit } else { 0 };
            }
        }
        let mut blocks = live;
        while blocks != 0 {
            let b = blocks.trailing_zeros() as usize;
            blocks &= blocks - 1;
            // The block's pixels relative to the tile's corner.
            let mut block = BlockAt {
                px: (x0 + (b % BLOCKS) * BLOCK) as f32,
                py: (y0 + (b / BLOCKS) * BLOCK) as f32,
                x: LANE_X,
                y: LANE_Y,
                ray,
            };
            for i in 0..TILE {
                block.x[i] += BLOCK_X[b];
                block.y[i] += BLOCK_Y[b];
            }
            let (local, means) = (&scratch.splats, &scratch.means);
            // (Calls, not a closure: closures are not always inlined, and what is not inlined
            // is compiled without the instruction set this runs on.)
            let mut st = states[b];
            let mut todo = reach[b];
            let mut steps = 0u32;
            while todo != 0 {
                // Two splats at a time: both alphas (long dependency chains, independent of
                // the state) are computed before either is blended, so they overlap.
                let j1 = todo.trailing_zeros() as usize;
                todo &= todo - 1;
                let (a1, d1) = splat_lanes(&local[j1], means[j1], segment[j1], splats, &block);
                let s1 = &local[j1];
                if todo != 0 {
                    let j2 = todo.trailing_zeros() as usize;
                    todo &= todo - 1;
                    let (a2, d2) = splat_lanes(&local[j2], means[j2], segment[j2], splats, &block);
                    let s2 = &local[j2];
                    st.blend(&a1, &d1, &s1.color, s1.label);
                    st.blend(&a2, &d2, &s2.color, s2.label);
                } else {
                    st.blend(&a1, &d1, &s1.color, s1.label);
                }
                // Checked every fourth splat: a saturated lane takes nothing more, so a late
                // check changes only the work, never the result.
                steps += 1;
                if steps % 2 == 0 && st.saturated() {
                    live &= !(1 << b);
                    break;
                }
            }
            if live >> b & 1 == 1 && st.saturated() {
                live &= !(1 << b);
            }
            states[b] = st;
        }
    }
    let mut out = vec![([0.0; 3], 0.0, 0.0, 0.0, 0); tw * th];
    for b in (0..TILE).filter(|b| inside >> b & 1 == 1) {
        let st = &states[b];
        let (bx, by) = ((b % BLOCKS) * BLOCK, (b / BLOCKS) * BLOCK);
        for i in 0..TILE {
            let (x, y) = (bx + i % BLOCK, by + i / BLOCK);
            if x < tw && y < th {
                out[y * tw + x] = st.pixel(i, background);
            }
        }
    }
    out
}

/// The camera at `k ×` the resolution: same field of view and principal point in image terms
/// (the camera itself for k = 1).
pub(crate) fn scaled(camera: &CameraFrame, k: u32) -> CameraFrame {
    if k <= 1 {
        return camera.clone();
    }
    let f = k as f64;
    let mut c = camera.clone();
    c.width *= k;
    c.height *= k;
    c.intrinsics.fx *= f;
    c.intrinsics.fy *= f;
    // Pixel centres at integers: pixel u's area [u − ½, u + ½] maps to k sub-pixels.
    c.intrinsics.cx = (camera.intrinsics.cx + 0.5) * f - 0.5;
    c.intrinsics.cy = (camera.intrinsics.cy + 0.5) * f - 0.5;
    c
}

/// `big` (rendered at `k ×`) area-averaged down to `width × height`; `big` itself for k = 1.
pub(crate) fn downsample(big: RenderOutput, k: usize, width: u32, height: u32) -> RenderOutput {
    if k <= 1 {
        return big;
    }
    let (w, h) = (width as usize, height as usize);
    let bw = big.width as usize;
    let mut out = RenderOutput::blank(width, height);
    let mut counts = Vec::new();
    for y in 0..h {
        for x in 0..w {
            let block = (0..k * k).map(|s| {
                let j = (y * k + s / k) * bw + x * k + s % k;
                (
                    big.color[j],
                    big.alpha[j],
                    big.depth_expected[j],
                    big.depth_median[j],
                    big.labels[j],
                )
            });
            out.set(y * w + x, reduce_block(block, k * k, &mut counts));
        }
    }
    out
}

/// One output pixel from the `n` sub-pixels of its block (row-major): mean colour and alpha,
/// alpha-weighted expected depth, the mean median depth when a majority of sub-pixels has one
/// (else 0), the majority label (ties to the larger). `counts` is scratch.
#[inline]
fn reduce_block(
    block: impl Iterator<Item = Pixel>,
    n: usize,
    counts: &mut Vec<(u16, usize)>,
) -> Pixel {
    counts.clear();
    let nf = n as f32;
    let mut color = [0.0f32; 3];
    let (mut de, mut dm, mut dm_n, mut a) = (0.0f32, 0.0f32, 0usize, 0.0f32);
    for (c, alpha, expected, median, label) in block {
        for (acc, v) in color.iter_mut().zip(c) {
            *acc += v / nf;
        }
        a += alpha;
        de += expected * alpha;
        if median > 0.0 {
            dm += median;
            dm_n += 1;
        }
        match counts.iter_mut().find(|(l, _)| *l == label) {
            Some(e) => e.1 += 1,
            None => counts.push((label, 1)),
        }
    }
    (
        color,
        a / nf,
        if a > 0.0 { de / a } else { 0.0 },
        // A sub-pixel majority decides whether the pixel has a median depth.
        if 2 * dm_n >= n { dm / dm_n as f32 } else { 0.0 },
        counts
            .iter()
            .max_by_key(|(l, c)| (*c, *l))
            .map_or(0, |e| e.0),
    )
}

/// One interface for every splat backend (the CPU reference here, [`crate::gpu::WgpuRenderer`]),
/// so callers and parity tests do not care which one runs.
pub trait Renderer: Send + Sync {
    /// Renders `cloud` (world frame) from every camera (`T_world_camera`); one output per
    /// camera at the camera's resolution.
    fn render(
        &self,
        cloud: &GaussianCloud,
        cameras: &[CameraFrame],
        options: &RenderOptions,
    ) -> Result<Vec<RenderOutput>, SplatError>;

    /// The backend in words (for logs and benchmark reports).
    fn describe(&self) -> String;
}

/// The CPU reference renderer (see the module docs).
#[derive(Debug, Clone, Copy, Default)]
pub struct CpuRenderer;

impl Renderer for CpuRenderer {
    fn render(
        &self,
        cloud: &GaussianCloud,
        cameras: &[CameraFrame],
        options: &RenderOptions,
    ) -> Result<Vec<RenderOutput>, SplatError> {
        Ok(render(cloud, cameras, options))
    }

    fn describe(&self) -> String {
        format!("cpu ({} threads)", rayon::current_num_threads())
    }
}

/// Which renderer runs: the CPU reference, wgpu on whatever adapter it finds (a GPU, or a CPU
/// Vulkan driver such as lavapipe), or `Auto`: wgpu on a real GPU, else the CPU reference.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Backend {
    /// The CPU reference renderer.
    Cpu,
    /// The wgpu renderer on the first adapter (an error when there is none).
    Wgpu,
    /// wgpu when a GPU adapter exists, otherwise the CPU renderer (the reason is logged).
    #[default]
    Auto,
}

impl std::str::FromStr for Backend {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s.to_ascii_lowercase().as_str() {
            "cpu" => Ok(Self::Cpu),
            "wgpu" | "gpu" => Ok(Self::Wgpu),
            "auto" => Ok(Self::Auto),
            other => Err(format!(
                "unknown render backend {other:?} (cpu, wgpu or auto)"
            )),
        }
    }
}

/// Opens the renderer for `backend`. Returns it and, for `Auto` falling back to the CPU, the
/// reason (also logged with `log::warn!`).
pub fn open(backend: Backend) -> Result<(Box<dyn Renderer>, Option<String>), SplatError> {
    match backend {
        Backend::Cpu => Ok((Box::new(CpuRenderer), None)),
        Backend::Wgpu => Ok((Box::new(crate::gpu::WgpuRenderer::new()?), None)),
        Backend::Auto => {
            let reason = match crate::gpu::WgpuRenderer::new() {
                Ok(r) if !r.is_cpu_adapter() => return Ok((Box::new(r), None)),
                Ok(r) => format!(
                    "only a CPU adapter ({}); the CPU reference renderer is faster there",
                    r.adapter()
                ),
                Err(e) => e.to_string(),
            };
            let reason = format!("rendering on the CPU: {reason}");
            log::warn!("{reason}");
            Ok((Box::new(CpuRenderer), Some(reason)))
        }
    }
}

/// Renders `cloud` from every camera (world-frame cloud, `T_world_camera` cameras) on the CPU.
pub fn render(
    cloud: &GaussianCloud,
    cameras: &[CameraFrame],
    options: &RenderOptions,
) -> Vec<RenderOutput> {
    let prepared = prepare(cloud);
    let k = options.supersample.max(1);
    let big: Vec<CameraFrame> = cameras.iter().map(|c| scaled(c, k)).collect();
    // All views projected in one pass over the cloud, then composited in parallel (and
    // each view's tiles in parallel too).
    project_sorted(cloud, &prepared, &big, options)
        .par_iter()
        .zip(&big)
        .map(|(sorted, camera)| composite(sorted, camera, options, k as usize))
        .collect()
}

/// Gaussians that stay put across many renders (a scene's background while its objects and
/// robot move): each camera's projection and depth order are computed once and reused, and
/// [`render_layered`] merges them with the moving Gaussians' — the same images as rendering
/// the concatenated cloud (static first), at a fraction of the projection cost.
pub struct StaticLayer {
    cloud: GaussianCloud,
    prepared: Vec<Prepared>,
    cache: std::sync::Mutex<Vec<(CameraFrame, SortedSplats)>>,
}

/// A camera's front-to-back projected splats, shared between renders.
type SortedSplats = std::sync::Arc<Sorted>;

impl StaticLayer {
    /// A layer of `cloud` (world frame). The cache keeps the last `8` cameras.
    pub fn new(cloud: GaussianCloud) -> Self {
        let prepared = prepare(&cloud);
        Self {
            cloud,
            prepared,
            cache: std::sync::Mutex::new(Vec::new()),
        }
    }

    /// Gaussians in the layer.
    pub fn len(&self) -> usize {
        self.cloud.len()
    }

    /// Whether the layer is empty.
    pub fn is_empty(&self) -> bool {
        self.cloud.is_empty()
    }

    fn projected(&self, camera: &CameraFrame, options: &RenderOptions) -> SortedSplats {
        if let Some((_, p)) = self
            .cache
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .iter()
            .find(|(c, _)| c == camera)
        {
            return p.clone();
        }
        let p = std::sync::Arc::new(
            project_sorted(
                &self.cloud,
                &self.prepared,
                std::slice::from_ref(camera),
                options,
            )
            .pop()
            .expect("one projection per camera"),
        );
        let mut cache = self.cache.lock().unwrap_or_else(|e| e.into_inner());
        if cache.len() >= 8 {
            cache.remove(0);
        }
        cache.push((camera.clone(), p.clone()));
        p
    }
}

/// Renders `layer` and `moving` together (as if `moving` were appended to the layer's cloud)
/// from every camera; same outputs as [`render`] of the concatenation. `moving` must have the
/// layer's SH degree and kind.
pub fn render_layered(
    layer: &StaticLayer,
    moving: &GaussianCloud,
    cameras: &[CameraFrame],
    options: &RenderOptions,
) -> Vec<RenderOutput> {
    let prepared = prepare(moving);
    let k = options.supersample.max(1);
    let big: Vec<CameraFrame> = cameras.iter().map(|c| scaled(c, k)).collect();
    project_sorted(moving, &prepared, &big, options)
        .par_iter()
        .zip(&big)
        .map(|(dynamic, camera)| {
            let fixed = layer.projected(camera, options);
            let merged = Sorted::merge(&fixed, dynamic);
            composite(&merged, camera, options, k as usize)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cloud::SplatKind;
    use drema_core::camera::PinholeIntrinsics;
    use drema_core::geometry::Pose;
    use nalgebra::UnitQuaternion;
    use nalgebra::{Isometry3, Translation3};

    /// A camera at the origin looking along +z (world = optical frame).
    fn camera(w: u32, h: u32, cx: f64, cy: f64) -> CameraFrame {
        CameraFrame {
            name: "c".into(),
            t_world_camera: Pose::identity(),
            intrinsics: PinholeIntrinsics::new(100.0, 100.0, cx, cy),
            width: w,
            height: h,
        }
    }

    fn dc(c: [f32; 3]) -> [f32; 3] {
        c.map(|v| (v - 0.5) / 0.282_094_8)
    }

    fn logit(p: f32) -> f32 {
        (p / (1.0 - p)).ln()
    }

    #[test]
    fn a_static_layer_plus_moving_gaussians_renders_exactly_like_the_whole_cloud() {
        let all = crate::bench::random_scene(6000, 3);
        let split = 4000;
        let part = |range: std::ops::Range<usize>| {
            let mut c = GaussianCloud::new(all.kind, all.sh_degree);
            for i in range {
                c.push(
                    all.means[i],
                    all.log_scales[i],
                    all.rotations[i],
                    all.opacity_logits[i],
                    all.sh_of(i),
                    all.labels.as_ref().map(|l| l[i]),
                );
            }
            c
        };
        let layer = StaticLayer::new(part(0..split));
        let moving = part(split..all.len());
        let cameras = crate::bench::cameras(32);
        let options = RenderOptions {
            supersample: 2,
            ..RenderOptions::default()
        };
        let whole = render(&all, &cameras, &options);
        // Twice: the second call takes the layer's projections from its cache.
        for _ in 0..2 {
            let layered = render_layered(&layer, &moving, &cameras, &options);
            for (a, b) in whole.iter().zip(&layered) {
                assert_eq!(a.color, b.color);
                assert_eq!(a.alpha, b.alpha);
                assert_eq!(a.depth_expected, b.depth_expected);
                assert_eq!(a.depth_median, b.depth_median);
                assert_eq!(a.labels, b.labels);
            }
        }
    }

    #[test]
    fn the_lane_exponential_is_within_3_ulp_of_the_exact_value() {
        // 3.2M arguments over [−32, 0]; `black_box` keeps LLVM 22's loop vectorizer (which
        // crashes on this test loop at opt-level 2) away from the f64 reference loop.
        let mut worst = 0.0f64;
        for k in 0..200_000 {
            let x0 = -(k as f32) * 31.9 / 200_000.0;
            let mut x = [0.0; TILE];
            for (i, v) in x.iter_mut().enumerate() {
                *v = x0 - i as f32 * 1e-6;
            }
            let got = std::hint::black_box(exp2_lanes(&x));
            for i in 0..TILE {
                let want = std::hint::black_box(x[i] as f64).exp2();
                worst = worst.max(((got[i] as f64) - want).abs() / want);
            }
        }
        assert!(worst < 3.0 * f32::EPSILON as f64, "relative error {worst}");
        // Far below the floor: clamped at 2^−32, never a denormal, infinity or NaN.
        let tiny = exp2_lanes(&[-1000.0; TILE]);
        let floor = (EXP2_FLOOR as f64).exp2();
        assert!(
            tiny.iter()
                .all(|&v| ((v as f64) - floor).abs() < 3e-7 * floor)
        );
    }

    #[test]
    fn every_instruction_set_gives_the_same_bits_and_tiles_reduce_supersampling_exactly() {
        let cloud = crate::bench::random_scene(20_000, 3);
        let cameras = crate::bench::cameras(96);
        let options = RenderOptions::default();
        let prepared = prepare(&cloud);
        let bits = |o: &RenderOutput| {
            let mut v: Vec<u32> = o.color.iter().flatten().map(|c| c.to_bits()).collect();
            v.extend(o.alpha.iter().map(|a| a.to_bits()));
            v.extend(o.depth_expected.iter().map(|a| a.to_bits()));
            v.extend(o.depth_median.iter().map(|a| a.to_bits()));
            v.extend(o.labels.iter().map(|&l| l as u32));
            v
        };
        // The whole pipeline, projection and compositing, on each instruction set.
        let wide_views = project_sorted(&cloud, &prepared, &cameras, &options);
        let scalar_views =
            crate::project::project_with(pulp::Arch::Scalar, &cloud, &prepared, &cameras, &options)
                .sort();
        for ((camera, sorted), scalar_sorted) in cameras.iter().zip(&wide_views).zip(&scalar_views)
        {
            let wide = composite_with(pulp::Arch::new(), sorted, camera, &options, 1);
            let scalar = composite_with(pulp::Arch::Scalar, scalar_sorted, camera, &options, 1);
            assert!(
                wide.alpha.iter().any(|&a| a > 0.5),
                "the view sees the scene"
            );
            assert!(
                bits(&wide) == bits(&scalar),
                "{:?} differs from the baseline",
                pulp::Arch::new()
            );
            // Supersampling reduced inside the tiles is downsampling the full image.
            for k in [2, 4] {
                let big = scaled(camera, k);
                let sorted =
                    project_sorted(&cloud, &prepared, std::slice::from_ref(&big), &options)
                        .remove(0);
                let fused = composite(&sorted, &big, &options, k as usize);
                let full = downsample(
                    composite(&sorted, &big, &options, 1),
                    k as usize,
                    camera.width,
                    camera.height,
                );
                assert_eq!((fused.width, fused.height), (camera.width, camera.height));
                assert!(bits(&fused) == bits(&full), "k = {k}");
            }
        }
    }

    #[test]
    fn block_culling_keeps_every_pixel_a_splat_reaches() {
        // Seeded random splats (elongated, rotated, any opacity) around one tile: every pixel
        // whose alpha reaches 1/255 must be in a block `ellipse_blocks` keeps, and it should
        // drop most of the others.
        let mut state = 0x9E37_79B9_7F4A_7C15u64;
        let mut next = move || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 40) as f32 / (1u64 << 24) as f32
        };
        let (x0, y0) = (32usize, 48usize);
        let (mut kept, mut needed, mut total) = (0u32, 0u32, 0u32);
        for _ in 0..5000 {
            let (sx, sy) = (0.3 + 6.0 * next(), 0.3 + 6.0 * next());
            let t = 3.0 * next();
            let (c, s_) = (t.cos(), t.sin());
            // Σ = R diag(sx², sy²) Rᵀ, conic = Σ⁻¹.
            let (xx, xy, yy) = (
                c * c * sx * sx + s_ * s_ * sy * sy,
                c * s_ * (sx * sx - sy * sy),
                s_ * s_ * sx * sx + c * c * sy * sy,
            );
            let det = xx * yy - xy * xy;
            let opacity = 0.005 + 0.99 * next();
            let h = Hot::new(
                [
                    x0 as f32 - 12.0 + 40.0 * next(),
                    y0 as f32 - 12.0 + 40.0 * next(),
                ],
                [yy / det, -xy / det, xx / det],
                [40.0, 40.0],
                1.0,
                opacity,
                opacity.log2(),
                [1.0; 3],
                0,
                false,
            );
            let mean = [h.mean[0] - x0 as f32, h.mean[1] - y0 as f32];
            for (b, &keep) in ellipse_blocks(&h, mean).iter().enumerate() {
                // The block's pixels, relative to the tile's corner as `mean` is.
                let x = LANE_X.map(|v| v + BLOCK_X[b]);
                let y = LANE_Y.map(|v| v + BLOCK_Y[b]);
                let reached = ewa_lanes(&h, mean, &x, &y).iter().any(|&a| a >= MIN_ALPHA);
                assert!(keep || !reached, "{h:?}: block {b} dropped");
                total += 1;
                kept += keep as u32;
                needed += reached as u32;
            }
        }
        assert!(needed > 1000, "the test splats reach the tile");
        assert!(
            kept < needed + needed / 10,
            "culling keeps {kept} blocks for {needed} reached (of {total})"
        );
    }

    #[test]
    fn a_single_gaussian_has_its_colour_opacity_and_depth_at_its_centre() {
        let mut cloud = GaussianCloud::new(SplatKind::Gaussian3d, 0);
        cloud.push(
            [0.0, 0.0, 2.0],
            [(0.05f32).ln(); 3],
            [0.0, 0.0, 0.0, 1.0],
            logit(0.8),
            &[dc([0.9, 0.2, 0.1])],
            Some(7),
        );
        // An off-centre principal point: the optical axis hits pixel (20, 12).
        let out = &render(
            &cloud,
            &[camera(64, 48, 20.0, 12.0)],
            &RenderOptions::native(),
        )[0];
        let i = 12 * 64 + 20;
        assert!((out.alpha[i] - 0.8).abs() < 1e-3, "alpha {}", out.alpha[i]);
        for (c, want) in out.color[i].iter().zip([0.9, 0.2, 0.1]) {
            assert!((c - want * 0.8).abs() < 2e-3, "{:?}", out.color[i]);
        }
        assert!(
            (out.depth_expected[i] - 2.0).abs() < 1e-6 && (out.depth_median[i] - 2.0).abs() < 1e-6
        );
        assert_eq!(out.labels[i], 7);
        // Its brightest pixel is the one on the axis, and it falls off as a Gaussian:
        // σ = 0.05 m at 2 m is 2.5 px, so 2.5 px away alpha is 0.8·e^{−½}.
        let ring = out.alpha[12 * 64 + 20 + 5];
        let sigma2 = 2.5f32 * 2.5 + 0.3;
        assert!(
            (ring - 0.8 * (-0.5 * 25.0 / sigma2).exp()).abs() < 2e-3,
            "{ring}"
        );
        assert_eq!(out.labels[0], 0);
        assert_eq!(out.alpha[0], 0.0);
    }

    #[test]
    fn the_footprint_ends_exactly_where_alpha_falls_below_one_in_255() {
        // At 2 m with f = 100 px, 0.02 m is 1 px; dilation adds 0.3 px². An elongated splat
        // (σx = 4 px) and a round one of σ = 3.95 px dilated, whose 1/255 contour (3.33σ =
        // 13.1 px) lies beyond its 3σ square (11.9 → 12 px).
        let round = (15.3f32).sqrt() * 0.02;
        for (sx, sy) in [(0.08f32, 0.02f32), (round, round)] {
            for opacity in [0.99f32, 0.1] {
                let mut cloud = GaussianCloud::new(SplatKind::Gaussian3d, 0);
                cloud.push(
                    [0.0, 0.0, 2.0],
                    [sx.ln(), sy.ln(), (0.02f32).ln()],
                    [0.0, 0.0, 0.0, 1.0],
                    logit(opacity),
                    &[dc([1.0, 1.0, 1.0])],
                    None,
                );
                let out = &render(
                    &cloud,
                    &[camera(64, 32, 32.0, 16.0)],
                    &RenderOptions::native(),
                )[0];
                let var_x = (sx / 0.02).powi(2) + 0.3;
                let var_y = (sy / 0.02).powi(2) + 0.3;
                for y in 0..32 {
                    for x in 0..64 {
                        let (dx, dy) = (x as f32 - 32.0, y as f32 - 16.0);
                        let want = opacity * (-0.5 * (dx * dx / var_x + dy * dy / var_y)).exp();
                        let got = out.alpha[y * 64 + x];
                        if want >= 1.0 / 255.0 + 1e-5 {
                            assert!((got - want).abs() < 1e-4, "({x}, {y}): {got} vs {want}");
                        } else if want < 1.0 / 255.0 - 1e-5 {
                            assert_eq!(got, 0.0, "({x}, {y}) should be empty: {want}");
                        }
                    }
                }
                if opacity > 0.5 {
                    // 13 px out along x and y: inside the 1/255 contour, outside 3σ.
                    assert!(out.alpha[16 * 64 + 32 + 13] > 0.0);
                }
            }
        }
    }

    #[test]
    fn nearer_gaussians_cover_farther_ones_and_compositing_stops_when_saturated() {
        let mut cloud = GaussianCloud::new(SplatKind::Gaussian3d, 0);
        // Pushed far first, so order comes from depth, not from the array.
        cloud.push(
            [0.0, 0.0, 3.0],
            [(0.2f32).ln(); 3],
            [0.0, 0.0, 0.0, 1.0],
            logit(0.9),
            &[dc([0.0, 0.0, 1.0])],
            Some(2),
        );
        cloud.push(
            [0.0, 0.0, 1.0],
            [(0.1f32).ln(); 3],
            [0.0, 0.0, 0.0, 1.0],
            logit(0.9),
            &[dc([1.0, 0.0, 0.0])],
            Some(1),
        );
        let out = &render(
            &cloud,
            &[camera(32, 32, 16.0, 16.0)],
            &RenderOptions::native(),
        )[0];
        let i = 16 * 32 + 16;
        // 0.9 red in front, then 0.9 of the remaining 0.1 blue.
        assert!(
            (out.color[i][0] - 0.9).abs() < 2e-3 && (out.color[i][2] - 0.09).abs() < 2e-3,
            "{:?}",
            out.color[i]
        );
        assert!((out.alpha[i] - 0.99).abs() < 1e-3);
        assert_eq!(out.labels[i], 1);
        assert!((out.depth_median[i] - 1.0).abs() < 1e-6);
        // Saturation: 10 opaque layers in front; whatever lies behind them is never reached.
        let mut wall = GaussianCloud::new(SplatKind::Gaussian3d, 0);
        for k in 0..10 {
            wall.push(
                [0.0, 0.0, 1.0 + 0.01 * k as f32],
                [(0.3f32).ln(); 3],
                [0.0, 0.0, 0.0, 1.0],
                logit(0.99),
                &[dc([0.5; 3])],
                None,
            );
        }
        let before = render(&wall, &[camera(8, 8, 4.0, 4.0)], &RenderOptions::native())[0].clone();
        wall.push(
            [0.0, 0.0, 2.0],
            [(0.3f32).ln(); 3],
            [0.0, 0.0, 0.0, 1.0],
            logit(0.99),
            &[dc([1.0, 1.0, 1.0])],
            Some(9),
        );
        let after = &render(&wall, &[camera(8, 8, 4.0, 4.0)], &RenderOptions::native())[0];
        assert_eq!(before.color, after.color);
        assert!(after.labels.iter().all(|l| *l != 9));
    }

    #[test]
    fn nothing_to_draw_gives_the_background() {
        // An empty cloud, and one whose only Gaussian is behind the camera: background colour,
        // alpha 0, no depth, label 0 — natively, supersampled, and through a static layer.
        let background = [0.2, 0.4, 0.6];
        let mut behind = GaussianCloud::new(SplatKind::Gaussian3d, 0);
        behind.push(
            [0.0, 0.0, -1.0],
            [(0.05f32).ln(); 3],
            [0.0, 0.0, 0.0, 1.0],
            logit(0.9),
            &[dc([1.0, 0.0, 0.0])],
            Some(3),
        );
        let empty = GaussianCloud::new(SplatKind::Gaussian3d, 0);
        let cam = camera(40, 24, 20.0, 12.0);
        for supersample in [1, 4] {
            let options = RenderOptions {
                supersample,
                background,
                ..RenderOptions::native()
            };
            let layer = StaticLayer::new(empty.clone());
            let outs = [
                render(&empty, std::slice::from_ref(&cam), &options).remove(0),
                render(&behind, std::slice::from_ref(&cam), &options).remove(0),
                render_layered(&layer, &behind, std::slice::from_ref(&cam), &options).remove(0),
            ];
            for out in &outs {
                assert_eq!((out.width, out.height), (40, 24));
                for i in 0..40 * 24 {
                    // (Up to the rounding of averaging 16 sub-pixels at 4×.)
                    let c = out.color[i];
                    assert!(
                        (0..3).all(|k| (c[k] - background[k]).abs() < 1e-6),
                        "{supersample}×, pixel {i}: {c:?}"
                    );
                    assert_eq!(out.alpha[i], 0.0);
                    assert_eq!(out.depth_expected[i], 0.0);
                    assert_eq!(out.depth_median[i], 0.0);
                    assert_eq!(out.labels[i], 0);
                }
            }
        }
    }

    #[test]
    fn a_distorted_camera_draws_a_gaussian_where_its_lens_puts_the_centre() {
        // A small opaque Gaussian far off-axis, seen through strong barrel distortion: its
        // image lies 2.5 px inside the pinhole position, natively and 4× supersampled.
        let centre = [0.4f32, -0.25, 1.0];
        let mut cloud = GaussianCloud::new(SplatKind::Gaussian3d, 0);
        cloud.push(
            centre,
            [(0.004f32).ln(); 3],
            [0.0, 0.0, 0.0, 1.0],
            logit(0.9),
            &[dc([1.0, 1.0, 1.0])],
            None,
        );
        let mut cam = camera(128, 96, 64.0, 48.0);
        cam.intrinsics.distortion =
            drema_core::camera::Distortion::PlumbBob([-0.3, 0.1, 0.0, 0.0, 0.0]);
        let p = nalgebra::Point3::new(centre[0] as f64, centre[1] as f64, centre[2] as f64);
        let lens = cam.intrinsics.project(&p).expect("in front");
        let pinhole = (64.0 + 100.0 * 0.4, 48.0 - 100.0 * 0.25);
        assert!(
            (lens.x - pinhole.0).abs() > 2.0,
            "the lens moves the centre"
        );
        for supersample in [1, 4] {
            let options = RenderOptions {
                supersample,
                ..RenderOptions::native()
            };
            let out = &render(&cloud, std::slice::from_ref(&cam), &options)[0];
            let (mut w, mut x, mut y) = (0.0, 0.0, 0.0);
            for (i, &a) in out.alpha.iter().enumerate() {
                let a = a as f64;
                w += a;
                x += a * (i % 128) as f64;
                y += a * (i / 128) as f64;
            }
            assert!(w > 0.5, "the Gaussian is drawn ({supersample}×)");
            let (x, y) = (x / w, y / w);
            assert!(
                (x - lens.x).abs() < 0.3 && (y - lens.y).abs() < 0.3,
                "{supersample}×: drawn at ({x:.2}, {y:.2}), the lens puts it at {lens}"
            );
        }
    }

    #[test]
    fn the_near_plane_is_configurable() {
        let mut cloud = GaussianCloud::new(SplatKind::Gaussian3d, 0);
        cloud.push(
            [0.0, 0.0, 0.05],
            [(0.01f32).ln(); 3],
            [0.0, 0.0, 0.0, 1.0],
            logit(0.9),
            &[dc([1.0; 3])],
            None,
        );
        let near_default = &render(
            &cloud,
            &[camera(16, 16, 8.0, 8.0)],
            &RenderOptions::native(),
        )[0];
        assert!(
            near_default.alpha[8 * 16 + 8] > 0.5,
            "a Gaussian 5 cm away is drawn by default"
        );
        let far_near = RenderOptions {
            near: 0.2,
            ..Default::default()
        };
        assert_eq!(
            render(&cloud, &[camera(16, 16, 8.0, 8.0)], &far_near)[0].alpha[8 * 16 + 8],
            0.0
        );
    }

    #[test]
    fn supersampling_preserves_colour_and_background() {
        let mut cloud = GaussianCloud::new(SplatKind::Gaussian3d, 0);
        cloud.push(
            [0.0, 0.0, 2.0],
            [(0.08f32).ln(); 3],
            [0.0, 0.0, 0.0, 1.0],
            logit(0.99),
            &[dc([0.2, 0.6, 0.4])],
            Some(3),
        );
        let options = RenderOptions {
            supersample: 4,
            background: [1.0, 1.0, 1.0],
            ..Default::default()
        };
        let out = &render(&cloud, &[camera(32, 32, 16.0, 16.0)], &options)[0];
        assert_eq!((out.width, out.height), (32, 32));
        let c = out.color[16 * 32 + 16];
        assert!((c[1] - (0.6 * 0.99 + 0.01)).abs() < 0.03, "{c:?}");
        assert_eq!(out.color[0], [1.0, 1.0, 1.0]);
        assert_eq!(out.labels[16 * 32 + 16], 3);
    }

    #[test]
    fn rotating_the_cloud_equals_moving_the_camera_the_other_way() {
        // A degree-3 cloud with strong view-dependent colour, seen from a camera at −z.
        let mut cloud = GaussianCloud::new(SplatKind::Gaussian3d, 3);
        for i in 0..60 {
            let f = i as f32;
            let sh: Vec<[f32; 3]> = (0..16)
                .map(|k| {
                    if k == 0 {
                        dc([0.5, 0.5, 0.5])
                    } else {
                        [
                            (f * 0.7 + k as f32).sin() * 0.4,
                            (f * 1.3 - k as f32).cos() * 0.4,
                            ((f + k as f32) * 0.37).sin() * 0.4,
                        ]
                    }
                })
                .collect();
            let q = [(f * 0.3).sin(), (f * 0.5).cos(), (f * 0.7).sin(), 1.5];
            let n = q.iter().map(|v| v * v).sum::<f32>().sqrt();
            cloud.push(
                [
                    (f * 0.61).sin() * 0.3,
                    (f * 0.37).cos() * 0.3,
                    (f * 0.83).sin() * 0.3,
                ],
                [-2.5 - 0.02 * f, -2.8, -3.0],
                q.map(|v| v / n),
                1.0,
                &sh,
                None,
            );
        }
        let cam = CameraFrame {
            name: "c".into(),
            t_world_camera: Isometry3::from_parts(
                Translation3::new(0.2, -0.1, -1.5),
                UnitQuaternion::from_euler_angles(0.05, 0.1, 0.0),
            ),
            intrinsics: PinholeIntrinsics::new(120.0, 120.0, 40.0, 30.0),
            width: 80,
            height: 60,
        };
        let t = Isometry3::from_parts(
            Translation3::new(0.3, 0.1, -0.2),
            UnitQuaternion::from_euler_angles(0.4, -0.7, 1.2),
        );
        let mut moved = cloud.clone();
        moved.transform(&t, None);
        let mut moved_cam = cam.clone();
        moved_cam.t_world_camera = t * cam.t_world_camera;
        let a = &render(&moved, &[moved_cam], &RenderOptions::native())[0];
        let b = &render(&cloud, std::slice::from_ref(&cam), &RenderOptions::native())[0];
        let mse: f64 = a
            .color
            .iter()
            .zip(&b.color)
            .flat_map(|(x, y)| (0..3).map(move |c| ((x[c] - y[c]) as f64).powi(2)))
            .sum::<f64>()
            / (3 * a.color.len()) as f64;
        let psnr = -10.0 * mse.log10();
        assert!(psnr > 50.0, "PSNR {psnr} dB");
        // …and view-dependent colour was there to get wrong: without the SH rotation it differs.
        let mut unrotated = cloud.clone();
        unrotated.transform(&t, None);
        unrotated.sh = cloud.sh.clone();
        let mut moved_cam = cam.clone();
        moved_cam.t_world_camera = t * cam.t_world_camera;
        let c = &render(&unrotated, &[moved_cam], &RenderOptions::native())[0];
        let mse_wrong: f64 = c
            .color
            .iter()
            .zip(&b.color)
            .flat_map(|(x, y)| (0..3).map(move |k| ((x[k] - y[k]) as f64).powi(2)))
            .sum::<f64>()
            / (3 * c.color.len()) as f64;
        assert!(
            -10.0 * mse_wrong.log10() < psnr - 15.0,
            "view dependence too weak to test: {} dB",
            -10.0 * mse_wrong.log10()
        );
    }

    #[test]
    fn surfels_are_rendered_by_ray_plane_intersection() {
        let s = (0.05f32).ln();
        // Facing the camera at 2 m, σ = 0.05 m: 5 px right of the centre the ray meets the
        // plane 0.1 m = 2σ out, so alpha = 0.8·e^{−2} (no screen dilation as with EWA).
        let mut facing = GaussianCloud::new(SplatKind::Surfel2d, 0);
        facing.push(
            [0.0, 0.0, 2.0],
            [s, s, 0.0],
            [0.0, 0.0, 0.0, 1.0],
            logit(0.8),
            &[dc([1.0; 3])],
            Some(4),
        );
        let out = &render(
            &facing,
            &[camera(64, 48, 32.0, 24.0)],
            &RenderOptions::native(),
        )[0];
        assert!((out.alpha[24 * 64 + 32] - 0.8).abs() < 1e-3);
        assert!(
            (out.alpha[24 * 64 + 37] - 0.8 * (-2.0f32).exp()).abs() < 1e-3,
            "{}",
            out.alpha[24 * 64 + 37]
        );
        assert_eq!(out.labels[24 * 64 + 32], 4);
        // Tilted 45° about x: depth is where each ray meets the plane, not the centre's.
        let h = std::f32::consts::FRAC_PI_8;
        let mut tilted = GaussianCloud::new(SplatKind::Surfel2d, 0);
        tilted.push(
            [0.0, 0.0, 2.0],
            [s, s, 0.0],
            [h.sin(), 0.0, 0.0, h.cos()],
            logit(0.8),
            &[dc([1.0; 3])],
            None,
        );
        let out = &render(
            &tilted,
            &[camera(64, 48, 32.0, 24.0)],
            &RenderOptions::native(),
        )[0];
        // The plane's normal is (0, −sin 45°, cos 45°): the ray (0, 0.02, 1) meets it at
        // t = 2 / (1 − 0.02) m.
        let d = out.depth_expected[26 * 64 + 32];
        assert!((d - 2.0 / 0.98).abs() < 1e-4, "depth {d}");
        let d_up = out.depth_expected[22 * 64 + 32];
        assert!((d_up - 2.0 / 1.02).abs() < 1e-4, "depth {d_up}");
        // Edge-on: only 2DGS's low-pass filter draws it, about a pixel wide.
        let q = std::f32::consts::FRAC_1_SQRT_2;
        let mut edge = GaussianCloud::new(SplatKind::Surfel2d, 0);
        edge.push(
            [0.0, 0.0, 2.0],
            [s, s, 0.0],
            [0.0, q, 0.0, q],
            logit(0.8),
            &[dc([1.0; 3])],
            None,
        );
        let out = &render(
            &edge,
            &[camera(64, 48, 32.0, 24.0)],
            &RenderOptions::native(),
        )[0];
        assert!((out.alpha[24 * 64 + 32] - 0.8).abs() < 1e-3);
        assert!(
            out.alpha[24 * 64 + 29] < 0.01,
            "{}",
            out.alpha[24 * 64 + 29]
        );
    }
}
