//! The rapier scene: a fixed table slab, objects from primitives or triangle meshes, and a URDF
//! robot as a multibody driven by joint PD motors. All poses in and out are f64 world-frame
//! (`T_world_x`); conversion to rapier's f32 happens here and in `convert.rs` only.
//!
//! Files: `spec` (tables, shapes and objects as drema describes them) and `scene` (the rapier
//! world built from them, with the robot).

mod scene;
mod spec;

pub use scene::{Scene, SceneOptions};
pub use spec::{ColliderKind, MassSpec, ObjectSpec, Shape, TableSpec, mesh_volume};
