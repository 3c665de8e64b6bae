//! `drema-cli inspect` on real files: a good episode prints its content, bad files exit 2 with a
//! message naming the file and the problem.

#![allow(clippy::unwrap_used)] // a failed unwrap is a failed test

mod common;

use common::{cli, run_ok};

use drema_core::format::{WriteOptions, write_episode};

#[test]
fn inspect_prints_topics_cameras_keyframes_task_and_duration() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("demo.mcap");
    write_episode(
        &path,
        &drema_e2e::reference_episode(),
        &WriteOptions::default(),
    )
    .unwrap();
    let out = run_ok(cli().arg("inspect").arg(&path));
    let text = String::from_utf8(out.stdout).unwrap();
    for needle in [
        "format_reference",
        "put the red block on the target",
        "duration     2.625 s, 8 steps",
        "/camera/front/image",
        "foxglove.RawImage",
        "/drema/keyframe",
        "front            32×24",
        "wrist            24×16",
        "keyframes (4):",
        "gripper closed  (ignore collisions)",
    ] {
        assert!(text.contains(needle), "{needle:?} not in\n{text}");
    }
    let out = cli()
        .args(["inspect", "--json"])
        .arg(&path)
        .output()
        .unwrap();
    let json: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(json["task"], "format_reference");
    assert_eq!(json["keyframes"].as_array().unwrap().len(), 4);
    assert_eq!(json["cameras"][1]["distortion"]["model"], "plumb_bob");
    assert!((json["duration_s"].as_f64().unwrap() - 2.625).abs() < 1e-9);
}

#[test]
fn inspect_fails_cleanly_on_bad_files() {
    let dir = tempfile::tempdir().unwrap();
    let good = dir.path().join("demo.mcap");
    write_episode(
        &good,
        &drema_e2e::reference_episode(),
        &WriteOptions::default(),
    )
    .unwrap();
    let bytes = std::fs::read(&good).unwrap();
    let truncated = dir.path().join("truncated.mcap");
    std::fs::write(&truncated, &bytes[..bytes.len() / 2]).unwrap();
    let text = dir.path().join("notes.mcap");
    std::fs::write(&text, "hello").unwrap();
    let missing = dir.path().join("missing.mcap");
    for (path, problem) in [
        (&truncated, "not a readable MCAP file"),
        (&text, "not a readable MCAP file"),
        (&missing, "No such file"),
    ] {
        let out = cli().arg("inspect").arg(path).output().unwrap();
        assert_eq!(out.status.code(), Some(2));
        let err = String::from_utf8(out.stderr).unwrap();
        let name = path.file_name().unwrap().to_str().unwrap();
        assert!(
            err.starts_with("error: ") && err.contains(name) && err.contains(problem),
            "{err}"
        );
        assert!(!err.contains("panicked"), "{err}");
    }
}

#[test]
fn bench_sim_runs_and_reports_json() {
    let out = run_ok(cli().args(["bench", "sim", "--runs", "1", "--json"]));
    let json: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(json["waypoints_per_run"], 6);
    assert_eq!(json["all_reached"], true);
    assert!(json["median_waypoint_s"].as_f64().unwrap() > 0.0);
    assert!(json["place_error_m"].as_f64().unwrap() < 0.015);
}

#[test]
fn a_reader_that_goes_away_ends_the_output_without_a_panic() {
    // `drema-cli inspect … | head -0`: the pipe's reader is gone before the first line.
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("demo.mcap");
    write_episode(
        &path,
        &drema_e2e::reference_episode(),
        &WriteOptions::default(),
    )
    .unwrap();
    let mut child = cli()
        .arg("inspect")
        .arg(&path)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    drop(child.stdout.take());
    let out = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!stderr.contains("panicked"), "{stderr}");
    // 141 = 128 + SIGPIPE, as a shell reports a program the signal ended (0 only if the whole
    // summary had been written before the pipe closed).
    assert!(
        matches!(out.status.code(), Some(141) | Some(0)),
        "{:?}: {stderr}",
        out.status
    );
}
