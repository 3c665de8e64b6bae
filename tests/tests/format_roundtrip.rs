//! The episode format round-trips every value, and partial reads decode only what they name.

#![allow(clippy::unwrap_used)] // a failed unwrap is a failed test

use drema_core::episode::Episode;
use drema_core::format::{EpisodeReader, WriteOptions, write_episode};
use drema_core::geometry::Pose;
use drema_e2e::reference_episode;

fn close(a: &Pose, b: &Pose) -> bool {
    (a.translation.vector - b.translation.vector).norm() < 1e-12
        && a.rotation.angle_to(&b.rotation) < 1e-9
}

fn assert_same(a: &Episode, b: &Episode) {
    let (ma, mb) = (&a.metadata, &b.metadata);
    assert_eq!(
        (&ma.task, &ma.instruction, ma.variation),
        (&mb.task, &mb.instruction, mb.variation)
    );
    assert_eq!(
        (&ma.source_demo, &ma.transform, ma.verification_error),
        (&mb.source_demo, &mb.transform, mb.verification_error)
    );
    assert_eq!(a.robot_urdf, b.robot_urdf);
    assert_eq!(ma.mask_labels, mb.mask_labels);
    assert_eq!(a.keyframes.len(), b.keyframes.len());
    for (x, y) in a.keyframes.iter().zip(&b.keyframes) {
        assert_eq!(
            (
                x.index,
                x.time_ns,
                x.action.gripper_open,
                x.action.ignore_collisions
            ),
            (
                y.index,
                y.time_ns,
                y.action.gripper_open,
                y.action.ignore_collisions
            )
        );
        assert!(close(&x.action.t_world_tcp, &y.action.t_world_tcp));
        assert_eq!(
            x.objects.keys().collect::<Vec<_>>(),
            y.objects.keys().collect::<Vec<_>>()
        );
        assert!(x.objects.iter().all(|(n, p)| close(p, &y.objects[n])));
    }
    assert_eq!(a.steps.len(), b.steps.len());
    for (x, y) in a.steps.iter().zip(&b.steps) {
        assert_eq!((x.time_ns, &x.joints), (y.time_ns, &y.joints));
        assert!(
            x.links.iter().all(|(n, p)| close(p, &y.links[n])) && x.links.len() == y.links.len()
        );
        assert!(
            x.objects.iter().all(|(n, p)| close(p, &y.objects[n]))
                && x.objects.len() == y.objects.len()
        );
    }
    assert_eq!(
        a.observations.keys().collect::<Vec<_>>(),
        b.observations.keys().collect::<Vec<_>>()
    );
    for (name, xs) in &a.observations {
        let ys = &b.observations[name];
        assert_eq!(xs.len(), ys.len());
        for (x, y) in xs.iter().zip(ys) {
            assert_eq!(x.time_ns, y.time_ns);
            assert_eq!(
                (
                    &x.camera.name,
                    x.camera.width,
                    x.camera.height,
                    x.camera.intrinsics
                ),
                (
                    &y.camera.name,
                    y.camera.width,
                    y.camera.height,
                    y.camera.intrinsics
                )
            );
            assert!(close(&x.camera.t_world_camera, &y.camera.t_world_camera));
            assert_eq!((&x.rgb, &x.mask), (&y.rgb, &y.mask));
            // Depth is f32 and stored bit-exactly (NaN-free here, so == is exact).
            assert_eq!(x.depth, y.depth);
        }
    }
}

#[test]
fn every_value_survives_a_round_trip() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("episode.mcap");
    let episode = reference_episode();
    write_episode(&path, &episode, &WriteOptions::default()).unwrap();
    let reader = EpisodeReader::open(&path).unwrap();
    assert_eq!(
        reader.metadata().format_version,
        drema_core::format::FORMAT_VERSION
    );
    assert_eq!(reader.camera_names(), vec!["front", "wrist"]);
    let back = reader.read_episode().unwrap();
    assert_same(&episode, &back);
    // Partial reads give the same values as the full read.
    assert_eq!(
        reader.read_camera("wrist").unwrap(),
        back.observations["wrist"]
    );
    assert_eq!(reader.read_keyframes().unwrap(), back.keyframes);
    assert_eq!(reader.read_steps().unwrap(), back.steps);
    assert!(reader.read_camera("nonexistent").unwrap().is_empty());
    // Nothing but the episode is left in the folder (the temporary file was renamed).
    let names: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(names, vec![std::ffi::OsString::from("episode.mcap")]);
}

#[test]
fn the_writer_is_deterministic() {
    let dir = tempfile::tempdir().unwrap();
    let (a, b) = (dir.path().join("a.mcap"), dir.path().join("b.mcap"));
    write_episode(&a, &reference_episode(), &WriteOptions::default()).unwrap();
    write_episode(&b, &reference_episode(), &WriteOptions::default()).unwrap();
    assert_eq!(std::fs::read(a).unwrap(), std::fs::read(b).unwrap());
}

#[test]
fn reading_one_camera_does_not_decode_the_others() {
    // Write the reference episode, then one whose `front` images are garbage bytes under the
    // right schema: the wrist camera must still read, and front must fail only when asked for.
    use std::collections::BTreeMap;
    let dir = tempfile::tempdir().unwrap();
    let good = dir.path().join("good.mcap");
    write_episode(&good, &reference_episode(), &WriteOptions::default()).unwrap();
    let bytes = std::fs::read(&good).unwrap();
    let bad = dir.path().join("bad.mcap");
    let mut out = mcap::Writer::new(std::io::BufWriter::new(
        std::fs::File::create(&bad).unwrap(),
    ))
    .unwrap();
    let mut ids = BTreeMap::new();
    for record in mcap::read::LinearReader::new(&bytes).unwrap() {
        if let mcap::records::Record::Metadata(m) = record.unwrap() {
            out.write_metadata(&m).unwrap();
        }
    }
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        let id = *ids.entry(m.channel.topic.clone()).or_insert_with(|| {
            let s = m.channel.schema.as_ref().unwrap();
            let sid = out.add_schema(&s.name, &s.encoding, &s.data).unwrap();
            out.add_channel(
                sid,
                &m.channel.topic,
                &m.channel.message_encoding,
                &BTreeMap::new(),
            )
            .unwrap()
        });
        let data: Vec<u8> = if m.channel.topic == "/camera/front/image" {
            vec![0xff; 7]
        } else {
            m.data.to_vec()
        };
        out.write_to_known_channel(
            &mcap::records::MessageHeader {
                channel_id: id,
                sequence: 0,
                log_time: m.log_time,
                publish_time: m.log_time,
            },
            &data,
        )
        .unwrap();
    }
    out.finish().unwrap();
    drop(out);
    let reader = EpisodeReader::open(&bad).unwrap();
    assert_eq!(reader.read_camera("wrist").unwrap().len(), 4);
    assert_eq!(reader.read_keyframes().unwrap().len(), 4);
    assert_eq!(
        reader.read_topic_raw("/camera/front/image").unwrap()[0].1,
        vec![0xff; 7]
    );
    let err = reader.read_camera("front").unwrap_err().to_string();
    assert!(
        err.contains("bad.mcap") && err.contains("/camera/front/image"),
        "{err}"
    );
}
