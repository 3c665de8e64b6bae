//! drema-sim: the Rapier world — table, objects from primitives or meshes, a URDF robot as a
//! multibody, IK, keyframe execution and grasping by friction — the world model (physics plus
//! bound Gaussians), its `build` from a scan and the `generate` pipeline. It converts between
//! drema-core's f64 nalgebra geometry and rapier's f32 glam types, and nowhere else does. It
//! parses no CLI flags, touches no Python and never imports the reference suite (`drema-tasks`,
//! which builds on it).
//!
//! Modules: [`robot`] (URDF, kinematic chain, IK), [`physics`] (the rapier scene),
//! [`execute`] (keyframe execution and trajectory recording), [`world`] (the world model and its
//! directory), [`build`] (scan → world model), [`imagine`] (`generate` and the
//! dataset report), [`rig`] (the default policy cameras), [`bench`](mod@bench) (the simulation
//! benchmark).
//!
//! Limitations: URDF `mimic` is not simulated by rapier, so gripper joints are driven
//! together by drema; `ignore_collisions` does not change the straight-line Cartesian
//! motion (there is no motion planner).

pub mod bench;
pub mod build;
mod convert;
pub mod execute;
pub mod imagine;
pub mod physics;
mod quiet;

pub mod rig;
pub mod robot;
pub mod world;

use std::path::PathBuf;

/// Everything that can go wrong building or driving a simulated scene.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// The URDF could not be read or parsed, or does not describe a usable robot.
    #[error("URDF {file}: {problem}")]
    Urdf {
        /// The file (or `<urdf text>`).
        file: String,
        /// What is wrong.
        problem: String,
    },
    /// A robot description (`robot.toml`) is unreadable or does not fit its URDF.
    #[error("robot description {file}: {problem}")]
    Description {
        /// The description file (or what it came with).
        file: String,
        /// What is wrong.
        problem: String,
    },
    /// A mesh the URDF references was not found.
    #[error("{}", missing_mesh_message(uri, searched))]
    MissingMesh {
        /// The URI as written in the URDF.
        uri: String,
        /// Every path tried.
        searched: Vec<PathBuf>,
    },
    /// A `package://` URI would resolve outside its package root.
    #[error("mesh {uri} resolves outside its package root")]
    PathEscapesRoot {
        /// The URI as written.
        uri: String,
    },
    /// A link with collision elements ended up without a collider (a mesh failed to load).
    #[error("link {link} has collision geometry but no collider could be built from it ({detail})")]
    MissingCollider {
        /// The URDF link.
        link: String,
        /// Which geometry failed.
        detail: String,
    },
    /// An object description is unusable.
    #[error("object {object}: {problem}")]
    InvalidObject {
        /// The object's name.
        object: String,
        /// What is wrong.
        problem: String,
    },
    /// A robot appearance asset (`drema-cli robot`) is unreadable or does not fit the robot.
    #[error("robot appearance {file}: {problem}")]
    Appearance {
        /// The asset file.
        file: String,
        /// What is wrong.
        problem: String,
    },
    /// A Gaussian cloud could not be read or written.
    #[error(transparent)]
    Splat(#[from] drema_splat::SplatError),
    /// The scene has no robot but an operation needs one.
    #[error("the scene has no robot")]
    NoRobot,
}

/// "mesh … not found (searched: …)", and for a `package://` URI how to give its package.
fn missing_mesh_message(uri: &str, searched: &[PathBuf]) -> String {
    let tried = if searched.is_empty() {
        "no roots".to_string()
    } else {
        searched
            .iter()
            .map(|p| p.display().to_string())
            .collect::<Vec<_>>()
            .join(", ")
    };
    let mut text = format!("mesh {uri} not found (searched: {tried})");
    if uri.starts_with("package://") {
        text.push_str(
            "; give the folder that holds its package with --package-path, or list it in \
             DREMA_PACKAGE_PATH or ROS_PACKAGE_PATH (or AMENT_PREFIX_PATH: a prefix whose \
             share/<package> holds it)",
        );
    }
    text
}
