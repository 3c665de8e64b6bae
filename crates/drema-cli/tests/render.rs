//! `drema-cli render` turns a Gaussian PLY into PNG files a person can look at.

#![allow(clippy::unwrap_used)] // a failed unwrap is a failed test

mod common;

use common::{cli, run_ok};

use drema_splat::cloud::{GaussianCloud, SplatKind};
use drema_splat::ply::write_ply;

#[test]
fn render_writes_colour_depth_and_label_pngs() {
    let dir = tempfile::tempdir().unwrap();
    let ply = dir.path().join("blob.ply");
    let mut cloud = GaussianCloud::new(SplatKind::Gaussian3d, 0);
    for i in 0..50 {
        let a = i as f32 * 0.4;
        cloud.push(
            [0.1 * a.cos(), 0.1 * a.sin(), 0.02 * i as f32],
            [-3.5; 3],
            [0.0, 0.0, 0.0, 1.0],
            3.0,
            &[[0.5, -0.5, 0.0]],
            Some(1 + (i % 3) as u16),
        );
    }
    write_ply(&ply, &cloud).unwrap();
    let out = dir.path().join("views");
    run_ok(
        cli()
            .args(["render"])
            .arg(&ply)
            .args(["--out"])
            .arg(&out)
            .args([
                "--eye",
                "0.8,0,0.6",
                "--width",
                "64",
                "--height",
                "48",
                "--supersample",
                "2",
            ]),
    );
    for kind in ["color", "depth", "labels"] {
        let png = std::fs::read(out.join(format!("view_000_{kind}.png"))).unwrap();
        assert_eq!(&png[..4], b"\x89PNG");
    }
    std::fs::write(
        &ply,
        b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nend_header\n1\n",
    )
    .unwrap();
    let bad = cli()
        .arg("render")
        .arg(&ply)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(!bad.status.success());
    let err = String::from_utf8(bad.stderr).unwrap();
    assert!(
        err.contains("blob.ply") && err.contains("no `y` property"),
        "{err}"
    );
}

#[test]
fn bench_render_times_whole_calls_or_each_stage() {
    let small = ["--gaussians", "2000", "--size", "32", "--runs", "1"];
    let out = run_ok(cli().args(["bench", "render"]).args(small));
    let text = String::from_utf8(out.stdout).unwrap();
    assert!(text.contains("2000 Gaussians, 5 views 32×32"), "{text}");
    assert!(text.contains("ms (median of 1; cpu"), "{text}");

    let out = run_ok(cli().args(["bench", "render", "--stages"]).args(small));
    let text = String::from_utf8(out.stdout).unwrap();
    let ms = |name: &str| -> f64 {
        let line = text.lines().find(|l| l.trim_start().starts_with(name));
        let line = line.unwrap_or_else(|| panic!("no {name} line in {text}"));
        line.split_whitespace()
            .rev()
            .nth(1)
            .unwrap()
            .parse()
            .unwrap()
    };
    let parts = ["prepare", "project + SH", "depth sort", "binning", "tiles"].map(ms);
    // Printed to 0.1 ms: a fast stage (binning 2 000 Gaussians) may read 0.0.
    assert!(
        parts.iter().all(|&t| t >= 0.0) && parts.iter().sum::<f64>() > 0.0,
        "{text}"
    );
    // The sum line adds the stages' medians (one run: their values, to the printed digit).
    let sum: f64 = parts.iter().sum();
    assert!((ms("sum") - sum).abs() <= 0.3, "{text}");

    let out = cli()
        .args(["bench", "render", "--stages", "--backend", "wgpu"])
        .args(small)
        .output()
        .unwrap();
    assert!(!out.status.success());
    // (A debug build warns first that it is one.)
    let err = String::from_utf8(out.stderr).unwrap();
    let error = err.lines().find(|l| l.starts_with("error: "));
    assert!(error.is_some_and(|l| l.contains("--stages")), "{err}");
    assert!(!err.contains("panicked"), "{err}");
}

#[test]
fn bench_optimize_times_the_differentiable_rasteriser_and_improves_the_views() {
    let out = run_ok(cli().args([
        "bench",
        "optimize",
        "--gaussians",
        "1500",
        "--size",
        "32",
        "--iterations",
        "30",
        "--json",
    ]));
    let b: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(b["gaussians"], 1500);
    assert_eq!(b["iterations"], 30);
    for key in ["forward_s", "backward_s", "iteration_s"] {
        assert!(b[key].as_f64().unwrap() > 0.0, "{b}");
    }
    let (before, after) = (
        b["psnr"][0].as_f64().unwrap(),
        b["psnr"][1].as_f64().unwrap(),
    );
    assert!(
        after > before,
        "fitting the grey copy brings it closer: {before} → {after}"
    );
}
