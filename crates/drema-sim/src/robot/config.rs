//! Robot descriptions: what drema needs beyond the URDF ([`RobotDescription`], written once as
//! `robot.toml` beside the URDF: base and TCP, arm joints, gripper, rest posture, controller
//! gains), their inference from a bare URDF, and the bundled Franka Panda — one description
//! among others (`assets/panda.robot.toml`).

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

use rapier3d_urdf::urdf_rs;
use serde::{Deserialize, Serialize};

use crate::SimError;

/// The bundled Franka Emika Panda URDF (primitive collision geometry, the real Panda's visual
/// meshes behind `package://drema_panda/`, a package built into drema; see
/// `assets/make_panda_urdf.py`), embedded so the default robot needs no files.
pub const PANDA_URDF: &str = include_str!("../../assets/panda.urdf");

/// The bundled Panda's description (`assets/panda.robot.toml`).
pub const PANDA_DESCRIPTION: &str = include_str!("../../assets/panda.robot.toml");

/// The rest posture of the Panda's seven arm joints used by DreMa's code, radians (its last
/// entry, 0.7854, is π/4); the same values as `assets/panda.robot.toml`.
pub const PANDA_REST: [f64; 7] = [
    0.0,
    0.1745,
    0.0,
    -0.8727,
    0.0,
    1.2217,
    std::f64::consts::FRAC_PI_4,
];

/// Arm armature used when a description gives none, kg·m² (or kg for a prismatic joint).
pub const DEFAULT_ARMATURE: f64 = 0.2;

/// What drema needs to know about a robot beyond its URDF: the `robot.toml` a user writes once
/// beside the URDF (docs/simulation.md, "Bring your own arm"). Every frame is a URDF link
/// frame; lengths are metres, angles radians.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotDescription {
    /// A name for messages (default: the URDF's robot name).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub name: Option<String>,
    /// The URDF file, relative to the description's folder (used when no `--urdf` is given).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub urdf: Option<String>,
    /// The link whose frame is the robot's base frame (`T_world_base`); default: the URDF's
    /// root. It must hang from the root by fixed joints only.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub base_link: Option<String>,
    /// The arm's joints, base to tip; default: the movable joints of the chain from the base
    /// link to the TCP link. When given, they must be exactly those joints.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub arm_joints: Option<Vec<String>>,
    /// Rest posture of the arm joints (rad or m), which IK is biased toward; default: the
    /// middle of each joint's range (0 for continuous joints).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rest: Option<Vec<f64>>,
    /// The link a wrist camera is mounted on; default: the TCP link.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub wrist_link: Option<String>,
    /// The tool centre point: between the fingertips for a gripper.
    pub tcp: TcpDescription,
    /// The gripper; absent means none (a pusher or a bare flange).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gripper: Option<GripperDescription>,
    /// Controller gains (documented defaults).
    #[serde(default)]
    pub gains: Gains,
    /// Rigid tools mounted on links (`[[mount]]`): a pusher or fixed finger for an arm
    /// without a gripper, a bracket. Each becomes a link of the robot named `name`.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub mount: Vec<MountDescription>,
}

/// A rigid primitive the description mounts on a link, as if the URDF had it: a link `name`
/// with that collision and visual geometry, fixed to `parent` at `xyz`/`rpy`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MountDescription {
    /// The new link's name.
    pub name: String,
    /// The link it is fixed to.
    pub parent: String,
    /// Its frame in the parent's frame, metres.
    #[serde(default)]
    pub xyz: [f64; 3],
    /// Its rotation in the parent's frame: roll, pitch, yaw, radians.
    #[serde(default)]
    pub rpy: [f64; 3],
    /// `box` (size: x, y, z), `cylinder` (size: radius, length, along z) or `sphere` (size:
    /// radius), centred on its frame; metres.
    pub shape: MountShape,
    /// See `shape`.
    pub size: Vec<f64>,
    /// Mass, kg (default 0.1).
    #[serde(default = "default_mount_mass")]
    pub mass: f64,
    /// Colour, RGB 0–1 (default dark grey).
    #[serde(default = "default_mount_color")]
    pub color: [f64; 3],
}

/// The primitive of a [`MountDescription`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum MountShape {
    /// A box.
    Box,
    /// A cylinder along z.
    Cylinder,
    /// A sphere.
    Sphere,
}

fn default_mount_mass() -> f64 {
    0.1
}

fn default_mount_color() -> [f64; 3] {
    [0.25, 0.25, 0.27]
}

