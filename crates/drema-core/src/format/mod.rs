//! The episode MCAP format (docs/format.md): one episode per file, Foxglove well-known schemas
//! in protobuf for sensor data, drema's own records in JSON with a JSON Schema, zstd chunks, and
//! a `drema.episode` metadata record that carries the format version.

mod read;
mod records;
mod recover;
pub mod ros2;
mod summary;
mod write;

use std::fmt;
use std::path::PathBuf;

pub use read::{EpisodeReader, TopicInfo};
pub use records::{
    KEYFRAME_SCHEMA, KeyframeRecord, OBJECT_STATES_SCHEMA, ObjectStatesRecord, json_schema_of,
    record_schemas,
};
pub use recover::Truncation;
pub use summary::{CameraSummary, EpisodeSummary, KeyframeSummary, TopicSummary};
pub use write::{WriteOptions, write_episode, write_episode_to};

/// A `MAJOR.MINOR` format version. Readers accept every minor version of their major version
/// (minor versions only add optional content) and reject other majors.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub struct FormatVersion {
    /// Incompatible changes bump this.
    pub major: u32,
    /// Backward-compatible additions bump this.
    pub minor: u32,
}

/// The version this drema writes.
pub const FORMAT_VERSION: FormatVersion = FormatVersion { major: 1, minor: 3 };

impl fmt::Display for FormatVersion {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}.{}", self.major, self.minor)
    }
}

impl serde::Serialize for FormatVersion {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.collect_str(self)
    }
}

impl std::str::FromStr for FormatVersion {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let (major, minor) = s.split_once('.').unwrap_or((s, "0"));
        match (major.trim().parse(), minor.trim().parse()) {
            (Ok(major), Ok(minor)) => Ok(FormatVersion { major, minor }),
            _ => Err(format!("{s:?} is not a MAJOR.MINOR version")),
        }
    }
}

/// Name of the MCAP metadata record that describes the episode.
pub const METADATA_NAME: &str = "drema.episode";
/// Name of the attachment that carries the robot's URDF.
pub const URDF_ATTACHMENT: &str = "robot.urdf";
/// Name of the attachment holding the robot description (`robot.toml`, format 1.3).
pub const DESCRIPTION_ATTACHMENT: &str = "robot.toml";
/// The world frame id used as the parent of every `/tf` transform.
pub const WORLD_FRAME: &str = "world";

/// Topic of the per-step transforms (`foxglove.FrameTransforms`).
pub const TF_TOPIC: &str = "/tf";
/// Topic of the robot's joint states (`foxglove.JointStates`).
pub const JOINT_STATES_TOPIC: &str = "/robot/joint_states";
/// Topic of the keyframe actions (`drema.Keyframe`, JSON).
pub const KEYFRAME_TOPIC: &str = "/drema/keyframe";
/// Topic of the object poses at each keyframe (`drema.ObjectStates`, JSON).
pub const OBJECTS_TOPIC: &str = "/drema/objects";

/// The four per-camera streams.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum CameraStream {
    /// `/camera/<name>/image`: `rgb8` RawImage or PNG CompressedImage.
    Image,
    /// `/camera/<name>/depth`: `32FC1` metres (or `16UC1` millimetres) RawImage, or 16-bit PNG.
    Depth,
    /// `/camera/<name>/calibration`: CameraCalibration.
    Calibration,
    /// `/camera/<name>/mask`: `16UC1` instance labels.
    Mask,
}

impl CameraStream {
    const ALL: [CameraStream; 4] = [
        CameraStream::Image,
        CameraStream::Depth,
        CameraStream::Calibration,
        CameraStream::Mask,
    ];

    fn suffix(self) -> &'static str {
        match self {
            CameraStream::Image => "image",
            CameraStream::Depth => "depth",
            CameraStream::Calibration => "calibration",
            CameraStream::Mask => "mask",
        }
    }
}

