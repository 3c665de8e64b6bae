//! The f64 kinematic chain from the base to the TCP, parsed from a URDF: joints, limits, link
//! poses, forward kinematics and the geometric Jacobian.

use std::collections::HashMap;
use std::path::Path;

use nalgebra::{DMatrix, Isometry3, Translation3, UnitQuaternion, Vector3};
use rapier3d_urdf::urdf_rs;

use crate::SimError;

use super::config::*;
use super::package::*;

/// One movable or fixed joint of the kinematic chain.
#[derive(Debug, Clone)]
pub struct ChainJoint {
    /// URDF joint name.
    pub name: String,
    /// URDF child link name.
    pub child_link: String,
    /// `T_parent_joint` at q = 0.
    pub origin: Isometry3<f64>,
    /// Unit axis in the joint frame (zero for fixed joints).
    pub axis: Vector3<f64>,
    /// Revolute (true) or prismatic (false); ignored for fixed joints.
    pub revolute: bool,
    /// Whether the joint moves.
    pub movable: bool,
    /// Position limits (rad or m); ±∞ for continuous joints.
    pub limits: [f64; 2],
    /// Effort limit from the URDF (N·m or N).
    pub effort: f64,
    /// Velocity limit from the URDF (rad/s or m/s).
    pub velocity: f64,
}

impl ChainJoint {
    pub(super) fn motion(&self, q: f64) -> Isometry3<f64> {
        if !self.movable {
            Isometry3::identity()
        } else if self.revolute {
            Isometry3::from_parts(
                Translation3::identity(),
                UnitQuaternion::from_scaled_axis(self.axis * q),
            )
        } else {
            Isometry3::translation(self.axis.x * q, self.axis.y * q, self.axis.z * q)
        }
    }
}

/// A parsed robot: the URDF (with mesh paths resolved to files), its base-to-TCP chain, and
/// the configuration drema drives it with.
#[derive(Debug, Clone)]
pub struct RobotModel {
    /// The parsed URDF, mesh filenames replaced by resolved absolute paths.
    pub urdf: urdf_rs::Robot,
    /// Root link name.
    pub root_link: String,
    /// Joints from the root to the TCP link, fixed ones included.
    pub chain: Vec<ChainJoint>,
    /// Indices into `chain` of the movable joints (the arm), base to tip.
    pub arm: Vec<usize>,
    /// Gripper joints as (name, parent link, limits, effort).
    pub gripper: Vec<ChainJoint>,
    /// How drema drives the robot.
    pub config: RobotConfig,
}

pub(crate) fn urdf_pose(p: &urdf_rs::Pose) -> Isometry3<f64> {
    let [x, y, z] = p.xyz.0;
    let [r, pch, yaw] = p.rpy.0;
    // URDF rpy is fixed-axis roll, pitch, yaw: R = Rz(yaw) · Ry(pitch) · Rx(roll).
    Isometry3::from_parts(
        Translation3::new(x, y, z),
        UnitQuaternion::from_euler_angles(r, pch, yaw),
    )
}

pub(super) fn chain_joint(j: &urdf_rs::Joint) -> ChainJoint {
    use urdf_rs::JointType;
    let axis = Vector3::from(j.axis.xyz.0);
    let axis = if axis.norm() > 0.0 {
        axis.normalize()
    } else {
        Vector3::z()
    };
    let (movable, revolute, limits) = match j.joint_type {
        JointType::Revolute => (true, true, [j.limit.lower, j.limit.upper]),
        JointType::Continuous => (true, true, [f64::NEG_INFINITY, f64::INFINITY]),
        JointType::Prismatic => (true, false, [j.limit.lower, j.limit.upper]),
        _ => (false, true, [0.0, 0.0]),
    };
    ChainJoint {
        name: j.name.clone(),
        child_link: j.child.link.clone(),
        origin: urdf_pose(&j.origin),
        axis: if movable { axis } else { Vector3::zeros() },
        revolute,
        movable,
        limits,
        effort: j.limit.effort,
        velocity: j.limit.velocity,
    }
}

