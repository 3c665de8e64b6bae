//! ROS 2 bags (MCAP storage, `cdr` message encoding, `ros2msg` schemas) → drema episodes.
//!
//! A mapping ([`Ros2Mapping`], TOML) names which topics are the cameras (image, depth,
//! camera_info), the joint states, the TCP (a frame looked up in `/tf` + `/tf_static`, or a
//! `geometry_msgs/PoseStamped` topic), the gripper (a joint of the joint states, or a
//! `std_msgs/Bool` / `std_msgs/Float64` topic) and the keyframes (a topic whose messages mark
//! them, or PerAct/ARM discovery: where the gripper state changes or the arm comes to rest).
//! Messages are decoded with the `cdr` crate into serde mirrors of the ROS 2 message types;
//! messages of types this importer does not read are skipped and counted in the report.
//! Images, depths and poses are matched by timestamp within `tolerance_s`; a keyframe whose
//! camera has no frame within it is listed in the report, never paired with a distant one.
//!
//! One job per file: [`mapping`](Ros2Mapping) (the TOML), `messages` (serde mirrors of the
//! ROS 2 types), `decode` (images), `tf` (the transform tree), `align` (timestamp matching),
//! `keyframes` (discovery), `import` (the whole conversion), `report` (errors and what was seen).

mod align;
mod clock;
mod decode;
mod import;
mod keyframes;
mod mapping;
mod messages;
mod report;
mod scan;
#[cfg(test)]
mod tests;
mod tf;

pub use clock::{ClockEstimate, RobotSurfaceAccess};
pub use import::import_ros2;
pub use keyframes::{DiscoveredKeyframe, KeyframeCause, discover_keyframes};
pub use mapping::{
    CameraMapping, GripperSource, KeyframeRule, Ros2Mapping, ScanRule, StampOffset,
    StaticTransform, TcpSource,
};
pub use report::{Ros2Error, Ros2Report};
pub use scan::{ScanFrames, import_ros2_scan};
