//! `build` (real2sim): from an RGB-D scan in the episode format to an object-centric world model
//! ([`crate::world`]). The steps, in order:
//!
//! 1. **Views**: every camera observation with RGB and depth; too few views, a view without
//!    depth, or camera poses that do not agree with their neighbours (depth reprojected into the
//!    next view) refuse the scan with a [`BuildError`] naming the file and the view.
//! 2. **Robot**: the URDF (the scan's attachment, else the bundled Panda) posed at the scan's
//!    joint state; back-projected points within `robot_margin` of its link geometry are the
//!    robot's, not the scene's.
//! 3. **Table**: RANSAC plane (seeded) on the remaining points, refined by least squares; the
//!    convex hull of its inliers is the slab's outline.
//! 4. **Objects**: from the scan's instance masks (any segmenter: per-view labels are matched
//!    across views by 3D overlap, so they need not agree) or, without masks, by Euclidean
//!    clustering of the points above the table on a voxel grid; both give per-view object-label
//!    images.
//! 5. **Per object**: TSDF fusion of its masked depth (other pixels carve free space), marching
//!    cubes, cut at the table plane so the unseen bottom is closed flat against the table;
//!    convex decomposition (parry's VHACD) for the collider; mass = density × volume; surfel
//!    Gaussians from its pixels, fused by voxel downsampling. Flat markers (lower than
//!    `flat_height`) become fixed, non-colliding thin prisms.
//! 6. **Background and robot Gaussians**: the remaining pixels, minus the neighbourhoods of the
//!    objects and the robot; the robot's pixels go to the nearest link, in that link's frame.
//!    Or, with `splats`, a trained 3DGS/2DGS cloud is split the same way by multi-view mask
//!    voting.
//! 7. **Coverage** of each policy camera by the finished model.

use std::collections::{BTreeMap, HashMap, HashSet};
use std::time::Instant;

use drema_core::camera::CameraFrame;
use drema_core::episode::{Episode, EpisodeKind, JointState};
use drema_core::geometry::{Pose, PoseRecord};
use drema_core::image::{DepthImage, RgbImage};
use drema_splat::cloud::GaussianCloud;
use drema_splat::recon::{SurfelFusion, SurfelOptions};
use drema_splat::render::RenderOptions;
use drema_splat::tsdf::{Mesh, PixelClass, TsdfGrid};
use kiddo::{ImmutableKdTree, SquaredEuclidean};
use nalgebra::{
    Isometry3, Matrix3, Point2, Point3, SymmetricEigen, Translation3, UnitQuaternion, Vector3,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rapier3d_urdf::urdf_rs;
use rayon::prelude::*;

use crate::robot::{PANDA_URDF, RobotModel};
use crate::world::{
    BuildRecord, CameraRecord, CoverageRecord, ObjectRecord, RobotRecord, SourceRecord,
    TableRecord, WORLD_FORMAT, WORLD_VERSION, WorldManifest, WorldModel, WorldObject, WorldRobot,
    robot_model, subset,
};

/// Build settings (defaults from DESIGN.md and the paper where they give one).
#[derive(Debug, Clone)]
pub struct BuildOptions {
    /// Fewest views accepted.
    pub min_views: usize,
    /// Smallest fraction of a view's reprojected depth that must agree with a neighbouring
    /// view for its pose to count as consistent.
    pub min_pose_agreement: f64,
    /// Pixel stride for the point analyses (robot, table, segmentation).
    pub stride: u32,
    /// Use the scan's masks when it has them (else cluster).
    pub use_masks: bool,
    /// RANSAC iterations and inlier distance, metres.
    pub ransac_iterations: usize,
    /// See `ransac_iterations`.
    pub plane_tolerance: f64,
    /// Seed of every random step.
    pub seed: u64,
    /// Table slab thickness, metres.
    pub table_thickness: f64,
    /// Points closer than this to the robot's geometry are the robot's, metres (0.02).
    pub robot_margin: f64,
    /// Background Gaussians closer than this to an object are dropped, metres (0.01).
    pub object_margin: f64,
    /// Clustering: lowest height above the table, metres.
    pub min_object_height: f64,
    /// Clustering voxel, metres.
    pub cluster_voxel: f64,
    /// Clustering: fewest voxels of an object.
    pub min_cluster_voxels: usize,
    /// TSDF voxel and truncation, metres.
    pub tsdf_voxel: f64,
    /// See `tsdf_voxel`.
    pub truncation: f64,
    /// Objects lower than this above the table are flat markers, metres.
    pub flat_height: f64,
    /// Gaussian fusion voxel of objects, background and robot, metres.
    pub object_voxel: f64,
    /// See `object_voxel`.
    pub background_voxel: f64,
    /// See `object_voxel`.
    pub robot_voxel: f64,
    /// Object density, kg/m³, for mass = density × volume.
    pub density: f64,
    /// Friction of objects and table.
    pub friction: f64,
    /// Objects (by name) that never move.
    pub fixed_objects: Vec<String>,
    /// Largest number of convex collider parts per object.
    pub max_convex_parts: u32,
    /// Trained Gaussians to use instead of surfels (world frame): split by mask voting.
    pub splats: Option<(String, GaussianCloud)>,
    /// Policy cameras whose coverage is reported.
    pub policy_cameras: Vec<CameraFrame>,
}

impl Default for BuildOptions {
    fn default() -> Self {
        let policy_cameras = crate::rig::CameraRig::default().fixed_frames();
        Self {
            min_views: 8,
            min_pose_agreement: 0.5,
            stride: 2,
            use_masks: true,
            ransac_iterations: 400,
            plane_tolerance: 0.004,
            seed: 0,
            table_thickness: 0.05,
            robot_margin: 0.02,
            object_margin: 0.01,
            min_object_height: 0.004,
            cluster_voxel: 0.003,
            min_cluster_voxels: 40,
            tsdf_voxel: 0.002,
            truncation: 0.006,
            flat_height: 0.006,
            object_voxel: 0.002,
            background_voxel: 0.005,
            robot_voxel: 0.004,
            density: 700.0,
            friction: 0.5,
            fixed_objects: Vec::new(),
            max_convex_parts: 8,
            splats: None,
            policy_cameras,
        }
    }
}

/// The stages `build` reports progress in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum BuildStage {
    /// Checking views and camera poses.
    Views,
    /// Robot removal, table plane and segmentation.
    Segmentation,
    /// Meshes, colliders and Gaussians of each object (`done` of `total` objects).
    Objects,
    /// Background and robot Gaussians.
    Background,
    /// Coverage of the policy cameras.
    Coverage,
}

/// One progress event.
#[derive(Debug, Clone, serde::Serialize)]
pub struct BuildEvent {
    /// The stage.
    pub stage: BuildStage,
    /// Units of work done in it.
    pub done: usize,
    /// Units in it.
    pub total: usize,
    /// What it is doing, for people.
    pub message: String,
}