impl MountDescription {
    /// Adds this mount to `urdf` as a link and a fixed joint `<name>_mount`.
    pub(crate) fn apply(&self, urdf: &mut urdf_rs::Robot) -> Result<(), String> {
        if urdf.links.iter().any(|l| l.name == self.name) {
            return Err(format!(
                "mount {:?}: the URDF already has a link of that name",
                self.name
            ));
        }
        if !urdf.links.iter().any(|l| l.name == self.parent) {
            return Err(format!(
                "mount {:?}: no link named {:?} to mount it on",
                self.name, self.parent
            ));
        }
        let s = &self.size;
        let (geometry, want) = match self.shape {
            MountShape::Box => (
                format!(
                    "<box size=\"{} {} {}\"/>",
                    s.first().unwrap_or(&0.0),
                    s.get(1).unwrap_or(&0.0),
                    s.get(2).unwrap_or(&0.0)
                ),
                3,
            ),
            MountShape::Cylinder => (
                format!(
                    "<cylinder radius=\"{}\" length=\"{}\"/>",
                    s.first().unwrap_or(&0.0),
                    s.get(1).unwrap_or(&0.0)
                ),
                2,
            ),
            MountShape::Sphere => (
                format!("<sphere radius=\"{}\"/>", s.first().unwrap_or(&0.0)),
                1,
            ),
        };
        if s.len() != want || s.iter().any(|v| !(v.is_finite() && *v > 0.0)) {
            return Err(format!(
                "mount {:?}: a {:?} takes {want} positive sizes, got {:?}",
                self.name, self.shape, s
            ));
        }
        if !(self.mass.is_finite() && self.mass > 0.0) {
            return Err(format!(
                "mount {:?}: mass {} is not positive",
                self.name, self.mass
            ));
        }
        let i = self.mass * 1e-3;
        let [x, y, z] = self.xyz;
        let [r, p, w] = self.rpy;
        let [cr, cg, cb] = self.color;
        let text = format!(
            r#"<robot name="mount"><link name="{parent}"/>
  <link name="{name}">
    <inertial><mass value="{mass}"/><inertia ixx="{i}" ixy="0" ixz="0" iyy="{i}" iyz="0" izz="{i}"/></inertial>
    <visual><geometry>{geometry}</geometry><material name="{name}_color"><color rgba="{cr} {cg} {cb} 1"/></material></visual>
    <collision><geometry>{geometry}</geometry></collision>
  </link>
  <joint name="{name}_mount" type="fixed"><parent link="{parent}"/><child link="{name}"/>
    <origin xyz="{x} {y} {z}" rpy="{r} {p} {w}"/></joint>
</robot>"#,
            parent = self.parent,
            name = self.name,
            mass = self.mass,
        );
        let part =
            urdf_rs::read_from_string(&text).map_err(|e| format!("mount {:?}: {e}", self.name))?;
        urdf.links
            .extend(part.links.into_iter().filter(|l| l.name == self.name));
        urdf.joints.extend(part.joints);
        Ok(())
    }
}

/// The TCP: a link and an offset `T_link_tcp` from it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TcpDescription {
    /// The URDF link the TCP is fixed to.
    pub link: String,
    /// Offset of the TCP in that link's frame, metres.
    #[serde(default)]
    pub xyz: [f64; 3],
    /// Rotation of the TCP in that link's frame: URDF fixed-axis roll, pitch, yaw, radians.
    #[serde(default)]
    pub rpy: [f64; 3],
}

/// A parallel-jaw gripper: driven joints with their open and closed positions. Joints that the
/// URDF declares as `mimic` of a driven joint follow it (`q = multiplier · q_driven + offset`),
/// coupled in physics as the real linkage couples them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GripperDescription {
    /// The driven joints (prismatic or revolute).
    pub joints: Vec<String>,
    /// Each driven joint's position when open (m or rad).
    pub open: Vec<f64>,
    /// Each driven joint's position when closed (m or rad); a grasp squeezes toward it.
    pub closed: Vec<f64>,
    /// Force (N) or torque (N·m) limit of each driven joint's drive: the squeeze; default:
    /// the URDF's effort limit.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub effort: Option<Vec<f64>>,
    /// Force (N) or torque (N·m) limit of each mimic joint's own drive, pushing toward its
    /// driven joint's target beside the coupling; default: its driven joint's effort (one
    /// drive per finger, as the Panda's URDF declares). `0` makes the mimic joints passive, so
    /// that one drive moves the whole linkage and `effort` is the mechanism's (the xArm's
    /// gripper: five more drives of its effort would squeeze six times as hard).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mimic_effort: Option<f64>,
}

