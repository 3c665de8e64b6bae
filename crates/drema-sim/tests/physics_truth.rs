//! Physical truth checks: grasping holds by friction, sliding stops as Coulomb friction says,
//! dropped objects come to rest on the table.

#![allow(clippy::unwrap_used)] // a failed unwrap is a failed test

use drema_core::episode::KeyframeAction;
use drema_core::geometry::Pose;
use drema_sim::execute::{ExecutionOptions, execute_keyframes};
use drema_sim::physics::{ObjectSpec, Scene, SceneOptions, TableSpec};
use drema_sim::robot::{PANDA_REST, RobotModel};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

fn table_scene() -> Scene {
    let mut scene = Scene::new(&SceneOptions::default());
    scene.add_table(&TableSpec::horizontal(0.5, 0.0, 0.0, 0.6, 0.6));
    scene
}

/// The TCP pointing straight down at `(x, y, z)`.
fn down(x: f64, y: f64, z: f64) -> Pose {
    Isometry3::from_parts(
        Translation3::new(x, y, z),
        UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI),
    )
}

fn action(pose: Pose, gripper_open: bool) -> KeyframeAction {
    KeyframeAction {
        t_world_tcp: pose,
        gripper_open,
        ignore_collisions: false,
    }
}

#[test]
fn a_dropped_cube_comes_to_rest_on_the_table() {
    let mut scene = table_scene();
    let mut cube = ObjectSpec::cube("cube", 0.05, 0.1, 0.5, 0.0, 0.0);
    cube.pose = Pose::translation(0.5, 0.0, 0.2);
    scene.add_object(&cube).unwrap();
    scene.step_n(480); // 2 s
    let mut heights = Vec::new();
    for _ in 0..240 {
        scene.step();
        heights.push(scene.object_pose("cube").unwrap().translation.z);
    }
    let (lo, hi) = heights
        .iter()
        .fold((f64::MAX, f64::MIN), |(lo, hi), z| (lo.min(*z), hi.max(*z)));
    // No sinking: the centre sits half an edge above the table (within 1 mm).
    assert!(
        (lo - 0.025).abs() < 1e-3 && (hi - 0.025).abs() < 1e-3,
        "z in [{lo}, {hi}]"
    );
    // No jitter above 1 mm once settled.
    assert!(hi - lo < 1e-3, "jitter {}", hi - lo);
    assert!(scene.object_speed("cube").unwrap() < 1e-3);
}

#[test]
fn a_sliding_block_stops_where_coulomb_friction_says() {
    // v0 = 0.5 m/s, μ = 0.5 (block and table): it stops after v0² / (2 μ g) = 2.55 cm.
    let mut scene = table_scene();
    let block = ObjectSpec::cube("block", 0.05, 0.2, 0.4, 0.0, 0.0);
    scene.add_object(&block).unwrap();
    scene.step_n(120);
    scene.set_object_velocity("block", [0.5, 0.0, 0.0]).unwrap();
    let x0 = scene.object_pose("block").unwrap().translation.x;
    scene.step_n(240);
    let pose = scene.object_pose("block").unwrap();
    let travelled = pose.translation.x - x0;
    let expected = 0.5f64.powi(2) / (2.0 * 0.5 * 9.81);
    assert!(
        (travelled - expected).abs() < 0.2 * expected,
        "slid {travelled} m, expected {expected} m"
    );
    assert!(scene.object_speed("block").unwrap() < 1e-3, "still moving");
    assert!(pose.translation.y.abs() < 1e-3 && (pose.translation.z - 0.025).abs() < 1e-3);
}

#[test]
fn the_robot_pushes_a_block_which_slides_and_stops() {
    let mut scene = table_scene();
    scene
        .add_robot(&RobotModel::panda(), Pose::identity(), &PANDA_REST)
        .unwrap();
    scene
        .add_object(&ObjectSpec::cube("block", 0.05, 0.1, 0.45, 0.0, 0.0))
        .unwrap();
    let plan = [
        action(down(0.38, 0.0, 0.15), false),
        action(down(0.38, 0.0, 0.03), false),
        action(down(0.50, 0.0, 0.03), false),
        action(down(0.45, 0.0, 0.15), false),
    ];
    let run = execute_keyframes(&mut scene, &plan, &ExecutionOptions::default()).unwrap();
    assert!(run.all_reached(), "{:?}", run.keyframes);
    scene.step_n(240);
    let block = scene.object_pose("block").unwrap();
    // The closed finger pads (2 cm deep) end with their front face at x = 0.51, so the block's
    // centre is pushed 8.5 cm, then slides on a little as the hand decelerates faster than
    // friction (μg ≈ 4.9 m/s²) slows the block; it stays on the table, upright.
    let moved = block.translation.x - 0.45;
    assert!(moved > 0.08 && moved < 0.11, "moved {moved} m");
    assert!(scene.object_speed("block").unwrap() < 1e-3, "still sliding");
    assert!((block.translation.z - 0.025).abs() < 2e-3);
    assert!(
        block.rotation.angle() < 0.2,
        "tipped over: {}",
        block.rotation.angle()
    );
}

#[test]
fn a_cube_is_picked_and_lifted_without_slipping() {
    let mut scene = table_scene();
    scene
        .add_robot(&RobotModel::panda(), Pose::identity(), &PANDA_REST)
        .unwrap();
    scene
        .add_object(&ObjectSpec::cube("cube", 0.05, 0.1, 0.5, 0.0, 0.0))
        .unwrap();
    let plan = [
        action(down(0.5, 0.0, 0.15), true),
        action(down(0.5, 0.0, 0.025), false),
        action(down(0.5, 0.0, 0.225), false),
    ];
    let run = execute_keyframes(&mut scene, &plan, &ExecutionOptions::default()).unwrap();
    assert!(run.all_reached(), "{:?}", run.keyframes);
    // Closed on a 5 cm cube: each finger stops at 2.5 cm.
    for g in &run.keyframes[1].gripper {
        assert!((g - 0.025).abs() < 2e-3, "finger at {g}");
    }
    let tcp_after_grasp = run.trajectory[run.keyframe_steps[1]].links["panda_hand"];
    let cube_after_grasp = run.trajectory[run.keyframe_steps[1]].objects["cube"];
    let relative_before = tcp_after_grasp.inverse() * cube_after_grasp;
    // Hold in the air for a second.
    scene.step_n(240);
    let cube = scene.object_pose("cube").unwrap();
    assert!(
        (cube.translation.z - 0.225).abs() < 0.01,
        "cube at z = {}",
        cube.translation.z
    );
    let hand = scene
        .link_poses()
        .into_iter()
        .find(|(n, _)| n == "panda_hand")
        .unwrap()
        .1;
    let relative_after = hand.inverse() * cube;
    let slip = (relative_after.translation.vector - relative_before.translation.vector).norm();
    assert!(slip < 3e-3, "the cube slipped {slip} m in the hand");
}
