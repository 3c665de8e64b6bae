//! drema-cli: the `drema-cli` binary — subcommands, human-readable reports, exit codes. Logic
//! that Python also needs lives in the library crates; this file only parses flags and prints.

use std::path::PathBuf;
use std::process::ExitCode;

use std::path::Path;
use std::time::Instant;

use anyhow::Context;
use clap::{Parser, Subcommand};
use drema_core::format::{EpisodeReader, EpisodeSummary, WriteOptions, write_episode};
use drema_sim::build::{BuildEvent, BuildOptions, build};
use drema_sim::execute::{ExecutionOptions, execute_keyframes};
use drema_sim::imagine::{CandidateSource, GenerateEvent, GenerateOptions, generate, prepare_demo};
use drema_sim::world::WorldModel;
use drema_tasks::record::{
    CameraRig, RecordOptions, ScanOptions, SceneView, record_demo, record_scan,
};
use drema_tasks::tasks::{Placement, TaskKind, expert_success};
use indicatif::{ProgressBar, ProgressStyle};

/// drema turns a few robot demonstrations into many verified new ones.
#[derive(Parser)]
#[command(name = "drema-cli", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Validate an episode MCAP file (or a world-model directory) and print a summary: task,
    /// topics, cameras, keyframes and duration (objects, Gaussians, table, coverage).
    ///
    /// The whole file is decoded, so a zero exit status means the file is a valid drema
    /// episode (or world). On a bad file the message names the file and the problem, and the
    /// exit status is 2.
    Inspect {
        /// The episode (`.mcap`) or world directory to inspect.
        file: PathBuf,
        /// Print the summary as JSON instead of text.
        #[arg(long)]
        json: bool,
    },
    /// Print the JSON Schemas of drema's own MCAP records (`drema.Keyframe`,
    /// `drema.ObjectStates`), exactly as they are embedded in every episode file.
    Schema,
    /// Measure drema's speed on this machine.
    #[command(subcommand)]
    Bench(Bench),
    /// The reference task suite: list, record demos and scans, check the experts, pictures.
    #[command(subcommand)]
    Tasks(Tasks),
    /// Convert recordings made with other tools into drema episodes.
    #[command(subcommand)]
    Import(Import),
    /// Render a Gaussian PLY from orbiting cameras (or one given camera) to PNG files: colour,
    /// depth (colour-mapped) and labels.
    Render {
        /// The PLY (INRIA 3DGS layout).
        file: PathBuf,
        /// Output folder (created): view_NNN_color.png, _depth.png, _labels.png.
        #[arg(long)]
        out: PathBuf,
        /// Number of orbiting views (ignored with --eye).
        #[arg(long, default_value_t = 8)]
        views: usize,
        /// Camera position x,y,z (metres); looks at --target.
        #[arg(long, value_delimiter = ',')]
        eye: Option<Vec<f64>>,
        /// Point looked at x,y,z (default: the cloud's centre).
        #[arg(long, value_delimiter = ',')]
        target: Option<Vec<f64>>,
        /// Image width, pixels.
        #[arg(long, default_value_t = 320)]
        width: u32,
        /// Image height, pixels.
        #[arg(long, default_value_t = 240)]
        height: u32,
        /// Vertical field of view, degrees.
        #[arg(long, default_value_t = 60.0)]
        fov: f64,
        /// Supersampling factor.
        #[arg(long, default_value_t = 4)]
        supersample: u32,
        /// Renderer: cpu, wgpu (any adapter, lavapipe included) or auto (a GPU, else the CPU).
        #[arg(long, default_value = "auto")]
        backend: drema_splat::render::Backend,
    },
    /// Build the world model of a scan (real2sim): table, objects with meshes, colliders and
    /// Gaussians, background and robot Gaussians; prints the coverage of the policy cameras.
    Build {
        /// The scan (an episode MCAP with RGB-D views, camera poses, optional instance masks
        /// and the robot's joint state).
        scan: PathBuf,
        /// Output world directory (written atomically; an existing world there is replaced).
        #[arg(short, long)]
        out: PathBuf,
        /// Gaussians trained elsewhere (INRIA 3DGS or 2DGS PLY, world frame) to split into
        /// objects by multi-view mask voting instead of initialising surfels.
        #[arg(long)]
        splats: Option<PathBuf>,
        /// An episode whose cameras are the policy cameras to report coverage for (default: the
        /// reference rig's front, left_shoulder and right_shoulder).
        #[arg(long)]
        cameras: Option<PathBuf>,
        /// Ignore the scan's instance masks and find objects by clustering.
        #[arg(long)]
        no_masks: bool,
        /// Object density, kg/m³ (mass = density × mesh volume).
        #[arg(long, default_value_t = 700.0)]
        density: f64,
        /// Objects (by name) that never move; repeatable.
        #[arg(long)]
        fixed: Vec<String>,
        /// TSDF voxel, metres.
        #[arg(long, default_value_t = 0.002)]
        voxel: f64,
        /// Seed of the random steps (RANSAC).
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Print the manifest as JSON when done.
        #[arg(long)]
        json: bool,
    },
    /// Imagine new demonstrations: every demo under every equivariant transform, executed in
    /// the world model's physics, verified against the transformed goal (τ), rendered and
    /// written as episodes with dataset.json and a report.
    ///
    /// With no arguments it runs the whole path on the built-in sample (sample → build →
    /// generate) into ./drema-out. A run that is interrupted can be started again with the same
    /// arguments: it skips what is done and ends with the same files.
    Generate {
        /// World model directory (from `drema-cli build`).
        #[arg(long)]
        world: Option<PathBuf>,
        /// A demo episode, or a folder of them (`*.mcap`).
        #[arg(long)]
        demos: Option<PathBuf>,
        /// Output dataset folder (default: dataset/, or ./drema-out with no --world/--demos).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Options file (TOML; the fields of GenerateOptions, see docs/generate.md).
        #[arg(long)]
        config: Option<PathBuf>,
        /// Seeded random candidates per demo instead of the paper's grid.
        #[arg(long)]
        random: Option<usize>,
        /// Seed (random candidates, augmentations).
        #[arg(long)]
        seed: Option<u64>,
        /// Run shard i of n: --shard 0/4.
        #[arg(long)]
        shard: Option<String>,
        /// Skip rendering (physics and verification only).
        #[arg(long)]
        no_render: bool,
    },
    /// Write the built-in sample: a scan and one demonstration of slide_block.
    Sample {
        /// Output folder (created): scan.mcap and demos/slide_block_000000.mcap.
        #[arg(long, default_value = "sample")]
        out: PathBuf,
    },
}

