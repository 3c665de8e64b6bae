//! The wgpu compositor of the photometric optimisation against the CPU one, on seeded scenes
//! (3DGS at SH degree 3 and 2DGS, off-centre principal points, many tiles): the frames, every
//! parameter kind's gradient of 3DGS's photometric loss (for 2DGS with its depth–normal
//! consistency), and the result of a short fit. Runs on
//! any adapter wgpu finds — on CI that is Mesa's lavapipe (installed by scripts/test.sh).
//! Without an adapter the tests fail, unless `DREMA_SKIP_WGPU=1` says to skip them.
//!
//! The GPU composites in f32 and the CPU in f64: the tolerances are f32's — frames within 1e-3
//! (all but 0.5 % of pixels within 1e-4: a contribution at the 1/255 alpha threshold may fall
//! on either side), each parameter kind's gradient within 1e-3 relative (lavapipe measures
//! 3e-7 to 2e-5), a 120-iteration fit within 0.1 dB.

use drema_core::camera::CameraFrame;
use drema_splat::cloud::{GaussianCloud, SplatKind};
use drema_splat::optimize::Params;
use drema_splat::optimize::fit::{FitOptions, TargetView, fit};
use drema_splat::optimize::gpu::WgpuCompositor;
use drema_splat::optimize::loss::{LossWeights, normal_consistency, photometric, psnr};
use drema_splat::optimize::raster::{
    CpuCompositor, RasterOptions, backward_with, forward, forward_with,
};
use drema_splat::render::Backend;

fn gpu() -> Option<WgpuCompositor> {
    match WgpuCompositor::new() {
        Ok(g) => {
            eprintln!("adapter: {}", g.adapter());
            Some(g)
        }
        Err(e) if std::env::var("DREMA_SKIP_WGPU").as_deref() == Ok("1") => {
            eprintln!("skipped (DREMA_SKIP_WGPU=1): {e}");
            None
        }
        Err(e) => panic!("{e} — install mesa-vulkan-drivers (scripts/test.sh does)"),
    }
}

/// The benchmark's cameras at 72 × 56 (5 × 4 tiles, the last row and column partial), their
/// principal points moved off centre.
fn cameras() -> Vec<CameraFrame> {
    drema_splat::bench::cameras(64)
        .into_iter()
        .enumerate()
        .map(|(i, mut c)| {
            c.width = 72;
            c.height = 56;
            c.intrinsics.cx += 9.0 - 3.0 * i as f64;
            c.intrinsics.cy -= 3.0 - 2.0 * i as f64;
            c
        })
        .collect()
}

fn scene(kind: SplatKind, n: usize, seed: u64) -> GaussianCloud {
    let mut cloud = drema_splat::bench::random_scene(n, seed);
    cloud.kind = kind;
    cloud
}

fn options() -> RasterOptions {
    RasterOptions {
        background: [0.3, 0.2, 0.6],
        ..RasterOptions::default()
    }
}

/// ‖a − b‖ / ‖b‖ over all components.
fn relative(a: impl Iterator<Item = f64>, b: impl Iterator<Item = f64>) -> f64 {
    let (mut d, mut n) = (0.0, 0.0);
    for (x, y) in a.zip(b) {
        d += (x - y) * (x - y);
        n += y * y;
    }
    (d / n.max(1e-300)).sqrt()
}

fn flat<const N: usize>(v: &[[f64; N]]) -> impl Iterator<Item = f64> + '_ {
    v.iter().flatten().copied()
}

