//! drema's data model of one episode: a demonstration, an imagined episode or a reference-task
//! rollout. Times are u64 nanoseconds; poses are world-frame (`T_world_*`) unless named
//! otherwise.

use std::collections::BTreeMap;

use crate::camera::CameraFrame;
use crate::geometry::Pose;
use crate::image::{DepthImage, MaskImage, RgbImage};
use crate::transform::EquivariantTransform;

pub use crate::action::KeyframeAction;

/// Joint positions (rad for revolute joints, m for prismatic) and optionally velocities and
/// efforts, by joint name; the vectors are parallel to `names`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct JointState {
    /// Joint names as in the robot's URDF.
    pub names: Vec<String>,
    /// Positions: rad (revolute) or m (prismatic).
    pub positions: Vec<f64>,
    /// Velocities in rad/s or m/s; empty when unknown.
    pub velocities: Vec<f64>,
    /// Efforts in N·m or N; empty when unknown.
    pub efforts: Vec<f64>,
}

impl JointState {
    /// Positions only.
    pub fn from_positions(names: Vec<String>, positions: Vec<f64>) -> Self {
        Self {
            names,
            positions,
            velocities: Vec::new(),
            efforts: Vec::new(),
        }
    }

    /// The position of joint `name`, if present.
    pub fn position(&self, name: &str) -> Option<f64> {
        self.names
            .iter()
            .position(|n| n == name)
            .map(|i| self.positions[i])
    }
}

/// Every object's pose `T_world_object` by object name, at one instant.
pub type ObjectStates = BTreeMap<String, Pose>;

/// One keyframe of an episode: its action and the objects' poses when it was recorded.
#[derive(Debug, Clone, PartialEq)]
pub struct Keyframe {
    /// Position of this keyframe in the episode, 0-based.
    pub index: u32,
    /// When the keyframe was recorded, ns.
    pub time_ns: u64,
    /// The action taken at this keyframe.
    pub action: KeyframeAction,
    /// `T_world_object` of every object at this keyframe.
    pub objects: ObjectStates,
}

/// The robot and the objects at one recorded step (every keyframe is also a step, and
/// recordings may hold intermediate steps).
#[derive(Debug, Clone, PartialEq)]
pub struct Step {
    /// Time of the step, ns.
    pub time_ns: u64,
    /// The robot's joint state (`/robot/joint_states`).
    pub joints: JointState,
    /// `T_world_link` of each robot link, by URDF link name (`/tf`, frames `robot/<link>`).
    pub links: BTreeMap<String, Pose>,
    /// `T_world_object` of each object (`/tf`, frames `object/<name>`).
    pub objects: ObjectStates,
}

/// What one camera saw at one instant. At least one of the images is present.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraObservation {
    /// Capture time, ns.
    pub time_ns: u64,
    /// The camera's pose, intrinsics and size at that time.
    pub camera: CameraFrame,
    /// Colour image (`/camera/<name>/image`).
    pub rgb: Option<RgbImage>,
    /// Metric z-depth (`/camera/<name>/depth`).
    pub depth: Option<DepthImage>,
    /// Instance labels (`/camera/<name>/mask`).
    pub mask: Option<MaskImage>,
}

/// What a file records.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum EpisodeKind {
    /// A demonstration, imagined episode or rollout: keyframes are required.
    #[default]
    Episode,
    /// A scan of a scene (a moving camera, the robot's joint state): no keyframes.
    Scan,
}

/// File-level facts about an episode (the `drema.episode` metadata record).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct EpisodeMetadata {
    /// Episode or scan.
    pub kind: EpisodeKind,
    /// Task name (`slide_block`, …).
    pub task: String,
    /// Natural-language instruction given to the policy.
    pub instruction: String,
    /// Task variation index (colour, target, …).
    pub variation: u32,
    /// The demonstration this episode was derived from; `None` for an original demo.
    pub source_demo: Option<String>,
    /// The equivariant transform applied to the source; `None` for an original demo.
    pub transform: Option<EquivariantTransform>,
    /// Largest final-object error against the transformed goal, metres, when verified.
    pub verification_error: Option<f64>,
    /// drema version that wrote the file (set by the writer).
    pub drema_version: String,
    /// Version of the episode format the file uses (set by the writer).
    pub format_version: crate::format::FormatVersion,
    /// What each instance-mask label means: label → object name (0, background, is implicit).
    pub mask_labels: BTreeMap<u16, String>,
    /// Why each keyframe was chosen (one per keyframe, e.g. `gripper closed`, `rest after
    /// motion`), when the keyframes were discovered from a recording; empty otherwise.
    pub keyframe_reasons: Vec<String>,
}

impl EpisodeMetadata {
    /// Metadata for an original demonstration of `task`.
    pub fn new(task: impl Into<String>, instruction: impl Into<String>, variation: u32) -> Self {
        Self {
            kind: EpisodeKind::Episode,
            task: task.into(),
            instruction: instruction.into(),
            variation,
            source_demo: None,
            transform: None,
            verification_error: None,
            drema_version: crate::VERSION.to_string(),
            format_version: crate::format::FORMAT_VERSION,
            mask_labels: BTreeMap::new(),
            keyframe_reasons: Vec::new(),
        }
    }
}

