//! Keyframe execution (the dynamics operator D of DreMa): for each keyframe action, a
//! minimum-jerk Cartesian path from the current TCP pose to the target, IK at every control
//! tick, joint PD motors tracking the result, then the gripper opening or closing with its force
//! limit. Grasps hold by friction only. Every physics step is recorded.

use std::collections::BTreeMap;

use drema_core::episode::{KeyframeAction, Step};
use drema_core::geometry::Pose;
use nalgebra::Isometry3;
use serde::Serialize;

use crate::SimError;
use crate::physics::Scene;
use crate::robot::IkOptions;

/// Seconds a scene settles after the last keyframe before its objects are checked (the
/// reference tasks' success and `generate`'s verification alike).
pub const SETTLE_S: f64 = 0.5;

/// How keyframes are executed; defaults follow DESIGN.md's reached criteria.
#[derive(Debug, Clone)]
pub struct ExecutionOptions {
    /// Cruise speed of the TCP along the straight-line path, m/s.
    pub linear_speed: f64,
    /// Cruise angular speed of the TCP, rad/s.
    pub angular_speed: f64,
    /// Shortest time for one keyframe's motion, s.
    pub min_motion_time: f64,
    /// Physics steps per control tick (4 at 240 Hz gives 60 Hz IK).
    pub steps_per_control: usize,
    /// Keyframe reached: TCP within this distance of the target, metres.
    pub keyframe_position_tolerance: f64,
    /// Intermediate waypoint reached: TCP within this distance of the commanded pose, metres.
    pub waypoint_position_tolerance: f64,
    /// Orientation reached: 1 − |q·q̂| below this.
    pub orientation_tolerance: f64,
    /// Joint speed under which the arm counts as settled, rad/s.
    pub settle_joint_speed: f64,
    /// Time allowed after the path ends for the keyframe to be reached, s.
    pub settle_timeout: f64,
    /// Longest time for the gripper to open or close, s.
    pub gripper_timeout: f64,
    /// Record every n-th physics step (1 = all).
    pub record_stride: usize,
    /// IK parameters.
    pub ik: IkOptions,
}

impl Default for ExecutionOptions {
    fn default() -> Self {
        Self {
            linear_speed: 0.3,
            angular_speed: 1.2,
            min_motion_time: 0.25,
            steps_per_control: 4,
            keyframe_position_tolerance: 0.015,
            waypoint_position_tolerance: 0.05,
            orientation_tolerance: 0.1,
            settle_joint_speed: 0.05,
            settle_timeout: 2.0,
            gripper_timeout: 1.0,
            record_stride: 1,
            ik: IkOptions::default(),
        }
    }
}

/// How one keyframe ended.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "outcome", rename_all = "snake_case")]
pub enum KeyframeOutcome {
    /// The TCP reached the target (errors measured in simulation).
    Reached {
        /// Final TCP position error, metres.
        position_error: f64,
        /// Final 1 − |q·q̂|.
        orientation_error: f64,
    },
    /// IK found no joint configuration for the target or a pose on the way to it.
    Unreachable {
        /// Best IK position residual, metres.
        position_error: f64,
        /// Best IK orientation residual, radians.
        orientation_error: f64,
        /// Joints whose limits blocked the solution, and how far past them the unlimited
        /// solution goes (see [`crate::robot::IkError::blocked_by`]).
        blocked_by: Vec<(String, f64)>,
    },
    /// The arm did not get there in time (blocked, or too slow).
    Timeout {
        /// TCP position error when time ran out, metres.
        position_error: f64,
        /// 1 − |q·q̂| when time ran out.
        orientation_error: f64,
        /// Largest distance between commanded and simulated TCP along the way, metres.
        max_tracking_error: f64,
    },
}

impl KeyframeOutcome {
    /// Whether the keyframe was reached.
    pub fn reached(&self) -> bool {
        matches!(self, KeyframeOutcome::Reached { .. })
    }
}