/// Why a scan cannot be built.
#[derive(Debug, thiserror::Error)]
pub enum BuildError {
    /// The scan does not have enough views with RGB and depth.
    #[error("{file}: {found} views with RGB and depth, at least {needed} are needed")]
    TooFewViews {
        /// The scan.
        file: String,
        /// Views found.
        found: usize,
        /// Views needed.
        needed: usize,
    },
    /// A view lacks depth or colour.
    #[error("{file}: view {index} of camera {camera} has no {what}")]
    MissingImage {
        /// The scan.
        file: String,
        /// Camera name.
        camera: String,
        /// View index within that camera.
        index: usize,
        /// `depth` or `RGB`.
        what: &'static str,
    },
    /// A view's camera pose disagrees with its neighbours' (its depth does not reproject onto
    /// theirs).
    #[error(
        "{file}: the camera pose of view {view} disagrees with its neighbours: only {:.0} % of its depth reprojects consistently (at least {:.0} % needed)",
        agreement * 100.0,
        threshold * 100.0
    )]
    PosesDisagree {
        /// The scan.
        file: String,
        /// View index (in scan order).
        view: usize,
        /// Its best agreement with a neighbour, 0–1.
        agreement: f64,
        /// The threshold.
        threshold: f64,
    },
    /// No table plane was found.
    #[error("{file}: no table plane: {problem}")]
    NoTable {
        /// The scan.
        file: String,
        /// Why.
        problem: String,
    },
    /// Anything else wrong with the scan.
    #[error("{file}: {problem}")]
    Scan {
        /// The scan.
        file: String,
        /// What is wrong.
        problem: String,
    },
    /// Reading the scan failed.
    #[error(transparent)]
    Format(#[from] drema_core::format::FormatError),
    /// The robot or an object cannot be simulated.
    #[error(transparent)]
    Sim(#[from] crate::SimError),
    /// A Gaussian cloud is bad.
    #[error(transparent)]
    Splat(#[from] drema_splat::SplatError),
}

struct View<'a> {
    camera: &'a CameraFrame,
    rgb: &'a RgbImage,
    depth: &'a DepthImage,
    mask: Option<&'a drema_core::image::MaskImage>,
}

/// A primitive of the robot's geometry in the world at scan time.
#[derive(Debug, Clone)]
struct Primitive {
    link: usize,
    world_to_local: Isometry3<f64>,
    shape: Prim,
    centre: Point3<f64>,
    radius: f64,
}

#[derive(Debug, Clone, Copy)]
enum Prim {
    Box([f64; 3]),
    Cylinder(f64, f64),
    Capsule(f64, f64),
    Sphere(f64),
}

impl Prim {
    /// Signed distance from `p` (primitive frame): negative inside.
    fn distance(self, p: &Point3<f64>) -> f64 {
        match self {
            Prim::Box(h) => {
                let q = Vector3::new(p.x.abs() - h[0], p.y.abs() - h[1], p.z.abs() - h[2]);
                q.map(|v| v.max(0.0)).norm() + q.max().min(0.0)
            }
            Prim::Cylinder(r, hh) => {
                let d = [p.x.hypot(p.y) - r, p.z.abs() - hh];
                d[0].max(d[1]).min(0.0) + d[0].max(0.0).hypot(d[1].max(0.0))
            }
            Prim::Capsule(r, hh) => {
                let z = p.z.clamp(-hh, hh);
                (p.coords - Vector3::new(0.0, 0.0, z)).norm() - r
            }
            Prim::Sphere(r) => p.coords.norm() - r,
        }
    }

    fn bounding_radius(self) -> f64 {
        match self {
            Prim::Box(h) => Vector3::from(h).norm(),
            Prim::Cylinder(r, hh) | Prim::Capsule(r, hh) => r.hypot(hh) + r,
            Prim::Sphere(r) => r,
        }
    }
}

/// The robot's links and geometry at scan time.
struct RobotGeometry {
    links: Vec<(String, Pose)>,
    primitives: Vec<Primitive>,
}

impl RobotGeometry {
    fn new(
        model: &RobotModel,
        base: &Pose,
        joints: &JointState,
        warnings: &mut Vec<String>,
    ) -> Self {
        let links: Vec<(String, Pose)> = model
            .link_poses_for(joints)
            .into_iter()
            .map(|(n, t)| (n, base * t))
            .collect();
        let mut primitives = Vec::new();
        for (k, (name, pose)) in links.iter().enumerate() {
            let Some(link) = model.urdf.links.iter().find(|l| &l.name == name) else {
                continue;
            };
            let geometries = link
                .visual
                .iter()
                .map(|v| (&v.origin, &v.geometry))
                .chain(link.collision.iter().map(|c| (&c.origin, &c.geometry)));
            for (origin, geometry) in geometries {
                let shape = match geometry {
                    urdf_rs::Geometry::Box { size } => {
                        Prim::Box([size[0] / 2.0, size[1] / 2.0, size[2] / 2.0])
                    }
                    urdf_rs::Geometry::Cylinder { radius, length } => {
                        Prim::Cylinder(*radius, length / 2.0)
                    }
                    urdf_rs::Geometry::Capsule { radius, length } => {
                        Prim::Capsule(*radius, length / 2.0)
                    }
                    urdf_rs::Geometry::Sphere { radius } => Prim::Sphere(*radius),
                    urdf_rs::Geometry::Mesh { filename, .. } => {
                        warnings.push(format!(
                            "robot link {name}: mesh {filename} is not used for robot removal (primitives only)"
                        ));
                        continue;
                    }
                };
                let [x, y, z] = origin.xyz.0;
                let [r, p, yaw] = origin.rpy.0;
                let local = Isometry3::from_parts(
                    Translation3::new(x, y, z),
                    UnitQuaternion::from_euler_angles(r, p, yaw),
                );
                let world = pose * local;
                primitives.push(Primitive {
                    link: k,
                    world_to_local: world.inverse(),
                    shape,
                    centre: Point3::from(world.translation.vector),
                    radius: shape.bounding_radius(),
                });
            }
        }
        Self { links, primitives }
    }

    /// Distance to the nearest primitive closer than `within` and its link, if any.
    fn nearest(&self, p: &Point3<f64>, within: f64) -> Option<(f64, usize)> {
        let mut best: Option<(f64, usize)> = None;
        for prim in &self.primitives {
            if (p - prim.centre).norm() - prim.radius > within {
                continue;
            }
            let d = prim.shape.distance(&(prim.world_to_local * p));
            if d <= within && best.is_none_or(|(b, _)| d < b) {
                best = Some((d, prim.link));
            }
        }
        best
    }
}

/// The table plane `[n, d]` (n unit, up) and the hull of its inliers.
#[derive(Debug, Clone)]
struct Table {
    normal: Vector3<f64>,
    d: f64,
    hull: Vec<Point3<f64>>,
    inlier_fraction: f64,
}

impl Table {
    fn height(&self, p: &Point3<f64>) -> f64 {
        self.normal.dot(&p.coords) + self.d
    }

    /// Whether `p`'s projection lies inside the hull, at least `margin` metres from its edges.
    fn contains(&self, p: &Point3<f64>, margin: f64) -> bool {
        let n = self.hull.len();
        (0..n).all(|i| {
            let a = self.hull[i];
            let b = self.hull[(i + 1) % n];
            let edge = b - a;
            let cross = edge.cross(&(p - a)).dot(&self.normal);
            cross / edge.norm().max(1e-12) >= margin
        })
    }
}

/// Back-projected points of one view (every `stride`-th pixel).
struct ViewPoints {
    points: Vec<Point3<f64>>,
    pixels: Vec<(u32, u32)>,
    robot: Vec<bool>,
}

/// Builds the world model of `scan` (`source` names it in errors and the manifest),
/// reporting progress to `progress`.
pub fn build(
    scan: &Episode,
    source: &str,
    options: &BuildOptions,
    progress: &mut dyn FnMut(BuildEvent),
) -> Result<WorldModel, BuildError> {
    let started = Instant::now();
    let file = source.to_string();
    let mut warnings = Vec::new();
    let mut say = |stage, done, total, message: String| {
        progress(BuildEvent {
            stage,
            done,
            total,
            message,
        })
    };

    // 1. Views.
    if scan.metadata.kind != EpisodeKind::Scan {
        return Err(BuildError::Scan {
            file,
            problem: "this is a demonstration episode (kind = episode), not a scan of a static scene (kind = scan)".into(),
        });
    }
    let mut views = Vec::new();
    for (name, list) in &scan.observations {
        for (index, o) in list.iter().enumerate() {
            let missing = |what| BuildError::MissingImage {
                file: file.clone(),
                camera: name.clone(),
                index,
                what,
            };
            let depth = o.depth.as_ref().ok_or_else(|| missing("depth"))?;
            let rgb = o.rgb.as_ref().ok_or_else(|| missing("RGB"))?;
            if o.camera.intrinsics.validate().is_err()
                || rgb.width() != o.camera.width
                || depth.width() != o.camera.width
                || rgb.height() != o.camera.height
                || depth.height() != o.camera.height
            {
                return Err(BuildError::Scan {
                    file: file.clone(),
                    problem: format!(
                        "view {index} of camera {name}: image sizes or intrinsics do not match its calibration"
                    ),
                });
            }
            views.push(View {
                camera: &o.camera,
                rgb,
                depth,
                mask: o.mask.as_ref(),
            });
        }
    }
    if views.len() < options.min_views {
        return Err(BuildError::TooFewViews {
            file,
            found: views.len(),
            needed: options.min_views,
        });
    }
    say(BuildStage::Views, 0, 1, format!("{} views", views.len()));
    check_poses(&views, options, &file)?;
    say(BuildStage::Views, 1, 1, "camera poses agree".into());

    // 2. Robot.
    let joints = scan.steps.first().map(|s| s.joints.clone());
    let robot = match (&scan.robot_urdf, &joints) {
        (_, None) => {
            warnings.push("the scan has no joint state: no robot in the world model".into());
            None
        }
        (urdf, Some(j)) => {
            let text = urdf.clone().unwrap_or_else(|| PANDA_URDF.to_string());
            let model = robot_model(&text, std::path::Path::new("robot/robot.urdf"))?;
            let base = Pose::identity();
            let geometry = RobotGeometry::new(&model, &base, j, &mut warnings);
            Some((text, model, base, j.clone(), geometry))
        }
    };
    let geometry = robot.as_ref().map(|r| &r.4);
    let stride = options.stride.max(1);
    let points: Vec<ViewPoints> = views
        .par_iter()
        .map(|v| {
            let mut out = ViewPoints {
                points: Vec::new(),
                pixels: Vec::new(),
                robot: Vec::new(),
            };
            for y in (0..v.depth.height()).step_by(stride as usize) {
                for x in (0..v.depth.width()).step_by(stride as usize) {
                    if let Some(d) = v.depth.depth(x, y) {
                        let p = v
                            .camera
                            .unproject_world(&Point2::new(x as f64, y as f64), d as f64);
                        out.robot.push(
                            geometry.is_some_and(|g| g.nearest(&p, options.robot_margin).is_some()),
                        );
                        out.points.push(p);
                        out.pixels.push((x, y));
                    }
                }
            }
            out
        })
        .collect();

    // 3. Table.
    let table = fit_table(&points, options).map_err(|problem| BuildError::NoTable {
        file: file.clone(),
        problem,
    })?;
    say(
        BuildStage::Segmentation,
        0,
        2,
        format!(
            "table plane {:.3} {:.3} {:.3} {:+.4} ({:.0} % inliers)",
            table.normal.x,
            table.normal.y,
            table.normal.z,
            table.d,
            table.inlier_fraction * 100.0
        ),
    );

    // 4. Objects.
    let has_masks = views.iter().all(|v| v.mask.is_some());
    let from_masks = has_masks && options.use_masks;
    let (labels, mut names) = if from_masks {
        segment_by_masks(&views, &points, &table, scan, options)
    } else {
        segment_by_clustering(&views, &points, &table, geometry, options)
    };
    if names.is_empty() {
        return Err(BuildError::Scan {
            file,
            problem: "no objects found above the table".into(),
        });
    }
    unique_names(&mut names);
    say(
        BuildStage::Segmentation,
        2,
        2,
        format!("{} objects: {}", names.len(), names.join(", ")),
    );

    // 5. Per object: mesh, collider, Gaussians.
    let splats = options.splats.as_ref();
    let object_clouds: BTreeMap<u32, GaussianCloud> = if splats.is_none() {
        let fusion = views
            .par_iter()
            .zip(&labels)
            .map(|(v, lab)| {
                let mut f = SurfelFusion::new(SurfelOptions {
                    voxel: options.object_voxel,
                    ..Default::default()
                });
                let w = v.depth.width();
                f.add_view(v.camera, v.rgb, v.depth, 1, |u, y, _| {
                    let l = lab[(y * w + u) as usize];
                    (l != 0).then_some(l as u32)
                });
                f
            })
            .collect::<Vec<_>>();
        let mut all = SurfelFusion::new(SurfelOptions {
            voxel: options.object_voxel,
            ..Default::default()
        });
        for f in fusion {
            all.merge(f);
        }
        all.into_groups()
    } else {
        BTreeMap::new()
    };
    let mut objects = Vec::new();
    for (k, name) in names.iter().enumerate() {
        let t0 = Instant::now();
        let label = k as u16 + 1;
        say(
            BuildStage::Objects,
            k,
            names.len(),
            format!("object {name}"),
        );
        let pts: Vec<Point3<f64>> = points
            .iter()
            .zip(&views)
            .zip(&labels)
            .flat_map(|((vp, v), lab)| {
                let w = v.depth.width();
                vp.points
                    .iter()
                    .zip(&vp.pixels)
                    .filter(move |(_, (x, y))| lab[(y * w + x) as usize] == label)
                    .map(|(p, _)| *p)
            })
            .collect();
        if pts.len() < 10 {
            warnings.push(format!("object {name}: only {} points; skipped", pts.len()));
            continue;
        }
        let mut heights: Vec<f64> = pts.iter().map(|p| table.height(p)).collect();
        heights.sort_by(f64::total_cmp);
        // Robust to depth noise: a marker's 90th-percentile height stays near its top, and its
        // median height is its top (only the top face is seen).
        let p90 = heights[(heights.len() * 9 / 10).min(heights.len() - 1)];
        let median = heights[heights.len() / 2];
        let flat = p90 < options.flat_height;
        let (mesh, collider) = if flat {
            let prism = flat_prism(&pts, &table, median.max(0.001));
            (prism.clone(), vec![prism])
        } else {
            let mesh = fuse_mesh(&views, &labels, label, &pts, &table, options)?;
            if mesh.triangles.is_empty() || mesh.signed_volume() <= 0.0 {
                warnings.push(format!("object {name}: no closed surface; skipped"));
                continue;
            }
            let parts = convex_parts(&mesh, options.max_convex_parts, &mut warnings, name);
            (mesh, parts)
        };
        // Collider parts (VHACD voxelises) may reach a little below the table top; an object
        // that starts interpenetrating the table is pushed out and slides. Raise it clear.
        let lowest = collider
            .iter()
            .flat_map(|m| m.vertices.iter())
            .map(|v| table.height(&Point3::from(*v)))
            .fold(f64::INFINITY, f64::min);
        let (mesh, collider) = if lowest.is_finite() && lowest < 2e-4 && !flat {
            let up = table.normal * (2e-4 - lowest);
            let lift = [up.x, up.y, up.z];
            (
                mesh.translated(lift),
                collider
                    .iter()
                    .map(|m| m.translated(lift))
                    .collect::<Vec<_>>(),
            )
        } else {
            (mesh, collider)
        };
        let c = mesh.volume_centroid();
        let to_object = [-c[0], -c[1], -c[2]];
        let mesh_local = mesh.translated(to_object);
        let collider_local: Vec<Mesh> = collider.iter().map(|m| m.translated(to_object)).collect();
        let volume = mesh.signed_volume();
        let pose = Pose::translation(c[0], c[1], c[2]);
        let mut gaussians = object_clouds
            .get(&(label as u32))
            .cloned()
            .unwrap_or_else(|| GaussianCloud::new(drema_splat::cloud::SplatKind::Gaussian3d, 0));
        gaussians.transform(&pose.inverse(), None);
        gaussians.labels = None;
        let file_name = file_stem(name);
        objects.push(WorldObject {
            record: ObjectRecord {
                name: name.clone(),
                label,
                gaussians: format!("objects/{file_name}.ply"),
                mesh: format!("objects/{file_name}.obj"),
                collider: format!("objects/{file_name}.collider.obj"),
                pose: PoseRecord::from_pose(&pose),
                mass: options.density * volume,
                volume,
                friction: options.friction,
                restitution: 0.0,
                fixed: flat || options.fixed_objects.contains(name),
                collidable: !flat,
                build_seconds: 0.0,
            },
            pose,
            gaussians,
            mesh: mesh_local,
            collider: collider_local,
        });
        let seconds = t0.elapsed().as_secs_f64();
        if let Some(o) = objects.last_mut() {
            o.record.build_seconds = seconds;
        }
    }
    if objects.is_empty() {
        return Err(BuildError::Scan {
            file,
            problem: "no object could be reconstructed".into(),
        });
    }
    // Relabel densely (skipped objects leave gaps) and keep label images in step.
    let relabel: HashMap<u16, u16> = objects
        .iter()
        .enumerate()
        .map(|(i, o)| (o.record.label, i as u16 + 1))
        .collect();
    for o in &mut objects {
        o.record.label = relabel[&o.record.label];
    }
    let labels: Vec<Vec<u16>> = labels
        .into_iter()
        .map(|l| {
            l.into_iter()
                .map(|v| relabel.get(&v).copied().unwrap_or(0))
                .collect()
        })
        .collect();
    say(
        BuildStage::Objects,
        names.len(),
        names.len(),
        format!("{} objects reconstructed", objects.len()),
    );

    // 6. Background and robot Gaussians.
    say(
        BuildStage::Background,
        0,
        1,
        "background and robot Gaussians".into(),
    );
    let near_objects = ObjectNeighbourhood::new(&objects, options.object_margin);
    let (background, robot_gaussians) = match splats {
        None => fuse_background(&views, &labels, &table, geometry, &near_objects, options),
        Some((_, cloud)) => split_splats(
            cloud,
            &views,
            &labels,
            geometry,
            &near_objects,
            &mut objects,
            options,
        ),
    };
    say(
        BuildStage::Background,
        1,
        1,
        format!("{} background Gaussians", background.len()),
    );

    let world_robot = robot.map(|(urdf, model, base, joints, geometry)| {
        let links: Vec<String> = geometry.links.iter().map(|(n, _)| n.clone()).collect();
        WorldRobot {
            record: RobotRecord {
                urdf: "robot/robot.urdf".into(),
                base: PoseRecord::from_pose(&base),
                joint_names: joints.names.clone(),
                joint_positions: joints.positions.clone(),
                gaussians: "robot/gaussians.ply".into(),
                links,
            },
            urdf,
            model,
            base,
            joints,
            gaussians: robot_gaussians,
        }
    });
    let hull: Vec<[f64; 3]> = table.hull.iter().map(|p| [p.x, p.y, p.z]).collect();
    let manifest = WorldManifest {
        format: WORLD_FORMAT.into(),
        version: WORLD_VERSION,
        drema_version: env!("CARGO_PKG_VERSION").into(),
        source: SourceRecord {
            scan: source.into(),
            task: scan.metadata.task.clone(),
            instruction: scan.metadata.instruction.clone(),
            splats: splats.map(|(n, _)| n.clone()),
        },
        table: TableRecord {
            plane: [table.normal.x, table.normal.y, table.normal.z, table.d],
            hull,
            thickness: options.table_thickness,
            friction: options.friction,
            inlier_fraction: table.inlier_fraction,
        },
        objects: objects.iter().map(|o| o.record.clone()).collect(),
        background: "background.ply".into(),
        robot: world_robot.as_ref().map(|r| r.record.clone()),
        scan_cameras: views.iter().map(|v| CameraRecord::of(v.camera)).collect(),
        coverage: Vec::new(),
        build: BuildRecord {
            seconds: 0.0,
            views: views.len(),
            from_masks,
            tsdf_voxel: options.tsdf_voxel,
            object_voxel: options.object_voxel,
            background_voxel: options.background_voxel,
            warnings: Vec::new(),
        },
    };
    let mut world = WorldModel {
        manifest,
        objects,
        background,
        robot: world_robot,
    };

    // 7. Coverage.
    say(
        BuildStage::Coverage,
        0,
        1,
        "coverage of the policy cameras".into(),
    );
    world.manifest.coverage = coverage(&world, &options.policy_cameras);
    for c in &world.manifest.coverage {
        if c.fraction < 0.7 {
            warnings.push(format!(
                "policy camera {} is only {:.0} % covered: where the scan saw nothing its views will be background",
                c.camera,
                c.fraction * 100.0
            ));
        }
    }
    say(BuildStage::Coverage, 1, 1, "done".into());
    world.manifest.build.warnings = warnings;
    world.manifest.build.seconds = started.elapsed().as_secs_f64();
    Ok(world)
}

/// Per policy camera, the fraction of pixels the model covers (alpha > 0.5).
pub fn coverage(world: &WorldModel, cameras: &[CameraFrame]) -> Vec<CoverageRecord> {
    let out = world.render(cameras, &RenderOptions::native());
    cameras
        .iter()
        .zip(out)
        .map(|(c, r)| CoverageRecord {
            camera: c.name.clone(),
            fraction: r.alpha.iter().filter(|&&a| a > 0.5).count() as f64
                / r.alpha.len().max(1) as f64,
        })
        .collect()
}

/// Refuses views whose depth does not reproject consistently onto either neighbour's.
fn check_poses(views: &[View], options: &BuildOptions, file: &str) -> Result<(), BuildError> {
    let agreement = |a: &View, b: &View| -> Option<f64> {
        let (mut compared, mut agree) = (0usize, 0usize);
        let to_b = b.camera.t_world_camera.inverse();
        for y in (0..a.depth.height()).step_by(6) {
            for x in (0..a.depth.width()).step_by(6) {
                let Some(d) = a.depth.depth(x, y) else {
                    continue;
                };
                let p = a
                    .camera
                    .unproject_world(&Point2::new(x as f64, y as f64), d as f64);
                let q = to_b * p;
                let Some(px) = b.camera.intrinsics.project(&q) else {
                    continue;
                };
                let (u, v) = (px.x.round(), px.y.round());
                if u < 0.0 || v < 0.0 || u >= b.depth.width() as f64 || v >= b.depth.height() as f64
                {
                    continue;
                }
                let Some(db) = b.depth.depth(u as u32, v as u32) else {
                    continue;
                };
                compared += 1;
                if (db as f64 - q.z).abs() < (0.01f64).max(0.02 * q.z) {
                    agree += 1;
                }
            }
        }
        (compared >= 50).then(|| agree as f64 / compared as f64)
    };
    let pairs: Vec<Option<f64>> = (0..views.len().saturating_sub(1))
        .into_par_iter()
        .map(|i| agreement(&views[i], &views[i + 1]))
        .collect();
    for i in 0..views.len() {
        let before = if i > 0 { pairs[i - 1] } else { None };
        let after = pairs.get(i).copied().flatten();
        let best = match (before, after) {
            (None, None) => continue,
            (a, b) => a.unwrap_or(0.0).max(b.unwrap_or(0.0)),
        };
        if best < options.min_pose_agreement {
            return Err(BuildError::PosesDisagree {
                file: file.to_string(),
                view: i,
                agreement: best,
                threshold: options.min_pose_agreement,
            });
        }
    }
    Ok(())
}

/// RANSAC plane (seeded) on the non-robot points, refined by least squares on its inliers, and
/// the convex hull of the inliers.
fn fit_table(points: &[ViewPoints], options: &BuildOptions) -> Result<Table, String> {
    let all: Vec<Point3<f64>> = points
        .iter()
        .flat_map(|v| {
            v.points
                .iter()
                .zip(&v.robot)
                .filter(|(_, r)| !**r)
                .map(|(p, _)| *p)
        })
        .collect();
    if all.len() < 100 {
        return Err(format!("only {} scene points", all.len()));
    }
    let step = (all.len() / 30_000).max(1);
    let sample: Vec<Point3<f64>> = all.iter().step_by(step).copied().collect();
    let mut rng = ChaCha8Rng::seed_from_u64(options.seed);
    let tol = options.plane_tolerance;
    let mut best: Option<(usize, Vector3<f64>, f64)> = None;
    for _ in 0..options.ransac_iterations {
        let [a, b, c] = [0; 3].map(|_| sample[rng.random_range(0..sample.len())]);
        let Some(n) = (b - a).cross(&(c - a)).try_normalize(1e-12) else {
            continue;
        };
        let d = -n.dot(&a.coords);
        let count = sample
            .iter()
            .filter(|p| (n.dot(&p.coords) + d).abs() < tol)
            .count();
        if best.as_ref().is_none_or(|(c, _, _)| count > *c) {
            best = Some((count, n, d));
        }
    }
    let (_, n, d) = best.ok_or("every RANSAC sample was degenerate")?;
    let inliers: Vec<Point3<f64>> = sample
        .iter()
        .filter(|p| (n.dot(&p.coords) + d).abs() < tol)
        .copied()
        .collect();
    let fraction = inliers.len() as f64 / sample.len() as f64;
    if fraction < 0.2 {
        return Err(format!(
            "the best plane holds only {:.0} % of the points",
            fraction * 100.0
        ));
    }
    // Least-squares refinement: the covariance's smallest eigenvector.
    let mean = inliers.iter().fold(Vector3::zeros(), |s, p| s + p.coords) / inliers.len() as f64;
    let cov = inliers.iter().fold(Matrix3::zeros(), |s, p| {
        let q = p.coords - mean;
        s + q * q.transpose()
    });
    let eig = SymmetricEigen::new(cov);
    let (imin, _) = eig
        .eigenvalues
        .iter()
        .enumerate()
        .min_by(|a, b| a.1.total_cmp(b.1))
        .ok_or("no eigenvalues")?;
    let mut normal = eig.eigenvectors.column(imin).into_owned().normalize();
    // World z is up (DESIGN.md): the normal points to +z.
    if normal.z < 0.0 {
        normal = -normal;
    }
    let d = -normal.dot(&mean);
    // Hull of the inliers in the plane.
    let e1 = normal
        .cross(&if normal.x.abs() < 0.9 {
            Vector3::x()
        } else {
            Vector3::y()
        })
        .normalize();
    let e2 = normal.cross(&e1);
    let mut pts2: Vec<(f64, f64)> = inliers
        .iter()
        .map(|p| (p.coords.dot(&e1), p.coords.dot(&e2)))
        .collect();
    let hull2 = convex_hull_2d(&mut pts2);
    let hull = hull2
        .into_iter()
        .map(|(x, y)| Point3::from(e1 * x + e2 * y - normal * d))
        .collect();
    Ok(Table {
        normal,
        d,
        hull,
        inlier_fraction: fraction,
    })
}

/// Andrew's monotone chain: the counter-clockwise hull of `points`.
fn convex_hull_2d(points: &mut [(f64, f64)]) -> Vec<(f64, f64)> {
    points.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.total_cmp(&b.1)));
    let cross = |o: (f64, f64), a: (f64, f64), b: (f64, f64)| {
        (a.0 - o.0) * (b.1 - o.1) - (a.1 - o.1) * (b.0 - o.0)
    };
    let mut hull: Vec<(f64, f64)> = Vec::new();
    for pass in 0..2 {
        let start = hull.len();
        let iter: Box<dyn Iterator<Item = &(f64, f64)>> = if pass == 0 {
            Box::new(points.iter())
        } else {
            Box::new(points.iter().rev())
        };
        for &p in iter {
            while hull.len() >= start + 2
                && cross(hull[hull.len() - 2], hull[hull.len() - 1], p) <= 0.0
            {
                hull.pop();
            }
            hull.push(p);
        }
        hull.pop();
    }
    hull
}

