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

use std::sync::mpsc;

use bytemuck::{Pod, Zeroable};
use drema_core::camera::{CameraFrame, Distortion};
use wgpu::util::DeviceExt;

use super::api::{RenderOptions, RenderOutput, Renderer, TILE};
use super::project::prepare;
use super::supersample::{downsample, scaled};
use crate::SplatError;
use crate::cloud::{GaussianCloud, SplatKind};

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
    device: wgpu::Device,
    queue: wgpu::Queue,
    info: wgpu::AdapterInfo,
    pipelines: Pipelines,
}

impl std::fmt::Debug for WgpuRenderer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("WgpuRenderer")
            .field("adapter", &self.adapter())
            .finish()
    }
}

fn gpu_error(problem: impl std::fmt::Display) -> SplatError {
    SplatError::Gpu {
        problem: problem.to_string(),
    }
}

impl WgpuRenderer {
    /// Opens the first adapter wgpu offers (a real GPU before a CPU driver such as lavapipe);
    /// `Err` when there is none or its device cannot be created.
    pub fn new() -> Result<Self, SplatError> {
        let instance =
            wgpu::Instance::new(wgpu::InstanceDescriptor::new_without_display_handle_from_env());
        let adapter = pollster::block_on(instance.request_adapter(&wgpu::RequestAdapterOptions {
            power_preference: wgpu::PowerPreference::HighPerformance,
            force_fallback_adapter: false,
            compatible_surface: None,
            ..Default::default()
        }))
        .map_err(|e| gpu_error(format!("no wgpu adapter: {e}")))?;
        let info = adapter.get_info();
        let limits = adapter.limits();
        if limits.max_storage_buffers_per_shader_stage < 7 {
            return Err(gpu_error(format!(
                "adapter {} allows {} storage buffers per stage; the renderer needs 7",
                info.name, limits.max_storage_buffers_per_shader_stage
            )));
        }
        let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("drema-splat"),
            required_limits: limits,
            ..Default::default()
        }))
        .map_err(|e| gpu_error(format!("adapter {}: {e}", info.name)))?;
        let module = |name: &str, src: &str| {
            device.create_shader_module(wgpu::ShaderModuleDescriptor {
                label: Some(name),
                source: wgpu::ShaderSource::Wgsl(src.into()),
            })
        };
        let [project, scan, sort, bin, raster] = SHADERS.map(|(n, s)| module(n, s));
        let pipeline = |m: &wgpu::ShaderModule, entry: &str| {
            device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                label: Some(entry),
                layout: None,
                module: m,
                entry_point: Some(entry),
                compilation_options: Default::default(),
                cache: None,
            })
        };
        let pipelines = Pipelines {
            project: pipeline(&project, "main"),
            scan: pipeline(&scan, "main"),
            histogram: pipeline(&sort, "histogram"),
            scatter: pipeline(&sort, "scatter"),
            emit: pipeline(&bin, "emit"),
            ranges: pipeline(&bin, "ranges"),
            raster: pipeline(&raster, "main"),
        };
        Ok(Self {
            device,
            queue,
            info,
            pipelines,
        })
    }

    /// The adapter in words: name, backend and device type (e.g. "llvmpipe (Vulkan, Cpu)").
    pub fn adapter(&self) -> String {
        format!(
            "{} ({:?}, {:?})",
            self.info.name, self.info.backend, self.info.device_type
        )
    }

    /// Whether the adapter is a CPU driver (lavapipe, llvmpipe, WARP) rather than a GPU.
    pub fn is_cpu_adapter(&self) -> bool {
        self.info.device_type == wgpu::DeviceType::Cpu
    }

    fn storage(&self, label: &str, bytes: &[u8]) -> wgpu::Buffer {
        self.device
            .create_buffer_init(&wgpu::util::BufferInitDescriptor {
                label: Some(label),
                contents: bytes,
                usage: wgpu::BufferUsages::STORAGE
                    | wgpu::BufferUsages::COPY_SRC
                    | wgpu::BufferUsages::COPY_DST,
            })
    }

    fn empty(&self, label: &str, size: u64) -> wgpu::Buffer {
        self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some(label),
            size: size.max(16),
            usage: wgpu::BufferUsages::STORAGE
                | wgpu::BufferUsages::COPY_SRC
                | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        })
    }

    fn uniform<T: Pod>(&self, value: &T) -> wgpu::Buffer {
        self.device
            .create_buffer_init(&wgpu::util::BufferInitDescriptor {
                label: Some("params"),
                contents: bytemuck::bytes_of(value),
                usage: wgpu::BufferUsages::UNIFORM,
            })
    }

    /// A bind group of `buffers` at bindings 0, 1, …, leaving out the bindings in `unused`
    /// (an entry point's layout holds only the bindings it uses).
    fn bind(
        &self,
        pipeline: &wgpu::ComputePipeline,
        buffers: &[&wgpu::Buffer],
        unused: &[u32],
    ) -> wgpu::BindGroup {
        let entries: Vec<wgpu::BindGroupEntry> = buffers
            .iter()
            .enumerate()
            .filter(|(i, _)| !unused.contains(&(*i as u32)))
            .map(|(i, b)| wgpu::BindGroupEntry {
                binding: i as u32,
                resource: b.as_entire_binding(),
            })
            .collect();
        self.device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: None,
            layout: &pipeline.get_bind_group_layout(0),
            entries: &entries,
        })
    }

    /// Reads buffers back (one wait for all of them).
    fn read(&self, buffers: &[(&wgpu::Buffer, u64)]) -> Result<Vec<Vec<u8>>, SplatError> {
        let mut encoder = self.device.create_command_encoder(&Default::default());
        let staging: Vec<wgpu::Buffer> = buffers
            .iter()
            .map(|(b, size)| {
                let s = self.device.create_buffer(&wgpu::BufferDescriptor {
                    label: Some("readback"),
                    size: (*size).max(4),
                    usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
                    mapped_at_creation: false,
                });
                encoder.copy_buffer_to_buffer(b, 0, &s, 0, (*size).max(4));
                s
            })
            .collect();
        self.queue.submit([encoder.finish()]);
        let (tx, rx) = mpsc::channel();
        for s in &staging {
            let tx = tx.clone();
            s.slice(..)
                .map_async(wgpu::MapMode::Read, move |r| drop(tx.send(r)));
        }
        self.device
            .poll(wgpu::PollType::wait_indefinitely())
            .map_err(gpu_error)?;
        for _ in &staging {
            rx.recv().map_err(gpu_error)?.map_err(gpu_error)?;
        }
        staging
            .iter()
            .map(|s| {
                let data = s.slice(..).get_mapped_range().map_err(gpu_error)?.to_vec();
                s.unmap();
                Ok(data)
            })
            .collect()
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
        // wgpu reports validation and memory errors to an error scope; without one they would
        // panic in wgpu's default handler.
        let oom = self.device.push_error_scope(wgpu::ErrorFilter::OutOfMemory);
        let invalid = self.device.push_error_scope(wgpu::ErrorFilter::Validation);
        let outs = self.render_native(cloud, &big, options);
        let errors = [
            pollster::block_on(invalid.pop()),
            pollster::block_on(oom.pop()),
        ];
        if let Some(e) = errors.into_iter().flatten().next() {
            return Err(gpu_error(e));
        }
        let outs = outs?;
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
        let gauss_buf = self.storage("gaussians", bytemuck::cast_slice(&gauss));
        let sh_buf = self.storage("sh", bytemuck::cast_slice(&sh));
        let totals = self.empty("totals", 8 * cameras.len() as u64);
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
        let mut encoder = self.device.create_command_encoder(&Default::default());
        let mut views = Vec::with_capacity(cameras.len());
        for (ci, camera) in cameras.iter().enumerate() {
            let params = camera_params(camera, options, n, cloud.sh_degree, surfel, coeffs);
            let splats = self.empty("splats", 64 * n as u64);
            let surfels = self.empty("surfels", if surfel { 64 * n as u64 } else { 64 });
            let counts = self.empty("counts", 4 * n as u64);
            let offsets = self.empty("offsets", 4 * n as u64);
            let cam = self.uniform(&params);
            let bg = self.bind(
                &self.pipelines.project,
                &[&cam, &gauss_buf, &sh_buf, &splats, &surfels, &counts],
                &[],
            );
            dispatch(&mut encoder, &self.pipelines.project, &bg, groups(n));
            encoder.copy_buffer_to_buffer(&counts, 0, &offsets, 0, 4 * n as u64);
            let scan = self.uniform(&ScanParams {
                len: n as u32,
                total_slot: ci as u32,
                pad0: 0,
                pad1: 0,
            });
            let sg = self.bind(&self.pipelines.scan, &[&scan, &offsets, &totals], &[]);
            dispatch(&mut encoder, &self.pipelines.scan, &sg, (1, 1));
            views.push(View {
                splats,
                surfels,
                counts,
                offsets,
            });
        }
        self.queue.submit([encoder.finish()]);
        let totals_bytes = self.read(&[(&totals, 4 * cameras.len() as u64)])?;
        let entries: Vec<u32> = bytemuck::cast_slice::<u8, u32>(&totals_bytes[0]).to_vec();

        // Submission 2: emit keys, sort by (tile, depth), tile ranges, rasterize.
        let mut encoder = self.device.create_command_encoder(&Default::default());
        let mut images = Vec::with_capacity(cameras.len());
        for (ci, (camera, view)) in cameras.iter().zip(&views).enumerate() {
            let (w, h) = (camera.width, camera.height);
            let tiles_x = (w as usize).div_ceil(TILE) as u32;
            let tiles_y = (h as usize).div_ceil(TILE) as u32;
            let total = entries[ci] as usize;
            let bytes = 4 * total as u64;
            let keys = [
                [
                    self.empty("key_hi", bytes),
                    self.empty("key_lo", bytes),
                    self.empty("values", bytes),
                ],
                [
                    self.empty("key_hi'", bytes),
                    self.empty("key_lo'", bytes),
                    self.empty("values'", bytes),
                ],
            ];
            let ranges = self.empty("ranges", 8 * (tiles_x * tiles_y) as u64);
            let image = self.empty("image", 32 * (w * h) as u64);
            encoder.clear_buffer(&ranges, 0, None);
            let bin = self.uniform(&BinParams {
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
                let bg = self.bind(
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
                let hist = self.empty("block_hist", 4 * 256 * blocks as u64);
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
                    let params = self.uniform(&SortParams {
                        len: total as u32,
                        blocks,
                        word,
                        shift,
                    });
                    let hg = self.bind(
                        &self.pipelines.histogram,
                        &[
                            &params, &src[0], &src[1], &src[2], &dst[0], &dst[1], &dst[2], &hist,
                        ],
                        &[3, 4, 5, 6],
                    );
                    let scan = self.uniform(&ScanParams {
                        len: 256 * blocks,
                        total_slot: (cameras.len() + ci) as u32,
                        pad0: 0,
                        pad1: 0,
                    });
                    let sg = self.bind(&self.pipelines.scan, &[&scan, &hist, &totals], &[]);
                    let xg = self.bind(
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
                let rg = self.bind(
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
            let raster = self.uniform(&RasterParams {
                dims: [w, h, tiles_x, surfel as u32],
                background: [
                    options.background[0],
                    options.background[1],
                    options.background[2],
                    0.0,
                ],
                ray: [k.fx as f32, k.fy as f32, k.cx as f32, k.cy as f32],
            });
            let rg = self.bind(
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
        self.queue.submit([encoder.finish()]);
        let reads: Vec<(&wgpu::Buffer, u64)> = images.iter().map(|(b, n)| (b, *n)).collect();
        let data = self.read(&reads)?;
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

/// Records one compute pass: `pipeline` with `bind_group` over (x, y) workgroups.
fn dispatch(
    encoder: &mut wgpu::CommandEncoder,
    pipeline: &wgpu::ComputePipeline,
    bind_group: &wgpu::BindGroup,
    (x, y): (u32, u32),
) {
    let mut pass = encoder.begin_compute_pass(&Default::default());
    pass.set_pipeline(pipeline);
    pass.set_bind_group(0, bind_group, &[]);
    pass.dispatch_workgroups(x, y, 1);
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
