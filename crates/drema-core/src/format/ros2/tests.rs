//! Unit tests of the ROS 2 importer's pieces.

use crate::geometry::Pose;

use super::decode::*;
use super::keyframes::*;
use super::mapping::*;
use super::messages::*;
use super::tf::*;

/// 0–1 s moving at 0.5 rad/s, rest 1–2 s, moving 2–3 s, rest to 4 s; 10 Hz. Positions and
/// velocities agree.
fn two_moves() -> (Vec<u64>, Vec<Vec<f64>>, Vec<Vec<f64>>) {
    let times: Vec<u64> = (0..=40).map(|i| i * 100_000_000).collect();
    let vel: Vec<Vec<f64>> = times
        .iter()
        .map(|&t| {
            let s = t as f64 * 1e-9;
            vec![if s < 1.0 || (2.0..3.0).contains(&s) {
                0.5
            } else {
                0.0
            }]
        })
        .collect();
    let mut q = 0.0;
    let pos: Vec<Vec<f64>> = vel
        .iter()
        .map(|v| {
            q += v[0] * 0.1;
            vec![q]
        })
        .collect();
    (times, pos, vel)
}

fn indices(k: &[DiscoveredKeyframe]) -> Vec<usize> {
    k.iter().map(|k| k.index).collect()
}

#[test]
fn a_rest_then_a_gripper_change_without_motion_is_one_keyframe() {
    let (times, pos, vel) = two_moves();
    // The gripper closes at 1.5 s, in the middle of the first rest.
    let open: Vec<bool> = times.iter().map(|&t| t < 1_500_000_000).collect();
    let k = discover_keyframes(&times, &pos, &vel, &open, &KeyframeRule::default());
    // The rest 1.0–1.9 s and the grasp at 1.5 s are one keyframe, where the arm moves on;
    // the rest from 3.0 s is the end at 4.0 s.
    assert_eq!(indices(&k), vec![19, 40]);
    assert_eq!(
        k[0].causes,
        vec![KeyframeCause::GripperClosed, KeyframeCause::Rest]
    );
    assert_eq!(
        k[0].reason(),
        "gripper closed (merged with: rest after motion; no arm motion between)"
    );
    assert_eq!(k[1].causes, vec![KeyframeCause::Rest, KeyframeCause::End]);
    // Without velocities, finite differences of the positions find the same keyframes.
    let none = vec![Vec::new(); times.len()];
    let k = discover_keyframes(&times, &pos, &none, &open, &KeyframeRule::default());
    assert_eq!(indices(&k), vec![19, 40]);
}

#[test]
fn rests_after_motion_are_keyframes_and_jitter_at_rest_is_not_motion() {
    let (times, pos, mut vel) = two_moves();
    // A push: the gripper stays closed throughout.
    let closed = vec![false; times.len()];
    // Velocity noise above the threshold while at rest (the positions do not move).
    for (i, v) in vel.iter_mut().enumerate() {
        if v[0] == 0.0 && i % 3 == 0 {
            v[0] = 0.15;
        }
    }
    let k = discover_keyframes(&times, &pos, &vel, &closed, &KeyframeRule::default());
    // The first rest stretch ends at the first spike (11); the later stretches are no motion.
    assert_eq!(indices(&k), vec![11, 40], "{k:?}");
    assert_eq!(k[0].reason(), "rest after motion");
}

#[test]
fn two_gripper_changes_without_motion_stay_two_actions() {
    let (times, pos, vel) = two_moves();
    // Closes at 1.3 s and reopens at 1.7 s (a regrasp), both during the first rest.
    let open: Vec<bool> = times
        .iter()
        .map(|&t| !(1_300_000_000..1_700_000_000).contains(&t))
        .collect();
    let k = discover_keyframes(&times, &pos, &vel, &open, &KeyframeRule::default());
    // Both changes are actions at the same pose; the second merges with the rest's end at
    // 1.9 s, where the arm moves on.
    assert_eq!(indices(&k), vec![13, 19, 40], "{k:?}");
    assert_eq!(
        k[1].causes,
        vec![KeyframeCause::GripperOpened, KeyframeCause::Rest]
    );
}

