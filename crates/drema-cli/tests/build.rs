//! `drema-cli build` and `inspect` on a world directory, on real files.

mod common;

use common::{cli, run_ok};

#[test]
fn build_writes_a_world_that_inspect_summarises() {
    let dir = tempfile::tempdir().expect("tempdir");
    let scan = dir.path().join("scan.mcap");
    run_ok(
        cli()
            .args(["tasks", "scan", "--task", "place_cube", "--views", "40"])
            .args(["--width", "200", "--height", "150", "--out"])
            .arg(&scan),
    );
    let world = dir.path().join("world");
    let out = run_ok(cli().arg("build").arg(&scan).arg("-o").arg(&world));
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        text.contains("red_cube") && text.contains("coverage"),
        "{text}"
    );
    for f in [
        "world.json",
        "background.ply",
        "robot/robot.urdf",
        "robot/gaussians.ply",
    ] {
        assert!(world.join(f).is_file(), "{f} missing");
    }
    for f in ["red_cube.ply", "red_cube.obj", "red_cube.collider.obj"] {
        assert!(world.join("objects").join(f).is_file(), "{f} missing");
    }
    let out = run_ok(cli().arg("inspect").arg(&world));
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("objects    4"), "{text}");
    assert!(
        text.contains("target_spot") && text.contains("flat marker"),
        "{text}"
    );
    let out = run_ok(cli().arg("inspect").arg("--json").arg(&world));
    let manifest: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON");
    assert_eq!(manifest["format"], "drema.world");
    assert_eq!(manifest["objects"].as_array().map(|a| a.len()), Some(4));
}

#[test]
fn bad_input_to_build_names_the_file() {
    let dir = tempfile::tempdir().expect("tempdir");
    let missing = dir.path().join("nope.mcap");
    let out = cli()
        .arg("build")
        .arg(&missing)
        .arg("-o")
        .arg(dir.path().join("w"))
        .output()
        .expect("runs");
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("nope.mcap"), "{err}");
    assert!(
        !dir.path().join("w").exists(),
        "nothing is written on failure"
    );

    // A demonstration is not a scan.
    let demo = dir.path().join("demos");
    run_ok(
        cli()
            .args([
                "tasks",
                "record",
                "--task",
                "slide_block",
                "--episodes",
                "1",
                "--out",
            ])
            .arg(&demo),
    );
    let file = demo.join("slide_block_000000.mcap");
    let out = cli()
        .arg("build")
        .arg(&file)
        .arg("-o")
        .arg(dir.path().join("w"))
        .output()
        .expect("runs");
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("slide_block_000000.mcap") && err.contains("not a scan"),
        "{err}"
    );

    // A world directory with a broken manifest.
    let broken = dir.path().join("broken");
    std::fs::create_dir_all(&broken).expect("mkdir");
    std::fs::write(broken.join("world.json"), "{\"format\": \"drema.world\"}").expect("write");
    let out = cli().arg("inspect").arg(&broken).output().expect("runs");
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("world.json"), "{err}");
}
