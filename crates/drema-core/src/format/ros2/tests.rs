//! Unit tests of the ROS 2 importer's pieces.

use super::decode::*;
use super::keyframes::*;
use super::mapping::*;
use super::messages::*;
use super::tf::*;

#[test]
fn keyframes_are_gripper_changes_rests_and_the_end() {
    // 0–1 s moving, rest 1–2 s (gripper closes at 1.5 s), moving 2–3 s, rest to 4 s.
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
    let pos = vec![vec![0.0]; times.len()];
    let open: Vec<bool> = times.iter().map(|&t| t < 1_500_000_000).collect();
    let k = discover_keyframes(&times, &pos, &vel, &open, &KeyframeRule::default());
    assert_eq!(k, vec![10, 15, 30, 40]);
    // Without velocities, finite differences of the positions find the same rests.
    let mut q = 0.0;
    let pos: Vec<Vec<f64>> = vel
        .iter()
        .map(|v| {
            q += v[0] * 0.1;
            vec![q]
        })
        .collect();
    let none = vec![Vec::new(); times.len()];
    let k = discover_keyframes(&times, &pos, &none, &open, &KeyframeRule::default());
    assert_eq!(k, vec![10, 15, 30, 40]);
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
    let p = tf.lookup("world", "/hand", 190, 50).unwrap();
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