type Labels = Vec<Vec<u16>>;

/// Objects from instance masks: each view's segments are matched to objects by 3D overlap
/// (1 cm voxels), so the per-view label numbers need not agree.
fn segment_by_masks(
    views: &[View],
    points: &[ViewPoints],
    table: &Table,
    scan: &Episode,
    options: &BuildOptions,
) -> (Labels, Vec<String>) {
    let key = |p: &Point3<f64>| [0, 1, 2].map(|a| (p[a] / 0.01).floor() as i32);
    let mut objects: Vec<HashSet<[i32; 3]>> = Vec::new();
    let mut votes: Vec<BTreeMap<String, usize>> = Vec::new();
    let mut maps: Vec<HashMap<u16, u16>> = Vec::new();
    for (v, vp) in views.iter().zip(points) {
        let Some(mask) = v.mask else {
            maps.push(HashMap::new());
            continue;
        };
        let w = v.depth.width();
        let mut segments: BTreeMap<u16, (Vec<Point3<f64>>, usize)> = BTreeMap::new();
        for ((p, (x, y)), robot) in vp.points.iter().zip(&vp.pixels).zip(&vp.robot) {
            let l = mask.data()[(y * w + x) as usize];
            if l == 0 || table.height(p) < -0.003 {
                continue;
            }
            let s = segments.entry(l).or_default();
            if *robot {
                s.1 += 1;
            } else {
                s.0.push(*p);
            }
        }
        let mut map = HashMap::new();
        for (l, (pts, robot)) in segments {
            let named_robot = scan
                .metadata
                .mask_labels
                .get(&l)
                .is_some_and(|n| n == "robot");
            if pts.len() < 10 || robot > pts.len() || named_robot {
                continue; // too small, or the robot
            }
            let voxels: HashSet<[i32; 3]> = pts.iter().map(key).collect();
            // A segment voxel overlaps an object when it or one of its 26 neighbours is the
            // object's: views of opposite sides of a thin object share few exact voxels.
            let best = objects
                .iter()
                .enumerate()
                .map(|(i, o)| (i, voxels.iter().filter(|k| near_voxel(o, k)).count()))
                .max_by_key(|&(i, n)| (n, std::cmp::Reverse(i)));
            let id = match best {
                Some((i, n)) if n as f64 >= 0.3 * voxels.len() as f64 => {
                    objects[i].extend(voxels);
                    i
                }
                _ => {
                    objects.push(voxels);
                    votes.push(BTreeMap::new());
                    objects.len() - 1
                }
            };
            if let Some(name) = scan.metadata.mask_labels.get(&l) {
                *votes[id].entry(name.clone()).or_default() += 1;
            }
            map.insert(l, id as u16 + 1);
        }
        maps.push(map);
    }
    let _ = options;
    // Objects that grew into each other (first seen from views that shared little) are one.
    let mut parent: Vec<usize> = (0..objects.len()).collect();
    fn root(parent: &mut [usize], mut i: usize) -> usize {
        while parent[i] != i {
            parent[i] = parent[parent[i]];
            i = parent[i];
        }
        i
    }
    for a in 0..objects.len() {
        for b in a + 1..objects.len() {
            let shared = objects[a]
                .iter()
                .filter(|k| objects[b].contains(*k))
                .count();
            if shared as f64 >= 0.3 * objects[a].len().min(objects[b].len()) as f64 {
                let (ra, rb) = (root(&mut parent, a), root(&mut parent, b));
                if ra != rb {
                    parent[rb.max(ra)] = rb.min(ra);
                }
            }
        }
    }
    let roots: Vec<usize> = (0..objects.len()).map(|i| root(&mut parent, i)).collect();
    let mut dense: BTreeMap<usize, u16> = BTreeMap::new();
    for &r in &roots {
        let next = dense.len() as u16 + 1;
        dense.entry(r).or_insert(next);
    }
    let mut merged_votes: Vec<BTreeMap<String, usize>> = vec![BTreeMap::new(); dense.len()];
    for (i, v) in votes.into_iter().enumerate() {
        let to = dense[&roots[i]] as usize - 1;
        for (name, n) in v {
            *merged_votes[to].entry(name).or_default() += n;
        }
    }
    let votes = merged_votes;
    for map in &mut maps {
        for id in map.values_mut() {
            *id = dense[&roots[*id as usize - 1]];
        }
    }
    let labels = views
        .iter()
        .zip(&maps)
        .map(|(v, map)| match v.mask {
            Some(mask) => mask
                .data()
                .iter()
                .map(|l| map.get(l).copied().unwrap_or(0))
                .collect(),
            None => vec![0; (v.depth.width() * v.depth.height()) as usize],
        })
        .collect();
    let names = votes
        .iter()
        .enumerate()
        .map(|(i, v)| {
            v.iter()
                .max_by_key(|(name, n)| (**n, std::cmp::Reverse((*name).clone())))
                .map_or_else(|| format!("object_{}", i + 1), |(n, _)| n.clone())
        })
        .collect();
    (labels, names)
}

