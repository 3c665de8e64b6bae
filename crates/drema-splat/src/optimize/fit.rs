//! Photometric optimisation of a cloud against posed RGB(-D) views, as 3DGS trains: one view
//! per iteration in a seeded random order, the loss of [`super::loss`], Adam with the 3DGS
//! per-parameter learning rates (the position's decaying exponentially from 1.6·10⁻⁴ to
//! 1.6·10⁻⁶ times the scene extent), the SH degree grown by one every `sh_every` iterations,
//! and 3DGS's adaptive density control: over the densification window, every `densify_every`
//! iterations, Gaussians whose mean view-space gradient exceeds the threshold are cloned
//! (small ones) or split in two (large ones, σ / 1.6, centres drawn from the Gaussian), within
//! a Gaussian budget (the largest gradients first), and those with opacity below 0.005 are
//! pruned. Labels (object, background, robot link) go with every clone and split.

use drema_core::camera::CameraFrame;
use drema_core::geometry::Pose;
use nalgebra::{Matrix3, Quaternion, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use rayon::prelude::*;

use super::Params;
use super::gpu::WgpuCompositor;
use super::loss::{LossValue, LossWeights, normal_consistency, photometric};
use super::raster::{Compositor, CpuCompositor, RasterOptions, backward_with, forward_with};
use super::rigid::{pose_in_place, pull_back_in_place};
use crate::SplatError;
use crate::cloud::{GaussianCloud, SplatKind};
use crate::render::Backend;

/// One posed target view: RGB in 0–1 and depth in metres (0 = none), row-major at the
/// camera's resolution.
#[derive(Debug, Clone)]
pub struct TargetView {
    /// The camera (`T_world_camera`, pinhole).
    pub camera: CameraFrame,
    /// RGB, 0–1.
    pub rgb: Vec<[f64; 3]>,
    /// Depth, metres; 0 where the sensor has none.
    pub depth: Option<Vec<f64>>,
}

/// Adam learning rates per parameter kind (3DGS's defaults).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LearningRates {
    /// Position, at the start and at the end (× the scene extent), decayed exponentially.
    pub position: (f64, f64),
    /// SH degree-0 coefficients.
    pub sh_dc: f64,
    /// Higher SH coefficients.
    pub sh_rest: f64,
    /// Opacity logits.
    pub opacity: f64,
    /// Log-scales.
    pub scaling: f64,
    /// Quaternions.
    pub rotation: f64,
}

impl Default for LearningRates {
    fn default() -> Self {
        Self {
            position: (1.6e-4, 1.6e-6),
            sh_dc: 2.5e-3,
            sh_rest: 2.5e-3 / 20.0,
            opacity: 0.05,
            scaling: 5e-3,
            rotation: 1e-3,
        }
    }
}

/// Adaptive density control (3DGS's clone/split by gradient threshold and opacity pruning).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Densify {
    /// First and last iteration of the window, as fractions of the run (3DGS: 500 and 15 000
    /// of 30 000).
    pub window: (f64, f64),
    /// Iterations between two densifications (3DGS: 100).
    pub every: usize,
    /// Mean view-space (NDC) gradient above which a Gaussian is densified (3DGS: 0.0002).
    pub grad_threshold: f64,
    /// Gaussians whose largest σ is at most this fraction of the scene extent are cloned, the
    /// others split (3DGS: 0.01).
    pub percent_dense: f64,
    /// Opacity below which a Gaussian is pruned (3DGS: 0.005).
    pub min_opacity: f64,
    /// The most Gaussians the cloud may hold.
    pub max_gaussians: usize,
}

impl Default for Densify {
    fn default() -> Self {
        Self {
            window: (500.0 / 30_000.0, 0.5),
            every: 100,
            grad_threshold: 2e-4,
            percent_dense: 0.01,
            min_opacity: 0.005,
            max_gaussians: 1_000_000,
        }
    }
}

