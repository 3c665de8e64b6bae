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

use crate::SimError;
use crate::reality::{TriangleMesh, render as reality_render};
use crate::record::SceneView;
use crate::tasks::TaskInstance;
use crate::world::WorldModel;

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
    /// Per object (objects the build did not find are listed with infinite errors).
    pub objects: Vec<ObjectQuality>,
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
    for o in &instance.objects {
        let truth = to_mesh(&TriangleMesh::from_shape(&o.spec.shape, 48), &o.spec.pose);
        let Some(built) = world.objects.iter().find(|w| w.record.name == o.spec.name) else {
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
    let view = SceneView::of(instance);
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
            cameras: cams,
        },
        previews,
    ))
}

/// PSNR of two RGB images, dB.
pub fn psnr(a: &RgbImage, b: &RgbImage) -> f64 {
    let n = a.data().len().max(1) as f64;
    let mse: f64 = a
        .data()
        .iter()
        .zip(b.data())
        .map(|(&x, &y)| (x as f64 - y as f64).powi(2))
        .sum::<f64>()
        / n;
    if mse == 0.0 {
        f64::INFINITY
    } else {
        10.0 * (255.0f64 * 255.0 / mse).log10()
    }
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
