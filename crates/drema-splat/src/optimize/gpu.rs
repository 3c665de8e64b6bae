//! [`WgpuCompositor`]: the differentiable rasteriser's compositing and its backward pass as
//! WGSL compute passes (`optimize/shaders/composite.wgsl`), in f32. The CPU projects, sorts
//! and bins (as for [`super::raster::CpuCompositor`]); the GPU composites each 16 × 16 tile
//! front to back, runs the backward pass back to front with one invocation per pixel and a
//! tree reduction in workgroup memory per (tile, splat) entry, and sums each splat's entries —
//! no float atomics, so the result does not depend on scheduling. The CPU then takes the
//! splats' gradients back to the parameters.
//!
//! Parity with the CPU compositor (frames, gradients, and a fit's result) is tested in
//! `tests/wgpu_parity.rs`; on machines without a GPU it runs on Mesa's lavapipe.

use bytemuck::{Pod, Zeroable};

use super::raster::{Compositor, Frame, FrameGrad, SLOTS, SplatGrads, Tape, pixel_grads};
use crate::SplatError;
use crate::cloud::SplatKind;
use crate::render::gpu::{Gpu, dispatch};

/// The WGSL source.
pub const SHADER: &str = include_str!("shaders/composite.wgsl");

/// Tile side, pixels: the workgroup's 16 × 16.
const TILE: usize = 16;

/// `Params` of composite.wgsl.
#[repr(C)]
#[derive(Debug, Clone, Copy, Pod, Zeroable)]
pub(crate) struct CompositeParams {
    pub intr: [f32; 4],
    pub background: [f32; 4],
    pub dims: [u32; 4],
}

/// `Splat` of composite.wgsl.
#[repr(C)]
#[derive(Debug, Clone, Copy, Pod, Zeroable)]
pub(crate) struct DiffSplat {
    pub m: [f32; 4],
    pub c: [f32; 4],
    pub color: [f32; 4],
    pub bounds: [i32; 4],
    pub p: [f32; 4],
    pub a: [f32; 4],
    pub b: [f32; 4],
    pub n: [f32; 4],
    pub normal: [f32; 4],
}

/// The wgpu compositor (see the module docs): one device, three pipelines.
pub struct WgpuCompositor {
    gpu: Gpu,
    forward: wgpu::ComputePipeline,
    backward: wgpu::ComputePipeline,
    reduce: wgpu::ComputePipeline,
}

impl std::fmt::Debug for WgpuCompositor {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("WgpuCompositor")
            .field("adapter", &self.gpu.adapter())
            .finish()
    }
}

impl WgpuCompositor {
    /// Opens the first adapter wgpu offers (a GPU before a CPU driver such as lavapipe);
    /// `Err` when there is none or its device cannot be created.
    pub fn new() -> Result<Self, SplatError> {
        let gpu = Gpu::open(7)?;
        let mut p = gpu.pipeline("composite.wgsl", SHADER, &["forward", "backward", "reduce"]);
        let reduce = p.remove(2);
        let backward = p.remove(1);
        let forward = p.remove(0);
        Ok(Self {
            gpu,
            forward,
            backward,
            reduce,
        })
    }

    /// The adapter in words (e.g. "llvmpipe (Vulkan, Cpu)").
    pub fn adapter(&self) -> String {
        self.gpu.adapter()
    }

    /// Whether the adapter is a CPU driver (lavapipe, llvmpipe, WARP) rather than a GPU.
    pub fn is_cpu_adapter(&self) -> bool {
        self.gpu.info.device_type == wgpu::DeviceType::Cpu
    }

    fn params(tape: &Tape) -> CompositeParams {
        let c = &tape.camera;
        let bg = tape.options.background;
        let surfel = tape.kind == SplatKind::Surfel2d;
        CompositeParams {
            intr: [c.fx as f32, c.fy as f32, c.cx as f32, c.cy as f32],
            background: [
                bg[0] as f32,
                bg[1] as f32,
                bg[2] as f32,
                if surfel { 1.0 } else { 0.0 },
            ],
            dims: [
                c.width as u32,
                c.height as u32,
                c.width.div_ceil(TILE) as u32,
                tape.splats.len() as u32,
            ],
        }
    }

