//! Tests of the CPU reference renderer on analytic cases.

use drema_core::camera::CameraFrame;

use super::api::*;
use super::cpu::*;
use super::project::*;
use super::supersample::*;
use super::tiles::*;
use crate::cloud::GaussianCloud;

use crate::cloud::SplatKind;
use drema_core::camera::PinholeIntrinsics;
use drema_core::geometry::Pose;
use nalgebra::UnitQuaternion;
use nalgebra::{Isometry3, Translation3};

/// A camera at the origin looking along +z (world = optical frame).
fn camera(w: u32, h: u32, cx: f64, cy: f64) -> CameraFrame {
    CameraFrame {
        name: "c".into(),
        t_world_camera: Pose::identity(),
        intrinsics: PinholeIntrinsics::new(100.0, 100.0, cx, cy),
        width: w,
        height: h,
    }
}

fn dc(c: [f32; 3]) -> [f32; 3] {
    c.map(|v| (v - 0.5) / 0.282_094_8)
}

fn logit(p: f32) -> f32 {
    (p / (1.0 - p)).ln()
}

#[test]
fn a_static_layer_plus_moving_gaussians_renders_exactly_like_the_whole_cloud() {
    let all = crate::bench::random_scene(6000, 3);
    let split = 4000;
    let part = |range: std::ops::Range<usize>| {
        let mut c = GaussianCloud::new(all.kind, all.sh_degree);
        for i in range {
            c.push(
                all.means[i],
                all.log_scales[i],
                all.rotations[i],
                all.opacity_logits[i],
                all.sh_of(i),
                all.labels.as_ref().map(|l| l[i]),
            );
        }
        c
    };
    let layer = StaticLayer::new(part(0..split));
    let moving = part(split..all.len());
    let cameras = crate::bench::cameras(32);
    let options = RenderOptions {
        supersample: 2,
        ..RenderOptions::default()
    };
    let whole = render(&all, &cameras, &options);
    // Twice: the second call takes the layer's projections from its cache.
    for _ in 0..2 {
        let layered = render_layered(&layer, &moving, &cameras, &options);
        for (a, b) in whole.iter().zip(&layered) {
            assert_eq!(a.color, b.color);
            assert_eq!(a.alpha, b.alpha);
            assert_eq!(a.depth_expected, b.depth_expected);
            assert_eq!(a.depth_median, b.depth_median);
            assert_eq!(a.labels, b.labels);
        }
    }
}

#[test]
fn the_lane_exponential_is_within_3_ulp_of_the_exact_value() {
    // 3.2M arguments over [−32, 0]; `black_box` keeps LLVM 22's loop vectorizer (which
    // crashes on this test loop at opt-level 2) away from the f64 reference loop.
    let mut worst = 0.0f64;
    for k in 0..200_000 {
        let x0 = -(k as f32) * 31.9 / 200_000.0;
        let mut x = [0.0; TILE];
        for (i, v) in x.iter_mut().enumerate() {
            *v = x0 - i as f32 * 1e-6;
        }
        let got = std::hint::black_box(exp2_lanes(&x));
        for i in 0..TILE {
            let want = std::hint::black_box(x[i] as f64).exp2();
            worst = worst.max(((got[i] as f64) - want).abs() / want);
        }
    }
    assert!(worst < 3.0 * f32::EPSILON as f64, "relative error {worst}");
    // Far below the floor: clamped at 2^−32, never a denormal, infinity or NaN.
    let tiny = exp2_lanes(&[-1000.0; TILE]);
    let floor = (EXP2_FLOOR as f64).exp2();
    assert!(
        tiny.iter()
            .all(|&v| ((v as f64) - floor).abs() < 3e-7 * floor)
    );
}

