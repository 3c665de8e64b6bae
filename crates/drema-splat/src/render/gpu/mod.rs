//! The wgpu splat renderer: the CPU reference's algorithm as WGSL compute passes, one per file
//! under `render/gpu/shaders/`: projection with SH evaluation (`project.wgsl`), tile binning
//! (`bin.wgsl`) with a GPU exclusive prefix sum (`scan.wgsl`) and a stable radix sort by tile
//! and depth (`sort.wgsl`), and rasterization (`raster.wgsl`). All cameras of a call go into
//! two submissions (project + count, then bin + sort + rasterize); supersampling renders at k×
//! and area-averages down exactly as the CPU renderer does.
//!
//! Parity with [`crate::render::CpuRenderer`] is tested on seeded scenes (3DGS and 2DGS,
//! off-centre principal points, near-plane cases, many cameras); on machines without a GPU the
//! tests run on Mesa's lavapipe (Vulkan on the CPU).

use bytemuck::{Pod, Zeroable};
use drema_core::camera::{CameraFrame, Distortion};

use super::api::{RenderOptions, RenderOutput, Renderer, TILE};
use super::project::prepare;
use super::supersample::{downsample, scaled};
use crate::SplatError;
use crate::cloud::{GaussianCloud, SplatKind};

mod device;
pub(crate) use device::{Gpu, dispatch};

/// The WGSL sources, by file name (each is one compute pass).
pub const SHADERS: [(&str, &str); 5] = [
    ("project.wgsl", include_str!("shaders/project.wgsl")),
    ("scan.wgsl", include_str!("shaders/scan.wgsl")),
    ("sort.wgsl", include_str!("shaders/sort.wgsl")),
    ("bin.wgsl", include_str!("shaders/bin.wgsl")),
    ("raster.wgsl", include_str!("shaders/raster.wgsl")),
];

/// `Camera` of project.wgsl: world → camera rotation rows and translation, eye, intrinsics,
/// clip planes and Jacobian clamps, sizes, counts.
#[repr(C)]
#[derive(Debug, Clone, Copy, Pod, Zeroable)]
pub(crate) struct CameraParams {
    pub rot0: [f32; 4],
    pub rot1: [f32; 4],
    pub rot2: [f32; 4],
    pub trans: [f32; 4],
    pub eye: [f32; 4],
    pub intr: [f32; 4],
    pub clip: [f32; 4],
    pub clip2: [f32; 4],
    pub dims: [u32; 4],
    pub info: [u32; 4],
}

/// `Gauss` of project.wgsl: mean + opacity, Σ (xx, xy, xz, yy), (yz, zz, extent, label),
/// σ-scaled tangents.
#[repr(C)]
#[derive(Debug, Clone, Copy, Pod, Zeroable)]
pub(crate) struct GaussGpu {
    pub mean_opacity: [f32; 4],
    pub cov0: [f32; 4],
    pub cov1: [f32; 4],
    pub tangent_a: [f32; 4],
    pub tangent_b: [f32; 4],
}

/// `Splat` of project.wgsl, bin.wgsl and raster.wgsl.
#[repr(C)]
#[derive(Debug, Clone, Copy, Pod, Zeroable)]
pub(crate) struct SplatGpu {
    pub mean_conic: [f32; 4],
    pub conic_depth: [f32; 4],
    pub color_label: [f32; 4],
    pub bounds: [i32; 4],
}

/// `Surfel` of project.wgsl and raster.wgsl.
#[repr(C)]
#[derive(Debug, Clone, Copy, Pod, Zeroable)]
pub(crate) struct SurfelGpu {
    pub p: [f32; 4],
    pub a: [f32; 4],
    pub b: [f32; 4],
    pub n: [f32; 4],
}

/// `ScanParams` of scan.wgsl.
#[repr(C)]
#[derive(Debug, Clone, Copy, Pod, Zeroable)]
pub(crate) struct ScanParams {
    pub len: u32,
    pub total_slot: u32,
    pub pad0: u32,
    pub pad1: u32,
}

