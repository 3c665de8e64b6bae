//! Reading episodes: one validating pass at open (container, CRCs, metadata, version, schemas),
//! then reads that decode only the topics asked for.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use foxglove::Decode;
use foxglove::messages::{
    CameraCalibration, CompressedImage, FrameTransforms, JointStates, RawImage,
};

use super::records::{KeyframeRecord, ObjectStatesRecord};
use super::{
    CameraStream, DESCRIPTION_ATTACHMENT, FORMAT_VERSION, FormatError, FormatVersion,
    JOINT_STATES_TOPIC, KEYFRAME_SCHEMA, KEYFRAME_TOPIC, METADATA_NAME, OBJECT_STATES_SCHEMA,
    OBJECTS_TOPIC, TF_TOPIC, URDF_ATTACHMENT, camera_frame_id, camera_topic, parse_camera_topic,
};
use crate::camera::{CameraFrame, Distortion, PinholeIntrinsics};
use crate::episode::{
    CameraObservation, Episode, EpisodeKind, EpisodeMetadata, JointState, Keyframe, KeyframeAction,
    ObjectStates, Step,
};
use crate::geometry::{Pose, pose_from_xyz_xyzw};
use crate::image::{DepthImage, MaskImage, RgbImage};
use crate::transform::EquivariantTransform;

/// One topic of an open file.
#[derive(Debug, Clone, PartialEq)]
pub struct TopicInfo {
    /// Topic name.
    pub topic: String,
    /// Schema name (`foxglove.RawImage`, `drema.Keyframe`, …).
    pub schema_name: String,
    /// Schema encoding (`protobuf`, `jsonschema`).
    pub schema_encoding: String,
    /// Message encoding (`protobuf`, `json`).
    pub message_encoding: String,
    /// Messages on the topic.
    pub message_count: u64,
    /// Earliest and latest log time, ns.
    pub time_range: (u64, u64),
}

/// An open, validated episode file. Opening reads the file once, checks the container (CRCs
/// included), the `drema.episode` metadata and format version, the schema of every known topic
/// and the presence of required topics; the `read_*` methods then decode only what they need.
#[derive(Debug)]
pub struct EpisodeReader {
    path: PathBuf,
    bytes: Vec<u8>,
    metadata: EpisodeMetadata,
    robot_urdf: Option<String>,
    robot_description: Option<String>,
    topics: BTreeMap<String, TopicInfo>,
}

/// Raw messages of the topics a read asked for, by topic, each `(log_time_ns, payload)`.
type Collected = BTreeMap<String, Vec<(u64, Vec<u8>)>>;

/// Largest decompressed chunk accepted. A corrupt chunk header can claim exabytes, and the MCAP
/// reader would try to allocate them before any CRC is checked.
pub const MAX_CHUNK_BYTES: u64 = 1 << 30;

struct ChannelRef {
    topic: String,
    schema_name: String,
    schema_encoding: String,
    message_encoding: String,
}

enum Item<'a> {
    /// The file header's profile (`ros2`, `""`, …).
    Profile(String),
    Metadata(mcap::records::Metadata),
    Attachment {
        name: String,
        data: &'a [u8],
    },
    Message {
        channel: &'a ChannelRef,
        log_time: u64,
        data: &'a [u8],
    },
}

