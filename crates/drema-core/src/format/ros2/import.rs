//! The import itself: one bag and a mapping → one drema episode and a report.

use std::collections::BTreeMap;
use std::path::Path;

use crate::camera::{CameraFrame, Distortion, PinholeIntrinsics};
use crate::episode::{
    CameraObservation, Episode, EpisodeMetadata, JointState, Keyframe, KeyframeAction, Step,
};
use crate::geometry::Pose;
use crate::image::{DepthImage, RgbImage};

use super::align::*;
use super::decode::*;
use super::keyframes::*;
use super::mapping::*;
use super::messages::*;
use super::report::*;
use super::tf::*;

/// The MCAP files of a bag: the file itself, or a rosbag2 folder's split files in recording
/// order (`metadata.yaml`'s `relative_file_paths`, else its `*.mcap` files by their numeric
/// `_N` suffix).
pub fn bag_files(bag: &Path) -> Result<Vec<std::path::PathBuf>, String> {
    if !bag.is_dir() {
        return Ok(vec![bag.to_path_buf()]);
    }
    let metadata = bag.join("metadata.yaml");
    let mut files = Vec::new();
    if let Ok(text) = std::fs::read_to_string(&metadata) {
        if let Some(storage) = text
            .lines()
            .find_map(|l| l.trim().strip_prefix("storage_identifier:"))
            .map(|v| v.trim().trim_matches(['"', '\''].as_ref()))
            .filter(|v| *v != "mcap")
        {
            return Err(format!(
                "a rosbag2 folder in {storage} storage; drema reads MCAP bags (record with \
                 `ros2 bag record -s mcap` or convert with `ros2 bag convert`)"
            ));
        }
        // The list under `relative_file_paths:`, one `- name` per line.
        let mut lines = text
            .lines()
            .skip_while(|l| l.trim() != "relative_file_paths:");
        lines.next();
        for line in lines {
            match line.trim().strip_prefix("- ") {
                Some(name) => files.push(bag.join(name.trim().trim_matches(['"', '\''].as_ref()))),
                None => break,
            }
        }
    }
    if files.is_empty() {
        let entries = std::fs::read_dir(bag).map_err(|e| e.to_string())?;
        files = entries
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.extension().is_some_and(|x| x == "mcap"))
            .collect();
        let split = |p: &std::path::PathBuf| {
            let stem = p
                .file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_default();
            let n = stem.rsplit('_').next().and_then(|n| n.parse::<u64>().ok());
            (n, stem)
        };
        files.sort_by_key(split);
    }
    if files.is_empty() {
        return Err("a folder without metadata.yaml or *.mcap files: not a rosbag2 bag".into());
    }
    if let Some(missing) = files.iter().find(|f| !f.is_file()) {
        return Err(format!(
            "metadata.yaml lists {}, which is not there",
            missing.display()
        ));
    }
    Ok(files)
}

/// Everything an import reads from a bag, sorted by time.
pub(super) struct BagData {
    pub(super) report: Ros2Report,
    pub(super) tf: TfTree,
    pub(super) joints: Vec<(u64, JointStateMsg)>,
    pub(super) tcp_poses: Vec<(u64, (String, Pose))>,
    pub(super) gripper_topic: Vec<(u64, f64)>,
    pub(super) keyframe_topic: Vec<u64>,
    /// camera_info messages by topic.
    pub(super) infos: BTreeMap<String, Vec<(u64, CameraInfo)>>,
    /// Decoded colour and depth frames by topic.
    pub(super) frames: BTreeMap<String, Vec<(u64, Frame)>>,
}