/// PD gains of the joint motors. The arm uses an acceleration-based model (gains are ω² and
/// 2ζω, independent of link inertia); the gripper a force-based one, so a closed gripper
/// squeezes with a real force capped at its effort limit.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Gains {
    /// Arm position gain, 1/s² (default 2500: ω = 50 rad/s).
    pub arm_stiffness: f64,
    /// Arm velocity gain, 1/s (default 100: critically damped at that ω).
    pub arm_damping: f64,
    /// Gripper position gain, N/m or N·m/rad (default 2000).
    pub gripper_stiffness: f64,
    /// Gripper velocity gain, N·s/m or N·m·s/rad (default 100).
    pub gripper_damping: f64,
    /// Reflected rotor inertia of each arm joint (kg·m² or kg), added to the simulated joint
    /// inertia; default [`DEFAULT_ARMATURE`] for every joint. Geared joints behave as nearly
    /// independent inertias because of it; without it a PD-driven arm's coupled joints can
    /// fall into slow oscillations near singular configurations.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub armature: Option<Vec<f64>>,
    /// Reflected inertia of each gripper joint, kg or kg·m² (default 0.5): it makes
    /// finger–object contacts as stiff as a geared drive's, not as soft as a 15 g finger's.
    pub gripper_armature: f64,
}

impl Default for Gains {
    fn default() -> Self {
        Self {
            arm_stiffness: 2500.0,
            arm_damping: 100.0,
            gripper_stiffness: 2000.0,
            gripper_damping: 100.0,
            armature: None,
            gripper_armature: 0.5,
        }
    }
}

impl RobotDescription {
    /// The bundled Panda's description.
    pub fn panda() -> Self {
        Self::from_toml(PANDA_DESCRIPTION, "assets/panda.robot.toml")
            .expect("the bundled Panda description is valid")
    }

    /// A description with its TCP at `tcp_link`'s origin and no gripper; everything else
    /// defaulted.
    pub fn without_gripper(tcp_link: &str) -> Self {
        Self {
            name: None,
            urdf: None,
            base_link: None,
            arm_joints: None,
            rest: None,
            wrist_link: None,
            tcp: TcpDescription {
                link: tcp_link.to_string(),
                xyz: [0.0; 3],
                rpy: [0.0; 3],
            },
            gripper: None,
            gains: Gains::default(),
            mount: Vec::new(),
        }
    }

    /// Parses `robot.toml` text; `file` names it in errors.
    pub fn from_toml(text: &str, file: &str) -> Result<Self, SimError> {
        toml::from_str(text).map_err(|e| SimError::Description {
            file: file.to_string(),
            problem: e.to_string().trim().to_string(),
        })
    }

    /// Reads a `robot.toml` file.
    pub fn load(path: &Path) -> Result<Self, SimError> {
        let text = std::fs::read_to_string(path).map_err(|e| SimError::Description {
            file: path.display().to_string(),
            problem: e.to_string(),
        })?;
        Self::from_toml(&text, &path.display().to_string())
    }

    /// The description as `robot.toml` text.
    pub fn to_toml(&self) -> String {
        toml::to_string(self).expect("a robot description serialises")
    }

