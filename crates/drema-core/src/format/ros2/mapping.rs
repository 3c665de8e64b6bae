//! The `--map` TOML file: which topics are the cameras, joint states, TCP, gripper and keyframes
//! (docs/ros2.md), parsed and checked.

use std::path::Path;

use serde::Deserialize;

use crate::episode::JointState;
use crate::geometry::Pose;

use super::report::*;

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
    /// Where the TCP pose comes from (demos; a scan needs none).
    #[serde(default)]
    pub tcp: TcpSource,
    /// Where the gripper state comes from (demos; a scan needs none).
    #[serde(default)]
    pub gripper: GripperSource,
    /// How keyframes are found.
    #[serde(default)]
    pub keyframes: KeyframeRule,
    /// The cameras.
    #[serde(default)]
    pub cameras: Vec<CameraMapping>,
    /// Transforms added to `/tf_static` (a hand–eye calibration the bag does not carry).
    #[serde(default)]
    pub static_transforms: Vec<StaticTransform>,
    /// How `import ros2 --scan` chooses its frames.
    #[serde(default)]
    pub scan: ScanRule,
    /// What the mask labels mean: label → object name (`robot`, `table` and the like are
    /// never objects; docs/world.md).
    #[serde(default)]
    pub mask_labels: std::collections::BTreeMap<u16, String>,
}

/// A fixed transform `T_parent_child` (metres; quaternion x, y, z, w), as a
/// `static_transform_publisher` would publish it: typically the hand–eye calibration from the
/// hand (or flange) link to the camera's `camera_link` or optical frame.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StaticTransform {
    /// Parent frame.
    pub parent: String,
    /// Child frame.
    pub child: String,
    /// Translation, metres.
    pub translation: [f64; 3],
    /// Rotation, quaternion x, y, z, w.
    #[serde(default = "identity_xyzw")]
    pub rotation: [f64; 4],
}

fn identity_xyzw() -> [f64; 4] {
    [0.0, 0.0, 0.0, 1.0]
}

/// Frame selection of a scan (`[scan]`): a frame is blurred, and dropped, when its gradient
/// energy (mean squared intensity gradient) is below `blur_ratio` × the median of its camera's
/// frames; of the sharp frames, sharpest first, a frame is kept when it differs from every kept
/// frame by at least `min_baseline_m` of camera travel or `min_angle_deg` of viewing direction.
/// A camera that stands still (all its sharp frames within that of its first) keeps its
/// `still_frames` sharpest frames instead, which `build` merges into one less noisy view.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScanRule {
    /// Smallest camera travel between two kept frames, metres.
    #[serde(default = "default_min_baseline")]
    pub min_baseline_m: f64,
    /// Smallest angle between two kept frames' optical axes, degrees.
    #[serde(default = "default_min_angle")]
    pub min_angle_deg: f64,
    /// A frame sharper than this fraction of its camera's median gradient energy is sharp.
    #[serde(default = "default_blur_ratio")]
    pub blur_ratio: f64,
    /// Sharp frames a still camera keeps (30).
    #[serde(default = "default_still_frames")]
    pub still_frames: usize,
}

impl Default for ScanRule {
    fn default() -> Self {
        Self {
            min_baseline_m: default_min_baseline(),
            min_angle_deg: default_min_angle(),
            blur_ratio: default_blur_ratio(),
            still_frames: default_still_frames(),
        }
    }
}

fn default_min_baseline() -> f64 {
    0.02
}

fn default_min_angle() -> f64 {
    5.0
}

fn default_still_frames() -> usize {
    30
}

fn default_blur_ratio() -> f64 {
    0.5
}

pub(super) fn default_tolerance() -> f64 {
    0.05
}

/// The TCP pose: a tf frame (`frame`), a `geometry_msgs/PoseStamped` topic (`topic`, its
/// header frame must be the world frame or resolvable in tf), or a URDF link (`link`) placed by
/// forward kinematics of the bag's joint states, its URDF root located in tf.
#[derive(Debug, Clone, Default, Deserialize)]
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

impl Default for GripperSource {
    fn default() -> Self {
        Self {
            joint: None,
            topic: None,
            open_above: default_open_above(),
        }
    }
}

pub(super) fn default_open_above() -> f64 {
    0.5
}

/// Keyframe discovery (PerAct/RLBench, [`discover_keyframes`](super::discover_keyframes)): a
/// keyframe where the gripper state changes, and at the end of every rest (every arm joint
/// slower than `velocity_threshold`, rad/s or m/s) once the arm moved more than `min_motion`
/// since the previous keyframe, at least `min_gap_s` after it; the last joint state is always one;
/// keyframes with no arm motion between them are merged into the later one. A `topic` (any
/// message type; each message's log time is a keyframe) overrides discovery.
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
    /// Largest arm-joint displacement that is not motion, rad (or m).
    #[serde(default = "default_min_motion")]
    pub min_motion: f64,
    /// The arm's joints, whose motion and rests make keyframes. Default: every joint of the
    /// joint states except the `[gripper] joint` and finger joints (names containing `finger`,
    /// `gripper`, `knuckle` or `jaw`, and `drive_joint`).
    pub arm_joints: Option<Vec<String>>,
}

