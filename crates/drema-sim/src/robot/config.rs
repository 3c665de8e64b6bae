//! Robot descriptions: what drema needs beyond the URDF ([`RobotConfig`]: TCP link, gripper
//! joints and their open/closed positions, rest posture, armature), and the bundled Franka Panda.

/// The bundled Franka Emika Panda URDF (primitive collision geometry; see
/// `assets/make_panda_urdf.py`), embedded so the default robot needs no files.
pub const PANDA_URDF: &str = include_str!("../../assets/panda.urdf");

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
    /// A robot with its TCP at `tcp_link` and no gripper; rest posture mid-range, default
    /// armature.
    pub fn without_gripper(tcp_link: &str) -> Self {
        Self {
            tcp_link: tcp_link.to_string(),
            gripper_joints: Vec::new(),
            gripper_open: 0.0,
            gripper_closed: 0.0,
            rest: Vec::new(),
            arm_armature: Vec::new(),
        }
    }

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
