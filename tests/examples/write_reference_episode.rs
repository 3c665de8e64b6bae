//! Writes the reference episode to `OUT.mcap` and every value it holds to `OUT.json`, for the
//! Python interop tests: `cargo run -p drema-e2e --example write_reference_episode -- OUT.mcap OUT.json`.

use std::path::PathBuf;

use drema_core::format::{WriteOptions, write_episode};
use drema_e2e::{EpisodeDump, reference_episode};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<PathBuf> = std::env::args_os().skip(1).map(PathBuf::from).collect();
    let [mcap, json] = args.as_slice() else {
        return Err("usage: write_reference_episode OUT.mcap OUT.json".into());
    };
    let episode = reference_episode();
    write_episode(mcap, &episode, &WriteOptions::default())?;
    std::fs::write(json, serde_json::to_vec(&EpisodeDump::of(&episode))?)?;
    Ok(())
}