#[test]
fn every_instruction_set_gives_the_same_bits_and_tiles_reduce_supersampling_exactly() {
    let cloud = crate::bench::random_scene(20_000, 3);
    let cameras = crate::bench::cameras(96);
    let options = RenderOptions::default();
    let prepared = prepare(&cloud);
    let bits = |o: &RenderOutput| {
        let mut v: Vec<u32> = o.color.iter().flatten().map(|c| c.to_bits()).collect();
        v.extend(o.alpha.iter().map(|a| a.to_bits()));
        v.extend(o.depth_expected.iter().map(|a| a.to_bits()));
        v.extend(o.depth_median.iter().map(|a| a.to_bits()));
        v.extend(o.labels.iter().map(|&l| l as u32));
        v
    };
    // The whole pipeline, projection and compositing, on each instruction set.
    let wide_views = project_sorted(&cloud, &prepared, &cameras, &options);
    let scalar_views = crate::render::project::project_with(
        pulp::Arch::Scalar,
        &cloud,
        &prepared,
        &cameras,
        &options,
    )
    .sort();
    for ((camera, sorted), scalar_sorted) in cameras.iter().zip(&wide_views).zip(&scalar_views) {
        let wide = composite_with(pulp::Arch::new(), sorted, camera, &options, 1);
        let scalar = composite_with(pulp::Arch::Scalar, scalar_sorted, camera, &options, 1);
        assert!(
            wide.alpha.iter().any(|&a| a > 0.5),
            "the view sees the scene"
        );
        assert!(
            bits(&wide) == bits(&scalar),
            "{:?} differs from the baseline",
            pulp::Arch::new()
        );
        // Supersampling reduced inside the tiles is downsampling the full image.
        for k in [2, 4] {
            let big = scaled(camera, k);
            let sorted =
                project_sorted(&cloud, &prepared, std::slice::from_ref(&big), &options).remove(0);
            let fused = composite(&sorted, &big, &options, k as usize);
            let full = downsample(
                composite(&sorted, &big, &options, 1),
                k as usize,
                camera.width,
                camera.height,
            );
            assert_eq!((fused.width, fused.height), (camera.width, camera.height));
            assert!(bits(&fused) == bits(&full), "k = {k}");
        }
    }
}

#[test]
fn block_culling_keeps_every_pixel_a_splat_reaches() {
    // Seeded random splats (elongated, rotated, any opacity) around one tile: every pixel
    // whose alpha reaches 1/255 must be in a block `ellipse_blocks` keeps, and it should
    // drop most of the others.
    let mut state = 0x9E37_79B9_7F4A_7C15u64;
    let mut next = move || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        (state >> 40) as f32 / (1u64 << 24) as f32
    };
    let (x0, y0) = (32usize, 48usize);
    let (mut kept, mut needed, mut total) = (0u32, 0u32, 0u32);
    for _ in 0..5000 {
        let (sx, sy) = (0.3 + 6.0 * next(), 0.3 + 6.0 * next());
        let t = 3.0 * next();
        let (c, s_) = (t.cos(), t.sin());
        // Σ = R diag(sx², sy²) Rᵀ, conic = Σ⁻¹.
        let (xx, xy, yy) = (
            c * c * sx * sx + s_ * s_ * sy * sy,
            c * s_ * (sx * sx - sy * sy),
            s_ * s_ * sx * sx + c * c * sy * sy,
        );
        let det = xx * yy - xy * xy;
        let opacity = 0.005 + 0.99 * next();
        let h = Hot::new(
            [
                x0 as f32 - 12.0 + 40.0 * next(),
                y0 as f32 - 12.0 + 40.0 * next(),
            ],
            [yy / det, -xy / det, xx / det],
            [40.0, 40.0],
            1.0,
            opacity,
            opacity.log2(),
            [1.0; 3],
            0,
            false,
        );
        let mean = [h.mean[0] - x0 as f32, h.mean[1] - y0 as f32];
        for (b, &keep) in ellipse_blocks(&h, mean).iter().enumerate() {
            // The block's pixels, relative to the tile's corner as `mean` is.
            let x = LANE_X.map(|v| v + BLOCK_X[b]);
            let y = LANE_Y.map(|v| v + BLOCK_Y[b]);
            let reached = ewa_lanes(&h, mean, &x, &y).iter().any(|&a| a >= MIN_ALPHA);
            assert!(keep || !reached, "{h:?}: block {b} dropped");
            total += 1;
            kept += keep as u32;
            needed += reached as u32;
        }
    }
    assert!(needed > 1000, "the test splats reach the tile");
    assert!(
        kept < needed + needed / 10,
        "culling keeps {kept} blocks for {needed} reached (of {total})"
    );
}

