//! drema-splat: appearance of the world model as 3D Gaussians — Gaussian clouds in
//! structure-of-arrays form, INRIA 3DGS PLY I/O, rigid transforms of Gaussians (with
//! spherical-harmonic rotation), rendering behind one `Renderer` API (a CPU reference
//! rasterizer and a wgpu backend), depth post-filters, reconstruction from RGB-D and TSDF mesh
//! extraction. It knows nothing about robots or tasks.
//!
//! Modules: [`cloud`] (the cloud type and its rigid transforms), [`ply`] (3DGS/2DGS PLY read and
//! write, SuperSplat's compressed.ply), [`sh`] (spherical harmonics and their rotation),
//! [`render`] (the CPU renderer: 3DGS EWA and 2DGS ray–surfel), [`filter`] (depth post-filters),
//! [`tsdf`] (TSDF fusion and closed marching-cubes meshes), [`recon`] (surfel Gaussians from
//! RGB-D) and [`bench`](mod@bench); the wgpu backend is [`render::gpu`]. The CPU renderer's
//! 50 ms benchmark target (issue \[4\]) is out of reach of a 2-core CPU (docs/performance.md).

pub mod bench;
pub mod cloud;
pub mod filter;
pub mod optimize;
pub mod ply;
pub mod recon;
pub mod render;
pub mod sh;
pub mod tsdf;

/// Everything that can be wrong with a Gaussian cloud or its file, naming the source.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SplatError {
    /// The file could not be read or written.
    #[error("{file}: {problem}")]
    Io {
        /// The file.
        file: String,
        /// The OS error.
        problem: String,
    },
    /// The PLY header is malformed or unsupported.
    #[error("{file}: bad PLY header: {problem}")]
    Header {
        /// The file.
        file: String,
        /// What is wrong.
        problem: String,
    },
    /// A property every Gaussian PLY needs is absent.
    #[error("{file}: the vertex element has no `{property}` property")]
    MissingProperty {
        /// The file.
        file: String,
        /// The property.
        property: String,
    },
    /// The `f_rest_*` properties are not 3·((d+1)² − 1) for a degree d ≤ 3 (or not numbered 0…).
    #[error(
        "{file}: {count} f_rest properties do not make a spherical-harmonic degree 0–3 (0, 9, 24 or 45 expected)"
    )]
    InconsistentSh {
        /// The file.
        file: String,
        /// How many there are.
        count: usize,
    },
    /// The file ends before the data its header declares.
    #[error("{file}: truncated: {actual} of {expected} bytes (or rows) of vertex data")]
    Truncated {
        /// The file.
        file: String,
        /// Bytes (binary) or rows (ASCII) needed.
        expected: usize,
        /// Present.
        actual: usize,
    },
    /// The wgpu backend has no adapter, or the device failed.
    #[error("wgpu renderer: {problem}")]
    Gpu {
        /// What went wrong.
        problem: String,
    },
    /// A value is unusable (NaN, infinite, zero quaternion, inconsistent lengths).
    #[error("{file}: {problem}")]
    Invalid {
        /// The file or cloud.
        file: String,
        /// What is wrong.
        problem: String,
    },
}
