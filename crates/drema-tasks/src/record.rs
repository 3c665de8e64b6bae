//! Recording reference-task episodes and scans in drema's episode format: the scene drawn by
//! the reality renderer from the policy cameras (front, shoulders, wrist) at the start and after
//! every keyframe, or from an orbiting camera for a scan.

use std::collections::BTreeMap;
use std::sync::Arc;

use drema_core::camera::{CameraFrame, PinholeIntrinsics};
use drema_core::episode::{
    CameraObservation, Episode, EpisodeKind, EpisodeMetadata, Keyframe, ObjectStates, Step,
};
use drema_core::geometry::Pose;
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use rapier3d_urdf::urdf_rs;

use crate::reality::{RealityOptions, RenderItem, TriangleMesh, render};
pub use crate::sensor::SensorModel;
use crate::tasks::{ROBOT_LABEL, SETTLE_S, TABLE_COLOR, TaskInstance, table};
use drema_sim::SimError;
use drema_sim::execute::{ExecutionOptions, execute_keyframes};
use drema_sim::physics::{Scene, Shape};
use drema_sim::robot::link_visual_meshes;

pub use drema_sim::rig::{CameraRig, look_at};

/// Everything the reality renderer needs to draw a task scene: table, objects and robot links
/// as meshes with colours and labels.
#[derive(Debug, Clone)]
pub struct SceneView {
    table: RenderItem,
    objects: Vec<(String, Arc<TriangleMesh>, [u8; 3], u16)>,
    robot: Vec<(String, Pose, Arc<TriangleMesh>, [u8; 3])>,
    /// The link the wrist camera rides on.
    wrist: String,
    /// Renderer settings (light, noise, near plane).
    pub options: RealityOptions,
}

fn urdf_color(robot: &urdf_rs::Robot, material: &Option<urdf_rs::Material>) -> [u8; 3] {
    let rgba = material.as_ref().and_then(|m| {
        m.color.as_ref().map(|c| c.rgba.0).or_else(|| {
            robot
                .materials
                .iter()
                .find(|g| g.name == m.name)
                .and_then(|g| g.color.as_ref().map(|c| c.rgba.0))
        })
    });
    rgba.map_or([200, 200, 200], |c| {
        [c[0], c[1], c[2]].map(|v| (v * 255.0).round() as u8)
    })
}

