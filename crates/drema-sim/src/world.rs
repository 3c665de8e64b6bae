//! The world model: what `build` makes from a scan and `generate` acts in — per-object
//! Gaussians, meshes and convex collider parts, background Gaussians, a table slab, and the
//! robot (its URDF, scan-time joint state and Gaussians bound to its links) — and its directory
//! on disk (`world.json` plus PLY and OBJ files, paths relative to the manifest; DESIGN.md).
//!
//! Frames: object Gaussians, meshes and colliders are in the object frame, whose origin is the
//! reconstructed solid's volume centroid and whose axes are the world's at scan time
//! (`pose` = `T_world_object`); robot Gaussians are in their link's frame; background Gaussians
//! and the table in the world frame. Metres, kilograms.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use drema_core::camera::{CameraFrame, PinholeIntrinsics};
use drema_core::episode::{JointState, ObjectStates};
use drema_core::geometry::{Pose, PoseRecord};
use drema_splat::cloud::GaussianCloud;
use drema_splat::ply::{read_ply, write_ply};
use drema_splat::render::{RenderOptions, RenderOutput, render};
use drema_splat::tsdf::Mesh;
use serde::{Deserialize, Serialize};

use crate::SimError;
use crate::physics::{ColliderKind, MassSpec, ObjectSpec, Scene, SceneOptions, Shape, TableSpec};
use crate::robot::{PackageResolver, RobotConfig, RobotModel};

/// Instance label of the robot in masks and Gaussian labels (objects are 1, 2, …; the table and
/// background 0).
pub const ROBOT_LABEL: u16 = 1000;

/// The manifest's `format` string.
pub const WORLD_FORMAT: &str = "drema.world";
/// The manifest version this build writes and reads.
pub const WORLD_VERSION: u32 = 1;

/// `world.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WorldManifest {
    /// Always [`WORLD_FORMAT`].
    pub format: String,
    /// [`WORLD_VERSION`].
    pub version: u32,
    /// drema version that wrote it.
    pub drema_version: String,
    /// The scan it was built from (as given to `build`), its task and instruction.
    pub source: SourceRecord,
    /// The table slab.
    pub table: TableRecord,
    /// The objects, label order (labels 1, 2, …).
    pub objects: Vec<ObjectRecord>,
    /// Background Gaussians PLY (world frame).
    pub background: String,
    /// The robot, when the scan had one.
    pub robot: Option<RobotRecord>,
    /// The scan's cameras (one per view).
    pub scan_cameras: Vec<CameraRecord>,
    /// Per policy camera, the fraction of its pixels the world model covers (alpha > 0.5).
    pub coverage: Vec<CoverageRecord>,
    /// How it was built.
    pub build: BuildRecord,
}

/// Where a world model came from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SourceRecord {
    /// Scan file as given.
    pub scan: String,
    /// Task name from the scan's metadata.
    pub task: String,
    /// Language instruction from the scan's metadata.
    pub instruction: String,
    /// Trained splats PLY given with `--splats`, if any.
    pub splats: Option<String>,
}

/// The table: plane `n·x + d = 0` (n unit, pointing up, world frame), the convex hull of its
/// points on that plane (world, metres, counter-clockwise seen from above) and the slab below.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TableRecord {
    /// `[nx, ny, nz, d]`.
    pub plane: [f64; 4],
    /// Hull vertices on the plane.
    pub hull: Vec<[f64; 3]>,
    /// Slab thickness below the plane, metres.
    pub thickness: f64,
    /// Coulomb friction.
    pub friction: f64,
    /// Fraction of the RANSAC sample on the plane.
    pub inlier_fraction: f64,
}

