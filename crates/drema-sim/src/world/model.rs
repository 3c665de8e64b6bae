//! The world model in memory: objects (Gaussians, meshes, colliders in the object frame), the
//! background, the robot with Gaussians bound to its links, and their composition into one cloud.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use drema_core::camera::CameraFrame;
use drema_core::episode::{JointState, ObjectStates};
use drema_core::geometry::Pose;
use drema_splat::cloud::GaussianCloud;
use drema_splat::render::{RenderOptions, RenderOutput, render};
use drema_splat::tsdf::Mesh;

use super::manifest::*;
use super::outline::{convex_hull_2d, inside_convex, plane_basis};
use crate::SimError;
use crate::robot::{PackageResolver, RobotDescription, RobotModel};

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
    /// Background Gaussians, world frame; label 0, or an object's label for the completed
    /// table patch under it (see [`WorldModel::visible_background`]).
    pub background: GaussianCloud,
    /// The robot.
    pub robot: Option<WorldRobot>,
}

impl WorldModel {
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

    /// Whether the table patch under object `label` (background Gaussians carrying that label,
    /// completed where the scan could not see) is hidden: the object stands where the scan saw
    /// it — within 2 mm and 2° of its scan pose moved by `t_env` — or is not in `objects`.
    pub fn footprint_hidden(&self, label: u16, objects: &ObjectStates, t_env: &Pose) -> bool {
        let Some(o) = self.objects.iter().find(|o| o.record.label == label) else {
            return false;
        };
        objects.get(&o.record.name).is_none_or(|p| {
            let scan = t_env * o.pose;
            (p.translation.vector - scan.translation.vector).norm() < 0.002
                && p.rotation.angle_to(&scan.rotation) < 2f64.to_radians()
        })
    }

    /// The Gaussians of `background` (moved by `t_env`) that are drawn with the objects at
    /// `objects`: all but the table patches under objects still at their scan pose, and but
    /// the table under flat objects (markers, decal-thin: drawn over the table at nearly its
    /// depth, they would blend with it) where they are now.
    pub fn visible_background(
        &self,
        background: &GaussianCloud,
        objects: &ObjectStates,
        t_env: &Pose,
    ) -> GaussianCloud {
        let labels = background.labels.as_deref();
        let hidden: BTreeMap<u16, bool> = labels
            .unwrap_or(&[])
            .iter()
            .filter(|&&l| l != 0)
            .map(|&l| (l, self.footprint_hidden(l, objects, t_env)))
            .collect();
        // Outlines of the flat objects where they are now, in the (moved) table's plane.
        let plane = self.manifest.table.plane;
        let up = t_env.rotation * nalgebra::Vector3::new(plane[0], plane[1], plane[2]);
        let on_plane = t_env
            * nalgebra::Point3::from(
                -nalgebra::Vector3::new(plane[0], plane[1], plane[2]) * plane[3],
            );
        let (e1, e2) = plane_basis(&up);
        let flat = |p: &nalgebra::Point3<f64>| ((p - on_plane).dot(&e1), (p - on_plane).dot(&e2));
        let decals: Vec<Vec<(f64, f64)>> = self
            .objects
            .iter()
            .filter(|o| !o.record.collidable)
            .filter_map(|o| {
                let pose = objects.get(&o.record.name)?;
                let mut pts: Vec<(f64, f64)> = o
                    .mesh
                    .vertices
                    .iter()
                    .map(|v| flat(&(pose * nalgebra::Point3::from(*v))))
                    .collect();
                Some(convex_hull_2d(&mut pts))
            })
            .collect();
        subset(background, |i| {
            let l = labels.map_or(0, |l| l[i]);
            if l != 0 && hidden[&l] {
                return false;
            }
            if decals.is_empty() {
                return true;
            }
            let m = background.means[i];
            let p = nalgebra::Point3::new(m[0] as f64, m[1] as f64, m[2] as f64);
            if up.dot(&(p - on_plane)).abs() > 0.01 {
                return true;
            }
            let q = flat(&p);
            !decals.iter().any(|hull| inside_convex(hull, q, 0.0))
        })
    }

    /// [`WorldModel::compose`] with another background (a transformed or augmented copy of
    /// [`WorldModel::background`], world frame, not moved).
    pub fn compose_with(
        &self,
        background: &GaussianCloud,
        objects: &ObjectStates,
        links: &[(String, Pose)],
    ) -> GaussianCloud {
        let mut out = self.visible_background(background, objects, &Pose::identity());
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
}

/// The robot model of a URDF text at `path` (which names it in errors and anchors its
/// relative mesh paths), driven by `description` (`None`: inferred, the assumptions in its
/// notes); `package://` meshes through `package_paths`, then the environment's roots, then
/// (unless the URDF is `embedded` in a file and has no folder of its own) the URDF's folder.
pub(crate) fn robot_model(
    urdf: &str,
    description: Option<&RobotDescription>,
    path: &Path,
    package_paths: &[PathBuf],
    embedded: bool,
) -> Result<RobotModel, SimError> {
    let dir = path.parent().unwrap_or(Path::new("."));
    let mut resolver = PackageResolver::new(package_paths.iter().cloned());
    if embedded {
        resolver = resolver.without_urdf_folder();
    }
    RobotModel::from_urdf_str(urdf, dir, &resolver, description.cloned()).map_err(|e| match e {
        SimError::Urdf { problem, .. } => SimError::Urdf {
            file: path.display().to_string(),
            problem,
        },
        other => other,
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