/// Objects without masks: points above the table (not the robot's, inside the table's outline)
/// on a voxel grid, connected within two voxels; each pixel then takes the cluster of its voxel.
fn segment_by_clustering(
    views: &[View],
    points: &[ViewPoints],
    table: &Table,
    geometry: Option<&RobotGeometry>,
    options: &BuildOptions,
) -> (Labels, Vec<String>) {
    let vox = options.cluster_voxel;
    let key = |p: &Point3<f64>| [0, 1, 2].map(|a| (p[a] / vox).floor() as i32);
    let above = |p: &Point3<f64>| {
        let h = table.height(p);
        h >= options.min_object_height && h < 0.5 && table.contains(p, 0.01)
    };
    let mut cells: BTreeMap<[i32; 3], usize> = BTreeMap::new();
    for vp in points {
        for (p, robot) in vp.points.iter().zip(&vp.robot) {
            if !*robot && above(p) {
                *cells.entry(key(p)).or_default() += 1;
            }
        }
    }
    // Connected components over the occupied voxels (BTreeMap order: deterministic).
    let mut cluster_of: HashMap<[i32; 3], usize> = HashMap::new();
    let mut clusters: Vec<Vec<[i32; 3]>> = Vec::new();
    for &start in cells.keys() {
        if cluster_of.contains_key(&start) {
            continue;
        }
        let id = clusters.len();
        let mut members = vec![start];
        cluster_of.insert(start, id);
        let mut i = 0;
        while i < members.len() {
            let c = members[i];
            i += 1;
            for dx in -2..=2 {
                for dy in -2..=2 {
                    for dz in -2..=2 {
                        let n = [c[0] + dx, c[1] + dy, c[2] + dz];
                        if cells.contains_key(&n) && !cluster_of.contains_key(&n) {
                            cluster_of.insert(n, id);
                            members.push(n);
                        }
                    }
                }
            }
        }
        clusters.push(members);
    }
    // Keep the large clusters, named by position (x, then y) so names are stable.
    let mut kept: Vec<(usize, [f64; 3])> = clusters
        .iter()
        .enumerate()
        .filter(|(_, m)| m.len() >= options.min_cluster_voxels)
        .map(|(i, m)| {
            let n = m.len() as f64;
            let c = m.iter().fold([0.0; 3], |s, k| {
                [s[0] + k[0] as f64, s[1] + k[1] as f64, s[2] + k[2] as f64]
            });
            (i, c.map(|v| v / n * vox))
        })
        .collect();
    kept.sort_by(|a, b| a.1[0].total_cmp(&b.1[0]).then(a.1[1].total_cmp(&b.1[1])));
    let label_of: HashMap<usize, u16> = kept
        .iter()
        .enumerate()
        .map(|(k, (i, _))| (*i, k as u16 + 1))
        .collect();
    let labels = views
        .par_iter()
        .map(|v| {
            let (w, h) = (v.depth.width(), v.depth.height());
            let mut out = vec![0u16; (w * h) as usize];
            for y in 0..h {
                for x in 0..w {
                    let Some(d) = v.depth.depth(x, y) else {
                        continue;
                    };
                    let p = v
                        .camera
                        .unproject_world(&Point2::new(x as f64, y as f64), d as f64);
                    if table.height(&p) < options.min_object_height * 0.5 {
                        continue;
                    }
                    if geometry.is_some_and(|g| g.nearest(&p, options.robot_margin).is_some()) {
                        continue;
                    }
                    let k = key(&p);
                    let found = cluster_of.get(&k).or_else(|| {
                        (-1..=1)
                            .flat_map(|dx| {
                                (-1..=1).flat_map(move |dy| (-1..=1).map(move |dz| [dx, dy, dz]))
                            })
                            .find_map(|o| cluster_of.get(&[k[0] + o[0], k[1] + o[1], k[2] + o[2]]))
                    });
                    if let Some(l) = found.and_then(|c| label_of.get(c)) {
                        out[(y * w + x) as usize] = *l;
                    }
                }
            }
            out
        })
        .collect();
    let names = (1..=kept.len()).map(|k| format!("object_{k}")).collect();
    (labels, names)
}

