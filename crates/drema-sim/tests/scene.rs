//! The scene API (tables, objects, mass, flags), keyframe outcomes, link poses and
//! determinism.

#![allow(clippy::unwrap_used)] // a failed unwrap is a failed test

use drema_core::episode::KeyframeAction;
use drema_core::geometry::Pose;
use drema_sim::execute::{ExecutionOptions, KeyframeOutcome, execute_keyframes};
use drema_sim::physics::{
    ColliderKind, MassSpec, ObjectSpec, Scene, SceneOptions, Shape, TableSpec, mesh_volume,
};
use drema_sim::robot::{PANDA_REST, RobotModel};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

fn down(x: f64, y: f64, z: f64) -> Pose {
    Isometry3::from_parts(
        Translation3::new(x, y, z),
        UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI),
    )
}

fn act(pose: Pose, gripper_open: bool) -> KeyframeAction {
    KeyframeAction {
        t_world_tcp: pose,
        gripper_open,
        ignore_collisions: false,
    }
}

/// A closed L-shaped mesh (two unit-ish boxes fused): concave, so its convex hull is larger
/// than it is.
fn l_shape(scale: f64) -> (Vec<[f64; 3]>, Vec<[u32; 3]>) {
    // Extrude the L polygon (0,0)-(2,0)-(2,1)-(1,1)-(1,2)-(0,2) along z ∈ [0, 1].
    let poly = [
        [0.0, 0.0],
        [2.0, 0.0],
        [2.0, 1.0],
        [1.0, 1.0],
        [1.0, 2.0],
        [0.0, 2.0],
    ];
    let mut v = Vec::new();
    for z in [0.0, 1.0] {
        for p in poly {
            v.push([p[0] * scale, p[1] * scale, z * scale]);
        }
    }
    let mut t: Vec<[u32; 3]> = Vec::new();
    // Bottom (facing −z) and top (+z) as fans from a reflex-safe split into two rectangles.
    for (a, b, c, d) in [(0u32, 1, 2, 3), (0, 3, 4, 5)] {
        t.push([a, c, b]);
        t.push([a, d, c]);
        t.push([a + 6, b + 6, c + 6]);
        t.push([a + 6, c + 6, d + 6]);
    }
    for i in 0..6u32 {
        let j = (i + 1) % 6;
        t.push([i, j, j + 6]);
        t.push([i, j + 6, i + 6]);
    }
    (v, t)
}

#[test]
fn mesh_volume_and_density_give_the_mass() {
    let (v, t) = l_shape(0.1);
    // Three 0.1 m cubes.
    assert!((mesh_volume(&v, &t) - 3e-3).abs() < 1e-12);
    let mut scene = Scene::new(&SceneOptions::default());
    scene.add_table(&TableSpec::horizontal(0.0, 0.0, 0.0, 1.0, 1.0));
    let mut spec = ObjectSpec::new(
        "l",
        Shape::Mesh {
            vertices: v,
            triangles: t,
        },
        Pose::translation(0.0, 0.0, 0.001),
    );
    spec.collider = ColliderKind::ConvexDecomposition {
        resolution: 32,
        max_convex_hulls: 8,
    };
    spec.mass = MassSpec::Density(1000.0);
    scene.add_object(&spec).unwrap();
    assert!(
        (scene.object_mass("l").unwrap() - 3.0).abs() < 1e-3,
        "{}",
        scene.object_mass("l").unwrap()
    );
    scene.step_n(240);
    // The concave part stays concave: a ball dropped into the notch of the L lands on the
    // table (z ≈ radius), which it could not do on the convex hull.
    let mut ball = ObjectSpec::new(
        "ball",
        Shape::Sphere { radius: 0.02 },
        Pose::translation(0.16, 0.16, 0.2),
    );
    ball.mass = MassSpec::Kilograms(0.05);
    scene.add_object(&ball).unwrap();
    scene.step_n(480);
    let z = scene.object_pose("ball").unwrap().translation.z;
    assert!((z - 0.02).abs() < 2e-3, "ball rests at z = {z}");
}

#[test]
fn convex_hull_fills_the_notch() {
    let (v, t) = l_shape(0.1);
    let mut scene = Scene::new(&SceneOptions::default());
    scene.add_table(&TableSpec::horizontal(0.0, 0.0, 0.0, 1.0, 1.0));
    let mut spec = ObjectSpec::new(
        "l",
        Shape::Mesh {
            vertices: v,
            triangles: t,
        },
        Pose::translation(0.0, 0.0, 0.001),
    );
    spec.collider = ColliderKind::ConvexHull;
    spec.fixed = true;
    scene.add_object(&spec).unwrap();
    let mut ball = ObjectSpec::new(
        "ball",
        Shape::Sphere { radius: 0.02 },
        Pose::translation(0.16, 0.16, 0.2),
    );
    ball.mass = MassSpec::Kilograms(0.05);
    scene.add_object(&ball).unwrap();
    scene.step_n(480);
    let p = scene.object_pose("ball").unwrap();
    // It rolled off the hull's slanted face or sits on it, but never reaches the table in the notch.
    assert!(
        !((p.translation.x - 0.16).abs() < 0.03
            && (p.translation.y - 0.16).abs() < 0.03
            && p.translation.z < 0.05),
        "{p:?}"
    );
}

