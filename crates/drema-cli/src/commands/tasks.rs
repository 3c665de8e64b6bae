//! `drema-cli tasks …`: the reference suite — list, record demos and scans, check the experts,
//! pictures.

use std::path::PathBuf;

use std::path::Path;
use std::time::Instant;

use anyhow::Context;
use drema_core::format::{WriteOptions, write_episode};
use drema_sim::build::{BuildEvent, BuildOptions, build};
use drema_sim::execute::{ExecutionOptions, execute_keyframes};
use drema_sim::imagine::CandidateSource;
use drema_tasks::record::{
    CameraRig, RecordOptions, ScanOptions, SceneView, SensorModel, record_demo, record_scan,
};
use drema_tasks::tasks::{Placement, TaskKind, expert_success};

use crate::report::*;

pub(crate) fn task_named(name: &str) -> anyhow::Result<TaskKind> {
    TaskKind::from_name(name).ok_or_else(|| {
        let names: Vec<&str> = TaskKind::ALL.iter().map(|t| t.name()).collect();
        anyhow::anyhow!("unknown task {name:?}; the tasks are {}", names.join(", "))
    })
}

/// The named tasks, or all of them when none is named.
pub(crate) fn tasks_named(names: &[String]) -> anyhow::Result<Vec<TaskKind>> {
    if names.is_empty() {
        return Ok(TaskKind::ALL.to_vec());
    }
    names.iter().map(|t| task_named(t)).collect()
}

pub(crate) fn record_demos(
    task: TaskKind,
    episodes: usize,
    seed: u64,
    placement: Placement,
    options: &RecordOptions,
    out: &Path,
    robot: &std::sync::Arc<drema_tasks::tasks::TaskRobot>,
) -> anyhow::Result<usize> {
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let bar = progress(episodes, task.name());
    let mut written = 0;
    for i in 0..episodes {
        let s = seed + i as u64;
        let instance = task
            .instance(i as u32 % task.variations(), s, placement)
            .with_robot(robot.clone());
        let demo = record_demo(&instance, options)?;
        match demo.success {
            Ok(()) => {
                let path = out.join(format!("{}_{:06}.mcap", task.name(), s));
                write_episode(&path, &demo.episode, &WriteOptions::default())?;
                written += 1;
            }
            Err(reason) => bar.println(format!(
                "seed {s}: the expert failed ({reason}); not written"
            )),
        }
        bar.inc(1);
    }
    bar.finish_and_clear();
    Ok(written)
}

/// The arguments of `tasks record` (see its `--help`).
#[derive(clap::Args)]
pub(crate) struct RecordRequest {
    /// Task name (see `tasks list`).
    #[arg(long)]
    pub(crate) task: String,
    /// Number of demonstrations (seeds seed, seed+1, …; variations cycle).
    #[arg(long, default_value_t = 5)]
    pub(crate) episodes: usize,
    /// First seed.
    #[arg(long, default_value_t = 0)]
    pub(crate) seed: u64,
    /// Output folder (created).
    #[arg(long)]
    pub(crate) out: PathBuf,
    /// Placement distribution: id (where demos go) or ood (elsewhere).
    #[arg(long, default_value = "id")]
    pub(crate) placement: String,
    /// Camera image size, pixels (square).
    #[arg(long, default_value_t = 128)]
    pub(crate) size: u32,
    /// Render the cameras at every N-th recorded step (a camera stream, 15 Hz for N = 4)
    /// instead of at the start and after each keyframe.
    #[arg(long, default_value_t = 0)]
    pub(crate) stream: usize,
    /// Sensor model of the cameras: clean, realistic, or one perturbation (depth, hand-eye,
    /// colour, segmenter, no-masks); see docs/quality.md.
    #[arg(long, default_value = "clean")]
    pub(crate) sensor: String,
    #[command(flatten)]
    pub(crate) robot: RobotArgs,
}