/// Reads every file of `bag` once: the messages of the topics `mapping` names, decoded; checks
/// the profile and that every named topic is there.
pub(super) fn read_bag(bag: &Path, mapping: &Ros2Mapping) -> Result<BagData, Ros2Error> {
    let bag_err = |problem: String| Ros2Error::Bag {
        path: bag.to_path_buf(),
        problem,
    };
    let files = bag_files(bag).map_err(bag_err)?;
    let mut report = Ros2Report::default();
    let mut tf = TfTree::default();
    let mut joints: Vec<(u64, JointStateMsg)> = Vec::new();
    let mut tcp_poses: Vec<(u64, (String, Pose))> = Vec::new();
    let mut gripper_topic: Vec<(u64, f64)> = Vec::new();
    let mut keyframe_topic: Vec<u64> = Vec::new();
    // By topic: one topic may feed several cameras (a shared camera_info or depth stream).
    let mut infos: BTreeMap<String, Vec<(u64, CameraInfo)>> = BTreeMap::new();
    let mut frames: BTreeMap<String, Vec<(u64, Frame)>> = BTreeMap::new();
    let mut seen_topics: BTreeMap<String, String> = BTreeMap::new();
    let mut profile = None;

    // The first camera naming a topic decodes it (cameras sharing a depth topic share its
    // depth_scale: the mapping checks).
    let camera_of = |topic: &str| {
        mapping.cameras.iter().find_map(|c| {
            if c.image.as_deref() == Some(topic) {
                Some((c, false))
            } else if c.depth.as_deref() == Some(topic) {
                Some((c, true))
            } else {
                None
            }
        })
    };
    let mut problem: Option<String> = None;
    let mut on_profile = |p: &str| profile = Some(p.to_string());
    let mut on_message = |m: crate::format::read::MessageView<'_>| {
        if problem.is_some() {
            return;
        }
        seen_topics.insert(m.topic.to_string(), m.schema_name.to_string());
        if m.message_encoding != "cdr" {
            *report
                .skipped_types
                .entry(format!("{} ({})", m.schema_name, m.message_encoding))
                .or_default() += 1;
            return;
        }
        // Header stamps are the streams' clocks; their differences to the log times are mostly
        // transport latency, so they are not read as clock offsets (see `clock.rs`).
        let stamp_or = |h: &Header| {
            if h.stamp.ns() > 0 {
                h.stamp.ns()
            } else {
                m.log_time
            }
        };
        let fail = |what: &str, e: String| {
            format!(
                "{} ({}) at log time {} ns: {what}: {e}",
                m.topic, m.schema_name, m.log_time
            )
        };
        let result: Result<(), String> = (|| {
            if mapping.keyframes.topic.as_deref() == Some(m.topic) {
                keyframe_topic.push(m.log_time);
                return Ok(());
            }
            match m.schema_name {
                "tf2_msgs/msg/TFMessage" | "tf2_msgs/TFMessage" => {
                    let msg: TfMessage = decode(m.data).map_err(|e| fail("decode", e))?;
                    tf.add(&msg, m.topic == "/tf_static");
                }
                "sensor_msgs/msg/JointState" | "sensor_msgs/JointState"
                    if m.topic == mapping.joint_states =>
                {
                    let msg: JointStateMsg = decode(m.data).map_err(|e| fail("decode", e))?;
                    joints.push((stamp_or(&msg.header), msg));
                }
                "geometry_msgs/msg/PoseStamped" | "geometry_msgs/PoseStamped"
                    if mapping.tcp.topic.as_deref() == Some(m.topic) =>
                {
                    let msg: PoseStamped = decode(m.data).map_err(|e| fail("decode", e))?;
                    let pose = pose_of(&msg.pose.position, &msg.pose.orientation)
                        .ok_or_else(|| fail("pose", "non-finite or zero quaternion".into()))?;
                    tcp_poses.push((stamp_or(&msg.header), (msg.header.frame_id, pose)));
                }
                "std_msgs/msg/Bool" | "std_msgs/Bool"
                    if mapping.gripper.topic.as_deref() == Some(m.topic) =>
                {
                    let v: bool = decode(m.data).map_err(|e| fail("decode", e))?;
                    gripper_topic.push((m.log_time, if v { 1.0 } else { 0.0 }));
                }
                "std_msgs/msg/Float64" | "std_msgs/Float64"
                    if mapping.gripper.topic.as_deref() == Some(m.topic) =>
                {
                    let v: f64 = decode(m.data).map_err(|e| fail("decode", e))?;
                    gripper_topic.push((
                        m.log_time,
                        if v > mapping.gripper.open_above {
                            1.0
                        } else {
                            0.0
                        },
                    ));
                }
                "sensor_msgs/msg/CameraInfo" | "sensor_msgs/CameraInfo" => {
                    if mapping.cameras.iter().any(|c| c.camera_info == m.topic) {
                        let msg: CameraInfo = decode(m.data).map_err(|e| fail("decode", e))?;
                        infos
                            .entry(m.topic.to_string())
                            .or_default()
                            .push((stamp_or(&msg.header), msg));
                    }
                }
                "sensor_msgs/msg/Image" | "sensor_msgs/Image" => {
                    let is_mask = mapping
                        .cameras
                        .iter()
                        .any(|c| c.mask.as_deref() == Some(m.topic));
                    let camera = camera_of(m.topic);
                    if is_mask || camera.is_some() {
                        let msg: Image = decode(m.data).map_err(|e| fail("decode", e))?;
                        let f = match camera {
                            Some((c, _)) if !is_mask => {
                                decode_image(&msg, c.depth_scale).map_err(|e| fail("image", e))?
                            }
                            _ => decode_mask(&msg).map_err(|e| fail("mask", e))?,
                        };
                        frames
                            .entry(m.topic.to_string())
                            .or_default()
                            .push((stamp_or(&msg.header), f));
                    }
                }
                "sensor_msgs/msg/CompressedImage" | "sensor_msgs/CompressedImage" => {
                    if let Some((c, depth)) = camera_of(m.topic) {
                        let msg: CompressedImage = decode(m.data).map_err(|e| fail("decode", e))?;
                        let f = decode_compressed(&msg, depth, c.depth_scale)
                            .map_err(|e| fail("image", e))?;
                        frames
                            .entry(m.topic.to_string())
                            .or_default()
                            .push((stamp_or(&msg.header), f));
                    }
                }
                other => {
                    *report.skipped_types.entry(other.to_string()).or_default() += 1;
                }
            }
            Ok(())
        })();
        if let Err(e) = result {
            problem = Some(e);
        }
    };
    // A rosbag2 folder's split files are read one after the other, in recording order.
    for file in &files {
        let bytes = std::fs::read(file).map_err(|e| Ros2Error::Bag {
            path: file.clone(),
            problem: e.to_string(),
        })?;
        // A cut-off recording is read up to its last complete chunk; what was lost is reported.
        if let Some(t) = crate::format::read::scan_messages(
            file,
            &bytes,
            true,
            &mut on_profile,
            &mut on_message,
        )? {
            report.truncated.push((file.clone(), t));
        }
    }
    if let Some(p) = problem {
        return Err(bag_err(p));
    }
    if profile.as_deref() != Some("ros2") {
        return Err(bag_err(format!(
            "MCAP profile is {:?}, not \"ros2\" (record the bag with the MCAP storage plugin)",
            profile.unwrap_or_default()
        )));
    }
    let need = |topic: &str, what: &str| -> Result<(), Ros2Error> {
        if seen_topics.contains_key(topic) {
            Ok(())
        } else {
            Err(bag_err(format!(
                "the mapping's {what} topic {topic} is not in the bag (topics: {})",
                seen_topics.keys().cloned().collect::<Vec<_>>().join(", ")
            )))
        }
    };
    need(&mapping.joint_states, "joint_states")?;
    if let Some(t) = &mapping.tcp.topic {
        need(t, "tcp")?;
    }
    if let Some(t) = &mapping.gripper.topic {
        need(t, "gripper")?;
    }
    if let Some(t) = &mapping.keyframes.topic {
        need(t, "keyframes")?;
    }
    for c in &mapping.cameras {
        need(&c.camera_info, "camera_info")?;
        for t in c.image.iter().chain(&c.depth).chain(&c.mask) {
            need(t, "camera")?;
        }
    }
    tf.sort();
    joints.sort_by_key(|(t, _)| *t);
    tcp_poses.sort_by_key(|(t, _)| *t);
    gripper_topic.sort_by_key(|(t, _)| *t);
    for list in infos.values_mut() {
        list.sort_by_key(|(t, _)| *t);
    }
    for list in frames.values_mut() {
        list.sort_by_key(|(t, _)| *t);
    }
    if joints.is_empty() {
        return Err(bag_err(format!(
            "no joint states on {}",
            mapping.joint_states
        )));
    }
    for (parent, child, pose) in mapping.static_transforms() {
        tf.statics.insert(child, (parent, pose));
    }
    Ok(BagData {
        report,
        tf,
        joints,
        tcp_poses,
        gripper_topic,
        keyframe_topic,
        infos,
        frames,
    })
}

