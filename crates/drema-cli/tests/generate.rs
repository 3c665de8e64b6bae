//! `drema-cli generate` on real files: the sample path with no inputs, a run killed with SIGKILL
//! and restarted, bad options.

mod common;

use std::path::Path;
use std::time::{Duration, Instant};

use common::{cli, run_ok};

fn tree(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).expect("dir") {
            let p = e.expect("entry").path();
            if p.is_dir() {
                stack.push(p);
            } else {
                let name = p.strip_prefix(dir).expect("inside").display().to_string();
                out.push((name, std::fs::read(&p).expect("read")));
            }
        }
    }
    out.sort();
    out
}

#[test]
fn a_killed_run_started_again_writes_what_an_uninterrupted_run_writes() {
    let dir = tempfile::tempdir().expect("tempdir");
    let scan = dir.path().join("scan.mcap");
    run_ok(
        cli()
            .args([
                "tasks",
                "scan",
                "--task",
                "slide_block",
                "--views",
                "40",
                "--robot-views",
                "12",
            ])
            .args(["--width", "200", "--height", "150", "--out"])
            .arg(&scan),
    );
    let world = dir.path().join("world");
    run_ok(cli().arg("build").arg(&scan).arg("-o").arg(&world));
    let demos = dir.path().join("demos");
    run_ok(
        cli()
            .args([
                "tasks",
                "record",
                "--task",
                "slide_block",
                "--episodes",
                "1",
                "--size",
                "48",
                "--out",
            ])
            .arg(&demos),
    );
    let config = dir.path().join("gen.toml");
    std::fs::write(
        &config,
        "supersample = 2\nseed = 7\n[candidates]\nkind = \"random\"\ncount = 5\n",
    )
    .expect("write");
    let args = |out: &Path| {
        let mut c = cli();
        c.arg("generate")
            .arg("--world")
            .arg(&world)
            .arg("--demos")
            .arg(&demos)
            .arg("--config")
            .arg(&config)
            .arg("--out")
            .arg(out);
        c
    };
    let whole = dir.path().join("whole");
    let out = run_ok(&mut args(&whole));
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("of 6 candidates accepted"), "{text}");

    let killed = dir.path().join("killed");
    let mut child = args(&killed).spawn().expect("spawn");
    let start = Instant::now();
    loop {
        let done = std::fs::read_dir(killed.join("records"))
            .map(|d| d.count())
            .unwrap_or(0);
        if done >= 2 || start.elapsed() > Duration::from_secs(300) {
            break;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    child.kill().expect("SIGKILL");
    let _ = child.wait();
    assert!(
        !killed.join("dataset.json").exists(),
        "the run was killed before it finished"
    );
    run_ok(&mut args(&killed));
    let (a, b) = (tree(&whole), tree(&killed));
    let names = |t: &[(String, Vec<u8>)]| t.iter().map(|(n, _)| n.clone()).collect::<Vec<_>>();
    assert_eq!(names(&a), names(&b));
    for ((n, x), (_, y)) in a.iter().zip(&b) {
        assert!(x == y, "{n} differs after the restart");
    }
    // The report came too.
    for f in ["report.md", "errors.png", "coverage.png", "dataset.json"] {
        assert!(whole.join(f).is_file(), "{f}");
    }
}

#[test]
fn with_no_inputs_it_runs_the_whole_path_on_the_sample() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = run_ok(
        cli()
            .current_dir(dir.path())
            .args(["generate", "--random", "1"]),
    );
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("drema-out/dataset/dataset.json"), "{text}");
    let root = dir.path().join("drema-out");
    for f in [
        "sample/scan.mcap",
        "world/world.json",
        "dataset/dataset.json",
        "dataset/report.md",
    ] {
        assert!(root.join(f).is_file(), "{f} missing");
    }
    let manifest: serde_json::Value =
        serde_json::from_slice(&std::fs::read(root.join("dataset/dataset.json")).expect("read"))
            .expect("JSON");
    assert_eq!(manifest["candidates"].as_array().map(|a| a.len()), Some(2));
}

#[test]
fn bad_generate_input_names_the_problem() {
    let dir = tempfile::tempdir().expect("tempdir");
    let config = dir.path().join("gen.toml");
    std::fs::write(&config, "supersampel = 2\n").expect("write");
    let out = cli()
        .current_dir(dir.path())
        .args(["generate", "--world", "w", "--demos", "d", "--config"])
        .arg(&config)
        .output()
        .expect("runs");
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("gen.toml") && err.contains("supersampel"),
        "{err}"
    );
    let out = cli()
        .current_dir(dir.path())
        .args(["generate", "--world", "nowhere"])
        .output()
        .expect("runs");
    assert_eq!(out.status.code(), Some(2));
    let out = cli()
        .current_dir(dir.path())
        .args(["generate", "--world", "nowhere", "--demos", "none"])
        .output()
        .expect("runs");
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("nowhere"), "{err}");
}