impl SceneView {
    /// The view of `instance`: table, objects and the robot's visual geometry (its meshes, or
    /// its primitives for a URDF without meshes); an error when a visual mesh cannot be loaded.
    pub fn of(instance: &TaskInstance) -> Result<Self, SimError> {
        let t = table();
        let slab = Shape::Cuboid {
            half_extents: [t.half_extents[0], t.half_extents[1], t.thickness / 2.0],
        };
        let table = RenderItem {
            mesh: Arc::new(TriangleMesh::from_shape(&slab, 8)),
            pose: Pose::translation(
                t.top_center[0],
                t.top_center[1],
                t.top_center[2] - t.thickness / 2.0,
            ),
            color: TABLE_COLOR,
            label: 0,
        };
        let objects = instance
            .objects
            .iter()
            .map(|o| {
                (
                    o.spec.name.clone(),
                    Arc::new(TriangleMesh::from_shape(&o.spec.shape, 32)),
                    o.color,
                    o.label,
                )
            })
            .collect();
        let model = &instance.robot.model;
        let mut robot = Vec::new();
        let has_meshes = model.urdf.links.iter().any(|l| {
            l.visual
                .iter()
                .any(|v| matches!(v.geometry, urdf_rs::Geometry::Mesh { .. }))
        });
        // A URDF with meshes is drawn from them (the robot's own visual meshes and colours);
        // a URDF drawn only from primitives has them tessellated here.
        if has_meshes {
            for (link, color, triangles) in link_visual_meshes(model)? {
                let mut mesh = TriangleMesh {
                    vertices: Vec::with_capacity(triangles.len() * 3),
                    triangles: Vec::with_capacity(triangles.len()),
                };
                for t in triangles {
                    let k = mesh.vertices.len() as u32;
                    mesh.vertices.extend(t);
                    mesh.triangles.push([k, k + 1, k + 2]);
                }
                robot.push((
                    link,
                    Pose::identity(),
                    Arc::new(mesh),
                    color.map(|c| (c * 255.0).round().clamp(0.0, 255.0) as u8),
                ));
            }
        }
        for link in model.urdf.links.iter().filter(|_| !has_meshes) {
            for v in &link.visual {
                let shape = match &v.geometry {
                    urdf_rs::Geometry::Box { size } => Shape::Cuboid {
                        half_extents: [size[0] / 2.0, size[1] / 2.0, size[2] / 2.0],
                    },
                    urdf_rs::Geometry::Cylinder { radius, length } => Shape::Cylinder {
                        radius: *radius,
                        half_height: length / 2.0,
                    },
                    urdf_rs::Geometry::Capsule { radius, length } => Shape::Capsule {
                        radius: *radius,
                        half_height: length / 2.0,
                    },
                    urdf_rs::Geometry::Sphere { radius } => Shape::Sphere { radius: *radius },
                    urdf_rs::Geometry::Mesh { .. } => continue,
                };
                let [x, y, z] = v.origin.xyz.0;
                let [r, p, yaw] = v.origin.rpy.0;
                let origin = Isometry3::from_parts(
                    Translation3::new(x, y, z),
                    UnitQuaternion::from_euler_angles(r, p, yaw),
                );
                robot.push((
                    link.name.clone(),
                    origin,
                    Arc::new(TriangleMesh::from_shape(&shape, 16)),
                    urdf_color(&model.urdf, &v.material),
                ));
            }
        }
        Ok(Self {
            table,
            objects,
            robot,
            wrist: model.wrist_link().to_string(),
            options: RealityOptions::default(),
        })
    }

    /// The render items for the scene's current state.
    pub fn items(&self, scene: &Scene) -> Vec<RenderItem> {
        let links: BTreeMap<String, Pose> = scene.link_poses().into_iter().collect();
        self.items_at(&scene.object_poses(), &links, &Pose::identity())
    }

    /// The render items for given poses: objects (`T_world_object` in the task's own object
    /// frames, by name; absent ones are not drawn), robot links (`T_world_link`, by URDF link
    /// name) and the table moved by `t_table` (identity for the task's own table).
    pub fn items_at(
        &self,
        objects: &ObjectStates,
        links: &BTreeMap<String, Pose>,
        t_table: &Pose,
    ) -> Vec<RenderItem> {
        let mut table = self.table.clone();
        table.pose = t_table * table.pose;
        let mut items = vec![table];
        for (name, mesh, color, label) in &self.objects {
            if let Some(pose) = objects.get(name) {
                items.push(RenderItem {
                    mesh: mesh.clone(),
                    pose: *pose,
                    color: *color,
                    label: *label,
                });
            }
        }
        for (link, origin, mesh, color) in &self.robot {
            if let Some(pose) = links.get(link) {
                items.push(RenderItem {
                    mesh: mesh.clone(),
                    pose: pose * origin,
                    color: *color,
                    label: ROBOT_LABEL,
                });
            }
        }
        items
    }

    /// What `cameras` see of the scene now.
    pub fn observe(
        &self,
        scene: &Scene,
        cameras: &[CameraFrame],
        time_ns: u64,
    ) -> BTreeMap<String, CameraObservation> {
        let items = self.items(scene);
        cameras
            .iter()
            .map(|camera| {
                let (rgb, depth, mask) = render(camera, &items, &self.options);
                (
                    camera.name.clone(),
                    CameraObservation {
                        time_ns,
                        camera: camera.clone(),
                        rgb: Some(rgb),
                        depth: Some(depth),
                        mask: Some(mask),
                    },
                )
            })
            .collect()
    }
}