/// Every camera's clock offset measured from motion (see `clock.rs`), where it can be: a
/// camera with depth frames that moves in tf.
pub(super) fn measure_clocks(
    mapping: &Ros2Mapping,
    tf: &TfTree,
    infos: &BTreeMap<String, Vec<(u64, CameraInfo)>>,
    frames: &BTreeMap<String, Vec<(u64, Frame)>>,
    joints: &[(u64, JointStateMsg)],
    robot: Option<&super::clock::RobotSurfaceAccess>,
) -> Vec<super::clock::ClockEstimate> {
    let tol = (mapping.tolerance_s * 1e9) as u64;
    let state_at = |t: u64| joints_at(joints, t, tol);
    mapping
        .cameras
        .iter()
        .filter_map(|c| {
            let list = frames.get(c.depth.as_ref()?)?;
            let info = &infos.get(&c.camera_info)?.first()?.1;
            let frame = c.frame.clone().or_else(|| {
                list.iter().find_map(|(_, f)| match f {
                    Frame::Depth(_, id) if !id.is_empty() => Some(id.clone()),
                    _ => None,
                })
            })?;
            let k = super::clock::Pinhole {
                fx: info.k[0],
                fy: info.k[4],
                cx: info.k[2],
                cy: info.k[5],
            };
            super::clock::estimate(&c.name, list, &frame, &k, tf, &mapping.world_frame, tol)
                .or_else(|| {
                    super::clock::estimate_still(
                        &c.name,
                        list,
                        &frame,
                        &k,
                        tf,
                        &mapping.world_frame,
                        tol,
                        &state_at,
                        robot?,
                    )
                })
        })
        .collect()
}