/// `SortParams` of sort.wgsl.
#[repr(C)]
#[derive(Debug, Clone, Copy, Pod, Zeroable)]
pub(crate) struct SortParams {
    pub len: u32,
    pub blocks: u32,
    pub word: u32,
    pub shift: u32,
}

/// `BinParams` of bin.wgsl.
#[repr(C)]
#[derive(Debug, Clone, Copy, Pod, Zeroable)]
pub(crate) struct BinParams {
    pub count: u32,
    pub total: u32,
    pub width: u32,
    pub height: u32,
    pub tiles_x: u32,
    pub pad0: u32,
    pub pad1: u32,
    pub pad2: u32,
}

/// `RasterParams` of raster.wgsl.
#[repr(C)]
#[derive(Debug, Clone, Copy, Pod, Zeroable)]
pub(crate) struct RasterParams {
    pub dims: [u32; 4],
    pub background: [f32; 4],
    pub ray: [f32; 4],
}

struct Pipelines {
    project: wgpu::ComputePipeline,
    scan: wgpu::ComputePipeline,
    histogram: wgpu::ComputePipeline,
    scatter: wgpu::ComputePipeline,
    emit: wgpu::ComputePipeline,
    ranges: wgpu::ComputePipeline,
    raster: wgpu::ComputePipeline,
}

/// The wgpu backend (see the module docs). Holds one device; `render` may be called from any
/// thread.
pub struct WgpuRenderer {
    gpu: Gpu,
    pipelines: Pipelines,
}

impl std::fmt::Debug for WgpuRenderer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("WgpuRenderer")
            .field("adapter", &self.adapter())
            .finish()
    }
}

impl WgpuRenderer {
    /// Opens the first adapter wgpu offers (a real GPU before a CPU driver such as lavapipe);
    /// `Err` when there is none or its device cannot be created.
    pub fn new() -> Result<Self, SplatError> {
        let gpu = Gpu::open(7)?;
        let one =
            |(name, src): (&str, &str), entry: &str| gpu.pipeline(name, src, &[entry]).remove(0);
        let [project, scan, sort, bin, raster] = SHADERS;
        let mut sorts = gpu.pipeline(sort.0, sort.1, &["histogram", "scatter"]);
        let mut bins = gpu.pipeline(bin.0, bin.1, &["emit", "ranges"]);
        let pipelines = Pipelines {
            project: one(project, "main"),
            scan: one(scan, "main"),
            scatter: sorts.remove(1),
            histogram: sorts.remove(0),
            ranges: bins.remove(1),
            emit: bins.remove(0),
            raster: one(raster, "main"),
        };
        Ok(Self { gpu, pipelines })
    }

    /// The adapter in words: name, backend and device type (e.g. "llvmpipe (Vulkan, Cpu)").
    pub fn adapter(&self) -> String {
        self.gpu.adapter()
    }

    /// Whether the adapter is a CPU driver (lavapipe, llvmpipe, WARP) rather than a GPU.
    pub fn is_cpu_adapter(&self) -> bool {
        self.gpu.info.device_type == wgpu::DeviceType::Cpu
    }

    /// Renders `cloud` (world frame) from every camera (`T_world_camera`); the same outputs as
    /// [`crate::render::render`] up to floating-point rounding. Cameras with lens distortion
    /// are rendered by the CPU reference.
    pub fn try_render(
        &self,
        cloud: &GaussianCloud,
        cameras: &[CameraFrame],
        options: &RenderOptions,
    ) -> Result<Vec<RenderOutput>, SplatError> {
        let k = options.supersample.max(1);
        let distorted = |c: &CameraFrame| !matches!(c.intrinsics.distortion, Distortion::None);
        if cloud.is_empty() || cameras.iter().any(distorted) {
            if cameras.iter().any(distorted) {
                log::info!("wgpu renderer: a camera has lens distortion; rendering on the CPU");
            }
            return Ok(super::cpu::render(cloud, cameras, options));
        }
        let big: Vec<CameraFrame> = cameras.iter().map(|c| scaled(c, k)).collect();
        let outs = self
            .gpu
            .scoped(|| self.render_native(cloud, &big, options))?;
        Ok(outs
            .into_iter()
            .zip(cameras)
            .map(|(o, c)| downsample(o, k as usize, c.width, c.height))
            .collect())
    }

