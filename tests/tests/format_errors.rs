//! Bad input: every damaged or invalid episode gives a typed error naming the file and the
//! problem — never a panic, never a half-written output.

#![allow(clippy::unwrap_used)] // a failed unwrap is a failed test

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use drema_core::format::{EpisodeReader, FormatError, WriteOptions, write_episode};
use drema_e2e::reference_episode;
use foxglove::Encode;

fn reference_bytes(dir: &Path) -> (PathBuf, Vec<u8>) {
    let path = dir.join("reference.mcap");
    write_episode(&path, &reference_episode(), &WriteOptions::default()).unwrap();
    let bytes = std::fs::read(&path).unwrap();
    (path, bytes)
}

/// One message of a rebuilt file: topic, schema (name, encoding, data), message encoding, time,
/// payload.
struct Msg {
    topic: String,
    schema: (String, String, Vec<u8>),
    encoding: String,
    log_time: u64,
    data: Vec<u8>,
}

/// Re-writes `bytes` message by message, letting the test edit the metadata and each message.
fn rebuild(
    bytes: &[u8],
    edit_metadata: impl Fn(&mut BTreeMap<String, String>) -> bool,
    mut edit: impl FnMut(&mut Msg) -> bool,
) -> Vec<u8> {
    let mut cursor = std::io::Cursor::new(Vec::new());
    let mut out = mcap::Writer::new(&mut cursor).unwrap();
    for record in mcap::read::LinearReader::new(bytes).unwrap() {
        if let mcap::records::Record::Metadata(mut m) = record.unwrap() {
            if edit_metadata(&mut m.metadata) {
                out.write_metadata(&m).unwrap();
            }
        }
    }
    let mut ids = BTreeMap::new();
    for m in mcap::MessageStream::new(bytes).unwrap() {
        let m = m.unwrap();
        let s = m.channel.schema.as_ref().unwrap();
        let mut msg = Msg {
            topic: m.channel.topic.clone(),
            schema: (s.name.clone(), s.encoding.clone(), s.data.to_vec()),
            encoding: m.channel.message_encoding.clone(),
            log_time: m.log_time,
            data: m.data.to_vec(),
        };
        if !edit(&mut msg) {
            continue;
        }
        let key = (msg.topic.clone(), msg.schema.0.clone());
        let id = *ids.entry(key).or_insert_with(|| {
            let sid = out
                .add_schema(&msg.schema.0, &msg.schema.1, &msg.schema.2)
                .unwrap();
            out.add_channel(sid, &msg.topic, &msg.encoding, &BTreeMap::new())
                .unwrap()
        });
        let header = mcap::records::MessageHeader {
            channel_id: id,
            sequence: 0,
            log_time: msg.log_time,
            publish_time: msg.log_time,
        };
        out.write_to_known_channel(&header, &msg.data).unwrap();
    }
    out.finish().unwrap();
    drop(out);
    cursor.into_inner()
}

fn open_and_read(path: &Path, bytes: Vec<u8>) -> Result<(), FormatError> {
    EpisodeReader::from_bytes(path, bytes)?
        .read_episode()
        .map(|_| ())
}

fn message_of(e: &FormatError) -> String {
    let s = e.to_string();
    assert!(s.contains("bad.mcap"), "error does not name the file: {s}");
    s
}

#[test]
fn truncated_file() {
    let dir = tempfile::tempdir().unwrap();
    let (_, bytes) = reference_bytes(dir.path());
    let path = dir.path().join("bad.mcap");
    for keep in [
        0,
        7,
        8,
        100,
        bytes.len() / 2,
        bytes.len() - 9,
        bytes.len() - 1,
    ] {
        let err = open_and_read(&path, bytes[..keep].to_vec()).unwrap_err();
        assert!(
            matches!(err, FormatError::Container { .. }),
            "cut at {keep}: {err:?}"
        );
        message_of(&err);
    }
    // The same through the file system, as a user meets it.
    std::fs::write(&path, &bytes[..bytes.len() / 3]).unwrap();
    let err = EpisodeReader::open(&path).unwrap_err();
    assert!(message_of(&err).contains("not a readable MCAP file"));
}

