//! `import ros2 --scan`: a bag in which one or more cameras move (a wrist camera) or stand
//! still → one `kind = scan` episode: the chosen frames with their poses (tf, interpolated at
//! each image's stamp) and the robot's joint state at each of them.

use std::collections::BTreeMap;
use std::path::Path;

use crate::camera::{CameraFrame, Distortion, PinholeIntrinsics};
use crate::episode::{
    CameraObservation, Episode, EpisodeKind, EpisodeMetadata, JointState, ObjectStates, Step,
};
use crate::geometry::Pose;
use crate::image::{DepthImage, MaskImage, RgbImage};

use super::align::*;
use super::decode::*;
use super::import::*;
use super::mapping::*;
use super::messages::*;
use super::report::*;

/// What became of one camera's frames in a scan import.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ScanFrames {
    /// The camera.
    pub camera: String,
    /// Colour frames in the bag.
    pub frames: usize,
    /// Frames without a depth frame, camera_info, pose or joint state within the tolerance,
    /// by reason.
    pub unmatched: BTreeMap<String, usize>,
    /// Frames dropped as blurred (gradient energy under `blur_ratio` × the camera's median).
    pub blurred: usize,
    /// Frames dropped as too close to a sharper kept frame (baseline and angle).
    pub redundant: usize,
    /// Frames kept.
    pub kept: usize,
    /// Whether the camera stood still (every sharp frame within the coverage rule's baseline
    /// and angle of its first): its sharpest `still_frames` are kept, for `build` to merge.
    pub still: bool,
}

/// One candidate frame.
struct Candidate<'a> {
    camera: usize,
    /// On the joint states' clock, ns.
    time: u64,
    rgb: &'a RgbImage,
    depth: &'a DepthImage,
    mask: Option<&'a MaskImage>,
    info: &'a CameraInfo,
    pose: Pose,
    joints: JointState,
    sharpness: f64,
}

