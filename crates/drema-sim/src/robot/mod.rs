//! Robot models: URDF loading (the bundled Franka Panda or any file, with a `package://`
//! resolver), the f64 kinematic chain from the base to the TCP, forward kinematics, the
//! geometric Jacobian and damped-least-squares IK with joint limits and a rest-posture bias.
//!
//! The chain is drema's own (f64, nalgebra) so that IK is precise and testable against other
//! simulators; the physics side (rapier multibody, f32) is built from the same parsed URDF in
//! `physics/scene.rs`.
//!
//! Files: `config` (descriptions and the bundled Panda), `builtin` (the Panda's embedded
//! meshes, package `drema_panda`), `package` (mesh URI resolution), `agreement` (a demo's
//! keyframes against the forward kinematics of its own joint states),
//! `chain` (URDF → chain, FK, Jacobian), `ik` (inverse kinematics on the chain), `surface`
//! (the visual surface as a distance field, for measuring depth against the robot).

mod agreement;
pub(crate) mod appearance;
mod builtin;
mod chain;
mod config;
mod ik;
mod package;
mod surface;
#[cfg(test)]
mod tests;

pub use agreement::{AGREEMENT_ANGLE_RAD, AGREEMENT_DISTANCE_M, Agreement, demo_agreement};
pub use appearance::{
    CompletionOptions, DEFAULT_ROBOT_COLOR, LinkSurface, LinkVisualMesh, RobotAppearance,
    SurfaceSample, complete_robot, link_surfaces, link_surfaces_spaced, link_visual_meshes,
    urdf_link_surfaces,
};
pub(crate) use chain::mesh_filenames_mut;
pub use chain::{ChainJoint, GripperJoint, RobotModel};
pub use config::{
    DEFAULT_ARMATURE, Gains, GripperDescription, MountDescription, MountShape, PANDA_DESCRIPTION,
    PANDA_REST, PANDA_URDF, RobotDescription, TcpDescription,
};
pub use ik::{IkError, IkOptions, IkSolution};
pub use package::PackageResolver;
pub use surface::RobotSurface;
