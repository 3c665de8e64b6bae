//! The optimiser on a scene whose truth is known: views rendered from a ground-truth cloud, a
//! degraded copy fitted to some of them, judged on the others.

use drema_core::camera::{CameraFrame, PinholeIntrinsics};
use drema_core::geometry::Pose;
use nalgebra::{Point3, Vector3};

use super::*;
use crate::optimize::loss::psnr;
use crate::optimize::raster::forward;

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

/// Link `l`'s pose in posture `k` (a two-link arm bending about z and x).
fn link_pose(k: usize, label: u16) -> Pose {
    let a = 0.5 * k as f64 - 0.6;
    let turn = nalgebra::UnitQuaternion::from_euler_angles(0.3 * label as f64 * a, 0.0, a);
    Pose::from_parts(
        nalgebra::Translation3::new(0.05 * label as f64, 0.1 * a, 0.02 * k as f64),
        turn,
    )
}

/// The background and the two links composed in the world at posture `k`.
fn composed(background: &GaussianCloud, links: &GaussianCloud, k: usize) -> Params {
    let mut world = Params::from_cloud(background);
    let local = Params::from_cloud(links);
    let labels = links.labels.as_ref().unwrap();
    let frame_of: Vec<usize> = labels.iter().map(|&l| l as usize).collect();
    let poses = [link_pose(k, 0), link_pose(k, 1)];
    let posed = crate::optimize::rigid::to_world_framed(&local, &frame_of, &poses);
    world.append(posed);
    world
}

#[test]
fn links_seen_in_several_postures_are_fitted_in_their_own_frames() {
    // A background cloud (world frame) and a two-link cloud (labels 0 and 1 are its links);
    // 12 views, view i seeing the links in posture i % 3, and three held-out views in a
    // posture no training view saw.
    let all = truth(150);
    let split = |keep: &dyn Fn(usize) -> bool, labelled: bool| {
        let mut c = GaussianCloud::new(SplatKind::Gaussian3d, 1);
        for i in (0..all.len()).filter(|&i| keep(i)) {
            let label = labelled.then_some((i % 2) as u16);
            c.push(
                all.means[i].map(|v| v * 0.6),
                all.log_scales[i],
                all.rotations[i],
                all.opacity_logits[i],
                all.sh_of(i),
                label,
            );
        }
        c
    };
    let background = split(&|i| i < 60, false);
    let links = split(&|i| i >= 60, true);
    let render = |k: usize, v: usize| {
        let a = v as f64 * std::f64::consts::TAU / 12.0;
        let eye = Vector3::new(1.2 * a.cos(), 1.2 * a.sin(), 0.5 + 0.2 * (v % 2) as f64);
        let camera = look_at(eye, &format!("view{v}"));
        let (f, _) = forward(
            &composed(&background, &links, k),
            &camera,
            &RasterOptions::default(),
        )
        .unwrap();
        TargetView {
            camera,
            rgb: f.color,
            depth: Some(f.depth),
        }
    };
    let train: Vec<TargetView> = (0..12).map(|v| render(v % 3, v)).collect();
    let held: Vec<TargetView> = [1, 5, 10].iter().map(|&v| render(4, v)).collect();
    let held_psnr = |links: &GaussianCloud| {
        let world = composed(&background, links, 4);
        held.iter()
            .map(|v| {
                let (f, _) = forward(&world, &v.camera, &RasterOptions::default()).unwrap();
                psnr(&f.color, &v.rgb)
            })
            .sum::<f64>()
            / held.len() as f64
    };
    // The links grey and half transparent; the background as it is.
    let mut fitted = links.clone();
    fitted.opacity_logits.iter_mut().for_each(|o| *o = 0.0);
    fitted.sh.iter_mut().for_each(|c| *c = [0.0; 3]);
    let mut bg = background.clone();
    let before = held_psnr(&fitted);
    let options = FitOptions {
        iterations: 600,
        sh_every: 100,
        densify: None,
        ..FitOptions::default()
    };
    let report = {
        let mut parts = [
            Part {
                cloud: &mut bg,
                pose: Box::new(|_, _| Pose::identity()),
            },
            Part {
                cloud: &mut fitted,
                pose: Box::new(|v, label| link_pose(v % 3, label)),
            },
        ];
        fit_parts(&mut parts, &train, &options, &mut |_, _| {}).unwrap()
    };
    let after = held_psnr(&fitted);
    assert_eq!(report.gaussians, (150, 150));
    assert!(
        after > before + 6.0,
        "held-out PSNR in an unseen posture {before:.1} → {after:.1} dB ({report:?})"
    );
    assert_eq!(
        fitted.labels, links.labels,
        "every Gaussian stays on its link"
    );
    // The control: the same fit with the links taken to stand still (posture 0 for every
    // view) learns a blur of the postures, worse in the unseen one.
    let mut still = links.clone();
    still.opacity_logits.iter_mut().for_each(|o| *o = 0.0);
    still.sh.iter_mut().for_each(|c| *c = [0.0; 3]);
    let mut bg = background.clone();
    {
        let mut parts = [
            Part {
                cloud: &mut bg,
                pose: Box::new(|_, _| Pose::identity()),
            },
            Part {
                cloud: &mut still,
                pose: Box::new(|_, label| link_pose(0, label)),
            },
        ];
        fit_parts(&mut parts, &train, &options, &mut |_, _| {}).unwrap();
    }
    let control = held_psnr(&still);
    assert!(
        after > control + 3.0,
        "posed {after:.1} dB, standing still {control:.1} dB"
    );
}

