//! The `/tf` + `/tf_static` tree over time: a frame's pose in another at a stamp.

use std::collections::BTreeMap;

use crate::geometry::Pose;

use super::align::*;
use super::messages::*;

/// The tf tree over time: per child frame, its parent and time-stamped transforms.
#[derive(Debug, Default)]
pub(super) struct TfTree {
    /// child → (parent, static transform)
    pub(super) statics: BTreeMap<String, (String, Pose)>,
    /// child → (parent, [(time, T_parent_child)]) in time order.
    pub(super) dynamic: BTreeMap<String, (String, Vec<(u64, Pose)>)>,
}

impl TfTree {
    pub(super) fn add(&mut self, msg: &TfMessage, is_static: bool) {
        for t in &msg.transforms {
            let Some(pose) = pose_of(&t.transform.translation, &t.transform.rotation) else {
                continue;
            };
            let parent = t.header.frame_id.trim_start_matches('/').to_string();
            let child = t.child_frame_id.trim_start_matches('/').to_string();
            if is_static {
                self.statics.insert(child, (parent, pose));
            } else {
                let e = self.dynamic.entry(child).or_insert((parent, Vec::new()));
                e.1.push((t.header.stamp.ns(), pose));
            }
        }
    }

    pub(super) fn sort(&mut self) {
        for (_, list) in self.dynamic.values_mut() {
            list.sort_by_key(|(t, _)| *t);
        }
    }

    /// `T_world_frame` at `time` (dynamic links: nearest sample within `tolerance` ns).
    pub(super) fn lookup(
        &self,
        world: &str,
        frame: &str,
        time: u64,
        tolerance: u64,
    ) -> Result<Pose, String> {
        let frame = frame.trim_start_matches('/');
        let mut pose = Pose::identity();
        let mut current = frame.to_string();
        for _ in 0..64 {
            if current == world {
                return Ok(pose);
            }
            if let Some((parent, p)) = self.statics.get(&current) {
                pose = p * pose;
                current = parent.clone();
            } else if let Some((parent, list)) = self.dynamic.get(&current) {
                let p = sample_at(list, time, tolerance)
                    .map_err(|e| format!("no transform {parent} → {current}{e}"))?;
                pose = p * pose;
                current = parent.clone();
            } else {
                return Err(format!(
                    "frame {current:?} is not connected to {world:?} in /tf"
                ));
            }
        }
        Err(format!("tf loop above {frame:?}"))
    }
}

/// Longest gap between two samples of a dynamic transform that is interpolated over, ns.
const MAX_INTERPOLATION_GAP: u64 = 1_000_000_000;

/// A dynamic transform at `time`, as tf2 gives it: interpolated between the samples before and
/// after (linear in translation, slerp in rotation); outside the samples' span (tf2 would
/// refuse to extrapolate) or across a gap over a second, the nearest sample within
/// `tolerance`. The error is the tail of a message (`" within the tolerance …"`).
pub(super) fn sample_at(list: &[(u64, Pose)], time: u64, tolerance: u64) -> Result<Pose, String> {
    let i = list.partition_point(|(t, _)| *t < time);
    if let Some((t, p)) = list.get(i) {
        if *t == time {
            return Ok(*p);
        }
    }
    if i > 0 && i < list.len() {
        let (a, pa) = &list[i - 1];
        let (b, pb) = &list[i];
        if b - a <= MAX_INTERPOLATION_GAP {
            let s = (time - a) as f64 / (b - a) as f64;
            let translation = pa.translation.vector.lerp(&pb.translation.vector, s);
            let rotation = pa
                .rotation
                .try_slerp(&pb.rotation, s, 1e-9)
                .unwrap_or(if s < 0.5 { pa.rotation } else { pb.rotation });
            return Ok(Pose::from_parts(translation.into(), rotation));
        }
    }
    let Some((t, p)) = nearest(list, time) else {
        return Err(String::new());
    };
    if t.abs_diff(time) > tolerance {
        return Err(format!(
            " within the tolerance (nearest {:.3} s away)",
            t.abs_diff(time) as f64 * 1e-9
        ));
    }
    Ok(*p)
}
