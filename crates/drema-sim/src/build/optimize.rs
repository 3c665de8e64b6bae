//! Step 6d, with [`BuildOptions::optimize`]: the photometric optimisation of the world's
//! Gaussians against the scan's own views ([`drema_splat::optimize::fit`]). Objects are fitted
//! in their body frames at their scan poses, the background in the world frame, and the robot
//! in its link frames at every view's own joint state, so a link seen in several postures gets
//! one appearance. Every `holdout_every`-th view is kept out of the fit and measured before
//! and after (PSNR, SSIM, depth error): the figures the manifest records.

use drema_core::geometry::Pose;
use drema_splat::cloud::GaussianCloud;
use drema_splat::optimize::Params;
use drema_splat::optimize::fit::{FitOptions, Part, TargetView, fit_parts};
use drema_splat::optimize::loss::{psnr, ssim};
use drema_splat::optimize::raster::forward;
use drema_splat::optimize::rigid::to_world_framed;

use crate::world::{OptimizeRecord, ViewQuality, WorldObject};

use super::options::*;
use super::robot::RobotPostures;
use super::views::View;

/// `cloud` with its SH coefficients padded with zeros (or cut) to `degree`, labels kept.
fn with_degree(cloud: &GaussianCloud, degree: usize) -> GaussianCloud {
    let mut out = GaussianCloud::new(cloud.kind, degree);
    crate::world::append(&mut out, cloud, degree);
    if cloud.labels.is_none() {
        out.labels = None;
    }
    out
}

/// A scan view as a fitting target at 1/`downscale` of its resolution: RGB box-filtered, depth
/// the mean of the valid samples of each block (0 where none is), intrinsics scaled about the
/// pixel centres.
fn target(view: &View, downscale: u32) -> TargetView {
    let s = downscale.max(1);
    let (w, h) = (view.rgb.width() / s, view.rgb.height() / s);
    let mut camera = view.camera.clone();
    if s > 1 {
        let k = &mut camera.intrinsics;
        let f = s as f64;
        k.fx /= f;
        k.fy /= f;
        k.cx = (k.cx + 0.5) / f - 0.5;
        k.cy = (k.cy + 0.5) / f - 0.5;
        camera.width = w;
        camera.height = h;
    }
    let mut rgb = Vec::with_capacity((w * h) as usize);
    let mut depth = Vec::with_capacity((w * h) as usize);
    for y in 0..h {
        for x in 0..w {
            let (mut c, mut d, mut valid) = ([0.0f64; 3], 0.0f64, 0u32);
            for dy in 0..s {
                for dx in 0..s {
                    let (u, v) = (x * s + dx, y * s + dy);
                    if let Some(p) = view.rgb.pixel(u, v) {
                        for a in 0..3 {
                            c[a] += p[a] as f64 / 255.0;
                        }
                    }
                    if let Some(z) = view.depth.depth(u, v) {
                        d += z as f64;
                        valid += 1;
                    }
                }
            }
            let n = (s * s) as f64;
            rgb.push(c.map(|v| v / n));
            depth.push(if valid > 0 { d / valid as f64 } else { 0.0 });
        }
    }
    TargetView {
        camera,
        rgb,
        depth: Some(depth),
    }
}

/// The median colour of the views' pixels without depth (every 4th), or none where fewer than
/// 1 % of the pixels lack depth.
fn far_colour(views: &[(usize, TargetView)]) -> Option<[f64; 3]> {
    let mut channels: [Vec<f64>; 3] = Default::default();
    let mut total = 0usize;
    for (_, v) in views {
        let depth = v.depth.as_deref().unwrap_or(&[]);
        for (i, &z) in depth.iter().enumerate().step_by(4) {
            total += 1;
            if z <= 0.0 {
                for (a, c) in channels.iter_mut().enumerate() {
                    c.push(v.rgb[i][a]);
                }
            }
        }
    }
    if channels[0].len() * 100 < total.max(1) {
        return None;
    }
    Some(std::array::from_fn(|a| {
        let c = &mut channels[a];
        let mid = c.len() / 2;
        *c.select_nth_unstable_by(mid, f64::total_cmp).1
    }))
}

/// The clouds of a scene in their frames with the pose of each frame per view.
type Posed<'a> = Vec<(&'a GaussianCloud, Box<dyn Fn(usize, u16) -> Pose + 'a>)>;

