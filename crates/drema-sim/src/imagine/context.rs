//! The data one imagination passes between its steps: a prepared demo ([`DemoContext`]), its
//! policy cameras ([`PolicyCamera`]), and what a simulated candidate leaves to render and record
//! (snapshots, scenery, outcome). A leaf: every step imports it, it imports no step.

use std::collections::BTreeMap;

use drema_core::camera::CameraFrame;
use drema_core::episode::{Episode, JointState, ObjectStates};
use drema_core::geometry::Pose;
use drema_splat::cloud::GaussianCloud;

use crate::physics::ObjectSpec;

/// One demo, prepared for imagination.
#[derive(Debug, Clone)]
pub struct DemoContext {
    /// File name (for `source_demo` and the records).
    pub name: String,
    /// The demo itself (keyframes, metadata).
    pub episode: Episode,
    /// Its cameras.
    pub cameras: Vec<PolicyCamera>,
    /// The untransformed goal: final object poses in the world model's object frames.
    pub goal: ObjectStates,
    /// Where the goal came from: `demo` (its recorded object states) or `replay` (the world
    /// model's replay of the original).
    pub goal_source: String,
    /// The robot's joint state at the start of the demo.
    pub initial_joints: Option<JointState>,
    /// Why the demo's own untransformed replay fails in the world model (`reason: detail`),
    /// found before any candidate runs; `None` when it succeeds.
    pub replay_failure: Option<String>,
}

/// A camera of the demo, fixed in the world or carried by a robot link.
#[derive(Debug, Clone)]
pub struct PolicyCamera {
    /// The camera (its pose is the world pose for fixed cameras).
    pub frame: CameraFrame,
    /// The link it rides on and `T_link_camera`.
    pub attached: Option<(String, Pose)>,
}

impl PolicyCamera {
    pub(super) fn at(&self, links: &BTreeMap<String, Pose>) -> Option<CameraFrame> {
        match &self.attached {
            None => Some(self.frame.clone()),
            Some((link, t)) => links.get(link).map(|p| CameraFrame {
                t_world_camera: p * t,
                ..self.frame.clone()
            }),
        }
    }
}

/// The cameras of a demo: each camera's first observation; a camera whose pose changes is
/// attached to the link whose frame explains its motion best (constant `T_link_camera`).
pub fn policy_cameras(demo: &Episode) -> Vec<PolicyCamera> {
    let step_at = |t: u64| {
        demo.steps
            .iter()
            .min_by_key(|s| s.time_ns.abs_diff(t))
            .map(|s| &s.links)
    };
    let mut out = Vec::new();
    for list in demo.observations.values() {
        let Some(first) = list.first() else { continue };
        let moves = list.iter().any(|o| {
            (o.camera.t_world_camera.translation.vector
                - first.camera.t_world_camera.translation.vector)
                .norm()
                > 1e-6
        });
        let attached = if moves {
            let (Some(a), Some(b)) = (
                step_at(first.time_ns),
                list.last().and_then(|l| step_at(l.time_ns)),
            ) else {
                continue;
            };
            let last = list.last().expect("non-empty");
            a.iter()
                .filter_map(|(name, pa)| {
                    let pb = b.get(name)?;
                    let ta = pa.inverse() * first.camera.t_world_camera;
                    let tb = pb.inverse() * last.camera.t_world_camera;
                    let drift = (ta.translation.vector - tb.translation.vector).norm()
                        + ta.rotation.angle_to(&tb.rotation);
                    Some((drift, name.clone(), ta))
                })
                .min_by(|x, y| x.0.total_cmp(&y.0))
                .map(|(_, n, t)| (n, t))
        } else {
            None
        };
        if moves && attached.is_none() {
            continue;
        }
        out.push(PolicyCamera {
            frame: first.camera.clone(),
            attached,
        });
    }
    out
}

/// Fills in `T_world_link` for the demo's steps that recorded joint states but no link poses
/// (a ROS 2 bag's `/joint_states` without `/tf` of every link, as `import ros2` makes them):
/// forward kinematics of `model` with its base at `t_world_base`. Without them a camera that
/// moves with the hand could not be attached to its link and would be left out.
pub fn fill_link_poses(demo: &mut Episode, model: &crate::robot::RobotModel, t_world_base: &Pose) {
    for step in demo
        .steps
        .iter_mut()
        .filter(|s| s.links.is_empty() && !s.joints.names.is_empty())
    {
        step.links = model
            .link_poses_for(&step.joints)
            .into_iter()
            .map(|(name, pose)| (name, t_world_base * pose))
            .collect();
    }
}

