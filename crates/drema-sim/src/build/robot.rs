//! Step 2, robot: the URDF's link geometry posed at the scan's joint state, to tell the robot's
//! points from the scene's and to bind robot Gaussians to their links.

use drema_core::episode::JointState;
use drema_core::geometry::Pose;
use drema_splat::cloud::GaussianCloud;
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use rapier3d_urdf::urdf_rs;

use kiddo::{ImmutableKdTree, SquaredEuclidean};

use crate::SimError;
use crate::robot::RobotModel;
use crate::robot::appearance::mesh_surface_points;

/// The robot of a scan: its URDF text and model (the scan's URDF driven by the scan's
/// description, or inferred with notes), and sentences for the build's log. Without a URDF the
/// bundled Panda is used only when the joint names are the Panda's. Joint names that the robot
/// does not have are refused, naming both robots.
pub(super) fn scan_robot(
    scan: &drema_core::episode::Episode,
    file: &str,
    options: &super::BuildOptions,
) -> Result<(String, RobotModel, Vec<String>), super::BuildError> {
    use crate::robot::{PANDA_URDF, RobotDescription};
    let bad = |problem: String| super::BuildError::Scan {
        file: file.to_string(),
        problem,
    };
    let scan_joints: Vec<String> = scan
        .steps
        .first()
        .map(|s| s.joints.names.clone())
        .unwrap_or_default();
    let mut notes = Vec::new();
    let description = scan
        .robot_description
        .as_deref()
        .map(|t| RobotDescription::from_toml(t, &format!("{file} (robot.toml attachment)")))
        .transpose()?;
    let (text, model) = match (&scan.robot_urdf, description) {
        (Some(urdf), d) => {
            let model = crate::world::robot_model(
                urdf,
                d.as_ref(),
                std::path::Path::new("robot/robot.urdf"),
                &options.package_paths,
                true,
            )?;
            (urdf.clone(), model)
        }
        (None, Some(_)) => {
            return Err(bad(
                "the scan has a robot description but no URDF attachment".into(),
            ));
        }
        (None, None) => {
            let panda = RobotModel::panda();
            let names = panda.joint_names();
            if scan_joints.iter().any(|n| !names.contains(n)) {
                return Err(bad(format!(
                    "the scan carries no URDF and its joints ({}) are not the bundled Franka \
                     Panda's ({}): attach the robot's URDF (`import ros2 --urdf`, with \
                     `--robot robot.toml`)",
                    scan_joints.join(", "),
                    names.join(", ")
                )));
            }
            notes.push(
                "the scan carries no URDF; its joint names are the Franka Panda's, so the \
                 bundled Panda is used"
                    .to_string(),
            );
            (PANDA_URDF.to_string(), panda)
        }
    };
    let own = model.joint_names();
    let missing: Vec<String> = model
        .arm_joint_names()
        .into_iter()
        .filter(|n| !scan_joints.contains(n))
        .collect();
    if !scan_joints.is_empty() && !missing.is_empty() {
        return Err(bad(format!(
            "the scan's joint state ({}) is not of its robot {:?}, whose arm joints {} it lacks \
             (that robot's joints: {}): the joint state and the URDF are of different robots",
            scan_joints.join(", "),
            model.name(),
            missing.join(", "),
            own.join(", ")
        )));
    }
    let foreign: Vec<&str> = scan_joints
        .iter()
        .filter(|n| !own.contains(n))
        .map(String::as_str)
        .collect();
    if !foreign.is_empty() {
        notes.push(format!(
            "the scan's joint state has joints that robot {:?} does not have, ignored: {}",
            model.name(),
            foreign.join(", ")
        ));
    }
    notes.extend(model.notes.iter().cloned());
    Ok((text, model, notes))
}

/// A primitive of the robot's geometry in the world at scan time.
#[derive(Debug, Clone)]
pub(super) struct Primitive {
    pub(super) link: usize,
    pub(super) world_to_local: Isometry3<f64>,
    pub(super) shape: Prim,
    pub(super) centre: Point3<f64>,
    pub(super) radius: f64,
}

#[derive(Debug, Clone, Copy)]
pub(super) enum Prim {
    Box([f64; 3]),
    Cylinder(f64, f64),
    Capsule(f64, f64),
    Sphere(f64),
}