#[test]
fn given_mass_fixed_and_non_collidable_objects() {
    let mut scene = Scene::new(&SceneOptions::default());
    scene.add_table(&TableSpec::horizontal(0.5, 0.0, 0.0, 0.5, 0.5));
    scene
        .add_object(&ObjectSpec::cube("heavy", 0.05, 2.5, 0.4, 0.0, 0.0))
        .unwrap();
    assert!((scene.object_mass("heavy").unwrap() - 2.5).abs() < 1e-5);
    let mut pillar = ObjectSpec::cube("pillar", 0.05, 1.0, 0.6, 0.0, 0.3);
    pillar.fixed = true;
    scene.add_object(&pillar).unwrap();
    let mut marker = ObjectSpec::cube("marker", 0.05, 0.1, 0.5, 0.2, 0.0);
    marker.fixed = true;
    marker.collidable = false;
    scene.add_object(&marker).unwrap();
    // A cube dropped onto the non-collidable marker falls through it onto the table.
    let mut falling = ObjectSpec::cube("falling", 0.04, 0.1, 0.5, 0.2, 0.2);
    falling.pose = Pose::translation(0.5, 0.2, 0.2);
    scene.add_object(&falling).unwrap();
    scene.step_n(480);
    // The fixed pillar floats where it was put; the dynamic one rests on the table.
    assert!((scene.object_pose("pillar").unwrap().translation.z - 0.325).abs() < 1e-6);
    assert!((scene.object_pose("heavy").unwrap().translation.z - 0.025).abs() < 1e-3);
    assert!((scene.object_pose("falling").unwrap().translation.z - 0.02).abs() < 1e-3);
    assert!(
        scene
            .add_object(&ObjectSpec::cube("heavy", 0.05, 1.0, 0.0, 0.0, 0.0))
            .is_err()
    );
    let mut bad = ObjectSpec::cube("bad", 0.05, 1.0, 0.0, 0.0, 0.0);
    bad.mass = MassSpec::Kilograms(-1.0);
    assert!(scene.add_object(&bad).is_err());
    let tri = ObjectSpec {
        collider: ColliderKind::TriMesh,
        ..ObjectSpec::new(
            "tri",
            Shape::Mesh {
                vertices: l_shape(0.1).0,
                triangles: l_shape(0.1).1,
            },
            Pose::identity(),
        )
    };
    assert!(
        scene.add_object(&tri).is_err(),
        "dynamic trimesh must be refused"
    );
}

#[test]
fn restitution_makes_a_ball_bounce() {
    let bounce_height = |restitution: f64| {
        let mut scene = Scene::new(&SceneOptions::default());
        let mut table = TableSpec::horizontal(0.0, 0.0, 0.0, 0.5, 0.5);
        table.friction = 0.5;
        scene.add_table(&table);
        let mut ball = ObjectSpec::new(
            "ball",
            Shape::Sphere { radius: 0.02 },
            Pose::translation(0.0, 0.0, 0.32),
        );
        ball.restitution = restitution;
        ball.mass = MassSpec::Kilograms(0.05);
        scene.add_object(&ball).unwrap();
        // Fall 0.3 m (≈ 0.25 s), then find the highest point of the first bounce.
        scene.step_n(72);
        let mut top: f64 = 0.0;
        for _ in 0..240 {
            scene.step();
            top = top.max(scene.object_pose("ball").unwrap().translation.z - 0.02);
        }
        top
    };
    let dead = bounce_height(0.0);
    let lively = bounce_height(0.8);
    // e = 0.8 returns e² = 64 % of the drop height (rapier averages the restitution of the
    // pair, the table's being 0, so 0.4² of 0.3 m ≈ 4.8 cm); e = 0 does not bounce.
    assert!(dead < 0.005, "dead ball bounced {dead} m");
    assert!(lively > 0.03 && lively < 0.07, "bounced {lively} m");
}

#[test]
fn a_table_from_a_tilted_plane_holds_objects_on_its_surface() {
    // The plane z = 0.1 x + 0.05, i.e. −0.1 x + z − 0.05 = 0; high friction keeps a cube put.
    let mut table = TableSpec::from_plane([-0.1, 0.0, 1.0, -0.05], 0.5, 0.0, 0.4, 0.4);
    table.friction = 1.0;
    let top = table.top_center;
    assert!((top[2] - (0.1 * top[0] + 0.05)).abs() < 1e-9);
    let mut scene = Scene::new(&SceneOptions::default());
    scene.add_table(&table);
    let n = Vector3::new(-0.1, 0.0, 1.0).normalize();
    let rot = UnitQuaternion::rotation_between(&Vector3::z(), &n).unwrap();
    let c = Vector3::from(top) + n * 0.025;
    let mut cube = ObjectSpec::cube("cube", 0.05, 0.1, 0.0, 0.0, 0.0);
    cube.pose = Isometry3::from_parts(c.into(), rot);
    cube.friction = 1.0;
    scene.add_object(&cube).unwrap();
    scene.step_n(480);
    let p = scene.object_pose("cube").unwrap().translation.vector;
    let height = n.dot(&(p - Vector3::from(top)));
    assert!(
        (height - 0.025).abs() < 1e-3,
        "height above the plane {height}"
    );
    assert!((p - c).norm() < 2e-3, "slid {}", (p - c).norm());
}

