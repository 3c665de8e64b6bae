//! The optimiser on a scene whose truth is known: views rendered from a ground-truth cloud, a
//! degraded copy fitted to some of them, judged on the others.

use drema_core::camera::{CameraFrame, PinholeIntrinsics};
use drema_core::geometry::Pose;
use nalgebra::{Point3, Vector3};

use super::*;
use crate::optimize::loss::psnr;

/// A camera at `eye` looking at the origin (optical frame: z forward, y down).
fn look_at(eye: Vector3<f64>, name: &str) -> CameraFrame {
    let pose = Pose::face_towards(
        &Point3::from(eye),
        &Point3::origin(),
        &Vector3::new(0.0, 0.0, -1.0),
    );
    CameraFrame {
        name: name.into(),
        t_world_camera: pose,
        intrinsics: PinholeIntrinsics::new(60.0, 60.0, 31.5, 23.5),
        width: 64,
        height: 48,
    }
}

fn truth(n: usize) -> GaussianCloud {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let mut c = GaussianCloud::new(SplatKind::Gaussian3d, 1);
    for i in 0..n {
        let mean = [0, 1, 2].map(|_| rng.random_range(-0.25f32..0.25));
        let log_scale = [0, 1, 2].map(|_| rng.random_range(-3.4f32..-2.6));
        let q = [0, 1, 2, 3].map(|_| rng.random_range(-1.0f32..1.0));
        let mut sh = vec![[0.0f32; 3]; 4];
        sh[0] = [0, 1, 2].map(|_| rng.random_range(-1.5f32..1.5));
        for coeff in &mut sh[1..] {
            *coeff = [0, 1, 2].map(|_| rng.random_range(-0.3f32..0.3));
        }
        c.push(mean, log_scale, q, 1.5, &sh, Some((i % 3) as u16));
    }
    c
}

fn views(cloud: &GaussianCloud) -> Vec<TargetView> {
    let p = Params::from_cloud(cloud);
    (0..12)
        .map(|i| {
            let a = i as f64 * std::f64::consts::TAU / 12.0;
            let eye = Vector3::new(1.3 * a.cos(), 1.3 * a.sin(), 0.5 + 0.2 * (i % 2) as f64);
            let camera = look_at(eye, &format!("view{i}"));
            let (frame, _) = forward(&p, &camera, &RasterOptions::default()).unwrap();
            TargetView {
                camera,
                rgb: frame.color,
                depth: Some(frame.depth),
            }
        })
        .collect()
}

fn held_out_psnr(cloud: &GaussianCloud, held: &[TargetView]) -> f64 {
    let p = Params::from_cloud(cloud);
    held.iter()
        .map(|v| {
            let (f, _) = forward(&p, &v.camera, &RasterOptions::default()).unwrap();
            psnr(&f.color, &v.rgb)
        })
        .sum::<f64>()
        / held.len() as f64
}

#[test]
fn fitting_a_degraded_cloud_recovers_held_out_views() {
    let truth = truth(120);
    let all = views(&truth);
    let (train, held): (Vec<_>, Vec<_>) =
        all.into_iter().enumerate().partition(|(i, _)| i % 4 != 0);
    let train: Vec<TargetView> = train.into_iter().map(|(_, v)| v).collect();
    let held: Vec<TargetView> = held.into_iter().map(|(_, v)| v).collect();
    // Grey, half-transparent, a little displaced and swollen.
    let mut cloud = truth.clone();
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    for i in 0..cloud.len() {
        for a in 0..3 {
            cloud.means[i][a] += rng.random_range(-0.01f32..0.01);
            cloud.log_scales[i][a] += 0.3;
        }
        cloud.opacity_logits[i] = 0.0;
    }
    for c in &mut cloud.sh {
        *c = [0.0; 3];
    }
    let before = held_out_psnr(&cloud, &held);
    let options = FitOptions {
        iterations: 900,
        sh_every: 100,
        densify: Some(Densify {
            window: (0.2, 0.6),
            every: 50,
            max_gaussians: 200,
            ..Densify::default()
        }),
        ..FitOptions::default()
    };
    let mut calls = 0;
    let report = fit(&mut cloud, &train, &options, &mut |_, _| calls += 1).unwrap();
    let after = held_out_psnr(&cloud, &held);
    assert_eq!(calls, 900);
    assert!(
        report.last_loss < 0.5 * report.first_loss,
        "the training loss falls: {report:?}"
    );
    assert!(
        after > before + 8.0,
        "held-out PSNR {before:.1} → {after:.1} dB ({report:?})"
    );
    // Density control kept the budget and every Gaussian's label.
    assert!(cloud.len() <= 200 && cloud.len() == report.gaussians.1);
    let labels = cloud.labels.as_ref().expect("labels kept");
    assert_eq!(labels.len(), cloud.len());
    assert!(labels.iter().all(|&l| l < 3));
    assert!((0..cloud.len()).all(|i| {
        let q = cloud.rotations[i];
        ((q.iter().map(|v| v * v).sum::<f32>()) - 1.0).abs() < 1e-4
    }));
}

#[test]
fn a_view_whose_image_does_not_match_its_camera_is_refused() {
    let truth = truth(5);
    let mut v = views(&truth);
    v[3].rgb.pop();
    let mut cloud = truth.clone();
    let e = fit(&mut cloud, &v, &FitOptions::default(), &mut |_, _| {}).unwrap_err();
    assert!(e.to_string().contains("view 3"), "{e}");
    assert_eq!(cloud, truth, "nothing changed");
}
