//! The committed sample episode is what the writer produces today, byte for byte.

#![allow(clippy::unwrap_used)] // a failed unwrap is a failed test

use drema_core::format::{EpisodeReader, WriteOptions, write_episode};

#[test]
fn sample_demo_matches_a_fresh_write() {
    let sample = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("data/sample_demo.mcap");
    let dir = tempfile::tempdir().unwrap();
    let fresh = dir.path().join("fresh.mcap");
    write_episode(
        &fresh,
        &drema_e2e::reference_episode(),
        &WriteOptions::default(),
    )
    .unwrap();
    let (a, b) = (
        std::fs::read(&sample).unwrap(),
        std::fs::read(&fresh).unwrap(),
    );
    assert!(
        a == b,
        "tests/data/sample_demo.mcap differs from a fresh write; if the format change is intended, \
         regenerate it (see tests/data/README.md)"
    );
    assert_eq!(
        EpisodeReader::open(&sample)
            .unwrap()
            .read_episode()
            .unwrap()
            .keyframes
            .len(),
        4
    );
}