impl Prim {
    /// Signed distance from `p` (primitive frame): negative inside.
    pub(super) fn distance(self, p: &Point3<f64>) -> f64 {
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

    pub(super) fn bounding_radius(self) -> f64 {
        match self {
            Prim::Box(h) => Vector3::from(h).norm(),
            Prim::Cylinder(r, hh) | Prim::Capsule(r, hh) => r.hypot(hh) + r,
            Prim::Sphere(r) => r,
        }
    }
}

/// The robot's links and geometry at scan time.
pub(super) struct RobotGeometry {
    pub(super) links: Vec<(String, Pose)>,
    /// The joint state the links are posed at.
    pub(super) joints: JointState,
    pub(super) primitives: Vec<Primitive>,
    /// Points on the link meshes (world frame) and the link index of each.
    mesh_points: Option<(ImmutableKdTree<f64, 3>, Vec<usize>)>,
    /// The cells (of [`NEAR_CELL`]) within one cell of a mesh point: a point outside them is
    /// farther than a cell from every mesh, and needs no k-d query.
    near_mesh: std::collections::HashSet<[i64; 3]>,
}

/// Cell of the mesh-occupancy test, metres (at least every `within` the build asks).
const NEAR_CELL: f64 = 0.025;

fn near_cell(p: [f64; 3]) -> [i64; 3] {
    p.map(|c| (c / NEAR_CELL).floor() as i64)
}

/// The robot's geometry at every view of a scan: one [`RobotGeometry`] per distinct joint state
/// (a wrist scan moves the arm; a scan from other cameras has one), each view posed at the
/// scan's step nearest to it in time.
pub(super) struct RobotPostures {
    postures: Vec<RobotGeometry>,
    of_view: Vec<usize>,
}

impl RobotPostures {
    /// The postures of `views` (their times, ns) from the scan's `steps` (time, joint state),
    /// which must not be empty.
    pub(super) fn new(
        model: &RobotModel,
        base: &Pose,
        steps: &[(u64, &JointState)],
        view_times: &[u64],
    ) -> Result<Self, SimError> {
        let nearest = |t: u64| {
            steps
                .iter()
                .enumerate()
                .min_by_key(|(_, (s, _))| s.abs_diff(t))
                .map_or(0, |(i, _)| i)
        };
        let mut postures: Vec<RobotGeometry> = Vec::new();
        let mut of_step: Vec<Option<usize>> = vec![None; steps.len()];
        let mut of_view = Vec::with_capacity(view_times.len());
        for &t in view_times {
            let k = nearest(t);
            let index = match of_step[k] {
                Some(i) => i,
                None => {
                    let joints = steps[k].1;
                    // A joint state seen before (a robot that stands still) shares its geometry.
                    let same = postures.iter().position(|p| {
                        p.joints.names == joints.names && p.joints.positions == joints.positions
                    });
                    let i = match same {
                        Some(i) => i,
                        None => {
                            postures.push(RobotGeometry::new(model, base, joints)?);
                            postures.len() - 1
                        }
                    };
                    of_step[k] = Some(i);
                    i
                }
            };
            of_view.push(index);
        }
        if postures.is_empty() {
            postures.push(RobotGeometry::new(model, base, steps[0].1)?);
        }
        Ok(Self { postures, of_view })
    }

    /// The robot as view `i` saw it.
    pub(super) fn at(&self, i: usize) -> &RobotGeometry {
        &self.postures[self.of_view.get(i).copied().unwrap_or(0)]
    }

    /// The posture of the first view: the world model's robot.
    pub(super) fn first(&self) -> &RobotGeometry {
        self.at(0)
    }

    /// Whether the robot moved during the scan (more than one posture).
    pub(super) fn moves(&self) -> bool {
        self.postures.len() > 1
    }

    /// How many distinct postures the views saw.
    pub(super) fn count(&self) -> usize {
        self.postures.len()
    }
}

/// Spacing of the points that stand for mesh geometry in distance tests, metres.
const MESH_POINT_SPACING: f64 = 0.003;

impl RobotGeometry {
    pub(super) fn new(
        model: &RobotModel,
        base: &Pose,
        joints: &JointState,
    ) -> Result<Self, SimError> {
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
                    // Meshes are covered by `mesh_points`.
                    urdf_rs::Geometry::Mesh { .. } => continue,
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
        let mut points = Vec::new();
        let mut owner = Vec::new();
        for (name, local) in mesh_surface_points(model, MESH_POINT_SPACING)? {
            let Some(k) = links.iter().position(|(n, _)| *n == name) else {
                continue;
            };
            let pose = links[k].1;
            // One sample per half-spacing cell: a detailed mesh's vertices and small
            // triangles otherwise pile up thousands of coincident samples, which a k-d tree
            // answers slowly (an xArm scan's build took 7 minutes in these queries).
            let cell = 0.5 * MESH_POINT_SPACING;
            let mut taken = std::collections::HashSet::new();
            for p in local {
                let w = pose * p;
                let key = [w.x, w.y, w.z].map(|c| (c / cell).floor() as i64);
                if taken.insert(key) {
                    points.push([w.x, w.y, w.z]);
                    owner.push(k);
                }
            }
        }
        let mut near_mesh = std::collections::HashSet::new();
        let occupied: std::collections::HashSet<[i64; 3]> =
            points.iter().map(|p| near_cell(*p)).collect();
        for c in occupied {
            for d in 0..27 {
                near_mesh.insert([c[0] + d % 3 - 1, c[1] + (d / 3) % 3 - 1, c[2] + d / 9 - 1]);
            }
        }
        let mesh_points = (!points.is_empty())
            .then(|| ImmutableKdTree::new_from_slice(&points).ok())
            .flatten()
            .map(|t| (t, owner));
        Ok(Self {
            links,
            joints: joints.clone(),
            primitives,
            mesh_points,
            near_mesh,
        })
    }

