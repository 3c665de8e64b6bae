//! One wgpu device and the buffer plumbing every wgpu pass of this crate shares: the renderer
//! ([`super::WgpuRenderer`]) and the differentiable compositor of the photometric
//! optimisation ([`crate::optimize::gpu::WgpuCompositor`]).

use std::sync::mpsc;

use bytemuck::Pod;
use wgpu::util::DeviceExt;

use crate::SplatError;

/// A wgpu failure as the crate's error.
pub(crate) fn gpu_error(problem: impl std::fmt::Display) -> SplatError {
    SplatError::Gpu {
        problem: problem.to_string(),
    }
}

/// A device, its queue and what its adapter is.
pub(crate) struct Gpu {
    pub device: wgpu::Device,
    pub queue: wgpu::Queue,
    pub info: wgpu::AdapterInfo,
}

impl Gpu {
    /// Opens the first adapter wgpu offers (a real GPU before a CPU driver such as lavapipe)
    /// with all of its limits; `Err` when there is none, when it allows fewer than
    /// `storage_buffers` storage buffers per shader stage, or when its device cannot be made.
    pub fn open(storage_buffers: u32) -> Result<Self, SplatError> {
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
        if limits.max_storage_buffers_per_shader_stage < storage_buffers {
            return Err(gpu_error(format!(
                "adapter {} allows {} storage buffers per stage; drema needs {storage_buffers}",
                info.name, limits.max_storage_buffers_per_shader_stage
            )));
        }
        let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("drema-splat"),
            required_limits: limits,
            ..Default::default()
        }))
        .map_err(|e| gpu_error(format!("adapter {}: {e}", info.name)))?;
        Ok(Self {
            device,
            queue,
            info,
        })
    }

    /// The adapter in words: name, backend and device type (e.g. "llvmpipe (Vulkan, Cpu)").
    pub fn adapter(&self) -> String {
        format!(
            "{} ({:?}, {:?})",
            self.info.name, self.info.backend, self.info.device_type
        )
    }

    /// A compute pipeline of `entry` in the WGSL `source` (named `name` in errors), its
    /// layout derived from the shader.
    pub fn pipeline(
        &self,
        name: &str,
        source: &str,
        entries: &[&str],
    ) -> Vec<wgpu::ComputePipeline> {
        let module = self
            .device
            .create_shader_module(wgpu::ShaderModuleDescriptor {
                label: Some(name),
                source: wgpu::ShaderSource::Wgsl(source.into()),
            });
        entries
            .iter()
            .map(|entry| {
                self.device
                    .create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                        label: Some(entry),
                        layout: None,
                        module: &module,
                        entry_point: Some(entry),
                        compilation_options: Default::default(),
                        cache: None,
                    })
            })
            .collect()
    }

    /// A storage buffer holding `bytes` (at least 16 bytes: wgpu binds no empty buffer).
    pub fn storage(&self, label: &str, bytes: &[u8]) -> wgpu::Buffer {
        if bytes.len() < 16 {
            let mut padded = bytes.to_vec();
            padded.resize(16, 0);
            return self.storage(label, &padded);
        }
        self.device
            .create_buffer_init(&wgpu::util::BufferInitDescriptor {
                label: Some(label),
                contents: bytes,
                usage: wgpu::BufferUsages::STORAGE
                    | wgpu::BufferUsages::COPY_SRC
                    | wgpu::BufferUsages::COPY_DST,
            })
    }

    /// A zeroed storage buffer of `size` bytes (at least 16).
    pub fn empty(&self, label: &str, size: u64) -> wgpu::Buffer {
        self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some(label),
            size: size.max(16),
            usage: wgpu::BufferUsages::STORAGE
                | wgpu::BufferUsages::COPY_SRC
                | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        })
    }

    /// A uniform buffer holding `value`.
    pub fn uniform<T: Pod>(&self, value: &T) -> wgpu::Buffer {
        self.device
            .create_buffer_init(&wgpu::util::BufferInitDescriptor {
                label: Some("params"),
                contents: bytemuck::bytes_of(value),
                usage: wgpu::BufferUsages::UNIFORM,
            })
    }

    /// A bind group of `buffers` at bindings 0, 1, …, leaving out the bindings in `unused`
    /// (an entry point's layout holds only the bindings it uses).
    pub fn bind(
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
    pub fn read(&self, buffers: &[(&wgpu::Buffer, u64)]) -> Result<Vec<Vec<u8>>, SplatError> {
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

    /// Runs `work` inside validation and out-of-memory error scopes: wgpu reports those errors
    /// to a scope, and without one they would panic in its default handler.
    pub fn scoped<T>(&self, work: impl FnOnce() -> Result<T, SplatError>) -> Result<T, SplatError> {
        let oom = self.device.push_error_scope(wgpu::ErrorFilter::OutOfMemory);
        let invalid = self.device.push_error_scope(wgpu::ErrorFilter::Validation);
        let out = work();
        let errors = [
            pollster::block_on(invalid.pop()),
            pollster::block_on(oom.pop()),
        ];
        if let Some(e) = errors.into_iter().flatten().next() {
            return Err(gpu_error(e));
        }
        out
    }
}

/// Records one compute pass: `pipeline` with `bind_group` over (x, y) workgroups.
pub(crate) fn dispatch(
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
