//! Fixtures shared by drema's end-to-end tests: a reference episode with analytic content, and a
//! JSON dump of any episode that the Python interop tests compare against what their readers
//! decode.

use std::collections::BTreeMap;

use drema_core::camera::{CameraFrame, Distortion, PinholeIntrinsics};
use drema_core::episode::{
    CameraObservation, Episode, EpisodeMetadata, JointState, Keyframe, KeyframeAction,
    ObjectStates, Step,
};
use drema_core::geometry::{Pose, PoseRecord};
use drema_core::image::{DepthImage, MaskImage, RgbImage};
use nalgebra::{Isometry3, Point2, Point3, Translation3, UnitQuaternion, Vector3};
use serde::Serialize;

/// Half the edge of the reference block, metres.
const BLOCK_HALF: f64 = 0.025;

/// A camera at `eye` looking at `target` (OpenCV optical frame: +z forward, +y down), with
/// world +z as "up".
pub fn look_at(eye: Point3<f64>, target: Point3<f64>) -> Pose {
    let forward = (target - eye).normalize();
    let right = forward.cross(&Vector3::z()).normalize();
    let down = forward.cross(&right);
    let rotation = nalgebra::Rotation3::from_basis_unchecked(&[right, down, forward]);
    Isometry3::from_parts(
        Translation3::from(eye.coords),
        UnitQuaternion::from_rotation_matrix(&rotation),
    )
}

/// Ray-casts the reference scene — a checkered table plane z = 0 and an axis-aligned cube
/// (label 1) centred at `block` — giving exact RGB, z-depth and instance mask.
pub fn render_reference(
    camera: &CameraFrame,
    block: &Point3<f64>,
) -> (RgbImage, DepthImage, MaskImage) {
    let (w, h) = (camera.width, camera.height);
    let mut rgb = RgbImage::zeros(w, h);
    let mut depth = DepthImage::zeros(w, h);
    let mut mask = MaskImage::zeros(w, h);
    let origin = camera.t_world_camera.translation.vector;
    for y in 0..h {
        for x in 0..w {
            let pixel = Point2::new(x as f64, y as f64);
            let dir_cam = camera.intrinsics.unproject(&pixel, 1.0).coords;
            let dir = camera.t_world_camera.rotation * dir_cam;
            // Slab test against the block.
            let lo = block.coords - Vector3::repeat(BLOCK_HALF);
            let hi = block.coords + Vector3::repeat(BLOCK_HALF);
            let (mut t0, mut t1) = (0.0f64, f64::INFINITY);
            for a in 0..3 {
                let (ta, tb) = ((lo[a] - origin[a]) / dir[a], (hi[a] - origin[a]) / dir[a]);
                t0 = t0.max(ta.min(tb));
                t1 = t1.min(ta.max(tb));
            }
            // `dir` has unit z in the optical frame, so the ray parameter is the z-depth.
            let hit = if t0 <= t1 && t0 > 0.0 {
                Some((t0, [200u8, 30, 30], 1u16))
            } else if dir.z < 0.0 {
                let t = -origin.z / dir.z;
                let p = origin + dir * t;
                let check = ((p.x / 0.05).floor() + (p.y / 0.05).floor()) as i64 & 1;
                let c = if check == 0 {
                    [180, 170, 150]
                } else {
                    [120, 110, 95]
                };
                Some((t, c, 0))
            } else {
                None
            };
            if let Some((t, c, label)) = hit {
                rgb.pixel_mut(x, y).expect("in bounds").copy_from_slice(&c);
                depth.pixel_mut(x, y).expect("in bounds")[0] = t as f32;
                mask.pixel_mut(x, y).expect("in bounds")[0] = label;
            }
        }
    }
    (rgb, depth, mask)
}

/// Panda joint names as in franka_description.
pub fn panda_joint_names() -> Vec<String> {
    (1..=7)
        .map(|i| format!("panda_joint{i}"))
        .chain([
            "panda_finger_joint1".to_string(),
            "panda_finger_joint2".to_string(),
        ])
        .collect()
}

