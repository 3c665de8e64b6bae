//! A demo prepared for imagination ([`DemoContext`]: keyframes, goal, object bindings) and its
//! candidate transforms (the paper's grid or seeded random ones).

use drema_core::episode::{Episode, EpisodeKind, ObjectStates};
use drema_core::transform::{Candidate, CandidateGrid, EquivariantTransform, TransformSampler};
use nalgebra::Point3;

use crate::world::WorldModel;

use super::context::*;
use super::manifest::*;
use super::options::*;
use super::simulate::*;

pub(super) fn kind_name(t: &EquivariantTransform) -> &'static str {
    match t {
        EquivariantTransform::Identity => "identity",
        EquivariantTransform::Environment { yaw, .. } if *yaw == 0.0 => "translation",
        EquivariantTransform::Environment { .. } => "environment_rotation",
        EquivariantTransform::ObjectRotation { .. } => "object_rotation",
    }
}

/// Prepares a demo: its cameras, goal (from its object states mapped into the world model's
/// object frames, or from a replay of the original in the world model) and initial joints.
pub fn prepare_demo(
    world: &WorldModel,
    name: &str,
    demo: Episode,
    options: &GenerateOptions,
) -> Result<DemoContext, GenerateError> {
    let bad = |problem: String| GenerateError::Demo {
        file: name.to_string(),
        problem,
    };
    if demo.keyframes.is_empty() {
        return Err(bad("the demo has no keyframes".into()));
    }
    if demo.metadata.kind == EpisodeKind::Scan {
        return Err(bad("this is a scan, not a demonstration".into()));
    }
    let mut demo = demo;
    if let Some(robot) = &world.robot {
        fill_link_poses(&mut demo, &robot.model, &robot.base);
    }
    let cameras = policy_cameras(&demo);
    if options.render && cameras.is_empty() {
        return Err(bad("the demo has no camera observations to imitate".into()));
    }
    let initial_joints = demo.steps.first().map(|s| s.joints.clone());
    // The demo's robot must be the world's: its joint names are the world robot's arm joints.
    if let (Some(robot), Some(joints)) = (&world.robot, &initial_joints) {
        let arm = robot.model.arm_joint_names();
        let missing: Vec<&str> = arm
            .iter()
            .filter(|n| !joints.names.contains(n))
            .map(String::as_str)
            .collect();
        if !joints.names.is_empty() && !missing.is_empty() {
            let described = demo
                .robot_description
                .as_deref()
                .and_then(|d| crate::robot::RobotDescription::from_toml(d, "demo").ok())
                .and_then(|d| d.name);
            let demo_robot = described
                .or_else(|| {
                    demo.robot_urdf
                        .as_deref()
                        .and_then(|u| rapier3d_urdf::urdf_rs::read_from_string(u).ok())
                        .map(|u| u.name)
                })
                .map_or("a robot without a URDF attachment".to_string(), |n| {
                    format!("robot {n:?}")
                });
            return Err(bad(format!(
                "the demo's joint state ({}, of {demo_robot}) lacks the arm joints {} of the \
                 world's robot {:?}: demos and scan must come from the same robot",
                joints.names.join(", "),
                missing.join(", "),
                robot.model.name()
            )));
        }
    }
    // Its keyframes must be where its own joint states put the description's TCP.
    if let Some(robot) = &world.robot {
        let agreement = crate::robot::demo_agreement(&robot.model, &robot.base, &demo);
        if !agreement.agrees() {
            return Err(bad(format!(
                "the demo disagrees with itself: {}",
                agreement.describe(&robot.model)
            )));
        }
    }
    let world_initial = world.initial_object_poses();
    let demo_initial = demo
        .steps
        .first()
        .map(|s| s.objects.clone())
        .filter(|o| !o.is_empty())
        .or_else(|| demo.keyframes.first().map(|k| k.objects.clone()))
        .unwrap_or_default();
    let demo_final = demo.final_objects().cloned().unwrap_or_default();
    let known = world_initial
        .keys()
        .all(|n| demo_initial.contains_key(n) && demo_final.contains_key(n));
    let mut context = DemoContext {
        name: name.to_string(),
        episode: demo,
        cameras,
        goal: ObjectStates::new(),
        goal_source: String::new(),
        initial_joints,
        replay_failure: None,
    };
    if known {
        // The demo starts in the scanned layout: its object frames differ from the world
        // model's (volume centroids) by a fixed offset each.
        for (n, pw) in &world_initial {
            let offset = demo_initial[n].inverse() * pw;
            context.goal.insert(n.clone(), demo_final[n] * offset);
        }
        context.goal_source = "demo".into();
        // The untransformed replay, before any candidate: when the demo itself fails in the
        // world model, say why (its candidates will mostly fail for the same reason).
        context.replay_failure = replay_failure(world, &context, options)?;
    } else {
        let identity = Candidate {
            id: 0,
            transform: EquivariantTransform::Identity,
        };
        let (final_objects, _, _) = simulate(world, &context, &identity, options, None, 0)?;
        context.goal = final_objects
            .ok_or_else(|| bad("the original demo cannot be replayed in the world model".into()))?;
        context.goal_source = "replay".into();
    }
    Ok(context)
}

/// Why the untransformed replay of `context` fails in the world model, or `None` when its
/// objects end within τ of the goal.
fn replay_failure(
    world: &WorldModel,
    context: &DemoContext,
    options: &GenerateOptions,
) -> Result<Option<String>, GenerateError> {
    let identity = Candidate {
        id: 0,
        transform: EquivariantTransform::Identity,
    };
    let (final_objects, outcome, _) = simulate(world, context, &identity, options, None, 0)?;
    if let Some(reason) = outcome.reason {
        return Ok(Some(format!("{reason}: {}", outcome.detail)));
    }
    let Some(final_objects) = final_objects else {
        return Ok(Some("the replay ended without object poses".into()));
    };
    let v = drema_core::verify::verify_final_positions(&final_objects, &context.goal, options.tau);
    Ok(v.rejection.map(|_| {
        format!(
            "error_above_tau: an object ended {:.1} mm from its goal (τ = {:.1} mm)",
            v.max_error * 1e3,
            options.tau * 1e3
        )
    }))
}

/// The candidates of a demo.
pub fn candidates(
    demo: &DemoContext,
    options: &GenerateOptions,
    demo_index: usize,
) -> Vec<Candidate> {
    let final_tcp = demo
        .episode
        .keyframes
        .last()
        .map(|k| Point3::from(k.action.t_world_tcp.translation.vector))
        .unwrap_or_else(Point3::origin);
    match options.candidates {
        CandidateSource::Grid => CandidateGrid::default().candidates(&final_tcp),
        CandidateSource::Random { count } => TransformSampler::default().sample(
            count,
            options.seed ^ (demo_index as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15),
            &final_tcp,
        ),
        CandidateSource::Replays { count } => (0..count.max(1) as u32)
            .map(|id| Candidate {
                id,
                transform: EquivariantTransform::Identity,
            })
            .collect(),
    }
}