/// Walks every record of an in-memory MCAP file (chunks flattened) with mcap's sans-io reader,
/// CRC-checking each chunk before parsing it and bounding every record's size, so damaged
/// files give errors instead of huge allocations.
fn scan(
    path: &Path,
    bytes: &[u8],
    visit: impl FnMut(Item<'_>) -> Result<(), FormatError>,
) -> Result<(), FormatError> {
    scan_with(path, bytes, false, visit)
}

/// [`scan`], where `cut` says the bytes end after a complete record but before the footer (a
/// recovered prefix of a cut-off file).
fn scan_with(
    path: &Path,
    bytes: &[u8],
    cut: bool,
    mut visit: impl FnMut(Item<'_>) -> Result<(), FormatError>,
) -> Result<(), FormatError> {
    use mcap::records::Record;
    use mcap::sans_io::linear_reader::{LinearReadEvent, LinearReader, LinearReaderOptions};
    let container = |e| FormatError::container(path, e);
    let mut reader = LinearReader::new_with_options(
        LinearReaderOptions::default()
            .with_prevalidate_chunk_crcs(true)
            .with_skip_end_magic(cut)
            .with_record_length_limit(MAX_CHUNK_BYTES as usize),
    );
    let mut rest = bytes;
    let mut schemas: HashMap<u16, (String, String)> = HashMap::new();
    let mut channels: HashMap<u16, ChannelRef> = HashMap::new();
    while let Some(event) = reader.next_event() {
        match event.map_err(container)? {
            LinearReadEvent::ReadRequest(need) => {
                let len = need.min(rest.len());
                reader.insert(len).copy_from_slice(&rest[..len]);
                reader.notify_read(len);
                rest = &rest[len..];
            }
            LinearReadEvent::Record { data, opcode } => match mcap::parse_record(opcode, data)
                .map_err(container)?
            {
                Record::Schema { header, .. } => {
                    schemas.insert(header.id, (header.name, header.encoding));
                }
                Record::Channel(c) => {
                    let (schema_name, schema_encoding) = if c.schema_id == 0 {
                        (String::new(), String::new())
                    } else {
                        schemas.get(&c.schema_id).cloned().ok_or_else(|| {
                            container(mcap::McapError::UnknownSchema(c.topic.clone(), c.schema_id))
                        })?
                    };
                    channels.insert(
                        c.id,
                        ChannelRef {
                            topic: c.topic,
                            schema_name,
                            schema_encoding,
                            message_encoding: c.message_encoding,
                        },
                    );
                }
                Record::Message { header, data } => {
                    let channel = channels.get(&header.channel_id).ok_or_else(|| {
                        container(mcap::McapError::UnknownChannel(
                            header.sequence,
                            header.channel_id,
                        ))
                    })?;
                    visit(Item::Message {
                        channel,
                        log_time: header.log_time,
                        data: &data,
                    })?;
                }
                Record::Header(h) => visit(Item::Profile(h.profile))?,
                Record::Metadata(m) => visit(Item::Metadata(m))?,
                Record::Attachment { header, data, .. } => visit(Item::Attachment {
                    name: header.name,
                    data: &data,
                })?,
                _ => {}
            },
        }
    }
    Ok(())
}

/// One message as the ROS 2 importer sees it.
pub(crate) struct MessageView<'a> {
    pub topic: &'a str,
    pub schema_name: &'a str,
    pub message_encoding: &'a str,
    pub log_time: u64,
    pub data: &'a [u8],
}

/// Every message of an in-memory MCAP file in file order, with the same damage checks as the
/// episode reader; `profile` gets the header's profile. With `recover`, a file cut off before
/// its footer (a recorder killed mid-chunk) is read up to its last complete record, as
/// `mcap recover` does, and what was lost is returned; without it such a file is refused.
pub(crate) fn scan_messages(
    path: &Path,
    bytes: &[u8],
    recover: bool,
    mut profile: impl FnMut(&str),
    mut message: impl FnMut(MessageView<'_>),
) -> Result<Option<super::recover::Truncation>, FormatError> {
    let mut truncation = if recover {
        super::recover::find_cut(bytes, MAX_CHUNK_BYTES + 1024)
    } else {
        None
    };
    let readable = truncation
        .as_ref()
        .map_or(bytes, |t| &bytes[..t.readable_bytes as usize]);
    let (mut count, mut span) = (0u64, None::<(u64, u64)>);
    scan_with(path, readable, truncation.is_some(), |item| {
        match item {
            Item::Profile(p) => profile(&p),
            Item::Message {
                channel,
                log_time,
                data,
            } => {
                count += 1;
                span = Some(span.map_or((log_time, log_time), |(a, b)| {
                    (a.min(log_time), b.max(log_time))
                }));
                message(MessageView {
                    topic: &channel.topic,
                    schema_name: &channel.schema_name,
                    message_encoding: &channel.message_encoding,
                    log_time,
                    data,
                })
            }
            _ => {}
        }
        Ok(())
    })?;
    if let Some(t) = &mut truncation {
        t.kept_messages = count;
        t.kept_span_ns = span;
    }
    Ok(truncation)
}

impl EpisodeReader {
    /// Opens and validates `path` (see the type's docs for what is checked).
    pub fn open(path: impl AsRef<Path>) -> Result<Self, FormatError> {
        let path = path.as_ref();
        let bytes = std::fs::read(path).map_err(|source| FormatError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_bytes(path, bytes)
    }

    /// Validates an episode held in memory; `path` only names it in errors.
    pub fn from_bytes(path: impl AsRef<Path>, bytes: Vec<u8>) -> Result<Self, FormatError> {
        let path = path.as_ref().to_path_buf();

        // One validating pass: every chunk's CRC is checked before its records are parsed,
        // and no record may claim more than MAX_CHUNK_BYTES.
        let mut metadata_map = None;
        let mut robot_urdf = None;
        let mut robot_description = None;
        let mut topics: BTreeMap<String, TopicInfo> = BTreeMap::new();
        scan(&path, &bytes, |item| {
            match item {
                Item::Metadata(m) if m.name == METADATA_NAME => metadata_map = Some(m.metadata),
                Item::Metadata(_) | Item::Profile(_) => {}
                Item::Attachment { name, data } if name == URDF_ATTACHMENT => {
                    let text = String::from_utf8(data.to_vec()).map_err(|_| {
                        FormatError::InvalidMetadata {
                            path: path.clone(),
                            key: URDF_ATTACHMENT.into(),
                            problem: "the URDF attachment is not UTF-8 text".into(),
                        }
                    })?;
                    robot_urdf = Some(text);
                }
                Item::Attachment { name, data } if name == DESCRIPTION_ATTACHMENT => {
                    let text = String::from_utf8(data.to_vec()).map_err(|_| {
                        FormatError::InvalidMetadata {
                            path: path.clone(),
                            key: DESCRIPTION_ATTACHMENT.into(),
                            problem: "the robot description attachment is not UTF-8 text".into(),
                        }
                    })?;
                    robot_description = Some(text);
                }
                Item::Attachment { .. } => {}
                Item::Message {
                    channel, log_time, ..
                } => {
                    let info = topics
                        .entry(channel.topic.clone())
                        .or_insert_with(|| TopicInfo {
                            topic: channel.topic.clone(),
                            schema_name: channel.schema_name.clone(),
                            schema_encoding: channel.schema_encoding.clone(),
                            message_encoding: channel.message_encoding.clone(),
                            message_count: 0,
                            time_range: (log_time, log_time),
                        });
                    info.message_count += 1;
                    info.time_range.0 = info.time_range.0.min(log_time);
                    info.time_range.1 = info.time_range.1.max(log_time);
                }
            }
            Ok(())
        })?;
        let metadata_map =
            metadata_map.ok_or_else(|| FormatError::MissingMetadata { path: path.clone() })?;
        let metadata = parse_metadata(&path, &metadata_map)?;

        for info in topics.values() {
            check_schema(&path, info)?;
        }
        let require = |topic: &str, why: &str| {
            if topics.contains_key(topic) {
                Ok(())
            } else {
                Err(FormatError::MissingTopic {
                    path: path.clone(),
                    topic: topic.to_string(),
                    why: why.to_string(),
                })
            }
        };
        if metadata.kind == EpisodeKind::Episode {
            require(
                KEYFRAME_TOPIC,
                "an episode is a sequence of keyframe actions",
            )?;
            require(
                OBJECTS_TOPIC,
                "verification needs the objects' poses at each keyframe",
            )?;
        }
        for name in camera_names(&topics) {
            require(
                &camera_topic(&name, CameraStream::Calibration),
                &format!("camera {name} has images but no intrinsics"),
            )?;
            require(
                TF_TOPIC,
                &format!("camera {name} needs its pose camera/{name} in /tf"),
            )?;
        }
        Ok(Self {
            path,
            bytes,
            metadata,
            robot_urdf,
            robot_description,
            topics,
        })
    }

    /// The file this reader reads.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The episode's metadata.
    pub fn metadata(&self) -> &EpisodeMetadata {
        &self.metadata
    }

    /// The robot URDF attachment, if any.
    pub fn robot_urdf(&self) -> Option<&str> {
        self.robot_urdf.as_deref()
    }

    /// The robot description attachment (`robot.toml` text), if any.
    pub fn robot_description(&self) -> Option<&str> {
        self.robot_description.as_deref()
    }

    /// Every topic in the file with its schema and message count.
    pub fn topics(&self) -> impl Iterator<Item = &TopicInfo> {
        self.topics.values()
    }

    /// Names of the cameras with at least one image, depth or mask topic.
    pub fn camera_names(&self) -> Vec<String> {
        camera_names(&self.topics)
    }

    /// First and last log time of any message, ns.
    pub fn time_range(&self) -> Option<(u64, u64)> {
        self.topics
            .values()
            .map(|t| t.time_range)
            .reduce(|a, b| (a.0.min(b.0), a.1.max(b.1)))
    }

    /// The raw payloads of one topic, `(log_time_ns, bytes)` in file order; nothing else is
    /// decoded.
    pub fn read_topic_raw(&self, topic: &str) -> Result<Vec<(u64, Vec<u8>)>, FormatError> {
        Ok(self
            .collect(|t| t == topic)?
            .remove(topic)
            .unwrap_or_default())
    }

    /// The keyframes with their object states, in index order.
    pub fn read_keyframes(&self) -> Result<Vec<Keyframe>, FormatError> {
        let mut c = self.collect(|t| t == KEYFRAME_TOPIC || t == OBJECTS_TOPIC)?;
        self.decode_keyframes(&mut c)
    }

    /// The recorded steps (one per `/robot/joint_states` message) with link and object poses
    /// from `/tf` at the same time.
    pub fn read_steps(&self) -> Result<Vec<Step>, FormatError> {
        let mut c = self.collect(|t| t == JOINT_STATES_TOPIC || t == TF_TOPIC)?;
        let tf = self.decode_tf(&mut c)?;
        self.decode_steps(&mut c, &tf)
    }

    /// The observations of camera `name` in time order; decodes only that camera's topics and
    /// `/tf`. An unknown camera gives an empty list.
    pub fn read_camera(&self, name: &str) -> Result<Vec<CameraObservation>, FormatError> {
        let prefix = format!("/camera/{name}/");
        let mut c = self.collect(|t| t == TF_TOPIC || t.starts_with(&prefix))?;
        let tf = self.decode_tf(&mut c)?;
        self.decode_camera(&mut c, &tf, name)
    }

    /// The whole episode, in one pass over the file.
    pub fn read_episode(&self) -> Result<Episode, FormatError> {
        let mut c = self.collect(|_| true)?;
        let tf = self.decode_tf(&mut c)?;
        let keyframes = self.decode_keyframes(&mut c)?;
        let steps = self.decode_steps(&mut c, &tf)?;
        let mut observations = BTreeMap::new();
        for name in self.camera_names() {
            let o = self.decode_camera(&mut c, &tf, &name)?;
            observations.insert(name, o);
        }
        Ok(Episode {
            metadata: self.metadata.clone(),
            robot_urdf: self.robot_urdf.clone(),
            robot_description: self.robot_description.clone(),
            steps,
            keyframes,
            observations,
        })
    }

    fn collect(&self, wanted: impl Fn(&str) -> bool) -> Result<Collected, FormatError> {
        let mut out = Collected::new();
        scan(&self.path, &self.bytes, |item| {
            if let Item::Message {
                channel,
                log_time,
                data,
            } = item
            {
                if wanted(&channel.topic) {
                    out.entry(channel.topic.clone())
                        .or_default()
                        .push((log_time, data.to_vec()));
                }
            }
            Ok(())
        })?;
        Ok(out)
    }

    fn invalid(&self, topic: &str, time_ns: u64, problem: impl Into<String>) -> FormatError {
        FormatError::InvalidMessage {
            path: self.path.clone(),
            topic: topic.to_string(),
            time_ns,
            problem: problem.into(),
        }
    }

    fn proto<M: Decode>(&self, topic: &str, time_ns: u64, data: &[u8]) -> Result<M, FormatError>
    where
        M::Error: std::fmt::Display,
    {
        M::decode(data)
            .map_err(|e| self.invalid(topic, time_ns, format!("protobuf decode failed: {e}")))
    }

    fn json<T: serde::de::DeserializeOwned>(
        &self,
        topic: &str,
        time_ns: u64,
        data: &[u8],
    ) -> Result<T, FormatError> {
        serde_json::from_slice(data)
            .map_err(|e| self.invalid(topic, time_ns, format!("invalid JSON record: {e}")))
    }

    fn pose(
        &self,
        topic: &str,
        time_ns: u64,
        what: &str,
        p: [f64; 3],
        q: [f64; 4],
    ) -> Result<Pose, FormatError> {
        pose_from_xyz_xyzw(p, q).map_err(|e| self.invalid(topic, time_ns, format!("{what}: {e}")))
    }

    /// Every `/tf` transform as `(time, child frame id, T_world_child)`, in file order.
    fn decode_tf(&self, c: &mut Collected) -> Result<Vec<(u64, String, Pose)>, FormatError> {
        let mut out = Vec::new();
        for (t, data) in c.remove(TF_TOPIC).unwrap_or_default() {
            let msg: FrameTransforms = self.proto(TF_TOPIC, t, &data)?;
            for tr in msg.transforms {
                // Only drema's own frames are read; other transforms a recorder logs (a ROS tf
                // tree, say) are left alone.
                let ours = ["robot/", "object/", "camera/"]
                    .iter()
                    .any(|p| tr.child_frame_id.starts_with(p));
                if !ours {
                    continue;
                }
                if tr.parent_frame_id != super::WORLD_FRAME {
                    return Err(self.invalid(
                        TF_TOPIC,
                        t,
                        format!(
                            "transform of {} has parent {:?}; drema gives its frames in {:?}",
                            tr.child_frame_id,
                            tr.parent_frame_id,
                            super::WORLD_FRAME
                        ),
                    ));
                }
                let v = tr.translation.unwrap_or_default();
                let q = tr.rotation.ok_or_else(|| {
                    self.invalid(
                        TF_TOPIC,
                        t,
                        format!("transform of {} has no rotation", tr.child_frame_id),
                    )
                })?;
                let pose = self.pose(
                    TF_TOPIC,
                    t,
                    &format!("transform of {}", tr.child_frame_id),
                    [v.x, v.y, v.z],
                    [q.x, q.y, q.z, q.w],
                )?;
                out.push((t, tr.child_frame_id, pose));
            }
        }
        Ok(out)
    }

    fn decode_keyframes(&self, c: &mut Collected) -> Result<Vec<Keyframe>, FormatError> {
        let mut objects_at: BTreeMap<u64, ObjectStates> = BTreeMap::new();
        for (t, data) in c.remove(OBJECTS_TOPIC).unwrap_or_default() {
            let record: ObjectStatesRecord = self.json(OBJECTS_TOPIC, t, &data)?;
            let mut objects = ObjectStates::new();
            for (name, p) in record.objects {
                let pose = self.pose(
                    OBJECTS_TOPIC,
                    t,
                    &format!("object {name}"),
                    p.position,
                    p.orientation,
                )?;
                objects.insert(name, pose);
            }
            objects_at.insert(t, objects);
        }
        let mut keyframes = Vec::new();
        for (t, data) in c.remove(KEYFRAME_TOPIC).unwrap_or_default() {
            let record: KeyframeRecord = self.json(KEYFRAME_TOPIC, t, &data)?;
            let t_world_tcp = self.pose(
                KEYFRAME_TOPIC,
                t,
                "ee_pose",
                record.ee_pose.position,
                record.ee_pose.orientation,
            )?;
            let objects = objects_at.get(&t).cloned().ok_or_else(|| {
                self.invalid(
                    KEYFRAME_TOPIC,
                    t,
                    format!(
                        "keyframe {} has no {OBJECTS_TOPIC} message at the same log time",
                        record.index
                    ),
                )
            })?;
            keyframes.push(Keyframe {
                index: record.index,
                time_ns: t,
                action: KeyframeAction {
                    t_world_tcp,
                    gripper_open: record.gripper_open,
                    ignore_collisions: record.ignore_collisions,
                },
                objects,
            });
        }
        keyframes.sort_by_key(|k| (k.index, k.time_ns));
        for pair in keyframes.windows(2) {
            if pair[0].index == pair[1].index {
                return Err(self.invalid(
                    KEYFRAME_TOPIC,
                    pair[1].time_ns,
                    format!("keyframe index {} appears twice", pair[1].index),
                ));
            }
        }
        Ok(keyframes)
    }

    fn decode_steps(
        &self,
        c: &mut Collected,
        tf: &[(u64, String, Pose)],
    ) -> Result<Vec<Step>, FormatError> {
        let mut steps = Vec::new();
        for (t, data) in c.remove(JOINT_STATES_TOPIC).unwrap_or_default() {
            let msg: JointStates = self.proto(JOINT_STATES_TOPIC, t, &data)?;
            let mut joints = JointState::default();
            let has_velocity =
                msg.joints.iter().all(|j| j.velocity.is_some()) && !msg.joints.is_empty();
            let has_effort =
                msg.joints.iter().all(|j| j.effort.is_some()) && !msg.joints.is_empty();
            for j in msg.joints {
                let position = j.position.ok_or_else(|| {
                    self.invalid(
                        JOINT_STATES_TOPIC,
                        t,
                        format!("joint {} has no position", j.name),
                    )
                })?;
                if !position.is_finite() {
                    return Err(self.invalid(
                        JOINT_STATES_TOPIC,
                        t,
                        format!("joint {} position is not finite", j.name),
                    ));
                }
                joints.names.push(j.name);
                joints.positions.push(position);
                if has_velocity {
                    joints.velocities.extend(j.velocity);
                }
                if has_effort {
                    joints.efforts.extend(j.effort);
                }
            }
            let mut links = BTreeMap::new();
            let mut objects = ObjectStates::new();
            for (_, child, pose) in tf.iter().filter(|(time, _, _)| *time == t) {
                if let Some(link) = child.strip_prefix("robot/") {
                    links.insert(link.to_string(), *pose);
                } else if let Some(object) = child.strip_prefix("object/") {
                    objects.insert(object.to_string(), *pose);
                }
            }
            steps.push(Step {
                time_ns: t,
                joints,
                links,
                objects,
            });
        }
        steps.sort_by_key(|s| s.time_ns);
        Ok(steps)
    }

    fn decode_camera(
        &self,
        c: &mut Collected,
        tf: &[(u64, String, Pose)],
        name: &str,
    ) -> Result<Vec<CameraObservation>, FormatError> {
        let frame_id = camera_frame_id(name);
        let mut poses: Vec<(u64, Pose)> = tf
            .iter()
            .filter(|(_, child, _)| *child == frame_id)
            .map(|(t, _, p)| (*t, *p))
            .collect();
        poses.sort_by_key(|p| p.0);

        let calib_topic = camera_topic(name, CameraStream::Calibration);
        let mut calibrations = Vec::new();
        for (t, data) in c.remove(&calib_topic).unwrap_or_default() {
            let msg: CameraCalibration = self.proto(&calib_topic, t, &data)?;
            calibrations.push((t, self.intrinsics(&calib_topic, t, &msg)?));
        }
        calibrations.sort_by_key(|c| c.0);

        #[derive(Default)]
        struct Images {
            rgb: Option<RgbImage>,
            depth: Option<DepthImage>,
            mask: Option<MaskImage>,
        }
        let mut by_time: BTreeMap<u64, Images> = BTreeMap::new();
        for stream in [CameraStream::Image, CameraStream::Depth, CameraStream::Mask] {
            let topic = camera_topic(name, stream);
            let schema = self.topics.get(&topic).map(|i| i.schema_name.clone());
            for (t, data) in c.remove(&topic).unwrap_or_default() {
                let image = decode_image(stream, schema.as_deref(), &data)
                    .map_err(|e| self.invalid(&topic, t, e))?;
                let slot = by_time.entry(t).or_default();
                let duplicate = match image {
                    Decoded::Rgb(i) => slot.rgb.replace(i).is_some(),
                    Decoded::Depth(i) => slot.depth.replace(i).is_some(),
                    Decoded::Mask(i) => slot.mask.replace(i).is_some(),
                };
                if duplicate {
                    return Err(self.invalid(&topic, t, "two images at the same log time"));
                }
            }
        }

        let latest =
            |list: &[(u64, Pose)], t: u64| list.iter().rev().find(|(pt, _)| *pt <= t).map(|p| p.1);
        let mut out = Vec::new();
        for (t, images) in by_time {
            let t_world_camera = latest(&poses, t).ok_or_else(|| {
                self.invalid(
                    TF_TOPIC,
                    t,
                    format!("no pose of {frame_id} at or before this image"),
                )
            })?;
            let (intrinsics, width, height) = calibrations
                .iter()
                .rev()
                .find(|(ct, _)| *ct <= t)
                .map(|c| c.1)
                .ok_or_else(|| {
                    self.invalid(&calib_topic, t, "no calibration at or before this image")
                })?;
            let sizes = [
                images
                    .rgb
                    .as_ref()
                    .map(|i| ("image", i.width(), i.height())),
                images
                    .depth
                    .as_ref()
                    .map(|i| ("depth", i.width(), i.height())),
                images
                    .mask
                    .as_ref()
                    .map(|i| ("mask", i.width(), i.height())),
            ];
            if let Some((stream, w, h)) = sizes
                .into_iter()
                .flatten()
                .find(|s| (s.1, s.2) != (width, height))
            {
                return Err(self.invalid(
                    &format!("/camera/{name}/{stream}"),
                    t,
                    format!("image is {w}×{h} but the calibration says {width}×{height}"),
                ));
            }
            out.push(CameraObservation {
                time_ns: t,
                camera: CameraFrame {
                    name: name.to_string(),
                    t_world_camera,
                    intrinsics,
                    width,
                    height,
                },
                rgb: images.rgb,
                depth: images.depth,
                mask: images.mask,
            });
        }
        Ok(out)
    }

    fn intrinsics(
        &self,
        topic: &str,
        t: u64,
        msg: &CameraCalibration,
    ) -> Result<(PinholeIntrinsics, u32, u32), FormatError> {
        if msg.k.len() != 9 {
            return Err(self.invalid(
                topic,
                t,
                format!("K has {} entries, expected 9", msg.k.len()),
            ));
        }
        if msg.k[0] == 0.0 {
            return Err(self.invalid(topic, t, "K[0] = 0 marks an uncalibrated camera"));
        }
        let distortion = Distortion::from_ros(&msg.distortion_model, &msg.d)
            .map_err(|e| self.invalid(topic, t, e))?;
        let k = PinholeIntrinsics {
            fx: msg.k[0],
            fy: msg.k[4],
            cx: msg.k[2],
            cy: msg.k[5],
            distortion,
        };
        k.validate().map_err(|e| self.invalid(topic, t, e))?;
        if msg.width == 0 || msg.height == 0 {
            return Err(self.invalid(topic, t, "image size is zero"));
        }
        Ok((k, msg.width, msg.height))
    }
}

fn camera_names(topics: &BTreeMap<String, TopicInfo>) -> Vec<String> {
    let mut names: Vec<String> = topics
        .keys()
        .filter_map(|t| parse_camera_topic(t))
        .filter(|(_, s)| *s != CameraStream::Calibration)
        .map(|(n, _)| n.to_string())
        .collect();
    names.dedup();
    names
}

fn parse_metadata(
    path: &Path,
    map: &BTreeMap<String, String>,
) -> Result<EpisodeMetadata, FormatError> {
    let bad = |key: &str, problem: String| FormatError::InvalidMetadata {
        path: path.to_path_buf(),
        key: key.to_string(),
        problem,
    };
    let get = |key: &str| map.get(key).ok_or_else(|| bad(key, "missing".into()));
    let version_text = get("format_version")?;
    let version: FormatVersion = version_text.parse().map_err(|e| bad("format_version", e))?;
    if version.major != FORMAT_VERSION.major {
        return Err(FormatError::UnsupportedVersion {
            path: path.to_path_buf(),
            found: version_text.clone(),
        });
    }
    let variation = get("variation")?
        .parse()
        .map_err(|e| bad("variation", format!("not a non-negative integer: {e}")))?;
    let transform = map
        .get("transform")
        .map(|s| serde_json::from_str::<EquivariantTransform>(s))
        .transpose()
        .map_err(|e| bad("transform", e.to_string()))?;
    let verification_error = map
        .get("verification_error")
        .map(|s| s.parse::<f64>())
        .transpose()
        .map_err(|e| bad("verification_error", e.to_string()))?;
    let kind = match map.get("kind").map(String::as_str) {
        None | Some("episode") => EpisodeKind::Episode,
        Some("scan") => EpisodeKind::Scan,
        Some(other) => {
            return Err(bad(
                "kind",
                format!("{other:?} is neither \"episode\" nor \"scan\""),
            ));
        }
    };
    let mask_labels = map
        .get("mask_labels")
        .map(|s| serde_json::from_str::<BTreeMap<u16, String>>(s))
        .transpose()
        .map_err(|e| bad("mask_labels", e.to_string()))?
        .unwrap_or_default();
    let keyframe_reasons = map
        .get("keyframe_reasons")
        .map(|s| serde_json::from_str::<Vec<String>>(s))
        .transpose()
        .map_err(|e| bad("keyframe_reasons", e.to_string()))?
        .unwrap_or_default();
    Ok(EpisodeMetadata {
        kind,
        mask_labels,
        keyframe_reasons,
        task: get("task")?.clone(),
        instruction: map.get("instruction").cloned().unwrap_or_default(),
        variation,
        source_demo: map.get("source_demo").cloned(),
        transform,
        verification_error,
        drema_version: map.get("drema_version").cloned().unwrap_or_default(),
        format_version: version,
    })
}

fn check_schema(path: &Path, info: &TopicInfo) -> Result<(), FormatError> {
    let proto = |names: &[&str]| -> (Vec<String>, &'static str, &'static str) {
        (
            names.iter().map(|n| format!("foxglove.{n}")).collect(),
            "protobuf",
            "protobuf",
        )
    };
    let (names, schema_encoding, message_encoding) = match info.topic.as_str() {
        TF_TOPIC => proto(&["FrameTransforms"]),
        JOINT_STATES_TOPIC => proto(&["JointStates"]),
        KEYFRAME_TOPIC => (vec![KEYFRAME_SCHEMA.to_string()], "jsonschema", "json"),
        OBJECTS_TOPIC => (vec![OBJECT_STATES_SCHEMA.to_string()], "jsonschema", "json"),
        topic => match parse_camera_topic(topic) {
            Some((_, CameraStream::Calibration)) => proto(&["CameraCalibration"]),
            Some(_) => proto(&["RawImage", "CompressedImage"]),
            None => return Ok(()),
        },
    };
    if names.contains(&info.schema_name)
        && info.schema_encoding == schema_encoding
        && info.message_encoding == message_encoding
    {
        return Ok(());
    }
    Err(FormatError::WrongSchema {
        path: path.to_path_buf(),
        topic: info.topic.clone(),
        expected: format!(
            "{} ({schema_encoding} schema, {message_encoding} messages)",
            names.join(" or ")
        ),
        found: format!(
            "{} ({} schema, {} messages)",
            info.schema_name, info.schema_encoding, info.message_encoding
        ),
    })
}

enum Decoded {
    Rgb(RgbImage),
    Depth(DepthImage),
    Mask(MaskImage),
}

/// Decodes one image message into drema's image types, converting the encodings other
/// recorders use (bgr8/rgba8/mono8 colour, 16UC1 millimetre depth, PNG) on the way in.
fn decode_image(
    stream: CameraStream,
    schema: Option<&str>,
    data: &[u8],
) -> Result<Decoded, String> {
    let (width, height, encoding, pixels): (u32, u32, String, Vec<u8>) = match schema {
        Some("foxglove.CompressedImage") => {
            let msg = CompressedImage::decode(data)
                .map_err(|e| format!("protobuf decode failed: {e}"))?;
            if msg.format != "png" {
                return Err(format!(
                    "compressed format {:?} is not supported (drema reads png)",
                    msg.format
                ));
            }
            decode_png(&msg.data)?
        }
        _ => {
            let msg = RawImage::decode(data).map_err(|e| format!("protobuf decode failed: {e}"))?;
            let bpp = match msg.encoding.as_str() {
                "rgb8" | "bgr8" => 3,
                "rgba8" | "bgra8" | "32FC1" => 4,
                "mono8" | "8UC1" => 1,
                "16UC1" | "mono16" => 2,
                other => return Err(format!("raw encoding {other:?} is not supported")),
            };
            let row = msg.width as usize * bpp;
            let step = msg.step as usize;
            if step < row || msg.data.len() < step * msg.height as usize {
                return Err(format!(
                    "{}×{} {} needs step ≥ {row} and {} bytes; got step {step} and {} bytes",
                    msg.width,
                    msg.height,
                    msg.encoding,
                    row * msg.height as usize,
                    msg.data.len()
                ));
            }
            let mut packed = Vec::with_capacity(row * msg.height as usize);
            for y in 0..msg.height as usize {
                packed.extend_from_slice(&msg.data[y * step..y * step + row]);
            }
            (msg.width, msg.height, msg.encoding, packed)
        }
    };
    let size_err = |e: crate::image::ImageSizeError| e.to_string();
    let u16s = |b: &[u8]| {
        b.chunks_exact(2)
            .map(|c| u16::from_le_bytes([c[0], c[1]]))
            .collect::<Vec<_>>()
    };
    // Colour encodings: samples per pixel and where R, G, B sit in each pixel.
    let colour = match encoding.as_str() {
        "rgb8" => Some((3, [0, 1, 2])),
        "bgr8" => Some((3, [2, 1, 0])),
        "rgba8" => Some((4, [0, 1, 2])),
        "bgra8" => Some((4, [2, 1, 0])),
        "mono8" | "8UC1" => Some((1, [0, 0, 0])),
        _ => None,
    };
    if let (CameraStream::Image, Some((n, [r, g, b]))) = (stream, colour) {
        let rgb = pixels
            .chunks_exact(n)
            .flat_map(|p| [p[r], p[g], p[b]])
            .collect();
        return RgbImage::new(width, height, rgb)
            .map(Decoded::Rgb)
            .map_err(size_err);
    }
    match (stream, encoding.as_str()) {
        (CameraStream::Depth, "32FC1") => {
            let d = pixels
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                .collect();
            DepthImage::new(width, height, d)
                .map(Decoded::Depth)
                .map_err(size_err)
        }
        (CameraStream::Depth, "16UC1" | "mono16") => {
            DepthImage::from_millimetres(width, height, &u16s(&pixels))
                .map(Decoded::Depth)
                .map_err(size_err)
        }
        (CameraStream::Mask, "16UC1" | "mono16") => MaskImage::new(width, height, u16s(&pixels))
            .map(Decoded::Mask)
            .map_err(size_err),
        (CameraStream::Mask, "mono8" | "8UC1") => {
            MaskImage::new(width, height, pixels.iter().map(|&v| v as u16).collect())
                .map(Decoded::Mask)
                .map_err(size_err)
        }
        (stream, encoding) => Err(format!("encoding {encoding} cannot be a {stream:?} image")),
    }
}

/// PNG to packed little-endian pixels with a RawImage-style encoding name.
fn decode_png(data: &[u8]) -> Result<(u32, u32, String, Vec<u8>), String> {
    let mut decoder = png::Decoder::new(std::io::Cursor::new(data));
    decoder.set_transformations(png::Transformations::EXPAND);
    let mut reader = decoder.read_info().map_err(|e| format!("bad PNG: {e}"))?;
    let size = reader.output_buffer_size().ok_or("PNG too large")?;
    let mut buf = vec![0; size];
    let info = reader
        .next_frame(&mut buf)
        .map_err(|e| format!("bad PNG: {e}"))?;
    buf.truncate(info.buffer_size());
    let (w, h) = (info.width, info.height);
    use png::{BitDepth, ColorType};
    Ok(match (info.color_type, info.bit_depth) {
        (ColorType::Rgb, BitDepth::Eight) => (w, h, "rgb8".into(), buf),
        (ColorType::Rgba, BitDepth::Eight) => (w, h, "rgba8".into(), buf),
        (ColorType::Grayscale, BitDepth::Eight) => (w, h, "mono8".into(), buf),
        (ColorType::Grayscale, BitDepth::Sixteen) => {
            // PNG stores 16-bit samples big-endian.
            let le = buf.chunks_exact(2).flat_map(|c| [c[1], c[0]]).collect();
            (w, h, "16UC1".into(), le)
        }
        (c, d) => {
            return Err(format!(
                "PNG colour type {c:?} at {d:?} bits is not supported"
            ));
        }
    })
}
