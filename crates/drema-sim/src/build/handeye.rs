//! Step 2b: the hand–eye refinement of a moving camera's scan (issue \[17\] point 2). A
//! camera carried by a link has one fixed transform `X = T_link_camera`; a published
//! calibration off by a few millimetres and tenths of a degree places every view slightly
//! wrong, and the views then disagree about the scene (objects shift, pieces of table and arm
//! become objects). Before fusion, `X` is refined as the shared unknown of every view: the
//! depth of each view, carried into its next three views' cameras at `T_world_link(view) · X`,
//! must match their depth. A moving camera that rides on no robot link (a tracked camera, an
//! orbit rig) has a mount calibration instead: its recorded poses are the "link" and `X` is a
//! correction in the camera frame that starts at the identity, the same unknown for every
//! view. Gauss–Newton with Huber weights on the depth residuals (numeric Jacobian in the six
//! parameters of a correction `X ← X · exp(δ)`), robot pixels left out (the arm moves).

use drema_core::camera::CameraFrame;
use drema_core::geometry::Pose;
use nalgebra::{Matrix6, Point2, Point3, Translation3, UnitQuaternion, Vector3, Vector6};
use rayon::prelude::*;

use super::robot::RobotPostures;
use super::views::View;

/// Residuals beyond this are not the same surface (occlusions, the moving arm), metres.
const TRUNCATE_M: f64 = 0.02;
/// Huber's threshold, metres.
const HUBER_M: f64 = 0.004;
/// Each view is compared with this many following views.
const NEIGHBOURS: usize = 3;
/// Samples per view.
const SAMPLES: usize = 600;

/// One residual per (view pair, sample), `None` where it compares nothing.
type Residuals = Vec<Option<f64>>;

/// What the refinement found.
#[derive(Debug, Clone, PartialEq)]
pub(super) struct HandEye {
    /// The link the camera rides on, or `camera <name> mount` for a moving camera on no link.
    pub link: String,
    /// The correction `X_published⁻¹ · X_refined` (camera frame).
    pub correction: Pose,
    /// RMS depth residual over the compared pixels before and after, metres.
    pub rms: (f64, f64),
    /// View pairs compared.
    pub pairs: usize,
}

/// What carries a moving camera: the carrier's pose in every view, the camera's transform on
/// it, and its name (the link, or `camera <name> mount`). `None` when the views come from more
/// than one camera or the camera stands still (nothing to refine against).
///
/// A camera that rides on link `wrist` at one fixed transform (within 1 mm and 0.1°) is carried
/// by that link; any other moving camera by its mount (its own recorded poses, transform the
/// identity).
fn carrier(
    views: &[View],
    postures: Option<&RobotPostures>,
    wrist: Option<&str>,
) -> Option<(Vec<Pose>, Pose, String)> {
    let name = &views.first()?.camera.name;
    if views.iter().any(|v| &v.camera.name != name) {
        return None;
    }
    let first = views[0].camera.t_world_camera.translation.vector;
    let moved = views
        .iter()
        .any(|v| (v.camera.t_world_camera.translation.vector - first).norm() > 0.01);
    if !moved {
        return None;
    }
    let on_link = |postures: &RobotPostures, wrist: &str| -> Option<(Vec<Pose>, Pose, String)> {
        let hand: Vec<Pose> = (0..views.len())
            .map(|i| {
                let links = &postures.at(i).links;
                links.iter().find(|(n, _)| n == wrist).map(|(_, p)| *p)
            })
            .collect::<Option<_>>()?;
        let x0 = hand[0].inverse() * views[0].camera.t_world_camera;
        let fixed = hand.iter().zip(views).all(|(h, v)| {
            let x = h.inverse() * v.camera.t_world_camera;
            (x.translation.vector - x0.translation.vector).norm() < 1e-3
                && x.rotation.angle_to(&x0.rotation) < 0.1f64.to_radians()
        });
        fixed.then(|| (hand, x0, wrist.to_string()))
    };
    postures
        .zip(wrist)
        .and_then(|(p, w)| on_link(p, w))
        .or_else(|| {
            Some((
                views.iter().map(|v| v.camera.t_world_camera).collect(),
                Pose::identity(),
                format!("camera {name} mount"),
            ))
        })
}

/// `p` moved by the six parameters `d` (rotation vector, then translation; right-multiplied).
fn perturbed(x: &Pose, d: &Vector6<f64>) -> Pose {
    let delta = Pose::from_parts(
        Translation3::new(d[3], d[4], d[5]),
        UnitQuaternion::from_scaled_axis(Vector3::new(d[0], d[1], d[2])),
    );
    x * delta
}