/// The reference episode: a block picked from (0.5, −0.1) and placed at (0.45, 0.12), seen by a
/// static `front` camera (off-centre principal point) and a `wrist` camera with plumb-bob
/// distortion that moves with the TCP. Every image is ray-cast from the poses it is stored
/// with, so pose, intrinsics and pixels agree.
pub fn reference_episode() -> Episode {
    let mut metadata =
        EpisodeMetadata::new("format_reference", "put the red block on the target", 2);
    metadata.source_demo = Some("demo_000".into());
    metadata.transform = Some(drema_core::transform::EquivariantTransform::Environment {
        yaw: 0.5,
        pivot: [0.3, 0.0, 0.0],
        translation: [0.15, -0.15, 0.0],
    });
    metadata.verification_error = Some(0.0042);
    metadata.mask_labels = BTreeMap::from([(1, "red_block".to_string())]);
    let mut episode = Episode::new(metadata);
    episode.robot_urdf = Some("<robot name=\"reference\"><link name=\"base\"/></robot>".into());

    let down = UnitQuaternion::from_euler_angles(std::f64::consts::PI, 0.0, 0.3);
    let start = Point3::new(0.5, -0.1, BLOCK_HALF);
    let goal = Point3::new(0.45, 0.12, BLOCK_HALF);
    let target_pose = Pose::translation(goal.x, goal.y, 0.0);
    let tcp = |p: Point3<f64>| Isometry3::from_parts(Translation3::from(p.coords), down);
    let plan = [
        (tcp(start + Vector3::new(0.0, 0.0, 0.1)), true, false, start),
        (tcp(start), false, false, start),
        (
            tcp(start + Vector3::new(0.0, 0.0, 0.15)),
            false,
            true,
            start + Vector3::new(0.0, 0.0, 0.15),
        ),
        (tcp(goal), true, false, goal),
    ];
    let front = CameraFrame {
        name: "front".into(),
        t_world_camera: look_at(Point3::new(1.2, 0.0, 0.6), Point3::new(0.45, 0.0, 0.0)),
        intrinsics: PinholeIntrinsics::new(30.0, 31.0, 17.5, 11.0),
        width: 32,
        height: 24,
    };
    let wrist_offset = Isometry3::translation(0.0, 0.05, -0.05);
    let names = panda_joint_names();
    let mut observations_front = Vec::new();
    let mut observations_wrist = Vec::new();
    for (i, (t_world_tcp, gripper_open, ignore_collisions, block)) in plan.iter().enumerate() {
        let time_ns = 1_000_000_000 + i as u64 * 750_000_000;
        let block_pose = Pose::translation(block.x, block.y, block.z);
        let objects = ObjectStates::from([
            ("red_block".to_string(), block_pose),
            ("target".to_string(), target_pose),
        ]);
        // An intermediate step halfway to each keyframe, then the keyframe itself.
        let positions = |s: f64| -> Vec<f64> {
            let mut q: Vec<f64> = drema_sim::robot::PANDA_REST
                .iter()
                .enumerate()
                .map(|(j, r)| r + 0.05 * s * (j as f64 + 1.0))
                .collect();
            let f = if *gripper_open { 0.04 } else { 0.025 };
            q.extend([f, f]);
            q
        };
        for (dt, s) in [(375_000_000u64, i as f64 - 0.5), (0, i as f64)] {
            let mut joints = JointState::from_positions(names.clone(), positions(s));
            joints.velocities = vec![0.01 * s; names.len()];
            episode.steps.push(Step {
                time_ns: time_ns - dt,
                joints,
                links: BTreeMap::from([
                    ("panda_link0".to_string(), Pose::identity()),
                    (
                        "panda_hand".to_string(),
                        *t_world_tcp * Isometry3::translation(0.0, 0.0, -0.1034),
                    ),
                ]),
                objects: objects.clone(),
            });
        }
        episode.keyframes.push(Keyframe {
            index: i as u32,
            time_ns,
            action: KeyframeAction {
                t_world_tcp: *t_world_tcp,
                gripper_open: *gripper_open,
                ignore_collisions: *ignore_collisions,
            },
            objects,
        });
        let wrist = CameraFrame {
            name: "wrist".into(),
            t_world_camera: t_world_tcp * wrist_offset,
            intrinsics: PinholeIntrinsics {
                distortion: Distortion::PlumbBob([-0.2, 0.05, 0.001, -0.002, 0.0]),
                ..PinholeIntrinsics::new(20.0, 20.0, 12.5, 7.0)
            },
            width: 24,
            height: 16,
        };
        for (camera, list) in [
            (&front, &mut observations_front),
            (&wrist, &mut observations_wrist),
        ] {
            let (rgb, depth, mask) = render_reference(camera, block);
            list.push(CameraObservation {
                time_ns,
                camera: camera.clone(),
                rgb: Some(rgb),
                depth: Some(depth),
                mask: Some(mask),
            });
        }
    }
    episode
        .observations
        .insert("front".into(), observations_front);
    episode
        .observations
        .insert("wrist".into(), observations_wrist);
    episode
}

