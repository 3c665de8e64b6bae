//! The renderer benchmark behind `cargo bench -p drema-splat` and `drema-cli bench render`: a
//! seeded random scene of N Gaussians on and above a table, rendered from five 128×128
//! cameras around it with 4× supersampling (512×512 rasterized per view).

use std::time::Instant;

use drema_core::camera::{CameraFrame, PinholeIntrinsics};
use drema_core::geometry::Pose;
use nalgebra::{Isometry3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};
use serde::Serialize;

use rayon::prelude::*;

use crate::SplatError;
use crate::cloud::{GaussianCloud, SplatKind};
use crate::render::project::{prepare, project_with};
use crate::render::supersample::scaled;
use crate::render::tiles::{Bins, composite_bins};
use crate::render::{CpuRenderer, RenderOptions, RenderOutput, Renderer};

/// A deterministic pseudo-random table-top cloud of `n` Gaussians (degree-3 SH).
pub fn random_scene(n: usize, seed: u64) -> GaussianCloud {
    let mut state = seed
        .wrapping_mul(6_364_136_223_846_793_005)
        .wrapping_add(1_442_695_040_888_963_407);
    let mut next = move || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        (state >> 11) as f32 / (1u64 << 53) as f32
    };
    let mut cloud = GaussianCloud::new(SplatKind::Gaussian3d, 3);
    let mut sh = [[0.0f32; 3]; 16];
    for i in 0..n {
        // Two thirds on the table plane (0.9 × 0.9 m), a third in a few blobs above it.
        let (x, y, z) = if i % 3 != 0 {
            (
                0.45 + (next() - 0.5) * 0.9,
                (next() - 0.5) * 0.9,
                0.002 * next(),
            )
        } else {
            let c = (i / 3) % 6;
            let (cx, cy) = (0.3 + 0.1 * c as f32, -0.2 + 0.08 * c as f32);
            (
                cx + (next() - 0.5) * 0.06,
                cy + (next() - 0.5) * 0.06,
                0.03 + next() * 0.05,
            )
        };
        for (k, s) in sh.iter_mut().enumerate() {
            *s = if k == 0 {
                [next() * 2.0 - 1.0, next() * 2.0 - 1.0, next() * 2.0 - 1.0]
            } else {
                [
                    0.1 * (next() - 0.5),
                    0.1 * (next() - 0.5),
                    0.1 * (next() - 0.5),
                ]
            };
        }
        let q = [next() - 0.5, next() - 0.5, next() - 0.5, next() + 0.2];
        let norm = q.iter().map(|v| v * v).sum::<f32>().sqrt();
        let s = -6.0 + next() * 1.5;
        cloud.push(
            [x, y, z],
            [s, s + next() - 0.5, s - 0.5],
            q.map(|v| v / norm),
            2.0 * next() - 0.5,
            &sh,
            Some((i % 7) as u16),
        );
    }
    cloud
}

/// Five policy-style cameras around the table at `size`².
pub fn cameras(size: u32) -> Vec<CameraFrame> {
    let target = Point3::new(0.45, 0.0, 0.0);
    [
        (1.3, 0.0, 0.7),
        (0.25, 0.6, 0.8),
        (0.25, -0.6, 0.8),
        (0.8, 0.5, 0.5),
        (0.5, 0.0, 0.45),
    ]
    .iter()
    .map(|&(x, y, z)| {
        look_at(
            Point3::new(x, y, z),
            target,
            PinholeIntrinsics::from_vertical_fov(60f64.to_radians(), size, size),
            size,
            size,
        )
    })
    .collect()
}

/// A camera at `eye` (world frame, metres) looking at `target`, image x to the right and y down
/// with the world z axis up (x when looking straight down).
pub fn look_at(
    eye: Point3<f64>,
    target: Point3<f64>,
    intrinsics: PinholeIntrinsics,
    width: u32,
    height: u32,
) -> CameraFrame {
    let forward = (target - eye).normalize();
    let up = if forward.cross(&Vector3::z()).norm() < 1e-6 {
        Vector3::x()
    } else {
        Vector3::z()
    };
    let right = forward.cross(&up).normalize();
    let down = forward.cross(&right);
    let pose: Pose = Isometry3::from_parts(
        Translation3::from(eye.coords),
        UnitQuaternion::from_rotation_matrix(&Rotation3::from_basis_unchecked(&[
            right, down, forward,
        ])),
    );
    CameraFrame {
        name: "bench".into(),
        t_world_camera: pose,
        intrinsics,
        width,
        height,
    }
}

