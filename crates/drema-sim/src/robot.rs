//! Robot models: URDF loading (the bundled Franka Panda or any file, with a `package://`
//! resolver), the f64 kinematic chain from the base to the TCP, forward kinematics, the
//! geometric Jacobian and damped-least-squares IK with joint limits and a rest-posture bias.
//!
//! The chain is drema's own (f64, nalgebra) so that IK is precise and testable against other
//! simulators; the physics side (rapier multibody, f32) is built from the same parsed URDF in
//! `physics.rs`.

use std::collections::HashMap;
use std::path::{Component, Path, PathBuf};

use drema_core::geometry::Pose;
use nalgebra::{
    DMatrix, DVector, Isometry3, Matrix6, Translation3, UnitQuaternion, Vector3, Vector6,
};
use rapier3d_urdf::urdf_rs;

use crate::SimError;

/// The bundled Franka Emika Panda URDF (primitive collision geometry; see
/// `assets/make_panda_urdf.py`), embedded so the default robot needs no files.
pub const PANDA_URDF: &str = include_str!("../assets/panda.urdf");

/// The rest posture of the Panda's seven arm joints used by DreMa's code, radians (its last
/// entry, 0.7854, is π/4).
pub const PANDA_REST: [f64; 7] = [
    0.0,
    0.1745,
    0.0,
    -0.8727,
    0.0,
    1.2217,
    std::f64::consts::FRAC_PI_4,
];

/// Finds the files behind `package://<package>/<path>` URIs: `<root>/<package>/<path>` for the
/// first root where that file exists. Roots come from the options, then `DREMA_PACKAGE_PATH`,
/// then `ROS_PACKAGE_PATH` (both `:`-separated). A resolved path can never leave its root.
#[derive(Debug, Clone, Default)]
pub struct PackageResolver {
    roots: Vec<PathBuf>,
}

impl PackageResolver {
    /// A resolver over `roots` followed by `DREMA_PACKAGE_PATH` and `ROS_PACKAGE_PATH`.
    pub fn new(roots: impl IntoIterator<Item = PathBuf>) -> Self {
        Self::with_search_paths(
            roots,
            std::env::var_os("DREMA_PACKAGE_PATH"),
            std::env::var_os("ROS_PACKAGE_PATH"),
        )
    }

    /// A resolver over `roots`, then the entries of a `DREMA_PACKAGE_PATH`-style and a
    /// `ROS_PACKAGE_PATH`-style value (`:`-separated; empty entries ignored).
    pub fn with_search_paths(
        roots: impl IntoIterator<Item = PathBuf>,
        drema_package_path: Option<std::ffi::OsString>,
        ros_package_path: Option<std::ffi::OsString>,
    ) -> Self {
        let mut all: Vec<PathBuf> = roots.into_iter().collect();
        for value in [drema_package_path, ros_package_path].into_iter().flatten() {
            all.extend(std::env::split_paths(&value).filter(|p| !p.as_os_str().is_empty()));
        }
        Self { roots: all }
    }

    /// A resolver over exactly `roots` (no environment variables); for tests and tools.
    pub fn with_roots_only(roots: impl IntoIterator<Item = PathBuf>) -> Self {
        Self {
            roots: roots.into_iter().collect(),
        }
    }

    /// The roots searched, in order.
    pub fn roots(&self) -> &[PathBuf] {
        &self.roots
    }

