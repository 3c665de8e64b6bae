//! `generate` (imagination): for every demonstration and every equivariant transform, imagine
//! the transformed episode in the world model — objects, table and background Gaussians moved,
//! keyframes transformed, executed with IK in physics, RGB-D rendered by splatting at the start
//! and after every reached keyframe, final object positions verified against the transformed
//! goal (τ) — and write the accepted ones as episodes.
//!
//! Runs are deterministic (same inputs and seed → byte-identical files), parallel over
//! candidates, flat in memory (each candidate is written and dropped) and resumable: each
//! candidate leaves `records/NNNNNN.json` after its episode file, so a killed run started again
//! skips what is done and ends with exactly the files an uninterrupted run writes; `dataset.json`
//! is rebuilt from the records.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use drema_core::camera::CameraFrame;
use drema_core::episode::{
    CameraObservation, Episode, EpisodeKind, JointState, Keyframe, KeyframeAction, ObjectStates,
};
use drema_core::format::{WriteOptions, write_episode};
use drema_core::geometry::Pose;
use drema_core::transform::{Candidate, CandidateGrid, EquivariantTransform, TransformSampler};
use drema_core::verify::{DEFAULT_TAU, transformed_goal, verify_final_positions};
use drema_splat::cloud::{GaussianCloud, SplatKind};
use drema_splat::filter::{gradient_filter, radius_outlier_removal};
use drema_splat::render::{RenderOptions, StaticLayer, render_layered};
use nalgebra::{Point3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::SimError;
use crate::execute::SETTLE_S;
use crate::execute::{ExecutionOptions, execute_keyframes};
use crate::physics::{MassSpec, ObjectSpec, SceneOptions, Shape};
use crate::world::ROBOT_LABEL;
use crate::world::{WorldModel, append};

/// Where the candidates of a demo come from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum CandidateSource {
    /// The paper's grid (DESIGN.md): 36 transforms + the original replay.
    Grid,
    /// `count` seeded random transforms (plus the original replay as candidate 0).
    Random {
        /// Random candidates per demo.
        count: usize,
    },
}

/// How rendered depth is cleaned.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DepthFilter {
    /// No filter.
    None,
    /// Radius outlier removal on the back-projected points: 16 neighbours within 0.05 m.
    Radius,
    /// Drop pixels whose depth jumps by more than 5 % to a neighbour (fast).
    Gradient,
}

/// The invariant augmentations of the paper's comparison (off by default).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Augmentations {
    /// Random colour patches on the table (this many, 4–12 cm squares).
    pub patches: usize,
    /// A random table colour.
    pub table_color: bool,
    /// Distractor cubes (3–5 cm, random colour) placed where the demo does not go.
    pub distractors: usize,
}

/// Everything `generate` can be told (the `gen.toml` of the CLI, field for field).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GenerateOptions {
    /// Candidate transforms per demo.
    pub candidates: CandidateSource,
    /// Verification threshold on final object positions, metres.
    pub tau: f64,
    /// Render observations (off: physics and verification only, for fidelity checks).
    pub render: bool,
    /// Supersampling factor of the renders.
    pub supersample: u32,
    /// Post-filter of rendered depth.
    pub depth_filter: DepthFilter,
    /// Seed of every random step (random candidates, augmentations).
    pub seed: u64,
    /// Augmentations.
    pub augment: Augmentations,
    /// Run only the candidates with `index % shard.1 == shard.0`.
    pub shard: (usize, usize),
    /// Record every n-th physics step in the episodes (4 = 60 Hz at 240 Hz physics).
    pub step_stride: usize,
}

impl Default for GenerateOptions {
    fn default() -> Self {
        Self {
            candidates: CandidateSource::Grid,
            tau: DEFAULT_TAU,
            render: true,
            supersample: 4,
            depth_filter: DepthFilter::Radius,
            seed: 0,
            augment: Augmentations::default(),
            shard: (0, 1),
            step_stride: 4,
        }
    }
}

/// A camera of the demo, fixed in the world or carried by a robot link.
#[derive(Debug, Clone)]
pub struct PolicyCamera {
    /// The camera (its pose is the world pose for fixed cameras).
    pub frame: CameraFrame,
    /// The link it rides on and `T_link_camera`.
    pub attached: Option<(String, Pose)>,
}