fn robot_scene() -> Scene {
    let mut scene = Scene::new(&SceneOptions::default());
    scene.add_table(&TableSpec::horizontal(0.5, 0.0, 0.0, 0.6, 0.6));
    scene
        .add_robot(&RobotModel::panda(), Pose::identity(), &PANDA_REST)
        .unwrap();
    scene
}

#[test]
fn link_poses_follow_the_kinematic_chain() {
    let scene = robot_scene();
    let model = RobotModel::panda();
    let chain = model.chain_poses(&PANDA_REST);
    let links = scene.link_poses();
    assert_eq!(
        links.len(),
        11,
        "{:?}",
        links.iter().map(|l| &l.0).collect::<Vec<_>>()
    );
    for (name, pose) in &links {
        if let Some((_, expected)) = chain.iter().find(|(n, _)| n == name) {
            assert!(
                (pose.translation.vector - expected.translation.vector).norm() < 1e-5,
                "{name}"
            );
            assert!(pose.rotation.angle_to(&expected.rotation) < 1e-5, "{name}");
        }
    }
    let tcp = scene.tcp_pose().unwrap();
    assert!((tcp.translation.vector - model.fk(&PANDA_REST).translation.vector).norm() < 1e-5);
}

#[test]
fn unreachable_and_blocked_keyframes_are_reported() {
    let mut scene = robot_scene();
    let run = execute_keyframes(
        &mut scene,
        &[act(down(1.5, 0.0, 0.3), true)],
        &ExecutionOptions::default(),
    )
    .unwrap();
    match &run.keyframes[0].outcome {
        KeyframeOutcome::Unreachable { position_error, .. } => assert!(*position_error > 0.5),
        other => panic!("{other:?}"),
    }
    // The arm did not move toward an unreachable target.
    assert!(run.trajectory.len() <= 2);

    // A fixed block in the way: the TCP cannot get down to the table through it.
    let mut scene = robot_scene();
    let mut wall = ObjectSpec::cube("wall", 0.2, 1.0, 0.5, 0.0, 0.0);
    wall.fixed = true;
    scene.add_object(&wall).unwrap();
    let options = ExecutionOptions {
        settle_timeout: 0.5,
        ..Default::default()
    };
    let run = execute_keyframes(
        &mut scene,
        &[
            act(down(0.5, 0.0, 0.35), true),
            act(down(0.5, 0.0, 0.05), true),
            act(down(0.4, 0.0, 0.3), true),
        ],
        &options,
    )
    .unwrap();
    assert!(run.keyframes[0].outcome.reached());
    match &run.keyframes[1].outcome {
        KeyframeOutcome::Timeout { position_error, .. } => {
            assert!(*position_error > 0.05, "{position_error}")
        }
        other => panic!("{other:?}"),
    }
    assert_eq!(
        run.keyframes.len(),
        2,
        "execution stops at the first failure"
    );
    assert!(!run.all_reached());
}

fn pick_and_place_hash(steps_after: usize) -> (u64, Vec<KeyframeOutcome>) {
    let mut scene = robot_scene();
    scene
        .add_object(&ObjectSpec::cube("cube", 0.05, 0.1, 0.5, 0.0, 0.0))
        .unwrap();
    scene
        .add_object(&ObjectSpec::cube("other", 0.05, 0.2, 0.35, -0.2, 0.0))
        .unwrap();
    let plan = [
        act(down(0.5, 0.0, 0.15), true),
        act(down(0.5, 0.0, 0.025), false),
        act(down(0.45, 0.15, 0.15), false),
        act(down(0.45, 0.15, 0.03), true),
        act(down(0.45, 0.15, 0.15), true),
    ];
    let run = execute_keyframes(&mut scene, &plan, &ExecutionOptions::default()).unwrap();
    scene.step_n(steps_after);
    (
        scene.state_hash(),
        run.keyframes.into_iter().map(|k| k.outcome).collect(),
    )
}

#[test]
fn simulation_is_bit_for_bit_deterministic() {
    let (a, outcomes) = pick_and_place_hash(100);
    let (b, _) = pick_and_place_hash(100);
    assert_eq!(a, b);
    assert!(outcomes.iter().all(|o| o.reached()), "{outcomes:?}");
    // Pinned: a change here means the simulation's behaviour changed (rapier upgrade, control
    // or scene change). Re-pin deliberately, never to silence a flaky run.
    assert_eq!(a, PINNED_PICK_AND_PLACE_HASH, "new hash {a:#018x}");
}

const PINNED_PICK_AND_PLACE_HASH: u64 = 0x6583_9209_04ed_817d;
