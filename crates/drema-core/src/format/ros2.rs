//! ROS 2 bags (MCAP storage, `cdr` message encoding, `ros2msg` schemas) → drema episodes.
//!
//! A mapping ([`Ros2Mapping`], TOML) names which topics are the cameras (image, depth,
//! camera_info), the joint states, the TCP (a frame looked up in `/tf` + `/tf_static`, or a
//! `geometry_msgs/PoseStamped` topic), the gripper (a joint of the joint states, or a
//! `std_msgs/Bool` / `std_msgs/Float64` topic) and the keyframes (a topic whose messages mark
//! them, or PerAct/ARM discovery: where the gripper state changes or the arm comes to rest).
//! Messages are decoded with the `cdr` crate into serde mirrors of the ROS 2 message types;
//! messages of types this importer does not read are skipped and counted in the report.
//! Images, depths and poses are matched by timestamp within `tolerance_s`; a keyframe whose
//! camera has no frame within it is listed in the report, never paired with a distant one.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};
use serde::Deserialize;

use crate::camera::{CameraFrame, Distortion, PinholeIntrinsics};
use crate::episode::{
    CameraObservation, Episode, EpisodeMetadata, JointState, Keyframe, KeyframeAction, Step,
};
use crate::geometry::Pose;
use crate::image::{DepthImage, RgbImage};

/// How a bag maps onto a drema episode (the `--map` TOML file; docs/ros2.md has an example).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Ros2Mapping {
    /// The episode's task name.
    pub task: String,
    /// The instruction given to the policy.
    #[serde(default)]
    pub instruction: String,
    /// Task variation index.
    #[serde(default)]
    pub variation: u32,
    /// The tf frame that is drema's world frame (e.g. `world` or `panda_link0`).
    pub world_frame: String,
    /// Largest time difference between a keyframe and the frame, depth, camera_info or pose
    /// paired with it, seconds.
    #[serde(default = "default_tolerance")]
    pub tolerance_s: f64,
    /// The robot's `sensor_msgs/JointState` topic.
    pub joint_states: String,
    /// Where the TCP pose comes from.
    pub tcp: TcpSource,
    /// Where the gripper state comes from.
    pub gripper: GripperSource,
    /// How keyframes are found.
    #[serde(default)]
    pub keyframes: KeyframeRule,
    /// The cameras.
    #[serde(default)]
    pub cameras: Vec<CameraMapping>,
}

fn default_tolerance() -> f64 {
    0.05
}

/// The TCP pose: a tf frame (`frame`), a `geometry_msgs/PoseStamped` topic (`topic`, its
/// header frame must be the world frame or resolvable in tf), or a URDF link (`link`) placed by
/// forward kinematics of the bag's joint states, its URDF root located in tf.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TcpSource {
    /// tf frame of the TCP (published by robot_state_publisher from the URDF).
    pub frame: Option<String>,
    /// PoseStamped topic of the TCP.
    pub topic: Option<String>,
    /// URDF link of the TCP, computed from the joint states through the URDF.
    pub link: Option<String>,
}

/// Forward kinematics for `[tcp] link`: for a link name and a joint state, the URDF root link's
/// name and `T_root_link`.
pub type TcpKinematics<'a> = &'a dyn Fn(&str, &JointState) -> Result<(String, Pose), String>;

/// The gripper state: a joint of the joint states (open when its position is above
/// `open_above`, m or rad) or a topic (`std_msgs/Bool`: true = open; `std_msgs/Float64`: open
/// when above `open_above`).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GripperSource {
    /// Joint name in the joint states.
    pub joint: Option<String>,
    /// Topic of `std_msgs/Bool` or `std_msgs/Float64`.
    pub topic: Option<String>,
    /// Threshold: open above it.
    #[serde(default = "default_open_above")]
    pub open_above: f64,
}

fn default_open_above() -> f64 {
    0.5
}