/// One object.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObjectRecord {
    /// Unique name (the scan's mask label name when it has one, else `object_N`).
    pub name: String,
    /// Instance label in renders (1-based).
    pub label: u16,
    /// Gaussians PLY, object frame.
    pub gaussians: String,
    /// Closed surface mesh OBJ, object frame.
    pub mesh: String,
    /// Convex collider parts OBJ (one `o` group per part), object frame.
    pub collider: String,
    /// `T_world_object` at scan time (position = volume centroid).
    pub pose: PoseRecord,
    /// Mass, kg (density × mesh volume unless configured).
    pub mass: f64,
    /// Mesh volume, m³.
    pub volume: f64,
    /// Coulomb friction.
    pub friction: f64,
    /// Restitution.
    pub restitution: f64,
    /// Never moves.
    pub fixed: bool,
    /// Takes part in contacts (flat markers do not).
    pub collidable: bool,
    /// Seconds its reconstruction took.
    pub build_seconds: f64,
}

/// The robot.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotRecord {
    /// URDF file.
    pub urdf: String,
    /// `T_world_base`.
    pub base: PoseRecord,
    /// Joint names at scan time.
    pub joint_names: Vec<String>,
    /// Joint positions at scan time (rad or m).
    pub joint_positions: Vec<f64>,
    /// Gaussians PLY: each Gaussian in its link's frame, its label the index into `links`.
    pub gaussians: String,
    /// Link names by Gaussian label.
    pub links: Vec<String>,
}

/// A pinhole camera (no distortion is kept: scans are undistorted on input).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraRecord {
    /// Name.
    pub name: String,
    /// `T_world_camera` (OpenCV optical frame).
    pub pose: PoseRecord,
    /// Focal lengths and principal point, pixels.
    pub fx: f64,
    /// See `fx`.
    pub fy: f64,
    /// See `fx`.
    pub cx: f64,
    /// See `fx`.
    pub cy: f64,
    /// Image size, pixels.
    pub width: u32,
    /// See `width`.
    pub height: u32,
}

impl CameraRecord {
    /// The record of `camera`.
    pub fn of(camera: &CameraFrame) -> Self {
        let k = &camera.intrinsics;
        Self {
            name: camera.name.clone(),
            pose: PoseRecord::from_pose(&camera.t_world_camera),
            fx: k.fx,
            fy: k.fy,
            cx: k.cx,
            cy: k.cy,
            width: camera.width,
            height: camera.height,
        }
    }

    /// Back to a camera frame.
    pub fn to_camera(&self) -> Result<CameraFrame, String> {
        Ok(CameraFrame {
            name: self.name.clone(),
            t_world_camera: self.pose.to_pose().map_err(|e| e.to_string())?,
            intrinsics: PinholeIntrinsics::new(self.fx, self.fy, self.cx, self.cy),
            width: self.width,
            height: self.height,
        })
    }
}

/// Coverage of one policy camera.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CoverageRecord {
    /// Camera name.
    pub camera: String,
    /// Fraction of pixels with rendered alpha > 0.5, 0–1.
    pub fraction: f64,
}

/// Build settings and timing.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BuildRecord {
    /// Wall time of the whole build, seconds.
    pub seconds: f64,
    /// Views used.
    pub views: usize,
    /// Whether objects came from the scan's masks (else from clustering).
    pub from_masks: bool,
    /// TSDF voxel, metres.
    pub tsdf_voxel: f64,
    /// Object Gaussian voxel, metres.
    pub object_voxel: f64,
    /// Background Gaussian voxel, metres.
    pub background_voxel: f64,
    /// Warnings the build printed.
    pub warnings: Vec<String>,
}