impl PolicyCamera {
    fn at(&self, links: &BTreeMap<String, Pose>) -> Option<CameraFrame> {
        match &self.attached {
            None => Some(self.frame.clone()),
            Some((link, t)) => links.get(link).map(|p| CameraFrame {
                t_world_camera: p * t,
                ..self.frame.clone()
            }),
        }
    }
}

/// The cameras of a demo: each camera's first observation; a camera whose pose changes is
/// attached to the link whose frame explains its motion best (constant `T_link_camera`).
pub fn policy_cameras(demo: &Episode) -> Vec<PolicyCamera> {
    let step_at = |t: u64| {
        demo.steps
            .iter()
            .min_by_key(|s| s.time_ns.abs_diff(t))
            .map(|s| &s.links)
    };
    let mut out = Vec::new();
    for list in demo.observations.values() {
        let Some(first) = list.first() else { continue };
        let moves = list.iter().any(|o| {
            (o.camera.t_world_camera.translation.vector
                - first.camera.t_world_camera.translation.vector)
                .norm()
                > 1e-6
        });
        let attached = if moves {
            let (Some(a), Some(b)) = (
                step_at(first.time_ns),
                list.last().and_then(|l| step_at(l.time_ns)),
            ) else {
                continue;
            };
            let last = list.last().expect("non-empty");
            a.iter()
                .filter_map(|(name, pa)| {
                    let pb = b.get(name)?;
                    let ta = pa.inverse() * first.camera.t_world_camera;
                    let tb = pb.inverse() * last.camera.t_world_camera;
                    let drift = (ta.translation.vector - tb.translation.vector).norm()
                        + ta.rotation.angle_to(&tb.rotation);
                    Some((drift, name.clone(), ta))
                })
                .min_by(|x, y| x.0.total_cmp(&y.0))
                .map(|(_, n, t)| (n, t))
        } else {
            None
        };
        if moves && attached.is_none() {
            continue;
        }
        out.push(PolicyCamera {
            frame: first.camera.clone(),
            attached,
        });
    }
    out
}

/// One demo, prepared for imagination.
#[derive(Debug, Clone)]
pub struct DemoContext {
    /// File name (for `source_demo` and the records).
    pub name: String,
    /// The demo itself (keyframes, metadata).
    pub episode: Episode,
    /// Its cameras.
    pub cameras: Vec<PolicyCamera>,
    /// The untransformed goal: final object poses in the world model's object frames.
    pub goal: ObjectStates,
    /// Where the goal came from: `demo` (its recorded object states) or `replay` (the world
    /// model's replay of the original).
    pub goal_source: String,
    /// The robot's joint state at the start of the demo.
    pub initial_joints: Option<JointState>,
}

/// What happened to one candidate (a line of `dataset.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CandidateRecord {
    /// Global index (demo order, then candidate id): the episode is `episodes/{index:06}.mcap`.
    pub index: usize,
    /// Source demo file name.
    pub demo: String,
    /// Candidate id within the demo (0 = the original replay).
    pub candidate: u32,
    /// The transform.
    pub transform: EquivariantTransform,
    /// Accepted and written.
    pub accepted: bool,
    /// Why not: `unreachable`, `timeout`, `dropped_object`, `error_above_tau`,
    /// `missing_object`, `non_finite`; `None` when accepted.
    pub reason: Option<String>,
    /// Human-readable detail of the outcome.
    pub detail: String,
    /// Final position error per object, metres (empty when execution stopped early).
    pub errors: BTreeMap<String, f64>,
    /// Largest of `errors`, metres.
    pub max_error: Option<f64>,
    /// Keyframes reached, of `keyframes`.
    pub keyframes_reached: usize,
    /// Keyframes in the demo.
    pub keyframes: usize,
    /// Transformed keyframe TCP positions (world, metres), for the coverage plot.
    pub tcp: Vec<[f64; 3]>,
    /// Initial positions of the objects in this candidate (world, metres).
    pub objects: BTreeMap<String, [f64; 3]>,
    /// Episode file relative to the dataset directory, when accepted.
    pub file: Option<String>,
}