/// A part's parameters in its frames, the frame of each Gaussian, and the label of each frame.
type Local = (Params, Vec<usize>, Vec<u16>);

/// Each part's parameters, converted once for every view it is composed at.
fn locals(parts: &Posed<'_>) -> Vec<Local> {
    parts
        .iter()
        .map(|(cloud, _)| {
            let labels: Vec<u16> = (0..cloud.len())
                .map(|i| cloud.labels.as_ref().map_or(0, |l| l[i]))
                .collect();
            let mut frames: Vec<u16> = labels.clone();
            frames.sort_unstable();
            frames.dedup();
            let frame_of: Vec<usize> = labels
                .iter()
                .map(|l| frames.binary_search(l).expect("listed"))
                .collect();
            (Params::from_cloud(cloud), frame_of, frames)
        })
        .collect()
}

/// The parts composed in the world at view `view`'s poses.
fn compose(parts: &Posed<'_>, locals: &[Local], view: usize) -> Params {
    let mut out = Params::new(locals[0].0.kind, locals[0].0.sh_degree);
    for ((_, pose), (local, frame_of, frames)) in parts.iter().zip(locals) {
        let poses: Vec<Pose> = frames.iter().map(|&l| pose(view, l)).collect();
        out.append(to_world_framed(local, frame_of, &poses));
    }
    out
}

/// The mean PSNR, SSIM and depth error of the scene against `targets` (with their indices
/// into the scan's views, for the poses).
fn measure(
    parts: &Posed<'_>,
    targets: &[(usize, TargetView)],
    fit: &FitOptions,
) -> Result<Option<ViewQuality>, BuildError> {
    if targets.is_empty() {
        return Ok(None);
    }
    let (mut p, mut s, mut d, mut depth_views) = (0.0, 0.0, 0.0, 0usize);
    let locals = locals(parts);
    for (view, t) in targets {
        let world = compose(parts, &locals, *view);
        let (frame, _) = forward(&world, &t.camera, &fit.raster).map_err(crate::SimError::from)?;
        p += psnr(&frame.color, &t.rgb);
        s += ssim(&frame.color, &t.rgb, frame.width, frame.height);
        let depth = t.depth.as_deref().unwrap_or(&[]);
        let (mut err, mut n) = (0.0, 0usize);
        for (i, &z) in depth.iter().enumerate() {
            if z > 0.0 && frame.alpha[i] > 0.5 {
                err += (frame.depth[i] - z).abs();
                n += 1;
            }
        }
        if n > 0 {
            d += err / n as f64;
            depth_views += 1;
        }
    }
    let k = targets.len() as f64;
    Ok(Some(ViewQuality {
        psnr: p / k,
        ssim: s / k,
        depth_error: if depth_views > 0 {
            d / depth_views as f64
        } else {
            0.0
        },
    }))
}

