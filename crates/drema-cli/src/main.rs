//! drema-cli: the `drema-cli` binary — subcommands, human-readable reports, exit codes. Logic
//! that Python also needs lives in the library crates; this file only parses flags and prints.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};
use drema_core::format::{EpisodeReader, EpisodeSummary};

/// drema turns a few robot demonstrations into many verified new ones.
#[derive(Parser)]
#[command(name = "drema-cli", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Validate an episode MCAP file and print its task, topics, cameras, keyframes and duration.
    ///
    /// The whole file is decoded, so a zero exit status means the file is a valid drema
    /// episode. On a bad file the message names the file and the problem, and the exit status
    /// is 2.
    Inspect {
        /// The episode (`.mcap`) to inspect.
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
}

fn main() -> ExitCode {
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
        Command::Schema => {
            for (name, schema) in drema_core::format::record_schemas() {
                println!("// {name}\n{}\n", String::from_utf8_lossy(&schema));
            }
            ExitCode::SUCCESS
        }
    }
}

fn inspect(file: &PathBuf, json: bool) -> anyhow::Result<()> {
    let reader = EpisodeReader::open(file)?;
    let summary = EpisodeSummary::of(&reader)?;
    if json {
        println!("{}", serde_json::to_string_pretty(&summary)?);
    } else {
        print!("{}", render(&summary));
    }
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
        println!(
            "pick-and-place, 5 cubes on a table, {} runs × {} waypoints",
            b.runs, b.waypoints_per_run
        );
        println!(
            "  median per waypoint    {:.2} ms (min {:.2}, max {:.2})",
            b.median_waypoint_s * 1e3,
            b.min_waypoint_s * 1e3,
            b.max_waypoint_s * 1e3
        );
        println!(
            "  median steps/waypoint  {:.0}",
            b.median_steps_per_waypoint
        );
        println!(
            "  median per step        {:.1} µs (physics, IK, recording)",
            b.median_step_us
        );
        println!(
            "  all keyframes reached  {}; cube placed within {:.1} mm",
            b.all_reached,
            b.place_error_m * 1e3
        );
    }
    Ok(())
}

fn render(s: &EpisodeSummary) -> String {
    use std::fmt::Write;
    let mut out = String::new();
    let m = &s.metadata;
    let _ = writeln!(out, "{}", s.path);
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
