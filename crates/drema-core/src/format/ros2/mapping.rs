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

pub(super) fn default_tolerance() -> f64 {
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
    /// Optical frame of the camera in tf (default: the image header's `frame_id`).
    pub frame: Option<String>,
    /// Metres per unit of integer depth (0.001 for millimetres).
    #[serde(default = "default_depth_scale")]
    pub depth_scale: f64,
    /// How far the camera's stamps are behind the joint states' clock, s (the import estimates
    /// it and warns above 5 ms): a frame stamped `s` is paired as taken at `s + stamp_offset_s`.
    #[serde(default)]
    pub stamp_offset_s: f64,
}

pub(super) fn default_depth_scale() -> f64 {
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
