//! The differentiable rasteriser against the reference renderer (forward) and against
//! central finite differences in f64 (backward), for 3DGS and 2DGS, on seeded random scenes.

use drema_core::camera::{CameraFrame, PinholeIntrinsics};
use drema_core::geometry::Pose;
use nalgebra::{Translation3, UnitQuaternion, Vector3};

use super::*;
use crate::cloud::{GaussianCloud, SplatKind};
use crate::render::{RenderOptions, render};

/// A small deterministic generator (SplitMix64) for seeded scenes.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
    }

    fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.next()
    }

    fn normal(&mut self) -> f64 {
        let (u, v) = (self.next().max(1e-12), self.next());
        (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
    }
}

const W: u32 = 40;
const H: u32 = 30;

/// A camera 0.3 m beside the world origin, turned a little, looking along about +z.
fn camera() -> CameraFrame {
    CameraFrame {
        name: "test".into(),
        t_world_camera: Pose::from_parts(
            Translation3::new(0.05, -0.03, -0.2),
            UnitQuaternion::from_euler_angles(0.08, -0.05, 0.3),
        ),
        intrinsics: PinholeIntrinsics::new(52.0, 50.0, 19.3, 14.6),
        width: W,
        height: H,
    }
}

/// `n` Gaussians (or surfels) in front of [`camera`], SH degree 3, opacities 0.2–0.9.
fn scene(kind: SplatKind, n: usize, seed: u64) -> Params {
    let mut rng = Rng(seed);
    let mut p = Params::new(kind, 3);
    for _ in 0..n {
        p.means.push([
            rng.uniform(-0.35, 0.35),
            rng.uniform(-0.25, 0.25),
            rng.uniform(0.9, 1.8),
        ]);
        let third = if kind == SplatKind::Surfel2d {
            0.0
        } else {
            rng.uniform(-3.3, -2.3)
        };
        p.log_scales
            .push([rng.uniform(-3.3, -2.3), rng.uniform(-3.3, -2.3), third]);
        p.rotations
            .push([rng.normal(), rng.normal(), rng.normal(), rng.normal()]);
        let o: f64 = rng.uniform(0.2, 0.9);
        p.opacity_logits.push((o / (1.0 - o)).ln());
        for k in 0..16 {
            let scale = if k == 0 { 1.0 } else { 0.3 };
            p.sh.push([0, 1, 2].map(|_| rng.normal() * scale));
        }
    }
    p
}

fn options() -> RasterOptions {
    RasterOptions {
        background: [0.2, 0.4, 0.1],
        ..RasterOptions::default()
    }
}

fn cloud(p: &Params) -> GaussianCloud {
    let mut c = GaussianCloud::new(p.kind, p.sh_degree);
    for i in 0..p.len() {
        let k = p.coefficients();
        let sh: Vec<[f32; 3]> = p.sh[i * k..(i + 1) * k]
            .iter()
            .map(|c| c.map(|v| v as f32))
            .collect();
        c.push(
            p.means[i].map(|v| v as f32),
            p.log_scales[i].map(|v| v as f32),
            p.rotations[i].map(|v| v as f32),
            p.opacity_logits[i] as f32,
            &sh,
            None,
        );
    }
    c
}

#[test]
fn the_forward_pass_renders_what_the_reference_renderer_does() {
    for kind in [SplatKind::Gaussian3d, SplatKind::Surfel2d] {
        let p = scene(kind, 60, 7);
        let (frame, tape) = forward(&p, &camera(), &options()).unwrap();
        assert!(tape.splat_count() > 40, "{kind:?}: the scene is in view");
        let reference = &render(
            &cloud(&p),
            &[camera()],
            &RenderOptions {
                background: [0.2, 0.4, 0.1],
                ..RenderOptions::native()
            },
        )[0];
        let n = frame.alpha.len();
        let (mut worst, mut off) = (0.0f64, 0);
        for i in 0..n {
            let mut d = (frame.alpha[i] - reference.alpha[i] as f64).abs();
            for ch in 0..3 {
                d = d.max((frame.color[i][ch] - reference.color[i][ch] as f64).abs());
            }
            if reference.alpha[i] > 0.05 {
                let dd = (frame.depth[i] - reference.depth_expected[i] as f64).abs();
                d = d.max(dd / frame.depth[i]);
            }
            worst = worst.max(d);
            off += usize::from(d > 1e-4);
        }
        // f32 against f64: an alpha at the 1/255 threshold may fall either side.
        assert!(
            off * 100 <= n,
            "{kind:?}: {off} of {n} pixels differ by > 1e-4"
        );
        assert!(worst < 2e-2, "{kind:?}: worst difference {worst}");
        let covered = frame.alpha.iter().filter(|&&a| a > 0.1).count();
        assert!(covered * 3 > n, "{kind:?}: {covered} of {n} pixels covered");
    }
}

