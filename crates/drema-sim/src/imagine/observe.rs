//! Observations of an imagined episode: the demo's policy cameras (fixed, or riding on a robot
//! link) and the RGB-D rendering of every snapshot by splatting.

use std::collections::BTreeMap;

use drema_core::camera::CameraFrame;
use drema_core::episode::{CameraObservation, Episode};
use drema_core::geometry::Pose;
use drema_splat::cloud::GaussianCloud;
use drema_splat::filter::{gradient_filter, radius_outlier_removal};
use drema_splat::render::{RenderOptions, StaticLayer, render_layered};

use crate::world::{WorldModel, append};

use super::context::*;
use super::options::*;

/// Renders every snapshot from the demo's cameras into `episode`'s observations.
pub(super) fn render_observations(
    world: &WorldModel,
    demo: &DemoContext,
    scenery: &Scenery,
    options: &GenerateOptions,
    episode: &mut Episode,
) {
    let base_label = world.objects.len() as u16 + 1;
    // The background does not move during an episode: its projection into each fixed camera
    // is computed once (the images are the same as rendering everything together).
    let layer = StaticLayer::new(scenery.background.clone());
    let empty = GaussianCloud::new(scenery.background.kind, scenery.background.sh_degree);
    let rendered: Vec<Vec<CameraObservation>> = scenery
        .snapshots
        .iter()
        .map(|snap| {
            let mut cloud = world.compose_with(&empty, &snap.objects, &snap.links);
            let sh = cloud.sh_degree;
            for (k, d) in scenery.distractors.iter().enumerate() {
                if let Some(p) = snap.objects.get(&d.spec.name) {
                    let mut g = d.gaussians.clone();
                    g.transform(p, None);
                    g.labels = Some(vec![base_label + k as u16; g.len()]);
                    append(&mut cloud, &g, sh);
                }
            }
            let link_map: BTreeMap<String, Pose> = snap.links.iter().cloned().collect();
            let frames: Vec<CameraFrame> = demo
                .cameras
                .iter()
                .filter_map(|c| c.at(&link_map))
                .collect();
            let outs = render_layered(
                &layer,
                &cloud,
                &frames,
                &RenderOptions {
                    supersample: options.supersample.max(1),
                    ..RenderOptions::default()
                },
            );
            frames
                .into_iter()
                .zip(outs)
                .map(|(frame, out)| {
                    let (rgb, depth, mask) = out.to_images();
                    let depth = match options.depth_filter {
                        DepthFilter::None => depth,
                        DepthFilter::Radius => radius_outlier_removal(&depth, &frame, 0.05, 16),
                        DepthFilter::Gradient => gradient_filter(&depth, 0.05),
                    };
                    CameraObservation {
                        time_ns: snap.time_ns,
                        camera: frame,
                        rgb: Some(rgb),
                        depth: Some(depth),
                        mask: Some(mask),
                    }
                })
                .collect()
        })
        .collect();
    for o in rendered.into_iter().flatten() {
        episode
            .observations
            .entry(o.camera.name.clone())
            .or_default()
            .push(o);
    }
}