#[test]
fn a_single_gaussian_has_its_colour_opacity_and_depth_at_its_centre() {
    let mut cloud = GaussianCloud::new(SplatKind::Gaussian3d, 0);
    cloud.push(
        [0.0, 0.0, 2.0],
        [(0.05f32).ln(); 3],
        [0.0, 0.0, 0.0, 1.0],
        logit(0.8),
        &[dc([0.9, 0.2, 0.1])],
        Some(7),
    );
    // An off-centre principal point: the optical axis hits pixel (20, 12).
    let out = &render(
        &cloud,
        &[camera(64, 48, 20.0, 12.0)],
        &RenderOptions::native(),
    )[0];
    let i = 12 * 64 + 20;
    assert!((out.alpha[i] - 0.8).abs() < 1e-3, "alpha {}", out.alpha[i]);
    for (c, want) in out.color[i].iter().zip([0.9, 0.2, 0.1]) {
        assert!((c - want * 0.8).abs() < 2e-3, "{:?}", out.color[i]);
    }
    assert!((out.depth_expected[i] - 2.0).abs() < 1e-6 && (out.depth_median[i] - 2.0).abs() < 1e-6);
    assert_eq!(out.labels[i], 7);
    // Its brightest pixel is the one on the axis, and it falls off as a Gaussian:
    // σ = 0.05 m at 2 m is 2.5 px, so 2.5 px away alpha is 0.8·e^{−½}.
    let ring = out.alpha[12 * 64 + 20 + 5];
    let sigma2 = 2.5f32 * 2.5 + 0.3;
    assert!(
        (ring - 0.8 * (-0.5 * 25.0 / sigma2).exp()).abs() < 2e-3,
        "{ring}"
    );
    assert_eq!(out.labels[0], 0);
    assert_eq!(out.alpha[0], 0.0);
}

#[test]
fn the_footprint_ends_exactly_where_alpha_falls_below_one_in_255() {
    // At 2 m with f = 100 px, 0.02 m is 1 px; dilation adds 0.3 px². An elongated splat
    // (σx = 4 px) and a round one of σ = 3.95 px dilated, whose 1/255 contour (3.33σ =
    // 13.1 px) lies beyond its 3σ square (11.9 → 12 px).
    let round = (15.3f32).sqrt() * 0.02;
    for (sx, sy) in [(0.08f32, 0.02f32), (round, round)] {
        for opacity in [0.99f32, 0.1] {
            let mut cloud = GaussianCloud::new(SplatKind::Gaussian3d, 0);
            cloud.push(
                [0.0, 0.0, 2.0],
                [sx.ln(), sy.ln(), (0.02f32).ln()],
                [0.0, 0.0, 0.0, 1.0],
                logit(opacity),
                &[dc([1.0, 1.0, 1.0])],
                None,
            );
            let out = &render(
                &cloud,
                &[camera(64, 32, 32.0, 16.0)],
                &RenderOptions::native(),
            )[0];
            let var_x = (sx / 0.02).powi(2) + 0.3;
            let var_y = (sy / 0.02).powi(2) + 0.3;
            for y in 0..32 {
                for x in 0..64 {
                    let (dx, dy) = (x as f32 - 32.0, y as f32 - 16.0);
                    let want = opacity * (-0.5 * (dx * dx / var_x + dy * dy / var_y)).exp();
                    let got = out.alpha[y * 64 + x];
                    if want >= 1.0 / 255.0 + 1e-5 {
                        assert!((got - want).abs() < 1e-4, "({x}, {y}): {got} vs {want}");
                    } else if want < 1.0 / 255.0 - 1e-5 {
                        assert_eq!(got, 0.0, "({x}, {y}) should be empty: {want}");
                    }
                }
            }
            if opacity > 0.5 {
                // 13 px out along x and y: inside the 1/255 contour, outside 3σ.
                assert!(out.alpha[16 * 64 + 32 + 13] > 0.0);
            }
        }
    }
}