impl Default for KeyframeRule {
    fn default() -> Self {
        Self {
            topic: None,
            velocity_threshold: default_velocity_threshold(),
            min_gap_s: default_min_gap(),
            min_motion: default_min_motion(),
            arm_joints: None,
        }
    }
}

pub(super) fn default_min_motion() -> f64 {
    0.01
}

pub(super) fn default_velocity_threshold() -> f64 {
    0.1 // RLBench's `keypoint_discovery` (`delta = 0.1` on the joint velocities)
}

pub(super) fn default_min_gap() -> f64 {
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
    /// Optional instance-mask `sensor_msgs/Image` topic (a segmenter's labels, aligned with the
    /// colour image: `mono8`/`8UC1`/`mono16`/`16UC1`, 0 = background); scans only.
    pub mask: Option<String>,
    /// Optical frame of the camera in tf (default: the image header's `frame_id`).
    pub frame: Option<String>,
    /// Metres per unit of integer depth (0.001 for millimetres).
    #[serde(default = "default_depth_scale")]
    pub depth_scale: f64,
    /// The correction of the camera's stamps to the joint states' clock, s: a frame stamped
    /// `s` is paired as taken at `s + stamp_offset_s` (a camera whose stamps run 15 ms late
    /// takes −0.015). `"auto"`: the offset the import measures from motion
    /// ([`super::ClockEstimate`]).
    #[serde(default)]
    pub stamp_offset_s: StampOffset,
}

/// A camera's `stamp_offset_s`: seconds, or `"auto"` (measured from motion at import).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum StampOffset {
    /// This many seconds (0 by default).
    Seconds(f64),
    /// `"auto"`: measured by the import.
    Auto,
}

impl Default for StampOffset {
    fn default() -> Self {
        Self::Seconds(0.0)
    }
}

impl StampOffset {
    /// The offset in seconds (0 for `Auto` before the import has measured it).
    pub fn seconds(&self) -> f64 {
        match self {
            Self::Seconds(s) => *s,
            Self::Auto => 0.0,
        }
    }
}

impl<'de> Deserialize<'de> for StampOffset {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        #[derive(Deserialize)]
        #[serde(untagged)]
        enum Raw {
            Number(f64),
            Text(String),
        }
        match Raw::deserialize(d)? {
            Raw::Number(s) if s.is_finite() => Ok(Self::Seconds(s)),
            Raw::Number(s) => Err(serde::de::Error::custom(format!(
                "stamp_offset_s must be finite, not {s}"
            ))),
            Raw::Text(t) if t == "auto" => Ok(Self::Auto),
            Raw::Text(t) => Err(serde::de::Error::custom(format!(
                "stamp_offset_s is seconds or \"auto\", not {t:?}"
            ))),
        }
    }
}

pub(super) fn default_depth_scale() -> f64 {
    0.001
}

impl Ros2Mapping {
    /// What a demo import needs besides what every import does: exactly one TCP source and
    /// one gripper source.
    pub fn check_demo(&self) -> Result<(), String> {
        let sources = [&self.tcp.frame, &self.tcp.topic, &self.tcp.link];
        if sources.iter().filter(|s| s.is_some()).count() != 1 {
            return Err(
                "the mapping's [tcp] needs exactly one of `frame`, `topic` or `link`".into(),
            );
        }
        if self.gripper.joint.is_some() == self.gripper.topic.is_some() {
            return Err("the mapping's [gripper] needs exactly one of `joint` or `topic`".into());
        }
        Ok(())
    }

    /// The mapping's `[[static_transforms]]` as (parent, child, `T_parent_child`).
    pub(super) fn static_transforms(&self) -> Vec<(String, String, Pose)> {
        self.static_transforms
            .iter()
            .map(|t| {
                let [x, y, z] = t.translation;
                let [qx, qy, qz, qw] = t.rotation;
                (
                    t.parent.clone(),
                    t.child.clone(),
                    crate::geometry::pose_from_xyz_xyzw([x, y, z], [qx, qy, qz, qw])
                        .expect("checked at load"),
                )
            })
            .collect()
    }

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
        for t in &m.static_transforms {
            let q = t.rotation;
            let norm = q.iter().map(|x| x * x).sum::<f64>().sqrt();
            if !norm.is_finite()
                || (norm - 1.0).abs() >= 1e-3
                || t.translation.iter().any(|x| !x.is_finite())
            {
                return Err(bad(format!(
                    "static transform {} → {}: the rotation must be a unit quaternion x, y, z, w \
                     and the translation finite",
                    t.parent, t.child
                )));
            }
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
            if let Some(other) = m.cameras.iter().find(|o| {
                o.name != c.name
                    && o.depth.is_some()
                    && o.depth == c.depth
                    && o.depth_scale != c.depth_scale
            }) {
                return Err(bad(format!(
                    "cameras {:?} and {:?} share the depth topic {} with different depth_scale",
                    c.name,
                    other.name,
                    c.depth.as_deref().unwrap_or_default()
                )));
            }
            if m.cameras.iter().filter(|o| o.name == c.name).count() > 1 {
                return Err(bad(format!("two cameras are named {:?}", c.name)));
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