/// How a demonstration is recorded.
#[derive(Debug, Clone)]
pub struct RecordOptions {
    /// The policy cameras.
    pub cameras: CameraRig,
    /// Record every n-th physics step (4 = 60 Hz at 240 Hz physics).
    pub step_stride: usize,
    /// Keyframe execution settings.
    pub execution: ExecutionOptions,
    /// 0: observations at the start and after each keyframe (as PerAct's data has them);
    /// n > 0: a camera stream instead, every camera rendered at every n-th recorded step (as a
    /// real robot's recording has it).
    pub stream_stride: usize,
    /// What the sensor does to each frame; [`SensorModel::clean`] by default.
    pub sensor: SensorModel,
}

impl Default for RecordOptions {
    fn default() -> Self {
        Self {
            cameras: CameraRig::default(),
            step_stride: 4,
            execution: ExecutionOptions::default(),
            stream_stride: 0,
            sensor: SensorModel::clean(),
        }
    }
}

/// A recorded demonstration and whether the expert solved the task.
#[derive(Debug, Clone)]
pub struct RecordedDemo {
    /// The episode: keyframes, steps, observations at the start and after each keyframe.
    pub episode: Episode,
    /// `Ok` when solved, else why not.
    pub success: Result<(), String>,
}

fn metadata(instance: &TaskInstance) -> EpisodeMetadata {
    let mut m = EpisodeMetadata::new(
        instance.task.name(),
        instance.instruction.clone(),
        instance.variation,
    );
    m.mask_labels = crate::tasks::labels(instance);
    m.mask_labels.insert(ROBOT_LABEL, "robot".into());
    m
}

/// Runs the expert on `instance` and records it: observations from every camera at the start
/// and after each keyframe, every `step_stride`-th physics step, keyframes with object states.
pub fn record_demo(
    instance: &TaskInstance,
    options: &RecordOptions,
) -> Result<RecordedDemo, SimError> {
    let mut scene = instance.build_scene()?;
    let view = SceneView::of(instance)?;
    let mut episode = Episode::new(metadata(instance));
    episode.robot_urdf = Some(instance.robot.urdf.clone());
    episode.robot_description = Some(instance.robot.model.description.to_toml());
    let observe = |scene: &Scene, episode: &mut Episode| {
        let cams = options.cameras.frames(scene);
        for (name, mut obs) in view.observe(scene, &cams, scene.time_ns()) {
            let list = episode.observations.entry(name).or_default();
            options.sensor.apply(&mut obs, list.len() as u64);
            list.push(obs);
        }
    };
    observe(&scene, &mut episode);
    let execution_options = ExecutionOptions {
        record_stride: options.step_stride.max(1),
        ..options.execution.clone()
    };
    let mut success = Ok(());
    for (index, action) in instance.expert.iter().enumerate() {
        let run = execute_keyframes(&mut scene, std::slice::from_ref(action), &execution_options)?;
        // The first recorded step of each call repeats the last of the previous one.
        let reached = run.all_reached();
        let outcome = run.keyframes[0].outcome.clone();
        let skip = usize::from(!episode.steps.is_empty());
        episode.steps.extend(run.trajectory.into_iter().skip(skip));
        episode.keyframes.push(Keyframe {
            index: index as u32,
            time_ns: scene.time_ns(),
            action: action.clone(),
            objects: scene.object_poses(),
        });
        observe(&scene, &mut episode);
        if !reached {
            success = Err(format!("keyframe {index} not reached: {outcome:?}"));
            break;
        }
    }
    if success.is_ok() {
        scene.step_n((SETTLE_S / scene.timestep()).round() as usize);
        success = instance.check(&scene);
    }
    // Steps are unique by time (a keyframe's last step may repeat as the next one's first).
    episode.steps.dedup_by(|b, a| a.time_ns == b.time_ns);
    if options.stream_stride > 0 {
        episode.observations = stream(&episode, &view, options);
    }
    Ok(RecordedDemo { episode, success })
}