impl RobotModel {
    /// The bundled Franka Panda with its TCP link `panda_tcp`.
    pub fn panda() -> Self {
        Self::from_urdf_str(
            PANDA_URDF,
            Path::new("."),
            &PackageResolver::with_roots_only([]),
            RobotConfig::panda("panda_tcp"),
        )
        .expect("the bundled Panda URDF is valid")
    }

    /// Loads a URDF file, resolving its meshes (see [`PackageResolver`]).
    pub fn from_urdf_file(
        path: &Path,
        resolver: &PackageResolver,
        config: RobotConfig,
    ) -> Result<Self, SimError> {
        let text = std::fs::read_to_string(path).map_err(|e| SimError::Urdf {
            file: path.display().to_string(),
            problem: e.to_string(),
        })?;
        let dir = path.parent().unwrap_or(Path::new("."));
        Self::from_urdf_str(&text, dir, resolver, config).map_err(|e| match e {
            SimError::Urdf { problem, .. } => SimError::Urdf {
                file: path.display().to_string(),
                problem,
            },
            other => other,
        })
    }

    /// Parses URDF text whose relative mesh paths are relative to `urdf_dir`.
    pub fn from_urdf_str(
        text: &str,
        urdf_dir: &Path,
        resolver: &PackageResolver,
        config: RobotConfig,
    ) -> Result<Self, SimError> {
        let bad = |problem: String| SimError::Urdf {
            file: "<urdf text>".into(),
            problem,
        };
        let mut urdf = urdf_rs::read_from_string(text).map_err(|e| bad(e.to_string()))?;
        for link in &mut urdf.links {
            let geometries = link
                .collision
                .iter_mut()
                .map(|c| &mut c.geometry)
                .chain(link.visual.iter_mut().map(|v| &mut v.geometry));
            for geometry in geometries {
                if let urdf_rs::Geometry::Mesh { filename, .. } = geometry {
                    *filename = resolver
                        .resolve(filename, urdf_dir)?
                        .to_string_lossy()
                        .into_owned();
                }
            }
        }
        let parent_joint: HashMap<&str, &urdf_rs::Joint> = urdf
            .joints
            .iter()
            .map(|j| (j.child.link.as_str(), j))
            .collect();
        if !urdf.links.iter().any(|l| l.name == config.tcp_link) {
            return Err(bad(format!(
                "no link named {:?} (the TCP link)",
                config.tcp_link
            )));
        }
        let mut chain = Vec::new();
        let mut link = config.tcp_link.as_str();
        while let Some(j) = parent_joint.get(link) {
            chain.push(chain_joint(j));
            link = j.parent.link.as_str();
            if chain.len() > urdf.joints.len() {
                return Err(bad("the joint graph has a cycle".into()));
            }
        }
        chain.reverse();
        let root_link = link.to_string();
        let arm: Vec<usize> = (0..chain.len()).filter(|&i| chain[i].movable).collect();
        let mut gripper = Vec::new();
        for name in &config.gripper_joints {
            let j = urdf
                .joints
                .iter()
                .find(|j| &j.name == name)
                .ok_or_else(|| bad(format!("no gripper joint named {name:?}")))?;
            let cj = chain_joint(j);
            if !cj.movable || cj.revolute {
                return Err(bad(format!("gripper joint {name:?} is not prismatic")));
            }
            gripper.push(cj);
        }
        if !config.rest.is_empty() && config.rest.len() != arm.len() {
            return Err(bad(format!(
                "rest posture has {} values for {} arm joints",
                config.rest.len(),
                arm.len()
            )));
        }
        Ok(Self {
            urdf,
            root_link,
            chain,
            arm,
            gripper,
            config,
        })
    }

    /// Number of arm joints.
    pub fn dof(&self) -> usize {
        self.arm.len()
    }

    /// Names of the arm joints, base to tip.
    pub fn arm_joint_names(&self) -> Vec<String> {
        self.arm
            .iter()
            .map(|&i| self.chain[i].name.clone())
            .collect()
    }

    /// The arm joints' position limits.
    pub fn arm_limits(&self) -> Vec<[f64; 2]> {
        self.arm.iter().map(|&i| self.chain[i].limits).collect()
    }