    /// The tape's splats, tile starts and lists as buffers.
    fn upload(&self, tape: &Tape) -> [wgpu::Buffer; 4] {
        let splats: Vec<DiffSplat> = tape
            .splats
            .iter()
            .map(|s| {
                let v3 = |v: &nalgebra::Vector3<f64>| [v.x as f32, v.y as f32, v.z as f32, 0.0];
                DiffSplat {
                    m: [
                        s.mean[0] as f32,
                        s.mean[1] as f32,
                        s.conic[0] as f32,
                        s.conic[1] as f32,
                    ],
                    c: [s.conic[2] as f32, s.depth as f32, s.opacity as f32, 0.0],
                    color: [s.color[0] as f32, s.color[1] as f32, s.color[2] as f32, 0.0],
                    bounds: s.bounds.map(|b| b as i32),
                    p: v3(&s.p),
                    a: v3(&s.a),
                    b: v3(&s.b),
                    n: v3(&s.n),
                    normal: v3(&s.normal),
                }
            })
            .collect();
        let starts: Vec<u32> = tape.start.iter().map(|&s| s as u32).collect();
        let g = &self.gpu;
        [
            g.uniform(&Self::params(tape)),
            g.storage("splats", bytemuck::cast_slice(&splats)),
            g.storage("starts", bytemuck::cast_slice(&starts)),
            g.storage("list", bytemuck::cast_slice(&tape.list)),
        ]
    }

    fn tiles(tape: &Tape) -> (u32, u32) {
        let c = &tape.camera;
        (
            c.width.div_ceil(TILE) as u32,
            c.height.div_ceil(TILE) as u32,
        )
    }
}

fn floats(bytes: &[u8]) -> Vec<f32> {
    bytemuck::pod_collect_to_vec(bytes)
}

impl Compositor for WgpuCompositor {
    fn composite(&self, tape: &mut Tape) -> Result<Frame, SplatError> {
        let n = tape.camera.width * tape.camera.height;
        let surfel = tape.kind == SplatKind::Surfel2d;
        let out = self.gpu.scoped(|| {
            let g = &self.gpu;
            let [params, splats, starts, list] = self.upload(tape);
            let color = g.empty("pix_color", 16 * n as u64);
            let state = g.empty("pix_state", 16 * n as u64);
            let normal = g.empty("pix_normal", 16 * n as u64);
            let none = g.empty("unused", 16);
            let buffers = [
                &params, &splats, &starts, &list, &color, &state, &none, &none, &none, &none,
                &none, &none, &normal,
            ];
            let bind = g.bind(&self.forward, &buffers, &[6, 7, 8, 9, 10, 11]);
            let mut encoder = g.device.create_command_encoder(&Default::default());
            dispatch(&mut encoder, &self.forward, &bind, Self::tiles(tape));
            g.queue.submit([encoder.finish()]);
            let size = 16 * n as u64;
            let mut wanted = vec![(&color, size), (&state, size)];
            if surfel {
                wanted.push((&normal, size));
            }
            g.read(&wanted)
        })?;
        let color = floats(&out[0]);
        let state: Vec<[f32; 4]> = bytemuck::pod_collect_to_vec(&out[1]);
        let normal: Vec<[f32; 4]> = out
            .get(2)
            .map(|b| bytemuck::pod_collect_to_vec(b))
            .unwrap_or_default();
        let mut frame = Frame {
            width: tape.camera.width,
            height: tape.camera.height,
            color: vec![[0.0; 3]; n],
            alpha: vec![0.0; n],
            depth: vec![0.0; n],
            normal: normal
                .iter()
                .map(|v| [v[0] as f64, v[1] as f64, v[2] as f64])
                .collect(),
        };
        for i in 0..n {
            let c = &color[4 * i..4 * i + 4];
            let trans = c[3] as f64;
            let dsum = state[i][0] as f64;
            let alpha = 1.0 - trans;
            frame.color[i] = [c[0] as f64, c[1] as f64, c[2] as f64];
            frame.alpha[i] = alpha;
            frame.depth[i] = if alpha > 0.0 { dsum / alpha } else { 0.0 };
            tape.trans[i] = trans;
            tape.depth_sum[i] = dsum;
            tape.last[i] = state[i][1].to_bits();
        }
        Ok(frame)
    }