/// Everything wrong with a world-model directory, naming the file.
#[derive(Debug, thiserror::Error)]
pub enum WorldError {
    /// A file could not be read or written.
    #[error("{path}: {problem}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        problem: String,
    },
    /// `world.json` is not a valid manifest.
    #[error("{path}: {problem}")]
    Manifest {
        /// The manifest.
        path: PathBuf,
        /// What is wrong.
        problem: String,
    },
    /// A Gaussian PLY is bad.
    #[error(transparent)]
    Splat(#[from] drema_splat::SplatError),
    /// The robot or an object cannot be simulated.
    #[error(transparent)]
    Sim(#[from] SimError),
}

/// One loaded object.
#[derive(Debug, Clone)]
pub struct WorldObject {
    /// Its manifest entry.
    pub record: ObjectRecord,
    /// `T_world_object` at scan time.
    pub pose: Pose,
    /// Gaussians, object frame.
    pub gaussians: GaussianCloud,
    /// Surface mesh, object frame.
    pub mesh: Mesh,
    /// Convex collider parts, object frame.
    pub collider: Vec<Mesh>,
}

/// The loaded robot.
#[derive(Debug, Clone)]
pub struct WorldRobot {
    /// Its manifest entry.
    pub record: RobotRecord,
    /// The URDF text.
    pub urdf: String,
    /// The parsed model.
    pub model: RobotModel,
    /// `T_world_base`.
    pub base: Pose,
    /// Scan-time joint state.
    pub joints: JointState,
    /// Gaussians in link frames (label = index into `record.links`).
    pub gaussians: GaussianCloud,
}

/// A world model in memory.
#[derive(Debug, Clone)]
pub struct WorldModel {
    /// The manifest.
    pub manifest: WorldManifest,
    /// Objects in label order.
    pub objects: Vec<WorldObject>,
    /// Background Gaussians, world frame.
    pub background: GaussianCloud,
    /// The robot.
    pub robot: Option<WorldRobot>,
}

fn io(path: &Path, e: impl std::fmt::Display) -> WorldError {
    WorldError::Io {
        path: path.to_path_buf(),
        problem: e.to_string(),
    }
}

/// A relative manifest path that stays inside the world directory.
fn inside(dir: &Path, manifest: &Path, rel: &str) -> Result<PathBuf, WorldError> {
    let p = Path::new(rel);
    if p.is_absolute()
        || p.components()
            .any(|c| matches!(c, std::path::Component::ParentDir))
    {
        return Err(WorldError::Manifest {
            path: manifest.to_path_buf(),
            problem: format!("path {rel:?} leaves the world directory"),
        });
    }
    Ok(dir.join(p))
}

impl WorldModel {
    /// Loads `dir/world.json` and everything it names.
    pub fn load(dir: &Path) -> Result<Self, WorldError> {
        let manifest_path = dir.join("world.json");
        let text = std::fs::read_to_string(&manifest_path).map_err(|e| io(&manifest_path, e))?;
        let bad = |problem: String| WorldError::Manifest {
            path: manifest_path.clone(),
            problem,
        };
        let manifest: WorldManifest =
            serde_json::from_str(&text).map_err(|e| bad(format!("not a world manifest: {e}")))?;
        if manifest.format != WORLD_FORMAT {
            return Err(bad(format!(
                "format is {:?}, expected {WORLD_FORMAT:?}",
                manifest.format
            )));
        }
        if manifest.version != WORLD_VERSION {
            return Err(bad(format!(
                "world version {} is not supported (this drema reads {WORLD_VERSION})",
                manifest.version
            )));
        }
        let mut objects = Vec::new();
        for o in &manifest.objects {
            let pose = o
                .pose
                .to_pose()
                .map_err(|e| bad(format!("object {}: {e}", o.name)))?;
            let gaussians = read_ply(&inside(dir, &manifest_path, &o.gaussians)?)?;
            let mesh_path = inside(dir, &manifest_path, &o.mesh)?;
            let mesh_text = std::fs::read_to_string(&mesh_path).map_err(|e| io(&mesh_path, e))?;
            let mesh = Mesh::from_obj(&mesh_path.display().to_string(), &mesh_text)?
                .into_iter()
                .next()
                .unwrap_or_default();
            let collider_path = inside(dir, &manifest_path, &o.collider)?;
            let collider_text =
                std::fs::read_to_string(&collider_path).map_err(|e| io(&collider_path, e))?;
            let collider = Mesh::from_obj(&collider_path.display().to_string(), &collider_text)?;
            if !(o.mass.is_finite() && o.mass > 0.0) {
                return Err(bad(format!(
                    "object {}: mass {} is not positive",
                    o.name, o.mass
                )));
            }
            objects.push(WorldObject {
                record: o.clone(),
                pose,
                gaussians,
                mesh,
                collider,
            });
        }
        let background = read_ply(&inside(dir, &manifest_path, &manifest.background)?)?;
        let robot = match &manifest.robot {
            None => None,
            Some(r) => {
                let urdf_path = inside(dir, &manifest_path, &r.urdf)?;
                let urdf = std::fs::read_to_string(&urdf_path).map_err(|e| io(&urdf_path, e))?;
                let model = robot_model(&urdf, &urdf_path)?;
                let gaussians = read_ply(&inside(dir, &manifest_path, &r.gaussians)?)?;
                if r.joint_names.len() != r.joint_positions.len() {
                    return Err(bad(
                        "robot joint names and positions differ in length".into()
                    ));
                }
                Some(WorldRobot {
                    base: r
                        .base
                        .to_pose()
                        .map_err(|e| bad(format!("robot base: {e}")))?,
                    joints: JointState::from_positions(
                        r.joint_names.clone(),
                        r.joint_positions.clone(),
                    ),
                    record: r.clone(),
                    urdf,
                    model,
                    gaussians,
                })
            }
        };
        Ok(Self {
            manifest,
            objects,
            background,
            robot,
        })
    }

    /// Writes the model into `dir` atomically: everything goes to a fresh folder beside it,
    /// which then replaces `dir` (an existing `dir` must be a world directory or empty).
    pub fn save(&self, dir: &Path) -> Result<(), WorldError> {
        if dir.exists() {
            let empty = std::fs::read_dir(dir)
                .map_err(|e| io(dir, e))?
                .next()
                .is_none();
            if !empty && !dir.join("world.json").is_file() {
                return Err(io(
                    dir,
                    "exists and is not a world directory (no world.json); refusing to replace it",
                ));
            }
        }
        let parent = match dir.parent() {
            Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
            _ => PathBuf::from("."),
        };
        std::fs::create_dir_all(&parent).map_err(|e| io(&parent, e))?;
        let tmp = tempfile::Builder::new()
            .prefix(".drema-world-")
            .tempdir_in(&parent)
            .map_err(|e| io(&parent, e))?;
        let root = tmp.path();
        for sub in ["objects", "robot"] {
            std::fs::create_dir_all(root.join(sub)).map_err(|e| io(&root.join(sub), e))?;
        }
        let write = |rel: &str, bytes: &[u8]| -> Result<(), WorldError> {
            let p = root.join(rel);
            std::fs::write(&p, bytes).map_err(|e| io(&p, e))
        };
        for o in &self.objects {
            write_ply(&root.join(&o.record.gaussians), &o.gaussians)?;
            write(
                &o.record.mesh,
                o.mesh
                    .to_obj(&format!(
                        "drema world model: {} surface, object frame, metres",
                        o.record.name
                    ))
                    .as_bytes(),
            )?;
            let mut text = format!(
                "# drema world model: {} collider, {} convex parts, object frame, metres\n",
                o.record.name,
                o.collider.len()
            );
            let mut base = 0u32;
            for (k, part) in o.collider.iter().enumerate() {
                text.push_str(&format!("o part_{k}\n"));
                for v in &part.vertices {
                    text.push_str(&format!("v {:.6} {:.6} {:.6}\n", v[0], v[1], v[2]));
                }
                for t in &part.triangles {
                    text.push_str(&format!(
                        "f {} {} {}\n",
                        base + t[0] + 1,
                        base + t[1] + 1,
                        base + t[2] + 1
                    ));
                }
                base += part.vertices.len() as u32;
            }
            write(&o.record.collider, text.as_bytes())?;
        }
        write_ply(&root.join(&self.manifest.background), &self.background)?;
        if let Some(r) = &self.robot {
            write(&r.record.urdf, r.urdf.as_bytes())?;
            write_ply(&root.join(&r.record.gaussians), &r.gaussians)?;
        }
        let json = serde_json::to_string_pretty(&self.manifest)
            .map_err(|e| io(&root.join("world.json"), e))?;
        write("world.json", json.as_bytes())?;
        let staged = tmp.keep();
        let old = parent.join(format!(
            ".drema-world-old-{}",
            dir.file_name()
                .map_or("world".into(), |n| n.to_string_lossy().into_owned())
        ));
        if dir.exists() {
            let _ = std::fs::remove_dir_all(&old);
            std::fs::rename(dir, &old).map_err(|e| io(dir, e))?;
        }
        std::fs::rename(&staged, dir).map_err(|e| io(dir, e))?;
        if old.exists() {
            std::fs::remove_dir_all(&old).map_err(|e| io(&old, e))?;
        }
        Ok(())
    }

    /// Object poses at scan time, by name.
    pub fn initial_object_poses(&self) -> ObjectStates {
        self.objects
            .iter()
            .map(|o| (o.record.name.clone(), o.pose))
            .collect()
    }

    /// `T_world_link` of every robot link at scan time (empty without a robot).
    pub fn initial_link_poses(&self) -> Vec<(String, Pose)> {
        self.robot.as_ref().map_or_else(Vec::new, |r| {
            r.model
                .link_poses_for(&r.joints)
                .into_iter()
                .map(|(n, t)| (n, r.base * t))
                .collect()
        })
    }

    /// All Gaussians in the world frame with objects at `objects` (missing ones at their scan
    /// pose) and robot links at `links` (missing ones drop their Gaussians): labels are the
    /// object labels, [`ROBOT_LABEL`] for the robot and 0 for the background.
    pub fn compose(&self, objects: &ObjectStates, links: &[(String, Pose)]) -> GaussianCloud {
        self.compose_with(&self.background, objects, links)
    }

    /// [`WorldModel::compose`] with another background (a transformed or augmented copy of
    /// [`WorldModel::background`], world frame).
    pub fn compose_with(
        &self,
        background: &GaussianCloud,
        objects: &ObjectStates,
        links: &[(String, Pose)],
    ) -> GaussianCloud {
        let mut out = background.clone();
        out.labels = Some(vec![0; out.len()]);
        let sh = out.sh_degree;
        for o in &self.objects {
            let mut g = o.gaussians.clone();
            let pose = objects.get(&o.record.name).unwrap_or(&o.pose);
            g.transform(pose, None);
            g.labels = Some(vec![o.record.label; g.len()]);
            append(&mut out, &g, sh);
        }
        if let Some(r) = &self.robot {
            let poses: BTreeMap<&str, &Pose> = links.iter().map(|(n, p)| (n.as_str(), p)).collect();
            for (k, link) in r.record.links.iter().enumerate() {
                let Some(pose) = poses.get(link.as_str()) else {
                    continue;
                };
                let mut g = subset(&r.gaussians, |i| {
                    r.gaussians
                        .labels
                        .as_ref()
                        .is_some_and(|l| l[i] as usize == k)
                });
                g.transform(pose, None);
                g.labels = Some(vec![ROBOT_LABEL; g.len()]);
                append(&mut out, &g, sh);
            }
        }
        out
    }

    /// Renders the scan-time state from `cameras` on the CPU reference renderer.
    pub fn render(&self, cameras: &[CameraFrame], options: &RenderOptions) -> Vec<RenderOutput> {
        let cloud = self.compose(&self.initial_object_poses(), &self.initial_link_poses());
        render(&cloud, cameras, options)
    }

    /// Renders the scan-time state from `cameras` with `renderer` (any backend).
    pub fn render_with(
        &self,
        renderer: &dyn drema_splat::render::Renderer,
        cameras: &[CameraFrame],
        options: &RenderOptions,
    ) -> Result<Vec<RenderOutput>, drema_splat::SplatError> {
        let cloud = self.compose(&self.initial_object_poses(), &self.initial_link_poses());
        renderer.render(&cloud, cameras, options)
    }

    /// A physics scene of the model at scan time: the table slab, the objects (convex collider
    /// parts, manifest masses) and the robot at its scan joint state.
    pub fn scene(&self, options: &SceneOptions) -> Result<Scene, SimError> {
        self.scene_transformed(options, &Pose::identity(), &Pose::identity(), None, &[])
    }

    /// A physics scene with the table moved by `t_table` and every object by `t_objects`
    /// (world-frame isometries applied on the left), the robot at `joints` (by name; the scan
    /// state when `None`) and `extra` objects added (distractors).
    pub fn scene_transformed(
        &self,
        options: &SceneOptions,
        t_table: &Pose,
        t_objects: &Pose,
        joints: Option<&JointState>,
        extra: &[ObjectSpec],
    ) -> Result<Scene, SimError> {
        let mut scene = Scene::new(options);
        scene.add_table(&self.table_spec(t_table));
        for o in &self.objects {
            let mut spec = self.object_spec(o)?;
            spec.pose = t_objects * spec.pose;
            scene.add_object(&spec)?;
        }
        for spec in extra {
            scene.add_object(spec)?;
        }
        if let Some(r) = &self.robot {
            let state = joints.unwrap_or(&r.joints);
            let arm: Vec<f64> = r
                .model
                .arm_joint_names()
                .iter()
                .map(|n| state.position(n).or(r.joints.position(n)).unwrap_or(0.0))
                .collect();
            scene.add_robot(&r.model, r.base, &arm)?;
            let gripper = r
                .model
                .gripper
                .first()
                .and_then(|g| state.position(&g.name))
                .unwrap_or(r.model.config.gripper_open);
            scene.set_robot_configuration(&arm, gripper)?;
        }
        Ok(scene)
    }

    /// The table slab as a box: the smallest rectangle around the hull in the table plane
    /// (rapier keeps small objects at rest on a box far better than on a many-sided hull),
    /// moved by `t_table`.
    pub fn table_spec(&self, t_table: &Pose) -> TableSpec {
        let t = &self.manifest.table;
        let n = nalgebra::Vector3::new(t.plane[0], t.plane[1], t.plane[2]).normalize();
        let q0 = nalgebra::UnitQuaternion::rotation_between(&nalgebra::Vector3::z(), &n)
            .unwrap_or_else(nalgebra::UnitQuaternion::identity);
        let (e1, e2) = (q0 * nalgebra::Vector3::x(), q0 * nalgebra::Vector3::y());
        let pts: Vec<(f64, f64)> = t
            .hull
            .iter()
            .map(|p| {
                let v = nalgebra::Vector3::from(*p);
                (v.dot(&e1), v.dot(&e2))
            })
            .collect();
        // Rotating calipers: one side of the minimal rectangle lies on a hull edge.
        let mut best = (f64::INFINITY, 0.0, [0.0; 2], [0.0; 2]);
        for i in 0..pts.len() {
            let (a, b) = (pts[i], pts[(i + 1) % pts.len()]);
            let angle = (b.1 - a.1).atan2(b.0 - a.0);
            let (c, s) = (angle.cos(), angle.sin());
            let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
            for p in &pts {
                let r = [c * p.0 + s * p.1, -s * p.0 + c * p.1];
                for k in 0..2 {
                    lo[k] = lo[k].min(r[k]);
                    hi[k] = hi[k].max(r[k]);
                }
            }
            let area = (hi[0] - lo[0]) * (hi[1] - lo[1]);
            if area < best.0 {
                best = (area, angle, lo, hi);
            }
        }
        let (_, angle, lo, hi) = best;
        let (c, s) = (angle.cos(), angle.sin());
        let mid = [(lo[0] + hi[0]) / 2.0, (lo[1] + hi[1]) / 2.0];
        let centre_2d = (c * mid[0] - s * mid[1], s * mid[0] + c * mid[1]);
        let centre = e1 * centre_2d.0 + e2 * centre_2d.1 - n * t.plane[3];
        let axis = e1 * c + e2 * s;
        // Move it.
        let centre = t_table * nalgebra::Point3::from(centre);
        let n = t_table.rotation * n;
        let axis = t_table.rotation * axis;
        let q = nalgebra::UnitQuaternion::rotation_between(&nalgebra::Vector3::z(), &n)
            .unwrap_or_else(nalgebra::UnitQuaternion::identity);
        let yaw = axis
            .dot(&(q * nalgebra::Vector3::y()))
            .atan2(axis.dot(&(q * nalgebra::Vector3::x())));
        TableSpec {
            top_center: [centre.x, centre.y, centre.z],
            normal: [n.x, n.y, n.z],
            half_extents: [
                ((hi[0] - lo[0]) / 2.0).max(1e-3),
                ((hi[1] - lo[1]) / 2.0).max(1e-3),
            ],
            yaw,
            thickness: t.thickness,
            friction: t.friction,
        }
    }

    /// The physics description of an object.
    pub fn object_spec(&self, o: &WorldObject) -> Result<ObjectSpec, SimError> {
        let parts: Vec<(Pose, Shape)> = o
            .collider
            .iter()
            .filter(|p| p.vertices.len() >= 4)
            .map(|p| {
                (
                    Pose::identity(),
                    Shape::Mesh {
                        vertices: p.vertices.clone(),
                        triangles: p.triangles.clone(),
                    },
                )
            })
            .collect();
        if parts.is_empty() {
            return Err(SimError::InvalidObject {
                object: o.record.name.clone(),
                problem: "no collider part with at least four vertices".into(),
            });
        }
        Ok(ObjectSpec {
            name: o.record.name.clone(),
            shape: Shape::Compound(parts),
            collider: ColliderKind::ConvexHull,
            pose: o.pose,
            mass: MassSpec::Kilograms(o.record.mass),
            friction: o.record.friction,
            restitution: o.record.restitution,
            fixed: o.record.fixed,
            collidable: o.record.collidable,
        })
    }
}

/// The robot model of a URDF text (the bundled Panda's configuration when its TCP link exists,
/// else the URDF's last link).
pub(crate) fn robot_model(urdf: &str, path: &Path) -> Result<RobotModel, SimError> {
    let dir = path.parent().unwrap_or(Path::new("."));
    let resolver = PackageResolver::new(Vec::<PathBuf>::new());
    RobotModel::from_urdf_str(urdf, dir, &resolver, RobotConfig::panda("panda_tcp")).map_err(|e| {
        match e {
            SimError::Urdf { problem, .. } => SimError::Urdf {
                file: path.display().to_string(),
                problem,
            },
            other => other,
        }
    })
}

/// Gaussians `i` of `cloud` for which `keep(i)` holds.
pub(crate) fn subset(cloud: &GaussianCloud, keep: impl Fn(usize) -> bool) -> GaussianCloud {
    let mut out = GaussianCloud::new(cloud.kind, cloud.sh_degree);
    let labels = cloud.labels.as_ref();
    for i in 0..cloud.len() {
        if keep(i) {
            out.push(
                cloud.means[i],
                cloud.log_scales[i],
                cloud.rotations[i],
                cloud.opacity_logits[i],
                cloud.sh_of(i),
                labels.map(|l| l[i]),
            );
        }
    }
    out
}

/// Appends `g` to `out`, padding or truncating SH coefficients to `out`'s degree.
pub(crate) fn append(out: &mut GaussianCloud, g: &GaussianCloud, sh_degree: usize) {
    let n = (sh_degree + 1) * (sh_degree + 1);
    let mut coeffs = vec![[0.0f32; 3]; n];
    for i in 0..g.len() {
        let src = g.sh_of(i);
        for (k, c) in coeffs.iter_mut().enumerate() {
            *c = src.get(k).copied().unwrap_or([0.0; 3]);
        }
        out.push(
            g.means[i],
            g.log_scales[i],
            g.rotations[i],
            g.opacity_logits[i],
            &coeffs,
            g.labels.as_ref().map(|l| l[i]).or(Some(0)),
        );
    }
}
