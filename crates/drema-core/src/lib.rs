//! drema-core: drema's math and data model — poses, cameras, images, keyframes, episodes and
//! object states — the equivariant transforms and their grids, verification of imagined
//! episodes, and the MCAP episode format (docs/format.md). It knows nothing about rendering or
//! physics engines.
//!
//! Conventions (DESIGN.md): metres, radians, seconds; world frame z up; quaternions stored
//! x, y, z, w; a pose `T_a_b` maps frame-b coordinates into frame a; cameras use the OpenCV
//! optical frame and are posed by `T_world_camera`; MCAP timestamps are u64 nanoseconds.

pub mod action;
pub mod camera;
pub mod episode;
pub mod format;
pub mod geometry;
pub mod image;
pub mod transform;
pub mod verify;

/// This crate's version, written into every episode file.
pub const VERSION: &str = env!("CARGO_PKG_VERSION");