/// Settings of [`fit`].
#[derive(Debug, Clone, PartialEq)]
pub struct FitOptions {
    /// Iterations (one view each).
    pub iterations: usize,
    /// Adam learning rates.
    pub lr: LearningRates,
    /// Loss weights.
    pub loss: LossWeights,
    /// Iterations between two SH degree increments (from 0 to the cloud's degree).
    pub sh_every: usize,
    /// Density control, or none.
    pub densify: Option<Densify>,
    /// The renderer's near/far planes and background.
    pub raster: RasterOptions,
    /// Seed of the view order and the split samples.
    pub seed: u64,
    /// Mip-Splatting's 3D smoothing filter, its `s` (0.2; 0: none): every Gaussian is fitted
    /// and kept convolved with an isotropic Gaussian of σ = √s · z / f at the finest sampling
    /// any training view has of it (its nearest view's pixel footprint), so that no detail
    /// finer than the views could see is fitted — what otherwise shows as speckle in a view
    /// closer than the scan's (a wrist camera). Measured (docs/splats.md): PyBullet's pick_cup
    /// frames 28.2 → 28.6 dB, its wrist camera 25.5 → 27.7 dB, at −0.1 dB on held-out scan
    /// views and 5 % more time. The filter is baked into the scales at the end.
    pub filter_3d: f64,
    /// 2DGS: the depth–normal consistency ([`LossWeights::normal`]) applies from this
    /// fraction of the iterations on (2DGS: 7 000 of 30 000).
    pub normal_from: f64,
    /// Where the rasteriser composites and runs its backward pass ([`open_compositor`]):
    /// [`Backend::Cpu`] by default. [`Backend::Auto`] (`build --fit-backend`'s default) takes a GPU when wgpu
    /// finds one, but finding out loads the Vulkan driver into the process — Mesa's lavapipe
    /// brings its own LLVM, and PyTorch's triton crashed on import in the same process after
    /// it — so a library caller asks for it.
    pub compositing: Backend,
}

/// The compositor `backend` names (the renderer's choice, [`Backend`]): `Cpu` the
/// [`CpuCompositor`] (rayon, f64), `Wgpu` the [`WgpuCompositor`] (WGSL, f32) on the first
/// adapter wgpu finds (lavapipe included; an error without one), `Auto` wgpu when its adapter
/// is a GPU and the CPU otherwise (lavapipe composites more slowly than the CPU compositor:
/// docs/performance.md).
pub fn open_compositor(backend: Backend) -> Result<Box<dyn Compositor>, SplatError> {
    Ok(match backend {
        Backend::Cpu => Box::new(CpuCompositor),
        Backend::Wgpu => Box::new(WgpuCompositor::new()?),
        Backend::Auto => match WgpuCompositor::new() {
            Ok(g) if !g.is_cpu_adapter() => Box::new(g),
            Ok(g) => {
                log::info!(
                    "photometric optimisation on the CPU: wgpu's adapter {} is a CPU driver",
                    g.adapter()
                );
                Box::new(CpuCompositor)
            }
            Err(e) => {
                log::info!("photometric optimisation on the CPU: {e}");
                Box::new(CpuCompositor)
            }
        },
    })
}

impl Default for FitOptions {
    fn default() -> Self {
        Self {
            iterations: 1000,
            lr: LearningRates::default(),
            loss: LossWeights::default(),
            sh_every: 250,
            densify: Some(Densify::default()),
            raster: RasterOptions::default(),
            seed: 0,
            filter_3d: 0.2,
            normal_from: 7.0 / 30.0,
            compositing: Backend::Cpu,
        }
    }
}

/// What [`fit`] did.
#[derive(Debug, Clone, PartialEq)]
pub struct FitReport {
    /// Iterations run.
    pub iterations: usize,
    /// Gaussians before and after.
    pub gaussians: (usize, usize),
    /// Clones, splits and prunes over the run.
    pub cloned: usize,
    /// Gaussians split.
    pub split: usize,
    /// Gaussians pruned.
    pub pruned: usize,
    /// The loss of the first and the last 10 % of iterations, averaged.
    pub first_loss: f64,
    /// See `first_loss`.
    pub last_loss: f64,
    /// Wall time, seconds.
    pub seconds: f64,
    /// The compositor that ran ([`super::raster::Compositor::describe`]; empty when nothing
    /// was fitted).
    pub compositor: String,
}

/// Adam's moments for every parameter, in the layout of [`Params`].
struct Adam {
    m: Params,
    v: Params,
    step: i32,
}