/// The arguments of `tasks scan` (see its `--help`).
#[derive(clap::Args)]
pub(crate) struct ScanRequest {
    /// Task name.
    #[arg(long)]
    pub(crate) task: String,
    /// Seed of the scene.
    #[arg(long, default_value_t = 0)]
    pub(crate) seed: u64,
    /// Variation.
    #[arg(long, default_value_t = 0)]
    pub(crate) variation: u32,
    /// Output file.
    #[arg(long)]
    pub(crate) out: PathBuf,
    /// Number of views on the orbit around the table.
    #[arg(long, default_value_t = 120)]
    pub(crate) views: usize,
    /// Extra views circling the robot, so that its whole arm is seen.
    #[arg(long, default_value_t = 24)]
    pub(crate) robot_views: usize,
    /// Image width, pixels (at most 1280).
    #[arg(long, default_value_t = 320)]
    pub(crate) width: u32,
    /// Image height, pixels (at most 720).
    #[arg(long, default_value_t = 240)]
    pub(crate) height: u32,
    /// Depth noise coefficient: σ = k·z² metres.
    #[arg(long, default_value_t = 0.0)]
    pub(crate) depth_noise: f64,
    /// A wrist-camera scan: the arm moves the hand camera through --views poses around the
    /// table (two rings), its joint state recorded at every frame.
    #[arg(long)]
    pub(crate) wrist: bool,
    /// A fixed-camera scan instead: the policy rig's three fixed cameras (front, left and
    /// right shoulder), this many frames each from where they stand, every frame with its own
    /// sensor noise (as a lab rig with still cameras records).
    #[arg(long, value_name = "FRAMES", conflicts_with = "wrist")]
    pub(crate) fixed: Option<usize>,
    /// Sensor model: clean, realistic, or one perturbation (depth, hand-eye, colour,
    /// segmenter, no-masks); see docs/quality.md.
    #[arg(long, default_value = "clean")]
    pub(crate) sensor: String,
    #[command(flatten)]
    pub(crate) robot: RobotArgs,
}

/// The arguments of `tasks fidelity` (see its `--help`).
#[derive(clap::Args)]
pub(crate) struct FidelityRequest {
    /// Task names (default: all).
    #[arg(long)]
    pub(crate) task: Vec<String>,
    /// Demos per task (seeds seed, seed+1, …).
    #[arg(long, default_value_t = 2)]
    pub(crate) demos: usize,
    /// First seed.
    #[arg(long, default_value_t = 0)]
    pub(crate) seed: u64,
    /// Seeded random candidates per demo instead of the paper's grid.
    #[arg(long)]
    pub(crate) random: Option<usize>,
    /// Robust verification: accept a candidate only if it also succeeds under this many
    /// seeded perturbations of friction, mass and initial pose (0 = off).
    #[arg(long, default_value_t = 0)]
    pub(crate) robust: usize,
    /// Print the reports as JSON.
    #[arg(long)]
    pub(crate) json: bool,
    /// Sensor model of the scans and demos: clean, realistic, or one perturbation
    /// (depth, hand-eye, colour, segmenter, no-masks); see docs/quality.md.
    #[arg(long, default_value = "clean")]
    pub(crate) sensor: String,
    /// Scan each scene with the policy rig's three fixed cameras instead of the orbit, this
    /// many frames each (see `tasks scan --fixed`).
    #[arg(long, value_name = "FRAMES")]
    pub(crate) fixed: Option<usize>,
}

