//! The photometric loss of 3DGS and its gradient: `(1 − λ) L1 + λ (1 − SSIM)` on RGB (λ = 0.2,
//! SSIM with the 11 × 11 Gaussian window of σ = 1.5 and zero padding, as the 3DGS reference
//! code computes it), plus `w_depth · L1` on the expected depth where the target depth is
//! valid (> 0). Means over pixels (and channels), so the values are those 3DGS reports.

// Pixel loops index several images at once.
#![allow(clippy::needless_range_loop)]

use nalgebra::Vector3;

use super::raster::{Frame, FrameGrad};

/// SSIM's stabilising constants for values in 0–1.
const C1: f64 = 0.01 * 0.01;
const C2: f64 = 0.03 * 0.03;
/// The window: 11 taps of a Gaussian with σ = 1.5, normalised.
const RADIUS: usize = 5;

fn window() -> [f64; 2 * RADIUS + 1] {
    let mut w = [0.0; 2 * RADIUS + 1];
    for (i, v) in w.iter_mut().enumerate() {
        let x = i as f64 - RADIUS as f64;
        *v = (-x * x / (2.0 * 1.5 * 1.5)).exp();
    }
    let s: f64 = w.iter().sum();
    w.map(|v| v / s)
}

/// The separable Gaussian filter with zero padding, `width × height` row-major (symmetric, so
/// it is its own adjoint).
fn blur(x: &[f64], width: usize, height: usize) -> Vec<f64> {
    let rows = blur_pass(x, width, height, true);
    blur_pass(&rows, width, height, false)
}

/// One 1-D pass of [`blur`], along x or along y.
fn blur_pass(x: &[f64], width: usize, height: usize, along_x: bool) -> Vec<f64> {
    let w = window();
    let (stride, len) = if along_x { (1, width) } else { (width, height) };
    let mut out = vec![0.0; x.len()];
    for y in 0..height {
        for i in 0..width {
            let at = y * width + i;
            let pos = if along_x { i } else { y };
            let mut acc = 0.0;
            for (k, wk) in w.iter().enumerate() {
                let j = pos as isize + k as isize - RADIUS as isize;
                if j >= 0 && (j as usize) < len {
                    acc += wk * x[at - pos * stride + j as usize * stride];
                }
            }
            out[at] = acc;
        }
    }
    out
}

/// Mean SSIM of one channel `x` (rendered) against `y` (target), and ∂SSIM/∂x.
fn ssim_channel(x: &[f64], y: &[f64], width: usize, height: usize) -> (f64, Vec<f64>) {
    let n = x.len();
    let sq = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(u, v)| u * v).collect::<Vec<_>>();
    let (mx, my) = (blur(x, width, height), blur(y, width, height));
    let (exx, eyy, exy) = (
        blur(&sq(x, x), width, height),
        blur(&sq(y, y), width, height),
        blur(&sq(x, y), width, height),
    );
    let mut total = 0.0;
    // ∂S/∂μx, ∂S/∂E[x²], ∂S/∂E[xy] per pixel (divided by n: the mean).
    let (mut d_mx, mut d_exx, mut d_exy) = (vec![0.0; n], vec![0.0; n], vec![0.0; n]);
    for i in 0..n {
        let (ux, uy) = (mx[i], my[i]);
        let (vx, vy, cxy) = (exx[i] - ux * ux, eyy[i] - uy * uy, exy[i] - ux * uy);
        let (a1, a2) = (2.0 * ux * uy + C1, 2.0 * cxy + C2);
        let (b1, b2) = (ux * ux + uy * uy + C1, vx + vy + C2);
        let s = a1 * a2 / (b1 * b2);
        total += s;
        let ds_dux = 2.0 * uy * a2 / (b1 * b2) - s * 2.0 * ux / b1;
        let ds_dcxy = 2.0 * a1 / (b1 * b2);
        let ds_dvx = -s / b2;
        // vx = E[x²] − μx², cxy = E[xy] − μx μy.
        d_mx[i] = (ds_dux - 2.0 * ux * ds_dvx - uy * ds_dcxy) / n as f64;
        d_exx[i] = ds_dvx / n as f64;
        d_exy[i] = ds_dcxy / n as f64;
    }
    let (g_mx, g_exx, g_exy) = (
        blur(&d_mx, width, height),
        blur(&d_exx, width, height),
        blur(&d_exy, width, height),
    );
    let grad = (0..n)
        .map(|i| g_mx[i] + 2.0 * x[i] * g_exx[i] + y[i] * g_exy[i])
        .collect();
    (total / n as f64, grad)
}