/// `dataset.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DatasetManifest {
    /// Always `drema.dataset`.
    pub format: String,
    /// 1.
    pub version: u32,
    /// drema version that wrote it.
    pub drema_version: String,
    /// The world model directory as given.
    pub world: String,
    /// The demos, in order, with their goal source.
    pub demos: Vec<(String, String)>,
    /// The options.
    pub options: GenerateOptions,
    /// Candidates per transform kind: (total, accepted).
    pub acceptance: BTreeMap<String, (usize, usize)>,
    /// Every candidate of this shard, accepted or rejected, by index.
    pub candidates: Vec<CandidateRecord>,
}

/// Progress of a run.
#[derive(Debug, Clone, Serialize)]
pub struct GenerateEvent {
    /// Candidates finished (including those found done on disk).
    pub done: usize,
    /// Candidates in this run.
    pub total: usize,
    /// Accepted so far.
    pub accepted: usize,
    /// The candidate just finished.
    pub last: Option<CandidateRecord>,
}

/// Why `generate` cannot run.
#[derive(Debug, thiserror::Error)]
pub enum GenerateError {
    /// A demo cannot be used.
    #[error("{file}: {problem}")]
    Demo {
        /// The demo.
        file: String,
        /// What is wrong.
        problem: String,
    },
    /// Files could not be written.
    #[error("{path}: {problem}")]
    Io {
        /// The path.
        path: PathBuf,
        /// The OS error.
        problem: String,
    },
    /// Simulation failed.
    #[error(transparent)]
    Sim(#[from] SimError),
    /// Writing an episode failed.
    #[error(transparent)]
    Format(#[from] drema_core::format::FormatError),
}

fn kind_name(t: &EquivariantTransform) -> &'static str {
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
    let cameras = policy_cameras(&demo);
    if options.render && cameras.is_empty() {
        return Err(bad("the demo has no camera observations to imitate".into()));
    }
    let initial_joints = demo.steps.first().map(|s| s.joints.clone());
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
    };
    if known {
        // The demo starts in the scanned layout: its object frames differ from the world
        // model's (volume centroids) by a fixed offset each.
        for (n, pw) in &world_initial {
            let offset = demo_initial[n].inverse() * pw;
            context.goal.insert(n.clone(), demo_final[n] * offset);
        }
        context.goal_source = "demo".into();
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
    }
}

/// Imagines one candidate: returns the final object poses (None when a keyframe was not
/// reached) and, when `episode` is asked for, the recorded episode with its record outcome.
fn simulate(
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
            crate::execute::KeyframeOutcome::Unreachable { position_error, .. } => {
                outcome.reason = Some("unreachable".into());
                outcome.detail = format!(
                    "keyframe {i} is out of reach (IK residual {:.1} mm)",
                    position_error * 1e3
                );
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
            distractors,
            snapshots,
        },
    ))
}

/// The state of the imagined scene at an observation instant.
struct Snapshot {
    time_ns: u64,
    objects: ObjectStates,
    links: Vec<(String, Pose)>,
}

/// What rendering an imagined episode needs besides the world: its (transformed, augmented)
/// background, distractors and the snapshots to render.
struct Scenery {
    background: GaussianCloud,
    distractors: Vec<Distractor>,
    snapshots: Vec<Snapshot>,
}