const BETA1: f64 = 0.9;
const BETA2: f64 = 0.999;
const EPS: f64 = 1e-15;

fn adam_update(x: &mut f64, g: f64, m: &mut f64, v: &mut f64, lr: f64, c1: f64, c2: f64) {
    *m = BETA1 * *m + (1.0 - BETA1) * g;
    *v = BETA2 * *v + (1.0 - BETA2) * g * g;
    *x -= lr * (*m / c1) / ((*v / c2).sqrt() + EPS);
}

impl Adam {
    fn new(p: &Params) -> Self {
        Self {
            m: p.zeros_like(),
            v: p.zeros_like(),
            step: 0,
        }
    }

    /// One step over every parameter, each kind at its learning rate.
    fn step(&mut self, p: &mut Params, g: &Params, lr: &LearningRates, position_lr: f64) {
        self.step += 1;
        let c1 = 1.0 - BETA1.powi(self.step);
        let c2 = 1.0 - BETA2.powi(self.step);
        let update = |x: &mut [f64], g: &[f64], m: &mut [f64], v: &mut [f64], rate: f64| {
            x.par_iter_mut()
                .zip(g.par_iter())
                .zip(m.par_iter_mut())
                .zip(v.par_iter_mut())
                .with_min_len(4096)
                .for_each(|(((x, g), m), v)| adam_update(x, *g, m, v, rate, c1, c2));
        };
        let (m, v) = (&mut self.m, &mut self.v);
        update(
            p.means.as_flattened_mut(),
            g.means.as_flattened(),
            m.means.as_flattened_mut(),
            v.means.as_flattened_mut(),
            position_lr,
        );
        update(
            p.log_scales.as_flattened_mut(),
            g.log_scales.as_flattened(),
            m.log_scales.as_flattened_mut(),
            v.log_scales.as_flattened_mut(),
            lr.scaling,
        );
        update(
            p.rotations.as_flattened_mut(),
            g.rotations.as_flattened(),
            m.rotations.as_flattened_mut(),
            v.rotations.as_flattened_mut(),
            lr.rotation,
        );
        update(
            &mut p.opacity_logits,
            &g.opacity_logits,
            &mut m.opacity_logits,
            &mut v.opacity_logits,
            lr.opacity,
        );
        // Per Gaussian, its first coefficient (DC) at one rate and the rest at another.
        let k = p.coefficients();
        p.sh.par_chunks_mut(k)
            .zip(g.sh.par_chunks(k))
            .zip(m.sh.par_chunks_mut(k))
            .zip(v.sh.par_chunks_mut(k))
            .with_min_len(256)
            .for_each(|(((x, g), m), v)| {
                for j in 0..k {
                    let rate = if j == 0 { lr.sh_dc } else { lr.sh_rest };
                    for c in 0..3 {
                        adam_update(
                            &mut x[j][c],
                            g[j][c],
                            &mut m[j][c],
                            &mut v[j][c],
                            rate,
                            c1,
                            c2,
                        );
                    }
                }
            });
    }
}

/// The scene extent of 3DGS: 1.1 × the largest distance of a camera centre from their mean.
fn extent(views: &[TargetView]) -> f64 {
    let centres: Vec<Vector3<f64>> = views
        .iter()
        .map(|v| v.camera.t_world_camera.translation.vector)
        .collect();
    let mean = centres.iter().sum::<Vector3<f64>>() / centres.len().max(1) as f64;
    let r = centres
        .iter()
        .map(|c| (c - mean).norm())
        .fold(0.0, f64::max);
    1.1 * r.max(1e-3)
}

