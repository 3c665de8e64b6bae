//! Step 2c: the extrinsics of fixed cameras, refined against the robot (issue \[17\] point 2,
//! "per view for fixed ones"). A still camera's pose comes from an extrinsic calibration; off
//! by a few millimetres and tenths of a degree, each camera misplaces the scene its own way and
//! the views disagree (objects shrink where they carve each other, or move). The robot is a
//! calibration target every camera of a rig sees, at a joint state the scan records, with its
//! surface known from the URDF: each view's robot pixels must lie on the robot's visual surface.
//! Point-to-plane ICP (robust, 15 iterations) against samples of that surface 2 mm apart with
//! their normals, one rigid correction per view.

use drema_core::camera::CameraFrame;
use drema_core::geometry::Pose;
use nalgebra::{Matrix6, Point2, Point3, Translation3, UnitQuaternion, Vector3, Vector6};
use rayon::prelude::*;

use crate::robot::{RobotModel, RobotSurface};

use super::robot::RobotPostures;
use super::views::View;

/// Spacing of the surface samples, metres.
const SPACING: f64 = 0.002;
/// A view needs this many robot pixels to be refined.
const MIN_POINTS: usize = 300;
/// Pairs farther apart than this are not the same surface: first and last iterations, metres.
const REACH: [f64; 2] = [0.03, 0.008];
/// Huber's threshold, metres.
const HUBER_M: f64 = 0.002;

/// What the refinement of one view found.
#[derive(Debug, Clone, PartialEq)]
pub(super) struct ViewCorrection {
    /// The view's index.
    pub view: usize,
    /// The refined camera.
    pub camera: CameraFrame,
    /// The correction `T_recorded⁻¹ · T_refined` (camera frame).
    pub correction: Pose,
    /// RMS point-to-plane distance of the robot pixels before and after, metres.
    pub rms: (f64, f64),
    /// Robot pixels used.
    pub points: usize,
}

/// Refines each view's camera against the robot (see the module docs), for a scan whose robot
/// stands still; `None` where the robot has no visual surface. Views with fewer than 300
/// robot pixels are left out.
pub(super) fn refine_against_robot(
    views: &[View],
    model: &RobotModel,
    postures: &RobotPostures,
    robot_margin: f64,
) -> Option<Vec<ViewCorrection>> {
    if postures.moves() {
        return None;
    }
    // The build's world frame is the robot's base frame (its base at the identity).
    let surface = RobotSurface::new(model, SPACING).ok()?;
    let geometry = postures.first();
    let joints = &geometry.joints;
    let out = views
        .par_iter()
        .enumerate()
        .filter_map(|(i, v)| {
            // The view's robot pixels, camera frame (about 4 000 of them).
            let (w, h) = (v.depth.width(), v.depth.height());
            let step = (((w * h) as f64 / 20_000.0).sqrt().floor() as u32).max(1);
            let mut local = Vec::new();
            for y in (0..h).step_by(step as usize) {
                for x in (0..w).step_by(step as usize) {
                    let Some(d) = v.depth.depth(x, y) else {
                        continue;
                    };
                    let p = v
                        .camera
                        .intrinsics
                        .unproject(&Point2::new(x as f64, y as f64), d as f64);
                    if geometry
                        .nearest(&(v.camera.t_world_camera * p), robot_margin)
                        .is_some()
                    {
                        local.push(p);
                    }
                }
            }
            if local.len() < MIN_POINTS {
                return None;
            }
            let world =
                |pose: &Pose| -> Vec<Point3<f64>> { local.iter().map(|p| pose * p).collect() };
            let rms = |pose: &Pose, reach: f64| -> Option<f64> {
                let r = surface.residuals(model, joints, &world(pose), reach);
                let (s, n) = r
                    .iter()
                    .flatten()
                    .fold((0.0, 0usize), |(s, n), r| (s + r * r, n + 1));
                (n > 0).then(|| (s / n as f64).sqrt())
            };
            let start = v.camera.t_world_camera;
            let before = rms(&start, REACH[1])?;
            let mut pose = start;
            for it in 0..15 {
                let reach = if it < 5 { REACH[0] } else { REACH[1] };
                let (mut a, mut b) = (Matrix6::<f64>::zeros(), Vector6::<f64>::zeros());
                let mut used = 0usize;
                let points = world(&pose);
                for (q, near) in points
                    .iter()
                    .zip(surface.nearest(model, joints, &points, reach))
                {
                    let Some((r, n)) = near else {
                        continue;
                    };
                    // r + (q × n)·ω + n·t for a small world motion (ω, t) of the points.
                    let c = q.coords.cross(&n);
                    let row = Vector6::new(c.x, c.y, c.z, n.x, n.y, n.z);
                    let wgt = if r.abs() <= HUBER_M {
                        1.0
                    } else {
                        HUBER_M / r.abs()
                    };
                    a += row * row.transpose() * wgt;
                    b += row * (r * wgt);
                    used += 1;
                }
                if used < MIN_POINTS {
                    return None;
                }
                let step = a.cholesky()?.solve(&(-b));
                let motion = Pose::from_parts(
                    Translation3::new(step[3], step[4], step[5]),
                    UnitQuaternion::from_scaled_axis(Vector3::new(step[0], step[1], step[2])),
                );
                pose = motion * pose;
                if step.norm() < 1e-7 {
                    break;
                }
            }
            let after = rms(&pose, REACH[1])?;
            Some(ViewCorrection {
                view: i,
                camera: CameraFrame {
                    t_world_camera: pose,
                    ..v.camera.clone()
                },
                correction: start.inverse() * pose,
                rms: (before, after),
                points: local.len(),
            })
        })
        .collect();
    Some(out)
}