/// Renders every snapshot from the demo's cameras into `episode`'s observations.
fn render_observations(
    world: &WorldModel,
    demo: &DemoContext,
    scenery: &Scenery,
    options: &GenerateOptions,
    episode: &mut Episode,
) {
    let base_label = world.objects.len() as u16 + 1;
    // The background does not move during an episode: its projection into each fixed camera
    // is computed once (the images are the same as rendering everything together).
    let layer = StaticLayer::new(scenery.background.clone());
    let empty = GaussianCloud::new(scenery.background.kind, scenery.background.sh_degree);
    let rendered: Vec<Vec<CameraObservation>> = scenery
        .snapshots
        .iter()
        .map(|snap| {
            let mut cloud = world.compose_with(&empty, &snap.objects, &snap.links);
            let sh = cloud.sh_degree;
            for (k, d) in scenery.distractors.iter().enumerate() {
                if let Some(p) = snap.objects.get(&d.spec.name) {
                    let mut g = d.gaussians.clone();
                    g.transform(p, None);
                    g.labels = Some(vec![base_label + k as u16; g.len()]);
                    append(&mut cloud, &g, sh);
                }
            }
            let link_map: BTreeMap<String, Pose> = snap.links.iter().cloned().collect();
            let frames: Vec<CameraFrame> = demo
                .cameras
                .iter()
                .filter_map(|c| c.at(&link_map))
                .collect();
            let outs = render_layered(
                &layer,
                &cloud,
                &frames,
                &RenderOptions {
                    supersample: options.supersample.max(1),
                    ..RenderOptions::default()
                },
            );
            frames
                .into_iter()
                .zip(outs)
                .map(|(frame, out)| {
                    let (rgb, depth, mask) = out.to_images();
                    let depth = match options.depth_filter {
                        DepthFilter::None => depth,
                        DepthFilter::Radius => radius_outlier_removal(&depth, &frame, 0.05, 16),
                        DepthFilter::Gradient => gradient_filter(&depth, 0.05),
                    };
                    CameraObservation {
                        time_ns: snap.time_ns,
                        camera: frame,
                        rgb: Some(rgb),
                        depth: Some(depth),
                        mask: Some(mask),
                    }
                })
                .collect()
        })
        .collect();
    for o in rendered.into_iter().flatten() {
        episode
            .observations
            .entry(o.camera.name.clone())
            .or_default()
            .push(o);
    }
}

#[derive(Debug, Clone, Default)]
struct Outcome {
    reached: usize,
    reason: Option<String>,
    detail: String,
}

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

/// A distractor: its physics and its Gaussians (object frame).
struct Distractor {
    spec: ObjectSpec,
    gaussians: GaussianCloud,
}

fn place_distractors(
    world: &WorldModel,
    t_objects: &Pose,
    t_env: &Pose,
    actions: &[KeyframeAction],
    augment: &Augmentations,
    rng: &mut ChaCha8Rng,
) -> Vec<Distractor> {
    let mut out = Vec::new();
    let hull: Vec<Point3<f64>> = world
        .manifest
        .table
        .hull
        .iter()
        .map(|p| t_env * Point3::from(*p))
        .collect();
    let (lo, hi) = hull.iter().fold(
        ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]),
        |(lo, hi), p| {
            (
                [lo[0].min(p.x), lo[1].min(p.y)],
                [hi[0].max(p.x), hi[1].max(p.y)],
            )
        },
    );
    let mut taken: Vec<[f64; 2]> = world
        .objects
        .iter()
        .map(|o| {
            let p = (t_objects * o.pose).translation.vector;
            [p.x, p.y]
        })
        .chain(actions.iter().map(|a| {
            let p = a.t_world_tcp.translation.vector;
            [p.x, p.y]
        }))
        .collect();
    let z = -world.manifest.table.plane[3];
    for k in 0..augment.distractors {
        let size = rng.random_range(0.03..0.05);
        let color = [0; 3].map(|_| rng.random_range(0.1..0.9));
        let mut spot = None;
        for _ in 0..200 {
            // Within reach of the arm and on the table.
            let x = rng.random_range(lo[0].max(0.25)..hi[0].min(0.75).max(lo[0].max(0.25) + 1e-3));
            let y = rng.random_range(lo[1].max(-0.4)..hi[1].min(0.4).max(lo[1].max(-0.4) + 1e-3));
            if taken.iter().all(|t| (t[0] - x).hypot(t[1] - y) > 0.1) {
                spot = Some((x, y));
                break;
            }
        }
        let Some((x, y)) = spot else { continue };
        taken.push([x, y]);
        let yaw = rng.random_range(-std::f64::consts::PI..std::f64::consts::PI);
        let pose = Pose::from_parts(
            nalgebra::Translation3::new(x, y, z + size / 2.0 + 1e-4),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw),
        );
        out.push(Distractor {
            spec: ObjectSpec {
                mass: MassSpec::Kilograms(0.05),
                ..ObjectSpec::new(
                    format!("distractor_{k}"),
                    Shape::Cuboid {
                        half_extents: [size / 2.0; 3],
                    },
                    pose,
                )
            },
            gaussians: cube_gaussians(size, color),
        });
    }
    out
}