#[derive(Subcommand)]
enum Import {
    /// A ROS 2 bag (MCAP storage plugin, CDR messages) → one drema episode in OUT/<bag>.mcap;
    /// the mapping names the topics, the TCP, the gripper and the keyframes (docs/ros2.md).
    Ros2 {
        /// The bag (`.mcap`, profile `ros2`).
        bag: PathBuf,
        /// The mapping (TOML): cameras, joint states, TCP frame or topic, gripper, keyframes.
        #[arg(long)]
        map: PathBuf,
        /// Output folder (created).
        #[arg(short, long)]
        out: PathBuf,
        /// The robot's URDF to attach to the episode (default: the bundled Franka Panda).
        #[arg(long)]
        urdf: Option<PathBuf>,
    },
}

#[derive(Subcommand)]
enum Tasks {
    /// List the tasks with their variations and an example instruction.
    List,
    /// Record expert demonstrations (keyframes, RGB-D from front, left_shoulder,
    /// right_shoulder and wrist at the start and after every keyframe, joint and object states).
    Record {
        /// Task name (see `tasks list`).
        #[arg(long)]
        task: String,
        /// Number of demonstrations (seeds seed, seed+1, …; variations cycle).
        #[arg(long, default_value_t = 5)]
        episodes: usize,
        /// First seed.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Output folder (created).
        #[arg(long)]
        out: PathBuf,
        /// Placement distribution: id (where demos go) or ood (elsewhere).
        #[arg(long, default_value = "id")]
        placement: String,
        /// Camera image size, pixels (square).
        #[arg(long, default_value_t = 128)]
        size: u32,
    },
    /// Record a scan of a task's initial scene: an orbiting camera's RGB-D, masks and poses,
    /// and the robot's joint state (the input of `build`).
    Scan {
        /// Task name.
        #[arg(long)]
        task: String,
        /// Seed of the scene.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Variation.
        #[arg(long, default_value_t = 0)]
        variation: u32,
        /// Output file.
        #[arg(long)]
        out: PathBuf,
        /// Number of views on the orbit around the table.
        #[arg(long, default_value_t = 120)]
        views: usize,
        /// Extra views circling the robot, so that its whole arm is seen.
        #[arg(long, default_value_t = 24)]
        robot_views: usize,
        /// Image width, pixels (at most 1280).
        #[arg(long, default_value_t = 320)]
        width: u32,
        /// Image height, pixels (at most 720).
        #[arg(long, default_value_t = 240)]
        height: u32,
        /// Depth noise coefficient: σ = k·z² metres.
        #[arg(long, default_value_t = 0.0)]
        depth_noise: f64,
    },
    /// Run every task's expert on many seeds and report its success rate.
    Check {
        /// Episodes per task.
        #[arg(long, default_value_t = 50)]
        episodes: usize,
        /// First seed.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Placement distribution: id or ood.
        #[arg(long, default_value = "id")]
        placement: String,
        /// Only this task.
        #[arg(long)]
        task: Option<String>,
        /// Print the results as JSON.
        #[arg(long)]
        json: bool,
    },
    /// Scan a task's scene, build its world model and measure it against the ground truth:
    /// object position error, mesh Chamfer distance, render PSNR and depth error at the policy
    /// cameras, build time; writes the world and side-by-side previews.
    Quality {
        /// Task names (default: all).
        #[arg(long)]
        task: Vec<String>,
        /// Seed of the scene.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Scan views.
        #[arg(long, default_value_t = 120)]
        views: usize,
        /// Scan image width, pixels.
        #[arg(long, default_value_t = 320)]
        width: u32,
        /// Scan image height, pixels.
        #[arg(long, default_value_t = 240)]
        height: u32,
        /// Scan depth noise coefficient: σ = k·z² metres.
        #[arg(long, default_value_t = 0.0)]
        depth_noise: f64,
        /// Output folder (created): <task>/world/ and <task>_<camera>.png previews
        /// (world model left, reality right).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Print the reports as JSON.
        #[arg(long)]
        json: bool,
    },
    /// Fidelity of imagination: record expert demos, scan and build their scenes, imagine every
    /// candidate, and replay the accepted ones in the reference scene with the objects at the
    /// transformed poses; reports the success rate per task.
    Fidelity {
        /// Task names (default: all).
        #[arg(long)]
        task: Vec<String>,
        /// Demos per task (seeds seed, seed+1, …).
        #[arg(long, default_value_t = 2)]
        demos: usize,
        /// First seed.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Seeded random candidates per demo instead of the paper's grid.
        #[arg(long)]
        random: Option<usize>,
        /// Print the reports as JSON.
        #[arg(long)]
        json: bool,
    },
    /// Render each task's start and goal (front camera) as PNG files.
    Pictures {
        /// Output folder (created).
        #[arg(long)]
        out: PathBuf,
        /// Image width and height, pixels.
        #[arg(long, default_value_t = 320)]
        width: u32,
        /// See `width`.
        #[arg(long, default_value_t = 240)]
        height: u32,
    },
}