/// Whether `k` or one of its 26 neighbours is in `set`.
fn near_voxel(set: &HashSet<[i32; 3]>, k: &[i32; 3]) -> bool {
    (-1..=1).any(|dx| {
        (-1..=1).any(|dy| (-1..=1).any(|dz| set.contains(&[k[0] + dx, k[1] + dy, k[2] + dz])))
    })
}

fn unique_names(names: &mut [String]) {
    let mut seen: HashMap<String, usize> = HashMap::new();
    for n in names.iter_mut() {
        let c = seen.entry(n.clone()).or_default();
        *c += 1;
        if *c > 1 {
            *n = format!("{n}_{c}");
        }
    }
}

fn file_stem(name: &str) -> String {
    name.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' || c == '_' {
                c
            } else {
                '_'
            }
        })
        .collect()
}

/// TSDF fusion of one object's masked depth, cut at the table plane.
fn fuse_mesh(
    views: &[View],
    labels: &Labels,
    label: u16,
    pts: &[Point3<f64>],
    table: &Table,
    options: &BuildOptions,
) -> Result<Mesh, BuildError> {
    let pct = |axis: usize, q: f64| {
        let mut v: Vec<f64> = pts.iter().map(|p| p[axis]).collect();
        v.sort_by(f64::total_cmp);
        v[((v.len() - 1) as f64 * q) as usize]
    };
    let pad = 0.01 + options.truncation;
    let mut min = [0.0; 3];
    let mut max = [0.0; 3];
    for a in 0..3 {
        min[a] = pct(a, 0.005) - pad;
        max[a] = pct(a, 0.995) + pad;
    }
    // The table plane's height under the box, so the cut has room below it.
    min[2] = min[2].min(-table.d - 0.01);
    let mut voxel = options.tsdf_voxel;
    let mut grid = loop {
        match TsdfGrid::new(min, max, voxel, options.truncation.max(2.0 * voxel)) {
            Ok(g) => break g,
            Err(_) if voxel < 0.05 => voxel *= 1.5,
            Err(e) => return Err(e.into()),
        }
    };
    for (v, lab) in views.iter().zip(labels) {
        let w = v.depth.width();
        grid.integrate(v.camera, v.depth, |u, y| {
            if lab[(y * w + u) as usize] == label {
                PixelClass::Surface
            } else {
                PixelClass::Other
            }
        });
    }
    let n = table.normal;
    Ok(grid.mesh(Some([n.x, n.y, n.z, table.d])))
}