/// The Gaussians `keep` of `q` (indices, in order), then a copy of Gaussian `src` for every
/// `(src, mean, log_scale)` of `extra` with that centre and scale — or, with `fresh`, zeros
/// (the optimiser's moments of a new Gaussian).
fn gather(
    q: &Params,
    keep: &[usize],
    extra: &[(usize, [f64; 3], [f64; 3])],
    fresh: bool,
) -> Params {
    let k = q.coefficients();
    let mut out = Params::new(q.kind, q.sh_degree);
    let push = |out: &mut Params, i: usize| {
        out.means.push(q.means[i]);
        out.log_scales.push(q.log_scales[i]);
        out.rotations.push(q.rotations[i]);
        out.opacity_logits.push(q.opacity_logits[i]);
        out.sh.extend_from_slice(&q.sh[i * k..(i + 1) * k]);
    };
    for &i in keep {
        push(&mut out, i);
    }
    for &(src, mean, log_scale) in extra {
        if fresh {
            out.means.push([0.0; 3]);
            out.log_scales.push([0.0; 3]);
            out.rotations.push([0.0; 4]);
            out.opacity_logits.push(0.0);
            out.sh.extend(std::iter::repeat_n([0.0; 3], k));
        } else {
            push(&mut out, src);
            let last = out.len() - 1;
            out.means[last] = mean;
            out.log_scales[last] = log_scale;
        }
    }
    out
}

/// Keeps the Gaussians `keep` and appends `extra` (see [`gather`]) in the parameters, the
/// optimiser's moments and the tags (part and label) of every Gaussian.
fn rebuild(
    p: &mut Params,
    adam: &mut Adam,
    tags: &mut Vec<Tag>,
    keep: &[usize],
    extra: &[(usize, [f64; 3], [f64; 3])],
) {
    *p = gather(p, keep, extra, false);
    adam.m = gather(&adam.m, keep, extra, true);
    adam.v = gather(&adam.v, keep, extra, true);
    let mut out: Vec<Tag> = keep.iter().map(|&i| tags[i]).collect();
    out.extend(extra.iter().map(|&(src, _, _)| tags[src]));
    *tags = out;
}

/// The 3D filter's σ² of every Gaussian of `p` (see [`FitOptions::filter_3d`]): `s · (z/f)²`
/// at the view that samples it finest among those whose image (with a 15 % margin) it falls
/// in, its frames posed as that view has them; Gaussians no view sees take the largest σ².
fn filter_variances(
    p: &Params,
    frame_of: &[usize],
    poses: &[Vec<Pose>],
    views: &[TargetView],
    s: f64,
) -> Vec<f64> {
    let finest: Vec<f64> = (0..p.len())
        .into_par_iter()
        .with_min_len(1024)
        .map(|i| {
            let m = nalgebra::Point3::from(p.means[i]);
            let mut best = f64::INFINITY;
            for (v, view) in views.iter().enumerate() {
                let cam = &view.camera;
                let Some((uv, z)) = cam.project_world(&(poses[v][frame_of[i]] * m)) else {
                    continue;
                };
                let (w, h) = (cam.width as f64, cam.height as f64);
                let inside = (-0.15 * w..=1.15 * w).contains(&uv.x)
                    && (-0.15 * h..=1.15 * h).contains(&uv.y);
                if z > 1e-3 && inside {
                    best = best.min(z / cam.intrinsics.fx.max(cam.intrinsics.fy));
                }
            }
            best
        })
        .collect();
    let largest = finest
        .iter()
        .copied()
        .filter(|f| f.is_finite())
        .fold(0.0, f64::max);
    finest
        .iter()
        .map(|&f| {
            s * if f.is_finite() {
                f * f
            } else {
                largest * largest
            }
        })
        .collect()
}

/// The axes a Gaussian of `kind` uses: a surfel's two, a 3D Gaussian's three.
fn used_axes(kind: SplatKind) -> usize {
    if kind == SplatKind::Surfel2d { 2 } else { 3 }
}

/// `log_scales` with the 3D filter of variances `var` convolved in: σ' = √(σ² + var) on
/// every axis a Gaussian uses (a surfel's two).
fn filtered(log_scales: &mut [[f64; 3]], var: &[f64], kind: SplatKind) {
    let used = used_axes(kind);
    log_scales
        .par_iter_mut()
        .zip(var.par_iter())
        .with_min_len(4096)
        .for_each(|(l, &v)| {
            for x in &mut l[..used] {
                *x = 0.5 * ((2.0 * *x).exp() + v).ln();
            }
        });
}

/// Where a Gaussian belongs while it is fitted: its part, its label there (0 without labels)
/// and the index of its frame in the run's frame table.
#[derive(Debug, Clone, Copy)]
struct Tag {
    part: usize,
    label: u16,
    frame: usize,
}