#[derive(Subcommand)]
enum Bench {
    /// The simulator: a Panda picks one of five cubes and places it; reports the median wall
    /// time per waypoint (motion with IK at 60 Hz, physics at 240 Hz, gripper, recording).
    Sim {
        /// Repetitions of the whole pick-and-place.
        #[arg(long, default_value_t = 10)]
        runs: usize,
        /// Print the measurements as JSON.
        #[arg(long)]
        json: bool,
    },
    /// The generate pipeline on the sample's slide_block scene and demo (3 fixed cameras,
    /// 128×128, 4× supersampling): accepted episodes per minute and peak memory.
    Generate {
        /// Seeded random candidates instead of the paper's 37-candidate grid.
        #[arg(long)]
        candidates: Option<usize>,
        /// Print the measurement as JSON.
        #[arg(long)]
        json: bool,
    },
    /// The splat renderer: five 128×128 views of a seeded 200k-Gaussian scene at 4×
    /// supersampling; reports the median time of a call rendering all five.
    Render {
        /// Gaussians in the scene.
        #[arg(long, default_value_t = 200_000)]
        gaussians: usize,
        /// View size, pixels.
        #[arg(long, default_value_t = 128)]
        size: u32,
        /// Supersampling factor.
        #[arg(long, default_value_t = 4)]
        supersample: u32,
        /// Runs (the median is reported).
        #[arg(long, default_value_t = 5)]
        runs: usize,
        /// Renderer: cpu (the reference), wgpu (any adapter, lavapipe included) or auto.
        #[arg(long, default_value = "cpu")]
        backend: drema_splat::render::Backend,
        /// Time the CPU renderer's stages one by one (prepare, project + SH, depth sort,
        /// binning, tiles) instead of whole calls.
        #[arg(long)]
        stages: bool,
    },
}

fn main() -> ExitCode {
    // parry's VHACD can panic inside its convex hull; drema-sim catches it, retries and reports
    // a warning, so its message would only alarm: keep it off the terminal.
    let default_hook = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        let caught = info
            .location()
            .is_some_and(|l| l.file().contains("parry3d") && l.file().contains("convex_hull"));
        if !caught {
            default_hook(info);
        }
    }));
    let cli = Cli::parse();
    match cli.command {
        Command::Inspect { file, json } => match inspect(&file, json) {
            Ok(()) => ExitCode::SUCCESS,
            Err(e) => {
                eprintln!("error: {e}");
                ExitCode::from(2)
            }
        },
        Command::Bench(Bench::Sim { runs, json }) => match bench_sim(runs, json) {
            Ok(()) => ExitCode::SUCCESS,
            Err(e) => {
                eprintln!("error: {e}");
                ExitCode::FAILURE
            }
        },
        Command::Tasks(t) => report(tasks(t)),
        Command::Import(Import::Ros2 {
            bag,
            map,
            out,
            urdf,
        }) => match import_ros2(&bag, &map, &out, urdf.as_deref()) {
            Ok(()) => ExitCode::SUCCESS,
            Err(e) => {
                eprintln!("error: {e:#}");
                ExitCode::from(2)
            }
        },
        Command::Bench(Bench::Generate { candidates, json }) => report((|| {
            if cfg!(debug_assertions) {
                eprintln!(
                    "warning: this is a debug build; benchmark a release build (cargo run --release)"
                );
            }
            let dir = tempfile::tempdir()?;
            let b = drema_tasks::bench::run_generate(candidates, dir.path())?;
            if json {
                println!("{}", serde_json::to_string_pretty(&b)?);
            } else {
                println!("{b}");
            }
            Ok(())
        })()),
        Command::Bench(Bench::Render {
            gaussians,
            size,
            supersample,
            runs,
            backend,
            stages,
        }) => report((|| {
            if cfg!(debug_assertions) {
                eprintln!(
                    "warning: this is a debug build; benchmark a release build (cargo run --release)"
                );
            }
            if stages {
                if backend != drema_splat::render::Backend::Cpu {
                    anyhow::bail!("--stages times the CPU renderer's stages; leave out --backend");
                }
                println!(
                    "{}",
                    drema_splat::bench::stages(gaussians, size, supersample, runs)
                );
                return Ok(());
            }
            let (renderer, reason) = drema_splat::render::open(backend)?;
            if let Some(reason) = reason {
                eprintln!("note: {reason}");
            }
            println!(
                "{}",
                drema_splat::bench::run_with(
                    renderer.as_ref(),
                    gaussians,
                    size,
                    supersample,
                    runs
                )?
            );
            Ok(())
        })()),
        Command::Render {
            file,
            out,
            views,
            eye,
            target,
            width,
            height,
            fov,
            supersample,
            backend,
        } => report(render_ply(
            &file,
            &out,
            views,
            eye,
            target,
            (width, height, fov, supersample),
            backend,
        )),
        Command::Sample { out } => report(sample(&out)),
        Command::Generate {
            world,
            demos,
            out,
            config,
            random,
            seed,
            shard,
            no_render,
        } => {
            let run = || -> anyhow::Result<()> {
                let mut options = match &config {
                    Some(path) => {
                        let text = std::fs::read_to_string(path)
                            .with_context(|| format!("reading {}", path.display()))?;
                        toml::from_str::<GenerateOptions>(&text)
                            .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?
                    }
                    None => GenerateOptions::default(),
                };
                if let Some(n) = random {
                    options.candidates = CandidateSource::Random { count: n };
                }
                if let Some(s) = seed {
                    options.seed = s;
                }
                if no_render {
                    options.render = false;
                }
                if let Some(text) = &shard {
                    let (i, n) = text
                        .split_once('/')
                        .and_then(|(a, b)| Some((a.parse().ok()?, b.parse().ok()?)))
                        .filter(|&(i, n): &(usize, usize)| n > 0 && i < n)
                        .ok_or_else(|| {
                            anyhow::anyhow!("--shard takes i/n with i < n, got {text:?}")
                        })?;
                    options.shard = (i, n);
                }
                generate_command(world, demos, out, &options)
            };
            match run() {
                Ok(()) => ExitCode::SUCCESS,
                Err(e) => {
                    eprintln!("error: {e:#}");
                    ExitCode::from(2)
                }
            }
        }
        Command::Build {
            scan,
            out,
            splats,
            cameras,
            no_masks,
            density,
            fixed,
            voxel,
            seed,
            json,
        } => {
            let run = || -> anyhow::Result<()> {
                let mut options = BuildOptions {
                    use_masks: !no_masks,
                    density,
                    fixed_objects: fixed,
                    tsdf_voxel: voxel,
                    seed,
                    ..BuildOptions::default()
                };
                anyhow::ensure!(
                    density.is_finite() && density > 0.0,
                    "--density must be positive"
                );
                anyhow::ensure!(
                    voxel.is_finite() && voxel >= 0.0005,
                    "--voxel must be at least 0.0005 m"
                );
                if let Some(path) = &splats {
                    let cloud = drema_splat::ply::read_ply(path)?;
                    options.splats = Some((path.display().to_string(), cloud));
                }
                if let Some(path) = &cameras {
                    options.policy_cameras = policy_cameras(path)?;
                }
                build_world(&scan, &out, &options, json)
            };
            match run() {
                Ok(()) => ExitCode::SUCCESS,
                Err(e) => {
                    eprintln!("error: {e:#}");
                    ExitCode::from(2)
                }
            }
        }
        Command::Schema => {
            for (name, schema) in drema_core::format::record_schemas() {
                println!("// {name}\n{}\n", String::from_utf8_lossy(&schema));
            }
            ExitCode::SUCCESS
        }
    }
}