/// A thin prism on the table under a flat marker's points, `height` metres tall.
fn flat_prism(pts: &[Point3<f64>], table: &Table, height: f64) -> Mesh {
    let n = table.normal;
    let e1 = n
        .cross(&if n.x.abs() < 0.9 {
            Vector3::x()
        } else {
            Vector3::y()
        })
        .normalize();
    let e2 = n.cross(&e1);
    let mut p2: Vec<(f64, f64)> = pts
        .iter()
        .map(|p| (p.coords.dot(&e1), p.coords.dot(&e2)))
        .collect();
    let hull = convex_hull_2d(&mut p2);
    let k = hull.len() as u32;
    let mut mesh = Mesh::default();
    for lift in [0.0, height] {
        for &(x, y) in &hull {
            let p = e1 * x + e2 * y + n * (lift - table.d);
            mesh.vertices.push([p.x, p.y, p.z]);
        }
    }
    for i in 1..k.saturating_sub(1) {
        mesh.triangles.push([0, i + 1, i]); // bottom, facing down
        mesh.triangles.push([k, k + i, k + i + 1]); // top, facing up
    }
    for i in 0..k {
        let j = (i + 1) % k;
        mesh.triangles.push([i, j, k + j]);
        mesh.triangles.push([i, k + j, k + i]);
    }
    mesh
}

