//! Photometric optimisation of Gaussian clouds (issue \[16\]): the differentiable CPU
//! rasteriser, its analytic backward pass, and the parameters it differentiates.
//!
//! [`raster`] renders a [`Params`] cloud (f64: the optimiser's copy of a [`GaussianCloud`])
//! from one pinhole camera with exactly the rules of the reference renderer in
//! [`crate::render`] (3DGS EWA splatting with the 0.3 px² dilation, 2DGS ray–surfel
//! intersection with its screen-space low-pass filter, alpha ≥ 1/255, alpha ≤ 0.99, early stop
//! below transmittance 10⁻⁴, one sample per pixel at integer pixel coordinates) and returns
//! colour, alpha and expected depth with a [`raster::Tape`]; [`raster::backward`] turns the
//! gradients of a loss with respect to those images into gradients with respect to every
//! parameter: means, log-scales, quaternions, opacity logits and SH coefficients. [`loss`] is
//! 3DGS's photometric loss (with depth), [`fit`] the optimisation loop with density control,
//! and [`rigid`] poses a cloud held in its own frame (an object's, a link's) in the world and
//! takes the world-frame gradients back to that frame.

pub mod fit;
pub mod gpu;
pub mod loss;
pub mod raster;
pub mod rigid;

use crate::cloud::{GaussianCloud, SplatKind};
use crate::sh::coefficient_count;

/// A Gaussian cloud's optimisable parameters in f64, structure of arrays, in the conventions
/// of [`GaussianCloud`]: means in metres (world frame), natural-log σ per axis (metres; the
/// third unused for surfels), rotations as quaternions **x, y, z, w** (normalised where they
/// are used, so any non-zero value is valid), opacity logits, SH coefficients k-major
/// (`(sh_degree + 1)²` `[r, g, b]` per Gaussian). The same type holds their gradients.
#[derive(Debug, Clone, PartialEq)]
pub struct Params {
    /// 3DGS or 2DGS.
    pub kind: SplatKind,
    /// Stored SH degree, 0–3.
    pub sh_degree: usize,
    /// Centres, metres.
    pub means: Vec<[f64; 3]>,
    /// log σ per axis.
    pub log_scales: Vec<[f64; 3]>,
    /// Quaternions x, y, z, w (not necessarily unit).
    pub rotations: Vec<[f64; 4]>,
    /// Opacity logits.
    pub opacity_logits: Vec<f64>,
    /// SH coefficients, `len() · (sh_degree + 1)²` of `[r, g, b]`.
    pub sh: Vec<[f64; 3]>,
}

impl Params {
    /// No Gaussians, of `kind` at SH degree `sh_degree`.
    pub fn new(kind: SplatKind, sh_degree: usize) -> Self {
        Self {
            kind,
            sh_degree,
            means: Vec::new(),
            log_scales: Vec::new(),
            rotations: Vec::new(),
            opacity_logits: Vec::new(),
            sh: Vec::new(),
        }
    }

    /// Appends `other`'s Gaussians (same kind and degree).
    pub fn append(&mut self, other: Params) {
        self.means.extend(other.means);
        self.log_scales.extend(other.log_scales);
        self.rotations.extend(other.rotations);
        self.opacity_logits.extend(other.opacity_logits);
        self.sh.extend(other.sh);
    }

    /// The parameters of `cloud` (labels are not parameters: they stay with the cloud).
    pub fn from_cloud(cloud: &GaussianCloud) -> Self {
        let f = |v: &[f32]| -> Vec<f64> { v.iter().map(|&x| x as f64).collect() };
        Self {
            kind: cloud.kind,
            sh_degree: cloud.sh_degree,
            means: cloud.means.iter().map(|m| m.map(f64::from)).collect(),
            log_scales: cloud.log_scales.iter().map(|s| s.map(f64::from)).collect(),
            rotations: cloud.rotations.iter().map(|q| q.map(f64::from)).collect(),
            opacity_logits: f(&cloud.opacity_logits),
            sh: cloud.sh.iter().map(|c| c.map(f64::from)).collect(),
        }
    }

    /// Writes the parameters back into `cloud` (same length and degree), rotations
    /// normalised.
    pub fn write_to(&self, cloud: &mut GaussianCloud) {
        cloud.kind = self.kind;
        cloud.sh_degree = self.sh_degree;
        cloud.means = self.means.iter().map(|m| m.map(|v| v as f32)).collect();
        cloud.log_scales = self
            .log_scales
            .iter()
            .map(|s| s.map(|v| v as f32))
            .collect();
        cloud.rotations = self
            .rotations
            .iter()
            .map(|q| {
                let n = q.iter().map(|v| v * v).sum::<f64>().sqrt().max(1e-30);
                q.map(|v| (v / n) as f32)
            })
            .collect();
        cloud.opacity_logits = self.opacity_logits.iter().map(|&v| v as f32).collect();
        cloud.sh = self.sh.iter().map(|c| c.map(|v| v as f32)).collect();
    }

    /// Number of Gaussians.
    pub fn len(&self) -> usize {
        self.means.len()
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.means.is_empty()
    }

    /// SH coefficients per Gaussian.
    pub fn coefficients(&self) -> usize {
        coefficient_count(self.sh_degree)
    }

    /// All zeros, shaped like `self` (a gradient accumulator).
    pub fn zeros_like(&self) -> Self {
        let n = self.len();
        Self {
            kind: self.kind,
            sh_degree: self.sh_degree,
            means: vec![[0.0; 3]; n],
            log_scales: vec![[0.0; 3]; n],
            rotations: vec![[0.0; 4]; n],
            opacity_logits: vec![0.0; n],
            sh: vec![[0.0; 3]; self.sh.len()],
        }
    }

    /// Makes `self` a copy of `other`, reusing its allocations.
    pub fn copy_from(&mut self, other: &Self) {
        self.kind = other.kind;
        self.sh_degree = other.sh_degree;
        self.means.clone_from(&other.means);
        self.log_scales.clone_from(&other.log_scales);
        self.rotations.clone_from(&other.rotations);
        self.opacity_logits.clone_from(&other.opacity_logits);
        self.sh.clone_from(&other.sh);
    }

    /// `self += other` (same shape).
    pub fn add_assign(&mut self, other: &Self) {
        fn add<const N: usize>(a: &mut [[f64; N]], b: &[[f64; N]]) {
            for (x, y) in a.iter_mut().zip(b) {
                for (u, v) in x.iter_mut().zip(y) {
                    *u += v;
                }
            }
        }
        add(&mut self.means, &other.means);
        add(&mut self.log_scales, &other.log_scales);
        add(&mut self.rotations, &other.rotations);
        add(&mut self.sh, &other.sh);
        for (u, v) in self.opacity_logits.iter_mut().zip(&other.opacity_logits) {
            *u += v;
        }
    }
}