/// Flat Gaussians on the surface of a cube of edge `size` (object frame, centred), 3 mm apart.
fn cube_gaussians(size: f64, color: [f64; 3]) -> GaussianCloud {
    let mut g = GaussianCloud::new(SplatKind::Gaussian3d, 0);
    let n = (size / 0.003).ceil() as usize;
    let h = size / 2.0;
    let sigma = (size / n as f64 * 0.75) as f32;
    let dc = color.map(|c| ((c - 0.5) / drema_splat::sh::SH_C0) as f32);
    for axis in 0..3 {
        for sign in [-1.0, 1.0] {
            let mut normal = Vector3::zeros();
            normal[axis] = sign;
            let q = UnitQuaternion::rotation_between(&Vector3::z(), &normal).unwrap_or_else(|| {
                UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI)
            });
            for i in 0..n {
                for j in 0..n {
                    let a = -h + (i as f64 + 0.5) * size / n as f64;
                    let b = -h + (j as f64 + 0.5) * size / n as f64;
                    let mut p = [0.0; 3];
                    p[axis] = sign * h;
                    p[(axis + 1) % 3] = a;
                    p[(axis + 2) % 3] = b;
                    g.push(
                        p.map(|v| v as f32),
                        [sigma.ln(), sigma.ln(), (sigma * 0.1).ln()],
                        [q.i as f32, q.j as f32, q.k as f32, q.w as f32],
                        3.0,
                        &[dc],
                        None,
                    );
                }
            }
        }
    }
    g
}

/// Recolours table Gaussians (background within 4 mm of the table plane): a random table colour
/// and/or random square patches.
fn augment_table(
    world: &WorldModel,
    background: &mut GaussianCloud,
    augment: &Augmentations,
    rng: &mut ChaCha8Rng,
) {
    if !augment.table_color && augment.patches == 0 {
        return;
    }
    let p = world.manifest.table.plane;
    let dc = |c: [f64; 3]| c.map(|v| ((v - 0.5) / drema_splat::sh::SH_C0) as f32);
    let table_color = augment
        .table_color
        .then(|| dc([0; 3].map(|_| rng.random_range(0.15..0.85))));
    let hull = &world.manifest.table.hull;
    let (lo, hi) = hull.iter().fold(
        ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]),
        |(lo, hi), v| {
            (
                [lo[0].min(v[0]), lo[1].min(v[1])],
                [hi[0].max(v[0]), hi[1].max(v[1])],
            )
        },
    );
    let patches: Vec<([f64; 2], f64, [f32; 3])> = (0..augment.patches)
        .map(|_| {
            (
                [
                    rng.random_range(lo[0]..hi[0].max(lo[0] + 1e-3)),
                    rng.random_range(lo[1]..hi[1].max(lo[1] + 1e-3)),
                ],
                rng.random_range(0.02..0.06),
                dc([0; 3].map(|_| rng.random_range(0.05..0.95))),
            )
        })
        .collect();
    let k = background.coefficients();
    for i in 0..background.len() {
        let m = background.means[i];
        let h = p[0] * m[0] as f64 + p[1] * m[1] as f64 + p[2] * m[2] as f64 + p[3];
        if h.abs() > 0.004 {
            continue;
        }
        let mut c = table_color;
        for (centre, half, color) in &patches {
            if (m[0] as f64 - centre[0]).abs() < *half && (m[1] as f64 - centre[1]).abs() < *half {
                c = Some(*color);
            }
        }
        if let Some(c) = c {
            background.sh[i * k] = c;
        }
    }
}