/// Refines the hand–eye (or mount) transform of a moving camera's scan (see the module docs):
/// `postures` and `wrist` are the robot's, where the scan has one (its pixels are left out).
/// Returns the views' refined cameras and what was found, or `None` when the views come from
/// several cameras or a still one, or nothing overlaps.
pub(super) fn refine_hand_eye(
    views: &[View],
    postures: Option<&RobotPostures>,
    wrist: Option<&str>,
    robot_margin: f64,
) -> Option<(Vec<CameraFrame>, HandEye)> {
    let (hand, x0, link) = carrier(views, postures, wrist)?;
    // Camera-frame samples of every view, the robot's pixels left out.
    let samples: Vec<Vec<Point3<f64>>> = views
        .par_iter()
        .enumerate()
        .map(|(i, v)| {
            let depth = v.depth;
            let (w, h) = (depth.width(), depth.height());
            let step = (((w * h) as f64 / SAMPLES as f64).sqrt().floor() as u32).max(1);
            let geometry = postures.map(|p| p.at(i));
            let mut out = Vec::new();
            for y in (0..h).step_by(step as usize) {
                for x in (0..w).step_by(step as usize) {
                    let Some(d) = depth.depth(x, y) else {
                        continue;
                    };
                    let world = v
                        .camera
                        .unproject_world(&Point2::new(x as f64, y as f64), d as f64);
                    if geometry.is_some_and(|g| g.nearest(&world, robot_margin).is_some()) {
                        continue;
                    }
                    out.push(v.camera.t_world_camera.inverse() * world);
                }
            }
            out
        })
        .collect();
    let pairs: Vec<(usize, usize)> = (0..views.len())
        .flat_map(|i| (i + 1..(i + 1 + NEIGHBOURS).min(views.len())).map(move |j| (i, j)))
        .collect();
    // Residuals (and which compare) for a hand–eye transform `x`; `keep` fixes the inliers.
    let residuals = |x: &Pose, keep: Option<&[bool]>| -> Vec<Option<f64>> {
        let per_pair: Vec<Vec<Option<f64>>> = pairs
            .par_iter()
            .map(|&(i, j)| {
                let t_ji = (hand[j] * x).inverse() * (hand[i] * x);
                let (b, depth) = (&views[j], views[j].depth);
                samples[i]
                    .iter()
                    .map(|p| {
                        let q = t_ji * p;
                        let px = b.camera.intrinsics.project(&q)?;
                        let z = depth.sample(px.x, px.y, 0.02)?;
                        Some(q.z - z)
                    })
                    .collect()
            })
            .collect();
        per_pair
            .into_iter()
            .flatten()
            .enumerate()
            .map(|(k, r)| match (r, keep) {
                (Some(r), Some(keep)) if keep[k] => Some(r),
                (Some(r), None) if r.abs() < TRUNCATE_M => Some(r),
                _ => None,
            })
            .collect()
    };
    let rms = |r: &[Option<f64>]| {
        let (s, n) = r
            .iter()
            .flatten()
            .fold((0.0, 0usize), |(s, n), v| (s + v * v, n + 1));
        (n > 0).then(|| (s / n as f64).sqrt())
    };
    let r0 = residuals(&x0, None);
    let keep: Vec<bool> = r0.iter().map(Option::is_some).collect();
    let before = rms(&r0)?;
    if keep.iter().filter(|k| **k).count() < 500 {
        return None;
    }
    let mut x = x0;
    let mut lambda = 1e-3;
    // The mean Huber loss over the residuals that exist (a sample carried off the next
    // view's image drops out rather than weighing as an outlier).
    let cost = |r: &[Option<f64>]| -> f64 {
        let (sum, n) = r.iter().flatten().fold((0.0, 0usize), |(s, n), &v| {
            // Huber, capped at the truncation: a sample that slides over a depth edge weighs
            // as an outlier, never more.
            let a = v.abs().min(TRUNCATE_M);
            let l = if a <= HUBER_M {
                0.5 * a * a
            } else {
                HUBER_M * (a - 0.5 * HUBER_M)
            };
            (s + l, n + 1)
        });
        if n == 0 {
            f64::INFINITY
        } else {
            sum / n as f64
        }
    };
    let mut current = residuals(&x, Some(&keep));
    for _ in 0..20 {
        // Central differences of the kept residuals (0.1 mm / 0.1 mrad: across the bilinear
        // sampling's kinks, not into the next pixel's noise).
        let h = 1e-4;
        let columns: Vec<[Residuals; 2]> = (0..6)
            .map(|a| {
                let mut d = Vector6::zeros();
                d[a] = h;
                let plus = residuals(&perturbed(&x, &d), Some(&keep));
                d[a] = -h;
                [plus, residuals(&perturbed(&x, &d), Some(&keep))]
            })
            .collect();
        let (mut jtj, mut jtr) = (Matrix6::<f64>::zeros(), Vector6::<f64>::zeros());
        for (k, r) in current.iter().enumerate() {
            let Some(r) = r.filter(|r| r.abs() < 0.5 * TRUNCATE_M) else {
                continue;
            };
            let mut row = Vector6::zeros();
            let mut ok = true;
            for a in 0..6 {
                match (columns[a][0][k], columns[a][1][k]) {
                    // A derivative across a depth edge is no derivative.
                    (Some(p), Some(m)) if (p - m).abs() < 0.5 * TRUNCATE_M => {
                        row[a] = (p - m) / (2.0 * h)
                    }
                    _ => ok = false,
                }
            }
            if !ok {
                continue;
            }
            let w = if r.abs() <= HUBER_M {
                1.0
            } else {
                HUBER_M / r.abs()
            };
            jtj += row * row.transpose() * w;
            jtr += row * (r * w);
        }
        let mut improved = false;
        for _ in 0..6 {
            let mut a = jtj;
            for d in 0..6 {
                a[(d, d)] *= 1.0 + lambda;
            }
            let Some(step) = a.cholesky().map(|c| c.solve(&(-jtr))) else {
                lambda *= 10.0;
                continue;
            };
            let candidate = perturbed(&x, &step);
            let r = residuals(&candidate, Some(&keep));
            if cost(&r) < cost(&current) {
                x = candidate;
                current = r;
                lambda = (lambda * 0.3).max(1e-9);
                improved = step.norm() > 1e-8;
                break;
            }
            lambda *= 10.0;
        }
        if !improved {
            break;
        }
    }
    let after = rms(&residuals(&x, None))?;
    let cameras = views
        .iter()
        .zip(&hand)
        .map(|(v, h)| CameraFrame {
            t_world_camera: h * x,
            ..v.camera.clone()
        })
        .collect();
    Some((
        cameras,
        HandEye {
            link,
            correction: x0.inverse() * x,
            rms: (before, after),
            pairs: pairs.len(),
        },
    ))
}
