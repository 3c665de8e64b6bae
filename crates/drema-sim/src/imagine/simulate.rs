//! One candidate in physics: the world model's scene transformed, the keyframes executed with IK,
//! the final object poses and the snapshots to render.

use drema_core::episode::{Episode, Keyframe, KeyframeAction, ObjectStates};
use drema_core::geometry::Pose;
use drema_core::transform::Candidate;
use nalgebra::{Point3, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::execute::SETTLE_S;
use crate::execute::{ExecutionOptions, execute_keyframes};
use crate::physics::{ObjectSpec, SceneOptions};
use crate::world::WorldModel;

use super::augment::*;
use super::context::*;
use super::manifest::*;
use super::options::*;

/// Imagines one candidate: returns the final object poses (None when a keyframe was not
/// reached) and, when `episode` is asked for, the recorded episode with its record outcome.
pub(super) fn simulate(
    world: &WorldModel,
    demo: &DemoContext,
    candidate: &Candidate,
    options: &GenerateOptions,
    mut episode: Option<&mut Episode>,
    index: usize,
) -> Result<(Option<ObjectStates>, Outcome, Scenery), GenerateError> {
    let transform = candidate.transform;
    let t = transform.isometry();
    let t_env = if transform.moves_environment() {
        t
    } else {
        Pose::identity()
    };
    let mut rng = ChaCha8Rng::seed_from_u64(
        options.seed ^ (index as u64 + 1).wrapping_mul(0xD1B5_4A32_D192_ED03),
    );
    let actions: Vec<KeyframeAction> = demo
        .episode
        .keyframes
        .iter()
        .map(|k| transform.apply_to_action(&k.action))
        .collect();
    let distractors = place_distractors(world, &t, &t_env, &actions, &options.augment, &mut rng);
    let specs: Vec<ObjectSpec> = distractors.iter().map(|d| d.spec.clone()).collect();
    let mut scene = world.scene_transformed(
        &SceneOptions::default(),
        &t_env,
        &t,
        demo.initial_joints.as_ref(),
        &specs,
    )?;
    let mut background = world.background.clone();
    augment_table(world, &mut background, &options.augment, &mut rng);
    background.transform(&t_env, None);
    let mut snapshots = Vec::new();
    // Observations are rendered only once the candidate is accepted: here they are snapshots.
    let mut observe = |scene: &crate::physics::Scene, _: &mut Episode| {
        snapshots.push(Snapshot {
            time_ns: scene.time_ns(),
            objects: scene.object_poses(),
            links: scene.link_poses(),
        });
    };

    let execution = ExecutionOptions {
        record_stride: options.step_stride.max(1),
        ..ExecutionOptions::default()
    };
    if let Some(e) = episode.as_deref_mut() {
        observe(&scene, e);
    }
    let mut outcome = Outcome::default();
    for (i, action) in actions.iter().enumerate() {
        let run = execute_keyframes(&mut scene, std::slice::from_ref(action), &execution)?;
        let report = run.keyframes[0].clone();
        if let Some(e) = episode.as_deref_mut() {
            let skip = usize::from(!e.steps.is_empty());
            e.steps.extend(run.trajectory.into_iter().skip(skip));
            e.keyframes.push(Keyframe {
                index: i as u32,
                time_ns: scene.time_ns(),
                action: action.clone(),
                objects: scene.object_poses(),
            });
        }
        match &report.outcome {
            crate::execute::KeyframeOutcome::Reached { .. } => {
                outcome.reached += 1;
                if let Some(e) = episode.as_deref_mut() {
                    observe(&scene, e);
                }
            }
            crate::execute::KeyframeOutcome::Unreachable {
                position_error,
                orientation_error,
                blocked_by,
            } => {
                outcome.reason = Some("unreachable".into());
                outcome.detail =
                    unreachable_detail(i, *position_error, *orientation_error, blocked_by);
            }
            crate::execute::KeyframeOutcome::Timeout { position_error, .. } => {
                outcome.reason = Some("timeout".into());
                outcome.detail = format!(
                    "keyframe {i} not reached in time ({:.1} mm away)",
                    position_error * 1e3
                );
            }
        }
        if outcome.reason.is_some() {
            let scenery = Scenery {
                background,
                t_env,
                distractors,
                snapshots,
            };
            return Ok((None, outcome, scenery));
        }
    }
    scene.step_n((SETTLE_S / scene.timestep()).round() as usize);
    let mut final_objects = scene.object_poses();
    for d in &distractors {
        final_objects.remove(&d.spec.name);
    }
    // An object below the (transformed) table top has fallen off it.
    let table = &world.manifest.table;
    let up = t_env.rotation * Vector3::new(table.plane[0], table.plane[1], table.plane[2]);
    let on_plane = t_env
        * Point3::from(
            Vector3::new(table.plane[0], table.plane[1], table.plane[2]) * -table.plane[3],
        );
    if let Some((name, _)) = final_objects
        .iter()
        .find(|(_, p)| up.dot(&(Point3::from(p.translation.vector) - on_plane)) < -0.02)
    {
        outcome.reason = Some("dropped_object".into());
        outcome.detail = format!("{name} fell off the table");
    }
    if let Some(e) = episode {
        e.steps.dedup_by(|b, a| a.time_ns == b.time_ns);
    }
    Ok((
        Some(final_objects),
        outcome,
        Scenery {
            background,
            t_env,
            distractors,
            snapshots,
        },
    ))
}

/// Why keyframe `i` could not be reached, in words: the residuals, and the joint limits that
/// blocked it when the target is reachable without them.
pub(super) fn unreachable_detail(
    i: usize,
    position_error: f64,
    orientation_error: f64,
    blocked_by: &[(String, f64)],
) -> String {
    let residual = format!(
        "best IK residual {:.1} mm, {:.1}°",
        position_error * 1e3,
        orientation_error.to_degrees()
    );
    if blocked_by.is_empty() {
        let what = if position_error > 0.01 {
            "the target is out of the arm's reach"
        } else {
            "the arm cannot take that orientation there"
        };
        format!("keyframe {i}: {what} ({residual})")
    } else {
        let joints: Vec<String> = blocked_by
            .iter()
            .map(|(name, past)| {
                format!(
                    "{name} {:.3} rad {} its limit",
                    past.abs(),
                    if *past < 0.0 { "below" } else { "above" }
                )
            })
            .collect();
        format!(
            "keyframe {i}: joint limits block it ({}; {residual})",
            joints.join(", ")
        )
    }
}
