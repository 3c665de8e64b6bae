//! Writing one episode to MCAP: validate first, write to a temporary file beside the target,
//! rename on success, so a failed write never leaves a half-written episode behind.

use std::borrow::Cow;
use std::collections::{BTreeMap, HashMap};
use std::io::{BufWriter, Seek, Write};
use std::path::Path;

use foxglove::Encode;
use foxglove::messages::{
    CameraCalibration, FrameTransform, FrameTransforms, JointState as FoxJointState, JointStates,
    Quaternion, RawImage, Timestamp, Vector3,
};

use super::records::{KeyframeRecord, ObjectStatesRecord, json_schema_of};
use super::{
    CameraStream, DESCRIPTION_ATTACHMENT, FORMAT_VERSION, FormatError, JOINT_STATES_TOPIC,
    KEYFRAME_SCHEMA, KEYFRAME_TOPIC, METADATA_NAME, OBJECT_STATES_SCHEMA, OBJECTS_TOPIC, TF_TOPIC,
    URDF_ATTACHMENT, WORLD_FRAME, camera_frame_id, camera_topic, link_frame_id, object_frame_id,
};
use crate::camera::CameraFrame;
use crate::episode::Episode;
use crate::geometry::{Pose, PoseRecord, position, xyzw};

/// Options of [`write_episode`]; the defaults suit episodes of a few MB.
#[derive(Debug, Clone)]
pub struct WriteOptions {
    /// Target uncompressed chunk size in bytes (MCAP's default is 768 KiB).
    pub chunk_size: u64,
    /// zstd level (1 fast … 19 small); 3 is zstd's own default.
    pub zstd_level: u32,
}

impl Default for WriteOptions {
    fn default() -> Self {
        Self {
            chunk_size: 768 * 1024,
            zstd_level: 3,
        }
    }
}

/// Writes `episode` to `path` atomically (temporary file in the same folder, then rename).
/// The episode is validated first: every pose finite, images the size of their camera, camera
/// names without `/`. On error nothing is left at `path`.
pub fn write_episode(
    path: &Path,
    episode: &Episode,
    options: &WriteOptions,
) -> Result<(), FormatError> {
    let io = |source| FormatError::Io {
        path: path.to_path_buf(),
        source,
    };
    validate(path, episode)?;
    let dir = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    };
    let mut builder = tempfile::Builder::new();
    builder.prefix(".drema-episode-").suffix(".mcap.tmp");
    // tempfile creates 0600 files; an episode is an ordinary output file.
    #[cfg(unix)]
    builder.permissions(std::os::unix::fs::PermissionsExt::from_mode(0o644));
    let tmp = builder.tempfile_in(dir).map_err(io)?;
    let mut out = BufWriter::new(tmp);
    write_episode_to(&mut out, episode, options).map_err(|e| match e {
        FormatError::Container { source, .. } => FormatError::container(path, source),
        other => other,
    })?;
    let tmp = out.into_inner().map_err(|e| io(e.into_error()))?;
    tmp.as_file().sync_all().map_err(io)?;
    tmp.persist(path).map_err(|e| io(e.error))?;
    Ok(())
}