/// A random linear loss of the four images: Σ wc·colour + wa·alpha + wd·depth + wn·normal
/// (the normal is 2DGS's only).
fn loss_weights(seed: u64) -> FrameGrad {
    let mut rng = Rng(seed);
    let n = (W * H) as usize;
    FrameGrad {
        color: (0..n)
            .map(|_| [0, 1, 2].map(|_| rng.uniform(-1.0, 1.0)))
            .collect(),
        alpha: (0..n).map(|_| rng.uniform(-1.0, 1.0)).collect(),
        depth: (0..n).map(|_| rng.uniform(-1.0, 1.0)).collect(),
        normal: (0..n)
            .map(|_| [0, 1, 2].map(|_| rng.uniform(-1.0, 1.0)))
            .collect(),
    }
}

fn loss(p: &Params, g: &FrameGrad) -> f64 {
    let (f, _) = forward(p, &camera(), &options()).unwrap();
    let mut l = 0.0;
    for i in 0..f.alpha.len() {
        for ch in 0..3 {
            l += g.color[i][ch] * f.color[i][ch];
        }
        l += g.alpha[i] * f.alpha[i] + g.depth[i] * f.depth[i];
        if let Some(n) = f.normal.get(i) {
            for ch in 0..3 {
                l += g.normal[i][ch] * n[ch];
            }
        }
    }
    l
}

/// Every parameter's analytic gradient against a central difference; returns the worst
/// relative error per parameter kind (errors relative to the kind's largest gradient where
/// the gradient itself is tiny).
fn check_gradients(kind: SplatKind, n: usize, seed: u64, sh_degree: usize) -> [(String, f64); 5] {
    let p = scene(kind, n, seed);
    let weights = loss_weights(seed + 1);
    let opts = RasterOptions {
        sh_degree,
        ..options()
    };
    let (_, tape) = forward(&p, &camera(), &opts).unwrap();
    let g = backward(&p, &tape, &weights);
    let lossf = |q: &Params| {
        let (f, _) = forward(q, &camera(), &opts).unwrap();
        let mut l = 0.0;
        for i in 0..f.alpha.len() {
            for ch in 0..3 {
                l += weights.color[i][ch] * f.color[i][ch];
            }
            l += weights.alpha[i] * f.alpha[i] + weights.depth[i] * f.depth[i];
            if let Some(n) = f.normal.get(i) {
                for ch in 0..3 {
                    l += weights.normal[i][ch] * n[ch];
                }
            }
        }
        l
    };
    let h = 1e-6;
    let fd = |set: &dyn Fn(&mut Params, f64)| {
        let (mut a, mut b) = (p.clone(), p.clone());
        set(&mut a, h);
        set(&mut b, -h);
        (lossf(&a) - lossf(&b)) / (2.0 * h)
    };
    let worst = |pairs: Vec<(f64, f64)>| {
        let scale = pairs.iter().fold(0.0f64, |m, (a, _)| m.max(a.abs()));
        assert!(
            scale > 0.0,
            "{kind:?}: some gradient of every kind is non-zero"
        );
        pairs.iter().fold(0.0f64, |m, (a, f)| {
            m.max((a - f).abs() / a.abs().max(f.abs()).max(1e-3 * scale))
        })
    };
    let k = p.coefficients();
    let used = (sh_degree + 1) * (sh_degree + 1);
    let mut means = Vec::new();
    let mut scales = Vec::new();
    let mut rots = Vec::new();
    let mut opac = Vec::new();
    let mut shs = Vec::new();
    for i in 0..n {
        for a in 0..3 {
            means.push((g.means[i][a], fd(&|q, e| q.means[i][a] += e)));
            if kind == SplatKind::Gaussian3d || a < 2 {
                scales.push((g.log_scales[i][a], fd(&|q, e| q.log_scales[i][a] += e)));
            }
        }
        for a in 0..4 {
            rots.push((g.rotations[i][a], fd(&|q, e| q.rotations[i][a] += e)));
        }
        opac.push((g.opacity_logits[i], fd(&|q, e| q.opacity_logits[i] += e)));
        for kk in [0, 1, 5, 12, 15] {
            for ch in 0..3 {
                let analytic = g.sh[i * k + kk][ch];
                if kk >= used {
                    assert_eq!(analytic, 0.0, "coefficients beyond the degree get none");
                    continue;
                }
                shs.push((analytic, fd(&|q, e| q.sh[i * k + kk][ch] += e)));
            }
        }
    }
    [
        ("means".to_string(), worst(means)),
        ("log_scales".to_string(), worst(scales)),
        ("rotations".to_string(), worst(rots)),
        ("opacity_logits".to_string(), worst(opac)),
        ("sh".to_string(), worst(shs)),
    ]
}