/// One measurement.
#[derive(Debug, Clone, Serialize)]
pub struct RenderBenchmark {
    /// Gaussians in the scene.
    pub gaussians: usize,
    /// View size, pixels (square).
    pub size: u32,
    /// Supersampling factor.
    pub supersample: u32,
    /// Views per call.
    pub views: usize,
    /// Median wall time of one call rendering all views, seconds.
    pub median_s: f64,
    /// Runs measured.
    pub runs: usize,
    /// rayon worker threads.
    pub threads: usize,
    /// The renderer that ran (backend and adapter).
    pub backend: String,
}

/// Renders the five views `runs` times on the CPU reference renderer and reports the median.
pub fn run(gaussians: usize, size: u32, supersample: u32, runs: usize) -> RenderBenchmark {
    run_with(&CpuRenderer, gaussians, size, supersample, runs).expect("the CPU renderer")
}

/// Renders the five views `runs` times with `renderer` and reports the median (the GPU
/// backend's times include uploading the cloud and reading the images back).
pub fn run_with(
    renderer: &dyn Renderer,
    gaussians: usize,
    size: u32,
    supersample: u32,
    runs: usize,
) -> Result<RenderBenchmark, SplatError> {
    let cloud = random_scene(gaussians, 1);
    let cams = cameras(size);
    let options = RenderOptions {
        supersample,
        ..Default::default()
    };
    let _warm = renderer.render(&cloud, &cams, &options)?;
    let mut times = Vec::with_capacity(runs.max(1));
    for _ in 0..runs.max(1) {
        let t = Instant::now();
        let out = renderer.render(&cloud, &cams, &options)?;
        std::hint::black_box(out);
        times.push(t.elapsed().as_secs_f64());
    }
    times.sort_by(f64::total_cmp);
    Ok(RenderBenchmark {
        gaussians,
        size,
        supersample,
        views: cams.len(),
        median_s: times[times.len() / 2],
        runs: times.len(),
        threads: rayon::current_num_threads(),
        backend: renderer.describe(),
    })
}

impl std::fmt::Display for RenderBenchmark {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{:>8} Gaussians, {} views {}×{} at {}× supersampling: {:8.1} ms (median of {}; {})",
            self.gaussians,
            self.views,
            self.size,
            self.size,
            self.supersample,
            self.median_s * 1e3,
            self.runs,
            self.backend
        )
    }
}

/// Where a CPU render call's time goes: the median over runs of each stage, seconds. The
/// stages run one after another over all views (each one parallel inside), where
/// [`crate::render::render`] overlaps the views' binning and compositing, so their sum is
/// close to, not equal to, a call's time.
#[derive(Debug, Clone, Serialize)]
pub struct StageBenchmark {
    /// Gaussians in the scene.
    pub gaussians: usize,
    /// View size, pixels (square).
    pub size: u32,
    /// Supersampling factor.
    pub supersample: u32,
    /// Views per call.
    pub views: usize,
    /// Runs measured.
    pub runs: usize,
    /// rayon worker threads.
    pub threads: usize,
    /// Covariances, opacities and extents from the cloud (once per call).
    pub prepare_s: f64,
    /// Projection, footprints and view-dependent colour of every Gaussian in every view.
    pub project_s: f64,
    /// Per view, the entries gathered (counting each one's tiles) and radix-sorted by depth.
    pub sort_s: f64,
    /// Per view, the splats binned into screen tiles in depth order.
    pub bin_s: f64,
    /// Per tile, block culling, compositing and the supersampling reduction; the image
    /// assembled.
    pub composite_s: f64,
    /// Median of the runs' stage sums.
    pub total_s: f64,
}

