//! Step 1, views: the scan's RGB-D observations, checked (sizes, intrinsics, poses that agree
//! with their neighbours), and their back-projected points.

use drema_core::camera::CameraFrame;
use drema_core::image::{DepthImage, RgbImage};
use nalgebra::{Point2, Point3};
use rayon::prelude::*;

use drema_core::episode::{Episode, EpisodeKind};

use super::options::*;
use super::robot::RobotPostures;

pub(super) struct View<'a> {
    /// When the view was taken, ns (its robot posture is the scan's step nearest in time).
    pub(super) time_ns: u64,
    pub(super) camera: &'a CameraFrame,
    pub(super) rgb: &'a RgbImage,
    pub(super) depth: &'a DepthImage,
    pub(super) mask: Option<&'a drema_core::image::MaskImage>,
}

/// Back-projected points of one view (every `stride`-th pixel).
pub(super) struct ViewPoints {
    pub(super) points: Vec<Point3<f64>>,
    pub(super) pixels: Vec<(u32, u32)>,
    pub(super) robot: Vec<bool>,
}

/// Refuses views whose depth does not reproject consistently onto either neighbour's.
pub(super) fn check_poses(
    views: &[View],
    options: &BuildOptions,
    file: &str,
) -> Result<(), BuildError> {
    let agreement = |a: &View, b: &View| -> Option<f64> {
        let (mut compared, mut agree) = (0usize, 0usize);
        let to_b = b.camera.t_world_camera.inverse();
        for y in (0..a.depth.height()).step_by(6) {
            for x in (0..a.depth.width()).step_by(6) {
                let Some(d) = a.depth.depth(x, y) else {
                    continue;
                };
                let p = a
                    .camera
                    .unproject_world(&Point2::new(x as f64, y as f64), d as f64);
                let q = to_b * p;
                let Some(px) = b.camera.intrinsics.project(&q) else {
                    continue;
                };
                let (u, v) = (px.x.round(), px.y.round());
                if u < 0.0 || v < 0.0 || u >= b.depth.width() as f64 || v >= b.depth.height() as f64
                {
                    continue;
                }
                let Some(db) = b.depth.depth(u as u32, v as u32) else {
                    continue;
                };
                compared += 1;
                if (db as f64 - q.z).abs() < (0.01f64).max(0.02 * q.z) {
                    agree += 1;
                }
            }
        }
        (compared >= 50).then(|| agree as f64 / compared as f64)
    };
    let pairs: Vec<Option<f64>> = (0..views.len().saturating_sub(1))
        .into_par_iter()
        .map(|i| agreement(&views[i], &views[i + 1]))
        .collect();
    for i in 0..views.len() {
        let before = if i > 0 { pairs[i - 1] } else { None };
        let after = pairs.get(i).copied().flatten();
        let best = match (before, after) {
            (None, None) => continue,
            (a, b) => a.unwrap_or(0.0).max(b.unwrap_or(0.0)),
        };
        if best < options.min_pose_agreement {
            return Err(BuildError::PosesDisagree {
                file: file.to_string(),
                view: i,
                agreement: best,
                threshold: options.min_pose_agreement,
            });
        }
    }
    Ok(())
}

/// The scan's views with RGB and depth, checked: a scan (not a demo), every view with both
/// images at its calibration's size, and at least `options.min_views` of them.
pub(super) fn collect_views<'a>(
    scan: &'a Episode,
    file: &str,
    options: &BuildOptions,
) -> Result<Vec<View<'a>>, BuildError> {
    if scan.metadata.kind != EpisodeKind::Scan {
        return Err(BuildError::Scan {
            file: file.to_string(),
            problem: "this is a demonstration episode (kind = episode), not a scan of a static scene (kind = scan)".into(),
        });
    }
    let mut views = Vec::new();
    for (name, list) in &scan.observations {
        for (index, o) in list.iter().enumerate() {
            let missing = |what| BuildError::MissingImage {
                file: file.to_string(),
                camera: name.clone(),
                index,
                what,
            };
            let depth = o.depth.as_ref().ok_or_else(|| missing("depth"))?;
            let rgb = o.rgb.as_ref().ok_or_else(|| missing("RGB"))?;
            if o.camera.intrinsics.validate().is_err()
                || rgb.width() != o.camera.width
                || depth.width() != o.camera.width
                || rgb.height() != o.camera.height
                || depth.height() != o.camera.height
            {
                return Err(BuildError::Scan {
                    file: file.to_string(),
                    problem: format!(
                        "view {index} of camera {name}: image sizes or intrinsics do not match its calibration"
                    ),
                });
            }
            views.push(View {
                time_ns: o.time_ns,
                camera: &o.camera,
                rgb,
                depth,
                mask: o.mask.as_ref(),
            });
        }
    }
    if views.len() < options.min_views {
        return Err(BuildError::TooFewViews {
            file: file.to_string(),
            found: views.len(),
            needed: options.min_views,
        });
    }
    Ok(views)
}

/// Every `options.stride`-th pixel with depth of every view, back-projected to the world, and
/// whether it lies within `options.robot_margin` of the robot's geometry.
pub(super) fn back_project(
    views: &[View],
    robot: Option<&RobotPostures>,
    options: &BuildOptions,
) -> Vec<ViewPoints> {
    let stride = options.stride.max(1);
    views
        .par_iter()
        .enumerate()
        .map(|(i, v)| {
            let geometry = robot.map(|r| r.at(i));
            let mut out = ViewPoints {
                points: Vec::new(),
                pixels: Vec::new(),
                robot: Vec::new(),
            };
            for y in (0..v.depth.height()).step_by(stride as usize) {
                for x in (0..v.depth.width()).step_by(stride as usize) {
                    if let Some(d) = v.depth.depth(x, y) {
                        let p = v
                            .camera
                            .unproject_world(&Point2::new(x as f64, y as f64), d as f64);
                        out.robot.push(
                            geometry.is_some_and(|g| g.nearest(&p, options.robot_margin).is_some()),
                        );
                        out.points.push(p);
                        out.pixels.push((x, y));
                    }
                }
            }
            out
        })
        .collect()
}

/// Per view, one object label per pixel (row-major, 0 = no object).
pub(super) type Labels = Vec<Vec<u16>>;
