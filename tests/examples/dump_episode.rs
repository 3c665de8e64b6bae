//! Reads an episode with drema and prints every value it decoded as JSON, for the Python interop
//! tests: `cargo run -p drema-e2e --example dump_episode -- FILE.mcap`.

use drema_core::format::EpisodeReader;
use drema_e2e::EpisodeDump;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let path = std::env::args_os()
        .nth(1)
        .ok_or("usage: dump_episode FILE.mcap")?;
    let episode = EpisodeReader::open(&path)?.read_episode()?;
    println!("{}", serde_json::to_string(&EpisodeDump::of(&episode))?);
    Ok(())
}