/// The arguments of `tasks quality` (see its `--help`).
#[derive(clap::Args)]
pub(crate) struct QualityRequest {
    /// Task names (default: all).
    #[arg(long)]
    pub(crate) task: Vec<String>,
    /// Seed of the scene.
    #[arg(long, default_value_t = 0)]
    pub(crate) seed: u64,
    /// Scan views.
    #[arg(long, default_value_t = 120)]
    pub(crate) views: usize,
    /// Scan image width, pixels.
    #[arg(long, default_value_t = 320)]
    pub(crate) width: u32,
    /// Scan image height, pixels.
    #[arg(long, default_value_t = 240)]
    pub(crate) height: u32,
    /// Scan depth noise coefficient: σ = k·z² metres.
    #[arg(long, default_value_t = 0.0)]
    pub(crate) depth_noise: f64,
    /// Output folder (created): <task>/world/ and <task>_<camera>.png previews
    /// (world model left, reality right).
    #[arg(long)]
    pub(crate) out: Option<PathBuf>,
    /// Print the reports as JSON.
    #[arg(long)]
    pub(crate) json: bool,
    /// Sensor model of the scan: clean, realistic, or one perturbation (depth, hand-eye,
    /// colour, segmenter, no-masks); see docs/quality.md.
    #[arg(long, default_value = "clean")]
    pub(crate) sensor: String,
    /// A wrist-camera scan (the arm moves the hand camera) instead of the orbiting camera.
    #[arg(long)]
    pub(crate) wrist: bool,
    /// A fixed-camera scan instead: the policy rig's three fixed cameras (front, left and
    /// right shoulder), this many frames each from where they stand, every frame with its own
    /// sensor noise (as a lab rig with still cameras records).
    #[arg(long, value_name = "FRAMES", conflicts_with = "wrist")]
    pub(crate) fixed: Option<usize>,
    #[command(flatten)]
    pub(crate) robot: RobotArgs,
}

/// The arguments of `tasks images` (see its `--help`).
#[derive(clap::Args)]
pub(crate) struct ImagesRequest {
    /// Task names (default: slide_block).
    #[arg(long)]
    pub(crate) task: Vec<String>,
    /// Scan views on the orbit around the table.
    #[arg(long, default_value_t = 120)]
    pub(crate) views: usize,
    /// Scan views circling the robot (0: the scan never sees the raised arm and hand).
    #[arg(long, default_value_t = 24)]
    pub(crate) robot_views: usize,
    /// Transformed candidates compared besides the identity.
    #[arg(long, default_value_t = 8)]
    pub(crate) candidates: usize,
    /// Build without completing the robot from its URDF (as before issue [11]).
    #[arg(long)]
    pub(crate) no_robot_completion: bool,
    /// Build without completing the table under objects and the robot's base.
    #[arg(long)]
    pub(crate) no_table_fill: bool,
    /// Write the full report (every frame) as JSON to this file.
    #[arg(long)]
    pub(crate) out: Option<PathBuf>,
    /// Write every frame side by side (imagined left, reality right) as PNGs into this folder.
    #[arg(long)]
    pub(crate) previews: Option<PathBuf>,
    /// Measure this world model of the task's scene (seed 0, variation 0; built by any
    /// version of `drema-cli build`) instead of scanning and building it here.
    #[arg(long)]
    pub(crate) world: Option<PathBuf>,
}