/// Keyframe discovery (PerAct/ARM): a keyframe where the gripper state changes, and where all
/// joint speeds fall below `velocity_threshold` (rad/s or m/s) after moving, at least
/// `min_gap_s` after the previous keyframe; the last joint state is always one. A `topic`
/// (any message type; each message's log time is a keyframe) overrides discovery.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct KeyframeRule {
    /// Explicit keyframe topic.
    pub topic: Option<String>,
    /// Joint-speed threshold for "at rest", rad/s (or m/s).
    #[serde(default = "default_velocity_threshold")]
    pub velocity_threshold: f64,
    /// Shortest time between two discovered keyframes, seconds.
    #[serde(default = "default_min_gap")]
    pub min_gap_s: f64,
}

impl Default for KeyframeRule {
    fn default() -> Self {
        Self {
            topic: None,
            velocity_threshold: default_velocity_threshold(),
            min_gap_s: default_min_gap(),
        }
    }
}

fn default_velocity_threshold() -> f64 {
    0.02
}

fn default_min_gap() -> f64 {
    0.3
}

/// One camera: drema name and its topics.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraMapping {
    /// Camera name in the episode (`/camera/<name>/…`).
    pub name: String,
    /// `sensor_msgs/Image` (rgb8, bgr8, rgba8, bgra8, mono8) or `sensor_msgs/CompressedImage`
    /// (jpeg, png) colour topic.
    pub image: Option<String>,
    /// `sensor_msgs/Image` depth topic (16UC1 / mono16 scaled by `depth_scale`, 32FC1 metres)
    /// or a `CompressedImage` PNG of 16-bit depth.
    pub depth: Option<String>,
    /// `sensor_msgs/CameraInfo` topic (intrinsics, distortion, size).
    pub camera_info: String,
    /// Optical frame of the camera in tf (default: the image header's `frame_id`).
    pub frame: Option<String>,
    /// Metres per unit of integer depth (0.001 for millimetres).
    #[serde(default = "default_depth_scale")]
    pub depth_scale: f64,
}

fn default_depth_scale() -> f64 {
    0.001
}

impl Ros2Mapping {
    /// Reads and checks a mapping file.
    pub fn load(path: &Path) -> Result<Self, Ros2Error> {
        let text = std::fs::read_to_string(path).map_err(|e| Ros2Error::Mapping {
            path: path.to_path_buf(),
            problem: e.to_string(),
        })?;
        let m: Self = toml::from_str(&text).map_err(|e| Ros2Error::Mapping {
            path: path.to_path_buf(),
            problem: e.to_string(),
        })?;
        let bad = |problem: String| Ros2Error::Mapping {
            path: path.to_path_buf(),
            problem,
        };
        let sources = [&m.tcp.frame, &m.tcp.topic, &m.tcp.link];
        if sources.iter().filter(|s| s.is_some()).count() != 1 {
            return Err(bad(
                "[tcp] needs exactly one of `frame`, `topic` or `link`".into()
            ));
        }
        if m.gripper.joint.is_some() == m.gripper.topic.is_some() {
            return Err(bad(
                "[gripper] needs exactly one of `joint` or `topic`".into()
            ));
        }
        if m.tolerance_s.is_nan() || m.tolerance_s <= 0.0 {
            return Err(bad("tolerance_s must be positive".into()));
        }
        for c in &m.cameras {
            if c.image.is_none() && c.depth.is_none() {
                return Err(bad(format!(
                    "camera {:?} has neither image nor depth",
                    c.name
                )));
            }
            if c.name.is_empty() || c.name.contains('/') {
                return Err(bad(format!(
                    "camera name {:?} must be non-empty without '/'",
                    c.name
                )));
            }
        }
        Ok(m)
    }
}