#[test]
fn nearer_gaussians_cover_farther_ones_and_compositing_stops_when_saturated() {
    let mut cloud = GaussianCloud::new(SplatKind::Gaussian3d, 0);
    // Pushed far first, so order comes from depth, not from the array.
    cloud.push(
        [0.0, 0.0, 3.0],
        [(0.2f32).ln(); 3],
        [0.0, 0.0, 0.0, 1.0],
        logit(0.9),
        &[dc([0.0, 0.0, 1.0])],
        Some(2),
    );
    cloud.push(
        [0.0, 0.0, 1.0],
        [(0.1f32).ln(); 3],
        [0.0, 0.0, 0.0, 1.0],
        logit(0.9),
        &[dc([1.0, 0.0, 0.0])],
        Some(1),
    );
    let out = &render(
        &cloud,
        &[camera(32, 32, 16.0, 16.0)],
        &RenderOptions::native(),
    )[0];
    let i = 16 * 32 + 16;
    // 0.9 red in front, then 0.9 of the remaining 0.1 blue.
    assert!(
        (out.color[i][0] - 0.9).abs() < 2e-3 && (out.color[i][2] - 0.09).abs() < 2e-3,
        "{:?}",
        out.color[i]
    );
    assert!((out.alpha[i] - 0.99).abs() < 1e-3);
    assert_eq!(out.labels[i], 1);
    assert!((out.depth_median[i] - 1.0).abs() < 1e-6);
    // Saturation: 10 opaque layers in front; whatever lies behind them is never reached.
    let mut wall = GaussianCloud::new(SplatKind::Gaussian3d, 0);
    for k in 0..10 {
        wall.push(
            [0.0, 0.0, 1.0 + 0.01 * k as f32],
            [(0.3f32).ln(); 3],
            [0.0, 0.0, 0.0, 1.0],
            logit(0.99),
            &[dc([0.5; 3])],
            None,
        );
    }
    let before = render(&wall, &[camera(8, 8, 4.0, 4.0)], &RenderOptions::native())[0].clone();
    wall.push(
        [0.0, 0.0, 2.0],
        [(0.3f32).ln(); 3],
        [0.0, 0.0, 0.0, 1.0],
        logit(0.99),
        &[dc([1.0, 1.0, 1.0])],
        Some(9),
    );
    let after = &render(&wall, &[camera(8, 8, 4.0, 4.0)], &RenderOptions::native())[0];
    assert_eq!(before.color, after.color);
    assert!(after.labels.iter().all(|l| *l != 9));
}

#[test]
fn nothing_to_draw_gives_the_background() {
    // An empty cloud, and one whose only Gaussian is behind the camera: background colour,
    // alpha 0, no depth, label 0 — natively, supersampled, and through a static layer.
    let background = [0.2, 0.4, 0.6];
    let mut behind = GaussianCloud::new(SplatKind::Gaussian3d, 0);
    behind.push(
        [0.0, 0.0, -1.0],
        [(0.05f32).ln(); 3],
        [0.0, 0.0, 0.0, 1.0],
        logit(0.9),
        &[dc([1.0, 0.0, 0.0])],
        Some(3),
    );
    let empty = GaussianCloud::new(SplatKind::Gaussian3d, 0);
    let cam = camera(40, 24, 20.0, 12.0);
    for supersample in [1, 4] {
        let options = RenderOptions {
            supersample,
            background,
            ..RenderOptions::native()
        };
        let layer = StaticLayer::new(empty.clone());
        let outs = [
            render(&empty, std::slice::from_ref(&cam), &options).remove(0),
            render(&behind, std::slice::from_ref(&cam), &options).remove(0),
            render_layered(&layer, &behind, std::slice::from_ref(&cam), &options).remove(0),
        ];
        for out in &outs {
            assert_eq!((out.width, out.height), (40, 24));
            for i in 0..40 * 24 {
                // (Up to the rounding of averaging 16 sub-pixels at 4×.)
                let c = out.color[i];
                assert!(
                    (0..3).all(|k| (c[k] - background[k]).abs() < 1e-6),
                    "{supersample}×, pixel {i}: {c:?}"
                );
                assert_eq!(out.alpha[i], 0.0);
                assert_eq!(out.depth_expected[i], 0.0);
                assert_eq!(out.depth_median[i], 0.0);
                assert_eq!(out.labels[i], 0);
            }
        }
    }
}