fn inspect(file: &PathBuf, json: bool) -> anyhow::Result<()> {
    if file.is_dir() {
        let world = WorldModel::load(file)?;
        if json {
            println!("{}", serde_json::to_string_pretty(&world.manifest)?);
        } else {
            print!("{}", world_summary(file, &world));
        }
        return Ok(());
    }
    let reader = EpisodeReader::open(file)?;
    let summary = EpisodeSummary::of(&reader)?;
    if json {
        println!("{}", serde_json::to_string_pretty(&summary)?);
    } else {
        print!("{}", render(&summary));
    }
    Ok(())
}

fn import_ros2(bag: &Path, map: &Path, out: &Path, urdf: Option<&Path>) -> anyhow::Result<()> {
    use drema_core::format::ros2::{Ros2Mapping, import_ros2};
    let mapping = Ros2Mapping::load(map)?;
    let urdf_text = match urdf {
        Some(p) => std::fs::read_to_string(p)
            .with_context(|| format!("reading the URDF {}", p.display()))?,
        None => drema_sim::robot::PANDA_URDF.to_string(),
    };
    // `[tcp] link`: forward kinematics of the bag's joint states through the URDF.
    let robot = match &mapping.tcp.link {
        Some(link) => Some(
            drema_sim::robot::RobotModel::from_urdf_str(
                &urdf_text,
                urdf.and_then(Path::parent).unwrap_or(Path::new(".")),
                &drema_sim::robot::PackageResolver::new([]),
                drema_sim::robot::RobotConfig {
                    tcp_link: link.clone(),
                    gripper_joints: Vec::new(),
                    gripper_open: 0.0,
                    gripper_closed: 0.0,
                    rest: Vec::new(),
                    arm_armature: Vec::new(),
                },
            )
            .with_context(|| format!("the URDF for [tcp] link = {link:?}"))?,
        ),
        None => None,
    };
    let fk = |link: &str, joints: &drema_core::episode::JointState| {
        let robot = robot.as_ref().ok_or("no URDF loaded")?;
        robot
            .link_poses_for(joints)
            .into_iter()
            .find(|(name, _)| name == link)
            .map(|(_, pose)| (robot.root_link.clone(), pose))
            .ok_or_else(|| format!("the URDF has no link {link:?}"))
    };
    let (mut episode, report) = import_ros2(bag, &mapping, Some(&fk))?;
    episode.robot_urdf = Some(urdf_text);
    for (ty, n) in &report.skipped_types {
        eprintln!(
            "warning: skipped {n} message(s) of type {ty} (a type or topic the mapping does not use)"
        );
    }
    for (_, camera, what) in &report.unmatched {
        eprintln!("warning: camera {camera}, {what}: no observation written there");
    }
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let stem = bag
        .file_stem()
        .map_or("episode".into(), |s| s.to_string_lossy().into_owned());
    let path = out.join(format!("{stem}.mcap"));
    drema_core::format::write_episode(&path, &episode, &Default::default())?;
    println!(
        "{}: {} keyframes ({}), {} joint states, cameras: {}",
        path.display(),
        episode.keyframes.len(),
        if report.explicit_keyframes {
            "from the keyframe topic"
        } else {
            "discovered from gripper changes and rests"
        },
        episode.steps.len(),
        episode
            .observations
            .iter()
            .map(|(c, o)| format!("{c} ({} observations)", o.len()))
            .collect::<Vec<_>>()
            .join(", ")
    );
    Ok(())
}

