//! The world model: what `build` makes from a scan and `generate` acts in — per-object
//! Gaussians, meshes and convex collider parts, background Gaussians, a table slab, and the
//! robot (its URDF, scan-time joint state and Gaussians bound to its links) — and its directory
//! on disk (`world.json` plus PLY and OBJ files, paths relative to the manifest; DESIGN.md).
//!
//! Frames: object Gaussians, meshes and colliders are in the object frame, whose origin is the
//! reconstructed solid's volume centroid and whose axes are the world's at scan time
//! (`pose` = `T_world_object`); robot Gaussians are in their link's frame; background Gaussians
//! and the table in the world frame. Metres, kilograms.
//!
//! Files: `manifest` (the serde records of `world.json`), `model` (the model in memory and its
//! Gaussians), `directory` (load and save), `scene` (the model as a physics scene).

mod directory;
mod manifest;
mod model;
pub(crate) mod outline;
mod props;
mod scene;

pub use directory::WorldError;
pub use manifest::{
    BuildRecord, CameraCorrectionRecord, CameraRecord, CoverageRecord, HandEyeRecord, LinkCoverage,
    ObjectRecord, OptimizeRecord, ROBOT_LABEL, RobotRecord, SourceRecord, StillCameraRecord,
    TableRecord, ViewQuality, WORLD_FORMAT, WORLD_VERSION, WorldManifest,
};
pub use model::{WorldModel, WorldObject, WorldRobot};
pub(crate) use model::{append, robot_model, subset};
pub use props::{ObjectProps, ObjectPropsTable, apply_object_props, read_object_props};