/// Every camera of `rig` rendered at every `stride`-th step of `episode` (its link and object
/// poses): a camera stream.
fn stream(
    episode: &Episode,
    view: &SceneView,
    options: &RecordOptions,
) -> BTreeMap<String, Vec<CameraObservation>> {
    let rig = &options.cameras;
    let mut out: BTreeMap<String, Vec<CameraObservation>> = BTreeMap::new();
    for step in episode.steps.iter().step_by(options.stream_stride) {
        let cameras = rig.frames_with_hand(step.links.get(&view.wrist));
        let items = view.items_at(&step.objects, &step.links, &Pose::identity());
        for camera in cameras {
            let (rgb, depth, mask) = render(&camera, &items, &view.options);
            let list = out.entry(camera.name.clone()).or_default();
            let mut obs = CameraObservation {
                time_ns: step.time_ns,
                camera,
                rgb: Some(rgb),
                depth: Some(depth),
                mask: Some(mask),
            };
            options.sensor.apply(&mut obs, list.len() as u64);
            list.push(obs);
        }
    }
    out
}

/// How a scan is taken: an orbiting camera around the table centre.
#[derive(Debug, Clone)]
pub struct ScanOptions {
    /// Number of views (120 by default).
    pub views: usize,
    /// Image size, pixels (320×240 by default; up to 1280×720).
    pub width: u32,
    /// See `width`.
    pub height: u32,
    /// Orbit radius, metres, and height range (lowest, highest), metres.
    pub radius: f64,
    /// See `radius`.
    pub heights: [f64; 2],
    /// Vertical field of view, radians.
    pub fov: f64,
    /// Depth noise (see [`RealityOptions::depth_noise`]).
    pub depth_noise: f64,
    /// Extra views after the orbit that circle the robot (1 m from its base, 0.6–1.1 m high,
    /// looking at its upper arm), so that its hand has Gaussians too (24 by default).
    pub robot_views: usize,
    /// A wrist scan instead: the robot moves its hand camera (the policy rig's wrist camera)
    /// through `views` poses around the table, the robot's joint state recorded at every frame
    /// (`robot_views` is not used).
    pub wrist: bool,
    /// What the sensor does to each frame (depth noise and holes, hand–eye error, colour,
    /// masks); [`SensorModel::clean`] by default.
    pub sensor: SensorModel,
    /// A fixed-camera scan instead: the policy rig's fixed cameras (front, left and right
    /// shoulder) at `width` × `height`, each recording this many frames from where it stands,
    /// every frame with its own sensor noise (`views`, `robot_views` and `wrist` are not used).
    pub fixed_frames: Option<usize>,
}

impl Default for ScanOptions {
    fn default() -> Self {
        Self {
            views: 120,
            width: 320,
            height: 240,
            radius: 0.75,
            heights: [0.35, 0.8],
            fov: 55f64.to_radians(),
            depth_noise: 0.0,
            robot_views: 24,
            wrist: false,
            sensor: SensorModel::clean(),
            fixed_frames: None,
        }
    }
}