    fn render_native(
        &self,
        cloud: &GaussianCloud,
        cameras: &[CameraFrame],
        options: &RenderOptions,
    ) -> Result<Vec<RenderOutput>, SplatError> {
        let n = cloud.len();
        let surfel = cloud.kind == SplatKind::Surfel2d;
        let prepared = prepare(cloud);
        let gauss: Vec<GaussGpu> = prepared
            .iter()
            .enumerate()
            .map(|(i, p)| {
                let m = cloud.means[i];
                let c = p.cov;
                let label = cloud.labels.as_ref().map_or(0, |l| l[i]) as f32;
                let [ta, tb] = p.tangents;
                GaussGpu {
                    mean_opacity: [m[0], m[1], m[2], p.opacity],
                    cov0: [c[0], c[1], c[2], c[3]],
                    cov1: [c[4], c[5], p.extent, label],
                    tangent_a: [ta[0], ta[1], ta[2], 0.0],
                    tangent_b: [tb[0], tb[1], tb[2], 0.0],
                }
            })
            .collect();
        let coeffs = cloud.coefficients();
        let sh: Vec<f32> = cloud.sh.iter().flatten().copied().collect();
        let gauss_buf = self.gpu.storage("gaussians", bytemuck::cast_slice(&gauss));
        let sh_buf = self.gpu.storage("sh", bytemuck::cast_slice(&sh));
        let totals = self.gpu.empty("totals", 8 * cameras.len() as u64);
        let groups = |count: usize| {
            let g = count.div_ceil(256).max(1) as u32;
            (g.min(65_535), g.div_ceil(65_535))
        };

        // Submission 1: projection, tile counts and their exclusive scan, per camera.
        struct View {
            splats: wgpu::Buffer,
            surfels: wgpu::Buffer,
            counts: wgpu::Buffer,
            offsets: wgpu::Buffer,
        }
        let mut encoder = self.gpu.device.create_command_encoder(&Default::default());
        let mut views = Vec::with_capacity(cameras.len());
        for (ci, camera) in cameras.iter().enumerate() {
            let params = camera_params(camera, options, n, cloud.sh_degree, surfel, coeffs);
            let splats = self.gpu.empty("splats", 64 * n as u64);
            let surfels = self
                .gpu
                .empty("surfels", if surfel { 64 * n as u64 } else { 64 });
            let counts = self.gpu.empty("counts", 4 * n as u64);
            let offsets = self.gpu.empty("offsets", 4 * n as u64);
            let cam = self.gpu.uniform(&params);
            let bg = self.gpu.bind(
                &self.pipelines.project,
                &[&cam, &gauss_buf, &sh_buf, &splats, &surfels, &counts],
                &[],
            );
            dispatch(&mut encoder, &self.pipelines.project, &bg, groups(n));
            encoder.copy_buffer_to_buffer(&counts, 0, &offsets, 0, 4 * n as u64);
            let scan = self.gpu.uniform(&ScanParams {
                len: n as u32,
                total_slot: ci as u32,
                pad0: 0,
                pad1: 0,
            });
            let sg = self
                .gpu
                .bind(&self.pipelines.scan, &[&scan, &offsets, &totals], &[]);
            dispatch(&mut encoder, &self.pipelines.scan, &sg, (1, 1));
            views.push(View {
                splats,
                surfels,
                counts,
                offsets,
            });
        }
        self.gpu.queue.submit([encoder.finish()]);
        let totals_bytes = self.gpu.read(&[(&totals, 4 * cameras.len() as u64)])?;
        let entries: Vec<u32> = bytemuck::cast_slice::<u8, u32>(&totals_bytes[0]).to_vec();

        // Submission 2: emit keys, sort by (tile, depth), tile ranges, rasterize.
        let mut encoder = self.gpu.device.create_command_encoder(&Default::default());
        let mut images = Vec::with_capacity(cameras.len());
        for (ci, (camera, view)) in cameras.iter().zip(&views).enumerate() {
            let (w, h) = (camera.width, camera.height);
            let tiles_x = (w as usize).div_ceil(TILE) as u32;
            let tiles_y = (h as usize).div_ceil(TILE) as u32;
            let total = entries[ci] as usize;
            let bytes = 4 * total as u64;
            let keys = [
                [
                    self.gpu.empty("key_hi", bytes),
                    self.gpu.empty("key_lo", bytes),
                    self.gpu.empty("values", bytes),
                ],
                [
                    self.gpu.empty("key_hi'", bytes),
                    self.gpu.empty("key_lo'", bytes),
                    self.gpu.empty("values'", bytes),
                ],
            ];
            let ranges = self.gpu.empty("ranges", 8 * (tiles_x * tiles_y) as u64);
            let image = self.gpu.empty("image", 32 * (w * h) as u64);
            encoder.clear_buffer(&ranges, 0, None);
            let bin = self.gpu.uniform(&BinParams {
                count: n as u32,
                total: total as u32,
                width: w,
                height: h,
                tiles_x,
                pad0: 0,
                pad1: 0,
                pad2: 0,
            });
            let mut sorted = 0;
            if total > 0 {
                let bg = self.gpu.bind(
                    &self.pipelines.emit,
                    &[
                        &bin,
                        &view.splats,
                        &view.counts,
                        &view.offsets,
                        &keys[0][0],
                        &keys[0][1],
                        &keys[0][2],
                        &ranges,
                    ],
                    &[7],
                );
                dispatch(&mut encoder, &self.pipelines.emit, &bg, groups(n));
                // Depth (key_lo) in four 8-bit digits, then the tile index in as many as needed.
                let blocks = total.div_ceil(256) as u32;
                let hist = self.gpu.empty("block_hist", 4 * 256 * blocks as u64);
                let tile_digits = if tiles_x * tiles_y <= 256 {
                    1
                } else if tiles_x * tiles_y <= 65_536 {
                    2
                } else {
                    3
                };
                let passes = (0..4)
                    .map(|d| (0u32, 8 * d))
                    .chain((0..tile_digits).map(|d| (1u32, 8 * d)));
                for (word, shift) in passes {
                    let (src, dst) = (&keys[sorted], &keys[1 - sorted]);
                    let params = self.gpu.uniform(&SortParams {
                        len: total as u32,
                        blocks,
                        word,
                        shift,
                    });
                    let hg = self.gpu.bind(
                        &self.pipelines.histogram,
                        &[
                            &params, &src[0], &src[1], &src[2], &dst[0], &dst[1], &dst[2], &hist,
                        ],
                        &[3, 4, 5, 6],
                    );
                    let scan = self.gpu.uniform(&ScanParams {
                        len: 256 * blocks,
                        total_slot: (cameras.len() + ci) as u32,
                        pad0: 0,
                        pad1: 0,
                    });
                    let sg = self
                        .gpu
                        .bind(&self.pipelines.scan, &[&scan, &hist, &totals], &[]);
                    let xg = self.gpu.bind(
                        &self.pipelines.scatter,
                        &[
                            &params, &src[0], &src[1], &src[2], &dst[0], &dst[1], &dst[2], &hist,
                        ],
                        &[],
                    );
                    dispatch(&mut encoder, &self.pipelines.histogram, &hg, groups(total));
                    dispatch(&mut encoder, &self.pipelines.scan, &sg, (1, 1));
                    dispatch(&mut encoder, &self.pipelines.scatter, &xg, groups(total));
                    sorted = 1 - sorted;
                }
                let rg = self.gpu.bind(
                    &self.pipelines.ranges,
                    &[
                        &bin,
                        &view.splats,
                        &view.counts,
                        &view.offsets,
                        &keys[sorted][0],
                        &keys[sorted][1],
                        &keys[sorted][2],
                        &ranges,
                    ],
                    &[1, 2, 3, 5, 6],
                );
                dispatch(&mut encoder, &self.pipelines.ranges, &rg, groups(total));
            }
            let k = &camera.intrinsics;
            let raster = self.gpu.uniform(&RasterParams {
                dims: [w, h, tiles_x, surfel as u32],
                background: [
                    options.background[0],
                    options.background[1],
                    options.background[2],
                    0.0,
                ],
                ray: [k.fx as f32, k.fy as f32, k.cx as f32, k.cy as f32],
            });
            let rg = self.gpu.bind(
                &self.pipelines.raster,
                &[
                    &raster,
                    &view.splats,
                    &view.surfels,
                    &keys[sorted][2],
                    &ranges,
                    &image,
                ],
                &[],
            );
            dispatch(
                &mut encoder,
                &self.pipelines.raster,
                &rg,
                (tiles_x, tiles_y),
            );
            images.push((image, 32 * (w * h) as u64));
        }
        self.gpu.queue.submit([encoder.finish()]);
        let reads: Vec<(&wgpu::Buffer, u64)> = images.iter().map(|(b, n)| (b, *n)).collect();
        let data = self.gpu.read(&reads)?;
        Ok(cameras
            .iter()
            .zip(data)
            .map(|(c, bytes)| {
                let px: &[[f32; 8]] = bytemuck::cast_slice(&bytes);
                let count = (c.width * c.height) as usize;
                let mut out = RenderOutput {
                    width: c.width,
                    height: c.height,
                    color: Vec::with_capacity(count),
                    alpha: Vec::with_capacity(count),
                    depth_expected: Vec::with_capacity(count),
                    depth_median: Vec::with_capacity(count),
                    labels: Vec::with_capacity(count),
                };
                for p in &px[..count] {
                    out.color.push([p[0], p[1], p[2]]);
                    out.alpha.push(p[3]);
                    out.depth_expected.push(p[4]);
                    out.depth_median.push(p[5]);
                    out.labels.push(p[6] as u16);
                }
                out
            })
            .collect())
    }
}

