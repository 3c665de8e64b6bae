//! What an import can refuse ([`Ros2Error`]) and what it saw besides the episode ([`Ros2Report`]).

use std::collections::BTreeMap;
use std::path::PathBuf;

/// What can be wrong with an import.
#[derive(Debug, thiserror::Error)]
pub enum Ros2Error {
    /// The mapping file is unreadable or inconsistent.
    #[error("{path}: {problem}")]
    Mapping {
        /// The mapping file.
        path: PathBuf,
        /// What is wrong.
        problem: String,
    },
    /// The bag cannot be read, or is not a ROS 2 bag with the topics the mapping names.
    #[error("{path}: {problem}")]
    Bag {
        /// The bag.
        path: PathBuf,
        /// What is wrong.
        problem: String,
    },
    /// The bag as an MCAP container is damaged.
    #[error(transparent)]
    Format(#[from] crate::format::FormatError),
}

/// What the import saw besides the episode.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Ros2Report {
    /// Messages skipped by type (types the importer does not decode), with their count.
    pub skipped_types: BTreeMap<String, usize>,
    /// Keyframe/camera pairs with no frame within the tolerance: (keyframe index, camera,
    /// what was missing).
    pub unmatched: Vec<(u32, String, String)>,
    /// Keyframe times, ns.
    pub keyframe_times: Vec<u64>,
    /// Whether the keyframes came from the bag's keyframe topic (else discovered).
    pub explicit_keyframes: bool,
    /// A scan import's frames, per camera: how many there were and what became of them.
    pub scan_frames: Vec<super::ScanFrames>,
    /// The joints whose motion and rests made discovered keyframes (empty with a keyframe
    /// topic).
    pub arm_joints: Vec<String>,
    /// Files of the bag that were cut off (no footer) and read up to their last complete
    /// record, with what was lost.
    pub truncated: Vec<(PathBuf, crate::format::Truncation)>,
    /// The world pose (the mapping's `world_frame`) of every frame the bag's tf tree holds,
    /// at the first joint state's time, where it resolves: what `import ros2` needs to know
    /// where the robot's base stood.
    pub frames_in_world: BTreeMap<String, crate::geometry::Pose>,
    /// Each camera's clock offset measured from motion, where it could be measured (cameras
    /// that move in tf); applied to the cameras whose `stamp_offset_s` is `"auto"`.
    pub clock_estimates: Vec<super::clock::ClockEstimate>,
}