/// A scan of `instance`'s initial scene: `views` RGB-D + mask images from a camera orbiting the
/// table twice while rising, its poses, and the robot's joint state (a `kind = scan` episode).
pub fn record_scan(instance: &TaskInstance, options: &ScanOptions) -> Result<Episode, SimError> {
    if options.width == 0 || options.height == 0 || options.width > 1280 || options.height > 720 {
        return Err(SimError::InvalidObject {
            object: "scan".into(),
            problem: format!(
                "image size {}×{} is outside 1×1…1280×720",
                options.width, options.height
            ),
        });
    }
    let scene = instance.build_scene()?;
    let mut view = SceneView::of(instance)?;
    view.options.depth_noise = options.depth_noise;
    if let Some(frames) = options.fixed_frames {
        return record_fixed_scan(instance, &scene, &view, options, frames);
    }
    if options.wrist {
        return record_wrist_scan(instance, &scene, &view, options);
    }
    let mut episode = scan_episode(instance);
    episode.steps.push(still_step(&scene));
    let center = Point3::new(0.45, 0.0, 0.0);
    let items = view.items(&scene);
    let mut list = Vec::with_capacity(options.views + options.robot_views);
    let orbit = (0..options.views).map(|i| {
        let s = i as f64 / options.views.max(1) as f64;
        let angle = 2.0 * std::f64::consts::TAU * s;
        let z = options.heights[0] + (options.heights[1] - options.heights[0]) * s;
        let eye = Point3::new(
            center.x + options.radius * angle.cos(),
            center.y + options.radius * angle.sin(),
            z,
        );
        (eye, Point3::new(center.x, center.y, 0.05))
    });
    // Around the robot: from the table side (−100° … +100° about its base), rising.
    let robot = (0..options.robot_views).map(|i| {
        let s = i as f64 / (options.robot_views.max(2) - 1) as f64;
        let angle = (-100.0 + 200.0 * s).to_radians();
        let eye = Point3::new(angle.cos(), angle.sin(), 0.6 + 0.5 * s);
        (eye, Point3::new(0.2, 0.0, 0.5))
    });
    for (i, (eye, target)) in orbit.chain(robot).enumerate() {
        let camera = CameraFrame {
            name: "scan".into(),
            t_world_camera: look_at(eye, target, Vector3::z()),
            intrinsics: PinholeIntrinsics::from_vertical_fov(
                options.fov,
                options.width,
                options.height,
            ),
            width: options.width,
            height: options.height,
        };
        let mut o = view.options.clone();
        o.seed = i as u64;
        let (rgb, depth, mask) = render(&camera, &items, &o);
        let mut obs = CameraObservation {
            time_ns: (i as u64 + 1) * 33_333_333,
            camera,
            rgb: Some(rgb),
            depth: Some(depth),
            mask: Some(mask),
        };
        options.sensor.apply(&mut obs, i as u64);
        list.push(obs);
    }
    episode.observations.insert("scan".into(), list);
    Ok(episode)
}

/// An empty `kind = scan` episode of `instance` with its robot's URDF and description attached.
fn scan_episode(instance: &TaskInstance) -> Episode {
    let mut meta = metadata(instance);
    meta.kind = EpisodeKind::Scan;
    let mut episode = Episode::new(meta);
    episode.robot_urdf = Some(instance.robot.urdf.clone());
    episode.robot_description = Some(instance.robot.model.description.to_toml());
    episode
}

/// The one step of a scan whose robot stands still: `scene`'s joint, link and object state.
fn still_step(scene: &Scene) -> Step {
    Step {
        time_ns: 0,
        joints: scene.joint_state(),
        links: scene.link_poses().into_iter().collect(),
        objects: scene.object_poses(),
    }
}

/// A fixed-camera scan: the policy rig's fixed cameras, `frames` frames each from where they
/// stand (one rendering per camera, then each frame its own sensor noise, as a still camera
/// records), the robot at rest (one step).
fn record_fixed_scan(
    instance: &TaskInstance,
    scene: &Scene,
    view: &SceneView,
    options: &ScanOptions,
    frames: usize,
) -> Result<Episode, SimError> {
    if frames == 0 {
        return Err(SimError::InvalidObject {
            object: "scan".into(),
            problem: "a fixed-camera scan needs at least one frame per camera".into(),
        });
    }
    let mut episode = scan_episode(instance);
    episode.steps.push(still_step(scene));
    let items = view.items(scene);
    let rig = CameraRig::default();
    let mut index = 0u64;
    for (c, (name, pose, fov)) in rig.fixed.iter().enumerate() {
        let camera = CameraFrame {
            name: name.clone(),
            t_world_camera: *pose,
            intrinsics: PinholeIntrinsics::from_vertical_fov(*fov, options.width, options.height),
            width: options.width,
            height: options.height,
        };
        let mut o = view.options.clone();
        o.seed = c as u64;
        let still = render(&camera, &items, &o);
        let mut list = Vec::with_capacity(frames);
        for f in 0..frames {
            // The renderer's own depth noise (`depth_noise`) is seeded per frame too.
            let (rgb, depth, mask) = if o.depth_noise > 0.0 {
                o.seed = index;
                render(&camera, &items, &o)
            } else {
                still.clone()
            };
            let mut obs = CameraObservation {
                time_ns: (f as u64 + 1) * 33_333_333 + c as u64 * 1_000_000,
                camera: camera.clone(),
                rgb: Some(rgb),
                depth: Some(depth),
                mask: Some(mask),
            };
            options.sensor.apply(&mut obs, index);
            index += 1;
            list.push(obs);
        }
        episode.observations.insert(name.clone(), list);
    }
    Ok(episode)
}