fn camera_params(
    camera: &CameraFrame,
    options: &RenderOptions,
    n: usize,
    sh_degree: usize,
    surfel: bool,
    coeffs: usize,
) -> CameraParams {
    let k = &camera.intrinsics;
    let world_to_camera = camera.t_world_camera.inverse();
    let r = world_to_camera.rotation.to_rotation_matrix().into_inner();
    let t = world_to_camera.translation.vector;
    let eye = camera.t_world_camera.translation.vector;
    let row = |i: usize| {
        [
            r[(i, 0)] as f32,
            r[(i, 1)] as f32,
            r[(i, 2)] as f32,
            t[i] as f32,
        ]
    };
    let (fx, fy, cx, cy) = (k.fx as f32, k.fy as f32, k.cx as f32, k.cy as f32);
    let (width, height) = (camera.width as f32, camera.height as f32);
    CameraParams {
        rot0: row(0),
        rot1: row(1),
        rot2: row(2),
        trans: [t[0] as f32, t[1] as f32, t[2] as f32, 0.0],
        eye: [eye[0] as f32, eye[1] as f32, eye[2] as f32, 0.0],
        intr: [fx, fy, cx, cy],
        clip: [
            options.near as f32,
            options.far as f32,
            (-cx - 0.3 * width) / fx,
            (width - cx + 0.3 * width) / fx,
        ],
        clip2: [
            (-cy - 0.3 * height) / fy,
            (height - cy + 0.3 * height) / fy,
            width,
            height,
        ],
        dims: [
            camera.width,
            camera.height,
            (camera.width as usize).div_ceil(TILE) as u32,
            (camera.height as usize).div_ceil(TILE) as u32,
        ],
        info: [n as u32, sh_degree as u32, surfel as u32, coeffs as u32],
    }
}