#[test]
fn tf_chains_compose_static_and_dynamic_transforms() {
    let ts = |parent: &str, child: &str, t: u64, x: f64| TransformStamped {
        header: Header {
            stamp: Time {
                sec: (t / 1_000_000_000) as i32,
                nanosec: (t % 1_000_000_000) as u32,
            },
            frame_id: parent.into(),
        },
        child_frame_id: child.into(),
        transform: Transform {
            translation: Vector3 { x, y: 0.0, z: 0.0 },
            rotation: QuaternionMsg {
                x: 0.0,
                y: 0.0,
                z: 0.0,
                w: 1.0,
            },
        },
    };
    let mut tf = TfTree::default();
    tf.add(
        &TfMessage {
            transforms: vec![ts("world", "base", 0, 1.0)],
        },
        true,
    );
    tf.add(
        &TfMessage {
            transforms: vec![ts("base", "hand", 100, 0.5), ts("base", "hand", 200, 0.7)],
        },
        false,
    );
    tf.sort();
    // Between two samples: interpolated, as tf2 does (0.5 → 0.7 over 100 → 200 ns).
    let p = tf.lookup("world", "/hand", 190, 50).unwrap();
    assert!((p.translation.vector.x - 1.68).abs() < 1e-12);
    // Past the last sample: the nearest one within the tolerance (tf2 would not extrapolate).
    let p = tf.lookup("world", "hand", 240, 50).unwrap();
    assert!((p.translation.vector.x - 1.7).abs() < 1e-12);
    assert!(
        tf.lookup("world", "hand", 500, 50)
            .unwrap_err()
            .contains("tolerance")
    );
    assert!(
        tf.lookup("world", "camera", 100, 50)
            .unwrap_err()
            .contains("not connected")
    );
}

#[test]
fn tf_rotations_are_slerped_between_samples() {
    use std::f64::consts::FRAC_PI_2;
    let a = Pose::from_parts(
        nalgebra::Translation3::new(0.0, 0.0, 0.0),
        nalgebra::UnitQuaternion::identity(),
    );
    let b = Pose::from_parts(
        nalgebra::Translation3::new(0.2, 0.0, 0.0),
        nalgebra::UnitQuaternion::from_euler_angles(0.0, 0.0, FRAC_PI_2),
    );
    let list = vec![(1_000, a), (2_000, b)];
    let mid = sample_at(&list, 1_250, 10).unwrap();
    assert!((mid.translation.vector.x - 0.05).abs() < 1e-12);
    let (_, _, yaw) = mid.rotation.euler_angles();
    assert!((yaw - FRAC_PI_2 / 4.0).abs() < 1e-12, "{yaw}");
    // Samples more than a second apart are a gap, not a motion: nearest within tolerance only.
    let far = vec![(0, a), (5_000_000_000, b)];
    assert!(sample_at(&far, 2_500_000_000, 10).is_err());
}

/// A message header at t = 0 in frame `cam`.
fn cam_header() -> Header {
    Header {
        stamp: Time { sec: 0, nanosec: 0 },
        frame_id: "cam".into(),
    }
}

