//! Closed-loop evaluation of a policy on the reference tasks: observe (render the policy
//! cameras), ask the policy for the next keyframe, execute it in physics, until the task is
//! solved, the policy stops, or the keyframe limit is reached.

use std::collections::BTreeMap;

use drema_core::episode::{CameraObservation, JointState, KeyframeAction};
use drema_core::geometry::Pose;
use serde::Serialize;

use crate::record::{CameraRig, SceneView};
use crate::tasks::{Placement, SETTLE_S, TaskInstance, TaskKind};
use drema_sim::SimError;
use drema_sim::execute::{ExecutionOptions, execute_keyframes};

/// What a policy sees before choosing a keyframe.
#[derive(Debug)]
pub struct PolicyObservation<'a> {
    /// How many keyframes were executed so far in this episode.
    pub keyframe_index: usize,
    /// The task's instruction.
    pub instruction: &'a str,
    /// RGB-D and masks from each policy camera, with its pose and intrinsics.
    pub cameras: &'a BTreeMap<String, CameraObservation>,
    /// The robot's joint state.
    pub joints: &'a JointState,
    /// `T_world_tcp` now.
    pub tcp: Pose,
}

/// A policy: chooses the next keyframe action from an observation.
pub trait Policy {
    /// Called at the start of each episode. The instance is given for scripted and oracle
    /// policies; a learned policy must use nothing of it but the instruction.
    fn reset(&mut self, instance: &TaskInstance) {
        let _ = instance;
    }

    /// The next keyframe action, or `None` to end the episode.
    fn act(&mut self, observation: &PolicyObservation<'_>) -> Option<KeyframeAction>;
}

/// The scripted expert as a policy: replays the instance's expert keyframes.
#[derive(Debug, Default, Clone)]
pub struct ExpertPolicy {
    plan: Vec<KeyframeAction>,
}

impl Policy for ExpertPolicy {
    fn reset(&mut self, instance: &TaskInstance) {
        self.plan = instance.expert.clone();
    }

    fn act(&mut self, observation: &PolicyObservation<'_>) -> Option<KeyframeAction> {
        self.plan.get(observation.keyframe_index).cloned()
    }
}

/// Evaluation settings.
#[derive(Debug, Clone)]
pub struct EvaluationOptions {
    /// Largest number of keyframes per episode.
    pub max_keyframes: usize,
    /// The policy cameras.
    pub cameras: CameraRig,
    /// Keyframe execution settings.
    pub execution: ExecutionOptions,
}

impl Default for EvaluationOptions {
    fn default() -> Self {
        Self {
            max_keyframes: 25,
            cameras: CameraRig::default(),
            execution: ExecutionOptions {
                record_stride: usize::MAX,
                ..Default::default()
            },
        }
    }
}

/// How one evaluation episode ended.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EpisodeOutcome {
    /// The seed of the instance.
    pub seed: u64,
    /// Its variation.
    pub variation: u32,
    /// Whether the task was solved.
    pub success: bool,
    /// Keyframes the policy chose.
    pub keyframes: usize,
    /// Why it failed (the unmet success condition), when it did.
    pub reason: Option<String>,
}

/// The result of an evaluation.
#[derive(Debug, Clone, Serialize)]
pub struct Evaluation {
    /// Task.
    pub task: TaskKind,
    /// Placement distribution.
    pub placement: Placement,
    /// Fraction of episodes solved.
    pub success_rate: f64,
    /// Every episode.
    pub outcomes: Vec<EpisodeOutcome>,
}

/// Evaluates `policy` on `episodes` instances of `task` (seeds `seed`, `seed + 1`, …,
/// variations cycling) sampled with `placement`.
pub fn evaluate(
    policy: &mut dyn Policy,
    task: TaskKind,
    episodes: usize,
    seed: u64,
    placement: Placement,
    options: &EvaluationOptions,
) -> Result<Evaluation, SimError> {
    let mut outcomes = Vec::with_capacity(episodes);
    for i in 0..episodes {
        let s = seed + i as u64;
        let variation = i as u32 % task.variations();
        let instance = task.instance(variation, s, placement);
        let mut scene = instance.build_scene()?;
        let view = SceneView::of(&instance)?;
        policy.reset(&instance);
        let mut keyframes = 0;
        while keyframes < options.max_keyframes {
            let cameras = options.cameras.frames(&scene);
            let observed = view.observe(&scene, &cameras, scene.time_ns());
            let joints = scene.joint_state();
            let observation = PolicyObservation {
                keyframe_index: keyframes,
                instruction: &instance.instruction,
                cameras: &observed,
                joints: &joints,
                tcp: scene.tcp_pose()?,
            };
            let Some(action) = policy.act(&observation) else {
                break;
            };
            keyframes += 1;
            execute_keyframes(
                &mut scene,
                std::slice::from_ref(&action),
                &options.execution,
            )?;
            if instance.check(&scene).is_ok() {
                break;
            }
        }
        // Solved means still solved once the scene has settled.
        scene.step_n((SETTLE_S / scene.timestep()).round() as usize);
        let check = instance.check(&scene);
        outcomes.push(EpisodeOutcome {
            seed: s,
            variation,
            success: check.is_ok(),
            keyframes,
            reason: check.err(),
        });
    }
    let solved = outcomes.iter().filter(|o| o.success).count();
    Ok(Evaluation {
        task,
        placement,
        success_rate: if episodes == 0 {
            0.0
        } else {
            solved as f64 / episodes as f64
        },
        outcomes,
    })
}
