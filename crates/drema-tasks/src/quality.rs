//! How good a built world model is, against the ground truth of a reference task: object
//! position error (volume centroids), mesh Chamfer distance to the true geometry, and PSNR and
//! depth error of world-model renders against the reality renderer at the policy cameras.

use drema_core::camera::CameraFrame;
use drema_core::image::{DepthImage, RgbImage};
use drema_splat::render::RenderOptions;
use drema_splat::tsdf::Mesh;
use kiddo::{ImmutableKdTree, SquaredEuclidean};
use nalgebra::Point3;
use serde::Serialize;

use crate::reality::{TriangleMesh, render as reality_render};
use crate::record::SceneView;
use crate::tasks::TaskInstance;
use drema_sim::SimError;
use drema_sim::world::WorldModel;

/// One object's reconstruction error.
#[derive(Debug, Clone, Serialize)]
pub struct ObjectQuality {
    /// Object name.
    pub name: String,
    /// Distance between the true and the reconstructed volume centroid, metres.
    pub position_error: f64,
    /// Symmetric mean surface distance (Chamfer, the mean of both directions), metres.
    pub chamfer: f64,
    /// True and reconstructed volume, m³.
    pub volume_true: f64,
    /// See `volume_true`.
    pub volume_built: f64,
    /// Seconds its reconstruction took.
    pub build_seconds: f64,
}

/// Render fidelity at one policy camera.
#[derive(Debug, Clone, Serialize)]
pub struct CameraQuality {
    /// Camera name.
    pub camera: String,
    /// PSNR of the world-model RGB against the reality render, dB.
    pub psnr: f64,
    /// Mean absolute depth difference where both have depth, metres.
    pub depth_error: f64,
    /// Fraction of pixels where both have depth and they differ by less than 1 cm.
    pub depth_within_1cm: f64,
    /// Fraction of pixels the world model covers.
    pub coverage: f64,
}

/// The whole comparison.
#[derive(Debug, Clone, Serialize)]
pub struct QualityReport {
    /// Task name.
    pub task: String,
    /// Per object (objects the build did not find are listed with infinite errors). A true
    /// object is matched by name, else (a build without masks names its objects `object_N`)
    /// by the nearest unmatched built object within 5 cm.
    pub objects: Vec<ObjectQuality>,
    /// Built objects that match no true object: names and positions (metres, world frame).
    pub spurious: Vec<(String, [f64; 3])>,
    /// Per policy camera.
    pub cameras: Vec<CameraQuality>,
}

/// Side-by-side images for people: (camera, world-model render, reality render).
pub type Previews = Vec<(String, RgbImage, RgbImage)>;

fn to_mesh(t: &TriangleMesh, pose: &drema_core::geometry::Pose) -> Mesh {
    Mesh {
        vertices: t
            .vertices
            .iter()
            .map(|v| {
                let p = pose * v;
                [p.x, p.y, p.z]
            })
            .collect(),
        triangles: t.triangles.clone(),
    }
}

/// Mean of the nearest-neighbour distances from `a` to `b`, metres.
fn mean_distance(a: &[[f64; 3]], b: &[[f64; 3]]) -> f64 {
    let pts: Vec<[f64; 3]> = b.to_vec();
    let Ok(tree) = ImmutableKdTree::<f64, 3>::new_from_slice(&pts) else {
        return f64::INFINITY;
    };
    let sum: f64 = a
        .iter()
        .map(|p| {
            tree.query(p)
                .nearest_one::<SquaredEuclidean<f64>>()
                .execute()
                .distance
                .sqrt()
        })
        .sum();
    sum / a.len().max(1) as f64
}

