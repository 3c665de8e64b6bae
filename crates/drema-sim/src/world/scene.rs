//! The world model as physics: a rapier scene at scan time or roto-translated, with the table
//! slab and the objects' convex parts.

use drema_core::episode::JointState;
use drema_core::geometry::Pose;

use super::model::*;
use crate::SimError;
use crate::physics::{ColliderKind, MassSpec, ObjectSpec, Scene, SceneOptions, Shape, TableSpec};

impl WorldModel {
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
                .gripper_fraction(state)
                .or_else(|| r.model.gripper_fraction(&r.joints))
                .unwrap_or(1.0);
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
