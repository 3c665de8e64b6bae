//! The rapier scene: settings, the world with its table, objects and URDF robot as a multibody
//! driven by joint PD motors, stepping, and the poses and joint states read back.

use std::collections::BTreeMap;

use drema_core::episode::{JointState, ObjectStates};
use drema_core::geometry::Pose;
use nalgebra::{Isometry3, UnitQuaternion, Vector3};
use rapier3d::prelude::*;
use rapier3d_urdf::{UrdfLoaderOptions, UrdfMultibodyOptions, UrdfRobot};

use crate::SimError;
use crate::convert::{from_rapier, to_rapier, vec_to_rapier};
use crate::robot::RobotModel;

use super::spec::*;

/// World-level simulation settings; defaults from DESIGN.md (240 Hz, g = −9.81 m/s² along z).
#[derive(Debug, Clone)]
pub struct SceneOptions {
    /// Physics step, seconds.
    pub timestep: f64,
    /// Gravity in the world frame, m/s².
    pub gravity: [f64; 3],
    /// Solver iterations per step (more gives stiffer contacts and grasps).
    pub solver_iterations: usize,
}

impl Default for SceneOptions {
    fn default() -> Self {
        Self {
            timestep: 1.0 / 240.0,
            gravity: [0.0, 0.0, -9.81],
            solver_iterations: 8,
        }
    }
}

/// Natural frequency of contact constraints, Hz (rapier's default is 30).
pub(super) const CONTACT_HZ: f32 = 120.0;

/// One simulated DoF of the robot.
#[derive(Debug, Clone)]
pub(super) struct Dof {
    pub(super) name: String,
    pub(super) handle: MultibodyJointHandle,
    pub(super) axis: JointAxis,
    pub(super) effort: f64,
}

/// The robot inside a scene.
#[derive(Debug, Clone)]
pub(crate) struct RobotInstance {
    pub(crate) model: RobotModel,
    /// `T_world_base`.
    pub(crate) base: Pose,
    pub(super) links: Vec<(String, RigidBodyHandle)>,
    pub(super) arm: Vec<Dof>,
    pub(super) gripper: Vec<Dof>,
    pub(super) tcp_body: RigidBodyHandle,
    /// `T_body_tcp`.
    pub(super) tcp_offset: Isometry3<f64>,
}

/// A rapier world with a table, named objects and optionally one robot.
pub struct Scene {
    pub(super) world: PhysicsWorld,
    pub(super) objects: BTreeMap<String, RigidBodyHandle>,
    pub(super) robot: Option<RobotInstance>,
    /// The last gripper opening commanded (1 open, 0 closed).
    pub(super) gripper_command: f64,
    pub(super) steps: u64,
    pub(super) timestep: f64,
}

impl Scene {
    /// An empty world.
    pub fn new(options: &SceneOptions) -> Self {
        let mut world = PhysicsWorld::new();
        world.gravity = vec_to_rapier(&Vector3::from(options.gravity));
        world.integration_parameters.dt = options.timestep as f32;
        world.integration_parameters.num_solver_iterations = options.solver_iterations.max(1);
        // Contact recycling keeps a pair's old contact points until it has moved 5 cm relative
        // to itself: far too coarse at table-top scale (fingers stalled on stale points 6 mm
        // short of a cube). drema recomputes contacts every step.
        world.integration_parameters.contact_recycling = false;
        // rapier's tolerances scale with a "length unit" (default 1 m: 5 mm of allowed
        // penetration, 2 cm of speculative margin). Table-top objects are ~10 cm.
        world.integration_parameters.length_unit = 0.1;
        // Stiffer contacts than rapier's game-oriented 30 Hz: a 20 N grasp on a 100 g cube
        // otherwise sinks millimetres into it.
        world
            .integration_parameters
            .contact_softness
            .natural_frequency = CONTACT_HZ;
        world
            .integration_parameters
            .static_contact_softness
            .natural_frequency = 2.0 * CONTACT_HZ;
        Self {
            world,
            objects: BTreeMap::new(),
            robot: None,
            gripper_command: 0.0,
            steps: 0,
            timestep: options.timestep,
        }
    }

    /// Seconds simulated so far.
    pub fn time(&self) -> f64 {
        self.steps as f64 * self.timestep
    }

