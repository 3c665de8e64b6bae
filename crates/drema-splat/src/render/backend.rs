//! Choosing a backend: [`Backend`] (cpu, wgpu, auto) and [`open`].

use super::api::*;
use super::cpu::*;
use crate::SplatError;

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
        Backend::Wgpu => Ok((Box::new(super::gpu::WgpuRenderer::new()?), None)),
        Backend::Auto => {
            let reason = match super::gpu::WgpuRenderer::new() {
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