/// `mapping` with every `stamp_offset_s = "auto"` replaced by the offset measured for its
/// camera (0 where none could be measured: the report says so).
pub(super) fn with_measured_offsets(
    mapping: &Ros2Mapping,
    estimates: &[super::clock::ClockEstimate],
) -> Ros2Mapping {
    let mut out = mapping.clone();
    for c in &mut out.cameras {
        if c.stamp_offset_s == StampOffset::Auto {
            let measured = estimates.iter().find(|e| e.camera == c.name);
            c.stamp_offset_s = StampOffset::Seconds(measured.map_or(0.0, |e| e.offset_s));
        }
    }
    out
}

/// Converts the bag at `bag` (an MCAP file or a rosbag2 folder) with `mapping` into one episode (URDF not attached) and a report.
/// `kinematics` places a `[tcp] link` (the CLI passes the robot's URDF); without it such a
/// mapping is refused. `robot`, the robot's surface, lets a still camera's clock offset be
/// measured (docs of [`RobotSurfaceAccess`](super::RobotSurfaceAccess)); without it only moving
/// cameras' are.
pub fn import_ros2(
    bag: &Path,
    mapping: &Ros2Mapping,
    kinematics: Option<TcpKinematics<'_>>,
    robot: Option<&super::clock::RobotSurfaceAccess>,
) -> Result<(Episode, Ros2Report), Ros2Error> {
    let bag_err = |problem: String| Ros2Error::Bag {
        path: bag.to_path_buf(),
        problem,
    };
    mapping.check_demo().map_err(bag_err)?;
    let BagData {
        mut report,
        tf,
        joints,
        tcp_poses,
        gripper_topic,
        keyframe_topic,
        infos,
        frames,
    } = read_bag(bag, mapping)?;
    let tol = (mapping.tolerance_s * 1e9) as u64;
    report.clock_estimates = measure_clocks(mapping, &tf, &infos, &frames, &joints, robot);
    let measured = with_measured_offsets(mapping, &report.clock_estimates);
    let mapping = &measured;
    let gripper_at = |i: usize, t: u64| -> Result<bool, String> {
        if let Some(j) = &mapping.gripper.joint {
            let js = &joints[i].1;
            let k = js
                .name
                .iter()
                .position(|n| n == j)
                .ok_or_else(|| format!("gripper joint {j:?} is not in the joint states"))?;
            Ok(js.position.get(k).copied().unwrap_or(0.0) > mapping.gripper.open_above)
        } else {
            // The last gripper message at or before t (the first one before any).
            let k = gripper_topic.partition_point(|(gt, _)| *gt <= t);
            let v = gripper_topic
                .get(k.saturating_sub(1))
                .ok_or_else(|| "no gripper messages".to_string())?;
            Ok(v.1 > 0.5)
        }
    };
    let times: Vec<u64> = joints.iter().map(|(t, _)| *t).collect();
    let open: Vec<bool> = (0..joints.len())
        .map(|i| gripper_at(i, times[i]))
        .collect::<Result<_, _>>()
        .map_err(bag_err)?;
    let (key_idx, reasons): (Vec<usize>, Vec<String>) =
        if let Some(topic) = &mapping.keyframes.topic {
            report.explicit_keyframes = true;
            let idx = keyframe_topic
                .iter()
                .map(|&t| {
                    nearest(&joints, t)
                        .filter(|(jt, _)| jt.abs_diff(t) <= tol)
                        .map(|(jt, _)| times.partition_point(|x| *x < jt))
                        .ok_or_else(|| {
                            bag_err(format!(
                                "keyframe at {t} ns has no joint state within {} s",
                                mapping.tolerance_s
                            ))
                        })
                })
                .collect::<Result<Vec<_>, _>>()?;
            let reasons = vec![format!("a message on {topic}"); idx.len()];
            (idx, reasons)
        } else {
            // The arm's joints only: finger motion is not arm motion.
            let names = &joints[0].1.name;
            let arm: Vec<String> = match &mapping.keyframes.arm_joints {
                Some(list) => {
                    if let Some(missing) = list.iter().find(|j| !names.contains(j)) {
                        return Err(bag_err(format!(
                            "[keyframes] arm_joints names {missing:?}, which is not in the joint \
                         states ({})",
                            names.join(", ")
                        )));
                    }
                    list.clone()
                }
                None => names
                    .iter()
                    .filter(|n| Some(*n) != mapping.gripper.joint.as_ref() && !is_gripper_joint(n))
                    .cloned()
                    .collect(),
            };
            report.arm_joints = arm.clone();
            let pick = |values: &[f64], names: &[String]| -> Vec<f64> {
                if values.len() != names.len() {
                    return Vec::new();
                }
                arm.iter()
                    .filter_map(|a| names.iter().position(|n| n == a).map(|k| values[k]))
                    .collect()
            };
            let pos: Vec<Vec<f64>> = joints
                .iter()
                .map(|(_, j)| pick(&j.position, &j.name))
                .collect();
            let vel: Vec<Vec<f64>> = joints
                .iter()
                .map(|(_, j)| pick(&j.velocity, &j.name))
                .collect();
            discover_keyframes(&times, &pos, &vel, &open, &mapping.keyframes)
                .into_iter()
                .map(|k| (k.index, k.reason()))
                .unzip()
        };
    if key_idx.is_empty() {
        return Err(bag_err("no keyframes found".into()));
    }
    let world = mapping.world_frame.as_str();
    if let Some((t0, _)) = joints.first() {
        let names: Vec<String> = tf
            .statics
            .keys()
            .chain(tf.dynamic.keys())
            .cloned()
            .collect();
        for frame in names {
            if let Ok(pose) = tf.lookup(world, &frame, *t0, tol) {
                report.frames_in_world.insert(frame, pose);
            }
        }
    }
    let tcp_at = |i: usize, t: u64| -> Result<Pose, String> {
        if let Some(frame) = &mapping.tcp.frame {
            tf.lookup(world, frame, t, tol)
        } else if let Some(link) = &mapping.tcp.link {
            let fk = kinematics.ok_or("[tcp] link needs the robot's URDF")?;
            let js = &joints[i].1;
            let (root, t_root_link) = fk(
                link,
                &JointState::from_positions(js.name.clone(), js.position.clone()),
            )?;
            let base = if root == world {
                Pose::identity()
            } else {
                tf.lookup(world, &root, t, tol)
                    .map_err(|e| format!("the URDF root {root:?}: {e}"))?
            };
            Ok(base * t_root_link)
        } else {
            let (frame, pose) = within(&tcp_poses, t, tol)
                .ok_or_else(|| format!("no TCP pose within {} s of {t} ns", mapping.tolerance_s))?;
            let base = if frame.is_empty() || frame == world {
                Pose::identity()
            } else {
                tf.lookup(world, frame, t, tol)?
            };
            Ok(base * pose)
        }
    };

    let mut episode = Episode::new(EpisodeMetadata::new(
        &mapping.task,
        &mapping.instruction,
        mapping.variation,
    ));
    for (t, js) in &joints {
        let mut joint = JointState::from_positions(js.name.clone(), js.position.clone());
        if js.velocity.len() == js.name.len() {
            joint.velocities = js.velocity.clone();
        }
        if js.effort.len() == js.name.len() {
            joint.efforts = js.effort.clone();
        }
        episode.steps.push(Step {
            time_ns: *t,
            joints: joint,
            links: BTreeMap::new(),
            objects: BTreeMap::new(),
        });
    }
    // Observations at the start and at every keyframe, as drema's own demos have them.
    let mut obs_times: Vec<(Option<u32>, u64)> = vec![(None, times[0])];
    for (k, &i) in key_idx.iter().enumerate() {
        let t = times[i];
        let action = KeyframeAction {
            t_world_tcp: tcp_at(i, t).map_err(|e| bag_err(format!("keyframe {k}: TCP: {e}")))?,
            gripper_open: open[i],
            ignore_collisions: false,
        };
        episode.keyframes.push(Keyframe {
            index: k as u32,
            time_ns: t,
            action,
            objects: BTreeMap::new(),
        });
        report.keyframe_times.push(t);
        episode.metadata.keyframe_reasons.push(reasons[k].clone());
        obs_times.push((Some(k as u32), t));
    }
    for c in &mapping.cameras {
        let of_topic = |t: &Option<String>| {
            t.as_ref()
                .and_then(|t| frames.get(t))
                .map(Vec::as_slice)
                .unwrap_or(&[])
        };
        let rgbs: Vec<(u64, (&RgbImage, &str))> = of_topic(&c.image)
            .iter()
            .filter_map(|(t, f)| match f {
                Frame::Rgb(i, fr) => Some((*t, (i, fr.as_str()))),
                _ => None,
            })
            .collect();
        let depths: Vec<(u64, (&DepthImage, &str))> = of_topic(&c.depth)
            .iter()
            .filter_map(|(t, f)| match f {
                Frame::Depth(i, fr) => Some((*t, (i, fr.as_str()))),
                _ => None,
            })
            .collect();
        let info_list = infos.get(&c.camera_info).map(Vec::as_slice).unwrap_or(&[]);
        let mut observations = Vec::new();
        for &(k, t) in &obs_times {
            let label = k.map_or("start".to_string(), |k| format!("keyframe {k}"));
            let mut missing = |what: String| {
                report.unmatched.push((
                    k.unwrap_or(u32::MAX),
                    c.name.clone(),
                    format!("{label}: {what}"),
                ));
            };
            // The camera's own clock: a frame stamped s was taken at s + stamp_offset_s.
            let tc = (t as i128 - (c.stamp_offset_s.seconds() * 1e9).round() as i128).max(0) as u64;
            let rgb = c.image.as_ref().and_then(|_| within(&rgbs, tc, tol));
            let depth = c.depth.as_ref().and_then(|_| within(&depths, tc, tol));
            if c.image.is_some() && rgb.is_none() {
                missing(format!("no colour frame within {} s", mapping.tolerance_s));
            }
            if c.depth.is_some() && depth.is_none() {
                missing(format!("no depth frame within {} s", mapping.tolerance_s));
            }
            // An observation holds every image the mapping names for the camera, or none.
            if (c.image.is_some() && rgb.is_none()) || (c.depth.is_some() && depth.is_none()) {
                continue;
            }
            let Some(info) = within(info_list, tc, tol) else {
                missing(format!("no camera_info within {} s", mapping.tolerance_s));
                continue;
            };
            let header_frame = rgb.map(|(_, f)| *f).or(depth.map(|(_, f)| *f));
            let frame = c
                .frame
                .as_deref()
                .or(header_frame)
                .filter(|f| !f.is_empty())
                .unwrap_or(info.header.frame_id.as_str());
            let pose = match tf.lookup(world, frame, t, tol) {
                Ok(p) => p,
                Err(e) => {
                    missing(format!("camera pose: {e}"));
                    continue;
                }
            };
            let distortion = Distortion::from_ros(&info.distortion_model, &info.d)
                .map_err(|e| bag_err(format!("{}: {e}", c.camera_info)))?;
            let mut intrinsics = PinholeIntrinsics::new(info.k[0], info.k[4], info.k[2], info.k[5]);
            intrinsics.distortion = distortion;
            let camera = CameraFrame {
                name: c.name.clone(),
                t_world_camera: pose,
                intrinsics,
                width: info.width,
                height: info.height,
            };
            let rgb = rgb.map(|(i, _)| (*i).clone());
            let depth = depth.map(|(i, _)| (*i).clone());
            for (what, size) in [
                ("colour", rgb.as_ref().map(|i| (i.width(), i.height()))),
                ("depth", depth.as_ref().map(|i| (i.width(), i.height()))),
            ] {
                if let Some((w, h)) = size {
                    if (w, h) != (info.width, info.height) {
                        return Err(bag_err(format!(
                            "camera {}: {what} image is {w}×{h} but camera_info says {}×{}",
                            c.name, info.width, info.height
                        )));
                    }
                }
            }
            observations.push(CameraObservation {
                time_ns: t,
                camera,
                rgb,
                depth,
                mask: None,
            });
        }
        episode.observations.insert(c.name.clone(), observations);
    }
    Ok((episode, report))
}

