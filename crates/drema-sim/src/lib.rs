//! drema-sim: the Rapier world — table, objects from meshes, a URDF robot as a multibody, IK,
//! keyframe execution and grasping; the world model (physics plus bound Gaussians), its `build`
//! from a scan and the `generate` pipeline; the reference task suite with scripted experts and
//! success checks; and an independent triangle-mesh renderer for the reference scenes. It
//! converts between drema-core's f64 nalgebra geometry and rapier's f32 glam types, and nowhere
//! else does. It parses no CLI flags and touches no Python.
//!
//! Status: the crate is laid out in the workspace; its contents arrive with issues \[2\]
//! (robot and physics), \[3\] (reference tasks), \[5\] (build) and \[6\] (generate). It exports
//! nothing yet.