#[test]
fn parts_of_different_degrees_are_refused() {
    let mut a = truth(4);
    let mut b = GaussianCloud::new(SplatKind::Gaussian3d, 0);
    b.push(
        [0.0; 3],
        [-3.0; 3],
        [0.0, 0.0, 0.0, 1.0],
        0.0,
        &[[0.0; 3]],
        None,
    );
    let v = views(&a);
    let mut parts = [
        Part {
            cloud: &mut a,
            pose: Box::new(|_, _| Pose::identity()),
        },
        Part {
            cloud: &mut b,
            pose: Box::new(|_, _| Pose::identity()),
        },
    ];
    let e = fit_parts(&mut parts, &v, &FitOptions::default(), &mut |_, _| {}).unwrap_err();
    assert!(e.to_string().contains("SH degree"), "{e}");
}

#[test]
fn the_3d_filter_is_the_nearest_views_footprint_and_is_baked_into_the_scales() {
    // Two cameras 1 m and 2 m along x from the origin (f = 60 px): a Gaussian at the origin is
    // sampled finest by the nearer, σ_f² = 0.2 · (1/60)²; one far outside both images takes
    // the largest σ_f² of those seen.
    let near = look_at(Vector3::new(1.0, 0.0, 0.0), "near");
    let far = look_at(Vector3::new(2.0, 0.0, 0.0), "far");
    let views: Vec<TargetView> = [near, far]
        .into_iter()
        .map(|camera| TargetView {
            rgb: vec![[0.0; 3]; 64 * 48],
            depth: None,
            camera,
        })
        .collect();
    let mut p = Params::new(SplatKind::Gaussian3d, 0);
    p.means = vec![[0.0; 3], [0.3, 0.0, 0.0], [0.0, 50.0, 0.0]];
    p.log_scales = vec![[0.001f64.ln(); 3]; 3];
    p.rotations = vec![[0.0, 0.0, 0.0, 1.0]; 3];
    p.opacity_logits = vec![0.0; 3];
    p.sh = vec![[0.0; 3]; 3];
    let poses = vec![vec![Pose::identity()]; 2];
    let var = filter_variances(&p, &[0, 0, 0], &poses, &views, 0.2);
    let expected = 0.2 * (1.0f64 / 60.0).powi(2);
    assert!((var[0] - expected).abs() < 1e-12 * expected, "{var:?}");
    // 0.3 m nearer the cameras: 0.7 m from the nearer.
    let nearer = 0.2 * (0.7f64 / 60.0).powi(2);
    assert!((var[1] - nearer).abs() < 1e-12 * nearer, "{var:?}");
    assert_eq!(var[2], var[0].max(var[1]));
    let mut scales = p.log_scales.clone();
    filtered(&mut scales, &var, SplatKind::Gaussian3d);
    let sigma = scales[0][0].exp();
    assert!((sigma - (1e-6 + expected).sqrt()).abs() < 1e-12);
}

#[test]
fn the_depth_normal_term_turns_surfels_into_the_surface() {
    // 2DGS surfels tiling the table plane z = 0, each tilted up to ~60° off it: their depth
    // map is the plane, their normals are not. The photometric loss barely sees the tilt (a
    // flat grey); 2DGS's depth–normal consistency turns them back into the plane.
    let mut rng = ChaCha8Rng::seed_from_u64(17);
    let mut truth = GaussianCloud::new(SplatKind::Surfel2d, 0);
    for i in 0..15 {
        for j in 0..15 {
            let mean = [-0.21 + 0.03 * i as f32, -0.21 + 0.03 * j as f32, 0.0];
            let grey = 0.1 * ((i + j) % 3) as f32;
            truth.push(
                mean,
                [-3.6, -3.6, 0.0],
                [0.0, 0.0, 0.0, 1.0],
                3.0,
                &[[grey; 3]],
                None,
            );
        }
    }
    let p = Params::from_cloud(&truth);
    let views: Vec<TargetView> = (0..8)
        .map(|i| {
            let a = i as f64 * std::f64::consts::TAU / 8.0;
            let camera = look_at(
                Vector3::new(0.5 * a.cos(), 0.5 * a.sin(), 0.7),
                &format!("view{i}"),
            );
            let (frame, _) = forward(&p, &camera, &RasterOptions::default()).unwrap();
            TargetView {
                camera,
                rgb: frame.color,
                depth: Some(frame.depth),
            }
        })
        .collect();
    let mut start = truth.clone();
    for q in &mut start.rotations {
        let axis = Vector3::new(
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
            0.0,
        );
        let r = UnitQuaternion::from_scaled_axis(axis.normalize() * rng.random_range(0.5..1.0));
        *q = [r.i as f32, r.j as f32, r.k as f32, r.w as f32];
    }
    // Mean |cos| of the angle between each surfel's normal and the plane's.
    let alignment = |c: &GaussianCloud| {
        c.rotations
            .iter()
            .map(|q| {
                let r = UnitQuaternion::from_quaternion(Quaternion::new(
                    q[3] as f64,
                    q[0] as f64,
                    q[1] as f64,
                    q[2] as f64,
                ));
                (r * Vector3::z()).z.abs()
            })
            .sum::<f64>()
            / c.len() as f64
    };
    let fitted = |normal: f64| {
        let mut c = start.clone();
        let options = FitOptions {
            iterations: 160,
            densify: None,
            filter_3d: 0.0,
            normal_from: 0.0,
            loss: LossWeights {
                normal,
                ..LossWeights::default()
            },
            compositing: Backend::Cpu,
            ..FitOptions::default()
        };
        fit(&mut c, &views, &options, &mut |_, _| {}).unwrap();
        alignment(&c)
    };
    let (before, without, with) = (alignment(&start), fitted(0.0), fitted(0.05));
    eprintln!(
        "alignment with the plane: {before:.3} at the start, {without:.3} fitted without the term, {with:.3} with it"
    );
    assert!(
        with > without + 0.03,
        "{before} → {without} without, {with} with"
    );
}
