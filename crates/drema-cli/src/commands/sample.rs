//! `drema-cli sample`: the built-in sample (a slide_block scan and one demo).

use std::path::Path;
use std::time::Instant;

use anyhow::Context;
use drema_core::format::{WriteOptions, write_episode};
use drema_tasks::record::{ScanOptions, record_scan};
use drema_tasks::tasks::{Placement, TaskKind};

use super::tasks::*;

/// `drema-cli sample`: the sample's scan and slide_block demo into `out`.
pub(crate) fn sample(out: &Path) -> anyhow::Result<()> {
    let start = Instant::now();
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let instance = TaskKind::SlideBlock.instance(0, 0, Placement::InDistribution);
    let scan = record_scan(&instance, &ScanOptions::default())?;
    let scan_path = out.join("scan.mcap");
    write_episode(&scan_path, &scan, &WriteOptions::default())?;
    let written = record_demos(
        TaskKind::SlideBlock,
        1,
        0,
        Placement::InDistribution,
        &drema_tasks::record::RecordOptions::default(),
        &out.join("demos"),
        &drema_tasks::tasks::TaskRobot::panda(),
    )?;
    anyhow::ensure!(
        written == 1,
        "the slide_block expert failed on the sample scene"
    );
    println!(
        "wrote {} and {} in {:.1} s",
        scan_path.display(),
        out.join("demos/slide_block_000000.mcap").display(),
        start.elapsed().as_secs_f64()
    );
    Ok(())
}