/// A wrist-camera scan: the hand camera aimed at the table centre from two rings of poses
/// around it (28 cm out at 42 cm up, then 16 cm out at 56 cm up), each reached by IK from the
/// previous; the arm's joint state at every frame is a step. Poses IK cannot reach are skipped.
fn record_wrist_scan(
    instance: &TaskInstance,
    scene: &Scene,
    view: &SceneView,
    options: &ScanOptions,
) -> Result<Episode, SimError> {
    let model = &instance.robot.model;
    let wrist = model.wrist_link();
    let rig = CameraRig::default();
    let (t_hand_camera, fov) = rig.wrist.expect("the default rig has a wrist camera");
    let start = scene.joint_state();
    let rest_links: BTreeMap<String, Pose> = model.link_poses_for(&start).into_iter().collect();
    let t_hand_tcp =
        rest_links[wrist].inverse() * rest_links[&model.description.tcp.link] * model.tcp_offset;
    let mut episode = scan_episode(instance);
    let objects = scene.object_poses();
    let centre = Point3::new(0.45, 0.0, 0.0);
    let arm = model.arm_joint_names();
    let mut seed: Vec<f64> = arm
        .iter()
        .map(|n| start.position(n).unwrap_or(0.0))
        .collect();
    let mut list = Vec::with_capacity(options.views);
    let ik = drema_sim::robot::IkOptions::default();
    for i in 0..options.views {
        let half = options.views.div_ceil(2).max(1);
        let (ring, k) = if i < half { (0, i) } else { (1, i - half) };
        let n = if ring == 0 {
            half
        } else {
            options.views - half
        };
        let (radius, height) = if ring == 0 {
            (0.28, 0.42)
        } else {
            (0.16, 0.56)
        };
        let angle = std::f64::consts::TAU * (k as f64 + 0.5 * ring as f64) / n.max(1) as f64
            - std::f64::consts::PI;
        let out = Vector3::new(angle.cos(), angle.sin(), 0.0);
        let eye = centre + radius * out + Vector3::new(0.0, 0.0, height);
        // Image "up" points away from the centre, so the hand turns with the azimuth.
        let camera = look_at(eye, centre, out);
        let tcp = camera * t_hand_camera.inverse() * t_hand_tcp;
        let Ok(solution) = model.inverse_kinematics(&tcp, &seed, &ik) else {
            continue;
        };
        seed = solution.q.clone();
        let mut joints = start.clone();
        for (name, q) in arm.iter().zip(&solution.q) {
            if let Some(k) = joints.names.iter().position(|n| n == name) {
                joints.positions[k] = *q;
            }
        }
        let links: BTreeMap<String, Pose> = model.link_poses_for(&joints).into_iter().collect();
        let frame = CameraFrame {
            name: "wrist".into(),
            t_world_camera: links[wrist] * t_hand_camera,
            intrinsics: PinholeIntrinsics::from_vertical_fov(fov, options.width, options.height),
            width: options.width,
            height: options.height,
        };
        let items = view.items_at(&objects, &links, &Pose::identity());
        let mut o = view.options.clone();
        o.seed = i as u64;
        let (rgb, depth, mask) = render(&frame, &items, &o);
        let time_ns = (list.len() as u64 + 1) * 500_000_000;
        episode.steps.push(Step {
            time_ns,
            joints,
            links,
            objects: objects.clone(),
        });
        let mut obs = CameraObservation {
            time_ns,
            camera: frame,
            rgb: Some(rgb),
            depth: Some(depth),
            mask: Some(mask),
        };
        options.sensor.apply(&mut obs, i as u64);
        list.push(obs);
    }
    if list.is_empty() {
        return Err(SimError::InvalidObject {
            object: "scan".into(),
            problem: "no wrist-scan pose is reachable".into(),
        });
    }
    episode.observations.insert("wrist".into(), list);
    Ok(episode)
}