/// The joint state at `time`: interpolated between the states before and after (each joint
/// by name), or the nearest within `tolerance` at the ends.
pub(super) fn joints_at(
    joints: &[(u64, JointStateMsg)],
    time: u64,
    tolerance: u64,
) -> Option<JointState> {
    let i = joints.partition_point(|(t, _)| *t < time);
    let state = |m: &JointStateMsg, position: Vec<f64>| {
        JointState::from_positions(m.name.clone(), position)
    };
    if let Some((t, m)) = joints.get(i) {
        if *t == time {
            return Some(state(m, m.position.clone()));
        }
    }
    if i > 0 && i < joints.len() {
        let (a, ma) = &joints[i - 1];
        let (b, mb) = &joints[i];
        if b - a <= 2 * tolerance.max(1) {
            let s = (time - a) as f64 / (b - a) as f64;
            let position = ma
                .name
                .iter()
                .zip(&ma.position)
                .map(|(n, p)| {
                    let q = mb
                        .name
                        .iter()
                        .position(|m| m == n)
                        .and_then(|k| mb.position.get(k))
                        .copied()
                        .unwrap_or(*p);
                    p + s * (q - p)
                })
                .collect();
            return Some(state(ma, position));
        }
    }
    let (t, m) = nearest(joints, time)?;
    (t.abs_diff(time) <= tolerance).then(|| state(m, m.position.clone()))
}
