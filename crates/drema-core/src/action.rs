//! The keyframe action of PerAct/RLBench, the unit every demonstration, transform and policy
//! speaks: a TCP target pose and two flags. Its own file so that episodes (which hold actions)
//! and transforms (which move them) both build on it without importing each other.

use crate::geometry::Pose;

/// One keyframe action as in PerAct/RLBench: where the TCP (between the fingertips) must be,
/// whether the gripper is open there, and whether the motion to it may ignore collisions.
#[derive(Debug, Clone, PartialEq)]
pub struct KeyframeAction {
    /// `T_world_tcp`: the tool centre point's target pose in the world frame.
    pub t_world_tcp: Pose,
    /// `true` = open the gripper at this keyframe, `false` = close it.
    pub gripper_open: bool,
    /// Plan the motion to this keyframe without collision checking (RLBench semantics).
    pub ignore_collisions: bool,
}