impl Renderer for WgpuRenderer {
    fn render(
        &self,
        cloud: &GaussianCloud,
        cameras: &[CameraFrame],
        options: &RenderOptions,
    ) -> Result<Vec<RenderOutput>, SplatError> {
        self.try_render(cloud, cameras, options)
    }

    fn describe(&self) -> String {
        format!("wgpu on {}", self.adapter())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::mem::{offset_of, size_of};

    fn module(name: &str) -> naga::Module {
        let src = SHADERS.iter().find(|(n, _)| *n == name).expect("shader").1;
        naga::front::wgsl::parse_str(src)
            .unwrap_or_else(|e| panic!("{name}: {}", e.emit_to_string(src)))
    }

    /// (size, member offsets by name) of the WGSL struct `ty` in `shader`.
    fn layout(shader: &str, ty: &str) -> (u32, Vec<(String, u32)>) {
        let m = module(shader);
        let mut layouter = naga::proc::Layouter::default();
        layouter.update(m.to_ctx()).expect("layout");
        let (handle, t) = m
            .types
            .iter()
            .find(|(_, t)| t.name.as_deref() == Some(ty))
            .unwrap_or_else(|| panic!("{shader} has no struct {ty}"));
        let naga::TypeInner::Struct { members, .. } = &t.inner else {
            panic!("{ty} is not a struct");
        };
        (
            layouter[handle].size,
            members
                .iter()
                .map(|mem| (mem.name.clone().unwrap_or_default(), mem.offset))
                .collect(),
        )
    }

    #[test]
    fn every_shader_parses_and_validates() {
        for (name, src) in SHADERS {
            let m = module(name);
            naga::valid::Validator::new(
                naga::valid::ValidationFlags::all(),
                naga::valid::Capabilities::empty(),
            )
            .validate(&m)
            .unwrap_or_else(|e| panic!("{name}: {}", e.emit_to_string(src)));
            assert!(!m.entry_points.is_empty(), "{name} has no entry point");
        }
    }

    macro_rules! check_layout {
        ($shader:expr, $wgsl:expr, $rust:ty, [$($field:ident),+ $(,)?]) => {{
            let (size, members) = layout($shader, $wgsl);
            assert_eq!(size as usize, size_of::<$rust>(), "{} size in {}", $wgsl, $shader);
            let rust = [$((stringify!($field), offset_of!($rust, $field))),+];
            assert_eq!(members.len(), rust.len(), "{} members in {}", $wgsl, $shader);
            for ((name, offset), (rname, roffset)) in members.iter().zip(rust) {
                assert_eq!(name, rname, "{} member order in {}", $wgsl, $shader);
                assert_eq!(*offset as usize, roffset, "{}.{name} offset in {}", $wgsl, $shader);
            }
        }};
    }

    #[test]
    fn rust_structs_have_the_shaders_layouts() {
        check_layout!(
            "project.wgsl",
            "Camera",
            CameraParams,
            [rot0, rot1, rot2, trans, eye, intr, clip, clip2, dims, info]
        );
        check_layout!(
            "project.wgsl",
            "Gauss",
            GaussGpu,
            [mean_opacity, cov0, cov1, tangent_a, tangent_b]
        );
        for shader in ["project.wgsl", "bin.wgsl", "raster.wgsl"] {
            check_layout!(
                shader,
                "Splat",
                SplatGpu,
                [mean_conic, conic_depth, color_label, bounds]
            );
        }
        for shader in ["project.wgsl", "raster.wgsl"] {
            check_layout!(shader, "Surfel", SurfelGpu, [p, a, b, n]);
        }
        check_layout!(
            "scan.wgsl",
            "ScanParams",
            ScanParams,
            [len, total_slot, pad0, pad1]
        );
        check_layout!(
            "sort.wgsl",
            "SortParams",
            SortParams,
            [len, blocks, word, shift]
        );
        check_layout!(
            "bin.wgsl",
            "BinParams",
            BinParams,
            [count, total, width, height, tiles_x, pad0, pad1, pad2]
        );
        check_layout!(
            "raster.wgsl",
            "RasterParams",
            RasterParams,
            [dims, background, ray]
        );
    }

    #[test]
    fn a_wrong_layout_is_caught() {
        // The check itself can fail: Camera is 160 bytes, a 144-byte struct is not it.
        let (size, _) = layout("project.wgsl", "Camera");
        assert_eq!(size, 160);
        assert_ne!(size as usize, size_of::<[f32; 36]>());
    }
}