/// Loss weights.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LossWeights {
    /// λ of D-SSIM (3DGS: 0.2).
    pub ssim: f64,
    /// Weight of the depth L1 (metres) where the target has depth.
    pub depth: f64,
    /// 2DGS: weight of the depth–normal consistency ([`normal_consistency`]; 2DGS: 0.05),
    /// from [`super::fit::FitOptions::normal_from`] of the iterations on. 3DGS has none.
    pub normal: f64,
}

impl Default for LossWeights {
    fn default() -> Self {
        Self {
            ssim: 0.2,
            depth: 0.1,
            normal: 0.05,
        }
    }
}

/// One view's loss terms.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LossValue {
    /// The weighted total.
    pub total: f64,
    /// Mean absolute RGB error.
    pub l1: f64,
    /// Mean SSIM over the channels.
    pub ssim: f64,
    /// Mean absolute depth error where the target has depth, metres (0 where none has).
    pub depth_l1: f64,
    /// 2DGS: the depth–normal consistency's mean error (0 where it is not applied).
    pub normal: f64,
}

/// The loss of `frame` against the target `rgb` (0–1, row-major) and `depth` (metres, 0 =
/// none; or no depth term), and its gradient with respect to the frame's images.
pub fn photometric(
    frame: &Frame,
    rgb: &[[f64; 3]],
    depth: Option<&[f64]>,
    weights: &LossWeights,
) -> (LossValue, FrameGrad) {
    let (w, h) = (frame.width, frame.height);
    let n = w * h;
    let mut grad = FrameGrad::zeros(w, h);
    let lambda = weights.ssim;
    let mut l1 = 0.0;
    for i in 0..n {
        for ch in 0..3 {
            let d = frame.color[i][ch] - rgb[i][ch];
            l1 += d.abs();
            grad.color[i][ch] = (1.0 - lambda) * d.signum() / (3 * n) as f64;
        }
    }
    l1 /= (3 * n) as f64;
    let mut ssim = 0.0;
    if lambda > 0.0 {
        for ch in 0..3 {
            let x: Vec<f64> = frame.color.iter().map(|c| c[ch]).collect();
            let y: Vec<f64> = rgb.iter().map(|c| c[ch]).collect();
            let (s, g) = ssim_channel(&x, &y, w, h);
            ssim += s / 3.0;
            for i in 0..n {
                grad.color[i][ch] -= lambda * g[i] / 3.0;
            }
        }
    }
    let mut depth_l1 = 0.0;
    if let (Some(target), true) = (depth, weights.depth > 0.0) {
        let valid = target.iter().filter(|&&d| d > 0.0).count();
        if valid > 0 {
            for i in (0..n).filter(|&i| target[i] > 0.0) {
                let d = frame.depth[i] - target[i];
                depth_l1 += d.abs();
                grad.depth[i] = weights.depth * d.signum() / valid as f64;
            }
            depth_l1 /= valid as f64;
        }
    }
    let total = (1.0 - lambda) * l1 + lambda * (1.0 - ssim) + weights.depth * depth_l1;
    (
        LossValue {
            total,
            l1,
            ssim,
            depth_l1,
            normal: 0.0,
        },
        grad,
    )
}

