//! drema-cli: the `drema-cli` binary. This file holds the argument tree and the dispatch; each
//! command lives in its own module under `commands/` (a command with a long flag list, such as
//! `build` or `generate`, declares those flags there as a `clap::Args` struct that it takes
//! whole), and every command's result becomes its message and exit status by one rule
//! (`report::exit_code`). Logic that Python also needs lives in the library crates: the commands
//! parse flags, draw progress and print.

mod commands;
mod report;

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};

use commands::{bench, build, generate, import, inspect, render, robot, sample, tasks};
use report::exit_code;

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
    Build(build::Request),
    /// Imagine new demonstrations: every demo under every equivariant transform, executed in
    /// the world model's physics, verified against the transformed goal (τ), rendered and
    /// written as episodes with dataset.json and a report.
    ///
    /// With no arguments it runs the whole path on the built-in sample (sample → build →
    /// generate) into ./drema-out. A run that is interrupted can be started again with the same
    /// arguments: it skips what is done and ends with the same files.
    Generate(generate::Request),
    /// Build a robot appearance asset from a scan that saw the robot well: its Gaussians in
    /// link frames (a 3DGS PLY whose header names the links), completed from the URDF's visual
    /// geometry where the scan did not see it. `build --robot-splats FILE` uses it.
    Robot(robot::Request),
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
    /// With --scan, a scan bag (a moving wrist camera or fixed cameras) → the scan episode OUT
    /// that `build` takes: frames chosen for sharpness and coverage, each with its camera pose
    /// from tf and the robot's joint state.
    Ros2 {
        /// The bag: a `.mcap` file (profile `ros2`) or a rosbag2 folder (metadata.yaml and its
        /// split `.mcap` files, read in order).
        bag: PathBuf,
        /// The mapping (TOML): cameras, joint states, TCP frame or topic, gripper, keyframes;
        /// for a scan, the cameras, joint states and the [scan] frame rule.
        #[arg(long)]
        map: PathBuf,
        /// Output folder (created); with --scan, the scan file to write.
        #[arg(short, long)]
        out: PathBuf,
        /// The bag is a scan of the scene (the input of `build`), not a demonstration.
        #[arg(long)]
        scan: bool,
        /// The robot's URDF to attach to the episode (default: the bundled Franka Panda): any
        /// arm; its `package://` meshes are found through --package-path (see below).
        #[arg(long)]
        urdf: Option<PathBuf>,
        /// The robot's description (robot.toml) to attach beside the URDF (default: the
        /// description's inferred from the URDF, with what was assumed printed; the bundled
        /// Panda's without --urdf). Its `urdf` is used when --urdf is not given.
        #[arg(long)]
        robot: Option<PathBuf>,
        /// Measure every camera's clock offset against the joint states from motion (a camera
        /// on the arm: the offset that makes consecutive depth frames agree under the tf
        /// poses) and pair its frames with it, as `stamp_offset_s = "auto"` does for one
        /// camera. Without it the offsets are measured and reported, not applied.
        #[arg(long)]
        estimate_clock_offset: bool,
        #[command(flatten)]
        packages: report::PackagePaths,
    },
}