/// The result of one keyframe.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct KeyframeReport {
    /// Position of the keyframe in the action list.
    pub index: usize,
    /// How the motion ended.
    pub outcome: KeyframeOutcome,
    /// Gripper joint positions after the keyframe's gripper action (driven joints, then
    /// mimic joints), m or rad.
    pub gripper: Vec<f64>,
    /// Simulated time when the keyframe ended, s.
    pub time: f64,
}

/// Everything an execution produced.
#[derive(Debug, Clone)]
pub struct Execution {
    /// One report per attempted keyframe; execution stops at the first one not reached.
    pub keyframes: Vec<KeyframeReport>,
    /// The recorded steps: joint states, link poses and object poses.
    pub trajectory: Vec<Step>,
    /// Index into `trajectory` of the last step of each attempted keyframe.
    pub keyframe_steps: Vec<usize>,
}

impl Execution {
    /// Whether every keyframe was reached.
    pub fn all_reached(&self) -> bool {
        self.keyframes.iter().all(|k| k.outcome.reached())
    }
}

/// Minimum-jerk time scaling: 0 → 1 with zero velocity and acceleration at both ends.
fn min_jerk(tau: f64) -> f64 {
    let t = tau.clamp(0.0, 1.0);
    t * t * t * (10.0 - 15.0 * t + 6.0 * t * t)
}

fn orientation_error(a: &Pose, b: &Pose) -> f64 {
    1.0 - a.rotation.coords.dot(&b.rotation.coords).abs()
}

fn position_error(a: &Pose, b: &Pose) -> f64 {
    (a.translation.vector - b.translation.vector).norm()
}

struct Recorder {
    stride: usize,
    counter: usize,
    steps: Vec<Step>,
}

impl Recorder {
    fn record(&mut self, scene: &Scene, force: bool) {
        if force || self.counter % self.stride == 0 {
            self.steps.push(Step {
                time_ns: scene.time_ns(),
                joints: scene.joint_state(),
                links: scene.link_poses().into_iter().collect::<BTreeMap<_, _>>(),
                objects: scene.object_poses(),
            });
        }
        self.counter += 1;
    }

    fn step(&mut self, scene: &mut Scene, n: usize) {
        for _ in 0..n {
            scene.step();
            self.record(scene, false);
        }
    }
}

