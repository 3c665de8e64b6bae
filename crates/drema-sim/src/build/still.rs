//! Step 1a, still cameras: a fixed camera records the same view many times, each frame with
//! its own sensor noise. Its run of frames from one pose, the robot still, becomes one view:
//! per pixel the median depth of the frames that read one (at least half must), averaged
//! over the readings within 5 mm or 1 % of it (axial noise falls by about √frames, a flying
//! pixel or a one-frame hole goes), the mean colour, and the most frequent mask label
//! (issue \[17\] point 4).

use std::borrow::Cow;

use drema_core::episode::{CameraObservation, Episode};
use drema_core::image::{DepthImage, MaskImage, RgbImage};

use crate::world::StillCameraRecord;

/// Two frames are from one pose within this, metres and radians.
const SAME_PLACE_M: f64 = 1e-3;
/// See `SAME_PLACE_M` (0.1°).
const SAME_ANGLE_RAD: f64 = 0.001_745;
/// Joint positions that differ by less than this are the same posture, radians or metres.
const SAME_JOINTS: f64 = 1e-3;

/// Whether `o` has colour and depth (and a mask, if any) at its camera's size.
fn fits(o: &CameraObservation) -> bool {
    let size = (o.camera.width, o.camera.height);
    o.rgb
        .as_ref()
        .is_some_and(|i| (i.width(), i.height()) == size)
        && o.depth
            .as_ref()
            .is_some_and(|i| (i.width(), i.height()) == size)
        && o.mask
            .as_ref()
            .is_none_or(|i| (i.width(), i.height()) == size)
}

/// `scan` with every run of still frames merged into one view (see the module docs), and the
/// cameras that had frames merged; the scan itself (borrowed) when no camera has two frames
/// from one pose.
pub(super) fn merge_still_frames(scan: &Episode) -> (Cow<'_, Episode>, Vec<StillCameraRecord>) {
    let posture = |time: u64| {
        scan.steps
            .iter()
            .min_by_key(|s| s.time_ns.abs_diff(time))
            .map(|s| &s.joints)
    };
    let same = |a: &CameraObservation, b: &CameraObservation| {
        let (pa, pb) = (&a.camera.t_world_camera, &b.camera.t_world_camera);
        let still_robot = match (posture(a.time_ns), posture(b.time_ns)) {
            (Some(ja), Some(jb)) => {
                ja.names == jb.names
                    && ja
                        .positions
                        .iter()
                        .zip(&jb.positions)
                        .all(|(x, y)| (x - y).abs() < SAME_JOINTS)
            }
            _ => true,
        };
        a.camera.width == b.camera.width
            && a.camera.height == b.camera.height
            && a.camera.intrinsics == b.camera.intrinsics
            && (pa.translation.vector - pb.translation.vector).norm() < SAME_PLACE_M
            && pa.rotation.angle_to(&pb.rotation) < SAME_ANGLE_RAD
            && still_robot
            && fits(a)
            && fits(b)
            && a.mask.is_some() == b.mask.is_some()
    };
    // Runs of consecutive frames from one pose, per camera.
    let runs: Vec<(&String, Vec<std::ops::Range<usize>>)> = scan
        .observations
        .iter()
        .map(|(name, list)| {
            let mut out: Vec<std::ops::Range<usize>> = Vec::new();
            for i in 0..list.len() {
                match out.last_mut() {
                    Some(r) if same(&list[r.start], &list[i]) => r.end = i + 1,
                    _ => out.push(i..i + 1),
                }
            }
            (name, out)
        })
        .collect();
    if runs.iter().all(|(_, r)| r.iter().all(|r| r.len() < 2)) {
        return (Cow::Borrowed(scan), Vec::new());
    }
    let mut merged = scan.clone();
    let mut report = Vec::new();
    for (name, ranges) in runs {
        let list = &scan.observations[name];
        let views: Vec<CameraObservation> = ranges
            .iter()
            .map(|r| merge(&list[r.clone()]).unwrap_or_else(|| list[r.start].clone()))
            .collect();
        if views.len() < list.len() {
            report.push(StillCameraRecord {
                camera: name.clone(),
                frames: list.len(),
                views: views.len(),
            });
        }
        merged.observations.insert(name.clone(), views);
    }
    (Cow::Owned(merged), report)
}

/// One observation from still frames of one pose, each of which [`fits`] (see the module
/// docs); the first frame's time and camera.
fn merge(frames: &[CameraObservation]) -> Option<CameraObservation> {
    let first = frames.first()?;
    if frames.len() == 1 {
        return Some(first.clone());
    }
    let (w, h) = (first.camera.width, first.camera.height);
    let n = (w * h) as usize;
    let depths: Vec<&DepthImage> = frames.iter().filter_map(|f| f.depth.as_ref()).collect();
    let rgbs: Vec<&RgbImage> = frames.iter().filter_map(|f| f.rgb.as_ref()).collect();
    let masks: Vec<&MaskImage> = frames.iter().filter_map(|f| f.mask.as_ref()).collect();
    let need = depths.len().div_ceil(2);
    let mut depth = vec![0.0f32; n];
    let mut readings = Vec::with_capacity(depths.len());
    for (i, out) in depth.iter_mut().enumerate() {
        let (x, y) = ((i as u32) % w, (i as u32) / w);
        readings.clear();
        readings.extend(depths.iter().filter_map(|d| d.depth(x, y)));
        if readings.len() < need {
            continue;
        }
        readings.sort_by(f32::total_cmp);
        let median = readings[readings.len() / 2];
        let band = (0.005f32).max(0.01 * median);
        let (sum, count) = readings
            .iter()
            .filter(|d| (**d - median).abs() <= band)
            .fold((0.0f64, 0u32), |(s, c), d| (s + *d as f64, c + 1));
        *out = (sum / count as f64) as f32;
    }
    let mut rgb = vec![0u8; n * 3];
    for (k, out) in rgb.iter_mut().enumerate() {
        let sum: u32 = rgbs.iter().map(|r| r.data()[k] as u32).sum();
        *out = ((sum as f64 / rgbs.len() as f64).round()).min(255.0) as u8;
    }
    let mask = (masks.len() == frames.len()).then(|| {
        let mut out = vec![0u16; n];
        let mut counts: Vec<(u16, u32)> = Vec::new();
        for (i, o) in out.iter_mut().enumerate() {
            counts.clear();
            for m in &masks {
                let l = m.data()[i];
                match counts.iter_mut().find(|(v, _)| *v == l) {
                    Some((_, c)) => *c += 1,
                    None => counts.push((l, 1)),
                }
            }
            // The most frequent label; ties go to the lower label (background first).
            *o = counts
                .iter()
                .max_by(|a, b| a.1.cmp(&b.1).then(b.0.cmp(&a.0)))
                .map_or(0, |(l, _)| *l);
        }
        MaskImage::new(w, h, out).ok()
    });
    Some(CameraObservation {
        time_ns: first.time_ns,
        camera: first.camera.clone(),
        rgb: Some(RgbImage::new(w, h, rgb).ok()?),
        depth: Some(DepthImage::new(w, h, depth).ok()?),
        mask: mask.flatten(),
    })
}