/// Writes `episode` as MCAP into any seekable writer (no validation beyond encoding; prefer
/// [`write_episode`] for files).
pub fn write_episode_to<W: Write + Seek>(
    w: W,
    episode: &Episode,
    options: &WriteOptions,
) -> Result<(), FormatError> {
    let here = Path::new("<stream>");
    let mcap_err = |e| FormatError::container(here, e);
    let mut writer = mcap::WriteOptions::new()
        .compression(Some(mcap::Compression::Zstd))
        .compression_level(options.zstd_level)
        .chunk_size(Some(options.chunk_size))
        .profile("")
        .library(format!("drema {}", crate::VERSION))
        .create(w)
        .map_err(mcap_err)?;

    writer
        .write_metadata(&mcap::records::Metadata {
            name: METADATA_NAME.to_string(),
            metadata: metadata_map(episode),
        })
        .map_err(mcap_err)?;
    if let Some(urdf) = &episode.robot_urdf {
        writer
            .attach(&mcap::Attachment {
                log_time: 0,
                create_time: 0,
                name: URDF_ATTACHMENT.to_string(),
                media_type: "application/xml".to_string(),
                data: Cow::Borrowed(urdf.as_bytes()),
            })
            .map_err(mcap_err)?;
    }
    if let Some(description) = &episode.robot_description {
        writer
            .attach(&mcap::Attachment {
                log_time: 0,
                create_time: 0,
                name: DESCRIPTION_ATTACHMENT.to_string(),
                media_type: "application/toml".to_string(),
                data: Cow::Borrowed(description.as_bytes()),
            })
            .map_err(mcap_err)?;
    }

    let mut messages = Messages::default();
    for step in &episode.steps {
        let transforms =
            step.links
                .iter()
                .map(|(link, pose)| frame_transform(step.time_ns, &link_frame_id(link), pose))
                .chain(step.objects.iter().map(|(name, pose)| {
                    frame_transform(step.time_ns, &object_frame_id(name), pose)
                }))
                .collect::<Vec<_>>();
        if !transforms.is_empty() {
            messages.push_proto(TF_TOPIC, step.time_ns, &FrameTransforms { transforms });
        }
        let j = &step.joints;
        let joints = JointStates {
            timestamp: Some(timestamp(step.time_ns)),
            joints: j
                .names
                .iter()
                .enumerate()
                .map(|(i, name)| FoxJointState {
                    name: name.clone(),
                    position: j.positions.get(i).copied(),
                    velocity: j.velocities.get(i).copied(),
                    acceleration: None,
                    effort: j.efforts.get(i).copied(),
                })
                .collect(),
        };
        messages.push_proto(JOINT_STATES_TOPIC, step.time_ns, &joints);
    }
    for k in &episode.keyframes {
        let record = KeyframeRecord {
            index: k.index,
            ee_pose: PoseRecord::from_pose(&k.action.t_world_tcp),
            gripper_open: k.action.gripper_open,
            ignore_collisions: k.action.ignore_collisions,
        };
        messages.push_json::<KeyframeRecord>(KEYFRAME_TOPIC, KEYFRAME_SCHEMA, k.time_ns, &record);
        let objects = ObjectStatesRecord {
            objects: k
                .objects
                .iter()
                .map(|(n, p)| (n.clone(), PoseRecord::from_pose(p)))
                .collect(),
        };
        messages.push_json::<ObjectStatesRecord>(
            OBJECTS_TOPIC,
            OBJECT_STATES_SCHEMA,
            k.time_ns,
            &objects,
        );
    }
    for (name, observations) in &episode.observations {
        let frame_id = camera_frame_id(name);
        let mut last_calibration: Option<CameraCalibration> = None;
        for o in observations {
            let t = o.time_ns;
            messages.push_proto(
                TF_TOPIC,
                t,
                &FrameTransforms {
                    transforms: vec![frame_transform(t, &frame_id, &o.camera.t_world_camera)],
                },
            );
            let mut calibration = calibration(&o.camera, &frame_id);
            let unchanged = last_calibration.as_ref().is_some_and(|c| {
                let mut c = c.clone();
                c.timestamp = None;
                c == calibration
            });
            if !unchanged {
                last_calibration = Some(calibration.clone());
                calibration.timestamp = Some(timestamp(t));
                messages.push_proto(
                    &camera_topic(name, CameraStream::Calibration),
                    t,
                    &calibration,
                );
            }
            let raw = |encoding: &str, bytes_per_pixel: u32, data: Vec<u8>| RawImage {
                timestamp: Some(timestamp(t)),
                frame_id: frame_id.clone(),
                width: o.camera.width,
                height: o.camera.height,
                encoding: encoding.to_string(),
                step: o.camera.width * bytes_per_pixel,
                data: data.into(),
            };
            if let Some(rgb) = &o.rgb {
                let msg = raw("rgb8", 3, rgb.data().to_vec());
                messages.push_proto(&camera_topic(name, CameraStream::Image), t, &msg);
            }
            if let Some(depth) = &o.depth {
                let bytes = depth.data().iter().flat_map(|d| d.to_le_bytes()).collect();
                messages.push_proto(
                    &camera_topic(name, CameraStream::Depth),
                    t,
                    &raw("32FC1", 4, bytes),
                );
            }
            if let Some(mask) = &o.mask {
                let bytes = mask.data().iter().flat_map(|d| d.to_le_bytes()).collect();
                messages.push_proto(
                    &camera_topic(name, CameraStream::Mask),
                    t,
                    &raw("16UC1", 2, bytes),
                );
            }
        }
    }

    // Time order (stable: same-time messages keep the order above) keeps chunk time ranges
    // tight, so readers that seek by time read little.
    messages.list.sort_by_key(|m| m.log_time);
    let mut channel_ids: HashMap<&str, u16> = HashMap::new();
    let mut sequence: HashMap<u16, u32> = HashMap::new();
    for m in &messages.list {
        let channel_id = match channel_ids.get(m.topic.as_str()) {
            Some(&id) => id,
            None => {
                let kind = &messages.kinds[&m.topic];
                let schema_id = writer
                    .add_schema(&kind.schema_name, &kind.schema_encoding, &kind.schema_data)
                    .map_err(mcap_err)?;
                let id = writer
                    .add_channel(
                        schema_id,
                        &m.topic,
                        &kind.message_encoding,
                        &BTreeMap::new(),
                    )
                    .map_err(mcap_err)?;
                channel_ids.insert(m.topic.as_str(), id);
                id
            }
        };
        let seq = sequence.entry(channel_id).or_insert(0);
        *seq += 1;
        writer
            .write_to_known_channel(
                &mcap::records::MessageHeader {
                    channel_id,
                    sequence: *seq,
                    log_time: m.log_time,
                    publish_time: m.log_time,
                },
                &m.data,
            )
            .map_err(mcap_err)?;
    }
    writer.finish().map_err(mcap_err)?;
    Ok(())
}