fn report(result: anyhow::Result<()>) -> ExitCode {
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn task_named(name: &str) -> anyhow::Result<TaskKind> {
    TaskKind::from_name(name).ok_or_else(|| {
        let names: Vec<&str> = TaskKind::ALL.iter().map(|t| t.name()).collect();
        anyhow::anyhow!("unknown task {name:?}; the tasks are {}", names.join(", "))
    })
}

/// The named tasks, or all of them when none is named.
fn tasks_named(names: &[String]) -> anyhow::Result<Vec<TaskKind>> {
    if names.is_empty() {
        return Ok(TaskKind::ALL.to_vec());
    }
    names.iter().map(|t| task_named(t)).collect()
}

fn progress(len: usize, what: &str) -> ProgressBar {
    let bar = ProgressBar::new(len as u64);
    bar.set_style(
        ProgressStyle::with_template("{msg:>14} [{bar:30}] {pos}/{len} {elapsed}")
            .expect("a valid template")
            .progress_chars("=> "),
    );
    bar.set_message(what.to_string());
    bar
}

/// Writes `bytes` to `path` through a temporary file in the same folder.
fn write_atomically(path: &Path, bytes: &[u8]) -> anyhow::Result<()> {
    let dir = path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    let tmp = dir.join(format!(
        ".{}.tmp",
        path.file_name().and_then(|n| n.to_str()).unwrap_or("out")
    ));
    std::fs::write(&tmp, bytes).with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("renaming into {}", path.display()))?;
    Ok(())
}