#[test]
fn gaussian_gradients_match_finite_differences() {
    for (name, err) in check_gradients(SplatKind::Gaussian3d, 8, 21, 3) {
        assert!(err < 1e-3, "3DGS {name}: relative error {err:.2e}");
    }
}

#[test]
fn surfel_gradients_match_finite_differences() {
    for (name, err) in check_gradients(SplatKind::Surfel2d, 8, 33, 3) {
        assert!(err < 1e-3, "2DGS {name}: relative error {err:.2e}");
    }
}

#[test]
fn a_lower_active_sh_degree_differentiates_only_its_coefficients() {
    for (name, err) in check_gradients(SplatKind::Gaussian3d, 5, 45, 1) {
        assert!(
            err < 1e-3,
            "3DGS, degree 1, {name}: relative error {err:.2e}"
        );
    }
}

#[test]
fn bad_parameters_and_distorted_cameras_are_refused() {
    let mut p = scene(SplatKind::Gaussian3d, 3, 1);
    p.opacity_logits.pop();
    let e = forward(&p, &camera(), &options()).unwrap_err();
    assert!(e.to_string().contains("2 opacities"), "{e}");
    let p = scene(SplatKind::Gaussian3d, 3, 1);
    let mut c = camera();
    c.intrinsics.distortion = drema_core::camera::Distortion::from_ros("plumb_bob", &[0.1; 5])
        .expect("a distortion model");
    let e = forward(&p, &c, &options()).unwrap_err();
    assert!(e.to_string().contains("pinhole"), "{e}");
}

#[test]
fn the_loss_is_differentiable_through_a_translation_of_the_whole_scene() {
    // Σ over Gaussians of ∂L/∂μ is the derivative of moving every Gaussian together.
    let p = scene(SplatKind::Gaussian3d, 20, 5);
    let w = loss_weights(6);
    let (_, tape) = forward(&p, &camera(), &options()).unwrap();
    let g = backward(&p, &tape, &w);
    let total: Vector3<f64> = g.means.iter().map(|m| Vector3::from(*m)).sum();
    let h = 1e-6;
    for a in 0..3 {
        let shift = |e: f64| {
            let mut q = p.clone();
            for m in &mut q.means {
                m[a] += e;
            }
            loss(&q, &w)
        };
        let fd = (shift(h) - shift(-h)) / (2.0 * h);
        assert!(
            (fd - total[a]).abs() <= 1e-4 * fd.abs().max(1.0),
            "axis {a}: {fd} vs {}",
            total[a]
        );
    }
}
