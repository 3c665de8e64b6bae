//! `drema-cli generate`: demos × transforms imagined in a world model → a dataset.

use std::path::PathBuf;

use std::path::Path;
use std::time::Instant;

use anyhow::Context;
use drema_core::format::EpisodeReader;
use drema_sim::build::BuildOptions;
use drema_sim::imagine::{CandidateSource, GenerateEvent, GenerateOptions, generate, prepare_demo};
use drema_sim::world::WorldModel;

use super::build::*;
use super::sample::*;
use crate::report::*;

/// The demo files of `path`: the file itself, or a folder's `*.mcap` files in name order.
/// The demo at `path`, or the `*.mcap` files in the folder `path`, sorted.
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

/// Loads the world and demos (or makes the sample's), imagines, writes the dataset and report.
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
        let context = prepare_demo(&world, &name, episode, options)?;
        if let Some(why) = &context.replay_failure {
            eprintln!(
                "warning: demo {name}: its own untransformed replay fails in the world model \
                 ({why}); its candidates will mostly fail for the same reason"
            );
        }
        contexts.push(context);
    }
    let bar = counter("imagining");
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
    drema_sim::imagine::report::write_report(&manifest, &out)?;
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

/// The arguments of `drema-cli generate` (see its `--help`).
#[derive(clap::Args)]
pub(crate) struct Request {
    /// World model directory (from `drema-cli build`).
    #[arg(long)]
    pub(crate) world: Option<PathBuf>,
    /// A demo episode, or a folder of them (`*.mcap`).
    #[arg(long)]
    pub(crate) demos: Option<PathBuf>,
    /// Output dataset folder (default: dataset/, or ./drema-out with no --world/--demos).
    #[arg(long)]
    pub(crate) out: Option<PathBuf>,
    /// Options file (TOML; the fields of GenerateOptions, see docs/generate.md).
    #[arg(long)]
    pub(crate) config: Option<PathBuf>,
    /// Seeded random candidates per demo instead of the paper's grid.
    #[arg(long)]
    pub(crate) random: Option<usize>,
    /// Seed (random candidates, augmentations).
    #[arg(long)]
    pub(crate) seed: Option<u64>,
    /// Run shard i of n: --shard 0/4.
    #[arg(long)]
    pub(crate) shard: Option<String>,
    /// Skip rendering (physics and verification only).
    #[arg(long)]
    pub(crate) no_render: bool,
    /// Robust verification: accept a candidate only if it also succeeds under this many
    /// seeded perturbations of friction (×0.5–2), mass (±30 %) and initial pose (±3 mm,
    /// ±3°); the ranges are `[robust]` in the --config file.
    #[arg(long)]
    pub(crate) robust: Option<usize>,
}

/// `drema-cli generate`: the options file and flags merged into [`GenerateOptions`], then the run.
pub(crate) fn run(request: Request) -> anyhow::Result<()> {
    let Request {
        world,
        demos,
        out,
        config,
        random,
        seed,
        shard,
        no_render,
        robust,
    } = request;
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
    if let Some(k) = robust {
        options.robust.trials = k;
    }
    if let Some(text) = &shard {
        let (i, n) = text
            .split_once('/')
            .and_then(|(a, b)| Some((a.parse().ok()?, b.parse().ok()?)))
            .filter(|&(i, n): &(usize, usize)| n > 0 && i < n)
            .ok_or_else(|| anyhow::anyhow!("--shard takes i/n with i < n, got {text:?}"))?;
        options.shard = (i, n);
    }
    generate_command(world, demos, out, &options)
}
