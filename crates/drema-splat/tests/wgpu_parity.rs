//! The wgpu renderer against the CPU reference on seeded scenes: 3DGS (SH degree 3) and 2DGS,
//! off-centre principal points, the near plane cutting through the scene, many cameras per
//! call, with and without supersampling. Runs on any adapter wgpu finds — on CI that is Mesa's
//! lavapipe (installed by scripts/test.sh). Without an adapter the tests fail, unless
//! `DREMA_SKIP_WGPU=1` says to skip them.

use drema_core::camera::{CameraFrame, PinholeIntrinsics};
use drema_splat::cloud::{GaussianCloud, SplatKind};
use drema_splat::render::gpu::WgpuRenderer;
use drema_splat::render::{Backend, RenderOptions, RenderOutput, render};
use nalgebra::Point3;

fn gpu() -> Option<WgpuRenderer> {
    match WgpuRenderer::new() {
        Ok(r) => {
            eprintln!("adapter: {}", r.adapter());
            Some(r)
        }
        Err(e) if std::env::var("DREMA_SKIP_WGPU").as_deref() == Ok("1") => {
            eprintln!("skipped (DREMA_SKIP_WGPU=1): {e}");
            None
        }
        Err(e) => panic!("{e} — install mesa-vulkan-drivers (scripts/test.sh does)"),
    }
}

fn look(eye: [f64; 3], target: [f64; 3], k: PinholeIntrinsics, w: u32, h: u32) -> CameraFrame {
    drema_splat::bench::look_at(Point3::from(eye), Point3::from(target), k, w, h)
}

/// Seven cameras: the benchmark's five (64², principal points moved off centre), a 72×48 one
/// with its principal point far off centre, and one close enough that the near plane cuts
/// the blobs.
fn cameras() -> Vec<CameraFrame> {
    let mut cams: Vec<CameraFrame> = drema_splat::bench::cameras(64)
        .into_iter()
        .enumerate()
        .map(|(i, mut c)| {
            c.intrinsics.cx += 7.0 - 3.0 * i as f64;
            c.intrinsics.cy -= 5.0 - 2.0 * i as f64;
            c
        })
        .collect();
    cams.push(look(
        [0.9, 0.3, 0.4],
        [0.45, 0.0, 0.05],
        PinholeIntrinsics::new(60.0, 58.0, 10.0, 40.0),
        72,
        48,
    ));
    // 2 cm above a blob: the near plane (1 cm) cuts Gaussians in front of the camera.
    cams.push(look(
        [0.34, -0.14, 0.1],
        [0.3, -0.2, 0.0],
        PinholeIntrinsics::new(40.0, 40.0, 31.5, 23.5),
        64,
        48,
    ));
    cams
}

struct Parity {
    psnr: f64,
    depth_ok: f64,
    labels_ok: f64,
    covered: usize,
}

fn compare(cpu: &RenderOutput, gpu: &RenderOutput) -> Parity {
    assert_eq!((cpu.width, cpu.height), (gpu.width, gpu.height));
    let n = cpu.color.len();
    let mse = cpu
        .color
        .iter()
        .zip(&gpu.color)
        .flat_map(|(a, b)| (0..3).map(move |c| (a[c] as f64 - b[c] as f64).powi(2)))
        .sum::<f64>()
        / (3 * n) as f64;
    let psnr = if mse == 0.0 {
        f64::INFINITY
    } else {
        10.0 * (1.0 / mse).log10()
    };
    let covered: Vec<usize> = (0..n)
        .filter(|&i| cpu.depth_median[i] > 0.0 || gpu.depth_median[i] > 0.0)
        .collect();
    let depth_ok = covered
        .iter()
        .filter(|&&i| {
            (cpu.depth_median[i] - gpu.depth_median[i]).abs() <= 1e-3
                && (cpu.depth_expected[i] - gpu.depth_expected[i]).abs() <= 1e-3
        })
        .count() as f64
        / covered.len().max(1) as f64;
    let labels_ok = (0..n).filter(|&i| cpu.labels[i] == gpu.labels[i]).count() as f64 / n as f64;
    Parity {
        psnr,
        depth_ok,
        labels_ok,
        covered: covered.len(),
    }
}

fn check(name: &str, cloud: &GaussianCloud, options: &RenderOptions) {
    let Some(gpu) = gpu() else { return };
    let cams = cameras();
    let want = render(cloud, &cams, options);
    let got = gpu.try_render(cloud, &cams, options).expect("wgpu render");
    assert_eq!(got.len(), cams.len());
    for (i, (a, b)) in want.iter().zip(&got).enumerate() {
        let p = compare(a, b);
        eprintln!(
            "{name} camera {i}: PSNR {:.1} dB, depth within 1 mm on {:.4} of {} covered px, labels equal on {:.4}",
            p.psnr, p.depth_ok, p.covered, p.labels_ok
        );
        assert!(p.covered > 50, "{name} camera {i} sees almost nothing");
        assert!(p.psnr >= 50.0, "{name} camera {i}: PSNR {:.2} dB", p.psnr);
        assert!(
            p.depth_ok >= 0.999,
            "{name} camera {i}: depth {}",
            p.depth_ok
        );
        assert!(
            p.labels_ok >= 0.999,
            "{name} camera {i}: labels {}",
            p.labels_ok
        );
        let alpha_err = a
            .alpha
            .iter()
            .zip(&b.alpha)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0f32, f32::max);
        assert!(
            alpha_err < 1e-2,
            "{name} camera {i}: alpha differs by {alpha_err}"
        );
    }
}

#[test]
fn gaussians_3d_match_the_cpu_reference() {
    let cloud = drema_splat::bench::random_scene(20_000, 11);
    check("3dgs", &cloud, &RenderOptions::native());
}

#[test]
fn gaussians_3d_supersampled_on_a_background_match_the_cpu_reference() {
    let cloud = drema_splat::bench::random_scene(8_000, 12);
    let options = RenderOptions {
        supersample: 2,
        background: [0.2, 0.4, 0.9],
        ..RenderOptions::default()
    };
    check("3dgs 2× supersampled", &cloud, &options);
}

#[test]
fn surfels_2d_match_the_cpu_reference() {
    let mut cloud = drema_splat::bench::random_scene(20_000, 13);
    cloud.kind = SplatKind::Surfel2d;
    check("2dgs", &cloud, &RenderOptions::native());
}

#[test]
fn an_empty_cloud_and_auto_selection_work() {
    let Some(gpu) = gpu() else { return };
    let empty = GaussianCloud::new(SplatKind::Gaussian3d, 0);
    let out = gpu
        .try_render(&empty, &cameras()[..1], &RenderOptions::native())
        .unwrap();
    assert!(out[0].alpha.iter().all(|a| *a == 0.0));
    // `Auto` never fails: a GPU, or the CPU renderer with a reason when only lavapipe is there.
    let (renderer, reason) = drema_splat::render::open(Backend::Auto).unwrap();
    eprintln!("auto: {} ({reason:?})", renderer.describe());
    assert_eq!(reason.is_some(), gpu.is_cpu_adapter());
}
