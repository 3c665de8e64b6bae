//! drema-splat: appearance of the world model as 3D Gaussians — Gaussian clouds in
//! structure-of-arrays form, INRIA 3DGS PLY I/O, rigid transforms of Gaussians (with
//! spherical-harmonic rotation), rendering behind one `Renderer` API (a CPU reference
//! rasterizer and a wgpu backend), depth post-filters, reconstruction from RGB-D and TSDF mesh
//! extraction. It knows nothing about robots or tasks.
//!
//! Status: the crate is laid out in the workspace; its contents arrive with issues \[4\]
//! (PLY, transforms, CPU renderer) and \[8\] (wgpu). It exports nothing yet.
