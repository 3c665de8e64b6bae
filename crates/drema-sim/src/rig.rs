//! The policy camera rig: where the cameras a policy sees through stand — three fixed around
//! the table (front, left_shoulder, right_shoulder) and one on the hand — at 128×128 (DESIGN.md's
//! defaults). `build` reports coverage for its fixed cameras; the reference suite records from it.

use drema_core::camera::{CameraFrame, PinholeIntrinsics};
use drema_core::geometry::Pose;
use nalgebra::{Isometry3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};

use crate::physics::Scene;

/// A camera looking from `eye` at `target` (OpenCV optical frame), `up` fixing the roll.
pub fn look_at(eye: Point3<f64>, target: Point3<f64>, up: Vector3<f64>) -> Pose {
    let forward = (target - eye).normalize();
    let right = forward.cross(&up).normalize();
    let down = forward.cross(&right);
    let rotation = Rotation3::from_basis_unchecked(&[right, down, forward]);
    Isometry3::from_parts(
        Translation3::from(eye.coords),
        UnitQuaternion::from_rotation_matrix(&rotation),
    )
}

/// Where the policy cameras are: three fixed around the table, one on the hand.
#[derive(Debug, Clone)]
pub struct CameraRig {
    /// Image width and height, pixels (128 by default).
    pub width: u32,
    /// See `width`.
    pub height: u32,
    /// Static cameras: name, `T_world_camera`, vertical field of view (radians).
    pub fixed: Vec<(String, Pose, f64)>,
    /// The wrist camera's `T_hand_camera` and field of view; `None` for no wrist camera.
    pub wrist: Option<(Pose, f64)>,
}

impl Default for CameraRig {
    fn default() -> Self {
        let target = Point3::new(0.45, 0.0, 0.05);
        let up = Vector3::z();
        Self {
            width: 128,
            height: 128,
            fixed: vec![
                (
                    "front".into(),
                    look_at(Point3::new(1.35, 0.0, 0.75), target, up),
                    45f64.to_radians(),
                ),
                (
                    "left_shoulder".into(),
                    look_at(Point3::new(0.2, 0.6, 0.8), target, up),
                    50f64.to_radians(),
                ),
                (
                    "right_shoulder".into(),
                    look_at(Point3::new(0.2, -0.6, 0.8), target, up),
                    50f64.to_radians(),
                ),
            ],
            // Behind the fingers on the hand, looking down past them (hand +z is "forward").
            wrist: Some((
                look_at(
                    Point3::new(0.06, 0.0, 0.03),
                    Point3::new(0.0, 0.0, 0.2),
                    Vector3::x(),
                ),
                70f64.to_radians(),
            )),
        }
    }
}

impl CameraRig {
    /// The fixed cameras' frames (`T_world_camera`), which do not depend on the robot.
    pub fn fixed_frames(&self) -> Vec<CameraFrame> {
        self.fixed
            .iter()
            .map(|(name, pose, fov)| CameraFrame {
                name: name.clone(),
                t_world_camera: *pose,
                intrinsics: PinholeIntrinsics::from_vertical_fov(*fov, self.width, self.height),
                width: self.width,
                height: self.height,
            })
            .collect()
    }

    /// The cameras' frames for the scene's current robot pose: the fixed ones, then the wrist
    /// camera on the robot's wrist link (its description's `wrist_link`, `panda_hand` for the
    /// Panda) where there is one.
    pub fn frames(&self, scene: &Scene) -> Vec<CameraFrame> {
        let wrist = scene.robot_model().map(|m| m.wrist_link().to_string());
        let hand = scene
            .link_poses()
            .into_iter()
            .find(|(n, _)| Some(n) == wrist.as_ref())
            .map(|(_, p)| p);
        self.frames_with_hand(hand.as_ref())
    }

    /// The cameras' frames with the hand at `t_world_hand` (the wrist camera only when there is
    /// one and the hand is given), fixed cameras first.
    pub fn frames_with_hand(&self, t_world_hand: Option<&Pose>) -> Vec<CameraFrame> {
        let mut out = self.fixed_frames();
        if let (Some((t_hand_camera, fov)), Some(hand)) = (&self.wrist, t_world_hand) {
            out.push(CameraFrame {
                name: "wrist".into(),
                t_world_camera: hand * t_hand_camera,
                intrinsics: PinholeIntrinsics::from_vertical_fov(*fov, self.width, self.height),
                width: self.width,
                height: self.height,
            });
        }
        out
    }
}