/// Runs `generate`: every demo × candidate of this shard, in parallel, skipping candidates
/// whose record is on disk; writes `dataset.json` at the end and returns it.
pub fn generate(
    world: &WorldModel,
    world_name: &str,
    demos: &[DemoContext],
    options: &GenerateOptions,
    out: &Path,
    progress: &(dyn Fn(GenerateEvent) + Sync),
) -> Result<DatasetManifest, GenerateError> {
    let io = |path: &Path, e: std::io::Error| GenerateError::Io {
        path: path.to_path_buf(),
        problem: e.to_string(),
    };
    for sub in ["episodes", "records"] {
        let d = out.join(sub);
        std::fs::create_dir_all(&d).map_err(|e| io(&d, e))?;
        // Temporary files a killed run left behind (their targets were never renamed into
        // place, so those candidates run again).
        for entry in std::fs::read_dir(&d).map_err(|e| io(&d, e))?.flatten() {
            if entry.file_name().to_string_lossy().starts_with(".drema-") {
                let _ = std::fs::remove_file(entry.path());
            }
        }
    }
    let (shard, shards) = (options.shard.0, options.shard.1.max(1));
    let mut jobs = Vec::new();
    let mut index = 0usize;
    for (d, demo) in demos.iter().enumerate() {
        for c in candidates(demo, options, d) {
            if index % shards == shard {
                jobs.push((index, d, c));
            }
            index += 1;
        }
    }
    let total = jobs.len();
    let read_record = |i: usize| -> Option<CandidateRecord> {
        let text = std::fs::read_to_string(out.join(format!("records/{i:06}.json"))).ok()?;
        serde_json::from_str(&text).ok()
    };
    let done = std::sync::atomic::AtomicUsize::new(0);
    let accepted = std::sync::atomic::AtomicUsize::new(0);
    let records: Vec<Result<CandidateRecord, GenerateError>> = jobs
        .par_iter()
        .map(|(i, d, c)| {
            let record = match read_record(*i) {
                Some(r) if r.accepted == r.file.as_ref().is_some_and(|f| out.join(f).is_file()) => {
                    r
                }
                _ => {
                    let r = imagine_candidate(world, &demos[*d], c, *i, options, out)?;
                    let path = out.join(format!("records/{i:06}.json"));
                    let json = serde_json::to_vec_pretty(&r).map_err(|e| GenerateError::Io {
                        path: path.clone(),
                        problem: e.to_string(),
                    })?;
                    write_atomically(&path, &json).map_err(|e| io(&path, e))?;
                    r
                }
            };
            let n = done.fetch_add(1, std::sync::atomic::Ordering::SeqCst) + 1;
            let a = accepted.fetch_add(
                usize::from(record.accepted),
                std::sync::atomic::Ordering::SeqCst,
            ) + usize::from(record.accepted);
            progress(GenerateEvent {
                done: n,
                total,
                accepted: a,
                last: Some(record.clone()),
            });
            Ok(record)
        })
        .collect();
    let mut candidates = Vec::with_capacity(records.len());
    for r in records {
        candidates.push(r?);
    }
    candidates.sort_by_key(|r| r.index);
    let mut acceptance: BTreeMap<String, (usize, usize)> = BTreeMap::new();
    for r in &candidates {
        let e = acceptance
            .entry(kind_name(&r.transform).into())
            .or_default();
        e.0 += 1;
        e.1 += usize::from(r.accepted);
    }
    let manifest = DatasetManifest {
        format: "drema.dataset".into(),
        version: 1,
        drema_version: env!("CARGO_PKG_VERSION").into(),
        world: world_name.into(),
        demos: demos
            .iter()
            .map(|d| (d.name.clone(), d.goal_source.clone()))
            .collect(),
        options: options.clone(),
        acceptance,
        candidates,
    };
    let path = out.join(if shards > 1 {
        format!("dataset.shard{shard}of{shards}.json")
    } else {
        "dataset.json".into()
    });
    let json = serde_json::to_vec_pretty(&manifest).map_err(|e| GenerateError::Io {
        path: path.clone(),
        problem: e.to_string(),
    })?;
    write_atomically(&path, &json).map_err(|e| io(&path, e))?;
    Ok(manifest)
}

/// Writes through a temporary file in the same folder, then renames.
pub(crate) fn write_atomically(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    use std::io::Write;
    let dir = path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    let mut builder = tempfile::Builder::new();
    builder.prefix(".drema-").suffix(".tmp");
    #[cfg(unix)]
    builder.permissions(std::os::unix::fs::PermissionsExt::from_mode(0o644));
    let mut tmp = builder.tempfile_in(dir)?;
    tmp.write_all(bytes)?;
    tmp.as_file().sync_all()?;
    tmp.persist(path).map_err(|e| e.error)?;
    Ok(())
}