    /// Resolves a mesh reference from a URDF in `urdf_dir`: `package://` URIs through the roots,
    /// `file://` and absolute paths as they are, relative paths against `urdf_dir`.
    pub fn resolve(&self, uri: &str, urdf_dir: &Path) -> Result<PathBuf, SimError> {
        let missing = |searched: Vec<PathBuf>| SimError::MissingMesh {
            uri: uri.to_string(),
            searched,
        };
        if let Some(rest) = uri.strip_prefix("package://") {
            let rel = Path::new(rest);
            if rel.is_absolute()
                || rel
                    .components()
                    .any(|c| !matches!(c, Component::Normal(_) | Component::CurDir))
            {
                return Err(SimError::PathEscapesRoot {
                    uri: uri.to_string(),
                });
            }
            let mut searched = Vec::new();
            for root in &self.roots {
                let candidate = root.join(rel);
                searched.push(candidate.clone());
                if let (Ok(file), Ok(root)) = (candidate.canonicalize(), root.canonicalize()) {
                    // Symlinks inside the root may not lead out of it.
                    if !file.starts_with(&root) {
                        return Err(SimError::PathEscapesRoot {
                            uri: uri.to_string(),
                        });
                    }
                    if file.is_file() {
                        return Ok(file);
                    }
                }
            }
            return Err(missing(searched));
        }
        let path = Path::new(uri.strip_prefix("file://").unwrap_or(uri));
        let path = if path.is_absolute() {
            path.to_path_buf()
        } else {
            urdf_dir.join(path)
        };
        if path.is_file() {
            Ok(path)
        } else {
            Err(missing(vec![path]))
        }
    }
}

/// What drema needs to know about a robot beyond its URDF.
#[derive(Debug, Clone)]
pub struct RobotConfig {
    /// The link whose frame is the TCP (between the fingertips).
    pub tcp_link: String,
    /// Prismatic gripper joints, driven together (URDF `mimic` is not simulated by rapier).
    pub gripper_joints: Vec<String>,
    /// Gripper joint position when open / closed, metres per finger.
    pub gripper_open: f64,
    /// See `gripper_open`.
    pub gripper_closed: f64,
    /// Rest posture of the arm joints (the chain's movable joints, base to tip), radians or m.
    /// IK is biased toward it; empty means the middle of each joint's range.
    pub rest: Vec<f64>,
    /// Reflected rotor inertia of each arm joint (kg·m² or kg), added to the simulated joint
    /// inertia; empty means [`DEFAULT_ARMATURE`] for every joint. Geared robot joints behave
    /// as nearly independent inertias because of it; without it the PD-driven arm's coupled
    /// joints can fall into slow oscillations near singular configurations.
    pub arm_armature: Vec<f64>,
}

/// Arm armature used when a robot's configuration gives none, kg·m².
pub const DEFAULT_ARMATURE: f64 = 0.2;

/// Reflected inertias of the Franka arm's joints, kg·m² (Franka's FR3 figures, as used by
/// Drake's franka_description).
pub const PANDA_ARMATURE: [f64; 7] = [
    0.605721456,
    0.605721456,
    0.462474144,
    0.462474144,
    0.205544064,
    0.205544064,
    0.205544064,
];