#[test]
fn a_distorted_camera_draws_a_gaussian_where_its_lens_puts_the_centre() {
    // A small opaque Gaussian far off-axis, seen through strong barrel distortion: its
    // image lies 2.5 px inside the pinhole position, natively and 4× supersampled.
    let centre = [0.4f32, -0.25, 1.0];
    let mut cloud = GaussianCloud::new(SplatKind::Gaussian3d, 0);
    cloud.push(
        centre,
        [(0.004f32).ln(); 3],
        [0.0, 0.0, 0.0, 1.0],
        logit(0.9),
        &[dc([1.0, 1.0, 1.0])],
        None,
    );
    let mut cam = camera(128, 96, 64.0, 48.0);
    cam.intrinsics.distortion =
        drema_core::camera::Distortion::PlumbBob([-0.3, 0.1, 0.0, 0.0, 0.0]);
    let p = nalgebra::Point3::new(centre[0] as f64, centre[1] as f64, centre[2] as f64);
    let lens = cam.intrinsics.project(&p).expect("in front");
    let pinhole = (64.0 + 100.0 * 0.4, 48.0 - 100.0 * 0.25);
    assert!(
        (lens.x - pinhole.0).abs() > 2.0,
        "the lens moves the centre"
    );
    for supersample in [1, 4] {
        let options = RenderOptions {
            supersample,
            ..RenderOptions::native()
        };
        let out = &render(&cloud, std::slice::from_ref(&cam), &options)[0];
        let (mut w, mut x, mut y) = (0.0, 0.0, 0.0);
        for (i, &a) in out.alpha.iter().enumerate() {
            let a = a as f64;
            w += a;
            x += a * (i % 128) as f64;
            y += a * (i / 128) as f64;
        }
        assert!(w > 0.5, "the Gaussian is drawn ({supersample}×)");
        let (x, y) = (x / w, y / w);
        assert!(
            (x - lens.x).abs() < 0.3 && (y - lens.y).abs() < 0.3,
            "{supersample}×: drawn at ({x:.2}, {y:.2}), the lens puts it at {lens}"
        );
    }
}

#[test]
fn the_near_plane_is_configurable() {
    let mut cloud = GaussianCloud::new(SplatKind::Gaussian3d, 0);
    cloud.push(
        [0.0, 0.0, 0.05],
        [(0.01f32).ln(); 3],
        [0.0, 0.0, 0.0, 1.0],
        logit(0.9),
        &[dc([1.0; 3])],
        None,
    );
    let near_default = &render(
        &cloud,
        &[camera(16, 16, 8.0, 8.0)],
        &RenderOptions::native(),
    )[0];
    assert!(
        near_default.alpha[8 * 16 + 8] > 0.5,
        "a Gaussian 5 cm away is drawn by default"
    );
    let far_near = RenderOptions {
        near: 0.2,
        ..Default::default()
    };
    assert_eq!(
        render(&cloud, &[camera(16, 16, 8.0, 8.0)], &far_near)[0].alpha[8 * 16 + 8],
        0.0
    );
}

#[test]
fn supersampling_preserves_colour_and_background() {
    let mut cloud = GaussianCloud::new(SplatKind::Gaussian3d, 0);
    cloud.push(
        [0.0, 0.0, 2.0],
        [(0.08f32).ln(); 3],
        [0.0, 0.0, 0.0, 1.0],
        logit(0.99),
        &[dc([0.2, 0.6, 0.4])],
        Some(3),
    );
    let options = RenderOptions {
        supersample: 4,
        background: [1.0, 1.0, 1.0],
        ..Default::default()
    };
    let out = &render(&cloud, &[camera(32, 32, 16.0, 16.0)], &options)[0];
    assert_eq!((out.width, out.height), (32, 32));
    let c = out.color[16 * 32 + 16];
    assert!((c[1] - (0.6 * 0.99 + 0.01)).abs() < 0.03, "{c:?}");
    assert_eq!(out.color[0], [1.0, 1.0, 1.0]);
    assert_eq!(out.labels[16 * 32 + 16], 3);
}