fn check(kind: SplatKind) {
    let Some(gpu) = gpu() else { return };
    // The target: the scene rendered as it is; the fitted: its colours and opacities changed.
    let truth = Params::from_cloud(&scene(kind, 1500, 21));
    let mut p = truth.clone();
    for (i, o) in p.opacity_logits.iter_mut().enumerate() {
        *o += if i % 3 == 0 { 0.7 } else { -0.4 };
    }
    for (i, c) in p.sh.iter_mut().enumerate() {
        c[i % 3] += 0.15;
    }
    for (v, camera) in cameras().iter().enumerate() {
        let target = forward(&truth, camera, &options()).expect("target").0;
        let (cf, ct) = forward_with(&p, camera, &options(), &CpuCompositor).expect("CPU forward");
        let (gf, gt) = forward_with(&p, camera, &options(), &gpu).expect("wgpu forward");
        assert!(ct.splat_count() > 300, "{kind:?} camera {v} sees the scene");
        // Frames.
        let n = cf.alpha.len();
        let mut worst = 0.0f64;
        let mut off = 0;
        for i in 0..n {
            let mut d = (cf.alpha[i] - gf.alpha[i]).abs();
            for ch in 0..3 {
                d = d.max((cf.color[i][ch] - gf.color[i][ch]).abs());
            }
            if cf.alpha[i] > 0.05 {
                d = d.max((cf.depth[i] - gf.depth[i]).abs() / cf.depth[i]);
            }
            if let Some(nc) = cf.normal.get(i) {
                for (a, b) in nc.iter().zip(&gf.normal[i]) {
                    d = d.max((a - b).abs());
                }
            }
            worst = worst.max(d);
            off += usize::from(d > 1e-4);
        }
        // Gradients of the photometric loss (RGB L1 + D-SSIM, depth L1).
        let depth = Some(target.depth.as_slice());
        let (_, mut grad) = photometric(&cf, &target.color, depth, &LossWeights::default());
        if kind == SplatKind::Surfel2d {
            // 2DGS's depth–normal consistency, at 20× its weight to make it count here.
            assert_eq!(gf.normal.len(), cf.normal.len());
            normal_consistency(&cf, &camera.intrinsics, 1.0, &mut grad);
        }
        let (c, _) = backward_with(&p, &ct, &grad, &CpuCompositor).expect("CPU backward");
        let (g, _) = backward_with(&p, &gt, &grad, &gpu).expect("wgpu backward");
        let errors = [
            ("means", relative(flat(&g.means), flat(&c.means))),
            (
                "log_scales",
                relative(flat(&g.log_scales), flat(&c.log_scales)),
            ),
            (
                "rotations",
                relative(flat(&g.rotations), flat(&c.rotations)),
            ),
            (
                "opacity",
                relative(
                    g.opacity_logits.iter().copied(),
                    c.opacity_logits.iter().copied(),
                ),
            ),
            ("sh", relative(flat(&g.sh), flat(&c.sh))),
        ];
        eprintln!(
            "{kind:?} camera {v}: {} splats, frames: worst {worst:.2e}, {off} of {n} px > 1e-4; \
             gradients (relative): {}",
            ct.splat_count(),
            errors
                .iter()
                .map(|(n, e)| format!("{n} {e:.1e}"))
                .collect::<Vec<_>>()
                .join(", ")
        );
        assert!(
            off * 200 <= n,
            "{kind:?} camera {v}: {off} of {n} px differ"
        );
        assert!(worst < 1e-3, "{kind:?} camera {v}: worst {worst}");
        for (name, e) in errors {
            assert!(
                e < 1e-3,
                "{kind:?} camera {v}: {name} gradients differ by {e:.2e}"
            );
        }
    }
}

#[test]
fn gaussian_gradients_match_the_cpu_compositor() {
    check(SplatKind::Gaussian3d);
}

#[test]
fn surfel_gradients_match_the_cpu_compositor() {
    check(SplatKind::Surfel2d);
}

#[test]
fn a_fit_on_wgpu_ends_where_the_cpu_fit_does() {
    if gpu().is_none() {
        return;
    }
    let truth = scene(SplatKind::Gaussian3d, 600, 5);
    let tp = Params::from_cloud(&truth);
    let views: Vec<TargetView> = cameras()
        .iter()
        .map(|c| {
            let f = forward(&tp, c, &options()).expect("render").0;
            TargetView {
                camera: c.clone(),
                rgb: f.color,
                depth: Some(f.depth),
            }
        })
        .collect();
    let mut start = truth.clone();
    for c in &mut start.sh {
        *c = [0.0; 3];
    }
    let quality = |cloud: &GaussianCloud| {
        let q = Params::from_cloud(cloud);
        views
            .iter()
            .map(|v| {
                psnr(
                    &forward(&q, &v.camera, &options()).expect("render").0.color,
                    &v.rgb,
                )
            })
            .sum::<f64>()
            / views.len() as f64
    };
    let mut results = Vec::new();
    for compositing in [Backend::Cpu, Backend::Wgpu] {
        let mut cloud = start.clone();
        let options = FitOptions {
            iterations: 120,
            sh_every: 20,
            raster: options(),
            compositing,
            ..FitOptions::default()
        };
        let report = fit(&mut cloud, &views, &options, &mut |_, _| {}).expect("render");
        results.push((quality(&cloud), report, cloud));
    }
    let before = quality(&start);
    let (cpu, gpu) = (&results[0], &results[1]);
    eprintln!(
        "PSNR {before:.2} dB → CPU {:.2} dB ({} Gaussians), wgpu {:.2} dB ({} Gaussians)",
        cpu.0, cpu.1.gaussians.1, gpu.0, gpu.1.gaussians.1
    );
    assert!(
        cpu.0 > before + 2.0,
        "the CPU fit learns: {before} → {}",
        cpu.0
    );
    assert!(
        (cpu.0 - gpu.0).abs() < 0.1,
        "CPU {} dB, wgpu {} dB",
        cpu.0,
        gpu.0
    );
    assert_eq!(cpu.1.gaussians, gpu.1.gaussians, "the same densification");
    let dc = |c: &GaussianCloud| -> Vec<f64> {
        let k = c.coefficients();
        (0..c.len())
            .flat_map(|i| c.sh[i * k].map(f64::from))
            .collect()
    };
    let drift = relative(dc(&gpu.2).into_iter(), dc(&cpu.2).into_iter());
    eprintln!("the fitted DC colours differ by {drift:.2e} (relative)");
    assert!(drift < 1e-2, "fitted colours differ by {drift}");
}