/// What rendering an imagined episode needs besides the world: its (transformed, augmented)
/// background, distractors and the snapshots to render.
pub(super) struct Scenery {
    /// The background moved by `t_env` (table patches under objects included).
    pub(super) background: GaussianCloud,
    /// The environment transform of the candidate (identity for object rotations).
    pub(super) t_env: Pose,
    pub(super) distractors: Vec<Distractor>,
    pub(super) snapshots: Vec<Snapshot>,
}

/// The state of the imagined scene at an observation instant.
pub(super) struct Snapshot {
    pub(super) time_ns: u64,
    pub(super) objects: ObjectStates,
    pub(super) links: Vec<(String, Pose)>,
}

#[derive(Debug, Clone, Default)]
pub(super) struct Outcome {
    pub(super) reached: usize,
    pub(super) reason: Option<String>,
    pub(super) detail: String,
}

/// A distractor: its physics and its Gaussians (object frame).
pub(super) struct Distractor {
    pub(super) spec: ObjectSpec,
    pub(super) gaussians: GaussianCloud,
}

#[cfg(test)]
mod tests {
    use super::*;
    use drema_core::camera::PinholeIntrinsics;
    use drema_core::episode::{CameraObservation, EpisodeMetadata, Step};

    /// A demo as `import ros2` writes one: joint states only (no link poses) and a wrist
    /// camera on the hand. With the link poses filled in by FK, the wrist camera is attached
    /// to `panda_hand` at its hand–eye transform; without them it would be dropped.
    #[test]
    fn a_demo_without_link_poses_keeps_its_wrist_camera() {
        let model = crate::robot::RobotModel::panda();
        let base = Pose::translation(0.1, -0.2, 0.0);
        let t_hand_camera = Pose::translation(0.06, 0.0, 0.03);
        let mut demo = Episode::new(EpisodeMetadata::new("slide_block", "a test", 0));
        let mut q = JointState::from_positions(model.arm_joint_names(), model.rest());
        for i in 0..3u64 {
            q.positions[0] = 0.2 * i as f64;
            demo.steps.push(Step {
                time_ns: i * 1_000_000_000,
                joints: q.clone(),
                links: BTreeMap::new(),
                objects: ObjectStates::new(),
            });
            let hand = model
                .link_poses_for(&q)
                .into_iter()
                .find(|(n, _)| n == "panda_hand")
                .unwrap()
                .1;
            demo.observations
                .entry("wrist".into())
                .or_default()
                .push(CameraObservation {
                    time_ns: i * 1_000_000_000,
                    camera: CameraFrame {
                        name: "wrist".into(),
                        t_world_camera: base * hand * t_hand_camera,
                        intrinsics: PinholeIntrinsics::new(50.0, 50.0, 32.0, 32.0),
                        width: 64,
                        height: 64,
                    },
                    rgb: None,
                    depth: None,
                    mask: None,
                });
        }
        assert!(
            policy_cameras(&demo).is_empty(),
            "no links: the camera is dropped"
        );
        fill_link_poses(&mut demo, &model, &base);
        let cameras = policy_cameras(&demo);
        assert_eq!(cameras.len(), 1);
        let (link, _) = cameras[0].attached.clone().expect("attached to a link");
        // The hand or a link rigidly fixed to it (panda_link8): either explains the motion.
        assert!(link == "panda_hand" || link == "panda_link8", "{link}");
        // At a posture the demo never had, the camera rides on the hand.
        q.positions[3] -= 0.3;
        let links: BTreeMap<String, Pose> = model
            .link_poses_for(&q)
            .into_iter()
            .map(|(n, p)| (n, base * p))
            .collect();
        let at = cameras[0].at(&links).expect("its link is there");
        let expected = links["panda_hand"] * t_hand_camera;
        assert!((at.t_world_camera.translation.vector - expected.translation.vector).norm() < 1e-9);
        assert!(at.t_world_camera.rotation.angle_to(&expected.rotation) < 1e-9);
    }
}