/// Convex parts of a closed mesh (parry's VHACD, exact hulls), or its hull when that fails.
fn convex_parts(mesh: &Mesh, max_parts: u32, warnings: &mut Vec<String>, name: &str) -> Vec<Mesh> {
    use rapier3d::math::Vector;
    use rapier3d::parry::transformation::vhacd::{VHACD, VHACDParameters};
    let points: Vec<Vector> = mesh
        .vertices
        .iter()
        .map(|v| Vector::new(v[0] as f32, v[1] as f32, v[2] as f32))
        .collect();
    let params = VHACDParameters {
        resolution: 64,
        max_convex_hulls: max_parts.max(1),
        ..Default::default()
    };
    // parry's VHACD can panic inside its convex hull on degenerate voxel parts (seen on a 5 cm
    // cube); that must not take the build down: retry at other resolutions, then fall back to
    // the mesh's convex hull.
    let hulls = [64u32, 48, 80].into_iter().find_map(|resolution| {
        let params = VHACDParameters {
            resolution,
            ..params
        };
        std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            VHACD::decompose(&params, &points, &mesh.triangles, true)
                .compute_exact_convex_hulls(&points, &mesh.triangles)
        }))
        .ok()
        .or_else(|| {
            warnings.push(format!(
                "object {name}: parry's VHACD failed at resolution {resolution} (a caught panic in its convex hull); retried"
            ));
            None
        })
    });
    let parts: Vec<Mesh> = hulls
        .unwrap_or_default()
        .into_iter()
        .filter(|(v, t)| v.len() >= 4 && !t.is_empty())
        .map(|(v, t)| Mesh {
            vertices: v
                .iter()
                .map(|p| [p.x as f64, p.y as f64, p.z as f64])
                .collect(),
            triangles: t,
        })
        .collect();
    if !parts.is_empty() {
        return parts;
    }
    match rapier3d::parry::transformation::try_convex_hull(&points) {
        Ok((v, t)) => vec![Mesh {
            vertices: v
                .iter()
                .map(|p| [p.x as f64, p.y as f64, p.z as f64])
                .collect(),
            triangles: t,
        }],
        Err(_) => Vec::new(),
    }
}