#[derive(Subcommand)]
enum Tasks {
    /// List the tasks with their variations and an example instruction.
    List,
    /// Record expert demonstrations (keyframes, RGB-D from front, left_shoulder,
    /// right_shoulder and wrist at the start and after every keyframe, joint and object states).
    Record(tasks::RecordRequest),
    /// Record a scan of a task's initial scene: an orbiting camera's RGB-D, masks and poses,
    /// and the robot's joint state (the input of `build`).
    Scan(tasks::ScanRequest),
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
        #[command(flatten)]
        robot: report::RobotArgs,
    },
    /// Scan a task's scene, build its world model and measure it against the ground truth:
    /// object position error, mesh Chamfer distance, render PSNR and depth error at the policy
    /// cameras, build time; writes the world and side-by-side previews.
    Quality(tasks::QualityRequest),
    /// Image fidelity of imagination: scan a task's scene, build it, imagine the identity and
    /// transformed candidates of the expert's demo, and compare every imagined frame with the
    /// reality renderer's frame of the same state: PSNR, SSIM, robot- and object-mask IoU, per
    /// policy camera and transform kind.
    Images(tasks::ImagesRequest),
    /// Fidelity of imagination: record expert demos, scan and build their scenes, imagine every
    /// candidate, and replay the accepted ones in the reference scene with the objects at the
    /// transformed poses; reports the success rate per task.
    Fidelity(tasks::FidelityRequest),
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
        #[command(flatten)]
        robot: report::RobotArgs,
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
    /// Photometric optimisation: the differentiable rasteriser's forward and backward passes
    /// and whole iterations (loss and Adam included), a seeded scene fitted to five views of
    /// itself.
    Optimize {
        /// Gaussians in the scene.
        #[arg(long, default_value_t = 50_000)]
        gaussians: usize,
        /// View size, pixels.
        #[arg(long, default_value_t = 128)]
        size: u32,
        /// Iterations timed.
        #[arg(long, default_value_t = 20)]
        iterations: usize,
        /// Where it composites: cpu, wgpu (any adapter, lavapipe included) or auto (wgpu on a
        /// GPU, else the CPU).
        #[arg(long, default_value = "cpu")]
        backend: drema_splat::render::Backend,
        /// Print JSON instead of text.
        #[arg(long)]
        json: bool,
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
        // `drema-cli inspect … | head`: the reader went away. End as a program killed by
        // SIGPIPE would (status 128 + 13), without a panic message; every file output is
        // renamed into place only when complete, so nothing half-written is left.
        let message = info
            .payload()
            .downcast_ref::<String>()
            .map(String::as_str)
            .or_else(|| info.payload().downcast_ref::<&str>().copied())
            .unwrap_or("");
        if message.contains("failed printing to stdout") && message.contains("Broken pipe") {
            std::process::exit(141);
        }
        if !caught {
            default_hook(info);
        }
    }));
    exit_code(dispatch(Cli::parse().command))
}

/// Runs one command.
fn dispatch(command: Command) -> anyhow::Result<()> {
    match command {
        Command::Inspect { file, json } => inspect::inspect(&file, json),
        Command::Schema => inspect::schema(),
        Command::Bench(Bench::Sim { runs, json, robot }) => bench::sim(runs, json, &robot),
        Command::Bench(Bench::Generate { candidates, json }) => bench::generate(candidates, json),
        Command::Bench(Bench::Render {
            gaussians,
            size,
            supersample,
            runs,
            backend,
            stages,
        }) => bench::render(gaussians, size, supersample, runs, backend, stages),
        Command::Bench(Bench::Optimize {
            gaussians,
            size,
            iterations,
            backend,
            json,
        }) => bench::optimize(gaussians, size, iterations, backend, json),
        Command::Tasks(command) => match command {
            Tasks::List => tasks::list(),
            Tasks::Record(request) => tasks::record(request),
            Tasks::Scan(request) => tasks::scan(request),
            Tasks::Check {
                episodes,
                seed,
                placement,
                task,
                json,
                robot,
            } => tasks::check(episodes, seed, &placement, task, json, &robot),
            Tasks::Quality(request) => tasks::quality(request),
            Tasks::Images(request) => tasks::images(request),
            Tasks::Fidelity(request) => tasks::fidelity(request),
            Tasks::Pictures { out, width, height } => tasks::pictures(&out, width, height),
        },
        Command::Import(Import::Ros2 {
            bag,
            map,
            out,
            scan,
            urdf,
            robot,
            estimate_clock_offset,
            packages,
        }) => {
            let robot = import::ImportRobot {
                urdf,
                description: robot,
                package_paths: packages,
            };
            if scan {
                import::ros2_scan(&bag, &map, &out, &robot, estimate_clock_offset)
            } else {
                import::ros2(&bag, &map, &out, &robot, estimate_clock_offset)
            }
        }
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
        } => render::render_ply(
            &file,
            &out,
            views,
            eye,
            target,
            (width, height, fov, supersample),
            backend,
        ),
        Command::Sample { out } => sample::sample(&out),
        Command::Generate(request) => generate::run(request),
        Command::Build(request) => build::run(request),
        Command::Robot(request) => robot::run(request),
    }
}