    /// Distance to the nearest primitive closer than `within` and its link, if any.
    pub(super) fn nearest(&self, p: &Point3<f64>, within: f64) -> Option<(f64, usize)> {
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
        let far = within <= NEAR_CELL && !self.near_mesh.contains(&near_cell([p.x, p.y, p.z]));
        if let Some((tree, owner)) = self.mesh_points.as_ref().filter(|_| !far) {
            let nn = tree
                .query(&[p.x, p.y, p.z])
                .nearest_one::<SquaredEuclidean<f64>>()
                .execute();
            // The nearest sample is at most about half a spacing from the nearest surface point.
            let d = (nn.distance.sqrt() - 0.5 * MESH_POINT_SPACING).max(0.0);
            if d <= within && best.is_none_or(|(b, _)| d < b) {
                best = Some((d, owner[nn.item as usize]));
            }
        }
        best
    }
}

/// Moves robot Gaussians (world frame, label = link index) into their link frames.
pub(super) fn to_link_frames(robot: &mut GaussianCloud, links: &[(String, Pose)]) {
    for (k, (_, pose)) in links.iter().enumerate() {
        robot.transform(&pose.inverse(), Some(k as u16));
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::robot::{PackageResolver, RobotDescription};

    /// A one-link robot whose only geometry is an OBJ cube of 10 cm, at x = 0.5 m.
    fn mesh_robot(dir: &std::path::Path) -> RobotModel {
        let mut obj = String::new();
        for z in [-0.05, 0.05] {
            for (x, y) in [(-0.05, -0.05), (0.05, -0.05), (0.05, 0.05), (-0.05, 0.05)] {
                obj += &format!("v {x} {y} {z}\n");
            }
        }
        for f in [
            [1, 3, 2],
            [1, 4, 3],
            [5, 6, 7],
            [5, 7, 8],
            [1, 2, 6],
            [1, 6, 5],
            [2, 3, 7],
            [2, 7, 6],
            [3, 4, 8],
            [3, 8, 7],
            [4, 1, 5],
            [4, 5, 8],
        ] {
            obj += &format!("f {} {} {}\n", f[0], f[1], f[2]);
        }
        std::fs::write(dir.join("cube.obj"), obj).unwrap();
        let urdf = r#"<robot name="cube">
  <link name="base"/>
  <link name="box">
    <visual><geometry><mesh filename="cube.obj"/></geometry></visual>
    <collision><geometry><mesh filename="cube.obj"/></geometry></collision>
  </link>
  <joint name="j1" type="revolute"><parent link="base"/><child link="box"/>
    <origin xyz="0.5 0 0.1"/>
    <axis xyz="0 0 1"/><limit lower="-1" upper="1" effort="10" velocity="1"/></joint>
</robot>"#;
        std::fs::write(dir.join("cube.urdf"), urdf).unwrap();
        let config = Some(RobotDescription::without_gripper("box"));
        RobotModel::from_urdf_file(
            &dir.join("cube.urdf"),
            &PackageResolver::with_roots_only([]),
            config,
        )
        .unwrap()
    }

    #[test]
    fn points_near_a_mesh_link_are_the_robots() {
        let dir = tempfile::tempdir().unwrap();
        let model = mesh_robot(dir.path());
        let joints = JointState::from_positions(vec!["j1".into()], vec![0.0]);
        let geometry = RobotGeometry::new(&model, &Pose::identity(), &joints).unwrap();
        let box_link = geometry.links.iter().position(|(n, _)| n == "box").unwrap();
        // 1 cm above the cube's top face (z = 0.15), and on its side face.
        let (d, link) = geometry
            .nearest(&Point3::new(0.52, 0.01, 0.16), 0.02)
            .expect("near the mesh");
        assert_eq!(link, box_link);
        // The distance stands for the surface to within the sample spacing.
        assert!((d - 0.01).abs() < 0.003, "{d}");
        assert!(
            geometry
                .nearest(&Point3::new(0.55, 0.0, 0.1), 0.02)
                .is_some()
        );
        // 5 cm away: the scene's.
        assert!(
            geometry
                .nearest(&Point3::new(0.5, 0.0, 0.2), 0.02)
                .is_none()
        );
        assert!(
            geometry
                .nearest(&Point3::new(0.65, 0.0, 0.1), 0.02)
                .is_none()
        );
    }
}
