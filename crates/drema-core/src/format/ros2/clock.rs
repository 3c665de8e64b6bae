//! Temporal calibration from the data itself (issue \[17\] point 1): how far a camera's stamps
//! are off the joint states' clock, measured from motion — never from log times, whose
//! differences between streams are mostly transport latency.
//!
//! For a camera that moves in tf (on the arm), the offset `δ` that makes consecutive depth
//! frames most consistent under the tf poses at `stamp + δ`: the pixels of one frame
//! back-projected, carried into the next frame's camera and compared with its depth (the mean
//! of truncated absolute depth residuals), over a 1-D search of ±100 ms in 2 ms steps refined
//! to 0.1 ms. The uncertainty is the spread of the estimates of eight disjoint blocks of frame
//! pairs (its standard error).
//!
//! A camera that stands still in tf has no such signal ([`estimate`] returns `None` for it).
//! With the robot's surface ([`RobotSurfaceAccess`], from its URDF) it has another one: the
//! arm in front of the background — pixels 3 cm or more nearer than the median depth over the
//! frames — must lie on the robot's visual surface posed at the joint state of `stamp + δ`
//! ([`estimate_still`]): the mean of absolute point-to-surface distances truncated at 2 cm,
//! over the same ±100 ms search (5 ms steps refined to 0.2 ms), its uncertainty from eight
//! blocks of frames.

use nalgebra::Point3;

use super::decode::Frame;
use super::tf::TfTree;
use crate::episode::JointState;
use crate::geometry::Pose;
use crate::image::DepthImage;

/// The search range either side of zero, s.
pub const SEARCH_S: f64 = 0.1;
/// Residuals are truncated here, metres (occlusion edges, holes).
const TRUNCATE_M: f64 = 0.02;
/// Disjoint blocks of frame pairs for the uncertainty.
const BLOCKS: usize = 8;

/// A camera's clock offset measured from motion.
#[derive(Debug, Clone, PartialEq)]
pub struct ClockEstimate {
    /// The camera (the mapping's name).
    pub camera: String,
    /// The `stamp_offset_s` that makes its frames agree with the joint states' clock: a frame
    /// stamped `s` was taken at `s + offset_s`, s.
    pub offset_s: f64,
    /// One standard error of the estimate, s.
    pub uncertainty_s: f64,
    /// Consecutive frame pairs compared (a moving camera), or frames compared (a still one).
    pub pairs: usize,
    /// How it was measured ("depth consistency of consecutive frames under the tf poses").
    pub method: String,
}

/// Pinhole constants of the depth frames.
pub(super) struct Pinhole {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
}

/// One depth frame: its stamp and image.
struct DepthFrame<'a> {
    stamp: u64,
    depth: &'a DepthImage,
    /// Camera-frame points of a grid of its pixels with depth.
    points: Vec<Point3<f64>>,
}