struct ChannelKind {
    schema_name: String,
    schema_encoding: String,
    schema_data: Cow<'static, [u8]>,
    message_encoding: String,
}

struct OutMessage {
    topic: String,
    log_time: u64,
    data: Vec<u8>,
}

#[derive(Default)]
struct Messages {
    list: Vec<OutMessage>,
    kinds: HashMap<String, ChannelKind>,
}

impl Messages {
    fn push_proto<M: Encode>(&mut self, topic: &str, log_time: u64, msg: &M) {
        if !self.kinds.contains_key(topic) {
            let schema = M::get_schema().expect("Foxglove well-known types carry a schema");
            self.kinds.insert(
                topic.to_string(),
                ChannelKind {
                    schema_name: schema.name,
                    schema_encoding: schema.encoding,
                    schema_data: schema.data,
                    message_encoding: M::get_message_encoding(),
                },
            );
        }
        let mut data = Vec::with_capacity(msg.encoded_len().unwrap_or(64));
        msg.encode(&mut data)
            .expect("encoding into a growable Vec cannot run out of space");
        self.list.push(OutMessage {
            topic: topic.to_string(),
            log_time,
            data,
        });
    }

    fn push_json<T: serde::Serialize + schemars::JsonSchema>(
        &mut self,
        topic: &str,
        schema_name: &str,
        log_time: u64,
        record: &T,
    ) {
        self.kinds
            .entry(topic.to_string())
            .or_insert_with(|| ChannelKind {
                schema_name: schema_name.to_string(),
                schema_encoding: "jsonschema".to_string(),
                schema_data: Cow::Owned(json_schema_of::<T>()),
                message_encoding: "json".to_string(),
            });
        let data = serde_json::to_vec(record).expect("drema records serialise (poses validated)");
        self.list.push(OutMessage {
            topic: topic.to_string(),
            log_time,
            data,
        });
    }
}

fn metadata_map(episode: &Episode) -> BTreeMap<String, String> {
    let m = &episode.metadata;
    let mut map = BTreeMap::from([
        ("format_version".to_string(), FORMAT_VERSION.to_string()),
        ("drema_version".to_string(), crate::VERSION.to_string()),
        ("task".to_string(), m.task.clone()),
        ("instruction".to_string(), m.instruction.clone()),
        ("variation".to_string(), m.variation.to_string()),
        (
            "kind".to_string(),
            match m.kind {
                crate::episode::EpisodeKind::Episode => "episode",
                crate::episode::EpisodeKind::Scan => "scan",
            }
            .to_string(),
        ),
    ]);
    if let Some(source) = &m.source_demo {
        map.insert("source_demo".into(), source.clone());
    }
    if let Some(t) = &m.transform {
        map.insert(
            "transform".into(),
            serde_json::to_string(t).expect("a transform serialises"),
        );
    }
    if !m.mask_labels.is_empty() {
        map.insert(
            "mask_labels".into(),
            serde_json::to_string(&m.mask_labels).expect("a label map serialises"),
        );
    }
    if !m.keyframe_reasons.is_empty() {
        map.insert(
            "keyframe_reasons".into(),
            serde_json::to_string(&m.keyframe_reasons).expect("strings serialise"),
        );
    }
    if let Some(e) = m.verification_error {
        map.insert("verification_error".into(), format!("{e:?}"));
    }
    map
}

