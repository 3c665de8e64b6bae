//! Whether a demo agrees with itself: its keyframes' TCP poses against the forward kinematics
//! of its own joint states at the description's TCP (issue \[17\] point 5). A demo whose
//! keyframes were recorded at another TCP (the fingertips' midpoint, say, where the
//! description's TCP is the gripper's base) cannot be replayed: IK would place the wrong point
//! at every keyframe. [`demo_agreement`] measures the disagreement and, when it is one fixed
//! transform, says which `[tcp]` (or base pose) would remove it.

use drema_core::episode::Episode;
use drema_core::geometry::Pose;
use nalgebra::{Quaternion, UnitQuaternion, Vector3};

use super::chain::RobotModel;

/// Keyframe poses within this distance of their forward kinematics agree, metres.
pub const AGREEMENT_DISTANCE_M: f64 = 0.005;
/// … and within this angle, radians (3°).
pub const AGREEMENT_ANGLE_RAD: f64 = 0.052_359_877_559_829_89;

/// What [`demo_agreement`] found.
#[derive(Debug, Clone, PartialEq)]
pub struct Agreement {
    /// Keyframes compared (those with a joint state of every arm joint at their time).
    pub compared: usize,
    /// The keyframe farthest from its forward kinematics: its index, the recorded
    /// `T_world_tcp` and the forward kinematics' `T_world_tcp`.
    pub worst: Option<(u32, Pose, Pose)>,
    /// Its distance, metres, and the largest angle over the keyframes, radians.
    pub distance_m: f64,
    /// See `distance_m`.
    pub angle_rad: f64,
    /// When the recorded poses are the forward kinematics' moved by one fixed transform in
    /// the TCP frame (each within the agreement's 5 mm and 3° of it): the `[tcp]` offset (`T_link_tcp` in the
    /// description's TCP link) that makes them agree.
    pub tcp_fix: Option<Pose>,
    /// When they are moved by one fixed transform in the world frame instead: the robot base
    /// pose `T_world_base` that makes them agree (a wrong base link or base pose).
    pub base_fix: Option<Pose>,
}

impl Agreement {
    /// Whether every compared keyframe is within [`AGREEMENT_DISTANCE_M`] and
    /// [`AGREEMENT_ANGLE_RAD`] (a demo with nothing to compare agrees).
    pub fn agrees(&self) -> bool {
        self.distance_m <= AGREEMENT_DISTANCE_M && self.angle_rad <= AGREEMENT_ANGLE_RAD
    }

    /// The disagreement in words, for an error: both poses, the offset, the likely cause and
    /// the fix when there is one. `model` names the TCP link.
    pub fn describe(&self, model: &RobotModel) -> String {
        let Some((k, recorded, fk)) = &self.worst else {
            return "no keyframe could be compared".into();
        };
        let p = |pose: &Pose| {
            let t = pose.translation.vector;
            format!("({:.4}, {:.4}, {:.4}) m", t.x, t.y, t.z)
        };
        let offset = fk.inverse() * recorded;
        let o = offset.translation.vector;
        let mut s = format!(
            "its keyframe {k} puts the TCP at {} but the forward kinematics of its own joint \
             state at the description's TCP ({:?}) gives {}: {:.1} mm apart ({:.4}, {:.4}, \
             {:.4}) m in the TCP frame, up to {:.1}° of rotation over {} keyframes",
            p(recorded),
            model.description.tcp.link,
            p(fk),
            self.distance_m * 1e3,
            clean(o.x),
            clean(o.y),
            clean(o.z),
            self.angle_rad.to_degrees(),
            self.compared
        );
        let tcp = self.tcp_fix.map(|fix| {
            let (xyz, rpy) = parts(&fix);
            format!(
                "the demo was recorded at another TCP: with `[tcp] link = {:?}, xyz = [{xyz}], \
                 rpy = [{rpy}]` in the robot.toml they agree",
                model.description.tcp.link
            )
        });
        let base = self.base_fix.map(|fix| {
            let (xyz, rpy) = parts(&fix);
            format!(
                "the robot's base is elsewhere than the world model puts it (a wrong base link \
                 or base pose): a base at xyz ({xyz}) m, rpy ({rpy}) would make them agree"
            )
        });
        match (tcp, base) {
            (Some(tcp), Some(base)) => s.push_str(&format!(
                ". The offset is one fixed transform in the TCP frame and in the world frame \
                 alike (the TCP's orientation barely changes over the demo), so either {tcp}, \
                 or {base}"
            )),
            (Some(tcp), None) => s.push_str(&format!(
                ". The offset is one fixed transform in the TCP frame, so {tcp}"
            )),
            (None, Some(base)) => s.push_str(&format!(
                ". The offset is one fixed transform in the world frame, so {base}"
            )),
            (None, None) => s.push_str(
                ". The offset changes from keyframe to keyframe: the keyframes and the joint \
                 states are not of the same motion (a clock offset, or another robot)",
            ),
        }
        s
    }
}