/// The topic of one camera stream: `/camera/<name>/<stream>`.
pub fn camera_topic(camera: &str, stream: CameraStream) -> String {
    format!("/camera/{camera}/{}", stream.suffix())
}

/// Splits `/camera/<name>/<stream>` into the camera name and stream.
pub fn parse_camera_topic(topic: &str) -> Option<(&str, CameraStream)> {
    let rest = topic.strip_prefix("/camera/")?;
    let (name, suffix) = rest.rsplit_once('/')?;
    if name.is_empty() || name.contains('/') {
        return None;
    }
    CameraStream::ALL
        .into_iter()
        .find(|s| s.suffix() == suffix)
        .map(|s| (name, s))
}

/// The frame id of camera `name`'s optical frame in `/tf` and in its images.
pub fn camera_frame_id(name: &str) -> String {
    format!("camera/{name}")
}

/// The frame id of object `name` in `/tf`.
pub fn object_frame_id(name: &str) -> String {
    format!("object/{name}")
}

/// The frame id of robot link `link` in `/tf`.
pub fn link_frame_id(link: &str) -> String {
    format!("robot/{link}")
}

/// Everything that can be wrong with an episode file, always naming the file.
#[derive(Debug, thiserror::Error)]
pub enum FormatError {
    /// The file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// The MCAP container is damaged: truncated, bad magic, a failed CRC, a broken record.
    #[error("{path}: not a readable MCAP file: {source}")]
    Container {
        /// The file.
        path: PathBuf,
        /// What the MCAP parser found.
        source: mcap::McapError,
    },
    /// The file has no `drema.episode` metadata record.
    #[error("{path}: no `{METADATA_NAME}` metadata record (is this a drema episode?)")]
    MissingMetadata {
        /// The file.
        path: PathBuf,
    },
    /// The file's format major version is not the one this drema reads.
    #[error(
        "{path}: episode format version {found} is not supported (this drema {} reads {}.x)",
        crate::VERSION, FORMAT_VERSION.major
    )]
    UnsupportedVersion {
        /// The file.
        path: PathBuf,
        /// The version the file states.
        found: String,
    },
    /// A known topic carries a schema or encoding other than the format prescribes.
    #[error("{path}: topic {topic} has schema {found:?}; expected {expected}")]
    WrongSchema {
        /// The file.
        path: PathBuf,
        /// The topic.
        topic: String,
        /// What the format prescribes.
        expected: String,
        /// Schema name and encodings found.
        found: String,
    },
    /// A topic the format requires is absent.
    #[error("{path}: required topic {topic} is missing ({why})")]
    MissingTopic {
        /// The file.
        path: PathBuf,
        /// The topic.
        topic: String,
        /// Why it is required.
        why: String,
    },
    /// A message could not be decoded, or decodes to invalid values (NaN poses, wrong image
    /// sizes, …).
    #[error("{path}: {topic} at t = {time_ns} ns: {problem}")]
    InvalidMessage {
        /// The file.
        path: PathBuf,
        /// The topic.
        topic: String,
        /// The message's log time, ns.
        time_ns: u64,
        /// What is wrong.
        problem: String,
    },
    /// A metadata value is missing or malformed.
    #[error("{path}: metadata `{METADATA_NAME}` key `{key}`: {problem}")]
    InvalidMetadata {
        /// The file.
        path: PathBuf,
        /// The key.
        key: String,
        /// What is wrong.
        problem: String,
    },
    /// The episode given to the writer is inconsistent (the file was not written).
    #[error("{path}: refusing to write an invalid episode: {problem}")]
    InvalidEpisode {
        /// The file that would have been written.
        path: PathBuf,
        /// What is wrong.
        problem: String,
    },
}

impl FormatError {
    pub(crate) fn container(path: &std::path::Path, source: mcap::McapError) -> Self {
        FormatError::Container {
            path: path.to_path_buf(),
            source,
        }
    }
}