/// `tasks images`: imagined frames against reality frames of the same states.
pub(crate) fn images(request: ImagesRequest) -> anyhow::Result<()> {
    use drema_tasks::fidelity::{FidelityOptions, measure};
    let names = if request.task.is_empty() {
        vec!["slide_block".to_string()]
    } else {
        request.task.clone()
    };
    let mut reports = Vec::new();
    for t in tasks_named(&names)? {
        let mut options = FidelityOptions {
            candidates: request.candidates,
            ..Default::default()
        };
        options.scan.views = request.views;
        options.scan.robot_views = request.robot_views;
        options.build.complete_robot = !request.no_robot_completion;
        options.build.fill_table = !request.no_table_fill;
        if let Some(dir) = &request.world {
            options.world = Some(drema_sim::world::WorldModel::load(dir)?);
        }
        if let Some(dir) = &request.previews {
            std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
            options.previews = Some(dir.clone());
        }
        let work = tempfile::tempdir().context("creating a working folder")?;
        let bar = counter(t.name());
        let report = measure(t, &options, work.path(), &mut |m| bar.set_message(m))?;
        bar.finish_and_clear();
        println!(
            "{} (scan: {} orbit + {} robot views; robot completion {}, table fill {})",
            report.task,
            request.views,
            report.robot_views,
            if report.complete_robot { "on" } else { "off" },
            if report.fill_table { "on" } else { "off" },
        );
        println!(
            "  {:<14} {:<15} {:>6} {:>6} {:>8} {:>5} {:>9} {:>9} {:>10} {:>8} {:>9}",
            "camera",
            "transform",
            "frames",
            "PSNR",
            "no robot",
            "SSIM",
            "robot IoU",
            "robot min",
            "object IoU",
            "no depth",
            "PSNR drop"
        );
        let f = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{v:.3}"));
        for s in &report.summary {
            println!(
                "  {:<14} {:<15} {:>6} {:>6.2} {:>8.2} {:>5.3} {:>9} {:>9} {:>10} {:>7.1}% {:>9.2}",
                s.camera,
                s.transform,
                s.frames,
                s.psnr,
                s.psnr_without_robot,
                s.ssim,
                f(s.robot_iou),
                f(s.robot_iou_min),
                f(s.object_iou),
                s.depth_missing * 100.0,
                s.psnr_drop
            );
        }
        for w in &report.build_warnings {
            println!("  build warning: {w}");
        }
        reports.push(report);
    }
    if let Some(path) = &request.out {
        write_atomically(path, serde_json::to_string_pretty(&reports)?.as_bytes())?;
    }
    Ok(())
}

/// `tasks list`: the tasks with their variations and an example instruction.
pub(crate) fn list() -> anyhow::Result<()> {
    for t in TaskKind::ALL {
        let example = t.instance(0, 0, Placement::InDistribution).instruction;
        println!(
            "{:<14} {} variations  e.g. {example:?}",
            t.name(),
            t.variations()
        );
    }
    Ok(())
}

/// `tasks record`: expert demonstrations of `task` into `out`.
pub(crate) fn record(request: RecordRequest) -> anyhow::Result<()> {
    let RecordRequest {
        task,
        episodes,
        seed,
        out,
        placement,
        size,
        stream,
        sensor,
        robot,
    } = request;
    let robot = robot.task_robot()?;
    let task = task_named(&task)?;
    let placement: Placement = placement.parse().map_err(anyhow::Error::msg)?;
    let mut options = RecordOptions::default();
    options.cameras.width = size;
    options.cameras.height = size;
    options.stream_stride = stream;
    options.sensor = SensorModel::named(&sensor).map_err(anyhow::Error::msg)?;
    let written = record_demos(task, episodes, seed, placement, &options, &out, &robot)?;
    println!(
        "wrote {written} of {episodes} {} demos to {}",
        task.name(),
        out.display()
    );
    Ok(())
}

/// `tasks scan`: a scan of a task's initial scene into the file `request.out`.
pub(crate) fn scan(request: ScanRequest) -> anyhow::Result<()> {
    let ScanRequest {
        task,
        seed,
        variation,
        out,
        views,
        robot_views,
        width,
        height,
        depth_noise,
        wrist,
        fixed,
        sensor,
        robot,
    } = request;
    let task = task_named(&task)?;
    let instance = task
        .instance(variation, seed, Placement::InDistribution)
        .with_robot(robot.task_robot()?);
    let options = ScanOptions {
        views,
        robot_views,
        width,
        height,
        depth_noise,
        wrist,
        fixed_frames: fixed,
        sensor: SensorModel::named(&sensor).map_err(anyhow::Error::msg)?,
        ..Default::default()
    };
    let scan = record_scan(&instance, &options)?;
    write_episode(&out, &scan, &WriteOptions::default())?;
    println!(
        "wrote a {}-view {width}×{height} {}scan of {} to {}",
        scan.observations.values().map(Vec::len).sum::<usize>(),
        if fixed.is_some() {
            "fixed-camera "
        } else if wrist {
            "wrist-camera "
        } else {
            ""
        },
        task.name(),
        out.display()
    );
    Ok(())
}