/// What can be wrong with an import.
#[derive(Debug, thiserror::Error)]
pub enum Ros2Error {
    /// The mapping file is unreadable or inconsistent.
    #[error("{path}: {problem}")]
    Mapping {
        /// The mapping file.
        path: PathBuf,
        /// What is wrong.
        problem: String,
    },
    /// The bag cannot be read, or is not a ROS 2 bag with the topics the mapping names.
    #[error("{path}: {problem}")]
    Bag {
        /// The bag.
        path: PathBuf,
        /// What is wrong.
        problem: String,
    },
    /// The bag as an MCAP container is damaged.
    #[error(transparent)]
    Format(#[from] super::FormatError),
}

/// What the import saw besides the episode.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Ros2Report {
    /// Messages skipped by type (types the importer does not decode), with their count.
    pub skipped_types: BTreeMap<String, usize>,
    /// Keyframe/camera pairs with no frame within the tolerance: (keyframe index, camera,
    /// what was missing).
    pub unmatched: Vec<(u32, String, String)>,
    /// Keyframe times, ns.
    pub keyframe_times: Vec<u64>,
    /// Whether the keyframes came from the bag's keyframe topic (else discovered).
    pub explicit_keyframes: bool,
}

// ---- serde mirrors of the ROS 2 messages (field order is the CDR layout) ----

#[derive(Debug, Clone, Deserialize)]
struct Time {
    sec: i32,
    nanosec: u32,
}

impl Time {
    fn ns(&self) -> u64 {
        (self.sec.max(0) as u64) * 1_000_000_000 + self.nanosec as u64
    }
}

#[derive(Debug, Clone, Deserialize)]
struct Header {
    stamp: Time,
    frame_id: String,
}

#[derive(Debug, Clone, Deserialize)]
struct Image {
    header: Header,
    height: u32,
    width: u32,
    encoding: String,
    is_bigendian: u8,
    step: u32,
    data: Vec<u8>,
}

#[derive(Debug, Clone, Deserialize)]
struct CompressedImage {
    header: Header,
    format: String,
    data: Vec<u8>,
}

#[derive(Debug, Clone, Deserialize)]
#[allow(dead_code)] // every field is read by CDR position
struct RegionOfInterest {
    x_offset: u32,
    y_offset: u32,
    height: u32,
    width: u32,
    do_rectify: bool,
}

#[derive(Debug, Clone, Deserialize)]
#[allow(dead_code)] // every field is read by CDR position
struct CameraInfo {
    header: Header,
    height: u32,
    width: u32,
    distortion_model: String,
    d: Vec<f64>,
    k: [f64; 9],
    r: [f64; 9],
    p: [f64; 12],
    binning_x: u32,
    binning_y: u32,
    roi: RegionOfInterest,
}

#[derive(Debug, Clone, Deserialize)]
struct JointStateMsg {
    header: Header,
    name: Vec<String>,
    position: Vec<f64>,
    velocity: Vec<f64>,
    effort: Vec<f64>,
}

#[derive(Debug, Clone, Deserialize)]
struct Vector3 {
    x: f64,
    y: f64,
    z: f64,
}

#[derive(Debug, Clone, Deserialize)]
struct QuaternionMsg {
    x: f64,
    y: f64,
    z: f64,
    w: f64,
}

#[derive(Debug, Clone, Deserialize)]
struct Transform {
    translation: Vector3,
    rotation: QuaternionMsg,
}

#[derive(Debug, Clone, Deserialize)]
struct TransformStamped {
    header: Header,
    child_frame_id: String,
    transform: Transform,
}

#[derive(Debug, Clone, Deserialize)]
struct TfMessage {
    transforms: Vec<TransformStamped>,
}

#[derive(Debug, Clone, Deserialize)]
struct PoseMsg {
    position: Vector3,
    orientation: QuaternionMsg,
}

#[derive(Debug, Clone, Deserialize)]
struct PoseStamped {
    header: Header,
    pose: PoseMsg,
}

fn pose_of(t: &Vector3, q: &QuaternionMsg) -> Option<Pose> {
    let quat = Quaternion::new(q.w, q.x, q.y, q.z);
    let n = quat.norm();
    if !n.is_finite() || n <= 1e-9 || ![t.x, t.y, t.z].iter().all(|v| v.is_finite()) {
        return None;
    }
    Some(Isometry3::from_parts(
        Translation3::new(t.x, t.y, t.z),
        UnitQuaternion::from_quaternion(quat),
    ))
}

