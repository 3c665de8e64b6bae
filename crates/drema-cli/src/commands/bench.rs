//! `drema-cli bench …`: drema's speed on this machine (simulation, generate, renderer).

use crate::report::*;

/// `bench sim`: the pick-and-place simulation benchmark.
pub(crate) fn sim(runs: usize, json: bool, robot: &RobotArgs) -> anyhow::Result<()> {
    warn_if_debug_build();
    let robot = robot.task_robot()?;
    let b = drema_sim::bench::run_pick_and_place(&robot.model, runs)?;
    if json {
        println!("{}", serde_json::to_string_pretty(&b)?);
    } else {
        println!("{b}");
    }
    Ok(())
}

/// `bench generate`: the generate pipeline on the built-in sample, in a scratch folder.
pub(crate) fn generate(candidates: Option<usize>, json: bool) -> anyhow::Result<()> {
    warn_if_debug_build();
    let dir = tempfile::tempdir()?;
    let b = drema_tasks::bench::run_generate(candidates, dir.path())?;
    if json {
        println!("{}", serde_json::to_string_pretty(&b)?);
    } else {
        println!("{b}");
    }
    Ok(())
}

/// `bench render`: whole calls of a renderer, or (`stages`) the CPU renderer's stages.
pub(crate) fn render(
    gaussians: usize,
    size: u32,
    supersample: u32,
    runs: usize,
    backend: drema_splat::render::Backend,
    stages: bool,
) -> anyhow::Result<()> {
    warn_if_debug_build();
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
        drema_splat::bench::run_with(renderer.as_ref(), gaussians, size, supersample, runs)?
    );
    Ok(())
}

/// `bench optimize`: the differentiable rasteriser and whole optimisation iterations.
pub(crate) fn optimize(
    gaussians: usize,
    size: u32,
    iterations: usize,
    backend: drema_splat::render::Backend,
    json: bool,
) -> anyhow::Result<()> {
    warn_if_debug_build();
    let b = drema_splat::bench::optimize(gaussians, size, iterations, backend)?;
    if json {
        println!("{}", serde_json::to_string_pretty(&b)?);
    } else {
        println!("{b}");
    }
    Ok(())
}
