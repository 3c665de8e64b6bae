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

/// One joint of the gripper: a driven joint or one that mimics it, with its positions at the
/// gripper's open and closed states.
#[derive(Debug, Clone)]
pub struct GripperJoint {
    /// The URDF joint.
    pub joint: ChainJoint,
    /// Position when open (m or rad).
    pub open: f64,
    /// Position when closed (m or rad).
    pub closed: f64,
    /// Drive force or torque limit (N or N·m).
    pub effort: f64,
    /// The gripper joint it mimics, `(name, multiplier, offset)`; `None` for a driven joint.
    pub mimics: Option<(String, f64, f64)>,
}

impl GripperJoint {
    /// Its position at opening `fraction` (1 open, 0 closed).
    pub fn at(&self, fraction: f64) -> f64 {
        self.closed + fraction * (self.open - self.closed)
    }
}

/// A parsed robot: the URDF (with mesh paths resolved to files), its base-to-TCP chain, and
/// the description drema drives it with.
#[derive(Debug, Clone)]
pub struct RobotModel {
    /// The parsed URDF, mesh filenames replaced by resolved absolute paths.
    pub urdf: urdf_rs::Robot,
    /// The URDF's root link.
    pub root_link: String,
    /// The base link (the robot's base frame; the root unless the description says otherwise).
    pub base_link: String,
    /// `T_root_base`: where the base link sits in the root's frame (fixed joints only).
    pub t_root_base: Isometry3<f64>,
    /// Joints from the base link to the TCP link, fixed ones included.
    pub chain: Vec<ChainJoint>,
    /// Indices into `chain` of the movable joints (the arm), base to tip.
    pub arm: Vec<usize>,
    /// The gripper's joints: driven ones first, then those that mimic them.
    pub gripper: Vec<GripperJoint>,
    /// `T_tcplink_tcp`, the description's TCP offset.
    pub tcp_offset: Isometry3<f64>,
    /// How drema drives the robot.
    pub description: RobotDescription,
    /// What was assumed while loading (an inferred description, meshes found only through the
    /// URDF's own folder), one sentence each.
    pub notes: Vec<String>,
}

pub(crate) fn urdf_pose(p: &urdf_rs::Pose) -> Isometry3<f64> {
    let [x, y, z] = p.xyz.0;
    let [r, pch, yaw] = p.rpy.0;
    rpy_pose([x, y, z], [r, pch, yaw])
}

