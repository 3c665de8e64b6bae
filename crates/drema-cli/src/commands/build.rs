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
pub(crate) struct Request {
    pub(crate) scan: PathBuf,
    pub(crate) out: PathBuf,
    pub(crate) splats: Option<PathBuf>,
    pub(crate) cameras: Option<PathBuf>,
    pub(crate) no_masks: bool,
    pub(crate) density: f64,
    pub(crate) fixed: Vec<String>,
    pub(crate) voxel: f64,
    pub(crate) seed: u64,
    pub(crate) json: bool,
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
        fixed,
        voxel,
        seed,
        json,
    } = request;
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
}