/// Compares `world` (built from a scan of `instance`'s initial scene) with the truth.
pub fn assess(
    instance: &TaskInstance,
    world: &WorldModel,
    cameras: &[CameraFrame],
) -> Result<(QualityReport, Previews), SimError> {
    let mut objects = Vec::new();
    // Matching: by name first, then the nearest unmatched built object within 5 cm.
    let mut matched: Vec<Option<usize>> = instance
        .objects
        .iter()
        .map(|o| {
            world
                .objects
                .iter()
                .position(|w| w.record.name == o.spec.name)
        })
        .collect();
    for (i, o) in instance.objects.iter().enumerate() {
        if matched[i].is_some() {
            continue;
        }
        let truth = o.spec.pose.translation.vector;
        matched[i] = world
            .objects
            .iter()
            .enumerate()
            .filter(|(k, _)| !matched.contains(&Some(*k)))
            .map(|(k, w)| (k, (w.pose.translation.vector - truth).norm()))
            .filter(|(_, d)| *d < 0.05)
            .min_by(|a, b| a.1.total_cmp(&b.1))
            .map(|(k, _)| k);
    }
    let spurious = world
        .objects
        .iter()
        .enumerate()
        .filter(|(k, _)| !matched.contains(&Some(*k)))
        .map(|(_, w)| {
            let t = w.pose.translation.vector;
            (w.record.name.clone(), [t.x, t.y, t.z])
        })
        .collect();
    for (o, m) in instance.objects.iter().zip(&matched) {
        let truth = to_mesh(&TriangleMesh::from_shape(&o.spec.shape, 48), &o.spec.pose);
        let Some(built) = m.map(|k| &world.objects[k]) else {
            objects.push(ObjectQuality {
                name: o.spec.name.clone(),
                position_error: f64::INFINITY,
                chamfer: f64::INFINITY,
                volume_true: truth.signed_volume(),
                volume_built: 0.0,
                build_seconds: 0.0,
            });
            continue;
        };
        let t = built.pose.translation.vector;
        let built_mesh = built.mesh.translated([t.x, t.y, t.z]);
        let tc = Point3::from(truth.volume_centroid());
        let bc = Point3::from(built_mesh.volume_centroid());
        let a = truth.sample_surface(20_000, 1);
        let b = built_mesh.sample_surface(20_000, 2);
        objects.push(ObjectQuality {
            name: o.spec.name.clone(),
            position_error: (tc - bc).norm(),
            chamfer: 0.5 * (mean_distance(&a, &b) + mean_distance(&b, &a)),
            volume_true: truth.signed_volume(),
            volume_built: built_mesh.signed_volume(),
            build_seconds: built.record.build_seconds,
        });
    }
    let scene = instance.build_scene()?;
    let view = SceneView::of(instance)?;
    let items = view.items(&scene);
    // The reality renderer's empty background, so that uncovered pixels compare like for like.
    let background = view.options.background.map(|c| c as f32 / 255.0);
    let renders = world.render(
        cameras,
        &RenderOptions {
            background,
            ..RenderOptions::default()
        },
    );
    let mut cams = Vec::new();
    let mut previews = Vec::new();
    for (camera, out) in cameras.iter().zip(renders) {
        let (real_rgb, real_depth, _) = reality_render(camera, &items, &view.options);
        let (rgb, depth, _) = out.to_images();
        cams.push(CameraQuality {
            camera: camera.name.clone(),
            psnr: psnr(&rgb, &real_rgb),
            depth_error: depth_error(&depth, &real_depth).0,
            depth_within_1cm: depth_error(&depth, &real_depth).1,
            coverage: out.alpha.iter().filter(|&&a| a > 0.5).count() as f64
                / out.alpha.len().max(1) as f64,
        });
        previews.push((camera.name.clone(), rgb, real_rgb));
    }
    Ok((
        QualityReport {
            task: instance.task.name().into(),
            objects,
            spurious,
            cameras: cams,
        },
        previews,
    ))
}

/// PSNR of two RGB images, dB.
pub fn psnr(a: &RgbImage, b: &RgbImage) -> f64 {
    match mean_squared_error(a, b, None) {
        Some(mse) if mse > 0.0 => 10.0 * (255.0f64 * 255.0 / mse).log10(),
        _ => f64::INFINITY,
    }
}

/// Mean squared difference of two RGB images' channels (8-bit levels²) over the pixels where
/// `valid` holds (every pixel without it); `None` when no pixel counts.
pub fn mean_squared_error(a: &RgbImage, b: &RgbImage, valid: Option<&[bool]>) -> Option<f64> {
    let (mut se, mut n) = (0.0, 0usize);
    for (i, (pa, pb)) in a
        .data()
        .chunks_exact(3)
        .zip(b.data().chunks_exact(3))
        .enumerate()
    {
        if valid.is_some_and(|v| !v[i]) {
            continue;
        }
        for c in 0..3 {
            se += (pa[c] as f64 - pb[c] as f64).powi(2);
        }
        n += 3;
    }
    (n > 0).then(|| se / n as f64)
}

/// (mean absolute difference where both have depth, fraction of all pixels where both have
/// depth within 1 cm).
fn depth_error(a: &DepthImage, b: &DepthImage) -> (f64, f64) {
    let (mut sum, mut n, mut close) = (0.0, 0usize, 0usize);
    for (x, y) in a.data().iter().zip(b.data()) {
        if x.is_finite() && y.is_finite() && *x > 0.0 && *y > 0.0 {
            let d = (*x as f64 - *y as f64).abs();
            sum += d;
            n += 1;
            if d < 0.01 {
                close += 1;
            }
        }
    }
    (
        if n > 0 { sum / n as f64 } else { f64::INFINITY },
        close as f64 / a.data().len().max(1) as f64,
    )
}

/// Two images side by side (same height), for previews.
pub fn side_by_side(a: &RgbImage, b: &RgbImage) -> RgbImage {
    let (w, h) = (a.width() + b.width(), a.height().min(b.height()));
    let mut out = RgbImage::zeros(w, h);
    for y in 0..h {
        for x in 0..w {
            let src = if x < a.width() {
                a.pixel(x, y)
            } else {
                b.pixel(x - a.width(), y)
            };
            if let (Some(s), Some(d)) = (src, out.pixel_mut(x, y)) {
                d.copy_from_slice(s);
            }
        }
    }
    out
}