/// A pose in the dump: position (m) and quaternion x, y, z, w.
fn pose(p: &Pose) -> PoseRecord {
    PoseRecord::from_pose(p)
}

fn poses(map: &BTreeMap<String, Pose>) -> BTreeMap<String, PoseRecord> {
    map.iter().map(|(k, v)| (k.clone(), pose(v))).collect()
}

/// Every value of an episode, as plain JSON for other languages to compare against.
#[derive(Debug, Serialize)]
pub struct EpisodeDump {
    /// The `drema.episode` metadata, as the file stores it.
    pub metadata: BTreeMap<String, serde_json::Value>,
    /// URDF text, if attached.
    pub robot_urdf: Option<String>,
    /// Keyframes.
    pub keyframes: Vec<serde_json::Value>,
    /// Steps.
    pub steps: Vec<serde_json::Value>,
    /// Observations per camera.
    pub cameras: BTreeMap<String, Vec<serde_json::Value>>,
}

impl EpisodeDump {
    /// Dumps `e` (images as flat row-major sample lists).
    pub fn of(e: &Episode) -> Self {
        use serde_json::json;
        let m = &e.metadata;
        let metadata = BTreeMap::from([
            ("task".to_string(), json!(m.task)),
            ("instruction".to_string(), json!(m.instruction)),
            ("variation".to_string(), json!(m.variation)),
            ("source_demo".to_string(), json!(m.source_demo)),
            ("transform".to_string(), json!(m.transform)),
            (
                "verification_error".to_string(),
                json!(m.verification_error),
            ),
            (
                "format_version".to_string(),
                json!(m.format_version.to_string()),
            ),
            ("mask_labels".to_string(), json!(m.mask_labels)),
        ]);
        let keyframes = e
            .keyframes
            .iter()
            .map(|k| {
                json!({
                    "index": k.index,
                    "time_ns": k.time_ns,
                    "ee_pose": pose(&k.action.t_world_tcp),
                    "gripper_open": k.action.gripper_open,
                    "ignore_collisions": k.action.ignore_collisions,
                    "objects": poses(&k.objects),
                })
            })
            .collect();
        let steps = e
            .steps
            .iter()
            .map(|s| {
                json!({
                    "time_ns": s.time_ns,
                    "joints": {
                        "names": s.joints.names,
                        "positions": s.joints.positions,
                        "velocities": s.joints.velocities,
                        "efforts": s.joints.efforts,
                    },
                    "links": poses(&s.links),
                    "objects": poses(&s.objects),
                })
            })
            .collect();
        let cameras = e
            .observations
            .iter()
            .map(|(name, obs)| {
                let list = obs
                    .iter()
                    .map(|o| {
                        let k = &o.camera.intrinsics;
                        let (model, d) = k.distortion.to_ros();
                        json!({
                            "time_ns": o.time_ns,
                            "t_world_camera": pose(&o.camera.t_world_camera),
                            "width": o.camera.width,
                            "height": o.camera.height,
                            "k": k.k_matrix(),
                            "distortion_model": model,
                            "d": d,
                            "rgb": o.rgb.as_ref().map(|i| i.data().to_vec()),
                            "depth": o.depth.as_ref().map(|i| i.data().to_vec()),
                            "mask": o.mask.as_ref().map(|i| i.data().to_vec()),
                        })
                    })
                    .collect();
                (name.clone(), list)
            })
            .collect();
        EpisodeDump {
            metadata,
            robot_urdf: e.robot_urdf.clone(),
            keyframes,
            steps,
            cameras,
        }
    }
}