/// [`crate::render::render`] stage by stage, adding each stage's wall time to `times`
/// (prepare, project, sort, bin, composite); the same outputs.
fn render_by_stages(
    cloud: &GaussianCloud,
    cameras: &[CameraFrame],
    options: &RenderOptions,
    times: &mut [f64; 5],
) -> Vec<RenderOutput> {
    let arch = pulp::Arch::new();
    let mut clock = Instant::now();
    let mut lap = |stage: usize| {
        let now = Instant::now();
        times[stage] += (now - clock).as_secs_f64();
        clock = now;
    };
    let prepared = prepare(cloud);
    let k = options.supersample.max(1);
    let big: Vec<CameraFrame> = cameras.iter().map(|c| scaled(c, k)).collect();
    lap(0);
    let projected = project_with(arch, cloud, &prepared, &big, options);
    lap(1);
    let sorted = projected.sort();
    lap(2);
    let bins: Vec<Bins> = sorted
        .par_iter()
        .zip(&big)
        .map(|(s, camera)| Bins::new(s, camera))
        .collect();
    lap(3);
    let out = sorted
        .par_iter()
        .zip(&bins)
        .zip(&big)
        .map(|((s, b), camera)| composite_bins(arch, s, b, camera, options, k as usize))
        .collect();
    lap(4);
    out
}

/// Renders the benchmark scene's five views `runs` times stage by stage on the CPU reference
/// renderer and reports each stage's median.
pub fn stages(gaussians: usize, size: u32, supersample: u32, runs: usize) -> StageBenchmark {
    let cloud = random_scene(gaussians, 1);
    let cams = cameras(size);
    let options = RenderOptions {
        supersample,
        ..Default::default()
    };
    let _warm = render_by_stages(&cloud, &cams, &options, &mut [0.0; 5]);
    let runs = runs.max(1);
    let mut per_stage: Vec<Vec<f64>> = (0..6).map(|_| Vec::with_capacity(runs)).collect();
    for _ in 0..runs {
        let mut times = [0.0; 5];
        std::hint::black_box(render_by_stages(&cloud, &cams, &options, &mut times));
        for (all, t) in per_stage.iter_mut().zip(times) {
            all.push(t);
        }
        per_stage[5].push(times.iter().sum());
    }
    let median = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let m: Vec<f64> = per_stage.iter_mut().map(median).collect();
    StageBenchmark {
        gaussians,
        size,
        supersample,
        views: cams.len(),
        runs,
        threads: rayon::current_num_threads(),
        prepare_s: m[0],
        project_s: m[1],
        sort_s: m[2],
        bin_s: m[3],
        composite_s: m[4],
        total_s: m[5],
    }
}

impl std::fmt::Display for StageBenchmark {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(
            f,
            "{:>8} Gaussians, {} views {}×{} at {}× supersampling, by stage (medians of {}; cpu, {} threads):",
            self.gaussians,
            self.views,
            self.size,
            self.size,
            self.supersample,
            self.runs,
            self.threads
        )?;
        for (name, s) in [
            ("prepare", self.prepare_s),
            ("project + SH", self.project_s),
            ("depth sort", self.sort_s),
            ("binning", self.bin_s),
            ("tiles (cull, composite, reduce)", self.composite_s),
        ] {
            writeln!(f, "  {name:<32} {:8.1} ms", s * 1e3)?;
        }
        write!(f, "  {:<32} {:8.1} ms", "sum", self.total_s * 1e3)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_stages_render_exactly_what_a_render_call_does() {
        let cloud = random_scene(3000, 7);
        for supersample in [1, 3, 4] {
            let cams = cameras(32);
            let options = RenderOptions {
                supersample,
                ..Default::default()
            };
            let mut times = [0.0; 5];
            let staged = render_by_stages(&cloud, &cams, &options, &mut times);
            let whole = crate::render::render(&cloud, &cams, &options);
            assert_eq!(staged.len(), cams.len());
            assert!(staged == whole, "supersampling {supersample}");
            assert!(whole.iter().any(|o| o.alpha.iter().any(|&a| a > 0.5)));
            assert!(times.iter().all(|&t| t > 0.0), "{times:?}");
        }
    }
}