#[test]
fn flipped_bytes_in_a_chunk() {
    let dir = tempfile::tempdir().unwrap();
    let (_, bytes) = reference_bytes(dir.path());
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    assert!(!summary.chunk_indexes.is_empty());
    let path = dir.path().join("bad.mcap");
    for chunk in &summary.chunk_indexes {
        let data_start = chunk.compressed_data_offset().unwrap() as usize;
        for offset in [
            0,
            chunk.compressed_size as usize / 2,
            chunk.compressed_size as usize - 1,
        ] {
            let mut damaged = bytes.clone();
            damaged[data_start + offset] ^= 0x5a;
            let err = open_and_read(&path, damaged).unwrap_err();
            assert!(matches!(err, FormatError::Container { .. }), "{err:?}");
            message_of(&err);
        }
    }
}

#[test]
fn wrong_schema_on_a_known_topic() {
    let dir = tempfile::tempdir().unwrap();
    let (_, bytes) = reference_bytes(dir.path());
    let schema = foxglove::messages::PoseInFrame::get_schema().unwrap();
    let damaged = rebuild(
        &bytes,
        |_| true,
        |m| {
            if m.topic == "/tf" {
                m.schema = (
                    schema.name.clone(),
                    schema.encoding.clone(),
                    schema.data.to_vec(),
                );
            }
            true
        },
    );
    let err = open_and_read(&dir.path().join("bad.mcap"), damaged).unwrap_err();
    assert!(
        matches!(&err, FormatError::WrongSchema { topic, .. } if topic == "/tf"),
        "{err:?}"
    );
    let text = message_of(&err);
    assert!(
        text.contains("foxglove.PoseInFrame") && text.contains("foxglove.FrameTransforms"),
        "{text}"
    );
    // A JSON record with a protobuf encoding is just as wrong.
    let damaged = rebuild(
        &bytes,
        |_| true,
        |m| {
            if m.topic == "/drema/keyframe" {
                m.encoding = "protobuf".into();
            }
            true
        },
    );
    let err = open_and_read(&dir.path().join("bad.mcap"), damaged).unwrap_err();
    assert!(
        matches!(&err, FormatError::WrongSchema { topic, .. } if topic == "/drema/keyframe"),
        "{err:?}"
    );
}

#[test]
fn missing_required_topic() {
    let dir = tempfile::tempdir().unwrap();
    let (_, bytes) = reference_bytes(dir.path());
    for topic in [
        "/drema/keyframe",
        "/drema/objects",
        "/camera/front/calibration",
        "/tf",
    ] {
        let damaged = rebuild(&bytes, |_| true, |m| m.topic != topic);
        let err = open_and_read(&dir.path().join("bad.mcap"), damaged).unwrap_err();
        assert!(
            matches!(&err, FormatError::MissingTopic { topic: t, .. } if t == topic),
            "{topic}: {err:?}"
        );
        message_of(&err);
    }
    // No metadata record at all: not a drema episode.
    let no_metadata = rebuild(&bytes, |_| false, |_| true);
    let err = open_and_read(&dir.path().join("bad.mcap"), no_metadata).unwrap_err();
    assert!(
        matches!(err, FormatError::MissingMetadata { .. }),
        "{err:?}"
    );
}