/// 2DGS's depth–normal consistency, added into `grad`: `weight · Σ (1 − N·Ñ) / (w h)` over
/// the pixels whose four neighbours have depth, where N is the frame's composited surfel
/// normal and Ñ the normal of the expected-depth map there — the cross product of its
/// back-projected points' central differences along the rows and the columns (camera frame,
/// `camera`'s pinhole intrinsics), normalised and scaled by the pixel's alpha (held
/// constant), as 2DGS computes it. Gradients go into both the normals and the depths.
/// Returns the term's mean error `Σ (1 − N·Ñ) / (w h)`, unweighted; 0 for a frame without
/// normals (3DGS).
pub fn normal_consistency(
    frame: &Frame,
    camera: &drema_core::camera::PinholeIntrinsics,
    weight: f64,
    grad: &mut FrameGrad,
) -> f64 {
    let (w, h) = (frame.width, frame.height);
    let n = w * h;
    if frame.normal.len() != n || w < 3 || h < 3 {
        return 0.0;
    }
    if grad.normal.len() != n {
        grad.normal = vec![[0.0; 3]; n];
    }
    let ray = |i: usize| {
        Vector3::new(
            ((i % w) as f64 - camera.cx) / camera.fx,
            ((i / w) as f64 - camera.cy) / camera.fy,
            1.0,
        )
    };
    let point = |i: usize| ray(i) * frame.depth[i];
    let scale = weight / n as f64;
    let mut error = 0.0;
    for y in 1..h - 1 {
        for x in 1..w - 1 {
            let i = y * w + x;
            let (up, down, left, right) = (i - w, i + w, i - 1, i + 1);
            if [up, down, left, right]
                .iter()
                .any(|&j| frame.depth[j] <= 0.0)
            {
                continue;
            }
            let a = point(down) - point(up);
            let b = point(right) - point(left);
            let c = a.cross(&b);
            let len = c.norm();
            if len <= 0.0 {
                continue;
            }
            let unit = c / len;
            let alpha = frame.alpha[i];
            let rendered = Vector3::from(frame.normal[i]);
            error += 1.0 - alpha * rendered.dot(&unit);
            if weight == 0.0 {
                continue;
            }
            for ch in 0..3 {
                grad.normal[i][ch] -= scale * alpha * unit[ch];
            }
            let g_unit = -scale * alpha * rendered;
            let g_c = (g_unit - unit * unit.dot(&g_unit)) / len;
            let g_a = b.cross(&g_c);
            let g_b = g_c.cross(&a);
            grad.depth[down] += ray(down).dot(&g_a);
            grad.depth[up] -= ray(up).dot(&g_a);
            grad.depth[right] += ray(right).dot(&g_b);
            grad.depth[left] -= ray(left).dot(&g_b);
        }
    }
    error / n as f64
}

/// Mean SSIM of two RGB images (0–1, row-major), the 3DGS evaluation metric.
pub fn ssim(a: &[[f64; 3]], b: &[[f64; 3]], width: usize, height: usize) -> f64 {
    (0..3)
        .map(|ch| {
            let x: Vec<f64> = a.iter().map(|c| c[ch]).collect();
            let y: Vec<f64> = b.iter().map(|c| c[ch]).collect();
            ssim_channel(&x, &y, width, height).0
        })
        .sum::<f64>()
        / 3.0
}