/// Optimises the objects', the background's and the robot's Gaussians against the scan's
/// views (see the module documentation). Background Gaussians under objects (labelled with
/// the object: hidden while the object stands there) are left as they are. Views with lens
/// distortion are left out with a warning.
#[allow(clippy::too_many_arguments)]
pub(super) fn optimize_world(
    views: &[View],
    postures: Option<&RobotPostures>,
    objects: &mut [WorldObject],
    background: &mut GaussianCloud,
    robot: Option<&mut GaussianCloud>,
    options: &OptimizeOptions,
    warnings: &mut Vec<String>,
    say: &mut dyn FnMut(BuildStage, usize, usize, String),
) -> Result<OptimizeRecord, BuildError> {
    let started = std::time::Instant::now();
    let degree = options.sh_degree.min(3);
    let distorted = views
        .iter()
        .filter(|v| {
            !matches!(
                v.camera.intrinsics.distortion,
                drema_core::camera::Distortion::None
            )
        })
        .count();
    if distorted > 0 {
        warnings.push(format!(
            "{distorted} views have lens distortion: the optimisation leaves them out \
             (its rasteriser is pinhole)"
        ));
    }
    let (mut train, mut held) = (Vec::new(), Vec::new());
    for (i, v) in views.iter().enumerate() {
        if !matches!(
            v.camera.intrinsics.distortion,
            drema_core::camera::Distortion::None
        ) {
            continue;
        }
        // Held-out views are measured at full resolution, whatever the fit's.
        if options.holdout_every > 0 && i % options.holdout_every == 0 {
            held.push((i, target(v, 1)));
        } else {
            train.push((i, target(v, options.downscale)));
        }
    }
    // What the scan sees beyond the world (pixels without depth) is the renders' background.
    let mut fit = options.fit.clone();
    if let Some(c) = far_colour(&train) {
        fit.raster.background = c;
    }
    let fit = &fit;
    // The hidden table patches stay out; everything else is raised to the SH degree.
    let labelled = background.labels.is_some();
    let patch = |i: usize| background.labels.as_ref().is_some_and(|l| l[i] != 0);
    let patches = crate::world::subset(background, patch);
    let mut visible = with_degree(&crate::world::subset(background, |i| !patch(i)), degree);
    for o in objects.iter_mut() {
        o.gaussians = with_degree(&o.gaussians, degree);
    }
    let mut robot_cloud = robot.as_ref().map(|r| with_degree(r, degree));
    let object_poses: Vec<Pose> = objects.iter().map(|o| o.pose).collect();
    let link_pose = |view: usize, label: u16| {
        postures.map_or(Pose::identity(), |p| {
            p.at(view)
                .links
                .get(label as usize)
                .map_or(Pose::identity(), |(_, t)| *t)
        })
    };
    let before_count = visible.len()
        + objects.iter().map(|o| o.gaussians.len()).sum::<usize>()
        + robot_cloud.as_ref().map_or(0, |r| r.len());
    let quality = |visible: &GaussianCloud,
                   objects: &[WorldObject],
                   robot: Option<&GaussianCloud>|
     -> Result<Option<ViewQuality>, BuildError> {
        let mut parts: Posed = vec![(visible, Box::new(|_, _| Pose::identity()))];
        for (o, pose) in objects.iter().zip(&object_poses) {
            parts.push((&o.gaussians, Box::new(move |_, _| *pose)));
        }
        if let Some(r) = robot {
            parts.push((r, Box::new(link_pose)));
        }
        measure(&parts, &held, fit)
    };
    say(
        BuildStage::Optimize,
        0,
        options.fit.iterations,
        format!("{} training views, {} held out", train.len(), held.len()),
    );
    let before = quality(&visible, objects, robot_cloud.as_ref())?;
    let targets: Vec<TargetView> = train.iter().map(|(_, t)| t.clone()).collect();
    let index: Vec<usize> = train.iter().map(|(i, _)| *i).collect();
    let report = {
        let mut parts: Vec<Part> = vec![Part {
            cloud: &mut visible,
            pose: Box::new(|_, _| Pose::identity()),
        }];
        for (o, pose) in objects.iter_mut().zip(&object_poses) {
            parts.push(Part {
                cloud: &mut o.gaussians,
                pose: Box::new(move |_, _| *pose),
            });
        }
        if let Some(r) = robot_cloud.as_mut() {
            let index = &index;
            parts.push(Part {
                cloud: r,
                pose: Box::new(move |t, label| link_pose(index[t], label)),
            });
        }
        let total = options.fit.iterations;
        let mut last = std::time::Instant::now();
        fit_parts(&mut parts, &targets, fit, &mut |it, loss| {
            if last.elapsed().as_millis() >= 250 || it + 1 == total {
                last = std::time::Instant::now();
                say(
                    BuildStage::Optimize,
                    it + 1,
                    total,
                    format!("loss {:.4}, L1 {:.4}", loss.total, loss.l1),
                );
            }
        })
        .map_err(crate::SimError::from)?
    };
    let after = quality(&visible, objects, robot_cloud.as_ref())?;
    // The background again: the fitted Gaussians and the patches under objects.
    let mut merged = visible;
    if labelled && merged.labels.is_none() {
        merged.labels = Some(vec![0; merged.len()]);
    }
    crate::world::append(&mut merged, &patches, degree);
    if !labelled {
        merged.labels = None;
    }
    *background = merged;
    if let (Some(r), Some(fitted)) = (robot, robot_cloud) {
        *r = fitted;
    }
    let record = OptimizeRecord {
        iterations: report.iterations,
        seconds: started.elapsed().as_secs_f64(),
        gaussians: (before_count, report.gaussians.1),
        train_views: train.len(),
        held_out_views: held.len(),
        downscale: options.downscale.max(1),
        sh_degree: degree,
        compositor: report.compositor.clone(),
        before,
        after,
    };
    if let Some(line) = record.held_out_summary() {
        say(
            BuildStage::Optimize,
            record.iterations,
            record.iterations,
            line,
        );
    }
    Ok(record)
}
