//! The CPU renderer's compositing: each 16×16 tile's depth-ordered splats composited front to
//! back, a 4×4 block's 16 pixels as SIMD lanes (3DGS EWA and 2DGS ray–surfel), with early stop.

use drema_core::camera::CameraFrame;
use nalgebra::Vector3;
use rayon::prelude::*;

use super::api::*;
use super::project::*;
use super::supersample::*;

/// Compositing state of one 4×4 pixel block, a lane per pixel. All updates are element-wise
/// over the 16 lanes, with no branches, so the compiler turns them into one to four vector
/// instructions each (AVX-512, AVX2 or SSE2: see [`composite`]); every lane computes exactly
/// what a scalar loop over the pixel would, in the same order, so the result does not depend
/// on the width.
#[derive(Clone, Copy)]
pub(super) struct BlockState {
    /// Transmittance, stored negated (−T) once the lane is saturated: the sign is the flag.
    pub(super) trans: Lanes,
    pub(super) color: [Lanes; 3],
    pub(super) depth_sum: Lanes,
    pub(super) median: Lanes,
    pub(super) best: Lanes,
    pub(super) label: [u32; TILE],
}

impl BlockState {
    pub(super) const EMPTY: Self = Self {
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
    pub(super) fn blend(&mut self, alpha: &Lanes, depth: &Lanes, color: &[f32; 3], label: u16) {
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
    pub(super) fn saturated(&self) -> bool {
        // The sign bits ANDed (integer operations reassociate into a short tree; a float
        // max would be a chain of 16).
        self.trans.iter().fold(u32::MAX, |m, &t| m & t.to_bits()) >> 31 == 1
    }

    /// Lane i's pixel: colour over `background`, alpha, expected depth (the weighted mean;
    /// 0 where nothing was drawn), median depth, label.
    #[inline(always)]
    pub(super) fn pixel(&self, i: usize, background: [f32; 3]) -> Pixel {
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
pub(super) const EXP2_FLOOR: f32 = -32.0;

/// `2^x` per lane for x ≤ 0: x = n + f with n an integer and |f| ≤ ½, a degree-5 polynomial
/// for 2^f (a least-squares fit on Chebyshev nodes, relative error 2.2e−7, i.e. 2 ulp), 2ⁿ
/// put into the exponent bits. Values below −32 are taken at −32: 2^−32 ≈ 2.3e−10 is far
/// below any alpha that counts (1/255), and, unlike values near 2^−126, its products with a
/// transmittance stay normal numbers — denormal results cost a microcode assist of ~100
/// cycles each, even in lanes that are masked off.
#[inline(always)]
pub(super) fn exp2_lanes(x: &Lanes) -> Lanes {
    // 1.5 · 2²³: adding it rounds to an integer held in the low mantissa bits.
    pub(super) const MAGIC: f32 = 12_582_912.0;
    pub(super) const C: [f32; 6] = [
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
pub(super) const BLOCK: usize = 4;
/// Blocks per tile side.
pub(super) const BLOCKS: usize = TILE / BLOCK;
const _: () = assert!(BLOCK * BLOCK == TILE && BLOCKS * BLOCKS == TILE);

/// `[i / div mod m]` for the lanes i = 0…15.
pub(super) const fn lanes_of(div: usize, m: usize) -> Lanes {
    let mut v = [0.0; TILE];
    let mut i = 0;
    while i < TILE {
        v[i] = (i / div % m) as f32;
        i += 1;
    }
    v
}

/// Lane i's pixel offset in its block: x = i mod 4, y = i div 4.
pub(super) const LANE_X: Lanes = lanes_of(1, BLOCK);
pub(super) const LANE_Y: Lanes = lanes_of(BLOCK, BLOCK);

/// Alpha of a 3DGS splat at 16 pixels, one per lane: `min(0.99, o · exp(−½(a dx² + c dy²) −
/// b dx dy))`, evaluated as a power of two. `mean` is the splat's centre and `(x, y)[lane]` the
/// pixels, relative to the same origin (the tile's corner, so that the per-block values are
/// constants and the centre is read once per tile). The exponent is ≤ 0 up to rounding; a
/// value rounded above 0 gives 2^e ≥ 1, which the 0.99 cap takes, as it would 1.
#[inline(always)]
pub(super) fn ewa_lanes(s: &Hot, mean: [f32; 2], x: &Lanes, y: &Lanes) -> Lanes {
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
pub(super) struct BlockAt {
    pub(super) px: f32,
    pub(super) py: f32,
    pub(super) x: Lanes,
    pub(super) y: Lanes,
    pub(super) ray: (f32, f32, f32, f32),
}

/// Alpha and depth of splat `s`, centred at `mean` relative to the tile's corner, at the 16
/// pixels of `block` (for 2DGS, with its surfel at `at` of `splats`).
#[inline(always)]
pub(super) fn splat_lanes(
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
pub(super) fn ray_surfel(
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
pub(super) fn composite(
    sorted: &Sorted,
    camera: &CameraFrame,
    options: &RenderOptions,
    k: usize,
) -> RenderOutput {
    composite_with(pulp::Arch::new(), sorted, camera, options, k)
}

/// [`composite`] on the instruction set `arch` (tests compare them).
pub(super) fn composite_with(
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
    pub(super) start: Vec<usize>,
    pub(super) binned: Vec<u32>,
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
pub(super) struct Tile {
    pub(super) x0: usize,
    pub(super) y0: usize,
    pub(super) x1: usize,
    pub(super) y1: usize,
    pub(super) ray: (f32, f32, f32, f32),
    pub(super) background: [f32; 3],
}

/// [`composite_tile`] as a [`pulp::WithSimd`] operation: `with_simd` is compiled once per
/// instruction set, with the tile loop inlined into each.
pub(super) struct TileJob<'a> {
    pub(super) tile: &'a Tile,
    /// The tile's splats front to back, as [`Entry::at`].
    pub(super) list: &'a [u32],
    pub(super) splats: &'a Splats<'a>,
    pub(super) scratch: &'a mut TileScratch,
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
pub(super) struct TileScratch {
    /// The current segment's splats, copied in depth order (sequential reads in the block
    /// loops).
    pub(super) splats: Vec<Hot>,
    /// Their centres relative to the tile's corner, pixels.
    pub(super) means: Vec<[f32; 2]>,
    /// Label counts of the supersampling reduction.
    pub(super) counts: Vec<(u16, usize)>,
}

/// Splats a tile takes at a time: each segment's splats are culled against the blocks that
/// are not yet saturated, then every such block composites the ones that reach it. A tile
/// stops reading its list once all its blocks are saturated.
pub(super) const SEGMENT: usize = 64;

/// Lane b: the pixel offset (x, y) of block b's top-left pixel in its tile.
pub(super) const BLOCK_X: Lanes = lanes_of_blocks(true);
pub(super) const BLOCK_Y: Lanes = lanes_of_blocks(false);

pub(super) const fn lanes_of_blocks(x: bool) -> Lanes {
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
pub(super) fn max(a: f32, b: f32) -> f32 {
    if a > b { a } else { b }
}

#[inline(always)]
pub(super) fn min(a: f32, b: f32) -> f32 {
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
pub(super) fn ellipse_blocks(s: &Hot, mean: [f32; 2]) -> [bool; TILE] {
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
pub(super) fn box_blocks(s: &Hot, x0: usize, y0: usize) -> [bool; TILE] {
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
pub(super) fn composite_tile(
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
