//! The CPU reference renderer: [`render`] (prepare → project → sort → bin → tiles → downsample)
//! and [`StaticLayer`]/[`render_layered`], which reuse a static scene's projection.

use drema_core::camera::CameraFrame;
use rayon::prelude::*;

use super::api::*;
use super::project::*;
use super::supersample::*;
use super::tiles::*;
use crate::SplatError;
use crate::cloud::GaussianCloud;

/// The CPU reference renderer (see the module docs).
#[derive(Debug, Clone, Copy, Default)]
pub struct CpuRenderer;

impl Renderer for CpuRenderer {
    fn render(
        &self,
        cloud: &GaussianCloud,
        cameras: &[CameraFrame],
        options: &RenderOptions,
    ) -> Result<Vec<RenderOutput>, SplatError> {
        Ok(render(cloud, cameras, options))
    }

    fn describe(&self) -> String {
        format!("cpu ({} threads)", rayon::current_num_threads())
    }
}

/// Renders `cloud` from every camera (world-frame cloud, `T_world_camera` cameras) on the CPU.
pub fn render(
    cloud: &GaussianCloud,
    cameras: &[CameraFrame],
    options: &RenderOptions,
) -> Vec<RenderOutput> {
    let prepared = prepare(cloud);
    let k = options.supersample.max(1);
    let big: Vec<CameraFrame> = cameras.iter().map(|c| scaled(c, k)).collect();
    // All views projected in one pass over the cloud, then composited in parallel (and
    // each view's tiles in parallel too).
    project_sorted(cloud, &prepared, &big, options)
        .par_iter()
        .zip(&big)
        .map(|(sorted, camera)| composite(sorted, camera, options, k as usize))
        .collect()
}

/// Gaussians that stay put across many renders (a scene's background while its objects and
/// robot move): each camera's projection and depth order are computed once and reused, and
/// [`render_layered`] merges them with the moving Gaussians' — the same images as rendering
/// the concatenated cloud (static first), at a fraction of the projection cost.
pub struct StaticLayer {
    pub(super) cloud: GaussianCloud,
    pub(super) prepared: Vec<Prepared>,
    pub(super) cache: std::sync::Mutex<Vec<(CameraFrame, SortedSplats)>>,
}

/// A camera's front-to-back projected splats, shared between renders.
pub(super) type SortedSplats = std::sync::Arc<Sorted>;

impl StaticLayer {
    /// A layer of `cloud` (world frame). The cache keeps the last `8` cameras.
    pub fn new(cloud: GaussianCloud) -> Self {
        let prepared = prepare(&cloud);
        Self {
            cloud,
            prepared,
            cache: std::sync::Mutex::new(Vec::new()),
        }
    }

    /// Gaussians in the layer.
    pub fn len(&self) -> usize {
        self.cloud.len()
    }

    /// Whether the layer is empty.
    pub fn is_empty(&self) -> bool {
        self.cloud.is_empty()
    }

    pub(super) fn projected(&self, camera: &CameraFrame, options: &RenderOptions) -> SortedSplats {
        if let Some((_, p)) = self
            .cache
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .iter()
            .find(|(c, _)| c == camera)
        {
            return p.clone();
        }
        let p = std::sync::Arc::new(
            project_sorted(
                &self.cloud,
                &self.prepared,
                std::slice::from_ref(camera),
                options,
            )
            .pop()
            .expect("one projection per camera"),
        );
        let mut cache = self.cache.lock().unwrap_or_else(|e| e.into_inner());
        if cache.len() >= 8 {
            cache.remove(0);
        }
        cache.push((camera.clone(), p.clone()));
        p
    }
}

/// Renders `layer` and `moving` together (as if `moving` were appended to the layer's cloud)
/// from every camera; same outputs as [`render`] of the concatenation. `moving` must have the
/// layer's SH degree and kind.
pub fn render_layered(
    layer: &StaticLayer,
    moving: &GaussianCloud,
    cameras: &[CameraFrame],
    options: &RenderOptions,
) -> Vec<RenderOutput> {
    let prepared = prepare(moving);
    let k = options.supersample.max(1);
    let big: Vec<CameraFrame> = cameras.iter().map(|c| scaled(c, k)).collect();
    project_sorted(moving, &prepared, &big, options)
        .par_iter()
        .zip(&big)
        .map(|(dynamic, camera)| {
            let fixed = layer.projected(camera, options);
            let merged = Sorted::merge(&fixed, dynamic);
            composite(&merged, camera, options, k as usize)
        })
        .collect()
}