/// The tf tree over time: per child frame, its parent and time-stamped transforms.
#[derive(Debug, Default)]
struct TfTree {
    /// child → (parent, static transform)
    statics: BTreeMap<String, (String, Pose)>,
    /// child → (parent, [(time, T_parent_child)]) in time order.
    dynamic: BTreeMap<String, (String, Vec<(u64, Pose)>)>,
}

impl TfTree {
    fn add(&mut self, msg: &TfMessage, is_static: bool) {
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

    fn sort(&mut self) {
        for (_, list) in self.dynamic.values_mut() {
            list.sort_by_key(|(t, _)| *t);
        }
    }

    /// `T_world_frame` at `time` (dynamic links: nearest sample within `tolerance` ns).
    fn lookup(&self, world: &str, frame: &str, time: u64, tolerance: u64) -> Result<Pose, String> {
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
                let Some((t, p)) = nearest(list, time) else {
                    return Err(format!("no transform {parent} → {current}"));
                };
                if t.abs_diff(time) > tolerance {
                    return Err(format!(
                        "no transform {parent} → {current} within the tolerance (nearest {:.3} s away)",
                        t.abs_diff(time) as f64 * 1e-9
                    ));
                }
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

/// The sample of a time-sorted list nearest to `time`.
fn nearest<T>(list: &[(u64, T)], time: u64) -> Option<(u64, &T)> {
    let i = list.partition_point(|(t, _)| *t < time);
    let a = i.checked_sub(1).map(|j| (list[j].0, &list[j].1));
    let b = list.get(i).map(|(t, v)| (*t, v));
    match (a, b) {
        (Some(a), Some(b)) => Some(if time - a.0 <= b.0 - time { a } else { b }),
        (a, b) => a.or(b),
    }
}

/// The sample of a time-sorted list nearest to `time`, if it is within `tolerance` ns.
fn within<T>(list: &[(u64, T)], time: u64, tolerance: u64) -> Option<&T> {
    nearest(list, time)
        .filter(|(t, _)| t.abs_diff(time) <= tolerance)
        .map(|(_, v)| v)
}

/// One decoded camera frame.
#[derive(Debug, Clone)]
enum Frame {
    Rgb(RgbImage, String),
    Depth(DepthImage, String),
}

fn decode_image(img: &Image, depth_scale: f64) -> Result<Frame, String> {
    let (w, h) = (img.width, img.height);
    let frame = img.header.frame_id.clone();
    let channels = |n: usize| -> Result<Vec<&[u8]>, String> {
        let row = w as usize * n;
        if (img.step as usize) < row || img.data.len() < img.step as usize * h as usize {
            return Err(format!(
                "{}×{} {} image with step {} has {} bytes",
                w,
                h,
                img.encoding,
                img.step,
                img.data.len()
            ));
        }
        Ok((0..h as usize)
            .map(|y| &img.data[y * img.step as usize..y * img.step as usize + row])
            .collect())
    };
    let rgb = |pixels: Vec<u8>| RgbImage::new(w, h, pixels).map_err(|e| e.to_string());
    match img.encoding.as_str() {
        "rgb8" => Ok(Frame::Rgb(rgb(channels(3)?.concat())?, frame)),
        "bgr8" => Ok(Frame::Rgb(
            rgb(channels(3)?
                .concat()
                .chunks(3)
                .flat_map(|p| [p[2], p[1], p[0]])
                .collect())?,
            frame,
        )),
        "rgba8" | "bgra8" => {
            let bgr = img.encoding == "bgra8";
            Ok(Frame::Rgb(
                rgb(channels(4)?
                    .concat()
                    .chunks(4)
                    .flat_map(|p| {
                        if bgr {
                            [p[2], p[1], p[0]]
                        } else {
                            [p[0], p[1], p[2]]
                        }
                    })
                    .collect())?,
                frame,
            ))
        }
        "mono8" => Ok(Frame::Rgb(
            rgb(channels(1)?.concat().iter().flat_map(|v| [*v; 3]).collect())?,
            frame,
        )),
        "16UC1" | "mono16" => {
            let raw = channels(2)?.concat();
            let d = raw
                .chunks(2)
                .map(|b| {
                    let v = if img.is_bigendian != 0 {
                        u16::from_be_bytes([b[0], b[1]])
                    } else {
                        u16::from_le_bytes([b[0], b[1]])
                    };
                    (v as f64 * depth_scale) as f32
                })
                .collect();
            Ok(Frame::Depth(
                DepthImage::new(w, h, d).map_err(|e| e.to_string())?,
                frame,
            ))
        }
        "32FC1" => {
            let raw = channels(4)?.concat();
            let d = raw
                .chunks(4)
                .map(|b| {
                    let b = [b[0], b[1], b[2], b[3]];
                    let v = if img.is_bigendian != 0 {
                        f32::from_be_bytes(b)
                    } else {
                        f32::from_le_bytes(b)
                    };
                    if v.is_finite() && v > 0.0 { v } else { 0.0 }
                })
                .collect();
            Ok(Frame::Depth(
                DepthImage::new(w, h, d).map_err(|e| e.to_string())?,
                frame,
            ))
        }
        other => Err(format!(
            "image encoding {other:?} is not read (rgb8, bgr8, rgba8, bgra8, mono8, 16UC1, mono16, 32FC1)"
        )),
    }
}

fn decode_compressed(
    img: &CompressedImage,
    depth: bool,
    depth_scale: f64,
) -> Result<Frame, String> {
    let frame = img.header.frame_id.clone();
    let format = img.format.to_ascii_lowercase();
    let kind = if format.contains("png") {
        image::ImageFormat::Png
    } else if format.contains("jpeg") || format.contains("jpg") {
        image::ImageFormat::Jpeg
    } else {
        return Err(format!(
            "compressed format {:?} is not read (jpeg, png)",
            img.format
        ));
    };
    let decoded = image::load_from_memory_with_format(&img.data, kind)
        .map_err(|e| format!("{} image does not decode: {e}", img.format))?;
    let (w, h) = (decoded.width(), decoded.height());
    if depth {
        let d16 = decoded.into_luma16();
        let d = d16
            .into_raw()
            .into_iter()
            .map(|v| (v as f64 * depth_scale) as f32)
            .collect();
        Ok(Frame::Depth(
            DepthImage::new(w, h, d).map_err(|e| e.to_string())?,
            frame,
        ))
    } else {
        let rgb = decoded.into_rgb8().into_raw();
        Ok(Frame::Rgb(
            RgbImage::new(w, h, rgb).map_err(|e| e.to_string())?,
            frame,
        ))
    }
}

fn decode<'de, T: Deserialize<'de>>(data: &'de [u8]) -> Result<T, String> {
    cdr::deserialize::<T>(data).map_err(|e| format!("CDR: {e}"))
}

/// PerAct/ARM keyframe discovery over joint states `(time, positions, velocities)` and the
/// gripper state at each of them; returns indices into `states`.
pub fn discover_keyframes(
    times: &[u64],
    positions: &[Vec<f64>],
    velocities: &[Vec<f64>],
    gripper_open: &[bool],
    rule: &KeyframeRule,
) -> Vec<usize> {
    let n = times.len();
    let mut out: Vec<usize> = Vec::new();
    let gap = (rule.min_gap_s * 1e9) as u64;
    let speed = |i: usize| -> f64 {
        let v = &velocities[i];
        if !v.is_empty() && v.iter().all(|x| x.is_finite()) {
            return v.iter().fold(0.0f64, |m, x| m.max(x.abs()));
        }
        // Finite differences where the bag has no velocities.
        let (a, b) = if i == 0 {
            (0, 1.min(n - 1))
        } else {
            (i - 1, i)
        };
        let dt = times[b].saturating_sub(times[a]) as f64 * 1e-9;
        if dt <= 0.0 {
            return 0.0;
        }
        positions[a]
            .iter()
            .zip(&positions[b])
            .fold(0.0f64, |m, (p, q)| m.max((q - p).abs() / dt))
    };
    let mut moving = false;
    for i in 1..n {
        let s = speed(i);
        let far_enough = out
            .last()
            .is_none_or(|&k| times[i].saturating_sub(times[k]) >= gap);
        if gripper_open[i] != gripper_open[i - 1] {
            // The gripper state changed: the keyframe is the state where it did.
            out.push(i);
            moving = false;
            continue;
        }
        if s > rule.velocity_threshold {
            moving = true;
        } else if moving && far_enough && i + 1 < n {
            out.push(i);
            moving = false;
        }
    }
    if n > 0 && out.last() != Some(&(n - 1)) {
        out.push(n - 1);
    }
    out.dedup();
    out
}

/// Converts the bag at `bag` with `mapping` into one episode (URDF not attached) and a report.
/// `kinematics` places a `[tcp] link` (the CLI passes the robot's URDF); without it such a
/// mapping is refused.
pub fn import_ros2(
    bag: &Path,
    mapping: &Ros2Mapping,
    kinematics: Option<TcpKinematics<'_>>,
) -> Result<(Episode, Ros2Report), Ros2Error> {
    let bag_err = |problem: String| Ros2Error::Bag {
        path: bag.to_path_buf(),
        problem,
    };
    let bytes = std::fs::read(bag).map_err(|e| bag_err(e.to_string()))?;
    let mut report = Ros2Report::default();
    let mut tf = TfTree::default();
    let mut joints: Vec<(u64, JointStateMsg)> = Vec::new();
    let mut tcp_poses: Vec<(u64, (String, Pose))> = Vec::new();
    let mut gripper_topic: Vec<(u64, f64)> = Vec::new();
    let mut keyframe_topic: Vec<u64> = Vec::new();
    let mut infos: BTreeMap<String, Vec<(u64, CameraInfo)>> = BTreeMap::new();
    let mut frames: BTreeMap<String, Vec<(u64, Frame)>> = BTreeMap::new();
    let mut seen_topics: BTreeMap<String, String> = BTreeMap::new();
    let mut profile = None;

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
    super::read::scan_messages(
        bag,
        &bytes,
        |p| profile = Some(p.to_string()),
        |m| {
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
                        if let Some(c) = mapping.cameras.iter().find(|c| c.camera_info == m.topic) {
                            let msg: CameraInfo = decode(m.data).map_err(|e| fail("decode", e))?;
                            infos
                                .entry(c.name.clone())
                                .or_default()
                                .push((stamp_or(&msg.header), msg));
                        }
                    }
                    "sensor_msgs/msg/Image" | "sensor_msgs/Image" => {
                        if let Some((c, _)) = camera_of(m.topic) {
                            let msg: Image = decode(m.data).map_err(|e| fail("decode", e))?;
                            let f =
                                decode_image(&msg, c.depth_scale).map_err(|e| fail("image", e))?;
                            frames
                                .entry(c.name.clone())
                                .or_default()
                                .push((stamp_or(&msg.header), f));
                        }
                    }
                    "sensor_msgs/msg/CompressedImage" | "sensor_msgs/CompressedImage" => {
                        if let Some((c, depth)) = camera_of(m.topic) {
                            let msg: CompressedImage =
                                decode(m.data).map_err(|e| fail("decode", e))?;
                            let f = decode_compressed(&msg, depth, c.depth_scale)
                                .map_err(|e| fail("image", e))?;
                            frames
                                .entry(c.name.clone())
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
        },
    )?;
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
        for t in c.image.iter().chain(&c.depth) {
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
    let tol = (mapping.tolerance_s * 1e9) as u64;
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
    let key_idx: Vec<usize> = if mapping.keyframes.topic.is_some() {
        report.explicit_keyframes = true;
        keyframe_topic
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
            .collect::<Result<_, _>>()?
    } else {
        let pos: Vec<Vec<f64>> = joints.iter().map(|(_, j)| j.position.clone()).collect();
        let vel: Vec<Vec<f64>> = joints.iter().map(|(_, j)| j.velocity.clone()).collect();
        discover_keyframes(&times, &pos, &vel, &open, &mapping.keyframes)
    };
    if key_idx.is_empty() {
        return Err(bag_err("no keyframes found".into()));
    }
    let world = mapping.world_frame.as_str();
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
        obs_times.push((Some(k as u32), t));
    }
    for c in &mapping.cameras {
        let list = frames.get(&c.name).map(Vec::as_slice).unwrap_or(&[]);
        let rgbs: Vec<(u64, (&RgbImage, &str))> = list
            .iter()
            .filter_map(|(t, f)| match f {
                Frame::Rgb(i, fr) => Some((*t, (i, fr.as_str()))),
                _ => None,
            })
            .collect();
        let depths: Vec<(u64, (&DepthImage, &str))> = list
            .iter()
            .filter_map(|(t, f)| match f {
                Frame::Depth(i, fr) => Some((*t, (i, fr.as_str()))),
                _ => None,
            })
            .collect();
        let info_list = infos.get(&c.name).map(Vec::as_slice).unwrap_or(&[]);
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
            let rgb = c.image.as_ref().and_then(|_| within(&rgbs, t, tol));
            let depth = c.depth.as_ref().and_then(|_| within(&depths, t, tol));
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
            let Some(info) = within(info_list, t, tol) else {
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keyframes_are_gripper_changes_rests_and_the_end() {
        // 0–1 s moving, rest 1–2 s (gripper closes at 1.5 s), moving 2–3 s, rest to 4 s.
        let times: Vec<u64> = (0..=40).map(|i| i * 100_000_000).collect();
        let vel: Vec<Vec<f64>> = times
            .iter()
            .map(|&t| {
                let s = t as f64 * 1e-9;
                vec![if s < 1.0 || (2.0..3.0).contains(&s) {
                    0.5
                } else {
                    0.0
                }]
            })
            .collect();
        let pos = vec![vec![0.0]; times.len()];
        let open: Vec<bool> = times.iter().map(|&t| t < 1_500_000_000).collect();
        let k = discover_keyframes(&times, &pos, &vel, &open, &KeyframeRule::default());
        assert_eq!(k, vec![10, 15, 30, 40]);
        // Without velocities, finite differences of the positions find the same rests.
        let mut q = 0.0;
        let pos: Vec<Vec<f64>> = vel
            .iter()
            .map(|v| {
                q += v[0] * 0.1;
                vec![q]
            })
            .collect();
        let none = vec![Vec::new(); times.len()];
        let k = discover_keyframes(&times, &pos, &none, &open, &KeyframeRule::default());
        assert_eq!(k, vec![10, 15, 30, 40]);
    }

    #[test]
    fn tf_chains_compose_static_and_dynamic_transforms() {
        let ts = |parent: &str, child: &str, t: u64, x: f64| TransformStamped {
            header: Header {
                stamp: Time {
                    sec: (t / 1_000_000_000) as i32,
                    nanosec: (t % 1_000_000_000) as u32,
                },
                frame_id: parent.into(),
            },
            child_frame_id: child.into(),
            transform: Transform {
                translation: Vector3 { x, y: 0.0, z: 0.0 },
                rotation: QuaternionMsg {
                    x: 0.0,
                    y: 0.0,
                    z: 0.0,
                    w: 1.0,
                },
            },
        };
        let mut tf = TfTree::default();
        tf.add(
            &TfMessage {
                transforms: vec![ts("world", "base", 0, 1.0)],
            },
            true,
        );
        tf.add(
            &TfMessage {
                transforms: vec![ts("base", "hand", 100, 0.5), ts("base", "hand", 200, 0.7)],
            },
            false,
        );
        tf.sort();
        let p = tf.lookup("world", "/hand", 190, 50).unwrap();
        assert!((p.translation.vector.x - 1.7).abs() < 1e-12);
        assert!(
            tf.lookup("world", "hand", 500, 50)
                .unwrap_err()
                .contains("tolerance")
        );
        assert!(
            tf.lookup("world", "camera", 100, 50)
                .unwrap_err()
                .contains("not connected")
        );
    }

    /// A message header at t = 0 in frame `cam`.
    fn cam_header() -> Header {
        Header {
            stamp: Time { sec: 0, nanosec: 0 },
            frame_id: "cam".into(),
        }
    }

    #[test]
    fn colour_encodings_and_compressed_png_decode_to_rgb() {
        let header = cam_header();
        // Two pixels, red then blue, with 2 bytes of row padding.
        let rgb8 = Image {
            header: header.clone(),
            height: 1,
            width: 2,
            encoding: "rgb8".into(),
            is_bigendian: 0,
            step: 8,
            data: vec![255, 0, 0, 0, 0, 255, 9, 9],
        };
        let bgr8 = Image {
            encoding: "bgr8".into(),
            data: vec![0, 0, 255, 255, 0, 0, 9, 9],
            ..rgb8.clone()
        };
        for img in [&rgb8, &bgr8] {
            let Frame::Rgb(i, frame) = decode_image(img, 0.001).unwrap() else {
                panic!("colour expected")
            };
            assert_eq!(i.data(), &[255, 0, 0, 0, 0, 255], "{}", img.encoding);
            assert_eq!(frame, "cam");
        }
        let unknown = Image {
            encoding: "yuv422".into(),
            ..rgb8
        };
        assert!(
            decode_image(&unknown, 0.001)
                .unwrap_err()
                .contains("yuv422")
        );
        // A 16-bit PNG depth frame and an 8-bit PNG colour frame.
        let mut png16 = Vec::new();
        image::ImageBuffer::<image::Luma<u16>, _>::from_raw(2, 1, vec![1234u16, 0])
            .unwrap()
            .write_to(
                &mut std::io::Cursor::new(&mut png16),
                image::ImageFormat::Png,
            )
            .unwrap();
        let depth = CompressedImage {
            header: header.clone(),
            format: "16UC1; png compressed".into(),
            data: png16,
        };
        let Frame::Depth(d, _) = decode_compressed(&depth, true, 0.001).unwrap() else {
            panic!("depth expected")
        };
        assert_eq!(d.data(), &[1.234, 0.0]);
        let mut png8 = Vec::new();
        image::RgbImage::from_raw(1, 1, vec![10, 20, 30])
            .unwrap()
            .write_to(
                &mut std::io::Cursor::new(&mut png8),
                image::ImageFormat::Png,
            )
            .unwrap();
        let colour = CompressedImage {
            header,
            format: "png".into(),
            data: png8,
        };
        let Frame::Rgb(c, _) = decode_compressed(&colour, false, 0.001).unwrap() else {
            panic!("colour expected")
        };
        assert_eq!(c.data(), &[10, 20, 30]);
    }

    #[test]
    fn depth_images_scale_millimetres_and_drop_invalid_floats() {
        let header = cam_header();
        let mm = Image {
            header: header.clone(),
            height: 1,
            width: 2,
            encoding: "16UC1".into(),
            is_bigendian: 0,
            step: 4,
            data: [1500u16, 0].iter().flat_map(|v| v.to_le_bytes()).collect(),
        };
        let Frame::Depth(d, _) = decode_image(&mm, 0.001).unwrap() else {
            panic!("depth expected")
        };
        assert_eq!(d.data(), &[1.5, 0.0]);
        let f = Image {
            encoding: "32FC1".into(),
            step: 8,
            data: [2.25f32, f32::NAN]
                .iter()
                .flat_map(|v| v.to_le_bytes())
                .collect(),
            ..mm
        };
        let Frame::Depth(d, _) = decode_image(&f, 0.001).unwrap() else {
            panic!("depth expected")
        };
        assert_eq!(d.data(), &[2.25, 0.0]);
        let short = Image {
            data: vec![0; 3],
            ..f
        };
        assert!(decode_image(&short, 0.001).unwrap_err().contains("bytes"));
    }
}