/// The pose of a URDF-style origin: translation and fixed-axis roll, pitch, yaw.
pub(crate) fn rpy_pose(xyz: [f64; 3], rpy: [f64; 3]) -> Isometry3<f64> {
    // URDF rpy is fixed-axis roll, pitch, yaw: R = Rz(yaw) · Ry(pitch) · Rx(roll).
    Isometry3::from_parts(
        Translation3::new(xyz[0], xyz[1], xyz[2]),
        UnitQuaternion::from_euler_angles(rpy[0], rpy[1], rpy[2]),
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
    /// The bundled Franka Panda, driven by its description (`assets/panda.robot.toml`).
    pub fn panda() -> Self {
        Self::from_urdf_str(
            PANDA_URDF,
            Path::new("."),
            &PackageResolver::with_roots_only([]),
            Some(RobotDescription::panda()),
        )
        .expect("the bundled Panda URDF and description are valid")
    }

    /// Loads a URDF file, resolving its meshes (see [`PackageResolver`]), driven by
    /// `description` (`None`: inferred, see [`RobotDescription::infer`]).
    pub fn from_urdf_file(
        path: &Path,
        resolver: &PackageResolver,
        description: Option<RobotDescription>,
    ) -> Result<Self, SimError> {
        Self::read_urdf_file(path, resolver, description).map(|(_, model)| model)
    }

    /// [`from_urdf_file`](Self::from_urdf_file), also returning the URDF text as read (for
    /// attaching to the files drema writes).
    pub fn read_urdf_file(
        path: &Path,
        resolver: &PackageResolver,
        description: Option<RobotDescription>,
    ) -> Result<(String, Self), SimError> {
        let text = std::fs::read_to_string(path).map_err(|e| SimError::Urdf {
            file: path.display().to_string(),
            problem: e.to_string(),
        })?;
        let dir = path.parent().unwrap_or(Path::new("."));
        let model =
            Self::from_urdf_str(&text, dir, resolver, description).map_err(|e| match e {
                SimError::Urdf { problem, .. } => SimError::Urdf {
                    file: path.display().to_string(),
                    problem,
                },
                other => other,
            })?;
        Ok((text, model))
    }

    /// The robot a command's `--urdf` and `--robot` files name: the URDF given, else the one
    /// the description names (relative to the description); driven by the description, else by
    /// one inferred from the URDF. `None` when neither file is given. Returns the URDF text as
    /// read, the description as given (`None` when inferred) and the model.
    pub fn from_files(
        urdf: Option<&Path>,
        description: Option<&Path>,
        resolver: &PackageResolver,
    ) -> Result<Option<(String, Option<RobotDescription>, Self)>, SimError> {
        let given = description.map(RobotDescription::load).transpose()?;
        let path = match (urdf, &given, description) {
            (Some(p), _, _) => p.to_path_buf(),
            (None, Some(d), Some(file)) => match &d.urdf {
                Some(rel) => file.parent().unwrap_or(Path::new(".")).join(rel),
                None => {
                    return Err(SimError::Description {
                        file: file.display().to_string(),
                        problem: "names no `urdf` and none was given (--urdf)".into(),
                    });
                }
            },
            _ => return Ok(None),
        };
        let (text, model) = Self::read_urdf_file(&path, resolver, given.clone())?;
        Ok(Some((text, given, model)))
    }

    /// Parses URDF text whose relative mesh paths are relative to `urdf_dir`, driven by
    /// `description` (`None`: inferred from the URDF, the assumptions in [`RobotModel::notes`]).
    pub fn from_urdf_str(
        text: &str,
        urdf_dir: &Path,
        resolver: &PackageResolver,
        description: Option<RobotDescription>,
    ) -> Result<Self, SimError> {
        let bad = |problem: String| SimError::Urdf {
            file: "<urdf text>".into(),
            problem,
        };
        let mut urdf = urdf_rs::read_from_string(text).map_err(|e| bad(e.to_string()))?;
        for mount in description.iter().flat_map(|d| &d.mount) {
            mount.apply(&mut urdf).map_err(bad)?;
        }
        let mut notes = Vec::new();
        for filename in mesh_filenames_mut(&mut urdf) {
            *filename = resolver
                .resolve_noting(filename, urdf_dir, &mut notes)?
                .to_string_lossy()
                .into_owned();
        }
        let description = match description {
            Some(d) => d,
            None => {
                let (d, assumed) = RobotDescription::infer(&urdf);
                notes.extend(
                    assumed
                        .into_iter()
                        .map(|n| format!("no robot description: {n}")),
                );
                d
            }
        };
        let mut model = Self::assemble(urdf, description).map_err(bad)?;
        model.notes.splice(0..0, notes);
        Ok(model)
    }

    /// Checks `description` against `urdf` and builds the chain, arm and gripper.
    fn assemble(urdf: urdf_rs::Robot, description: RobotDescription) -> Result<Self, String> {
        let parent_joint: HashMap<&str, &urdf_rs::Joint> = urdf
            .joints
            .iter()
            .map(|j| (j.child.link.as_str(), j))
            .collect();
        let has_link = |name: &str| urdf.links.iter().any(|l| l.name == name);
        let links_hint = || {
            let names: Vec<&str> = urdf.links.iter().map(|l| l.name.as_str()).collect();
            format!("its links: {}", names.join(", "))
        };
        let tcp_link = description.tcp.link.as_str();
        if !has_link(tcp_link) {
            return Err(format!(
                "no link named {tcp_link:?} (the description's TCP link; {})",
                links_hint()
            ));
        }
        // The root: walk up from the TCP.
        let mut root = tcp_link;
        let mut hops = 0;
        while let Some(j) = parent_joint.get(root) {
            root = j.parent.link.as_str();
            hops += 1;
            if hops > urdf.joints.len() {
                return Err("the joint graph has a cycle".into());
            }
        }
        let base_link = description.base_link.clone().unwrap_or(root.to_string());
        if !has_link(&base_link) {
            return Err(format!(
                "no link named {base_link:?} (the description's base link; {})",
                links_hint()
            ));
        }
        // Chain: TCP link up to the base link.
        let mut chain = Vec::new();
        let mut link = tcp_link;
        while link != base_link {
            let Some(j) = parent_joint.get(link) else {
                return Err(format!(
                    "the chain from the TCP link {tcp_link:?} does not reach the base link                      {base_link:?} (it ends at the root {link:?})"
                ));
            };
            chain.push(chain_joint(j));
            link = j.parent.link.as_str();
        }
        chain.reverse();
        // Base link under the root: fixed joints only.
        let mut t_root_base = Isometry3::identity();
        let mut link = base_link.as_str();
        while let Some(j) = parent_joint.get(link) {
            let cj = chain_joint(j);
            if cj.movable {
                return Err(format!(
                    "the base link {base_link:?} hangs from the root through the movable joint                      {:?}; a base link must be fixed to the root",
                    j.name
                ));
            }
            t_root_base = cj.origin * t_root_base;
            link = j.parent.link.as_str();
        }
        // Gripper: driven joints, then every joint mimicking one of them (transitively).
        let joint = |name: &str| urdf.joints.iter().find(|j| j.name == name);
        let mut gripper: Vec<GripperJoint> = Vec::new();
        if let Some(g) = &description.gripper {
            if g.joints.is_empty() {
                return Err(
                    "the description's [gripper] lists no joints (leave [gripper] out \
                            for a robot without one)"
                        .into(),
                );
            }
            if g.open.len() != g.joints.len() || g.closed.len() != g.joints.len() {
                return Err(format!(
                    "the description's [gripper] has {} joints but {} open and {} closed \
                     positions",
                    g.joints.len(),
                    g.open.len(),
                    g.closed.len()
                ));
            }
            if let Some(e) = &g.effort
                && e.len() != g.joints.len()
            {
                return Err(format!(
                    "the description's [gripper] has {} joints but {} effort limits",
                    g.joints.len(),
                    e.len()
                ));
            }
            if let Some(e) = g.mimic_effort
                && !(e.is_finite() && e >= 0.0)
            {
                return Err(format!(
                    "the description's [gripper] mimic_effort is {e}: it must be 0 or more"
                ));
            }
            for (k, name) in g.joints.iter().enumerate() {
                let j = joint(name).ok_or_else(|| {
                    format!(
                        "no joint named {name:?} (a gripper joint in the description; the \
                         URDF's movable joints: {})",
                        movable_names(&urdf).join(", ")
                    )
                })?;
                let cj = chain_joint(j);
                if !cj.movable {
                    return Err(format!("gripper joint {name:?} is fixed in the URDF"));
                }
                let effort = g.effort.as_ref().map_or(cj.effort, |e| e[k]);
                gripper.push(GripperJoint {
                    open: g.open[k],
                    closed: g.closed[k],
                    effort,
                    mimics: None,
                    joint: cj,
                });
            }
            loop {
                let before = gripper.len();
                for j in &urdf.joints {
                    if gripper.iter().any(|g| g.joint.name == j.name) {
                        continue;
                    }
                    let Some(m) = &j.mimic else { continue };
                    let Some(leader) = gripper.iter().find(|g| g.joint.name == m.joint) else {
                        continue;
                    };
                    let (a, b) = (m.multiplier.unwrap_or(1.0), m.offset.unwrap_or(0.0));
                    let cj = chain_joint(j);
                    if !cj.movable {
                        continue;
                    }
                    let follower = GripperJoint {
                        open: a * leader.open + b,
                        closed: a * leader.closed + b,
                        effort: g.mimic_effort.unwrap_or(leader.effort),
                        mimics: Some((leader.joint.name.clone(), a, b)),
                        joint: cj,
                    };
                    gripper.push(follower);
                }
                if gripper.len() == before {
                    break;
                }
            }
        }
        if let Some(g) = gripper
            .iter()
            .find(|g| chain.iter().any(|c| c.name == g.joint.name))
        {
            return Err(format!(
                "gripper joint {:?} lies on the chain from the base to the TCP link \
                 {tcp_link:?}; the TCP must be on the hand, not on a finger",
                g.joint.name
            ));
        }
        let arm: Vec<usize> = (0..chain.len()).filter(|&i| chain[i].movable).collect();
        if let Some(names) = &description.arm_joints {
            let chain_names: Vec<&str> = arm.iter().map(|&i| chain[i].name.as_str()).collect();
            for n in names {
                if joint(n).is_none() {
                    return Err(format!(
                        "no joint named {n:?} (an arm joint in the description; the URDF's \
                         movable joints: {})",
                        movable_names(&urdf).join(", ")
                    ));
                }
                if !chain_names.contains(&n.as_str()) {
                    return Err(format!(
                        "arm joint {n:?} is not on the chain from the base link {base_link:?} \
                         to the TCP link {tcp_link:?} (that chain moves: {})",
                        chain_names.join(", ")
                    ));
                }
            }
            if names
                .iter()
                .map(String::as_str)
                .ne(chain_names.iter().copied())
            {
                return Err(format!(
                    "the description's arm_joints ({}) are not the movable joints of the chain \
                     from {base_link:?} to {tcp_link:?}, base to tip ({})",
                    names.join(", "),
                    chain_names.join(", ")
                ));
            }
        }
        if let Some(rest) = &description.rest
            && rest.len() != arm.len()
        {
            return Err(format!(
                "rest posture has {} values for {} arm joints",
                rest.len(),
                arm.len()
            ));
        }
        if let Some(a) = &description.gains.armature
            && a.len() != arm.len()
        {
            return Err(format!(
                "[gains] armature has {} values for {} arm joints",
                a.len(),
                arm.len()
            ));
        }
        if let Some(w) = &description.wrist_link
            && !has_link(w)
        {
            return Err(format!(
                "no link named {w:?} (the description's wrist_link; {})",
                links_hint()
            ));
        }
        let tcp_offset = rpy_pose(description.tcp.xyz, description.tcp.rpy);
        Ok(Self {
            root_link: root.to_string(),
            base_link,
            t_root_base,
            chain,
            arm,
            gripper,
            tcp_offset,
            description,
            notes: Vec::new(),
            urdf,
        })
    }

    /// A name for messages: the description's, else the URDF's.
    pub fn name(&self) -> &str {
        self.description.name.as_deref().unwrap_or(&self.urdf.name)
    }

    /// The link a wrist camera rides on (the description's `wrist_link`, else the TCP link).
    pub fn wrist_link(&self) -> &str {
        self.description
            .wrist_link
            .as_deref()
            .unwrap_or(&self.description.tcp.link)
    }

    /// Names of every movable joint the robot has (arm, gripper and any other).
    pub fn joint_names(&self) -> Vec<String> {
        movable_names(&self.urdf)
    }

    /// The gripper opening fraction (1 open, 0 closed) of a joint state: from its first driven
    /// gripper joint's position; `None` without a gripper or that joint.
    pub fn gripper_fraction(&self, joints: &drema_core::episode::JointState) -> Option<f64> {
        let g = self.gripper.first()?;
        let q = joints.position(&g.joint.name)?;
        let span = g.open - g.closed;
        (span.abs() > 1e-12).then(|| ((q - g.closed) / span).clamp(0.0, 1.0))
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

    /// Reflected inertia of each arm joint (described, else [`DEFAULT_ARMATURE`]).
    pub fn arm_armature(&self) -> Vec<f64> {
        match &self.description.gains.armature {
            Some(a) if a.len() == self.dof() => a.clone(),
            _ => vec![DEFAULT_ARMATURE; self.dof()],
        }
    }

    /// The rest posture (the described one, else mid-range; 0 for continuous joints).
    pub fn rest(&self) -> Vec<f64> {
        if let Some(rest) = &self.description.rest {
            return rest.clone();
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
        let mut out = vec![(self.base_link.clone(), Isometry3::identity())];
        self.walk_chain(q, |j, t| out.push((j.child_link.clone(), *t)));
        out
    }

    /// `T_base_link` of every link of the URDF tree (not only the chain), with each movable
    /// joint at its position in `joints` (by name; an absent joint that mimics a present one
    /// follows it, other absent joints are at 0), in the robot's base frame, root first.
    pub fn link_poses_for(
        &self,
        joints: &drema_core::episode::JointState,
    ) -> Vec<(String, Isometry3<f64>)> {
        let t_base_root = self.t_root_base.inverse();
        let mut out = vec![(self.root_link.clone(), t_base_root)];
        let mut frontier = vec![(self.root_link.clone(), t_base_root)];
        while let Some((link, t)) = frontier.pop() {
            for j in self.urdf.joints.iter().filter(|j| j.parent.link == link) {
                let cj = chain_joint(j);
                let q = joints
                    .position(&j.name)
                    .or_else(|| {
                        let m = j.mimic.as_ref()?;
                        let leader = joints.position(&m.joint)?;
                        Some(m.multiplier.unwrap_or(1.0) * leader + m.offset.unwrap_or(0.0))
                    })
                    .unwrap_or(0.0);
                let child = t * cj.origin * cj.motion(q);
                out.push((cj.child_link.clone(), child));
                frontier.push((cj.child_link, child));
            }
        }
        out
    }

    /// `T_base_tcp` for arm joint positions `q`.
    pub fn fk(&self, q: &[f64]) -> Isometry3<f64> {
        self.walk_chain(q, |_, _| {}) * self.tcp_offset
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
        t *= self.tcp_offset;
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

/// The names of every movable joint of a URDF, in file order.
pub(super) fn movable_names(urdf: &urdf_rs::Robot) -> Vec<String> {
    urdf.joints
        .iter()
        .filter(|j| chain_joint(j).movable)
        .map(|j| j.name.clone())
        .collect()
}

/// Every mesh filename of a URDF's collision and visual geometry, for rewriting in place.
pub(crate) fn mesh_filenames_mut(urdf: &mut urdf_rs::Robot) -> impl Iterator<Item = &mut String> {
    urdf.links.iter_mut().flat_map(|link| {
        link.collision
            .iter_mut()
            .map(|c| &mut c.geometry)
            .chain(link.visual.iter_mut().map(|v| &mut v.geometry))
            .filter_map(|g| match g {
                urdf_rs::Geometry::Mesh { filename, .. } => Some(filename),
                _ => None,
            })
    })
}
