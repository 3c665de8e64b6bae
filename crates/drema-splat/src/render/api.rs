//! What every splat backend shares: the rendering rules (tile size, alpha threshold, dilation),
//! [`RenderOptions`], [`RenderOutput`] and the [`Renderer`] trait.

use drema_core::camera::CameraFrame;
use drema_core::image::{DepthImage, MaskImage, RgbImage};

use crate::SplatError;
use crate::cloud::GaussianCloud;

/// Screen tile size, pixels (as in 3DGS): 4 × 4 blocks of 4 × 4 pixels, a block's 16 pixels
/// being the 16 lanes of the compositing loop.
pub(crate) const TILE: usize = 16;
/// Contributions below this alpha are skipped (as in 3DGS).
pub(crate) const MIN_ALPHA: f32 = 1.0 / 255.0;
/// Alpha is capped so that no single Gaussian is fully opaque (as in 3DGS).
pub(super) const MAX_ALPHA: f32 = 0.99;
/// Compositing stops once transmittance falls below this.
pub(super) const MIN_TRANSMITTANCE: f32 = 1e-4;
/// Screen-space low-pass dilation added to every 2D covariance, px².
pub(crate) const DILATION: f64 = 0.3;

/// Rendering settings.
#[derive(Debug, Clone)]
pub struct RenderOptions {
    /// Gaussians nearer than this (metres along the optical axis) are not drawn. Small by
    /// default so that a wrist camera sees what is in front of it (DreMa used 0.2 m).
    pub near: f64,
    /// Gaussians farther than this are not drawn, metres.
    pub far: f64,
    /// Colour behind everything, RGB in 0–1.
    pub background: [f32; 3],
    /// Render at `supersample ×` the resolution and area-average down (1 = off; 4 by default,
    /// as DESIGN.md asks — the original DreMa stride-subsampled instead).
    pub supersample: u32,
}

impl Default for RenderOptions {
    fn default() -> Self {
        Self {
            near: 0.01,
            far: 100.0,
            background: [0.0; 3],
            supersample: 4,
        }
    }
}

impl RenderOptions {
    /// The defaults without supersampling: one sample per pixel, at its centre.
    pub fn native() -> Self {
        Self {
            supersample: 1,
            ..Self::default()
        }
    }
}

/// One rendered view; all buffers row-major, `width × height`.
#[derive(Debug, Clone, PartialEq)]
pub struct RenderOutput {
    /// Width, pixels.
    pub width: u32,
    /// Height, pixels.
    pub height: u32,
    /// Colour including the background, RGB in 0–1.
    pub color: Vec<[f32; 3]>,
    /// Accumulated opacity, 0–1.
    pub alpha: Vec<f32>,
    /// Opacity-weighted mean z-depth of the contributions, metres (0 where alpha is 0).
    pub depth_expected: Vec<f32>,
    /// z-depth where transmittance crosses ½, metres (0 where it never does).
    pub depth_median: Vec<f32>,
    /// Label of the strongest contribution (0 where none or unlabelled).
    pub labels: Vec<u16>,
}

impl RenderOutput {
    /// A `width × height` output with every value zero.
    pub(super) fn blank(width: u32, height: u32) -> Self {
        let n = width as usize * height as usize;
        Self {
            width,
            height,
            color: vec![[0.0; 3]; n],
            alpha: vec![0.0; n],
            depth_expected: vec![0.0; n],
            depth_median: vec![0.0; n],
            labels: vec![0; n],
        }
    }

    /// Sets pixel `i` (row-major).
    pub(super) fn set(&mut self, i: usize, (c, a, de, dm, l): Pixel) {
        self.color[i] = c;
        self.alpha[i] = a;
        self.depth_expected[i] = de;
        self.depth_median[i] = dm;
        self.labels[i] = l;
    }

    /// Depth wherever colour is drawn: the median depth, and where transmittance never crosses
    /// ½ but accumulated opacity reaches `min_alpha` (silhouettes, thin or sparse surfaces),
    /// the expected depth; 0 elsewhere. Metres, row-major.
    pub fn depth_where_drawn(&self, min_alpha: f32) -> DepthImage {
        let z = self
            .depth_median
            .iter()
            .zip(&self.depth_expected)
            .zip(&self.alpha)
            .map(|((&m, &e), &a)| {
                if m > 0.0 {
                    m
                } else if a >= min_alpha {
                    e
                } else {
                    0.0
                }
            })
            .collect();
        DepthImage::new(self.width, self.height, z).expect("sized")
    }

    /// RGB (8-bit), median depth (metres, 0 = none) and labels as drema images.
    pub fn to_images(&self) -> (RgbImage, DepthImage, MaskImage) {
        let rgb = self
            .color
            .iter()
            .flat_map(|c| c.map(|v| (v.clamp(0.0, 1.0) * 255.0).round() as u8))
            .collect();
        (
            RgbImage::new(self.width, self.height, rgb).expect("sized"),
            DepthImage::new(self.width, self.height, self.depth_median.clone()).expect("sized"),
            MaskImage::new(self.width, self.height, self.labels.clone()).expect("sized"),
        )
    }
}

/// One composited pixel: colour, alpha, expected depth, median depth, label.
pub(super) type Pixel = ([f32; 3], f32, f32, f32, u16);

/// `[f32; TILE]`: one value per pixel of a 4×4 block (or per block of a tile).
pub(super) type Lanes = [f32; TILE];

/// One interface for every splat backend (the CPU reference here, [`super::gpu::WgpuRenderer`]),
/// so callers and parity tests do not care which one runs.
pub trait Renderer: Send + Sync {
    /// Renders `cloud` (world frame) from every camera (`T_world_camera`); one output per
    /// camera at the camera's resolution.
    fn render(
        &self,
        cloud: &GaussianCloud,
        cameras: &[CameraFrame],
        options: &RenderOptions,
    ) -> Result<Vec<RenderOutput>, SplatError>;

    /// The backend in words (for logs and benchmark reports).
    fn describe(&self) -> String;
}
