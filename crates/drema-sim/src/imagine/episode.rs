//! One candidate end to end: simulate, verify against the transformed goal, render and assemble
//! the imagined episode.

use std::collections::BTreeMap;
use std::path::Path;

use drema_core::episode::{Episode, EpisodeKind};
use drema_core::format::{WriteOptions, write_episode};
use drema_core::transform::Candidate;
use drema_core::verify::{transformed_goal, verify_final_positions};

use crate::world::ROBOT_LABEL;
use crate::world::WorldModel;

use super::context::*;
use super::manifest::*;
use super::observe::*;
use super::options::*;
use super::robust::*;
use super::simulate::*;

/// Imagines one candidate and writes its episode when accepted; returns its record.
pub fn imagine_candidate(
    world: &WorldModel,
    demo: &DemoContext,
    candidate: &Candidate,
    index: usize,
    options: &GenerateOptions,
    out: &Path,
) -> Result<CandidateRecord, GenerateError> {
    let mut metadata = demo.episode.metadata.clone();
    metadata.kind = EpisodeKind::Episode;
    metadata.source_demo = Some(demo.name.clone());
    metadata.transform = Some(candidate.transform);
    metadata.mask_labels = world
        .objects
        .iter()
        .map(|o| (o.record.label, o.record.name.clone()))
        .collect();
    metadata.mask_labels.insert(ROBOT_LABEL, "robot".into());
    let mut episode = Episode::new(metadata);
    episode.robot_urdf = world.robot.as_ref().map(|r| r.urdf.clone());
    episode.robot_description = world.robot.as_ref().map(|r| r.model.description.to_toml());
    let (final_objects, mut outcome, scenery) =
        simulate(world, demo, candidate, options, Some(&mut episode), index)?;
    let t = candidate.transform.isometry();
    let mut record = CandidateRecord {
        index,
        demo: demo.name.clone(),
        candidate: candidate.id,
        transform: candidate.transform,
        accepted: false,
        reason: None,
        detail: String::new(),
        errors: BTreeMap::new(),
        max_error: None,
        keyframes_reached: outcome.reached,
        keyframes: demo.episode.keyframes.len(),
        tcp: demo
            .episode
            .keyframes
            .iter()
            .map(|k| {
                let p = (t * k.action.t_world_tcp).translation.vector;
                [p.x, p.y, p.z]
            })
            .collect(),
        objects: world
            .initial_object_poses()
            .into_iter()
            .map(|(n, p)| {
                let q = (t * p).translation.vector;
                (n, [q.x, q.y, q.z])
            })
            .collect(),
        file: None,
    };
    if let Some(final_objects) = final_objects {
        let goal = transformed_goal(&demo.goal, &candidate.transform);
        let v = verify_final_positions(&final_objects, &goal, options.tau);
        record.errors = v.errors.clone();
        record.max_error = v.max_error.is_finite().then_some(v.max_error);
        if outcome.reason.is_none() {
            if let Some(r) = &v.rejection {
                let (reason, detail) = match r {
                    drema_core::verify::Rejection::ErrorAboveThreshold { object, error, tau } => (
                        "error_above_tau",
                        format!(
                            "{object} ended {:.1} mm from its goal (τ = {:.1} mm)",
                            error * 1e3,
                            tau * 1e3
                        ),
                    ),
                    drema_core::verify::Rejection::MissingObject { object } => {
                        ("missing_object", format!("{object} is missing"))
                    }
                    drema_core::verify::Rejection::NonFinite { object } => {
                        ("non_finite", format!("{object} has a non-finite pose"))
                    }
                    drema_core::verify::Rejection::NoObjects => {
                        ("missing_object", "the goal has no objects".into())
                    }
                };
                outcome.reason = Some(reason.into());
                outcome.detail = detail;
            }
        }
        if outcome.reason.is_none()
            && let Some(detail) = robust_failure(world, demo, candidate, options, index, &goal)?
        {
            outcome.reason = Some("not_robust".into());
            outcome.detail = detail;
        }
        if outcome.reason.is_none() {
            outcome.detail = format!("accepted: largest error {:.1} mm", v.max_error * 1e3);
            episode.metadata.verification_error = Some(v.max_error);
            if options.render {
                render_observations(world, demo, &scenery, options, &mut episode);
            }
            let file = format!("episodes/{index:06}.mcap");
            write_episode(&out.join(&file), &episode, &WriteOptions::default())?;
            record.file = Some(file);
            record.accepted = true;
        }
    }
    record.reason = outcome.reason;
    record.detail = outcome.detail;
    Ok(record)
}