/// Converts the scan bag at `bag` with `mapping` into one `kind = scan` episode (URDF not
/// attached) and a report whose `scan_frames` says what became of every camera's frames.
/// Every camera needs a colour and a depth topic; frames are chosen by `mapping.scan`. `robot`,
/// the robot's surface, lets a still camera's clock offset be measured (as in
/// [`import_ros2`](super::import_ros2)).
pub fn import_ros2_scan(
    bag: &Path,
    mapping: &Ros2Mapping,
    robot: Option<&super::clock::RobotSurfaceAccess>,
) -> Result<(Episode, Ros2Report), Ros2Error> {
    let bag_err = |problem: String| Ros2Error::Bag {
        path: bag.to_path_buf(),
        problem,
    };
    if mapping.cameras.is_empty() {
        return Err(bag_err(
            "the mapping names no [[cameras]] to scan with".into(),
        ));
    }
    if let Some(c) = mapping
        .cameras
        .iter()
        .find(|c| c.image.is_none() || c.depth.is_none())
    {
        return Err(bag_err(format!(
            "camera {:?}: a scan camera needs both `image` and `depth`",
            c.name
        )));
    }
    let BagData {
        mut report,
        tf,
        joints,
        infos,
        frames,
        ..
    } = read_bag(bag, mapping)?;
    report.clock_estimates = measure_clocks(mapping, &tf, &infos, &frames, &joints, robot);
    let measured = with_measured_offsets(mapping, &report.clock_estimates);
    let mapping = &measured;
    let tol = (mapping.tolerance_s * 1e9) as u64;
    let world = mapping.world_frame.as_str();
    let rule = &mapping.scan;

    let mut candidates: Vec<Candidate> = Vec::new();
    let mut summaries: Vec<ScanFrames> = Vec::new();
    for (ci, c) in mapping.cameras.iter().enumerate() {
        let mut summary = ScanFrames {
            camera: c.name.clone(),
            ..Default::default()
        };
        let list = |t: &Option<String>| {
            t.as_ref()
                .and_then(|t| frames.get(t))
                .map(Vec::as_slice)
                .unwrap_or(&[])
        };
        let depths: Vec<(u64, &DepthImage)> = list(&c.depth)
            .iter()
            .filter_map(|(t, f)| match f {
                Frame::Depth(i, _) => Some((*t, i)),
                _ => None,
            })
            .collect();
        let masks: Vec<(u64, &MaskImage)> = list(&c.mask)
            .iter()
            .filter_map(|(t, f)| match f {
                Frame::Mask(m) => Some((*t, m)),
                _ => None,
            })
            .collect();
        let info_list = infos.get(&c.camera_info).map(Vec::as_slice).unwrap_or(&[]);
        let offset = (c.stamp_offset_s.seconds() * 1e9).round() as i128;
        let mut mine = Vec::new();
        for (t, f) in list(&c.image) {
            let Frame::Rgb(rgb, header_frame) = f else {
                continue;
            };
            summary.frames += 1;
            let mut skip = |why: &str| *summary.unmatched.entry(why.to_string()).or_default() += 1;
            let Some(depth) = within(&depths, *t, tol) else {
                skip("no depth frame within the tolerance");
                continue;
            };
            let Some(info) = within(info_list, *t, tol) else {
                skip("no camera_info within the tolerance");
                continue;
            };
            // With a mask topic, every kept frame has its mask (build uses masks only when all
            // views have them).
            let mask = within(&masks, *t, tol).copied();
            if c.mask.is_some() && mask.is_none() {
                skip("no mask within the tolerance");
                continue;
            }
            if mask.is_some_and(|m| (m.width(), m.height()) != (info.width, info.height)) {
                return Err(bag_err(format!(
                    "camera {}: its mask is not {}×{} as camera_info says",
                    c.name, info.width, info.height
                )));
            }
            if (rgb.width(), rgb.height()) != (info.width, info.height)
                || (depth.width(), depth.height()) != (info.width, info.height)
            {
                return Err(bag_err(format!(
                    "camera {}: images are {}×{} (colour) and {}×{} (depth) but camera_info \
                     says {}×{}",
                    c.name,
                    rgb.width(),
                    rgb.height(),
                    depth.width(),
                    depth.height(),
                    info.width,
                    info.height
                )));
            }
            // The joint states' clock: a frame stamped t was taken at t + stamp_offset_s.
            let time = (*t as i128 + offset).max(0) as u64;
            let frame = c.frame.as_deref().filter(|f| !f.is_empty()).unwrap_or(
                if header_frame.is_empty() {
                    info.header.frame_id.as_str()
                } else {
                    header_frame.as_str()
                },
            );
            let Ok(pose) = tf.lookup(world, frame, time, tol) else {
                skip("no camera pose in tf at its stamp");
                continue;
            };
            let Some(joint_state) = joints_at(&joints, time, tol) else {
                skip("no joint state within the tolerance");
                continue;
            };
            mine.push(Candidate {
                camera: ci,
                time,
                rgb,
                depth,
                mask,
                info,
                pose,
                joints: joint_state,
                sharpness: gradient_energy(rgb),
            });
        }
        // Blur: under `blur_ratio` × the camera's median gradient energy.
        let mut energies: Vec<f64> = mine.iter().map(|m| m.sharpness).collect();
        energies.sort_by(f64::total_cmp);
        let median = energies.get(energies.len() / 2).copied().unwrap_or(0.0);
        let before = mine.len();
        mine.retain(|m| m.sharpness >= rule.blur_ratio * median);
        summary.blurred = before - mine.len();
        candidates.extend(mine);
        summaries.push(summary);
    }
    // A still camera (every sharp frame within the coverage rule's baseline and angle of its
    // first) keeps up to `still_frames` of its sharpest frames: `build` merges them into one
    // view of less noise (median depth).
    let min_angle = rule.min_angle_deg.to_radians();
    let axis = |p: &Pose| p.rotation * nalgebra::Vector3::z();
    let close = |a: &Pose, b: &Pose| {
        (a.translation.vector - b.translation.vector).norm() < rule.min_baseline_m
            && axis(a).angle(&axis(b)) < min_angle
    };
    let still: Vec<bool> = (0..mapping.cameras.len())
        .map(|ci| {
            let mut mine = candidates.iter().filter(|c| c.camera == ci);
            let first = mine.next().map(|c| c.pose);
            first.is_some_and(|f| mine.all(|c| close(&c.pose, &f)))
        })
        .collect();
    // Coverage: sharpest first, a frame is kept when it differs from every kept one.
    candidates.sort_by(|a, b| b.sharpness.total_cmp(&a.sharpness));
    let mut kept: Vec<Candidate> = Vec::new();
    let mut still_kept = vec![0usize; mapping.cameras.len()];
    for c in candidates {
        if still[c.camera] {
            if still_kept[c.camera] < rule.still_frames.max(1) {
                still_kept[c.camera] += 1;
                kept.push(c);
            } else {
                summaries[c.camera].redundant += 1;
            }
            continue;
        }
        let distinct = kept
            .iter()
            .filter(|k| !still[k.camera])
            .all(|k| !close(&c.pose, &k.pose));
        if distinct {
            kept.push(c);
        } else {
            summaries[c.camera].redundant += 1;
        }
    }
    kept.sort_by_key(|c| (c.time, c.camera));
    if kept.is_empty() {
        return Err(bag_err(format!(
            "no frame could be used for the scan: {}",
            summaries
                .iter()
                .map(|s| format!("{}: {} frames, {:?}", s.camera, s.frames, s.unmatched))
                .collect::<Vec<_>>()
                .join("; ")
        )));
    }

    let mut meta = EpisodeMetadata::new(&mapping.task, &mapping.instruction, mapping.variation);
    meta.kind = EpisodeKind::Scan;
    meta.mask_labels = mapping.mask_labels.clone();
    let mut episode = Episode::new(meta);
    for c in &kept {
        summaries[c.camera].kept += 1;
        let camera = &mapping.cameras[c.camera];
        let distortion = Distortion::from_ros(&c.info.distortion_model, &c.info.d)
            .map_err(|e| bag_err(format!("{}: {e}", camera.camera_info)))?;
        let mut intrinsics =
            PinholeIntrinsics::new(c.info.k[0], c.info.k[4], c.info.k[2], c.info.k[5]);
        intrinsics.distortion = distortion;
        episode
            .observations
            .entry(camera.name.clone())
            .or_default()
            .push(CameraObservation {
                time_ns: c.time,
                camera: CameraFrame {
                    name: camera.name.clone(),
                    t_world_camera: c.pose,
                    intrinsics,
                    width: c.info.width,
                    height: c.info.height,
                },
                rgb: Some(c.rgb.clone()),
                depth: Some(c.depth.clone()),
                mask: c.mask.cloned(),
            });
        // The robot's joint state at every kept frame (one step per distinct time).
        if episode.steps.last().is_none_or(|s| s.time_ns != c.time) {
            episode.steps.push(Step {
                time_ns: c.time,
                joints: c.joints.clone(),
                links: BTreeMap::new(),
                objects: ObjectStates::new(),
            });
        }
    }
    for (summary, still) in summaries.iter_mut().zip(&still) {
        summary.still = *still;
    }
    report.scan_frames = summaries;
    Ok((episode, report))
}

/// Mean squared intensity gradient (central differences of the grey image, 0–255 scale): high
/// for sharp frames, low for motion-blurred or defocused ones.
pub(super) fn gradient_energy(rgb: &RgbImage) -> f64 {
    let (w, h) = (rgb.width() as usize, rgb.height() as usize);
    if w < 3 || h < 3 {
        return 0.0;
    }
    let grey: Vec<f64> = rgb
        .data()
        .chunks_exact(3)
        .map(|p| 0.299 * p[0] as f64 + 0.587 * p[1] as f64 + 0.114 * p[2] as f64)
        .collect();
    let mut sum = 0.0;
    for y in 1..h - 1 {
        for x in 1..w - 1 {
            let gx = (grey[y * w + x + 1] - grey[y * w + x - 1]) * 0.5;
            let gy = (grey[(y + 1) * w + x] - grey[(y - 1) * w + x]) * 0.5;
            sum += gx * gx + gy * gy;
        }
    }
    sum / ((w - 2) * (h - 2)) as f64
}