/// Nanoseconds as a Foxglove timestamp (saturating after the year 2106).
pub(crate) fn timestamp(ns: u64) -> Timestamp {
    let sec = u32::try_from(ns / 1_000_000_000).unwrap_or(u32::MAX);
    Timestamp::new(sec, (ns % 1_000_000_000) as u32)
}

fn frame_transform(time_ns: u64, child: &str, pose: &Pose) -> FrameTransform {
    let [x, y, z] = position(pose);
    let [qx, qy, qz, qw] = xyzw(&pose.rotation);
    FrameTransform {
        timestamp: Some(timestamp(time_ns)),
        parent_frame_id: WORLD_FRAME.to_string(),
        child_frame_id: child.to_string(),
        translation: Some(Vector3 { x, y, z }),
        rotation: Some(Quaternion {
            x: qx,
            y: qy,
            z: qz,
            w: qw,
        }),
    }
}

fn calibration(camera: &CameraFrame, frame_id: &str) -> CameraCalibration {
    let k = &camera.intrinsics;
    let (model, d) = k.distortion.to_ros();
    CameraCalibration {
        timestamp: None,
        frame_id: frame_id.to_string(),
        width: camera.width,
        height: camera.height,
        distortion_model: model.to_string(),
        d,
        k: k.k_matrix().to_vec(),
        r: vec![1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        p: vec![
            k.fx, 0.0, k.cx, 0.0, 0.0, k.fy, k.cy, 0.0, 0.0, 0.0, 1.0, 0.0,
        ],
    }
}

fn pose_is_finite(p: &Pose) -> bool {
    p.translation.vector.iter().all(|v| v.is_finite())
        && p.rotation.coords.iter().all(|v| v.is_finite())
}

fn validate(path: &Path, episode: &Episode) -> Result<(), FormatError> {
    let bad = |problem: String| FormatError::InvalidEpisode {
        path: path.to_path_buf(),
        problem,
    };
    for k in &episode.keyframes {
        if !pose_is_finite(&k.action.t_world_tcp) {
            return Err(bad(format!(
                "keyframe {} has a non-finite TCP pose",
                k.index
            )));
        }
        for (name, pose) in &k.objects {
            if !pose_is_finite(pose) {
                return Err(bad(format!(
                    "keyframe {}: object {name} has a non-finite pose",
                    k.index
                )));
            }
        }
    }
    for s in &episode.steps {
        let j = &s.joints;
        if j.positions.len() != j.names.len()
            || (!j.velocities.is_empty() && j.velocities.len() != j.names.len())
            || (!j.efforts.is_empty() && j.efforts.len() != j.names.len())
        {
            return Err(bad(format!(
                "step at {} ns: joint vectors differ in length from names",
                s.time_ns
            )));
        }
        if let Some((name, _)) = s
            .links
            .iter()
            .chain(&s.objects)
            .find(|(_, p)| !pose_is_finite(p))
        {
            return Err(bad(format!(
                "step at {} ns: {name} has a non-finite pose",
                s.time_ns
            )));
        }
    }
    for (name, observations) in &episode.observations {
        if name.is_empty() || name.contains('/') {
            return Err(bad(format!(
                "camera name {name:?} must be non-empty and contain no '/'"
            )));
        }
        for o in observations {
            let c = &o.camera;
            if c.name != *name {
                return Err(bad(format!(
                    "observation of camera {} filed under {name}",
                    c.name
                )));
            }
            c.intrinsics
                .validate()
                .map_err(|e| bad(format!("camera {name}: {e}")))?;
            if !pose_is_finite(&c.t_world_camera) {
                return Err(bad(format!(
                    "camera {name} at {} ns has a non-finite pose",
                    o.time_ns
                )));
            }
            let sizes = [
                o.rgb.as_ref().map(|i| (i.width(), i.height())),
                o.depth.as_ref().map(|i| (i.width(), i.height())),
                o.mask.as_ref().map(|i| (i.width(), i.height())),
            ];
            if let Some((w, h)) = sizes
                .into_iter()
                .flatten()
                .find(|&s| s != (c.width, c.height))
            {
                return Err(bad(format!(
                    "camera {name} at {} ns: image is {w}×{h} but the camera is {}×{}",
                    o.time_ns, c.width, c.height
                )));
            }
        }
    }
    Ok(())
}