/// The clock offset of a camera whose depth frames are `frames` (its depth topic, stamps in
/// ns), optical frame `frame` in tf, intrinsics `k`, with tf `tf` in `world`. `None` when the
/// camera does not move in tf over the frames, or when it has fewer than 9 depth frames.
pub(super) fn estimate(
    camera: &str,
    frames: &[(u64, Frame)],
    frame: &str,
    k: &Pinhole,
    tf: &TfTree,
    world: &str,
    tolerance: u64,
) -> Option<ClockEstimate> {
    let mut depth: Vec<DepthFrame<'_>> = frames
        .iter()
        .filter_map(|(t, f)| match f {
            Frame::Depth(d, _) => Some(DepthFrame {
                stamp: *t,
                depth: d,
                points: Vec::new(),
            }),
            _ => None,
        })
        .collect();
    depth.sort_by_key(|d| d.stamp);
    depth.dedup_by_key(|d| d.stamp);
    if depth.len() < 9 {
        return None;
    }
    let margin = (SEARCH_S * 1e9) as u64 + tolerance;
    let pose = |t: u64| tf.lookup(world, frame, t, margin).ok();
    // Does the camera move in tf? Some frame more than 1 cm or 1° from the first.
    let first = pose(depth[0].stamp)?;
    let moves = depth.iter().any(|d| {
        pose(d.stamp).is_some_and(|p| {
            (p.translation.vector - first.translation.vector).norm() > 0.01
                || p.rotation.angle_to(&first.rotation) > 1f64.to_radians()
        })
    });
    if !moves {
        return None;
    }
    // About 2 000 samples per frame.
    for d in &mut depth {
        let (w, h) = (d.depth.width(), d.depth.height());
        let step = (((w * h) as f64 / 2000.0).sqrt().floor() as usize).max(1);
        for y in (0..h).step_by(step) {
            for x in (0..w).step_by(step) {
                if let Some(z) = d.depth.depth(x, y) {
                    let z = z as f64;
                    d.points.push(Point3::new(
                        (x as f64 - k.cx) / k.fx * z,
                        (y as f64 - k.cy) / k.fy * z,
                        z,
                    ));
                }
            }
        }
    }
    let pairs = depth.len() - 1;
    let block_of = |i: usize| i * BLOCKS / pairs;
    // Per block: Σ truncated |residual| and the count, at δ (ns), over the pairs `wanted` takes.
    let sums = |delta_ns: i64, wanted: &dyn Fn(usize) -> bool| -> [(f64, usize); BLOCKS] {
        let at = |t: u64| pose((t as i64 + delta_ns).max(0) as u64);
        let mut out = [(0.0, 0usize); BLOCKS];
        for i in (0..pairs).filter(|&i| wanted(block_of(i))) {
            let (Some(ti), Some(tj)) = (at(depth[i].stamp), at(depth[i + 1].stamp)) else {
                continue;
            };
            let t_ji: Pose = tj.inverse() * ti;
            let dj = depth[i + 1].depth;
            let slot = &mut out[block_of(i)];
            for p in &depth[i].points {
                let q = t_ji * p;
                if q.z <= 1e-3 {
                    continue;
                }
                let u = k.fx * q.x / q.z + k.cx;
                let v = k.fy * q.y / q.z + k.cy;
                if let Some(z) = dj.sample(u, v, 0.02) {
                    slot.0 += (q.z - z).abs().min(TRUNCATE_M);
                    slot.1 += 1;
                }
            }
        }
        out
    };
    let mean = |s: &[(f64, usize)]| {
        let (sum, n) = s.iter().fold((0.0, 0), |(a, b), (c, d)| (a + c, b + d));
        (n > 0).then(|| sum / n as f64)
    };
    // The coarse grid, every block at once.
    let reach = (SEARCH_S * 1e9) as i64;
    let grid: Vec<(i64, [(f64, usize); BLOCKS])> = (-50..=50)
        .map(|s| {
            let d = s * reach / 50;
            (d, sums(d, &|_| true))
        })
        .collect();
    // Refined around the grid's best in 0.5 ms then 0.1 ms steps, for all pairs (`None`) or
    // one block.
    let refine = |block: Option<usize>| -> Option<f64> {
        let wanted = |b: usize| block.is_none_or(|k| k == b);
        let pick = |s: &[(f64, usize); BLOCKS]| match block {
            None => mean(s),
            Some(b) => mean(&s[b..=b]),
        };
        let mut centre = grid
            .iter()
            .filter_map(|(d, s)| Some((*d, pick(s)?)))
            .min_by(|a, b| a.1.total_cmp(&b.1))?
            .0;
        for step in [500_000i64, 100_000] {
            centre = (-5..=5)
                .filter_map(|s| {
                    let d = centre + s * step;
                    Some((d, pick(&sums(d, &wanted))?))
                })
                .min_by(|a, b| a.1.total_cmp(&b.1))?
                .0;
        }
        Some(centre as f64 * 1e-9)
    };
    let offset_s = refine(None)?;
    let blocks: Vec<f64> = (0..BLOCKS).filter_map(|b| refine(Some(b))).collect();
    let uncertainty_s = standard_error(&blocks);
    Some(ClockEstimate {
        camera: camera.to_string(),
        offset_s,
        uncertainty_s: uncertainty_s.max(1e-4),
        pairs,
        method: "depth consistency of consecutive frames under the tf poses".into(),
    })
}

