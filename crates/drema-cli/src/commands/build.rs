//! `drema-cli build`: a scan → a world model directory, with progress and a summary.

use std::path::PathBuf;

use std::path::Path;

use drema_core::format::EpisodeReader;
use drema_sim::build::{BuildEvent, BuildOptions, build};
use indicatif::{ProgressBar, ProgressStyle};

use super::inspect::*;

/// The policy cameras of an episode: the first observation of each camera.
/// The cameras of the first observation of each camera in the episode at `path`.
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

/// Builds the world of `scan` into `out` with a progress bar and prints its summary (or, with
/// `json`, its manifest).
pub(crate) fn build_world(
    scan: &Path,
    out: &Path,
    options: &BuildOptions,
    json: bool,
) -> anyhow::Result<()> {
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

/// The arguments of `drema-cli build` (see its `--help`).
#[derive(clap::Args)]
pub(crate) struct Request {
    /// The scan (an episode MCAP with RGB-D views, camera poses, optional instance masks
    /// and the robot's joint state).
    pub(crate) scan: PathBuf,
    /// Output world directory (written atomically; an existing world there is replaced).
    #[arg(short, long)]
    pub(crate) out: PathBuf,
    /// Gaussians trained elsewhere (INRIA 3DGS or 2DGS PLY, world frame) to split into
    /// objects by multi-view mask voting instead of initialising surfels.
    #[arg(long)]
    pub(crate) splats: Option<PathBuf>,
    /// An episode whose cameras are the policy cameras to report coverage for (default: the
    /// reference rig's front, left_shoulder and right_shoulder).
    #[arg(long)]
    pub(crate) cameras: Option<PathBuf>,
    /// Ignore the scan's instance masks and find objects by clustering.
    #[arg(long)]
    pub(crate) no_masks: bool,
    /// Object density, kg/m³ (mass = density × mesh volume).
    #[arg(long, default_value_t = 700.0)]
    pub(crate) density: f64,
    /// Friction coefficient of every object and the table.
    #[arg(long, default_value_t = 0.5)]
    pub(crate) friction: f64,
    /// Per-object physical properties (TOML or JSON: a table per object name, `default` for
    /// all, with friction, density or mass, restitution, fixed; see docs/world.md).
    #[arg(long)]
    pub(crate) object_props: Option<PathBuf>,
    /// Objects (by name) that never move; repeatable.
    #[arg(long)]
    pub(crate) fixed: Vec<String>,
    /// TSDF voxel, metres.
    #[arg(long, default_value_t = 0.002)]
    pub(crate) voxel: f64,
    /// Seed of the random steps (RANSAC).
    #[arg(long, default_value_t = 0)]
    pub(crate) seed: u64,
    /// A robot appearance asset (`drema-cli robot`) to use for the robot's Gaussians instead
    /// of what this scan saw of it.
    #[arg(long)]
    pub(crate) robot_splats: Option<PathBuf>,
    /// Do not complete robot links the scan did not see from the URDF's visual geometry.
    #[arg(long)]
    pub(crate) no_robot_completion: bool,
    /// Do not complete the table where the scan never saw it (under objects, around the
    /// robot's base).
    #[arg(long)]
    pub(crate) no_table_fill: bool,
    /// Print the manifest as JSON when done.
    #[arg(long)]
    pub(crate) json: bool,
    #[command(flatten)]
    pub(crate) packages: crate::report::PackagePaths,
    #[command(flatten)]
    pub(crate) optimize: OptimizeArgs,
}

/// The photometric optimisation's flags (`build`, `tasks quality`).
#[derive(clap::Args, Debug, Clone)]
pub(crate) struct OptimizeArgs {
    /// Fit every Gaussian (means, scales, rotations, opacities, SH up to degree 3) to the
    /// scan's RGB and depth (L1 + D-SSIM, Adam, 3DGS density control): objects in their
    /// frames, the robot in its link frames at each view's joint state. Every --holdout-th
    /// view is kept out and measured before and after (see docs/splats.md).
    #[arg(long)]
    pub(crate) optimize: bool,
    /// Iterations of the optimisation (one view each).
    #[arg(long, default_value_t = 300, requires = "optimize")]
    pub(crate) iterations: usize,
    /// Keep every N-th view out of the optimisation and report the quality there (0: fit
    /// every view, report nothing).
    #[arg(long, default_value_t = 8, requires = "optimize")]
    pub(crate) holdout: usize,
    /// Fit the views at 1/N of their resolution (box-filtered): faster iterations, but a
    /// worse fit at full resolution (measured: docs/splats.md).
    #[arg(long, default_value_t = 1, requires = "optimize")]
    pub(crate) downscale: u32,
    /// Where the optimisation composites and runs its backward pass: auto (wgpu on a GPU,
    /// else the CPU), cpu, or wgpu (any adapter, lavapipe included).
    #[arg(long, default_value = "auto", requires = "optimize")]
    pub(crate) fit_backend: drema_splat::render::Backend,
}

impl OptimizeArgs {
    /// The options, or none without `--optimize`; errors name the bad flag.
    pub(crate) fn options(&self) -> anyhow::Result<Option<drema_sim::build::OptimizeOptions>> {
        if !self.optimize {
            return Ok(None);
        }
        anyhow::ensure!(
            (1..=8).contains(&self.downscale),
            "--downscale must be 1 to 8"
        );
        let mut o = drema_sim::build::OptimizeOptions {
            holdout_every: self.holdout,
            downscale: self.downscale,
            ..Default::default()
        };
        o.fit.iterations = self.iterations;
        o.fit.compositing = self.fit_backend;
        Ok(Some(o))
    }
}

/// `drema-cli build`: the flags checked and turned into [`BuildOptions`], then the build.
pub(crate) fn run(request: Request) -> anyhow::Result<()> {
    let Request {
        scan,
        out,
        splats,
        cameras,
        no_masks,
        density,
        friction,
        object_props,
        fixed,
        voxel,
        seed,
        robot_splats,
        no_robot_completion,
        no_table_fill,
        json,
        packages,
        optimize,
    } = request;
    let mut options = BuildOptions {
        use_masks: !no_masks,
        density,
        friction,
        fixed_objects: fixed,
        tsdf_voxel: voxel,
        seed,
        complete_robot: !no_robot_completion,
        fill_table: !no_table_fill,
        package_paths: packages.package_paths,
        optimize: optimize.options()?,
        ..BuildOptions::default()
    };
    anyhow::ensure!(
        friction.is_finite() && friction >= 0.0,
        "--friction must be at least 0"
    );
    if let Some(path) = &object_props {
        options.object_props = drema_sim::world::read_object_props(path)?;
    }
    if let Some(path) = &robot_splats {
        let asset = drema_sim::robot::RobotAppearance::load(path)?;
        options.robot_splats = Some((path.display().to_string(), asset));
    }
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
}