/// A whole episode in memory.
#[derive(Debug, Clone, PartialEq)]
pub struct Episode {
    /// File-level facts.
    pub metadata: EpisodeMetadata,
    /// The robot's URDF (XML text), when the file carries it as an attachment.
    pub robot_urdf: Option<String>,
    /// The robot's description (`robot.toml` text: base, TCP, arm joints, gripper, rest,
    /// gains; see drema-sim's `RobotDescription`), when the file carries it as an attachment.
    pub robot_description: Option<String>,
    /// Recorded steps in time order.
    pub steps: Vec<Step>,
    /// Keyframes in order.
    pub keyframes: Vec<Keyframe>,
    /// Observations per camera name, each in time order.
    pub observations: BTreeMap<String, Vec<CameraObservation>>,
}

impl Episode {
    /// An episode with metadata and nothing recorded yet.
    pub fn new(metadata: EpisodeMetadata) -> Self {
        Self {
            metadata,
            robot_urdf: None,
            robot_description: None,
            steps: Vec::new(),
            keyframes: Vec::new(),
            observations: BTreeMap::new(),
        }
    }

    /// First and last timestamp of anything recorded, ns; `None` when empty.
    pub fn time_range(&self) -> Option<(u64, u64)> {
        let times = self
            .steps
            .iter()
            .map(|s| s.time_ns)
            .chain(self.keyframes.iter().map(|k| k.time_ns))
            .chain(self.observations.values().flatten().map(|o| o.time_ns));
        times.fold(None, |acc, t| match acc {
            None => Some((t, t)),
            Some((lo, hi)) => Some((lo.min(t), hi.max(t))),
        })
    }

    /// The objects' poses at the last keyframe: the demonstration's goal.
    pub fn final_objects(&self) -> Option<&ObjectStates> {
        self.keyframes.last().map(|k| &k.objects)
    }

    /// Applies `transform` to every keyframe action and every object pose (keyframes and
    /// steps). Joint states, link poses and observations are *not* touched: those must come
    /// from executing the transformed actions, so they are cleared to make that explicit.
    pub fn transformed_targets(&self, transform: &EquivariantTransform) -> Episode {
        let t = transform.isometry();
        let keyframes = self
            .keyframes
            .iter()
            .map(|k| Keyframe {
                action: transform.apply_to_action(&k.action),
                objects: k.objects.iter().map(|(n, p)| (n.clone(), t * p)).collect(),
                ..k.clone()
            })
            .collect();
        let mut metadata = self.metadata.clone();
        metadata.transform = Some(*transform);
        Episode {
            metadata,
            robot_urdf: self.robot_urdf.clone(),
            robot_description: self.robot_description.clone(),
            steps: Vec::new(),
            keyframes,
            observations: BTreeMap::new(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Point3;

    fn pick_episode() -> Episode {
        let mut e = Episode::new(EpisodeMetadata::new("lift", "lift the cube", 0));
        let cube = Pose::translation(0.5, 0.1, 0.02);
        for (i, z) in [0.12, 0.02].into_iter().enumerate() {
            e.keyframes.push(Keyframe {
                index: i as u32,
                time_ns: i as u64 * 1_000_000_000,
                action: KeyframeAction {
                    t_world_tcp: Pose::translation(0.5, 0.1, z),
                    gripper_open: i == 0,
                    ignore_collisions: false,
                },
                objects: ObjectStates::from([("cube".to_string(), cube)]),
            });
        }
        e.steps.push(Step {
            time_ns: 0,
            joints: JointState::from_positions(vec!["j1".into(), "j2".into()], vec![0.1, -0.2]),
            links: BTreeMap::new(),
            objects: ObjectStates::new(),
        });
        e
    }

    #[test]
    fn transformed_targets_move_actions_and_objects_together_and_drop_stale_state() {
        let e = pick_episode();
        let t = EquivariantTransform::ObjectRotation {
            yaw: std::f64::consts::FRAC_PI_2,
            center: [0.5, 0.0, 0.3],
        };
        let moved = e.transformed_targets(&t);
        assert_eq!(moved.metadata.transform, Some(t));
        // The cube at (0.5, 0.1) turns 90° about (0.5, 0) to (0.4, 0); the TCP goes with it.
        let cube = moved.final_objects().unwrap()["cube"];
        assert!((cube.translation.vector - Point3::new(0.4, 0.0, 0.02).coords).norm() < 1e-12);
        let tcp = moved.keyframes[1].action.t_world_tcp;
        assert!((tcp.translation.vector - cube.translation.vector).norm() < 1e-12);
        assert!(moved.keyframes[0].action.gripper_open);
        // Joint states and observations must come from executing the new actions.
        assert!(moved.steps.is_empty() && moved.observations.is_empty());
        assert_eq!(e.steps[0].joints.position("j2"), Some(-0.2));
        assert_eq!(e.steps[0].joints.position("j3"), None);
        assert_eq!(e.time_range(), Some((0, 1_000_000_000)));
    }
}