/// `pose`'s translation and URDF roll, pitch, yaw as "x, y, z" at four decimals.
fn parts(pose: &Pose) -> (String, String) {
    let t = pose.translation.vector;
    let (r, p, y) = pose.rotation.euler_angles();
    let list = |v: [f64; 3]| v.map(|x| format!("{:.4}", clean(x))).join(", ");
    (list([t.x, t.y, t.z]), list([r, p, y]))
}

/// `v`, with what prints as −0.0000 at four decimals printed as 0.0000.
fn clean(v: f64) -> f64 {
    if v.abs() < 5e-5 { 0.0 } else { v }
}

/// Compares `episode`'s keyframe TCP poses (world frame) with the forward kinematics of its
/// joint states around each keyframe's time (of those within 50 ms, the nearest pose) for a
/// robot whose base is at `t_world_base`.
pub fn demo_agreement(model: &RobotModel, t_world_base: &Pose, episode: &Episode) -> Agreement {
    let arm = model.arm_joint_names();
    let mut pairs: Vec<(u32, Pose, Pose)> = Vec::new();
    for k in &episode.keyframes {
        // The joint states within 50 ms of the keyframe (the streams of a recording are not
        // sampled together): the one whose TCP is nearest the keyframe's.
        let recorded = k.action.t_world_tcp;
        let best = episode
            .steps
            .iter()
            .filter(|s| s.time_ns.abs_diff(k.time_ns) <= 50_000_000)
            .filter_map(|s| {
                let q: Option<Vec<f64>> = arm.iter().map(|n| s.joints.position(n)).collect();
                Some(t_world_base * model.fk(&q?))
            })
            .min_by(|a, b| {
                let d = |p: &Pose| (p.translation.vector - recorded.translation.vector).norm();
                d(a).total_cmp(&d(b))
            });
        if let Some(fk) = best {
            pairs.push((k.index, recorded, fk));
        }
    }
    let mut out = Agreement {
        compared: pairs.len(),
        worst: None,
        distance_m: 0.0,
        angle_rad: 0.0,
        tcp_fix: None,
        base_fix: None,
    };
    for (k, recorded, fk) in &pairs {
        let d = (recorded.translation.vector - fk.translation.vector).norm();
        let a = recorded.rotation.angle_to(&fk.rotation);
        if out.worst.is_none() || d > out.distance_m {
            out.distance_m = d;
            out.worst = Some((*k, *recorded, *fk));
        }
        out.angle_rad = out.angle_rad.max(a);
    }
    if out.agrees() || pairs.is_empty() {
        return out;
    }
    // One fixed transform? In the TCP frame (recorded = fk · δ) or in the world (recorded = ε · fk).
    let tcp_offsets: Vec<Pose> = pairs.iter().map(|(_, r, f)| f.inverse() * r).collect();
    let world_offsets: Vec<Pose> = pairs.iter().map(|(_, r, f)| r * f.inverse()).collect();
    out.tcp_fix = constant(&tcp_offsets).map(|delta| model.tcp_offset * delta);
    out.base_fix = constant(&world_offsets).map(|eps| eps * t_world_base);
    out
}

/// The mean of `poses` when every one is within [`AGREEMENT_DISTANCE_M`] and
/// [`AGREEMENT_ANGLE_RAD`] of it: with the mean as the fix, every keyframe agrees.
fn constant(poses: &[Pose]) -> Option<Pose> {
    let first = poses.first()?;
    let n = poses.len() as f64;
    let t: Vector3<f64> = poses
        .iter()
        .map(|p| p.translation.vector)
        .sum::<Vector3<f64>>()
        / n;
    let q0 = first.rotation.into_inner().coords;
    let sum = poses.iter().fold(nalgebra::Vector4::zeros(), |acc, p| {
        let q = p.rotation.into_inner().coords;
        acc + if q.dot(&q0) < 0.0 { -q } else { q }
    });
    let mean = Pose::from_parts(
        t.into(),
        UnitQuaternion::from_quaternion(Quaternion::from(sum)),
    );
    poses
        .iter()
        .all(|p| {
            (p.translation.vector - t).norm() <= AGREEMENT_DISTANCE_M
                && p.rotation.angle_to(&mean.rotation) <= AGREEMENT_ANGLE_RAD
        })
        .then_some(mean)
}