#[test]
fn rotating_the_cloud_equals_moving_the_camera_the_other_way() {
    // A degree-3 cloud with strong view-dependent colour, seen from a camera at −z.
    let mut cloud = GaussianCloud::new(SplatKind::Gaussian3d, 3);
    for i in 0..60 {
        let f = i as f32;
        let sh: Vec<[f32; 3]> = (0..16)
            .map(|k| {
                if k == 0 {
                    dc([0.5, 0.5, 0.5])
                } else {
                    [
                        (f * 0.7 + k as f32).sin() * 0.4,
                        (f * 1.3 - k as f32).cos() * 0.4,
                        ((f + k as f32) * 0.37).sin() * 0.4,
                    ]
                }
            })
            .collect();
        let q = [(f * 0.3).sin(), (f * 0.5).cos(), (f * 0.7).sin(), 1.5];
        let n = q.iter().map(|v| v * v).sum::<f32>().sqrt();
        cloud.push(
            [
                (f * 0.61).sin() * 0.3,
                (f * 0.37).cos() * 0.3,
                (f * 0.83).sin() * 0.3,
            ],
            [-2.5 - 0.02 * f, -2.8, -3.0],
            q.map(|v| v / n),
            1.0,
            &sh,
            None,
        );
    }
    let cam = CameraFrame {
        name: "c".into(),
        t_world_camera: Isometry3::from_parts(
            Translation3::new(0.2, -0.1, -1.5),
            UnitQuaternion::from_euler_angles(0.05, 0.1, 0.0),
        ),
        intrinsics: PinholeIntrinsics::new(120.0, 120.0, 40.0, 30.0),
        width: 80,
        height: 60,
    };
    let t = Isometry3::from_parts(
        Translation3::new(0.3, 0.1, -0.2),
        UnitQuaternion::from_euler_angles(0.4, -0.7, 1.2),
    );
    let mut moved = cloud.clone();
    moved.transform(&t, None);
    let mut moved_cam = cam.clone();
    moved_cam.t_world_camera = t * cam.t_world_camera;
    let a = &render(&moved, &[moved_cam], &RenderOptions::native())[0];
    let b = &render(&cloud, std::slice::from_ref(&cam), &RenderOptions::native())[0];
    let mse: f64 = a
        .color
        .iter()
        .zip(&b.color)
        .flat_map(|(x, y)| (0..3).map(move |c| ((x[c] - y[c]) as f64).powi(2)))
        .sum::<f64>()
        / (3 * a.color.len()) as f64;
    let psnr = -10.0 * mse.log10();
    assert!(psnr > 50.0, "PSNR {psnr} dB");
    // …and view-dependent colour was there to get wrong: without the SH rotation it differs.
    let mut unrotated = cloud.clone();
    unrotated.transform(&t, None);
    unrotated.sh = cloud.sh.clone();
    let mut moved_cam = cam.clone();
    moved_cam.t_world_camera = t * cam.t_world_camera;
    let c = &render(&unrotated, &[moved_cam], &RenderOptions::native())[0];
    let mse_wrong: f64 = c
        .color
        .iter()
        .zip(&b.color)
        .flat_map(|(x, y)| (0..3).map(move |k| ((x[k] - y[k]) as f64).powi(2)))
        .sum::<f64>()
        / (3 * c.color.len()) as f64;
    assert!(
        -10.0 * mse_wrong.log10() < psnr - 15.0,
        "view dependence too weak to test: {} dB",
        -10.0 * mse_wrong.log10()
    );
}

