//! Episode format throughput: write, open (validate), read everything, read one camera, on a
//! policy-sized episode (4 cameras × 128×128 RGB-D + masks × 10 keyframes, 50 steps).
//!
//! `cargo bench -p drema-e2e --bench format` — prints the median of repeated runs. Numbers are
//! recorded in docs/performance.md.

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use drema_core::camera::{CameraFrame, PinholeIntrinsics};
use drema_core::episode::{CameraObservation, Episode, Step};
use drema_core::format::{EpisodeReader, WriteOptions, write_episode};
use drema_e2e::{look_at, reference_episode, render_reference};
use nalgebra::Point3;

fn policy_sized_episode() -> Episode {
    let mut episode = reference_episode();
    episode.observations.clear();
    let block = Point3::new(0.5, -0.1, 0.025);
    let cameras = [
        ("front", Point3::new(1.3, 0.0, 0.6)),
        ("left_shoulder", Point3::new(0.3, 0.6, 0.7)),
        ("right_shoulder", Point3::new(0.3, -0.6, 0.7)),
        ("wrist", Point3::new(0.5, -0.1, 0.35)),
    ];
    let template = episode.steps[0].clone();
    episode.steps = (0..50u64)
        .map(|i| Step {
            time_ns: 1_000_000_000 + i * 60_000_000,
            ..template.clone()
        })
        .collect();
    let keyframe = episode.keyframes[0].clone();
    episode.keyframes = (0..10u32)
        .map(|i| drema_core::episode::Keyframe {
            index: i,
            time_ns: 1_000_000_000 + i as u64 * 300_000_000,
            ..keyframe.clone()
        })
        .collect();
    for (name, eye) in cameras {
        let camera = CameraFrame {
            name: name.into(),
            t_world_camera: look_at(eye, Point3::new(0.45, 0.0, 0.0)),
            intrinsics: PinholeIntrinsics::from_vertical_fov(60f64.to_radians(), 128, 128),
            width: 128,
            height: 128,
        };
        let (rgb, depth, mask) = render_reference(&camera, &block);
        // Sensor-like noise (±4 levels of colour, ±1 mm of depth), different in every frame, so
        // compression sees what a real camera gives rather than flat synthetic colours.
        let mut state = 0x9e37_79b9_7f4a_7c15u64 ^ name.len() as u64;
        let mut noise = move || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            state
        };
        let list = episode
            .keyframes
            .iter()
            .map(|k| {
                let mut rgb = rgb.clone();
                for v in rgb.data_mut() {
                    *v = v.saturating_add((noise() % 9) as u8).saturating_sub(4);
                }
                let mut depth = depth.clone();
                for d in depth.data_mut() {
                    if *d > 0.0 {
                        *d += ((noise() % 3) as f32 - 1.0) * 1e-3;
                    }
                }
                CameraObservation {
                    time_ns: k.time_ns,
                    camera: camera.clone(),
                    rgb: Some(rgb),
                    depth: Some(depth),
                    mask: Some(mask.clone()),
                }
            })
            .collect();
        episode.observations.insert(name.to_string(), list);
    }
    episode
}

fn median(mut f: impl FnMut(), runs: usize) -> Duration {
    let mut times: Vec<Duration> = (0..runs)
        .map(|_| {
            let t = Instant::now();
            f();
            t.elapsed()
        })
        .collect();
    times.sort();
    times[runs / 2]
}

fn main() {
    let episode = policy_sized_episode();
    let raw_bytes: usize = episode
        .observations
        .values()
        .flatten()
        .map(|o| 128 * 128 * (3 + 4 + 2) * o.rgb.is_some() as usize)
        .sum();
    let dir = std::env::temp_dir().join(format!("drema-bench-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let path = dir.join("episode.mcap");
    let runs = 15;
    let write = median(
        || write_episode(&path, &episode, &WriteOptions::default()).expect("write"),
        runs,
    );
    let size = std::fs::metadata(&path).expect("written").len();
    let open = median(|| drop(EpisodeReader::open(&path).expect("open")), runs);
    let reader = EpisodeReader::open(&path).expect("open");
    let read_all = median(|| drop(reader.read_episode().expect("read")), runs);
    let read_one = median(|| drop(reader.read_camera("front").expect("read")), runs);
    let read_kf = median(|| drop(reader.read_keyframes().expect("read")), runs);
    let mut report = BTreeMap::new();
    report.insert("file size (MB)", format!("{:.2}", size as f64 / 1e6));
    report.insert(
        "raw image data (MB)",
        format!("{:.2}", raw_bytes as f64 / 1e6),
    );
    let ms = |d: Duration| format!("{:.2} ms", d.as_secs_f64() * 1e3);
    report.insert(
        "write_episode",
        format!(
            "{} ({:.0} MB/s of image data)",
            ms(write),
            raw_bytes as f64 / 1e6 / write.as_secs_f64()
        ),
    );
    report.insert("EpisodeReader::open (validate)", ms(open));
    report.insert("read_episode (everything)", ms(read_all));
    report.insert("read_camera(\"front\")", ms(read_one));
    report.insert("read_keyframes", ms(read_kf));
    println!("episode: 4 cameras × 128×128 RGB-D+mask × 10 keyframes, 50 steps; median of {runs}");
    for (k, v) in report {
        println!("  {k:<32} {v}");
    }
    std::fs::remove_dir_all(&dir).ok();
}
