//! `drema-cli tasks …` and `drema-cli sample` write real, readable files.

#![allow(clippy::unwrap_used)] // a failed unwrap is a failed test

mod common;

use common::{cli, run_ok};

use drema_core::episode::EpisodeKind;
use drema_core::format::EpisodeReader;

#[test]
fn list_names_every_task() {
    let out = cli().args(["tasks", "list"]).output().unwrap();
    assert!(out.status.success());
    let text = String::from_utf8(out.stdout).unwrap();
    for task in [
        "slide_block",
        "place_cube",
        "pick_cup",
        "stack_blocks",
        "put_in_box",
        "lid_on_jar",
    ] {
        assert!(text.contains(task), "{task} missing from\n{text}");
    }
}

#[test]
fn record_writes_demos_that_inspect_reads() {
    let dir = tempfile::tempdir().unwrap();
    run_ok(
        cli()
            .args([
                "tasks",
                "record",
                "--task",
                "slide_block",
                "--episodes",
                "2",
                "--seed",
                "4",
                "--size",
                "32",
                "--out",
            ])
            .arg(dir.path()),
    );
    for seed in [4, 5] {
        let path = dir.path().join(format!("slide_block_{seed:06}.mcap"));
        let reader = EpisodeReader::open(&path).unwrap();
        assert_eq!(
            reader.camera_names(),
            vec!["front", "left_shoulder", "right_shoulder", "wrist"]
        );
        let episode = reader.read_episode().unwrap();
        assert_eq!(episode.keyframes.len(), 4);
        assert_eq!(episode.observations["front"][0].camera.width, 32);
        let inspect = cli().arg("inspect").arg(&path).output().unwrap();
        assert!(inspect.status.success());
    }
    let bad = cli()
        .args(["tasks", "record", "--task", "juggle", "--out"])
        .arg(dir.path())
        .output()
        .unwrap();
    assert!(!bad.status.success());
    let err = String::from_utf8(bad.stderr).unwrap();
    assert!(
        err.contains("unknown task \"juggle\"") && err.contains("slide_block"),
        "{err}"
    );
}

#[test]
fn scan_and_sample_write_the_inputs_of_build() {
    let dir = tempfile::tempdir().unwrap();
    let scan = dir.path().join("scan.mcap");
    run_ok(
        cli()
            .args([
                "tasks",
                "scan",
                "--task",
                "pick_cup",
                "--views",
                "6",
                "--robot-views",
                "2",
                "--width",
                "64",
                "--height",
                "48",
                "--out",
            ])
            .arg(&scan),
    );
    let reader = EpisodeReader::open(&scan).unwrap();
    assert_eq!(reader.metadata().kind, EpisodeKind::Scan);
    assert_eq!(reader.read_camera("scan").unwrap().len(), 8);
    let too_big = cli()
        .args([
            "tasks", "scan", "--task", "pick_cup", "--width", "4000", "--out",
        ])
        .arg(&scan)
        .output()
        .unwrap();
    assert!(!too_big.status.success());

    let sample = dir.path().join("sample");
    run_ok(cli().args(["sample", "--out"]).arg(&sample));
    let scan = EpisodeReader::open(sample.join("scan.mcap")).unwrap();
    // 120 views around the table and 24 around the robot.
    assert_eq!(scan.read_camera("scan").unwrap().len(), 144);
    let demo = EpisodeReader::open(sample.join("demos/slide_block_000000.mcap")).unwrap();
    assert_eq!(demo.read_keyframes().unwrap().len(), 4);
}

#[test]
fn pictures_are_png_files() {
    let dir = tempfile::tempdir().unwrap();
    run_ok(
        cli()
            .args([
                "tasks", "pictures", "--width", "48", "--height", "32", "--out",
            ])
            .arg(dir.path()),
    );
    let png = std::fs::read(dir.path().join("lid_on_jar_goal.png")).unwrap();
    assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 12);
}
