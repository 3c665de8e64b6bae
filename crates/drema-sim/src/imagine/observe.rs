//! Observations of an imagined episode: the demo's policy cameras (fixed, or riding on a robot
//! link) and the RGB-D rendering of every snapshot by splatting.

use std::collections::BTreeMap;

use drema_core::camera::CameraFrame;
use drema_core::episode::{CameraObservation, Episode};
use drema_core::geometry::Pose;
use drema_splat::cloud::GaussianCloud;
use drema_splat::filter::{gradient_filter, radius_outlier_removal};
use drema_splat::render::{RenderOptions, StaticLayer, render_layered};

use crate::world::{WorldModel, append, subset};

use super::context::*;
use super::options::*;

/// Accumulated opacity from which a pixel counts as drawn (its colour is mostly the scene's).
const DRAWN_ALPHA: f32 = 0.25;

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
    // The table patches under objects are drawn only once their object has moved: they are
    // not part of the static layer.
    // Flat objects (markers) stay where they are during an episode, so the table under them
    // is left out of the static layer once, from the first snapshot.
    let labels = scenery.background.labels.as_deref();
    let patch = |i: usize| labels.is_some_and(|l| l[i] != 0);
    let first = scenery
        .snapshots
        .first()
        .map(|s| s.objects.clone())
        .unwrap_or_default();
    let layer = StaticLayer::new(world.visible_background(
        &subset(&scenery.background, |i| !patch(i)),
        &first,
        &scenery.t_env,
    ));
    let patches = subset(&scenery.background, patch);
    let empty = GaussianCloud::new(scenery.background.kind, scenery.background.sh_degree);
    let rendered: Vec<Vec<CameraObservation>> = scenery
        .snapshots
        .iter()
        .map(|snap| {
            let mut cloud = world.compose_with(&empty, &snap.objects, &snap.links);
            let sh = cloud.sh_degree;
            let mut visible = world.visible_background(&patches, &snap.objects, &scenery.t_env);
            visible.labels = Some(vec![0; visible.len()]);
            append(&mut cloud, &visible, sh);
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
                    let (rgb, _, mask) = out.to_images();
                    // Where a pixel shows colour it has depth, as a depth camera's would.
                    let depth = out.depth_where_drawn(DRAWN_ALPHA);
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