/// Photometric optimisation's speed on this machine: the seeded scene of [`random_scene`]
/// (a degraded copy: every colour grey) fitted to the five views of [`cameras`] rendered
/// from the original, without density control.
#[derive(Debug, Clone, Serialize)]
pub struct OptimizeBenchmark {
    /// Gaussians in the scene.
    pub gaussians: usize,
    /// View size, pixels (square).
    pub size: u32,
    /// Iterations run.
    pub iterations: usize,
    /// Median over the views of the differentiable rasteriser's forward pass, seconds.
    pub forward_s: f64,
    /// Median of its backward pass (compositing and projection), seconds.
    pub backward_s: f64,
    /// Wall time per iteration of `optimize::fit::fit` (forward, loss, backward, Adam).
    pub iteration_s: f64,
    /// PSNR of the five views before and after, dB.
    pub psnr: (f64, f64),
    /// Worker threads.
    pub threads: usize,
    /// The compositor timed ("CPU", "wgpu on …").
    pub compositor: String,
}

/// Runs [`OptimizeBenchmark`], compositing as `compositing` says.
pub fn optimize(
    gaussians: usize,
    size: u32,
    iterations: usize,
    compositing: crate::render::Backend,
) -> Result<OptimizeBenchmark, SplatError> {
    use crate::optimize::Params;
    use crate::optimize::fit::{FitOptions, TargetView, fit};
    use crate::optimize::loss::{LossWeights, photometric, psnr};
    use crate::optimize::raster::{RasterOptions, backward_with, forward, forward_with};
    let compositor = crate::optimize::fit::open_compositor(compositing)?;
    let truth = random_scene(gaussians, 1);
    let cams = cameras(size);
    let raster = RasterOptions::default();
    let p = Params::from_cloud(&truth);
    let views: Vec<TargetView> = cams
        .iter()
        .map(|c| {
            let (f, _) = forward(&p, c, &raster)?;
            Ok(TargetView {
                camera: c.clone(),
                rgb: f.color,
                depth: Some(f.depth),
            })
        })
        .collect::<Result<_, SplatError>>()?;
    let mut cloud = truth.clone();
    for c in &mut cloud.sh {
        *c = [0.0; 3];
    }
    let quality = |cloud: &GaussianCloud| -> Result<f64, SplatError> {
        let q = Params::from_cloud(cloud);
        let mut total = 0.0;
        for v in &views {
            total += psnr(&forward(&q, &v.camera, &raster)?.0.color, &v.rgb);
        }
        Ok(total / views.len() as f64)
    };
    let before = quality(&cloud)?;
    let start = Params::from_cloud(&cloud);
    let (mut fwd, mut bwd) = (Vec::new(), Vec::new());
    for v in &views {
        let t = Instant::now();
        let (frame, tape) = forward_with(&start, &v.camera, &raster, compositor.as_ref())?;
        fwd.push(t.elapsed().as_secs_f64());
        let (_, g) = photometric(&frame, &v.rgb, v.depth.as_deref(), &LossWeights::default());
        let t = Instant::now();
        std::hint::black_box(backward_with(&start, &tape, &g, compositor.as_ref())?);
        bwd.push(t.elapsed().as_secs_f64());
    }
    fwd.sort_by(f64::total_cmp);
    bwd.sort_by(f64::total_cmp);
    let options = FitOptions {
        iterations,
        densify: None,
        sh_every: 1,
        compositing,
        ..FitOptions::default()
    };
    let t = Instant::now();
    fit(&mut cloud, &views, &options, &mut |_, _| {})?;
    let iteration_s = t.elapsed().as_secs_f64() / iterations.max(1) as f64;
    Ok(OptimizeBenchmark {
        gaussians,
        size,
        iterations,
        forward_s: fwd[fwd.len() / 2],
        backward_s: bwd[bwd.len() / 2],
        iteration_s,
        psnr: (before, quality(&cloud)?),
        threads: rayon::current_num_threads(),
        compositor: compositor.describe(),
    })
}

impl std::fmt::Display for OptimizeBenchmark {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{:>8} Gaussians, views {}×{}: forward {:.1} ms, backward {:.1} ms, {:.1} ms an \
             iteration over {} iterations (PSNR {:.1} → {:.1} dB; {}, {} threads)",
            self.gaussians,
            self.size,
            self.size,
            self.forward_s * 1e3,
            self.backward_s * 1e3,
            self.iteration_s * 1e3,
            self.iterations,
            self.psnr.0,
            self.psnr.1,
            self.compositor,
            self.threads
        )
    }
}