    /// Reflected inertia of each arm joint (configured, else [`DEFAULT_ARMATURE`]).
    pub fn arm_armature(&self) -> Vec<f64> {
        if self.config.arm_armature.len() == self.dof() {
            self.config.arm_armature.clone()
        } else {
            vec![DEFAULT_ARMATURE; self.dof()]
        }
    }

    /// The rest posture (the configured one, else mid-range).
    pub fn rest(&self) -> Vec<f64> {
        if !self.config.rest.is_empty() {
            return self.config.rest.clone();
        }
        self.arm_limits()
            .iter()
            .map(|[lo, hi]| {
                if lo.is_finite() && hi.is_finite() {
                    0.5 * (lo + hi)
                } else {
                    0.0
                }
            })
            .collect()
    }

    /// Walks the chain for arm joint positions `q`, calling `visit` with each joint and
    /// `T_base_child` of its child link.
    pub(super) fn walk_chain(
        &self,
        q: &[f64],
        mut visit: impl FnMut(&ChainJoint, &Isometry3<f64>),
    ) -> Isometry3<f64> {
        let mut t = Isometry3::identity();
        let mut movable = q.iter();
        for j in &self.chain {
            let qi = if j.movable {
                movable.next().copied().unwrap_or(0.0)
            } else {
                0.0
            };
            t = t * j.origin * j.motion(qi);
            visit(j, &t);
        }
        t
    }

    /// `T_base_link` of every link on the chain for arm joint positions `q` (base link first,
    /// TCP link last), in the robot's base frame.
    pub fn chain_poses(&self, q: &[f64]) -> Vec<(String, Isometry3<f64>)> {
        let mut out = vec![(self.root_link.clone(), Isometry3::identity())];
        self.walk_chain(q, |j, t| out.push((j.child_link.clone(), *t)));
        out
    }

    /// `T_base_link` of every link of the URDF tree (not only the chain), with each movable
    /// joint at its position in `joints` (by name; absent joints at 0, mimic joints follow their
    /// own entry), in the robot's base frame, root first.
    pub fn link_poses_for(
        &self,
        joints: &drema_core::episode::JointState,
    ) -> Vec<(String, Isometry3<f64>)> {
        let mut out = vec![(self.root_link.clone(), Isometry3::identity())];
        let mut frontier = vec![(self.root_link.clone(), Isometry3::identity())];
        while let Some((link, t)) = frontier.pop() {
            for j in self.urdf.joints.iter().filter(|j| j.parent.link == link) {
                let cj = chain_joint(j);
                let q = joints.position(&j.name).unwrap_or(0.0);
                let child = t * cj.origin * cj.motion(q);
                out.push((cj.child_link.clone(), child));
                frontier.push((cj.child_link, child));
            }
        }
        out
    }

    /// `T_base_tcp` for arm joint positions `q`.
    pub fn fk(&self, q: &[f64]) -> Isometry3<f64> {
        self.walk_chain(q, |_, _| {})
    }

    /// The TCP pose and the 6×n geometric Jacobian (rows: linear, then angular velocity, in the
    /// base frame) at `q`.
    pub fn jacobian(&self, q: &[f64]) -> (Isometry3<f64>, DMatrix<f64>) {
        let mut t = Isometry3::identity();
        let mut axes = Vec::with_capacity(self.arm.len());
        let mut k = 0;
        for j in &self.chain {
            t *= j.origin;
            if j.movable {
                let axis_world = t.rotation * j.axis;
                axes.push((t.translation.vector, axis_world, j.revolute));
                t *= j.motion(q[k]);
                k += 1;
            }
        }
        let p = t.translation.vector;
        let mut jac = DMatrix::zeros(6, axes.len());
        for (c, (origin, axis, revolute)) in axes.iter().enumerate() {
            if *revolute {
                let lin = axis.cross(&(p - origin));
                jac.fixed_view_mut::<3, 1>(0, c).copy_from(&lin);
                jac.fixed_view_mut::<3, 1>(3, c).copy_from(axis);
            } else {
                jac.fixed_view_mut::<3, 1>(0, c).copy_from(axis);
            }
        }
        (t, jac)
    }
}