/// Which points lie within a margin of an object (its Gaussians, world frame).
struct ObjectNeighbourhood {
    tree: Option<ImmutableKdTree<f32, 3>>,
    boxes: Vec<([f64; 3], [f64; 3])>,
    margin: f64,
}

impl ObjectNeighbourhood {
    fn new(objects: &[WorldObject], margin: f64) -> Self {
        let mut pts: Vec<[f32; 3]> = Vec::new();
        let mut boxes = Vec::new();
        for o in objects {
            let mut lo = [f64::INFINITY; 3];
            let mut hi = [f64::NEG_INFINITY; 3];
            for v in &o.mesh.vertices {
                let p = o.pose * Point3::from(*v);
                pts.push([p.x as f32, p.y as f32, p.z as f32]);
                for a in 0..3 {
                    lo[a] = lo[a].min(p[a] - margin);
                    hi[a] = hi[a].max(p[a] + margin);
                }
            }
            for s in o.mesh.sample_surface(4000, 1) {
                let p = o.pose * Point3::from(s);
                pts.push([p.x as f32, p.y as f32, p.z as f32]);
            }
            boxes.push((lo, hi));
        }
        let tree = (!pts.is_empty())
            .then(|| ImmutableKdTree::new_from_slice(&pts))
            .and_then(|t| t.ok());
        Self {
            tree,
            boxes,
            margin,
        }
    }

    fn near(&self, p: &Point3<f64>) -> bool {
        if !self
            .boxes
            .iter()
            .any(|(lo, hi)| (0..3).all(|a| p[a] >= lo[a] && p[a] <= hi[a]))
        {
            return false;
        }
        let Some(tree) = &self.tree else {
            return false;
        };
        let q = [p.x as f32, p.y as f32, p.z as f32];
        let nn = tree
            .query(&q)
            .nearest_one::<SquaredEuclidean<f32>>()
            .execute();
        (nn.distance as f64) < self.margin * self.margin
    }
}

/// Surfel background (world frame) and robot Gaussians (link frames, label = link index).
fn fuse_background(
    views: &[View],
    labels: &Labels,
    table: &Table,
    geometry: Option<&RobotGeometry>,
    near_objects: &ObjectNeighbourhood,
    options: &BuildOptions,
) -> (GaussianCloud, GaussianCloud) {
    let surfel = |voxel| SurfelOptions {
        voxel,
        ..Default::default()
    };
    let per_view: Vec<(SurfelFusion, SurfelFusion)> = views
        .par_iter()
        .zip(labels)
        .map(|(v, lab)| {
            let w = v.depth.width();
            let mut bg = SurfelFusion::new(surfel(options.background_voxel));
            let mut rb = SurfelFusion::new(surfel(options.robot_voxel));
            // One classification per pixel, used by both passes.
            let mut class: HashMap<(u32, u32), Option<usize>> = HashMap::new();
            bg.add_view(v.camera, v.rgb, v.depth, 1, |u, y, p| {
                if lab[(y * w + u) as usize] != 0 {
                    return None;
                }
                let robot = geometry.and_then(|g| g.nearest(p, options.robot_margin));
                if let Some((_, link)) = robot {
                    if table.height(p) > 0.005 {
                        class.insert((u, y), Some(link));
                    }
                    return None;
                }
                if near_objects.near(p) {
                    return None;
                }
                Some(0)
            });
            if !class.is_empty() {
                rb.add_view(v.camera, v.rgb, v.depth, 1, |u, y, _| {
                    class.get(&(u, y)).copied().flatten().map(|l| l as u32)
                });
            }
            (bg, rb)
        })
        .collect();
    let mut bg = SurfelFusion::new(surfel(options.background_voxel));
    let mut rb = SurfelFusion::new(surfel(options.robot_voxel));
    for (b, r) in per_view {
        bg.merge(b);
        rb.merge(r);
    }
    let mut background = bg.into_cloud();
    background.labels = None;
    let mut robot = rb.into_cloud();
    if let Some(g) = geometry {
        to_link_frames(&mut robot, &g.links);
    }
    (background, robot)
}

/// Moves robot Gaussians (world frame, label = link index) into their link frames.
fn to_link_frames(robot: &mut GaussianCloud, links: &[(String, Pose)]) {
    for (k, (_, pose)) in links.iter().enumerate() {
        robot.transform(&pose.inverse(), Some(k as u16));
    }
}

/// Splits a trained cloud by multi-view mask voting: each Gaussian's mean is projected into
/// every view where its depth agrees with the view's (visible there) and votes for that
/// pixel's object label; Gaussians near the robot's geometry go to its nearest link.
fn split_splats(
    cloud: &GaussianCloud,
    views: &[View],
    labels: &Labels,
    geometry: Option<&RobotGeometry>,
    near_objects: &ObjectNeighbourhood,
    objects: &mut [WorldObject],
    options: &BuildOptions,
) -> (GaussianCloud, GaussianCloud) {
    #[derive(Clone, Copy, PartialEq)]
    enum Owner {
        Background,
        Object(u16),
        Robot(usize),
        Drop,
    }
    let owners: Vec<Owner> = (0..cloud.len())
        .into_par_iter()
        .map(|i| {
            let m = cloud.means[i];
            let p = Point3::new(m[0] as f64, m[1] as f64, m[2] as f64);
            if let Some((_, link)) = geometry.and_then(|g| g.nearest(&p, options.robot_margin)) {
                return Owner::Robot(link);
            }
            let mut votes: BTreeMap<u16, usize> = BTreeMap::new();
            for (v, lab) in views.iter().zip(labels) {
                let Some((px, z)) = v.camera.project_world(&p) else {
                    continue;
                };
                let (u, y) = (px.x.round(), px.y.round());
                if u < 0.0 || y < 0.0 || u >= v.depth.width() as f64 || y >= v.depth.height() as f64
                {
                    continue;
                }
                let (u, y) = (u as u32, y as u32);
                let Some(d) = v.depth.depth(u, y) else {
                    continue;
                };
                if (d as f64 - z).abs() > 0.01 {
                    continue;
                }
                *votes
                    .entry(lab[(y * v.depth.width() + u) as usize])
                    .or_default() += 1;
            }
            match votes
                .iter()
                .max_by_key(|(l, n)| (**n, std::cmp::Reverse(**l)))
            {
                Some((&0, _)) | None => {
                    if near_objects.near(&p) {
                        Owner::Drop
                    } else {
                        Owner::Background
                    }
                }
                Some((&l, _)) => Owner::Object(l),
            }
        })
        .collect();
    for o in objects.iter_mut() {
        let label = o.record.label;
        let mut g = subset(cloud, |i| owners[i] == Owner::Object(label));
        g.transform(&o.pose.inverse(), None);
        g.labels = None;
        o.gaussians = g;
    }
    let mut background = subset(cloud, |i| owners[i] == Owner::Background);
    background.labels = None;
    let mut robot = subset(cloud, |i| matches!(owners[i], Owner::Robot(_)));
    let links: Vec<u16> = owners
        .iter()
        .filter_map(|o| match o {
            Owner::Robot(l) => Some(*l as u16),
            _ => None,
        })
        .collect();
    robot.labels = Some(links);
    if let Some(g) = geometry {
        to_link_frames(&mut robot, &g.links);
    }
    (background, robot)
}
