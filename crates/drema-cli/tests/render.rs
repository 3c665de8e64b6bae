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
