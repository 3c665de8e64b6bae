//! `drema-cli robot`: a robot appearance asset from a scan that saw the robot well.

use std::path::PathBuf;

use drema_core::format::EpisodeReader;
use drema_sim::build::{BuildOptions, robot_appearance};

/// The arguments of `drema-cli robot` (see its `--help`).
#[derive(clap::Args)]
pub(crate) struct Request {
    /// The scan (an episode MCAP with RGB-D views, camera poses and the robot's joint state;
    /// its URDF and robot.toml attachments describe the robot; without a URDF, the bundled
    /// Panda when the joint names are the Panda's).
    pub(crate) scan: PathBuf,
    /// Output asset (a 3DGS PLY in link frames; written atomically).
    #[arg(short, long)]
    pub(crate) out: PathBuf,
    /// Fusion voxel of the robot's Gaussians, metres.
    #[arg(long, default_value_t = 0.004)]
    pub(crate) voxel: f64,
    #[command(flatten)]
    pub(crate) packages: crate::report::PackagePaths,
}

/// `drema-cli robot`: the asset, and each link's coverage.
pub(crate) fn run(request: Request) -> anyhow::Result<()> {
    anyhow::ensure!(
        request.voxel.is_finite() && request.voxel >= 0.001,
        "--voxel must be at least 0.001 m"
    );
    let scan = EpisodeReader::open(&request.scan)?.read_episode()?;
    let options = BuildOptions {
        robot_voxel: request.voxel,
        package_paths: request.packages.package_paths.clone(),
        ..BuildOptions::default()
    };
    let source = request.scan.display().to_string();
    let (asset, coverage, warnings) = robot_appearance(&scan, &source, &options)?;
    asset.save(&request.out)?;
    println!(
        "robot {}: {} Gaussians on {} links",
        asset.robot,
        asset.gaussians.len(),
        asset.links.len()
    );
    for c in &coverage {
        println!(
            "  {:<18} {:5.1} % seen  {:>6} from the scan  {:>6} from the URDF",
            c.link,
            c.seen_fraction * 100.0,
            c.seen_gaussians,
            c.urdf_gaussians
        );
    }
    for w in &warnings {
        println!("warning: {w}");
    }
    println!("wrote {}", request.out.display());
    Ok(())
}
