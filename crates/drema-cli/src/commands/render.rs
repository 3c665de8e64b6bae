//! `drema-cli render`: a Gaussian PLY drawn from orbiting (or given) cameras to PNG files.

use std::path::Path;

use anyhow::Context;

use crate::report::*;

/// A colour for a depth in [lo, hi]: near is yellow, far is dark blue; no depth is black.
fn depth_color(d: f32, lo: f32, hi: f32) -> [u8; 3] {
    if d <= 0.0 {
        return [0, 0, 0];
    }
    let t = ((d - lo) / (hi - lo).max(1e-6)).clamp(0.0, 1.0);
    let lerp = |a: f32, b: f32| (a + (b - a) * t) as u8;
    [lerp(250.0, 20.0), lerp(230.0, 30.0), lerp(60.0, 120.0)]
}

fn label_color(l: u16) -> [u8; 3] {
    if l == 0 {
        return [0, 0, 0];
    }
    let h = (l as u32).wrapping_mul(2_654_435_761);
    [
        (h >> 24) as u8 | 64,
        (h >> 16) as u8 | 64,
        (h >> 8) as u8 | 64,
    ]
}

/// `drema-cli render`: the PLY drawn from orbiting views (or one `eye`) into PNG files.
pub(crate) fn render_ply(
    file: &Path,
    out: &Path,
    views: usize,
    eye: Option<Vec<f64>>,
    target: Option<Vec<f64>>,
    (width, height, fov, supersample): (u32, u32, f64, u32),
    backend: drema_splat::render::Backend,
) -> anyhow::Result<()> {
    use drema_core::camera::{CameraFrame, PinholeIntrinsics};
    use drema_core::image::RgbImage;
    use drema_tasks::record::look_at;
    use nalgebra::{Point3, Vector3};
    for (name, v) in [("--eye", &eye), ("--target", &target)] {
        if let Some(v) = v {
            anyhow::ensure!(
                v.len() == 3,
                "{name} takes x,y,z (three numbers), got {}",
                v.len()
            );
        }
    }
    let cloud = drema_splat::ply::read_ply(file)?;
    anyhow::ensure!(!cloud.is_empty(), "{}: the cloud is empty", file.display());
    anyhow::ensure!(
        width > 0 && height > 0 && width <= 4096 && height <= 4096,
        "image size {width}×{height} is outside 1…4096"
    );
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let n = cloud.len() as f64;
    let centre = cloud.means.iter().fold(Vector3::zeros(), |acc, m| {
        acc + Vector3::new(m[0] as f64, m[1] as f64, m[2] as f64) / n
    });
    let radius = cloud
        .means
        .iter()
        .map(|m| (Vector3::new(m[0] as f64, m[1] as f64, m[2] as f64) - centre).norm())
        .fold(0.0f64, f64::max)
        .max(1e-3);
    let target = target.map_or(Point3::from(centre), |t| Point3::new(t[0], t[1], t[2]));
    let eyes: Vec<Point3<f64>> = match eye {
        Some(e) => vec![Point3::new(e[0], e[1], e[2])],
        None => (0..views.max(1))
            .map(|i| {
                let a = i as f64 / views.max(1) as f64 * std::f64::consts::TAU;
                target + Vector3::new(a.cos(), a.sin(), 0.6) * (2.5 * radius)
            })
            .collect(),
    };
    let cameras: Vec<CameraFrame> = eyes
        .iter()
        .map(|e| {
            let up = if (target - e).normalize().cross(&Vector3::z()).norm() < 1e-6 {
                Vector3::x()
            } else {
                Vector3::z()
            };
            CameraFrame {
                name: "render".into(),
                t_world_camera: look_at(*e, target, up),
                intrinsics: PinholeIntrinsics::from_vertical_fov(fov.to_radians(), width, height),
                width,
                height,
            }
        })
        .collect();
    let options = drema_splat::render::RenderOptions {
        supersample,
        ..Default::default()
    };
    let (renderer, reason) = drema_splat::render::open(backend)?;
    if let Some(reason) = reason {
        eprintln!("note: {reason}");
    }
    let outputs = renderer.render(&cloud, &cameras, &options)?;
    for (i, o) in outputs.iter().enumerate() {
        let (rgb, depth, labels) = o.to_images();
        let valid: Vec<f32> = depth.data().iter().copied().filter(|d| *d > 0.0).collect();
        let (lo, hi) = valid
            .iter()
            .fold((f32::MAX, 0.0f32), |(lo, hi), d| (lo.min(*d), hi.max(*d)));
        let depth_png = RgbImage::new(
            width,
            height,
            depth
                .data()
                .iter()
                .flat_map(|d| depth_color(*d, lo, hi))
                .collect(),
        )?;
        let label_png = RgbImage::new(
            width,
            height,
            labels.data().iter().flat_map(|l| label_color(*l)).collect(),
        )?;
        write_atomically(&out.join(format!("view_{i:03}_color.png")), &rgb.to_png())?;
        write_atomically(
            &out.join(format!("view_{i:03}_depth.png")),
            &depth_png.to_png(),
        )?;
        write_atomically(
            &out.join(format!("view_{i:03}_labels.png")),
            &label_png.to_png(),
        )?;
    }
    println!(
        "rendered {} view(s) of {} Gaussians to {}",
        outputs.len(),
        cloud.len(),
        out.display()
    );
    Ok(())
}