/// The robot's surface as a still camera's clock estimate needs it (see [`estimate_still`]):
/// the tf frame its points are given in (the robot description's base link), and for a joint
/// state and points in that frame, each point's signed distance to the robot's visual surface
/// (metres, `None` beyond 2 cm).
pub struct RobotSurfaceAccess<'a> {
    /// The frame of the points, in tf.
    pub base_link: String,
    /// Signed distances of `points` to the surface of the robot at `joints`.
    #[allow(clippy::type_complexity)]
    pub residuals: &'a (dyn Fn(&JointState, &[Point3<f64>]) -> Vec<Option<f64>> + Sync),
}

/// Residuals beyond this say the point is not the robot's, metres.
const ROBOT_REACH_M: f64 = 0.02;
/// Foreground points per frame.
const STILL_POINTS: usize = 800;
/// A foreground point this near the robot's surface is on it, metres.
const ON_SURFACE_M: f64 = 0.01;
/// The fraction of the foreground on the robot's surface at the best offset below which the
/// foreground is not the arm and nothing is estimated.
const MIN_ON_SURFACE: f64 = 0.5;

/// The clock offset of a still camera (see the module docs): the `δ` that puts the arm's pixels
/// of every depth frame on the robot's visual surface at the joint state of `stamp + δ`.
/// `frames` is its depth topic (stamps in ns), `frame` its optical frame in tf, `joints_at`
/// the joint state at a time. `None` with fewer than 20 frames, no pose for the camera or the
/// robot's base in tf, no frame with anything in front of the background, or when at the best
/// offset under half of that foreground lies on the robot's surface (it is not the arm).
#[allow(clippy::too_many_arguments)]
pub(super) fn estimate_still(
    camera: &str,
    frames: &[(u64, Frame)],
    frame: &str,
    k: &Pinhole,
    tf: &TfTree,
    world: &str,
    tolerance: u64,
    joints_at: &(dyn Fn(u64) -> Option<JointState> + Sync),
    robot: &RobotSurfaceAccess,
) -> Option<ClockEstimate> {
    let mut depth: Vec<(u64, &DepthImage)> = frames
        .iter()
        .filter_map(|(t, f)| match f {
            Frame::Depth(d, _) => Some((*t, d)),
            _ => None,
        })
        .collect();
    depth.sort_by_key(|d| d.0);
    depth.dedup_by_key(|d| d.0);
    if depth.len() < 20 {
        return None;
    }
    let margin = (SEARCH_S * 1e9) as u64 + tolerance;
    let t_world_camera = tf.lookup(world, frame, depth[0].0, margin).ok()?;
    let (w, h) = (depth[0].1.width(), depth[0].1.height());
    let step = (((w * h) as f64 / 20000.0).sqrt().floor() as u32).max(1);
    let grid: Vec<(u32, u32)> = (0..h)
        .step_by(step as usize)
        .flat_map(|y| (0..w).step_by(step as usize).map(move |x| (x, y)))
        .collect();
    // The background: per pixel the median depth over the frames (the arm moves through it).
    let background: Vec<Option<f32>> = grid
        .iter()
        .map(|&(x, y)| {
            let mut v: Vec<f32> = depth.iter().filter_map(|(_, d)| d.depth(x, y)).collect();
            v.sort_by(f32::total_cmp);
            (v.len() * 2 > depth.len()).then(|| v[v.len() / 2])
        })
        .collect();
    // Each frame's foreground — pixels 3 cm or more in front of the background — in the
    // robot's base frame, evenly thinned to `STILL_POINTS`.
    let frames_points: Vec<(u64, Vec<Point3<f64>>)> = depth
        .iter()
        .filter_map(|(t, d)| {
            if d.width() != w || d.height() != h {
                return None;
            }
            let t_world_base = tf.lookup(world, &robot.base_link, *t, margin).ok()?;
            let to_base = t_world_base.inverse() * t_world_camera;
            let all: Vec<Point3<f64>> = grid
                .iter()
                .zip(&background)
                .filter_map(|(&(x, y), b)| {
                    let z = d.depth(x, y)?;
                    if b.is_some_and(|b| z > b - 0.03) {
                        return None;
                    }
                    let z = z as f64;
                    Some(
                        to_base
                            * Point3::new(
                                (x as f64 - k.cx) / k.fx * z,
                                (y as f64 - k.cy) / k.fy * z,
                                z,
                            ),
                    )
                })
                .collect();
            if all.len() < 20 {
                return None;
            }
            let every = all.len().div_ceil(STILL_POINTS);
            Some((*t, all.into_iter().step_by(every).collect()))
        })
        .collect();
    if frames_points.len() < 9 {
        return None;
    }
    let n = frames_points.len();
    let block_of = |i: usize| i * BLOCKS / n;
    // Mean truncated |residual| at δ (ns) over the frames `wanted` takes.
    let score = |delta: i64, wanted: &(dyn Fn(usize) -> bool + Sync)| -> Option<f64> {
        let (sum, count) = frames_points
            .iter()
            .enumerate()
            .filter(|(i, _)| wanted(block_of(*i)))
            .filter_map(|(_, (t, pts))| {
                let joints = joints_at((*t as i64 + delta).max(0) as u64)?;
                let r = (robot.residuals)(&joints, pts);
                Some(r.iter().fold((0.0, 0usize), |(s, c), r| {
                    (
                        s + r.map_or(ROBOT_REACH_M, |r| r.abs().min(ROBOT_REACH_M)),
                        c + 1,
                    )
                }))
            })
            .fold((0.0, 0usize), |a, b| (a.0 + b.0, a.1 + b.1));
        (count > 0).then(|| sum / count as f64)
    };
    let search = |centre: i64, step: i64, count: i64, wanted: &(dyn Fn(usize) -> bool + Sync)| {
        (-count..=count)
            .map(|s| centre + s * step)
            .filter(|d| d.abs() <= (SEARCH_S * 1e9) as i64 + step)
            .filter_map(|d| Some((d, score(d, wanted)?)))
            .min_by(|a, b| a.1.total_cmp(&b.1))
            .map(|(d, _)| d)
    };
    let all = |_: usize| true;
    let mut best = search(0, 5_000_000, 20, &all)?;
    for step in [1_000_000i64, 200_000] {
        best = search(best, step, 5, &all)?;
    }
    // The foreground must be the arm: at the best offset most of it lies on the robot's
    // surface. Depth that moves for another reason (a person, a drifting sensor) has a best
    // offset too, and it means nothing.
    let (on, total) = frames_points
        .iter()
        .filter_map(|(t, pts)| {
            let joints = joints_at((*t as i64 + best).max(0) as u64)?;
            let r = (robot.residuals)(&joints, pts);
            Some((
                r.iter()
                    .flatten()
                    .filter(|r| r.abs() < ON_SURFACE_M)
                    .count(),
                r.len(),
            ))
        })
        .fold((0usize, 0usize), |a, b| (a.0 + b.0, a.1 + b.1));
    if (on as f64) < MIN_ON_SURFACE * total as f64 {
        return None;
    }
    let blocks: Vec<f64> = (0..BLOCKS)
        .filter_map(|b| {
            let mine = move |i: usize| i == b;
            let mine = &mine as &(dyn Fn(usize) -> bool + Sync);
            let mut c = search(best, 1_000_000, 5, mine)?;
            c = search(c, 200_000, 5, mine)?;
            Some(c as f64 * 1e-9)
        })
        .collect();
    let uncertainty_s = standard_error(&blocks);
    Some(ClockEstimate {
        camera: camera.to_string(),
        offset_s: best as f64 * 1e-9,
        uncertainty_s: uncertainty_s.max(1e-4),
        pairs: n,
        method: "the arm's depth on the URDF's surface at the joint states (a still camera)".into(),
    })
}

/// The standard error of the mean of the blocks' estimates (infinite from fewer than two).
fn standard_error(blocks: &[f64]) -> f64 {
    if blocks.len() < 2 {
        return f64::INFINITY;
    }
    let m = blocks.iter().sum::<f64>() / blocks.len() as f64;
    let var = blocks.iter().map(|b| (b - m).powi(2)).sum::<f64>() / (blocks.len() - 1) as f64;
    (var / blocks.len() as f64).sqrt()
}