    fn composite_backward(&self, tape: &Tape, grad: &FrameGrad) -> Result<SplatGrads, SplatError> {
        let n = tape.camera.width * tape.camera.height;
        let count = tape.splats.len();
        if count == 0 {
            return Ok(SplatGrads(Vec::new()));
        }
        let mut g0 = vec![[0f32; 4]; n];
        let mut g1 = vec![[0f32; 4]; n];
        let g2: Vec<[f32; 4]> = if grad.normal.is_empty() || tape.kind != SplatKind::Surfel2d {
            vec![[0.0; 4]; n]
        } else {
            grad.normal
                .iter()
                .map(|v| [v[0] as f32, v[1] as f32, v[2] as f32, 0.0])
                .collect()
        };
        for i in 0..n {
            let (g_dsum, g_alpha) = pixel_grads(tape, grad, i);
            let c = grad.color[i];
            g0[i] = [c[0] as f32, c[1] as f32, c[2] as f32, g_alpha as f32];
            g1[i] = [
                g_dsum as f32,
                tape.trans[i] as f32,
                f32::from_bits(tape.last[i]),
                0.0,
            ];
        }
        // Each splat's list positions (a counting sort of the lists by splat).
        let mut owner_start = vec![0u32; count + 1];
        for &e in &tape.list {
            owner_start[e as usize + 1] += 1;
        }
        for k in 0..count {
            owner_start[k + 1] += owner_start[k];
        }
        let mut fill = owner_start.clone();
        let mut owners = vec![0u32; tape.list.len()];
        for (pos, &e) in tape.list.iter().enumerate() {
            owners[fill[e as usize] as usize] = pos as u32;
            fill[e as usize] += 1;
        }
        let out = self.gpu.scoped(|| {
            let g = &self.gpu;
            let [params, splats, starts, list] = self.upload(tape);
            let unused = g.empty("unused", 16);
            let pix_grad = g.storage("pix_grad", bytemuck::cast_slice(&g0));
            let pix_grad2 = g.storage("pix_grad2", bytemuck::cast_slice(&g1));
            let pix_grad3 = g.storage("pix_grad3", bytemuck::cast_slice(&g2));
            let entries = g.empty("entry_grads", 96 * tape.list.len() as u64);
            let owner_start = g.storage("owner_start", bytemuck::cast_slice(&owner_start));
            let owners = g.storage("owners", bytemuck::cast_slice(&owners));
            let splat_grads = g.empty("splat_grads", 96 * count as u64);
            let buffers = [
                &params,
                &splats,
                &starts,
                &list,
                &unused,
                &unused,
                &pix_grad,
                &pix_grad2,
                &entries,
                &owner_start,
                &owners,
                &splat_grads,
                &unused,
                &pix_grad3,
            ];
            let back = g.bind(&self.backward, &buffers, &[4, 5, 9, 10, 11, 12]);
            let reduce = g.bind(&self.reduce, &buffers, &[1, 2, 3, 4, 5, 6, 7, 12, 13]);
            let mut encoder = g.device.create_command_encoder(&Default::default());
            dispatch(&mut encoder, &self.backward, &back, Self::tiles(tape));
            let groups = count.div_ceil(256) as u32;
            dispatch(
                &mut encoder,
                &self.reduce,
                &reduce,
                (groups.min(65_535), groups.div_ceil(65_535)),
            );
            g.queue.submit([encoder.finish()]);
            Ok(floats(&g.read(&[(&splat_grads, 96 * count as u64)])?[0]))
        })?;
        Ok(SplatGrads(
            out.chunks_exact(24)
                .map(|c| std::array::from_fn::<f64, SLOTS, _>(|k| c[k] as f64))
                .collect(),
        ))
    }

    fn describe(&self) -> String {
        format!("wgpu on {}", self.gpu.adapter())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_shader_parses_and_validates_with_the_rust_layouts() {
        let m = naga::front::wgsl::parse_str(SHADER)
            .unwrap_or_else(|e| panic!("composite.wgsl: {}", e.emit_to_string(SHADER)));
        naga::valid::Validator::new(
            naga::valid::ValidationFlags::all(),
            naga::valid::Capabilities::empty(),
        )
        .validate(&m)
        .unwrap_or_else(|e| panic!("composite.wgsl: {}", e.emit_to_string(SHADER)));
        let mut layouter = naga::proc::Layouter::default();
        layouter.update(m.to_ctx()).expect("layout");
        for (name, size) in [
            ("Params", std::mem::size_of::<CompositeParams>()),
            ("Splat", std::mem::size_of::<DiffSplat>()),
        ] {
            let (handle, _) = m
                .types
                .iter()
                .find(|(_, t)| t.name.as_deref() == Some(name))
                .unwrap_or_else(|| panic!("no struct {name}"));
            assert_eq!(layouter[handle].size as usize, size, "{name}");
        }
        let entries: Vec<&str> = m.entry_points.iter().map(|e| e.name.as_str()).collect();
        assert_eq!(entries, ["forward", "backward", "reduce"]);
    }
}