/// `tasks check`: each expert's success rate over `episodes` seeds.
pub(crate) fn check(
    episodes: usize,
    seed: u64,
    placement: &str,
    task: Option<String>,
    json: bool,
    robot: &RobotArgs,
) -> anyhow::Result<()> {
    let robot = robot.task_robot()?;
    let placement: Placement = placement.parse().map_err(anyhow::Error::msg)?;
    let list = match task {
        Some(name) => vec![task_named(&name)?],
        None => TaskKind::ALL.to_vec(),
    };
    let mut results = Vec::new();
    for t in list {
        let start = Instant::now();
        let r = expert_success(t, episodes, seed, placement, &robot)?;
        if !json {
            println!(
                "{:<14} {:>3}/{:<3} {:5.1} %  ({:.1} s)",
                t.name(),
                r.solved,
                r.episodes,
                100.0 * r.solved as f64 / r.episodes.max(1) as f64,
                start.elapsed().as_secs_f64()
            );
            for (s, v, reason) in &r.failures {
                println!("    seed {s}, variation {v}: {reason}");
            }
        }
        results.push(r);
    }
    if json {
        println!("{}", serde_json::to_string_pretty(&results)?);
    }
    Ok(())
}

/// `tasks quality`: scan, build and measure each task's world model against the ground truth.
pub(crate) fn quality(request: QualityRequest) -> anyhow::Result<()> {
    let QualityRequest {
        task,
        seed,
        views,
        width,
        height,
        depth_noise,
        out,
        json,
        sensor,
        wrist,
        fixed,
        robot,
    } = request;
    let package_paths = robot.packages.package_paths.clone();
    let robot = robot.task_robot()?;
    let list = tasks_named(&task)?;
    let sensor = SensorModel::named(&sensor).map_err(anyhow::Error::msg)?;
    let mut reports = Vec::new();
    for t in list {
        let instance = t
            .instance(0, seed, Placement::InDistribution)
            .with_robot(robot.clone());
        let scan = record_scan(
            &instance,
            &ScanOptions {
                views,
                width,
                height,
                depth_noise,
                wrist,
                fixed_frames: fixed,
                sensor: sensor.clone(),
                ..Default::default()
            },
        )?;
        let options = BuildOptions {
            package_paths: package_paths.clone(),
            ..BuildOptions::default()
        };
        let bar = progress(1, t.name());
        let world = build(&scan, t.name(), &options, &mut |e: BuildEvent| {
            bar.set_length(e.total as u64);
            bar.set_position(e.done as u64);
        })?;
        bar.finish_and_clear();
        let (report, previews) =
            drema_tasks::quality::assess(&instance, &world, &options.policy_cameras)?;
        if let Some(dir) = &out {
            std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
            world.save(&dir.join(t.name()).join("world"))?;
            for (camera, a, b) in &previews {
                write_atomically(
                    &dir.join(format!("{}_{camera}.png", t.name())),
                    &drema_tasks::quality::side_by_side(a, b).to_png(),
                )?;
            }
        }
        if !json {
            let scanned = match fixed {
                Some(f) => format!("3 fixed cameras × {f} frames"),
                None if wrist => format!("{views} wrist views"),
                None => format!("{views} views"),
            };
            println!(
                "{} (seed {seed}, {scanned} {width}×{height}, {} views built, build {:.1} s)",
                t.name(),
                world.manifest.build.views,
                world.manifest.build.seconds
            );
            for o in &report.objects {
                println!(
                    "  {:<14} position {:6.2} mm  chamfer {:5.2} mm  volume {:7.1}/{:7.1} cm³  {:5.1} s",
                    o.name,
                    o.position_error * 1e3,
                    o.chamfer * 1e3,
                    o.volume_built * 1e6,
                    o.volume_true * 1e6,
                    o.build_seconds
                );
            }
            for (name, [x, y, z]) in &report.spurious {
                println!(
                    "  {name:<14} spurious: no true object there, at ({x:.3}, {y:.3}, {z:.3}) m"
                );
            }
            for c in &report.cameras {
                println!(
                    "  camera {:<14} PSNR {:5.1} dB  depth error {:5.1} mm  within 1 cm {:5.1} %  coverage {:5.1} %",
                    c.camera,
                    c.psnr,
                    c.depth_error * 1e3,
                    c.depth_within_1cm * 100.0,
                    c.coverage * 100.0
                );
            }
        }
        reports.push((report, world.manifest.build.seconds));
    }
    if json {
        let v: Vec<_> = reports
            .iter()
            .map(|(r, s)| serde_json::json!({"report": r, "build_seconds": s}))
            .collect();
        println!("{}", serde_json::to_string_pretty(&v)?);
    }
    Ok(())
}

