//! A compact, serialisable description of an episode file: what `drema-cli inspect` prints and
//! what Python's `drema.inspect` returns.

use serde::Serialize;

use super::{EpisodeReader, FormatError};
use crate::camera::Distortion;
use crate::episode::EpisodeMetadata;
use crate::geometry::PoseRecord;

/// One topic: name, schema, message encoding and count.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TopicSummary {
    /// Topic name.
    pub topic: String,
    /// Schema name.
    pub schema: String,
    /// Message encoding (`protobuf`, `json`).
    pub encoding: String,
    /// Number of messages.
    pub messages: u64,
}

/// One camera: size, intrinsics at its first observation, and what it recorded.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CameraSummary {
    /// Camera name.
    pub name: String,
    /// Image width, pixels.
    pub width: u32,
    /// Image height, pixels.
    pub height: u32,
    /// Focal lengths and principal point, pixels: fx, fy, cx, cy.
    pub fx_fy_cx_cy: [f64; 4],
    /// Lens distortion.
    pub distortion: Distortion,
    /// Number of observations (instants with at least one image).
    pub observations: usize,
    /// Whether RGB, depth and mask images were recorded.
    pub rgb: bool,
    /// See `rgb`.
    pub depth: bool,
    /// See `rgb`.
    pub mask: bool,
}

/// One keyframe: time, TCP target, gripper and collision flags.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct KeyframeSummary {
    /// Keyframe index.
    pub index: u32,
    /// Seconds since the episode's first message.
    pub time_s: f64,
    /// T_world_tcp.
    pub ee_pose: PoseRecord,
    /// Gripper open at this keyframe.
    pub gripper_open: bool,
    /// Motion may ignore collisions.
    pub ignore_collisions: bool,
    /// Why it was chosen, when it was discovered from a recording (`gripper closed`, …).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub reason: Option<String>,
}

/// What `inspect` reports about an episode file. Building it decodes the whole file, so a
/// summary exists only for a file that is valid throughout.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EpisodeSummary {
    /// The file.
    pub path: String,
    /// The `drema.episode` metadata (its fields appear at the top level in JSON).
    #[serde(flatten)]
    pub metadata: EpisodeMetadata,
    /// Seconds from the first to the last message.
    pub duration_s: f64,
    /// Number of recorded steps.
    pub steps: usize,
    /// Object names.
    pub objects: Vec<String>,
    /// Whether the robot URDF is attached.
    pub robot_urdf: bool,
    /// The robot description's `name` (or `attached` when it has none) when a `robot.toml` is
    /// attached.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub robot_description: Option<String>,
    /// Every topic.
    pub topics: Vec<TopicSummary>,
    /// Every camera.
    pub cameras: Vec<CameraSummary>,
    /// Every keyframe.
    pub keyframes: Vec<KeyframeSummary>,
}

impl EpisodeSummary {
    /// Decodes the whole file behind `reader` and summarises it.
    pub fn of(reader: &EpisodeReader) -> Result<Self, FormatError> {
        let episode = reader.read_episode()?;
        let (start, end) = reader.time_range().unwrap_or((0, 0));
        let cameras = episode
            .observations
            .iter()
            .filter_map(|(name, obs)| {
                let first = obs.first()?;
                let k = &first.camera.intrinsics;
                Some(CameraSummary {
                    name: name.clone(),
                    width: first.camera.width,
                    height: first.camera.height,
                    fx_fy_cx_cy: [k.fx, k.fy, k.cx, k.cy],
                    distortion: k.distortion,
                    observations: obs.len(),
                    rgb: obs.iter().any(|o| o.rgb.is_some()),
                    depth: obs.iter().any(|o| o.depth.is_some()),
                    mask: obs.iter().any(|o| o.mask.is_some()),
                })
            })
            .collect();
        let mut objects: Vec<String> = episode
            .keyframes
            .iter()
            .flat_map(|k| k.objects.keys().cloned())
            .chain(episode.steps.iter().flat_map(|s| s.objects.keys().cloned()))
            .collect();
        objects.sort();
        objects.dedup();
        Ok(EpisodeSummary {
            path: reader.path().display().to_string(),
            metadata: episode.metadata.clone(),
            duration_s: end.saturating_sub(start) as f64 * 1e-9,
            steps: episode.steps.len(),
            objects,
            robot_urdf: episode.robot_urdf.is_some(),
            robot_description: episode.robot_description.as_deref().map(|t| {
                toml::from_str::<toml::Table>(t)
                    .ok()
                    .and_then(|d| d.get("name")?.as_str().map(str::to_string))
                    .unwrap_or_else(|| "attached".into())
            }),
            topics: reader
                .topics()
                .map(|t| TopicSummary {
                    topic: t.topic.clone(),
                    schema: t.schema_name.clone(),
                    encoding: t.message_encoding.clone(),
                    messages: t.message_count,
                })
                .collect(),
            cameras,
            keyframes: episode
                .keyframes
                .iter()
                .enumerate()
                .map(|(i, k)| KeyframeSummary {
                    index: k.index,
                    time_s: k.time_ns.saturating_sub(start) as f64 * 1e-9,
                    ee_pose: PoseRecord::from_pose(&k.action.t_world_tcp),
                    gripper_open: k.action.gripper_open,
                    ignore_collisions: k.action.ignore_collisions,
                    reason: episode.metadata.keyframe_reasons.get(i).cloned(),
                })
                .collect(),
        })
    }
}