/// Executes `actions` (each `T_world_tcp` with gripper and collision flags) on the scene's
/// robot, recording every step. Stops at the first keyframe that is unreachable or times out.
pub fn execute_keyframes(
    scene: &mut Scene,
    actions: &[KeyframeAction],
    options: &ExecutionOptions,
) -> Result<Execution, SimError> {
    let base = scene.robot()?.base;
    let model = scene.robot()?.model.clone();
    let base_inv = base.inverse();
    let dt_ctrl = options.steps_per_control as f64 * scene.timestep();
    let mut recorder = Recorder {
        stride: options.record_stride.max(1),
        counter: 0,
        steps: Vec::new(),
    };
    recorder.record(scene, true);
    let mut q_cmd = scene.arm_positions()?;
    let mut gripper_open = scene.gripper_commanded_open();
    let mut reports = Vec::new();
    let mut keyframe_steps = Vec::new();

    for (index, action) in actions.iter().enumerate() {
        let target_world = action.t_world_tcp;
        let target = base_inv * target_world;
        let start = base_inv * scene.tcp_pose()?;
        let finish = |scene: &Scene, outcome: KeyframeOutcome, recorder: &Recorder| {
            let report = KeyframeReport {
                index,
                outcome,
                gripper: scene.gripper_positions().unwrap_or_default(),
                time: scene.time(),
            };
            (report, recorder.steps.len())
        };

        // The target itself must be reachable before the arm moves at all.
        if let Err(e) = model.inverse_kinematics(&target, &q_cmd, &options.ik) {
            let (report, step) = finish(
                scene,
                KeyframeOutcome::Unreachable {
                    position_error: e.position_error,
                    orientation_error: e.orientation_error,
                    blocked_by: e.blocked_by.clone(),
                },
                &recorder,
            );
            reports.push(report);
            keyframe_steps.push(step.saturating_sub(1));
            break;
        }

        let distance = position_error(&start, &target);
        let angle = start.rotation.angle_to(&target.rotation);
        let duration = (distance / options.linear_speed)
            .max(angle / options.angular_speed)
            .max(options.min_motion_time);
        let ticks = (duration / dt_ctrl).ceil() as usize;
        let mut failure = None;
        let mut max_tracking = 0.0f64;
        for tick in 1..=ticks {
            let s = min_jerk(tick as f64 / ticks as f64);
            let commanded = Isometry3::from_parts(
                start
                    .translation
                    .vector
                    .lerp(&target.translation.vector, s)
                    .into(),
                start.rotation.slerp(&target.rotation, s),
            );
            match model.inverse_kinematics(&commanded, &q_cmd, &options.ik) {
                Ok(sol) => {
                    let qdot: Vec<f64> = sol
                        .q
                        .iter()
                        .zip(&q_cmd)
                        .map(|(a, b)| (a - b) / dt_ctrl)
                        .collect();
                    scene.command_arm(&sol.q, Some(&qdot))?;
                    q_cmd = sol.q;
                }
                Err(e) => {
                    failure = Some(KeyframeOutcome::Unreachable {
                        position_error: e.position_error,
                        orientation_error: e.orientation_error,
                        blocked_by: e.blocked_by.clone(),
                    });
                    break;
                }
            }
            recorder.step(scene, options.steps_per_control);
            let tracking = position_error(&(base_inv * scene.tcp_pose()?), &commanded);
            max_tracking = max_tracking.max(tracking);
        }
        scene.command_arm(&q_cmd, None)?;

        let outcome = match failure {
            Some(f) => f,
            None => {
                // Hold the final target until the TCP is there and the arm has settled.
                let settle_steps = (options.settle_timeout / scene.timestep()).ceil() as usize;
                let mut outcome = None;
                for _ in 0..=settle_steps {
                    let tcp = base_inv * scene.tcp_pose()?;
                    let (pe, oe) = (
                        position_error(&tcp, &target),
                        orientation_error(&tcp, &target),
                    );
                    let speed = scene
                        .joint_state()
                        .velocities
                        .iter()
                        .take(q_cmd.len())
                        .fold(0.0f64, |m, v| m.max(v.abs()));
                    if pe < options.keyframe_position_tolerance
                        && oe < options.orientation_tolerance
                        && speed < options.settle_joint_speed
                    {
                        outcome = Some(KeyframeOutcome::Reached {
                            position_error: pe,
                            orientation_error: oe,
                        });
                        break;
                    }
                    recorder.step(scene, 1);
                }
                outcome.unwrap_or_else(|| {
                    let tcp = base_inv * scene.tcp_pose().unwrap_or(base);
                    KeyframeOutcome::Timeout {
                        position_error: position_error(&tcp, &target),
                        orientation_error: orientation_error(&tcp, &target),
                        max_tracking_error: max_tracking,
                    }
                })
            }
        };
        let reached = outcome.reached();
        if reached && action.gripper_open != gripper_open {
            scene.command_gripper(if action.gripper_open { 1.0 } else { 0.0 })?;
            let max_steps = (options.gripper_timeout / scene.timestep()).ceil() as usize;
            let mut still = 0;
            for i in 0..max_steps {
                recorder.step(scene, 1);
                let moving = scene
                    .joint_state()
                    .velocities
                    .iter()
                    .skip(q_cmd.len())
                    .any(|v| v.abs() > 1e-3);
                still = if moving { 0 } else { still + 1 };
                if i > 24 && still > 12 {
                    break;
                }
            }
            gripper_open = action.gripper_open;
        }
        let (report, step) = finish(scene, outcome, &recorder);
        reports.push(report);
        keyframe_steps.push(step.saturating_sub(1));
        if !reached {
            break;
        }
    }
    // Make sure the final state is in the record.
    if recorder.steps.last().map(|s| s.time_ns) != Some(scene.time_ns()) {
        recorder.record(scene, true);
    }
    Ok(Execution {
        keyframes: reports,
        trajectory: recorder.steps,
        keyframe_steps,
    })
}
