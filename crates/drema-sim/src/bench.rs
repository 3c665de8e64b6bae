//! The simulation benchmark behind `cargo bench -p drema-sim` and `drema-cli bench sim`: an arm
//! (the bundled Panda, or any robot model) picks a cube from among five on a table and places
//! it elsewhere; what is measured is
//! the wall time of each keyframe (waypoint) — motion, IK at every control tick, physics at
//! 240 Hz, gripper action and recording of every step.

use std::time::Instant;

use drema_core::episode::KeyframeAction;
use drema_core::geometry::Pose;
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use serde::Serialize;

use crate::SimError;
use crate::execute::{ExecutionOptions, execute_keyframes};
use crate::physics::{ObjectSpec, Scene, SceneOptions, TableSpec};
use crate::robot::RobotModel;

/// Where the benchmark's five 5 cm cubes start, (x, y) in metres; the first is picked.
pub const CUBES: [(f64, f64); 5] = [
    (0.5, 0.0),
    (0.4, 0.2),
    (0.4, -0.2),
    (0.6, 0.15),
    (0.6, -0.15),
];

/// Where the picked cube is placed, (x, y) in metres.
pub const PLACE: (f64, f64) = (0.45, -0.05);

fn down(x: f64, y: f64, z: f64) -> Pose {
    Isometry3::from_parts(
        Translation3::new(x, y, z),
        UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI),
    )
}

/// The benchmark scene (table, five cubes, `robot` at rest at the origin) and its six
/// keyframes.
pub fn pick_and_place_scene(robot: &RobotModel) -> Result<(Scene, Vec<KeyframeAction>), SimError> {
    let mut scene = Scene::new(&SceneOptions::default());
    scene.add_table(&TableSpec::horizontal(0.5, 0.0, 0.0, 0.6, 0.6));
    scene.add_robot(robot, Pose::identity(), &robot.rest())?;
    for (i, (x, y)) in CUBES.iter().enumerate() {
        scene.add_object(&ObjectSpec::cube(
            format!("cube{i}"),
            0.05,
            0.1,
            *x,
            *y,
            0.0,
        ))?;
    }
    let (px, py) = CUBES[0];
    let (qx, qy) = PLACE;
    let k = |pose, open| KeyframeAction {
        t_world_tcp: pose,
        gripper_open: open,
        ignore_collisions: false,
    };
    let plan = vec![
        k(down(px, py, 0.15), true),
        k(down(px, py, 0.025), false),
        k(down(px, py, 0.15), false),
        k(down(qx, qy, 0.15), false),
        k(down(qx, qy, 0.03), true),
        k(down(qx, qy, 0.15), true),
    ];
    Ok((scene, plan))
}

/// What one benchmark run measured.
#[derive(Debug, Clone, Serialize)]
pub struct SimBenchmark {
    /// The robot's name.
    pub robot: String,
    /// Its arm joints and gripper joints (driven and mimic).
    pub joints: [usize; 2],
    /// Repetitions of the whole pick-and-place.
    pub runs: usize,
    /// Keyframes per run.
    pub waypoints_per_run: usize,
    /// Median wall time per waypoint, seconds.
    pub median_waypoint_s: f64,
    /// Fastest and slowest waypoint, seconds.
    pub min_waypoint_s: f64,
    /// See `min_waypoint_s`.
    pub max_waypoint_s: f64,
    /// Median physics steps per waypoint.
    pub median_steps_per_waypoint: f64,
    /// Median wall time per physics step including control and recording, microseconds.
    pub median_step_us: f64,
    /// Whether every keyframe of every run was reached.
    pub all_reached: bool,
    /// Distance of the placed cube's centre from where it should rest (on the table at the
    /// place position) at the end of the last run, metres.
    pub place_error_m: f64,
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    if v.is_empty() {
        f64::NAN
    } else {
        v[v.len() / 2]
    }
}

/// Runs the pick-and-place `runs` times with `robot` from a fresh scene and times every
/// waypoint.
pub fn run_pick_and_place(robot: &RobotModel, runs: usize) -> Result<SimBenchmark, SimError> {
    let options = ExecutionOptions::default();
    let mut times = Vec::new();
    let mut steps = Vec::new();
    let mut per_step = Vec::new();
    let mut all_reached = true;
    let mut place_error = f64::NAN;
    let mut waypoints = 0;
    for _ in 0..runs.max(1) {
        let (mut scene, plan) = pick_and_place_scene(robot)?;
        waypoints = plan.len();
        for action in &plan {
            let before = (scene.time() / scene.timestep()).round();
            let start = Instant::now();
            let run = execute_keyframes(&mut scene, std::slice::from_ref(action), &options)?;
            let elapsed = start.elapsed().as_secs_f64();
            let n = (scene.time() / scene.timestep()).round() - before;
            all_reached &= run.all_reached();
            times.push(elapsed);
            steps.push(n);
            per_step.push(elapsed / n.max(1.0) * 1e6);
        }
        let cube = scene.object_pose("cube0").unwrap_or_else(Pose::identity);
        place_error =
            (cube.translation.vector - nalgebra::Vector3::new(PLACE.0, PLACE.1, 0.025)).norm();
    }
    let (lo, hi) = times.iter().fold((f64::INFINITY, 0.0f64), |(lo, hi), t| {
        (lo.min(*t), hi.max(*t))
    });
    Ok(SimBenchmark {
        robot: robot.name().to_string(),
        joints: [robot.dof(), robot.gripper.len()],
        runs: runs.max(1),
        waypoints_per_run: waypoints,
        median_waypoint_s: median(&mut times),
        min_waypoint_s: lo,
        max_waypoint_s: hi,
        median_steps_per_waypoint: median(&mut steps),
        median_step_us: median(&mut per_step),
        all_reached,
        place_error_m: place_error,
    })
}

impl std::fmt::Display for SimBenchmark {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(
            f,
            "pick-and-place with {} ({} arm joints, {} gripper joints), 5 cubes on a table, {} \
             runs × {} waypoints",
            self.robot, self.joints[0], self.joints[1], self.runs, self.waypoints_per_run
        )?;
        writeln!(
            f,
            "  median per waypoint    {:.2} ms (min {:.2}, max {:.2})",
            self.median_waypoint_s * 1e3,
            self.min_waypoint_s * 1e3,
            self.max_waypoint_s * 1e3
        )?;
        writeln!(
            f,
            "  median steps/waypoint  {:.0}",
            self.median_steps_per_waypoint
        )?;
        writeln!(
            f,
            "  median per step        {:.1} µs (physics, IK, recording)",
            self.median_step_us
        )?;
        write!(
            f,
            "  all keyframes reached  {}; cube placed within {:.1} mm",
            self.all_reached,
            self.place_error_m * 1e3
        )
    }
}

/// Peak resident set size of this process, MiB (0 where /proc is not there).
pub fn peak_rss_mib() -> f64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmHWM:"))
                .and_then(|l| l.split_whitespace().nth(1)?.parse::<f64>().ok())
        })
        .map_or(0.0, |kib| kib / 1024.0)
}