/// One part of a scene, held in its own frames while it is fitted: an object in its body
/// frame, the robot in its link frames, the background in the world frame.
pub struct Part<'a> {
    /// The Gaussians, each in the frame its label selects.
    pub cloud: &'a mut GaussianCloud,
    /// `T_world_frame` in view `view` (an index into the views) of the frame of the Gaussians
    /// labelled `label` (0 for a cloud without labels).
    pub pose: Box<dyn Fn(usize, u16) -> Pose + 'a>,
}

impl std::fmt::Debug for Part<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Part")
            .field("gaussians", &self.cloud.len())
            .finish_non_exhaustive()
    }
}

/// Optimises `cloud` (world frame) in place against `views` (world frame, pinhole cameras);
/// `progress` is called after every iteration with its number and loss. Errors name a view
/// whose image does not match its camera's size, or a cloud the rasteriser refuses.
pub fn fit(
    cloud: &mut GaussianCloud,
    views: &[TargetView],
    options: &FitOptions,
    progress: &mut dyn FnMut(usize, &LossValue),
) -> Result<FitReport, SplatError> {
    let mut parts = [Part {
        cloud,
        pose: Box::new(|_, _| Pose::identity()),
    }];
    fit_parts(&mut parts, views, options, progress)
}

/// [`fit`] for a scene of parts held in their own frames and posed per view (a link seen in
/// several postures gets one appearance): every iteration renders the parts together in the
/// world at that view's poses and takes the gradients back to each part's frames, so
/// densified Gaussians stay in the frame (and keep the label) of the one they came from.
/// [`FitReport::gaussians`] counts all parts. The parts must share the splat kind and the SH
/// degree.
pub fn fit_parts(
    parts: &mut [Part<'_>],
    views: &[TargetView],
    options: &FitOptions,
    progress: &mut dyn FnMut(usize, &LossValue),
) -> Result<FitReport, SplatError> {
    let started = std::time::Instant::now();
    for (i, v) in views.iter().enumerate() {
        let n = v.camera.width as usize * v.camera.height as usize;
        if v.rgb.len() != n || v.depth.as_ref().is_some_and(|d| d.len() != n) {
            return Err(SplatError::Invalid {
                file: format!("view {i} ({})", v.camera.name),
                problem: format!(
                    "{} RGB pixels for a {}×{} camera",
                    v.rgb.len(),
                    v.camera.width,
                    v.camera.height
                ),
            });
        }
    }
    let before: usize = parts.iter().map(|q| q.cloud.len()).sum();
    if let Some(q) = parts.iter().find(|q| {
        q.cloud.kind != parts[0].cloud.kind || q.cloud.sh_degree != parts[0].cloud.sh_degree
    }) {
        return Err(SplatError::Invalid {
            file: "the fitted scene".into(),
            problem: format!(
                "its parts differ in kind or SH degree ({:?} degree {} and {:?} degree {})",
                parts[0].cloud.kind, parts[0].cloud.sh_degree, q.cloud.kind, q.cloud.sh_degree
            ),
        });
    }
    if views.is_empty() || options.iterations == 0 || before == 0 {
        return Ok(FitReport {
            iterations: 0,
            gaussians: (before, before),
            cloned: 0,
            split: 0,
            pruned: 0,
            first_loss: 0.0,
            last_loss: 0.0,
            seconds: 0.0,
            compositor: String::new(),
        });
    }
    // One parameter set for all parts, each Gaussian tagged with its part and frame.
    let mut p = Params::new(parts[0].cloud.kind, parts[0].cloud.sh_degree);
    let mut tags = Vec::with_capacity(before);
    let mut frames: Vec<(usize, u16)> = Vec::new();
    for (part, q) in parts.iter().enumerate() {
        p.append(Params::from_cloud(q.cloud));
        for i in 0..q.cloud.len() {
            let label = q.cloud.labels.as_ref().map_or(0, |l| l[i]);
            let frame = match frames.iter().position(|&f| f == (part, label)) {
                Some(f) => f,
                None => {
                    frames.push((part, label));
                    frames.len() - 1
                }
            };
            tags.push(Tag { part, label, frame });
        }
    }
    let compositor = open_compositor(options.compositing)?;
    let mut adam = Adam::new(&p);
    let scale = extent(views);
    let mut rng = ChaCha8Rng::seed_from_u64(options.seed);
    let mut order: Vec<usize> = Vec::new();
    let n_iter = options.iterations;
    let (mut grad_sum, mut grad_count) = (vec![0.0; p.len()], vec![0u32; p.len()]);
    let (mut cloned, mut split, mut pruned) = (0, 0, 0);
    let mut losses = Vec::with_capacity(n_iter);
    let (lr0, lr1) = options.lr.position;
    let window = options.densify.map(|d| {
        (
            (d.window.0 * n_iter as f64) as usize,
            (d.window.1 * n_iter as f64) as usize,
        )
    });
    // The world-frame copy of the parameters, and each Gaussian's frame (reused buffers).
    let mut posed = p.zeros_like();
    let mut frame_of: Vec<usize> = Vec::new();
    // The 3D filter: every view's frame poses, and each Gaussian's σ² (after every
    // densification again).
    let filter = options.filter_3d > 0.0;
    let view_poses: Vec<Vec<Pose>> = if filter {
        (0..views.len())
            .map(|v| {
                frames
                    .iter()
                    .map(|&(part, label)| (parts[part].pose)(v, label))
                    .collect()
            })
            .collect()
    } else {
        Vec::new()
    };
    let variances = |p: &Params, tags: &[Tag]| {
        let frame_of: Vec<usize> = tags.iter().map(|t| t.frame).collect();
        filter_variances(p, &frame_of, &view_poses, views, options.filter_3d)
    };
    let mut var = if filter {
        variances(&p, &tags)
    } else {
        Vec::new()
    };
    for it in 0..n_iter {
        if order.is_empty() {
            order = (0..views.len()).collect();
            for i in (1..order.len()).rev() {
                order.swap(i, rng.random_range(0..=i));
            }
        }
        let at = order.pop().expect("refilled");
        let view = &views[at];
        let raster = RasterOptions {
            sh_degree: (it / options.sh_every.max(1)).min(p.sh_degree),
            ..options.raster.clone()
        };
        // The parts in the world at this view's poses (a cloud in the world frame as it is).
        let poses: Vec<Pose> = frames
            .iter()
            .map(|&(part, label)| (parts[part].pose)(at, label))
            .collect();
        let moved = poses.iter().any(|q| *q != Pose::identity());
        if moved || filter {
            posed.copy_from(&p);
        }
        if filter {
            filtered(&mut posed.log_scales, &var, p.kind);
        }
        if moved {
            frame_of.clear();
            frame_of.extend(tags.iter().map(|t| t.frame));
            pose_in_place(&mut posed, &frame_of, &poses, raster.sh_degree);
        }
        let world = if moved || filter { &posed } else { &p };
        let (frame, tape) = forward_with(world, &view.camera, &raster, compositor.as_ref())?;
        let (mut value, mut frame_grad) =
            photometric(&frame, &view.rgb, view.depth.as_deref(), &options.loss);
        let lambda = options.loss.normal;
        if p.kind == SplatKind::Surfel2d
            && lambda > 0.0
            && it as f64 >= options.normal_from * n_iter as f64
        {
            let k = &view.camera.intrinsics;
            value.normal = normal_consistency(&frame, k, lambda, &mut frame_grad);
            value.total += lambda * value.normal;
        }
        let (mut g, screen) = backward_with(world, &tape, &frame_grad, compositor.as_ref())?;
        if moved {
            pull_back_in_place(&mut g, &frame_of, &poses, raster.sh_degree);
        }
        if filter {
            // ∂σ'/∂log σ = σ² / σ'² (σ' = √(σ² + var)).
            let used = used_axes(p.kind);
            g.log_scales
                .par_iter_mut()
                .zip(p.log_scales.par_iter())
                .zip(var.par_iter())
                .with_min_len(4096)
                .for_each(|((g, l), &v)| {
                    for a in 0..used {
                        let s2 = (2.0 * l[a]).exp();
                        g[a] *= s2 / (s2 + v);
                    }
                });
        }
        for (i, s) in screen {
            grad_sum[i] += s;
            grad_count[i] += 1;
        }
        let t = it as f64 / (n_iter.max(2) - 1) as f64;
        let position_lr = scale * (lr0.ln() * (1.0 - t) + lr1.ln() * t).exp();
        adam.step(&mut p, &g, &options.lr, position_lr);
        losses.push(value.total);
        progress(it, &value);
        let (Some(d), Some((from, until))) = (options.densify, window) else {
            continue;
        };
        if it < from || it > until || (it + 1) % d.every.max(1) != 0 {
            continue;
        }
        // Densify: candidates by mean view-space gradient, largest first, within the budget.
        let mut candidates: Vec<(usize, f64)> = (0..p.len())
            .filter(|&i| grad_count[i] > 0)
            .map(|i| (i, grad_sum[i] / grad_count[i] as f64))
            .filter(|&(_, g)| g > d.grad_threshold)
            .collect();
        candidates.sort_by(|a, b| b.1.total_cmp(&a.1));
        let room = d.max_gaussians.saturating_sub(p.len());
        candidates.truncate(room);
        let mut split_away = vec![false; p.len()];
        let mut extra = Vec::new();
        for &(i, _) in &candidates {
            let s = p.log_scales[i].map(f64::exp);
            let used = used_axes(p.kind);
            let largest = s[..used].iter().fold(0.0f64, |a, &b| a.max(b));
            if largest <= d.percent_dense * scale {
                extra.push((i, p.means[i], p.log_scales[i]));
                cloned += 1;
            } else {
                // Two samples from the Gaussian, each with σ / 1.6; the original goes.
                let q = p.rotations[i];
                let r: Matrix3<f64> =
                    UnitQuaternion::new_normalize(Quaternion::new(q[3], q[0], q[1], q[2]))
                        .to_rotation_matrix()
                        .into_inner();
                let log_scale = p.log_scales[i].map(|v| v - 1.6f64.ln());
                for _ in 0..2 {
                    let z: [f64; 3] = std::array::from_fn(|a| {
                        if a < used {
                            let n: f64 = StandardNormal.sample(&mut rng);
                            n * s[a]
                        } else {
                            0.0
                        }
                    });
                    let offset = r * Vector3::from(z);
                    let m = p.means[i];
                    extra.push((
                        i,
                        [m[0] + offset.x, m[1] + offset.y, m[2] + offset.z],
                        log_scale,
                    ));
                }
                split_away[i] = true;
                split += 1;
            }
        }
        // Prune: transparent ones, and the split originals.
        let keep: Vec<usize> = (0..p.len())
            .filter(|&i| {
                let o = 1.0 / (1.0 + (-p.opacity_logits[i]).exp());
                !split_away[i] && o >= d.min_opacity
            })
            .collect();
        pruned += p.len() - keep.len() - split_away.iter().filter(|&&s| s).count();
        rebuild(&mut p, &mut adam, &mut tags, &keep, &extra);
        grad_sum = vec![0.0; p.len()];
        grad_count = vec![0; p.len()];
        if filter {
            var = variances(&p, &tags);
        }
    }
    // The filter baked in: what was fitted is what is kept.
    if filter {
        filtered(&mut p.log_scales, &var, p.kind);
    }
    // Back into the parts, each with its own Gaussians in order.
    for (part, q) in parts.iter_mut().enumerate() {
        let mine: Vec<usize> = (0..p.len()).filter(|&i| tags[i].part == part).collect();
        gather(&p, &mine, &[], false).write_to(q.cloud);
        if q.cloud.labels.is_some() {
            q.cloud.labels = Some(mine.iter().map(|&i| tags[i].label).collect());
        }
    }
    let after: usize = parts.iter().map(|q| q.cloud.len()).sum();
    let tenth = (n_iter / 10).max(1);
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    Ok(FitReport {
        iterations: n_iter,
        gaussians: (before, after),
        cloned,
        split,
        pruned,
        first_loss: mean(&losses[..tenth]),
        last_loss: mean(&losses[n_iter - tenth..]),
        seconds: started.elapsed().as_secs_f64(),
        compositor: compositor.describe(),
    })
}

#[cfg(test)]
mod tests;
