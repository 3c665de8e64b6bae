//! Step 7, coverage: how much of each policy camera the finished model covers.

use drema_core::camera::CameraFrame;
use drema_splat::render::RenderOptions;

use crate::world::{CoverageRecord, WorldModel};

/// Per policy camera, the fraction of pixels the model covers (alpha > 0.5).
pub fn coverage(world: &WorldModel, cameras: &[CameraFrame]) -> Vec<CoverageRecord> {
    let out = world.render(cameras, &RenderOptions::native());
    cameras
        .iter()
        .zip(out)
        .map(|(c, r)| CoverageRecord {
            camera: c.name.clone(),
            fraction: r.alpha.iter().filter(|&&a| a > 0.5).count() as f64
                / r.alpha.len().max(1) as f64,
        })
        .collect()
}