impl RobotConfig {
    /// The configuration of the bundled Panda (and of URDFs that follow franka_description's
    /// names, such as pybullet_data's, with their TCP link named `tcp_link`).
    pub fn panda(tcp_link: &str) -> Self {
        Self {
            tcp_link: tcp_link.to_string(),
            gripper_joints: vec!["panda_finger_joint1".into(), "panda_finger_joint2".into()],
            gripper_open: 0.04,
            gripper_closed: 0.0,
            rest: PANDA_REST.to_vec(),
            arm_armature: PANDA_ARMATURE.to_vec(),
        }
    }
}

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
    fn motion(&self, q: f64) -> Isometry3<f64> {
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

fn urdf_pose(p: &urdf_rs::Pose) -> Isometry3<f64> {
    let [x, y, z] = p.xyz.0;
    let [r, pch, yaw] = p.rpy.0;
    // URDF rpy is fixed-axis roll, pitch, yaw: R = Rz(yaw) · Ry(pitch) · Rx(roll).
    Isometry3::from_parts(
        Translation3::new(x, y, z),
        UnitQuaternion::from_euler_angles(r, pch, yaw),
    )
}

fn chain_joint(j: &urdf_rs::Joint) -> ChainJoint {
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
    fn walk_chain(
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

    /// Solves for arm joint positions that put the TCP at `target` (`T_base_tcp`), starting
    /// from `seed` and, if that fails, from the rest posture. Joint limits are always
    /// respected; an unreachable target is an error carrying the best residual.
    pub fn inverse_kinematics(
        &self,
        target: &Pose,
        seed: &[f64],
        options: &IkOptions,
    ) -> Result<IkSolution, IkError> {
        let first = self.solve_from(target, seed, options);
        if first.converged(options) {
            return Ok(first);
        }
        let second = self.solve_from(target, &self.rest(), options);
        if second.converged(options) {
            return Ok(second);
        }
        let best = if second.position_error + second.orientation_error
            < first.position_error + first.orientation_error
        {
            second
        } else {
            first
        };
        Err(IkError {
            position_error: best.position_error,
            orientation_error: best.orientation_error,
            best: best.q,
        })
    }

    fn solve_from(&self, target: &Pose, seed: &[f64], options: &IkOptions) -> IkSolution {
        let n = self.dof();
        let limits = self.arm_limits();
        let rest = self.rest();
        let clamp = |q: &mut DVector<f64>| {
            for (qi, [lo, hi]) in q.iter_mut().zip(&limits) {
                *qi = qi.clamp(*lo, *hi);
            }
        };
        let rest_distance = |q: &DVector<f64>| {
            q.iter()
                .zip(&rest)
                .map(|(a, b)| (a - b).powi(2))
                .sum::<f64>()
        };
        let mut q = DVector::from_column_slice(seed);
        clamp(&mut q);
        let mut best = IkSolution {
            q: q.as_slice().to_vec(),
            position_error: f64::INFINITY,
            orientation_error: f64::INFINITY,
            iterations: 0,
        };
        let mut best_rest = f64::INFINITY;
        let mut refinements = 0;
        let lambda2 = options.damping * options.damping;
        for iteration in 0..=options.max_iterations {
            let (t, jac) = self.jacobian(q.as_slice());
            let dp = target.translation.vector - t.translation.vector;
            let dr = (target.rotation * t.rotation.inverse()).scaled_axis();
            let (pe, re) = (dp.norm(), dr.norm());
            let converged = pe <= options.position_tolerance && re <= options.orientation_tolerance;
            let candidate = IkSolution {
                q: q.as_slice().to_vec(),
                position_error: pe,
                orientation_error: re,
                iterations: iteration,
            };
            if converged {
                // Among converged solutions, keep the one nearest the rest posture.
                let d = rest_distance(&q);
                if !best.converged(options) || d < best_rest {
                    best = candidate;
                    best_rest = d;
                }
            } else if !best.converged(options)
                && pe + re < best.position_error + best.orientation_error
            {
                best = candidate;
            }
            if best.converged(options) {
                // Refine toward rest for a bounded number of iterations after convergence.
                refinements += 1;
                if options.rest_gain == 0.0 || refinements > options.rest_iterations {
                    break;
                }
            }
            if iteration == options.max_iterations {
                break;
            }
            let e = Vector6::new(dp.x, dp.y, dp.z, dr.x, dr.y, dr.z);
            let jjt: Matrix6<f64> = (&jac * jac.transpose())
                .fixed_view::<6, 6>(0, 0)
                .into_owned()
                + Matrix6::identity() * lambda2;
            let Some(inv) = jjt.try_inverse() else {
                break;
            };
            let pinv = jac.transpose() * DMatrix::from_column_slice(6, 6, inv.as_slice());
            let mut dq = &pinv * DVector::from_column_slice(e.as_slice());
            // Null-space pull toward the rest posture: moves the elbow, not the TCP. Damping
            // leaks a little of it into the TCP, so before the first convergence it fades out
            // as the target nears; afterwards the task term corrects the leak and the
            // nearest-to-rest converged iterate is kept.
            let fade = if refinements > 0 {
                1.0
            } else {
                ((pe / options.position_tolerance).max(re / options.orientation_tolerance) / 10.0)
                    .min(1.0)
            };
            let pull = DVector::from_iterator(n, q.iter().zip(&rest).map(|(qi, r)| r - qi))
                * (options.rest_gain * fade);
            dq += &pull - &pinv * (&jac * &pull);
            let step = dq.amax();
            if step > options.max_step {
                dq *= options.max_step / step;
            }
            q += dq;
            clamp(&mut q);
        }
        best
    }
}

/// Parameters of [`RobotModel::inverse_kinematics`]; defaults reach 0.1 mm / 1 mrad on the
/// Panda in a few iterations when warm-started.
#[derive(Debug, Clone)]
pub struct IkOptions {
    /// Accepted TCP position error, metres.
    pub position_tolerance: f64,
    /// Accepted TCP orientation error, radians.
    pub orientation_tolerance: f64,
    /// Iterations per start.
    pub max_iterations: usize,
    /// Damping λ of the least-squares step.
    pub damping: f64,
    /// Largest joint change per iteration, rad or m.
    pub max_step: f64,
    /// Gain of the null-space pull toward the rest posture (0 disables it).
    pub rest_gain: f64,
    /// Extra iterations after convergence spent moving toward the rest posture in the null
    /// space (the nearest-to-rest converged iterate is returned).
    pub rest_iterations: usize,
}

impl Default for IkOptions {
    fn default() -> Self {
        Self {
            position_tolerance: 1e-4,
            orientation_tolerance: 1e-3,
            max_iterations: 300,
            damping: 0.02,
            max_step: 0.2,
            rest_gain: 0.1,
            rest_iterations: 10,
        }
    }
}

/// A converged IK solution.
#[derive(Debug, Clone, PartialEq)]
pub struct IkSolution {
    /// Arm joint positions, base to tip.
    pub q: Vec<f64>,
    /// Remaining TCP position error, metres.
    pub position_error: f64,
    /// Remaining TCP orientation error, radians.
    pub orientation_error: f64,
    /// Iterations used.
    pub iterations: usize,
}

impl IkSolution {
    fn converged(&self, o: &IkOptions) -> bool {
        self.position_error <= o.position_tolerance
            && self.orientation_error <= o.orientation_tolerance
    }
}

/// The target is out of reach (or only reachable outside the joint limits).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("unreachable TCP target: best residual {position_error:.4} m, {orientation_error:.4} rad")]
pub struct IkError {
    /// Best remaining position error, metres.
    pub position_error: f64,
    /// Best remaining orientation error, radians.
    pub orientation_error: f64,
    /// The joint positions that achieved it.
    pub best: Vec<f64>,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn panda_chain_has_seven_arm_joints_and_the_tcp_where_expected() {
        let panda = RobotModel::panda();
        assert_eq!(panda.dof(), 7);
        assert_eq!(panda.arm_joint_names()[0], "panda_joint1");
        assert_eq!(panda.gripper.len(), 2);
        // At q = 0 the arm stands straight: flange 0.333 + 0.316 + 0.384 − 0.107 = 0.926 m up
        // after joint 6's offset folds the wrist (x = 0.088); the TCP 0.1034 m below the flange.
        let t = panda.fk(&[0.0; 7]);
        let p = t.translation.vector;
        assert!(
            (p - Vector3::new(0.088, 0.0, 0.926 - 0.1034)).norm() < 1e-9,
            "{p}"
        );
        // The hand points down (TCP z = −world z).
        assert!((t.rotation * Vector3::z() + Vector3::z()).norm() < 1e-9);
    }

    #[test]
    fn jacobian_matches_finite_differences() {
        let panda = RobotModel::panda();
        let q = [0.1, 0.3, -0.2, -1.8, 0.4, 1.9, 0.5];
        let (t0, jac) = panda.jacobian(&q);
        let h = 1e-7;
        for c in 0..7 {
            let mut qh = q;
            qh[c] += h;
            let t1 = panda.fk(&qh);
            let v = (t1.translation.vector - t0.translation.vector) / h;
            let w = (t1.rotation * t0.rotation.inverse()).scaled_axis() / h;
            for r in 0..3 {
                assert!((jac[(r, c)] - v[r]).abs() < 1e-5, "linear {r},{c}");
                assert!((jac[(r + 3, c)] - w[r]).abs() < 1e-5, "angular {r},{c}");
            }
        }
    }

    #[test]
    fn ik_reaches_reachable_targets_within_limits() {
        let panda = RobotModel::panda();
        let limits = panda.arm_limits();
        for (i, q_true) in [
            [0.2, 0.4, -0.1, -2.0, 0.1, 2.3, 0.6],
            [-0.6, 0.1, 0.3, -1.5, -0.2, 1.6, 1.2],
            [0.9, -0.3, -0.4, -2.4, 0.5, 2.8, -0.3],
        ]
        .iter()
        .enumerate()
        {
            let target = panda.fk(q_true);
            let sol = panda
                .inverse_kinematics(&target, &PANDA_REST, &IkOptions::default())
                .unwrap_or_else(|e| panic!("target {i}: {e}"));
            assert!(sol.position_error < 1e-4 && sol.orientation_error < 1e-3);
            let reached = panda.fk(&sol.q);
            assert!((reached.translation.vector - target.translation.vector).norm() < 1e-4);
            for (qi, [lo, hi]) in sol.q.iter().zip(&limits) {
                assert!(qi >= lo && qi <= hi);
            }
        }
    }

    #[test]
    fn the_rest_bias_keeps_the_redundant_joint_near_rest() {
        // The Panda has one redundant DoF: many elbows reach the same TCP pose. Started far
        // from rest, the biased solver ends nearer the rest posture than the unbiased one.
        let panda = RobotModel::panda();
        let target = panda.fk(&PANDA_REST);
        let seed = [0.8, 0.3, -0.9, -1.2, 0.7, 1.0, 0.2];
        let biased = IkOptions::default();
        let unbiased = IkOptions {
            rest_gain: 0.0,
            ..IkOptions::default()
        };
        let a = panda.solve_from(&target, &seed, &biased);
        let b = panda.solve_from(&target, &seed, &unbiased);
        assert!(a.converged(&biased) && b.converged(&unbiased));
        let dist = |q: &[f64]| {
            q.iter()
                .zip(&PANDA_REST)
                .map(|(x, r)| (x - r).powi(2))
                .sum::<f64>()
                .sqrt()
        };
        assert!(
            dist(&a.q) < 0.5 * dist(&b.q),
            "biased {} vs unbiased {}",
            dist(&a.q),
            dist(&b.q)
        );
    }

    #[test]
    fn unreachable_targets_are_reported_with_their_residual() {
        let panda = RobotModel::panda();
        // 2 m away: far beyond the Panda's ~0.85 m reach.
        let target = Isometry3::translation(2.0, 0.0, 0.5);
        let err = panda
            .inverse_kinematics(&target, &PANDA_REST, &IkOptions::default())
            .unwrap_err();
        assert!(err.position_error > 0.9, "{err}");
        assert_eq!(err.best.len(), 7);
    }

    #[test]
    fn package_uris_cannot_escape_their_root() {
        let dir = std::env::temp_dir().join(format!("drema-pkg-{}", std::process::id()));
        std::fs::create_dir_all(dir.join("pkg/meshes")).unwrap();
        std::fs::write(dir.join("pkg/meshes/a.stl"), b"solid a\nendsolid a\n").unwrap();
        std::fs::write(dir.join("secret.stl"), b"solid s\nendsolid s\n").unwrap();
        let r = PackageResolver::with_roots_only([dir.clone()]);
        let ok = r
            .resolve("package://pkg/meshes/a.stl", Path::new("/"))
            .unwrap();
        assert!(ok.ends_with("pkg/meshes/a.stl"));
        for bad in [
            "package://pkg/../secret.stl",
            "package://../secret.stl",
            "package:///etc/passwd",
        ] {
            assert!(
                matches!(
                    r.resolve(bad, Path::new("/")),
                    Err(SimError::PathEscapesRoot { .. })
                ),
                "{bad}"
            );
        }
        match r.resolve("package://pkg/meshes/missing.stl", Path::new("/")) {
            Err(SimError::MissingMesh { uri, searched }) => {
                assert_eq!(uri, "package://pkg/meshes/missing.stl");
                assert_eq!(searched, vec![dir.join("pkg/meshes/missing.stl")]);
            }
            other => panic!("{other:?}"),
        }
        std::fs::remove_dir_all(&dir).ok();
    }
}