/// `tasks fidelity`: imagined episodes replayed in the reference scenes, per task.
pub(crate) fn fidelity(request: FidelityRequest) -> anyhow::Result<()> {
    let FidelityRequest {
        task,
        demos,
        seed,
        random,
        robust,
        json,
        sensor,
        fixed,
    } = request;
    let list = tasks_named(&task)?;
    let sensor = SensorModel::named(&sensor).map_err(anyhow::Error::msg)?;
    let robust = drema_sim::imagine::Robustness {
        trials: robust,
        ..Default::default()
    };
    let mut reports = Vec::new();
    for t in list {
        let source = random.map_or(CandidateSource::Grid, |count| CandidateSource::Random {
            count,
        });
        let start = Instant::now();
        let r =
            drema_tasks::quality::fidelity(t, demos, seed, source, robust.clone(), &sensor, fixed)?;
        if !json {
            println!(
                "{:<14} {} demos, {} candidates, {} accepted, {} succeed in reality: {:5.1} %  ({:.0} s)",
                r.task,
                r.demos,
                r.candidates,
                r.accepted,
                r.succeeded,
                r.rate * 100.0,
                start.elapsed().as_secs_f64()
            );
            for (s, c, why) in &r.failures {
                println!("    seed {s}, candidate {c}: {why}");
            }
        }
        reports.push(r);
    }
    if json {
        println!("{}", serde_json::to_string_pretty(&reports)?);
    }
    Ok(())
}

/// `tasks pictures`: each task's start and goal from the front camera, as PNG files.
pub(crate) fn pictures(out: &Path, width: u32, height: u32) -> anyhow::Result<()> {
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let mut rig = CameraRig {
        width,
        height,
        ..CameraRig::default()
    };
    rig.wrist = None;
    for t in TaskKind::ALL {
        let instance = t.instance(0, 0, Placement::InDistribution);
        let mut scene = instance.build_scene()?;
        let view = SceneView::of(&instance)?;
        let frames: Vec<_> = rig
            .frames(&scene)
            .into_iter()
            .filter(|c| c.name == "front")
            .collect();
        let shot = |scene: &drema_sim::physics::Scene| {
            view.observe(scene, &frames, 0)
                .remove("front")
                .and_then(|o| o.rgb)
        };
        let start = shot(&scene).context("no front camera")?;
        execute_keyframes(&mut scene, &instance.expert, &ExecutionOptions::default())?;
        scene.step_n(120);
        let goal = shot(&scene).context("no front camera")?;
        write_atomically(
            &out.join(format!("{}_start.png", t.name())),
            &start.to_png(),
        )?;
        write_atomically(&out.join(format!("{}_goal.png", t.name())), &goal.to_png())?;
    }
    println!(
        "wrote {} pictures to {}",
        2 * TaskKind::ALL.len(),
        out.display()
    );
    Ok(())
}