    /// Nanoseconds simulated so far.
    pub fn time_ns(&self) -> u64 {
        (self.steps as f64 * self.timestep * 1e9).round() as u64
    }

    /// The physics step, seconds.
    pub fn timestep(&self) -> f64 {
        self.timestep
    }

    /// Adds the table slab.
    pub fn add_table(&mut self, table: &TableSpec) {
        let n = Vector3::from(table.normal).normalize();
        let rotation = UnitQuaternion::rotation_between(&Vector3::z(), &n).unwrap_or_else(|| {
            UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI)
        }) * UnitQuaternion::from_axis_angle(&Vector3::z_axis(), table.yaw);
        let top = Vector3::from(table.top_center);
        let center = top - n * (table.thickness / 2.0);
        let pose = Isometry3::from_parts(center.into(), rotation);
        let body = self
            .world
            .bodies
            .insert(RigidBodyBuilder::fixed().pose(to_rapier(&pose)));
        let collider = ColliderBuilder::cuboid(
            table.half_extents[0] as f32,
            table.half_extents[1] as f32,
            (table.thickness / 2.0) as f32,
        )
        .friction(table.friction as f32);
        self.world
            .colliders
            .insert_with_parent(collider, body, &mut self.world.bodies);
    }

    /// Adds an object; names must be unique.
    pub fn add_object(&mut self, spec: &ObjectSpec) -> Result<(), SimError> {
        let bad = |problem: String| SimError::InvalidObject {
            object: spec.name.clone(),
            problem,
        };
        if self.objects.contains_key(&spec.name) {
            return Err(bad("an object of this name already exists".into()));
        }
        if !spec.pose.translation.vector.iter().all(|v| v.is_finite()) {
            return Err(bad("non-finite pose".into()));
        }
        let shape = build_shape(spec)?;
        let mass = match spec.mass {
            MassSpec::Kilograms(m) => m,
            MassSpec::Density(rho) => rho * shape_volume(&spec.shape),
        };
        let usable_mass = mass.is_finite() && mass > 0.0;
        if !spec.fixed && !usable_mass {
            return Err(bad(format!("mass must be positive, got {mass} kg")));
        }
        let builder = if spec.fixed {
            RigidBodyBuilder::fixed()
        } else {
            RigidBodyBuilder::dynamic()
        };
        let body = self
            .world
            .bodies
            .insert(builder.pose(to_rapier(&spec.pose)));
        let mut collider = ColliderBuilder::new(shape)
            .friction(spec.friction as f32)
            .restitution(spec.restitution as f32);
        if !spec.fixed {
            collider = collider.mass(mass as f32);
        }
        if !spec.collidable {
            collider = collider
                .collision_groups(InteractionGroups::none())
                .solver_groups(InteractionGroups::none());
        }
        self.world
            .colliders
            .insert_with_parent(collider, body, &mut self.world.bodies);
        self.objects.insert(spec.name.clone(), body);
        Ok(())
    }

    /// Adds `model` with its base at `T_world_base`, arm joints at `q` (radians / metres, base
    /// to tip) and the gripper open. The arm is gravity-compensated, as the Panda's own
    /// controller is; objects still feel its contacts and its motors' limited torques.
    pub fn add_robot(&mut self, model: &RobotModel, base: Pose, q: &[f64]) -> Result<(), SimError> {
        let options = UrdfLoaderOptions {
            make_roots_fixed: true,

            mesh_converter: Some(MeshConverter::ConvexHull),
            rigid_body_blueprint: RigidBodyBuilder::dynamic()
                .gravity_scale(0.0)
                .can_sleep(false),
            collider_blueprint: ColliderBuilder::default().density(0.0).friction(1.0),
            ..Default::default()
        };
        // Mesh paths were resolved to absolute paths when the model was parsed.
        let mut urdf_robot = UrdfRobot::from_robot(&model.urdf, options, std::path::Path::new("/"));
        // Place the robot: its root body where the base puts it. rapier squeezes an empty root
        // link (pybullet_data's `world`) away and roots the robot at the next link, so the
        // root body is found among the built links, not assumed to be the URDF's root.
        let children: Vec<usize> = urdf_robot.joints.iter().map(|j| j.link2).collect();
        if let Some(root) = (0..urdf_robot.links.len()).find(|i| !children.contains(i)) {
            let name = &model.urdf.links[urdf_robot.links[root].urdf_link_index].name;
            let t_base_root = model
                .link_poses_for(&Default::default())
                .into_iter()
                .find(|(n, _)| n == name)
                .map_or_else(|| model.t_root_base.inverse(), |(_, p)| p);
            let now = from_rapier(urdf_robot.links[root].body.position());
            let correction = base * t_base_root * now.inverse();
            for link in &mut urdf_robot.links {
                let placed = correction * from_rapier(link.body.position());
                link.body.set_position(to_rapier(&placed), false);
            }
        }
        for link in &urdf_robot.links {
            let source = &model.urdf.links[link.urdf_link_index];
            if link.colliders.len() < source.collision.len() {
                let detail = source
                    .collision
                    .iter()
                    .map(|c| match &c.geometry {
                        rapier3d_urdf::urdf_rs::Geometry::Mesh { filename, .. } => {
                            format!("mesh {filename}")
                        }
                        other => format!("{other:?}"),
                    })
                    .collect::<Vec<_>>()
                    .join(", ");
                return Err(SimError::MissingCollider {
                    link: source.name.clone(),
                    detail,
                });
            }
        }
        let link_names: Vec<String> = urdf_robot
            .links
            .iter()
            .map(|l| model.urdf.links[l.urdf_link_index].name.clone())
            .collect();
        let joint_names: Vec<String> = urdf_robot
            .joints
            .iter()
            .map(|j| model.urdf.joints[j.urdf_joint_index].name.clone())
            .collect();
        let handles = urdf_robot.insert_using_multibody_joints(
            &mut self.world.bodies,
            &mut self.world.colliders,
            &mut self.world.multibody_joints,
            UrdfMultibodyOptions::DISABLE_SELF_CONTACTS,
        );
        let links: Vec<(String, RigidBodyHandle)> = link_names
            .iter()
            .cloned()
            .zip(handles.links.iter().map(|l| l.body))
            .collect();
        let dof_of = |name: &str, revolute: bool, effort: f64| -> Result<Dof, SimError> {
            let i = joint_names
                .iter()
                .position(|n| n == name)
                .ok_or_else(|| SimError::Urdf {
                    file: model.urdf.name.clone(),
                    problem: format!("joint {name} was not built"),
                })?;
            let handle = handles.joints[i].joint.ok_or_else(|| SimError::Urdf {
                file: model.urdf.name.clone(),
                problem: format!("joint {name} is not part of the robot's multibody"),
            })?;
            Ok(Dof {
                name: name.to_string(),
                handle,
                axis: if revolute {
                    JointAxis::AngX
                } else {
                    JointAxis::LinX
                },
                effort,
            })
        };
        let arm = model
            .arm
            .iter()
            .map(|&i| {
                let j = &model.chain[i];
                dof_of(&j.name, j.revolute, j.effort)
            })
            .collect::<Result<Vec<_>, _>>()?;
        let gripper = model
            .gripper
            .iter()
            .map(|g| dof_of(&g.joint.name, g.joint.revolute, g.effort))
            .collect::<Result<Vec<_>, _>>()?;

        // Gripper joints that mimic another (the Panda's second finger, the xArm's five
        // knuckles) are coupled to it, as the real hand's mechanism couples them: a grasp
        // centres the object between the fingers.
        for (dof, joint) in gripper.iter().zip(&model.gripper) {
            let Some((leader_name, multiplier, offset)) = &joint.mimics else {
                continue;
            };
            let Some(leader) = gripper.iter().find(|d| &d.name == leader_name) else {
                continue;
            };
            let leader_link = self
                .world
                .multibody_joints
                .get(leader.handle)
                .map(|(_, id)| id);
            if let (Some(leader_link), Some((mb, follower_link))) =
                (leader_link, self.world.multibody_joints.get_mut(dof.handle))
            {
                // `axis` indexes the joint's spatial coordinates (LinX = 0 … AngX = 3): with 0
                // for a revolute joint rapier would read its (always zero) x translation as
                // its position and never pull a drifting follower back.
                mb.add_dof_coupling(rapier3d::dynamics::MultibodyDofCoupling {
                    link1: leader_link,
                    dof1: 0,
                    axis1: leader.axis as usize,
                    link2: follower_link,
                    dof2: 0,
                    axis2: dof.axis as usize,
                    coeff: *multiplier as f32,
                    offset: *offset as f32,
                });
            }
        }

        // A gripper finger weighs 15 g, but its drive's reflected inertia is far larger; without
        // it the finger–object contacts are as soft as the finger is light (rapier scales
        // contact stiffness with the effective mass) and a 20 N squeeze sinks a centimetre in.
        let armature = arm.iter().zip(model.arm_armature()).chain(
            gripper
                .iter()
                .map(|d| (d, model.description.gains.gripper_armature)),
        );
        for (dof, value) in armature {
            if let Some((mb, id)) = self.world.multibody_joints.get_mut(dof.handle) {
                let index = mb.link(id).map(|l| l.assembly_id());
                if let Some(i) = index {
                    mb.armature_mut()[i] = value as f32;
                }
            }
        }

        // The TCP rides on the nearest chain link that has a body.
        let chain = model.chain_poses(&model.rest());
        let tcp_in_base = model.fk(&model.rest());
        let (tcp_link, body_in_base) = chain
            .iter()
            .rev()
            .find_map(|(name, pose)| {
                links
                    .iter()
                    .find(|(n, _)| n == name)
                    .map(|(_, h)| (*h, *pose))
            })
            .ok_or(SimError::Urdf {
                file: model.urdf.name.clone(),
                problem: "no link of the TCP chain has a body".into(),
            })?;
        let instance = RobotInstance {
            model: model.clone(),
            base,
            links,
            arm,
            gripper,
            tcp_body: tcp_link,
            tcp_offset: body_in_base.inverse() * tcp_in_base,
        };
        // The fixed root collapses to 0 DoF on the first forward kinematics.
        if let Some(mb) = self
            .world
            .multibody_joints
            .get_mut(instance.arm[0].handle)
            .map(|(mb, _)| mb)
        {
            mb.forward_kinematics(&self.world.bodies, true);
        }
        self.robot = Some(instance);
        self.set_robot_configuration(q, 1.0)?;
        self.command_arm(q, None)?;
        self.command_gripper(1.0)?;
        Ok(())
    }

    pub(crate) fn robot(&self) -> Result<&RobotInstance, SimError> {
        self.robot.as_ref().ok_or(SimError::NoRobot)
    }

    /// The robot model, if there is a robot.
    pub fn robot_model(&self) -> Option<&RobotModel> {
        self.robot.as_ref().map(|r| &r.model)
    }

    /// Teleports the robot to arm joints `q` and gripper opening `gripper` (a fraction: 1
    /// open, 0 closed, each gripper joint between its described positions), with zero
    /// velocity. Joint positions outside their limits are clamped.
    pub fn set_robot_configuration(&mut self, q: &[f64], gripper: f64) -> Result<(), SimError> {
        let robot = self.robot.as_ref().ok_or(SimError::NoRobot)?;
        let limits = robot.model.arm_limits();
        let mut targets: Vec<(MultibodyJointHandle, JointAxis, f64)> = robot
            .arm
            .iter()
            .zip(q)
            .zip(&limits)
            .map(|((d, qi), [lo, hi])| (d.handle, d.axis, qi.clamp(*lo, *hi)))
            .collect();
        for (d, g) in robot.gripper.iter().zip(&robot.model.gripper) {
            let [lo, hi] = g.joint.limits;
            targets.push((d.handle, d.axis, g.at(gripper).clamp(lo, hi)));
        }
        let Some(first) = targets.first().map(|t| t.0) else {
            return Ok(());
        };
        let Some((mb, _)) = self.world.multibody_joints.get_mut(first) else {
            return Ok(());
        };
        let mut displacement = vec![0.0f32; mb.ndofs()];
        for (handle, axis, value) in &targets {
            // Every DoF of the robot lives in the same multibody.
            let link_id = self.world.multibody_joints.get(*handle).map(|(_, id)| id);
            if let Some(id) = link_id {
                let (mb, _) = self
                    .world
                    .multibody_joints
                    .get(first)
                    .expect("robot multibody");
                let link = mb.link(id).expect("robot link");
                let current = coordinate(link.joint(), *axis);
                displacement[link.assembly_id()] = *value as f32 - current;
            }
        }
        let (mb, _) = self
            .world
            .multibody_joints
            .get_mut(first)
            .expect("robot multibody");
        mb.apply_displacements(&displacement);
        mb.generalized_velocity_mut().fill(0.0);
        mb.forward_kinematics(&self.world.bodies, false);
        mb.update_rigid_bodies(&mut self.world.bodies, true);
        Ok(())
    }

    /// Sets the arm's motor targets: positions `q` and, if given, feed-forward velocities.
    pub fn command_arm(&mut self, q: &[f64], qdot: Option<&[f64]>) -> Result<(), SimError> {
        let robot = self.robot.as_ref().ok_or(SimError::NoRobot)?;
        // The description's gains: acceleration-based for the arm (ω² and 2ζω, independent of
        // link inertia).
        let gains = &robot.model.description.gains;
        let (k, d) = (gains.arm_stiffness as f32, gains.arm_damping as f32);
        for (i, dof) in robot.arm.iter().enumerate() {
            let v = qdot.map_or(0.0, |v| v[i]) as f32;
            if let Some((mb, id)) = self.world.multibody_joints.get_mut(dof.handle) {
                let joint = &mut mb.link_mut(id).expect("robot link").joint.data;
                joint.set_motor(dof.axis, q[i] as f32, v, k, d);
                joint.set_motor_max_force(dof.axis, dof.effort as f32);
            }
        }
        Ok(())
    }

    /// Drives every gripper joint toward opening `fraction` (1 open, 0 closed; each joint
    /// toward its described position there) with its effort limit (the description's, else the
    /// URDF's: 20 N per Panda finger): a grasp squeezes with that force and holds by friction.
    pub fn command_gripper(&mut self, fraction: f64) -> Result<(), SimError> {
        let robot = self.robot.as_ref().ok_or(SimError::NoRobot)?;
        self.gripper_command = fraction;
        // Force-based for the gripper, so that a closed gripper squeezes with a real force
        // capped at its effort limit.
        let gains = &robot.model.description.gains;
        let (k, d) = (gains.gripper_stiffness as f32, gains.gripper_damping as f32);
        for (dof, g) in robot.gripper.iter().zip(&robot.model.gripper) {
            if let Some((mb, id)) = self.world.multibody_joints.get_mut(dof.handle) {
                let joint = &mut mb.link_mut(id).expect("robot link").joint.data;
                joint.set_motor_model(dof.axis, MotorModel::ForceBased);
                joint.set_motor_position(dof.axis, g.at(fraction) as f32, k, d);
                joint.set_motor_max_force(dof.axis, dof.effort as f32);
            }
        }
        Ok(())
    }

    /// Whether the gripper was last commanded open (toward more than half its opening range),
    /// whatever the fingers are holding.
    pub fn gripper_commanded_open(&self) -> bool {
        self.robot.is_some() && self.gripper_command > 0.5
    }

    /// Advances the simulation by one step.
    pub fn step(&mut self) {
        self.world.step();
        self.steps += 1;
    }

    /// Advances the simulation by `n` steps.
    pub fn step_n(&mut self, n: usize) {
        for _ in 0..n {
            self.step();
        }
    }

    /// `T_world_object` of `name`.
    pub fn object_pose(&self, name: &str) -> Option<Pose> {
        self.objects
            .get(name)
            .map(|h| from_rapier(self.world.bodies[*h].position()))
    }

    /// Linear speed of object `name`, m/s.
    pub fn object_speed(&self, name: &str) -> Option<f64> {
        self.objects
            .get(name)
            .map(|h| self.world.bodies[*h].linvel().length() as f64)
    }

    /// Sets the linear velocity (world frame, m/s) of object `name`.
    pub fn set_object_velocity(&mut self, name: &str, velocity: [f64; 3]) -> Result<(), SimError> {
        let h = *self
            .objects
            .get(name)
            .ok_or_else(|| SimError::InvalidObject {
                object: name.to_string(),
                problem: "no such object".into(),
            })?;
        self.world.bodies[h].set_linvel(vec_to_rapier(&Vector3::from(velocity)), true);
        Ok(())
    }

    /// Mass of object `name`, kg (0 for fixed objects).
    pub fn object_mass(&self, name: &str) -> Option<f64> {
        self.objects
            .get(name)
            .map(|h| self.world.bodies[*h].mass() as f64)
    }

    /// Every object's pose.
    pub fn object_poses(&self) -> ObjectStates {
        self.objects
            .iter()
            .map(|(n, h)| (n.clone(), from_rapier(self.world.bodies[*h].position())))
            .collect()
    }

    /// Every object's name.
    pub fn object_names(&self) -> Vec<String> {
        self.objects.keys().cloned().collect()
    }

    /// `(URDF link name, T_world_link)` of every simulated robot link, for posing the robot's
    /// Gaussians in the renderer. Empty without a robot.
    pub fn link_poses(&self) -> Vec<(String, Pose)> {
        self.robot.as_ref().map_or_else(Vec::new, |r| {
            r.links
                .iter()
                .map(|(n, h)| (n.clone(), from_rapier(self.world.bodies[*h].position())))
                .collect()
        })
    }

    /// `T_world_tcp` as simulated.
    pub fn tcp_pose(&self) -> Result<Pose, SimError> {
        let r = self.robot()?;
        Ok(from_rapier(self.world.bodies[r.tcp_body].position()) * r.tcp_offset)
    }

    pub(super) fn dof_state(&self, dof: &Dof) -> (f64, f64) {
        let Some((mb, id)) = self.world.multibody_joints.get(dof.handle) else {
            return (f64::NAN, f64::NAN);
        };
        let link = mb.link(id).expect("robot link");
        let q = coordinate(link.joint(), dof.axis) as f64;
        let v = mb.joint_velocity(link).get(0).copied().unwrap_or(0.0) as f64;
        (q, v)
    }

    /// Arm joint positions (rad / m), base to tip.
    pub fn arm_positions(&self) -> Result<Vec<f64>, SimError> {
        let r = self.robot()?;
        Ok(r.arm.iter().map(|d| self.dof_state(d).0).collect())
    }

    /// Gripper joint positions (m per finger).
    pub fn gripper_positions(&self) -> Result<Vec<f64>, SimError> {
        let r = self.robot()?;
        Ok(r.gripper.iter().map(|d| self.dof_state(d).0).collect())
    }

    /// Every robot joint's position and velocity (arm, then gripper), by URDF name.
    pub fn joint_state(&self) -> JointState {
        let Some(r) = &self.robot else {
            return JointState::default();
        };
        let mut js = JointState::default();
        for d in r.arm.iter().chain(&r.gripper) {
            let (q, v) = self.dof_state(d);
            js.names.push(d.name.clone());
            js.positions.push(q);
            js.velocities.push(v);
        }
        js
    }

    /// A hash of the exact bit patterns of every body's pose and velocity (FNV-1a, stable
    /// across platforms and Rust versions): equal hashes mean bit-identical states.
    pub fn state_hash(&self) -> u64 {
        let mut h: u64 = 0xcbf2_9ce4_8422_2325;
        let mut eat = |v: f32| {
            for b in v.to_bits().to_le_bytes() {
                h ^= b as u64;
                h = h.wrapping_mul(0x0000_0100_0000_01b3);
            }
        };
        for (_, body) in self.world.bodies.iter() {
            let p = body.position();
            for v in [p.translation.x, p.translation.y, p.translation.z] {
                eat(v);
            }
            for v in [p.rotation.x, p.rotation.y, p.rotation.z, p.rotation.w] {
                eat(v);
            }
            let (l, a) = (body.linvel(), body.angvel());
            for v in [l.x, l.y, l.z, a.x, a.y, a.z] {
                eat(v);
            }
        }
        h
    }
}

/// The generalized coordinate of a one-DoF joint along `axis`.
pub(super) fn coordinate(joint: &MultibodyJoint, axis: JointAxis) -> f32 {
    match axis {
        JointAxis::LinX => joint.coords()[0],
        _ => joint.coords()[3],
    }
}