#[test]
fn colour_encodings_and_compressed_png_decode_to_rgb() {
    let header = cam_header();
    // Two pixels, red then blue, with 2 bytes of row padding.
    let rgb8 = Image {
        header: header.clone(),
        height: 1,
        width: 2,
        encoding: "rgb8".into(),
        is_bigendian: 0,
        step: 8,
        data: vec![255, 0, 0, 0, 0, 255, 9, 9],
    };
    let bgr8 = Image {
        encoding: "bgr8".into(),
        data: vec![0, 0, 255, 255, 0, 0, 9, 9],
        ..rgb8.clone()
    };
    for img in [&rgb8, &bgr8] {
        let Frame::Rgb(i, frame) = decode_image(img, 0.001).unwrap() else {
            panic!("colour expected")
        };
        assert_eq!(i.data(), &[255, 0, 0, 0, 0, 255], "{}", img.encoding);
        assert_eq!(frame, "cam");
    }
    let unknown = Image {
        encoding: "yuv422".into(),
        ..rgb8
    };
    assert!(
        decode_image(&unknown, 0.001)
            .unwrap_err()
            .contains("yuv422")
    );
    // A 16-bit PNG depth frame and an 8-bit PNG colour frame.
    let mut png16 = Vec::new();
    image::ImageBuffer::<image::Luma<u16>, _>::from_raw(2, 1, vec![1234u16, 0])
        .unwrap()
        .write_to(
            &mut std::io::Cursor::new(&mut png16),
            image::ImageFormat::Png,
        )
        .unwrap();
    let depth = CompressedImage {
        header: header.clone(),
        format: "16UC1; png compressed".into(),
        data: png16,
    };
    let Frame::Depth(d, _) = decode_compressed(&depth, true, 0.001).unwrap() else {
        panic!("depth expected")
    };
    assert_eq!(d.data(), &[1.234, 0.0]);
    let mut png8 = Vec::new();
    image::RgbImage::from_raw(1, 1, vec![10, 20, 30])
        .unwrap()
        .write_to(
            &mut std::io::Cursor::new(&mut png8),
            image::ImageFormat::Png,
        )
        .unwrap();
    let colour = CompressedImage {
        header,
        format: "png".into(),
        data: png8,
    };
    let Frame::Rgb(c, _) = decode_compressed(&colour, false, 0.001).unwrap() else {
        panic!("colour expected")
    };
    assert_eq!(c.data(), &[10, 20, 30]);
}

#[test]
fn depth_images_scale_millimetres_and_drop_invalid_floats() {
    let header = cam_header();
    let mm = Image {
        header: header.clone(),
        height: 1,
        width: 2,
        encoding: "16UC1".into(),
        is_bigendian: 0,
        step: 4,
        data: [1500u16, 0].iter().flat_map(|v| v.to_le_bytes()).collect(),
    };
    let Frame::Depth(d, _) = decode_image(&mm, 0.001).unwrap() else {
        panic!("depth expected")
    };
    assert_eq!(d.data(), &[1.5, 0.0]);
    let f = Image {
        encoding: "32FC1".into(),
        step: 8,
        data: [2.25f32, f32::NAN]
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect(),
        ..mm
    };
    let Frame::Depth(d, _) = decode_image(&f, 0.001).unwrap() else {
        panic!("depth expected")
    };
    assert_eq!(d.data(), &[2.25, 0.0]);
    let short = Image {
        data: vec![0; 3],
        ..f
    };
    assert!(decode_image(&short, 0.001).unwrap_err().contains("bytes"));
}

#[test]
fn stamp_offsets_are_seconds_or_auto_and_nothing_else() {
    let dir = tempfile::tempdir().expect("tempdir");
    let mapping = |offset: &str| {
        let path = dir.path().join("map.toml");
        std::fs::write(
            &path,
            format!(
                "task = \"t\"\nworld_frame = \"world\"\njoint_states = \"/joint_states\"\n\
                 [[cameras]]\nname = \"wrist\"\ndepth = \"/d\"\ncamera_info = \"/i\"\n{offset}"
            ),
        )
        .expect("write");
        Ros2Mapping::load(&path)
    };
    let offset = |text: &str| mapping(text).expect("parses").cameras[0].stamp_offset_s;
    assert_eq!(offset(""), StampOffset::Seconds(0.0));
    assert_eq!(
        offset("stamp_offset_s = -0.015"),
        StampOffset::Seconds(-0.015)
    );
    assert_eq!(offset("stamp_offset_s = 0"), StampOffset::Seconds(0.0));
    assert_eq!(offset("stamp_offset_s = \"auto\""), StampOffset::Auto);
    assert_eq!(StampOffset::Auto.seconds(), 0.0);
    let err = mapping("stamp_offset_s = \"soon\"")
        .expect_err("not a value")
        .to_string();
    assert!(
        err.contains("map.toml") && err.contains("\"auto\""),
        "{err}"
    );
}