/// Imagined episodes against reality for one task.
#[derive(Debug, Clone, Serialize)]
pub struct FidelityReport {
    /// Task name.
    pub task: String,
    /// Demos used (expert runs that succeeded).
    pub demos: usize,
    /// Candidates imagined.
    pub candidates: usize,
    /// Accepted by verification in the world model.
    pub accepted: usize,
    /// Of the accepted, those whose keyframes also solve the task in the reference scene.
    pub succeeded: usize,
    /// `succeeded / accepted`.
    pub rate: f64,
    /// Accepted episodes that failed in reality: (demo seed, candidate id, why).
    pub failures: Vec<(u64, u32, String)>,
}

/// Replays `actions` (an imagined episode's keyframes) in the reference scene of `instance`
/// with every object moved by `transform`, and checks the task's success condition in the
/// transformed frame (object poses mapped back by the inverse transform).
pub fn replay_in_reality(
    instance: &TaskInstance,
    transform: &drema_core::transform::EquivariantTransform,
    actions: &[drema_core::episode::KeyframeAction],
) -> Result<Result<(), String>, SimError> {
    use drema_sim::execute::{ExecutionOptions, execute_keyframes};
    let t = transform.isometry();
    let mut moved = instance.clone();
    for o in &mut moved.objects {
        o.spec.pose = t * o.spec.pose;
    }
    let mut scene = moved.build_scene()?;
    for (i, a) in actions.iter().enumerate() {
        let run = execute_keyframes(
            &mut scene,
            std::slice::from_ref(a),
            &ExecutionOptions::default(),
        )?;
        if !run.all_reached() {
            return Ok(Err(format!(
                "keyframe {i} not reached: {:?}",
                run.keyframes[0].outcome
            )));
        }
    }
    scene.step_n((crate::tasks::SETTLE_S / scene.timestep()).round() as usize);
    let back = t.inverse();
    let objects = scene
        .object_poses()
        .into_iter()
        .map(|(n, p)| (n, back * p))
        .collect();
    Ok(instance.success.check(&objects))
}

/// For `demos` seeds from `seed`: record the expert demo, scan its scene, build the world model,
/// imagine every candidate (physics and verification; no rendering) and replay the accepted
/// ones in the reference scene. `robust` switches robust verification on (trials > 0).
pub fn fidelity(
    task: crate::tasks::TaskKind,
    demos: usize,
    seed: u64,
    candidates: drema_sim::imagine::CandidateSource,
    robust: drema_sim::imagine::Robustness,
    sensor: &crate::sensor::SensorModel,
    fixed_frames: Option<usize>,
) -> Result<FidelityReport, drema_sim::imagine::GenerateError> {
    use crate::record::{RecordOptions, ScanOptions, record_demo, record_scan};
    use drema_sim::imagine::{GenerateOptions, generate, prepare_demo};
    let options = GenerateOptions {
        candidates,
        render: false,
        robust,
        ..GenerateOptions::default()
    };
    let mut report = FidelityReport {
        task: task.name().into(),
        demos: 0,
        candidates: 0,
        accepted: 0,
        succeeded: 0,
        rate: 0.0,
        failures: Vec::new(),
    };
    let mut record_options = RecordOptions::default();
    record_options.cameras.width = 32;
    record_options.cameras.height = 32;
    record_options.sensor = sensor.clone();
    for s in seed..seed + demos as u64 {
        let instance = task.instance(
            s as u32 % task.variations(),
            s,
            crate::tasks::Placement::InDistribution,
        );
        let demo = record_demo(&instance, &record_options)?;
        if demo.success.is_err() {
            continue;
        }
        report.demos += 1;
        let scan_options = ScanOptions {
            sensor: sensor.clone(),
            fixed_frames,
            ..ScanOptions::default()
        };
        let scan = record_scan(&instance, &scan_options)?;
        let world = drema_sim::build::build(
            &scan,
            "scan",
            &drema_sim::build::BuildOptions::default(),
            &mut |_| {},
        )
        .map_err(|e| drema_sim::imagine::GenerateError::Demo {
            file: format!("{} seed {s} scan", task.name()),
            problem: e.to_string(),
        })?;
        let name = format!("{}_{s:06}.mcap", task.name());
        let context = prepare_demo(&world, &name, demo.episode, &options)?;
        let dir = tempfile::tempdir().map_err(|e| drema_sim::imagine::GenerateError::Io {
            path: std::env::temp_dir(),
            problem: e.to_string(),
        })?;
        let manifest = generate(
            &world,
            "world",
            std::slice::from_ref(&context),
            &options,
            dir.path(),
            &|_| {},
        )?;
        for r in &manifest.candidates {
            report.candidates += 1;
            if !r.accepted {
                continue;
            }
            report.accepted += 1;
            let path = dir.path().join(r.file.as_deref().unwrap_or_default());
            let episode = drema_core::format::EpisodeReader::open(&path)?.read_episode()?;
            let actions: Vec<_> = episode.keyframes.iter().map(|k| k.action.clone()).collect();
            match replay_in_reality(&instance, &r.transform, &actions)? {
                Ok(()) => report.succeeded += 1,
                Err(why) => report.failures.push((s, r.candidate, why)),
            }
        }
    }
    report.rate = report.succeeded as f64 / report.accepted.max(1) as f64;
    Ok(report)
}