    /// What drema can infer from a bare URDF, and a sentence per assumption it made:
    ///
    /// - base: the URDF's root link;
    /// - gripper: the joints other joints `mimic` (their followers follow), else prismatic
    ///   joints named like fingers; prismatic joints open at their upper limit, revolute ones
    ///   at their lower (Robotiq's and xArm's knuckles close toward the upper);
    /// - TCP: a link named like a tool frame (`*tcp*`, `*grasptarget*`, `tool0`, `*ee_link*`,
    ///   `*end_effector*`), else the link the gripper hangs from, else the deepest link of the
    ///   longest chain of movable joints, at its origin;
    /// - arm: the movable joints from the root to the TCP; rest: mid-range; default gains.
    pub fn infer(urdf: &urdf_rs::Robot) -> (Self, Vec<String>) {
        let mut notes = Vec::new();
        let parent_of: BTreeMap<&str, &urdf_rs::Joint> = urdf
            .joints
            .iter()
            .map(|j| (j.child.link.as_str(), j))
            .collect();
        let movable = |j: &urdf_rs::Joint| {
            use urdf_rs::JointType::*;
            matches!(j.joint_type, Revolute | Continuous | Prismatic)
        };
        let prismatic = |j: &urdf_rs::Joint| matches!(j.joint_type, urdf_rs::JointType::Prismatic);
        // Gripper: the leaders of mimic joints, else finger-like prismatic joints.
        let mut driven: Vec<&urdf_rs::Joint> = Vec::new();
        for j in &urdf.joints {
            if let Some(m) = &j.mimic
                && let Some(leader) = urdf.joints.iter().find(|l| l.name == m.joint)
                && leader.mimic.is_none()
                && !driven.iter().any(|d| d.name == leader.name)
            {
                driven.push(leader);
            }
        }
        if driven.is_empty() {
            driven = urdf
                .joints
                .iter()
                .filter(|j| {
                    let n = j.name.to_lowercase();
                    prismatic(j)
                        && j.mimic.is_none()
                        && ["finger", "gripper", "jaw"].iter().any(|w| n.contains(w))
                })
                .collect();
        }
        let gripper_names: BTreeSet<&str> = urdf
            .joints
            .iter()
            .filter(|j| {
                driven.iter().any(|d| d.name == j.name)
                    || j.mimic
                        .as_ref()
                        .is_some_and(|m| driven.iter().any(|d| d.name == m.joint))
            })
            .map(|j| j.name.as_str())
            .collect();
        let gripper = (!driven.is_empty()).then(|| {
            let (open, closed): (Vec<f64>, Vec<f64>) = driven
                .iter()
                .map(|j| {
                    if prismatic(j) {
                        (j.limit.upper, j.limit.lower)
                    } else {
                        (j.limit.lower, j.limit.upper)
                    }
                })
                .unzip();
            notes.push(format!(
                "gripper: driven joint(s) {} (open at {:?}, closed at {:?}: prismatic joints \
                 open at their upper limit, revolute ones at their lower)",
                driven
                    .iter()
                    .map(|j| j.name.as_str())
                    .collect::<Vec<_>>()
                    .join(", "),
                open,
                closed
            ));
            // More mimic joints than drives is a linkage moved by one motor each (the xArm's
            // and Robotiq's knuckles), not a drive per finger (the Panda's two fingers).
            let followers = gripper_names.len() - driven.len();
            let linkage = followers > driven.len();
            if linkage {
                notes.push(format!(
                    "gripper: its {followers} mimic joints are passive (mimic_effort = 0): a \
                     linkage that its driven joint(s) move"
                ));
            }
            GripperDescription {
                joints: driven.iter().map(|j| j.name.clone()).collect(),
                open,
                closed,
                effort: None,
                mimic_effort: linkage.then_some(0.0),
            }
        });
        if gripper.is_none() {
            notes.push(
                "no gripper: no joint is mimicked and none is a finger-like prismatic joint".into(),
            );
        }
        // Depth in movable (non-gripper) joints from the root, per link.
        let depth = |link: &str| {
            let mut n = 0;
            let mut l = link;
            while let Some(j) = parent_of.get(l) {
                if movable(j) && !gripper_names.contains(j.name.as_str()) {
                    n += 1;
                }
                if gripper_names.contains(j.name.as_str()) {
                    return None;
                }
                l = j.parent.link.as_str();
            }
            Some(n)
        };
        let tool_like = |n: &str| {
            let n = n.to_lowercase();
            [
                "tcp",
                "grasptarget",
                "grasp_target",
                "end_effector",
                "ee_link",
            ]
            .iter()
            .any(|w| n.contains(w))
                || n == "tool0"
        };
        let tcp_link = urdf
            .links
            .iter()
            .filter(|l| tool_like(&l.name) && depth(&l.name).is_some())
            .max_by_key(|l| depth(&l.name))
            .map(|l| {
                notes.push(format!("TCP: link {:?} (named like a tool frame)", l.name));
                l.name.clone()
            })
            .or_else(|| {
                driven.first().map(|j| {
                    notes.push(format!(
                        "TCP: the origin of link {:?}, which the gripper hangs from — set \
                         [tcp] xyz to the point between the fingertips",
                        j.parent.link
                    ));
                    j.parent.link.clone()
                })
            })
            .unwrap_or_else(|| {
                let link = urdf
                    .links
                    .iter()
                    .filter_map(|l| depth(&l.name).map(|d| (d, l.name.clone())))
                    .max_by_key(|(d, _)| *d)
                    .map(|(_, n)| n)
                    .unwrap_or_default();
                notes.push(format!(
                    "TCP: the origin of link {link:?}, the end of the longest chain of movable \
                     joints"
                ));
                link
            });
        notes.push(
            "arm: the movable joints from the root to the TCP; rest: the middle of each \
             joint's range; gains: the defaults"
                .into(),
        );
        let description = Self {
            gripper,
            ..Self::without_gripper(&tcp_link)
        };
        (description, notes)
    }
}