#[test]
fn surfels_are_rendered_by_ray_plane_intersection() {
    let s = (0.05f32).ln();
    // Facing the camera at 2 m, σ = 0.05 m: 5 px right of the centre the ray meets the
    // plane 0.1 m = 2σ out, so alpha = 0.8·e^{−2} (no screen dilation as with EWA).
    let mut facing = GaussianCloud::new(SplatKind::Surfel2d, 0);
    facing.push(
        [0.0, 0.0, 2.0],
        [s, s, 0.0],
        [0.0, 0.0, 0.0, 1.0],
        logit(0.8),
        &[dc([1.0; 3])],
        Some(4),
    );
    let out = &render(
        &facing,
        &[camera(64, 48, 32.0, 24.0)],
        &RenderOptions::native(),
    )[0];
    assert!((out.alpha[24 * 64 + 32] - 0.8).abs() < 1e-3);
    assert!(
        (out.alpha[24 * 64 + 37] - 0.8 * (-2.0f32).exp()).abs() < 1e-3,
        "{}",
        out.alpha[24 * 64 + 37]
    );
    assert_eq!(out.labels[24 * 64 + 32], 4);
    // Tilted 45° about x: depth is where each ray meets the plane, not the centre's.
    let h = std::f32::consts::FRAC_PI_8;
    let mut tilted = GaussianCloud::new(SplatKind::Surfel2d, 0);
    tilted.push(
        [0.0, 0.0, 2.0],
        [s, s, 0.0],
        [h.sin(), 0.0, 0.0, h.cos()],
        logit(0.8),
        &[dc([1.0; 3])],
        None,
    );
    let out = &render(
        &tilted,
        &[camera(64, 48, 32.0, 24.0)],
        &RenderOptions::native(),
    )[0];
    // The plane's normal is (0, −sin 45°, cos 45°): the ray (0, 0.02, 1) meets it at
    // t = 2 / (1 − 0.02) m.
    let d = out.depth_expected[26 * 64 + 32];
    assert!((d - 2.0 / 0.98).abs() < 1e-4, "depth {d}");
    let d_up = out.depth_expected[22 * 64 + 32];
    assert!((d_up - 2.0 / 1.02).abs() < 1e-4, "depth {d_up}");
    // Edge-on: only 2DGS's low-pass filter draws it, about a pixel wide.
    let q = std::f32::consts::FRAC_1_SQRT_2;
    let mut edge = GaussianCloud::new(SplatKind::Surfel2d, 0);
    edge.push(
        [0.0, 0.0, 2.0],
        [s, s, 0.0],
        [0.0, q, 0.0, q],
        logit(0.8),
        &[dc([1.0; 3])],
        None,
    );
    let out = &render(
        &edge,
        &[camera(64, 48, 32.0, 24.0)],
        &RenderOptions::native(),
    )[0];
    assert!((out.alpha[24 * 64 + 32] - 0.8).abs() < 1e-3);
    assert!(
        out.alpha[24 * 64 + 29] < 0.01,
        "{}",
        out.alpha[24 * 64 + 29]
    );
}

#[test]
fn depth_is_given_wherever_colour_is_drawn() {
    // One Gaussian of opacity 0.8: its median depth exists only where alpha reaches ½; its
    // tails are drawn with less, and keep their depth where alpha reaches the threshold.
    let mut cloud = GaussianCloud::new(SplatKind::Gaussian3d, 0);
    cloud.push(
        [0.0, 0.0, 2.0],
        [(0.05f32).ln(); 3],
        [0.0, 0.0, 0.0, 1.0],
        logit(0.8),
        &[dc([0.9, 0.2, 0.1])],
        None,
    );
    let out = &render(
        &cloud,
        &[camera(64, 48, 20.0, 12.0)],
        &RenderOptions::native(),
    )[0];
    let depth = out.depth_where_drawn(0.25);
    let mut tails = 0;
    for i in 0..out.alpha.len() {
        let z = depth.data()[i];
        if out.alpha[i] >= 0.25 {
            assert!(
                (z - 2.0).abs() < 1e-5,
                "pixel {i}: alpha {} depth {z}",
                out.alpha[i]
            );
            tails += usize::from(out.depth_median[i] == 0.0);
        } else {
            assert_eq!(z, out.depth_median[i]);
        }
    }
    assert!(tails > 0, "no pixel drawn without a median depth");
}
