//! The generate benchmark behind `drema-cli bench generate`: the built-in sample's slide_block
//! scene scanned, built into a world model and its demo imagined under the paper's grid (or
//! seeded random candidates); what is measured is accepted episodes per minute and peak memory.
//! It lives with the reference suite because its scene and demo come from there.

use std::time::Instant;

use serde::Serialize;

/// What `drema-cli bench generate` measured.
#[derive(Debug, Clone, Serialize)]
pub struct GenerateBenchmark {
    /// Candidates imagined.
    pub candidates: usize,
    /// Of which accepted (and rendered and written).
    pub accepted: usize,
    /// Wall time of `generate`, seconds (world and demo prepared beforehand).
    pub seconds: f64,
    /// Accepted episodes per minute.
    pub accepted_per_minute: f64,
    /// Cameras per observation and their size, pixels.
    pub cameras: usize,
    /// See `cameras`.
    pub size: u32,
    /// Observations per accepted episode (the start and one per keyframe).
    pub observations: usize,
    /// Peak resident memory while generating, MiB (Linux `VmHWM`, reset after the build; 0
    /// where unknown).
    pub peak_rss_mib: f64,
    /// Peak resident memory of the scan and build before it, MiB.
    pub build_peak_rss_mib: f64,
    /// Gaussians in the world model.
    pub gaussians: usize,
}

impl std::fmt::Display for GenerateBenchmark {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "  {} candidates, {} accepted in {:.1} s: {:.1} accepted episodes per minute\n  \
             ({} cameras {}×{}, {} observations each, {} Gaussians); peak RSS while generating \
             {:.0} MiB (scan and build before it: {:.0} MiB)",
            self.candidates,
            self.accepted,
            self.seconds,
            self.accepted_per_minute,
            self.cameras,
            self.size,
            self.size,
            self.observations,
            self.gaussians,
            self.peak_rss_mib,
            self.build_peak_rss_mib
        )
    }
}

/// The generate benchmark: the built-in sample's slide_block scene (scan → world model) and
/// demo (4 keyframes, so 5 observations: the start and one per keyframe) with its three fixed
/// cameras at 128×128, imagined under `candidates` (`None`: the paper's 37-candidate grid, else
/// that many seeded random ones plus the original) with 4× supersampling, into `out`.
pub fn run_generate(
    candidates: Option<usize>,
    out: &std::path::Path,
) -> Result<GenerateBenchmark, drema_sim::imagine::GenerateError> {
    use crate::record::{RecordOptions, ScanOptions, record_demo, record_scan};
    use crate::tasks::{Placement, TaskKind};
    use drema_sim::imagine::{CandidateSource, GenerateOptions, generate, prepare_demo};
    let instance = TaskKind::SlideBlock.instance(0, 0, Placement::InDistribution);
    let scan = record_scan(&instance, &ScanOptions::default())?;
    let world = drema_sim::build::build(
        &scan,
        "sample scan",
        &drema_sim::build::BuildOptions::default(),
        &mut |_| {},
    )
    .map_err(|e| drema_sim::imagine::GenerateError::Demo {
        file: "sample scan".into(),
        problem: e.to_string(),
    })?;
    let mut options = RecordOptions::default();
    options.cameras.wrist = None;
    let demo = record_demo(&instance, &options)?;
    let size = options.cameras.width;
    let observations = demo.episode.keyframes.len() + 1;
    let cameras = demo.episode.observations.len();
    let generate_options = GenerateOptions {
        candidates: candidates.map_or(CandidateSource::Grid, |count| CandidateSource::Random {
            count,
        }),
        ..GenerateOptions::default()
    };
    let context = prepare_demo(
        &world,
        "slide_block_000000.mcap",
        demo.episode,
        &generate_options,
    )?;
    let gaussians = world.background.len()
        + world
            .objects
            .iter()
            .map(|o| o.gaussians.len())
            .sum::<usize>()
        + world.robot.as_ref().map_or(0, |r| r.gaussians.len());
    // Measure the generation's peak, not the scan and build before it: Linux resets VmHWM on
    // this write (ignored elsewhere).
    let build_peak = drema_sim::bench::peak_rss_mib();
    let _ = std::fs::write("/proc/self/clear_refs", "5");
    let start = Instant::now();
    let manifest = generate(
        &world,
        "sample world",
        std::slice::from_ref(&context),
        &generate_options,
        out,
        &|_| {},
    )?;
    let seconds = start.elapsed().as_secs_f64();
    let accepted = manifest.candidates.iter().filter(|r| r.accepted).count();
    Ok(GenerateBenchmark {
        candidates: manifest.candidates.len(),
        accepted,
        seconds,
        accepted_per_minute: accepted as f64 / seconds * 60.0,
        cameras,
        size,
        observations,
        peak_rss_mib: drema_sim::bench::peak_rss_mib(),
        build_peak_rss_mib: build_peak,
        gaussians,
    })
}