/// PSNR in dB of two RGB images in 0–1.
pub fn psnr(a: &[[f64; 3]], b: &[[f64; 3]]) -> f64 {
    let mse: f64 = a
        .iter()
        .zip(b)
        .map(|(x, y)| (0..3).map(|c| (x[c] - y[c]).powi(2)).sum::<f64>())
        .sum::<f64>()
        / (3 * a.len()).max(1) as f64;
    -10.0 * mse.max(1e-20).log10()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn image(width: usize, height: usize, seed: u64) -> Vec<[f64; 3]> {
        let mut s = seed;
        let mut next = move || {
            s = s.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1);
            (s >> 11) as f64 / (1u64 << 53) as f64
        };
        (0..width * height)
            .map(|i| {
                let (x, y) = ((i % width) as f64, (i / width) as f64);
                let smooth = 0.5 + 0.3 * (0.3 * x).sin() * (0.2 * y).cos();
                [0, 1, 2].map(|c| smooth + 0.1 * next() - 0.05 * c as f64)
            })
            .collect()
    }

    #[test]
    fn ssim_of_an_image_with_itself_is_one_and_psnr_is_high() {
        let a = image(23, 17, 1);
        assert!((ssim(&a, &a, 23, 17) - 1.0).abs() < 1e-12);
        assert!(psnr(&a, &a) > 190.0);
        let b = image(23, 17, 2);
        let s = ssim(&a, &b, 23, 17);
        assert!(s < 0.95 && s > 0.0, "{s}");
    }

    #[test]
    fn the_depth_normal_term_is_zero_on_a_plane_and_its_gradient_matches_finite_differences() {
        use drema_core::camera::PinholeIntrinsics;
        let (w, h) = (15, 11);
        let k = PinholeIntrinsics::new(20.0, 22.0, 7.2, 4.9);
        // A tilted plane z = 1 + 0.2 x' + 0.1 y' seen with its own normal: no error.
        let n = w * h;
        let ray = |i: usize| {
            Vector3::new(
                ((i % w) as f64 - k.cx) / k.fx,
                ((i / w) as f64 - k.cy) / k.fy,
                1.0,
            )
        };
        // The plane n·X = d with n = (0.2, 0.1, −1) (facing the camera), d = −1.
        let plane = Vector3::new(0.2, 0.1, -1.0);
        let depth: Vec<f64> = (0..n).map(|i| -1.0 / plane.dot(&ray(i))).collect();
        let unit = plane.normalize();
        let frame = Frame {
            width: w,
            height: h,
            color: vec![[0.0; 3]; n],
            alpha: vec![1.0; n],
            depth,
            normal: vec![[unit.x, unit.y, unit.z]; n],
        };
        let mut grad = FrameGrad::zeros(w, h);
        let e = normal_consistency(&frame, &k, 1.0, &mut grad);
        assert!(e.abs() < 1e-12, "a plane seen with its own normal: {e}");
        // A bumpy surface, normals and alphas off: against central differences.
        let mut frame = frame;
        for i in 0..n {
            frame.depth[i] *= 1.0 + 0.03 * ((i * 13 % 7) as f64 - 3.0) / 3.0;
            frame.normal[i] = [0.3 * ((i % 5) as f64 - 2.0), 0.2 * ((i % 3) as f64), -0.8];
            frame.alpha[i] = 0.5 + 0.05 * (i % 9) as f64;
        }
        frame.depth[3 * w + 4] = 0.0; // no depth: its neighbours are left out
        let weight = 0.7;
        let mut grad = FrameGrad::zeros(w, h);
        let e = normal_consistency(&frame, &k, weight, &mut grad);
        assert!(e > 0.0);
        let eval = |f: &Frame| weight * normal_consistency(f, &k, 0.0, &mut FrameGrad::zeros(w, h));
        let step = 1e-6;
        for i in [w + 1, 2 * w + 5, 5 * w + 7, 9 * w + 12, 3 * w + 5] {
            let (mut a, mut b) = (frame.clone(), frame.clone());
            a.depth[i] += step;
            b.depth[i] -= step;
            let fd = (eval(&a) - eval(&b)) / (2.0 * step);
            assert!(
                (fd - grad.depth[i]).abs() <= 1e-6 * fd.abs().max(1e-2),
                "depth {i}: {fd} vs {}",
                grad.depth[i]
            );
            for ch in 0..3 {
                let (mut a, mut b) = (frame.clone(), frame.clone());
                a.normal[i][ch] += step;
                b.normal[i][ch] -= step;
                let fd = (eval(&a) - eval(&b)) / (2.0 * step);
                assert!((fd - grad.normal[i][ch]).abs() < 1e-8, "normal {i}/{ch}");
            }
        }
        assert_eq!(
            grad.normal[3 * w + 5],
            [0.0; 3],
            "a neighbour without depth"
        );
    }

    #[test]
    fn the_loss_gradient_matches_finite_differences() {
        let (w, h) = (19, 13);
        let target = image(w, h, 3);
        let rendered = image(w, h, 4);
        let mut depth_target: Vec<f64> = (0..w * h).map(|i| 1.0 + 0.01 * (i % 7) as f64).collect();
        depth_target[5] = 0.0; // no depth there
        let frame = Frame {
            width: w,
            height: h,
            color: rendered,
            alpha: vec![1.0; w * h],
            depth: (0..w * h)
                .map(|i| 1.0031 + 0.013 * (i % 5) as f64)
                .collect(),
            normal: Vec::new(),
        };
        let weights = LossWeights {
            ssim: 0.2,
            depth: 0.5,
            normal: 0.0,
        };
        let (value, grad) = photometric(&frame, &target, Some(&depth_target), &weights);
        assert!(value.total > 0.0 && value.depth_l1 > 0.0);
        let h_ = 1e-6;
        let eval = |f: &Frame| {
            photometric(f, &target, Some(&depth_target), &weights)
                .0
                .total
        };
        for i in [0, 7, 40, 100, w * h - 1] {
            for ch in 0..3 {
                let (mut a, mut b) = (frame.clone(), frame.clone());
                a.color[i][ch] += h_;
                b.color[i][ch] -= h_;
                let fd = (eval(&a) - eval(&b)) / (2.0 * h_);
                let g = grad.color[i][ch];
                assert!(
                    (fd - g).abs() <= 1e-6 * fd.abs().max(1e-3),
                    "{i}/{ch}: {fd} vs {g}"
                );
            }
            let (mut a, mut b) = (frame.clone(), frame.clone());
            a.depth[i] += h_;
            b.depth[i] -= h_;
            let fd = (eval(&a) - eval(&b)) / (2.0 * h_);
            assert!((fd - grad.depth[i]).abs() < 1e-6, "depth {i}");
        }
        assert_eq!(grad.depth[5], 0.0, "no depth, no gradient");
    }
}