#[test]
fn nan_in_a_pose() {
    use foxglove::messages::{FrameTransform, FrameTransforms, Quaternion, Vector3};
    let dir = tempfile::tempdir().unwrap();
    let (_, bytes) = reference_bytes(dir.path());
    let path = dir.path().join("bad.mcap");
    // NaN in a /tf translation.
    let mut first = true;
    let damaged = rebuild(
        &bytes,
        |_| true,
        |m| {
            if m.topic == "/tf" && std::mem::take(&mut first) {
                let msg = FrameTransforms {
                    transforms: vec![FrameTransform {
                        timestamp: None,
                        parent_frame_id: "world".into(),
                        child_frame_id: "object/red_block".into(),
                        translation: Some(Vector3 {
                            x: f64::NAN,
                            y: 0.0,
                            z: 0.0,
                        }),
                        rotation: Some(Quaternion {
                            x: 0.0,
                            y: 0.0,
                            z: 0.0,
                            w: 1.0,
                        }),
                    }],
                };
                m.data.clear();
                msg.encode(&mut m.data).unwrap();
            }
            true
        },
    );
    let err = open_and_read(&path, damaged).unwrap_err();
    let text = message_of(&err);
    assert!(
        matches!(err, FormatError::InvalidMessage { .. }) && text.contains("non-finite"),
        "{text}"
    );
    // NaN (and a zero quaternion) in a keyframe's JSON.
    for bad_pose in [
        r#""position":[NaN,0,0],"orientation":[0,0,0,1]"#,
        r#""position":[0.5,0,0],"orientation":[0,0,0,0]"#,
    ] {
        let damaged = rebuild(
            &bytes,
            |_| true,
            |m| {
                if m.topic == "/drema/keyframe" {
                    let text = String::from_utf8(m.data.clone()).unwrap();
                    let start = text.find("\"position\"").unwrap();
                    let end = text.find("]},").unwrap() + 1;
                    m.data = format!("{}{}{}", &text[..start], bad_pose, &text[end..]).into_bytes();
                }
                true
            },
        );
        let err = open_and_read(&path, damaged).unwrap_err();
        assert!(
            matches!(&err, FormatError::InvalidMessage { topic, .. } if topic == "/drema/keyframe"),
            "{err:?}"
        );
        message_of(&err);
    }
    // The writer refuses a NaN pose and leaves no file behind.
    let mut episode = reference_episode();
    episode.keyframes[1].action.t_world_tcp.translation.vector.x = f64::NAN;
    let out = dir.path().join("bad.mcap");
    std::fs::remove_file(&out).ok();
    let err = write_episode(&out, &episode, &WriteOptions::default()).unwrap_err();
    assert!(matches!(err, FormatError::InvalidEpisode { .. }), "{err:?}");
    message_of(&err);
    assert!(!out.exists());
    assert_eq!(
        std::fs::read_dir(dir.path()).unwrap().count(),
        1,
        "only reference.mcap remains"
    );
}

#[test]
fn unknown_format_version() {
    let dir = tempfile::tempdir().unwrap();
    let (_, bytes) = reference_bytes(dir.path());
    let path = dir.path().join("bad.mcap");
    let v2 = rebuild(
        &bytes,
        |m| {
            m.insert("format_version".into(), "2.0".into());
            true
        },
        |_| true,
    );
    let err = open_and_read(&path, v2).unwrap_err();
    assert!(
        matches!(&err, FormatError::UnsupportedVersion { found, .. } if found == "2.0"),
        "{err:?}"
    );
    assert!(message_of(&err).contains("2.0"));
    // A newer minor version of the same major is read.
    let v1_7 = rebuild(
        &bytes,
        |m| {
            m.insert("format_version".into(), "1.7".into());
            true
        },
        |_| true,
    );
    assert!(open_and_read(&path, v1_7).is_ok());
    let garbage = rebuild(
        &bytes,
        |m| {
            m.insert("format_version".into(), "one".into());
            true
        },
        |_| true,
    );
    assert!(matches!(
        open_and_read(&path, garbage),
        Err(FormatError::InvalidMetadata { .. })
    ));
}

#[test]
fn not_an_mcap_file_and_missing_file() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("bad.mcap");
    let err = open_and_read(&path, b"this is a text file, not a recording\n".to_vec()).unwrap_err();
    assert!(matches!(err, FormatError::Container { .. }));
    message_of(&err);
    let err = EpisodeReader::open(&path).unwrap_err();
    assert!(matches!(err, FormatError::Io { .. }) && message_of(&err).contains("No such file"));
}

#[test]
fn no_damage_panics() {
    // Flip one byte at a time across the whole file, and cut it at many lengths: each must be
    // a clean read or a typed error.
    let dir = tempfile::tempdir().unwrap();
    let (_, bytes) = reference_bytes(dir.path());
    let path = dir.path().join("bad.mcap");
    let mut errors = 0;
    for i in (0..bytes.len()).step_by(13) {
        let mut damaged = bytes.clone();
        damaged[i] = damaged[i].wrapping_add(0x81);
        let result = std::panic::catch_unwind(|| open_and_read(&path, damaged));
        match result {
            Ok(Err(_)) => errors += 1,
            Ok(Ok(())) => {}
            Err(_) => panic!("a flipped byte at offset {i} made the reader panic"),
        }
    }
    for keep in (0..bytes.len()).step_by(97) {
        let r = std::panic::catch_unwind(|| open_and_read(&path, bytes[..keep].to_vec()));
        assert!(matches!(r, Ok(Err(_))), "cut at {keep}: {r:?}");
    }
    assert!(errors > 0);
}