fn record_demos(
    task: TaskKind,
    episodes: usize,
    seed: u64,
    placement: Placement,
    size: u32,
    out: &Path,
) -> anyhow::Result<usize> {
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let mut options = RecordOptions::default();
    options.cameras.width = size;
    options.cameras.height = size;
    let bar = progress(episodes, task.name());
    let mut written = 0;
    for i in 0..episodes {
        let s = seed + i as u64;
        let instance = task.instance(i as u32 % task.variations(), s, placement);
        let demo = record_demo(&instance, &options)?;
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

fn tasks(command: Tasks) -> anyhow::Result<()> {
    match command {
        Tasks::List => {
            for t in TaskKind::ALL {
                let example = t.instance(0, 0, Placement::InDistribution).instruction;
                println!(
                    "{:<14} {} variations  e.g. {example:?}",
                    t.name(),
                    t.variations()
                );
            }
        }
        Tasks::Record {
            task,
            episodes,
            seed,
            out,
            placement,
            size,
        } => {
            let task = task_named(&task)?;
            let placement: Placement = placement.parse().map_err(anyhow::Error::msg)?;
            let written = record_demos(task, episodes, seed, placement, size, &out)?;
            println!(
                "wrote {written} of {episodes} {} demos to {}",
                task.name(),
                out.display()
            );
        }
        Tasks::Scan {
            task,
            seed,
            variation,
            out,
            views,
            robot_views,
            width,
            height,
            depth_noise,
        } => {
            let task = task_named(&task)?;
            let instance = task.instance(variation, seed, Placement::InDistribution);
            let options = ScanOptions {
                views,
                robot_views,
                width,
                height,
                depth_noise,
                ..Default::default()
            };
            let scan = record_scan(&instance, &options)?;
            write_episode(&out, &scan, &WriteOptions::default())?;
            println!(
                "wrote a {}-view {width}×{height} scan of {} to {}",
                views + robot_views,
                task.name(),
                out.display()
            );
        }
        Tasks::Check {
            episodes,
            seed,
            placement,
            task,
            json,
        } => {
            let placement: Placement = placement.parse().map_err(anyhow::Error::msg)?;
            let list = match task {
                Some(name) => vec![task_named(&name)?],
                None => TaskKind::ALL.to_vec(),
            };
            let mut results = Vec::new();
            for t in list {
                let start = Instant::now();
                let r = expert_success(t, episodes, seed, placement)?;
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
        }
        Tasks::Quality {
            task,
            seed,
            views,
            width,
            height,
            depth_noise,
            out,
            json,
        } => {
            let list = tasks_named(&task)?;
            let mut reports = Vec::new();
            for t in list {
                let instance = t.instance(0, seed, Placement::InDistribution);
                let scan = record_scan(
                    &instance,
                    &ScanOptions {
                        views,
                        width,
                        height,
                        depth_noise,
                        ..Default::default()
                    },
                )?;
                let options = BuildOptions::default();
                let bar = progress(1, t.name());
                let world = build(&scan, t.name(), &options, &mut |e: BuildEvent| {
                    bar.set_length(e.total as u64);
                    bar.set_position(e.done as u64);
                })?;
                bar.finish_and_clear();
                let (report, previews) =
                    drema_tasks::quality::assess(&instance, &world, &options.policy_cameras)?;
                if let Some(dir) = &out {
                    std::fs::create_dir_all(dir)
                        .with_context(|| format!("creating {}", dir.display()))?;
                    world.save(&dir.join(t.name()).join("world"))?;
                    for (camera, a, b) in &previews {
                        write_atomically(
                            &dir.join(format!("{}_{camera}.png", t.name())),
                            &drema_tasks::quality::side_by_side(a, b).to_png(),
                        )?;
                    }
                }
                if !json {
                    println!(
                        "{} (seed {seed}, {views} views {width}×{height}, build {:.1} s)",
                        t.name(),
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
        }
        Tasks::Fidelity {
            task,
            demos,
            seed,
            random,
            json,
        } => {
            let list = tasks_named(&task)?;
            let mut reports = Vec::new();
            for t in list {
                let source = random.map_or(CandidateSource::Grid, |count| {
                    CandidateSource::Random { count }
                });
                let start = Instant::now();
                let r = drema_tasks::quality::fidelity(t, demos, seed, source)?;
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
        }
        Tasks::Pictures { out, width, height } => {
            std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
            let mut rig = CameraRig {
                width,
                height,
                ..CameraRig::default()
            };
            rig.wrist = None;
            for t in TaskKind::ALL {
                let instance = t.instance(0, 0, Placement::InDistribution);
                let mut scene = instance.build_scene()?;
                let view = SceneView::of(&instance);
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
        }
    }
    Ok(())
}

/// A colour for a depth in [lo, hi]: near is yellow, far is dark blue; no depth is black.
fn depth_color(d: f32, lo: f32, hi: f32) -> [u8; 3] {
    if d <= 0.0 {
        return [0, 0, 0];
    }
    let t = ((d - lo) / (hi - lo).max(1e-6)).clamp(0.0, 1.0);
    let lerp = |a: f32, b: f32| (a + (b - a) * t) as u8;
    [lerp(250.0, 20.0), lerp(230.0, 30.0), lerp(60.0, 120.0)]
}

fn label_color(l: u16) -> [u8; 3] {
    if l == 0 {
        return [0, 0, 0];
    }
    let h = (l as u32).wrapping_mul(2_654_435_761);
    [
        (h >> 24) as u8 | 64,
        (h >> 16) as u8 | 64,
        (h >> 8) as u8 | 64,
    ]
}

fn render_ply(
    file: &Path,
    out: &Path,
    views: usize,
    eye: Option<Vec<f64>>,
    target: Option<Vec<f64>>,
    (width, height, fov, supersample): (u32, u32, f64, u32),
    backend: drema_splat::render::Backend,
) -> anyhow::Result<()> {
    use drema_core::camera::{CameraFrame, PinholeIntrinsics};
    use drema_core::image::RgbImage;
    use drema_tasks::record::look_at;
    use nalgebra::{Point3, Vector3};
    for (name, v) in [("--eye", &eye), ("--target", &target)] {
        if let Some(v) = v {
            anyhow::ensure!(
                v.len() == 3,
                "{name} takes x,y,z (three numbers), got {}",
                v.len()
            );
        }
    }
    let cloud = drema_splat::ply::read_ply(file)?;
    anyhow::ensure!(!cloud.is_empty(), "{}: the cloud is empty", file.display());
    anyhow::ensure!(
        width > 0 && height > 0 && width <= 4096 && height <= 4096,
        "image size {width}×{height} is outside 1…4096"
    );
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let n = cloud.len() as f64;
    let centre = cloud.means.iter().fold(Vector3::zeros(), |acc, m| {
        acc + Vector3::new(m[0] as f64, m[1] as f64, m[2] as f64) / n
    });
    let radius = cloud
        .means
        .iter()
        .map(|m| (Vector3::new(m[0] as f64, m[1] as f64, m[2] as f64) - centre).norm())
        .fold(0.0f64, f64::max)
        .max(1e-3);
    let target = target.map_or(Point3::from(centre), |t| Point3::new(t[0], t[1], t[2]));
    let eyes: Vec<Point3<f64>> = match eye {
        Some(e) => vec![Point3::new(e[0], e[1], e[2])],
        None => (0..views.max(1))
            .map(|i| {
                let a = i as f64 / views.max(1) as f64 * std::f64::consts::TAU;
                target + Vector3::new(a.cos(), a.sin(), 0.6) * (2.5 * radius)
            })
            .collect(),
    };
    let cameras: Vec<CameraFrame> = eyes
        .iter()
        .map(|e| {
            let up = if (target - e).normalize().cross(&Vector3::z()).norm() < 1e-6 {
                Vector3::x()
            } else {
                Vector3::z()
            };
            CameraFrame {
                name: "render".into(),
                t_world_camera: look_at(*e, target, up),
                intrinsics: PinholeIntrinsics::from_vertical_fov(fov.to_radians(), width, height),
                width,
                height,
            }
        })
        .collect();
    let options = drema_splat::render::RenderOptions {
        supersample,
        ..Default::default()
    };
    let (renderer, reason) = drema_splat::render::open(backend)?;
    if let Some(reason) = reason {
        eprintln!("note: {reason}");
    }
    let outputs = renderer.render(&cloud, &cameras, &options)?;
    for (i, o) in outputs.iter().enumerate() {
        let (rgb, depth, labels) = o.to_images();
        let valid: Vec<f32> = depth.data().iter().copied().filter(|d| *d > 0.0).collect();
        let (lo, hi) = valid
            .iter()
            .fold((f32::MAX, 0.0f32), |(lo, hi), d| (lo.min(*d), hi.max(*d)));
        let depth_png = RgbImage::new(
            width,
            height,
            depth
                .data()
                .iter()
                .flat_map(|d| depth_color(*d, lo, hi))
                .collect(),
        )?;
        let label_png = RgbImage::new(
            width,
            height,
            labels.data().iter().flat_map(|l| label_color(*l)).collect(),
        )?;
        write_atomically(&out.join(format!("view_{i:03}_color.png")), &rgb.to_png())?;
        write_atomically(
            &out.join(format!("view_{i:03}_depth.png")),
            &depth_png.to_png(),
        )?;
        write_atomically(
            &out.join(format!("view_{i:03}_labels.png")),
            &label_png.to_png(),
        )?;
    }
    println!(
        "rendered {} view(s) of {} Gaussians to {}",
        outputs.len(),
        cloud.len(),
        out.display()
    );
    Ok(())
}

fn sample(out: &Path) -> anyhow::Result<()> {
    let start = Instant::now();
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let instance = TaskKind::SlideBlock.instance(0, 0, Placement::InDistribution);
    let scan = record_scan(&instance, &ScanOptions::default())?;
    let scan_path = out.join("scan.mcap");
    write_episode(&scan_path, &scan, &WriteOptions::default())?;
    let written = record_demos(
        TaskKind::SlideBlock,
        1,
        0,
        Placement::InDistribution,
        128,
        &out.join("demos"),
    )?;
    anyhow::ensure!(
        written == 1,
        "the slide_block expert failed on the sample scene"
    );
    println!(
        "wrote {} and {} in {:.1} s",
        scan_path.display(),
        out.join("demos/slide_block_000000.mcap").display(),
        start.elapsed().as_secs_f64()
    );
    Ok(())
}

fn bench_sim(runs: usize, json: bool) -> anyhow::Result<()> {
    if cfg!(debug_assertions) {
        eprintln!(
            "warning: this is a debug build; benchmark a release build (cargo run --release)"
        );
    }
    let b = drema_sim::bench::run_pick_and_place(runs)?;
    if json {
        println!("{}", serde_json::to_string_pretty(&b)?);
    } else {
        println!("{b}");
    }
    Ok(())
}

fn render(s: &EpisodeSummary) -> String {
    use std::fmt::Write;
    let mut out = String::new();
    let m = &s.metadata;
    let _ = writeln!(
        out,
        "{}{}",
        s.path,
        if m.kind == drema_core::episode::EpisodeKind::Scan {
            "  (scan)"
        } else {
            ""
        }
    );
    let _ = writeln!(
        out,
        "  task         {} (variation {}): {:?}",
        m.task, m.variation, m.instruction
    );
    let _ = writeln!(
        out,
        "  format       {} (written by drema {})",
        m.format_version,
        if m.drema_version.is_empty() {
            "?"
        } else {
            &m.drema_version
        }
    );
    let _ = writeln!(
        out,
        "  duration     {:.3} s, {} steps",
        s.duration_s, s.steps
    );
    if let Some(source) = &m.source_demo {
        let _ = writeln!(out, "  source demo  {source}");
    }
    if let Some(t) = &m.transform {
        let _ = writeln!(
            out,
            "  transform    {}",
            serde_json::to_string(t).unwrap_or_default()
        );
    }
    if let Some(e) = m.verification_error {
        let _ = writeln!(out, "  verified     max object error {:.4} m", e);
    }
    let _ = writeln!(out, "  objects      {}", s.objects.join(", "));
    let _ = writeln!(
        out,
        "  robot URDF   {}",
        if s.robot_urdf { "attached" } else { "none" }
    );
    let _ = writeln!(out, "topics ({}):", s.topics.len());
    for t in &s.topics {
        let _ = writeln!(
            out,
            "  {:<32} {:<26} {:>6} msgs",
            t.topic, t.schema, t.messages
        );
    }
    let _ = writeln!(out, "cameras ({}):", s.cameras.len());
    for c in &s.cameras {
        let streams: Vec<&str> = [(c.rgb, "rgb"), (c.depth, "depth"), (c.mask, "mask")]
            .iter()
            .filter(|(on, _)| *on)
            .map(|(_, n)| *n)
            .collect();
        let [fx, fy, cx, cy] = c.fx_fy_cx_cy;
        let _ = writeln!(
            out,
            "  {:<16} {}×{}  fx {fx:.1} fy {fy:.1} cx {cx:.1} cy {cy:.1}  {} obs  [{}]",
            c.name,
            c.width,
            c.height,
            c.observations,
            streams.join(", ")
        );
    }
    let _ = writeln!(out, "keyframes ({}):", s.keyframes.len());
    for k in &s.keyframes {
        let [x, y, z] = k.ee_pose.position;
        let _ = writeln!(
            out,
            "  #{:<3} t={:>7.3} s  tcp ({x:+.3}, {y:+.3}, {z:+.3}) m  gripper {}{}",
            k.index,
            k.time_s,
            if k.gripper_open { "open" } else { "closed" },
            if k.ignore_collisions {
                "  (ignore collisions)"
            } else {
                ""
            }
        );
    }
    out
}

/// The policy cameras of an episode: the first observation of each camera.
fn policy_cameras(path: &Path) -> anyhow::Result<Vec<drema_core::camera::CameraFrame>> {
    let reader = EpisodeReader::open(path)?;
    let mut out = Vec::new();
    for name in reader.camera_names() {
        if let Some(o) = reader.read_camera(&name)?.into_iter().next() {
            out.push(o.camera);
        }
    }
    anyhow::ensure!(
        !out.is_empty(),
        "{}: the episode has no cameras",
        path.display()
    );
    Ok(out)
}

fn build_world(scan: &Path, out: &Path, options: &BuildOptions, json: bool) -> anyhow::Result<()> {
    let episode = EpisodeReader::open(scan)?.read_episode()?;
    let bar = ProgressBar::new(1);
    bar.set_style(
        ProgressStyle::with_template("{prefix:>12} [{bar:30}] {pos}/{len} {msg}")
            .expect("a valid template")
            .progress_chars("=> "),
    );
    let source = scan.display().to_string();
    let world = build(&episode, &source, options, &mut |e: BuildEvent| {
        bar.set_prefix(format!("{:?}", e.stage).to_lowercase());
        bar.set_length(e.total as u64);
        bar.set_position(e.done as u64);
        bar.set_message(e.message);
    })?;
    bar.finish_and_clear();
    world.save(out)?;
    if json {
        println!("{}", serde_json::to_string_pretty(&world.manifest)?);
    } else {
        print!("{}", world_summary(out, &world));
        println!(
            "wrote {} in {:.1} s",
            out.display(),
            world.manifest.build.seconds
        );
    }
    Ok(())
}

fn world_summary(dir: &Path, world: &WorldModel) -> String {
    use std::fmt::Write;
    let m = &world.manifest;
    let mut s = String::new();
    let _ = writeln!(s, "world      {}", dir.display());
    let _ = writeln!(
        s,
        "source     {} (task {}, {} views, objects from {})",
        m.source.scan,
        m.source.task,
        m.build.views,
        if m.source.splats.is_some() {
            "trained splats split by mask voting"
        } else if m.build.from_masks {
            "instance masks"
        } else {
            "clustering"
        }
    );
    let p = m.table.plane;
    let _ = writeln!(
        s,
        "table      plane {:.3}x {:+.3}y {:+.3}z {:+.4} = 0, {}-gon outline, {:.0} % inliers",
        p[0],
        p[1],
        p[2],
        p[3],
        m.table.hull.len(),
        m.table.inlier_fraction * 100.0
    );
    let _ = writeln!(s, "objects    {}", world.objects.len());
    for o in &world.objects {
        let t = o.pose.translation.vector;
        let _ = writeln!(
            s,
            "  {:>2} {:<16} at ({:.3}, {:.3}, {:.3}) m  {:7.1} cm³  {:6.3} kg  {:>6} Gaussians  {:>5} triangles  {} collider parts{}",
            o.record.label,
            o.record.name,
            t.x,
            t.y,
            t.z,
            o.record.volume * 1e6,
            o.record.mass,
            o.gaussians.len(),
            o.mesh.triangles.len(),
            o.collider.len(),
            match (o.record.fixed, o.record.collidable) {
                (_, false) => ", flat marker (fixed, no contacts)",
                (true, true) => ", fixed",
                _ => "",
            }
        );
    }
    let _ = writeln!(s, "background {} Gaussians", world.background.len());
    if let Some(r) = &world.robot {
        let _ = writeln!(
            s,
            "robot      {} Gaussians on {} links",
            r.gaussians.len(),
            r.record.links.len()
        );
    } else {
        let _ = writeln!(s, "robot      none");
    }
    for c in &m.coverage {
        let _ = writeln!(
            s,
            "coverage   {:<16} {:5.1} %",
            c.camera,
            c.fraction * 100.0
        );
    }
    for w in &m.build.warnings {
        let _ = writeln!(s, "warning    {w}");
    }
    s
}

/// The demo files of `path`: the file itself, or a folder's `*.mcap` files in name order.
fn demo_files(path: &Path) -> anyhow::Result<Vec<PathBuf>> {
    if path.is_file() {
        return Ok(vec![path.to_path_buf()]);
    }
    let mut files: Vec<PathBuf> = std::fs::read_dir(path)
        .with_context(|| format!("reading {}", path.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "mcap"))
        .collect();
    files.sort();
    anyhow::ensure!(
        !files.is_empty(),
        "{}: no .mcap demos there",
        path.display()
    );
    Ok(files)
}

fn generate_command(
    world: Option<PathBuf>,
    demos: Option<PathBuf>,
    out: Option<PathBuf>,
    options: &GenerateOptions,
) -> anyhow::Result<()> {
    let started = Instant::now();
    let (world_dir, demos_path, out) = match (world, demos) {
        (Some(w), Some(d)) => (w, d, out.unwrap_or_else(|| PathBuf::from("dataset"))),
        (None, None) => {
            // The whole path on the built-in sample.
            let root = out.unwrap_or_else(|| PathBuf::from("drema-out"));
            let sample_dir = root.join("sample");
            if !sample_dir.join("scan.mcap").is_file() {
                sample(&sample_dir)?;
            }
            let world_dir = root.join("world");
            if !world_dir.join("world.json").is_file() {
                build_world(
                    &sample_dir.join("scan.mcap"),
                    &world_dir,
                    &BuildOptions::default(),
                    false,
                )?;
            }
            (world_dir, sample_dir.join("demos"), root.join("dataset"))
        }
        _ => {
            anyhow::bail!("give both --world and --demos, or neither to run on the built-in sample")
        }
    };
    let world = WorldModel::load(&world_dir)?;
    let mut contexts = Vec::new();
    for file in demo_files(&demos_path)? {
        let episode = EpisodeReader::open(&file)?.read_episode()?;
        let name = file.file_name().map_or_else(
            || file.display().to_string(),
            |n| n.to_string_lossy().into_owned(),
        );
        contexts.push(prepare_demo(&world, &name, episode, options)?);
    }
    let bar = ProgressBar::new(1);
    bar.set_style(
        ProgressStyle::with_template("{prefix:>10} [{bar:30}] {pos}/{len} {msg} {elapsed}")
            .expect("a valid template")
            .progress_chars("=> "),
    );
    bar.set_prefix("imagining");
    let on_event = |e: GenerateEvent| {
        bar.set_length(e.total as u64);
        bar.set_position(e.done as u64);
        bar.set_message(format!("{} accepted", e.accepted));
    };
    let manifest = generate(
        &world,
        &world_dir.display().to_string(),
        &contexts,
        options,
        &out,
        &on_event,
    )?;
    bar.finish_and_clear();
    drema_sim::report::write_report(&manifest, &out)?;
    let accepted = manifest.candidates.iter().filter(|r| r.accepted).count();
    println!(
        "{accepted} of {} candidates accepted ({} demo(s)) in {:.1} s",
        manifest.candidates.len(),
        contexts.len(),
        started.elapsed().as_secs_f64()
    );
    for (kind, (n, a)) in &manifest.acceptance {
        println!("  {kind:<22} {a:>4} of {n:<4}");
    }
    println!("world     {}", world_dir.display());
    println!("demos     {}", demos_path.display());
    println!("episodes  {}", out.join("episodes").display());
    println!("dataset   {}", out.join("dataset.json").display());
    println!("report    {}", out.join("report.md").display());
    Ok(())
}
