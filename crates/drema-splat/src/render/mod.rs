//! The CPU reference renderer: 3DGS EWA splatting (with the usual 0.3 px² low-pass dilation)
//! in 16×16 screen tiles rendered in parallel with rayon, front-to-back alpha compositing with
//! early stop, for any pinhole camera (principal point anywhere, near plane configurable).
//! Outputs colour, alpha, expected and median depth and a per-pixel label. It is the
//! specification the wgpu backend is tested against: clear before clever.
//!
//! Speed comes from layout, not from shortcuts: all views are projected in one pass over the
//! cloud (16 Gaussians at a time as SIMD lanes, in `render/project.rs`), each view's splats are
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

//!
//! Files, one job each and no imports between them that go both ways: `api` (options,
//! outputs, the [`Renderer`] trait and the rules every backend shares) ← `project` (projection,
//! SH, depth sort, binning entries) ← `tiles` (compositing) and `supersample`; `cpu` (the
//! reference [`render`] and [`StaticLayer`]) on those; [`gpu`] (the wgpu backend and its WGSL
//! passes in `gpu/shaders/`); `backend` ([`Backend`], [`open`]) on top.

pub(crate) mod api;
mod backend;
mod cpu;
pub mod gpu;
pub(crate) mod project;
pub(crate) mod supersample;
#[cfg(test)]
mod tests;
pub(crate) mod tiles;

pub use api::{RenderOptions, RenderOutput, Renderer};
pub use backend::{Backend, open};
pub use cpu::{CpuRenderer, StaticLayer, render, render_layered};
