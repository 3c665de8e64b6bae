//! Clouds held in their own frames (an object's, a robot link's) and rendered in the world:
//! [`to_world`] poses the parameters (centres, quaternions and SH coefficients rotated; scales
//! and opacities unchanged) and [`pull_back`] takes gradients with respect to the world-frame
//! copy back to the frame's own parameters, exactly (the transform is linear in each).

use drema_core::geometry::Pose;
use nalgebra::{Matrix3, Matrix4, Quaternion, Vector3, Vector4};

use rayon::prelude::*;

use super::Params;
use crate::sh::ShRotation;

/// `local` (parameters in a frame whose pose in the world is `pose`) in the world frame. The
/// world quaternion is `q_pose ⊗ q_local`, unnormalised as the local one is.
pub fn to_world(local: &Params, pose: &Pose) -> Params {
    to_world_framed(local, &vec![0; local.len()], std::slice::from_ref(pose))
}

/// [`to_world`] for a cloud whose Gaussian `i` is held in frame `frame_of[i]`, posed in the
/// world at `poses[frame_of[i]]` (objects, links: one frame each).
pub fn to_world_framed(local: &Params, frame_of: &[usize], poses: &[Pose]) -> Params {
    let mut out = local.clone();
    pose_in_place(&mut out, frame_of, poses, local.sh_degree);
    out
}

/// Whether `pose` is exactly the identity (a frame that needs no work).
fn is_identity(pose: &Pose) -> bool {
    *pose == Pose::identity()
}

/// [`to_world_framed`] in place, rotating the SH bands up to `degree` only (a render that
/// evaluates no higher band needs no more); Gaussians in identity frames are left as they are.
pub fn pose_in_place(p: &mut Params, frame_of: &[usize], poses: &[Pose], degree: usize) {
    let rotations: Vec<Option<(ShRotation, Quaternion<f64>)>> = poses
        .iter()
        .map(|pose| {
            (!is_identity(pose)).then(|| {
                let r = pose.rotation.to_rotation_matrix().into_inner();
                (
                    ShRotation::new(&r, degree.min(p.sh_degree)),
                    *pose.rotation.quaternion(),
                )
            })
        })
        .collect();
    if rotations.iter().all(Option::is_none) {
        return;
    }
    let k = p.coefficients();
    p.means
        .par_iter_mut()
        .zip(p.rotations.par_iter_mut())
        .zip(p.sh.par_chunks_mut(k))
        .zip(frame_of.par_iter())
        .for_each(|(((m, q), sh), &f)| {
            let Some((rot, qp)) = &rotations[f] else {
                return;
            };
            let w = poses[f] * nalgebra::Point3::from(*m);
            *m = [w.x, w.y, w.z];
            let [x, y, z, s] = *q;
            let r = qp * Quaternion::new(s, x, y, z);
            *q = [r.i, r.j, r.k, r.w];
            rot.apply_f64(sh);
        });
}

/// The left-multiplication matrix of `q` in x, y, z, w order: `q ⊗ b = L b`.
fn left_product(q: &Quaternion<f64>) -> Matrix4<f64> {
    let (x, y, z, w) = (q.i, q.j, q.k, q.w);
    Matrix4::new(
        w, -z, y, x, //
        z, w, -x, y, //
        -y, x, w, z, //
        -x, -y, -z, w,
    )
}

/// Gradients `world` with respect to [`to_world`]'s output, as gradients with respect to its
/// input (the same frame `pose`): `Rᵀ` for centres, the quaternion product's transpose, the
/// SH rotation's transpose.
pub fn pull_back(world: &Params, pose: &Pose) -> Params {
    pull_back_framed(world, &vec![0; world.len()], std::slice::from_ref(pose))
}

/// [`pull_back`] for [`to_world_framed`]: Gaussian `i`'s gradients through the pose of its
/// frame `frame_of[i]`.
pub fn pull_back_framed(world: &Params, frame_of: &[usize], poses: &[Pose]) -> Params {
    let mut out = world.clone();
    pull_back_in_place(&mut out, frame_of, poses, world.sh_degree);
    out
}

/// A frame's transposes: of its rotation, of its SH rotation, of its quaternion product.
type PullBack = (Matrix3<f64>, ShRotation, Matrix4<f64>);

/// [`pull_back_framed`] in place, for a render that evaluated the SH bands up to `degree`
/// (the gradients of higher bands are zero); identity frames are left as they are.
pub fn pull_back_in_place(g: &mut Params, frame_of: &[usize], poses: &[Pose], degree: usize) {
    let rotations: Vec<Option<PullBack>> = poses
        .iter()
        .map(|pose| {
            (!is_identity(pose)).then(|| {
                let r = pose.rotation.to_rotation_matrix().into_inner();
                (
                    r.transpose(),
                    ShRotation::new(&r, degree.min(g.sh_degree)),
                    left_product(pose.rotation.quaternion()).transpose(),
                )
            })
        })
        .collect();
    if rotations.iter().all(Option::is_none) {
        return;
    }
    let k = g.coefficients();
    g.means
        .par_iter_mut()
        .zip(g.rotations.par_iter_mut())
        .zip(g.sh.par_chunks_mut(k))
        .zip(frame_of.par_iter())
        .for_each(|(((m, q), sh), &f)| {
            let Some((rt, rot, lt)) = &rotations[f] else {
                return;
            };
            let v = rt * Vector3::from(*m);
            *m = [v.x, v.y, v.z];
            let r = lt * Vector4::from(*q);
            *q = [r[0], r[1], r[2], r[3]];
            rot.apply_transpose_f64(sh);
        });
}

#[cfg(test)]
mod tests {
    use drema_core::camera::{CameraFrame, PinholeIntrinsics};
    use nalgebra::{Translation3, UnitQuaternion};

    use super::*;
    use crate::cloud::{GaussianCloud, SplatKind};
    use crate::optimize::raster::{FrameGrad, RasterOptions, backward, forward};

    fn local() -> Params {
        let mut p = Params::new(SplatKind::Gaussian3d, 3);
        for i in 0..6 {
            let f = i as f64;
            p.means
                .push([0.05 * (f - 2.5), 0.04 * (f % 3.0 - 1.0), 0.03 * (f % 2.0)]);
            p.log_scales.push([-3.0 + 0.1 * f, -3.1, -2.9 - 0.05 * f]);
            p.rotations.push([0.3 + 0.1 * f, -0.2, 0.5, 0.8 - 0.1 * f]);
            p.opacity_logits.push(0.5 - 0.2 * f);
            for kk in 0..16 {
                let g = kk as f64;
                let scale = if kk == 0 { 1.0 } else { 0.3 };
                p.sh.push(
                    [
                        (0.7 * g + f).sin(),
                        (1.3 * g - f).cos(),
                        (0.4 * g * f).sin(),
                    ]
                    .map(|v| v * scale),
                );
            }
        }
        p
    }

    fn pose() -> Pose {
        Pose::from_parts(
            Translation3::new(0.02, -0.03, 1.1),
            UnitQuaternion::from_euler_angles(0.4, -0.7, 1.2),
        )
    }

    fn camera() -> CameraFrame {
        CameraFrame {
            name: "c".into(),
            t_world_camera: Pose::identity(),
            intrinsics: PinholeIntrinsics::new(80.0, 80.0, 23.5, 17.5),
            width: 48,
            height: 36,
        }
    }

    fn weights() -> FrameGrad {
        let n = 48 * 36;
        FrameGrad {
            color: (0..n)
                .map(|i| [0, 1, 2].map(|c| ((i * 7 + c * 3) as f64 * 0.37).sin()))
                .collect(),
            alpha: (0..n).map(|i| (i as f64 * 0.11).cos()).collect(),
            depth: (0..n).map(|i| (i as f64 * 0.05).sin()).collect(),
            normal: Vec::new(),
        }
    }

    fn loss(p: &Params, w: &FrameGrad) -> f64 {
        let (f, _) = forward(&to_world(p, &pose()), &camera(), &RasterOptions::default()).unwrap();
        (0..f.alpha.len())
            .map(|i| {
                (0..3).map(|c| w.color[i][c] * f.color[i][c]).sum::<f64>()
                    + w.alpha[i] * f.alpha[i]
                    + w.depth[i] * f.depth[i]
            })
            .sum()
    }

    #[test]
    fn the_world_copy_is_the_cloud_transform() {
        let p = local();
        let mut cloud = GaussianCloud::new(SplatKind::Gaussian3d, 3);
        cloud.means = vec![[0.0; 3]; p.len()];
        cloud.log_scales = vec![[0.0; 3]; p.len()];
        cloud.rotations = vec![[0.0; 4]; p.len()];
        cloud.opacity_logits = vec![0.0; p.len()];
        cloud.sh = vec![[0.0; 3]; p.sh.len()];
        let mut unit = p.clone();
        for q in &mut unit.rotations {
            let n = q.iter().map(|v| v * v).sum::<f64>().sqrt();
            *q = q.map(|v| v / n);
        }
        unit.write_to(&mut cloud);
        cloud.transform(&pose(), None);
        let world = Params::from_cloud(&cloud);
        let ours = to_world(&unit, &pose());
        for i in 0..p.len() {
            for a in 0..3 {
                assert!((world.means[i][a] - ours.means[i][a]).abs() < 1e-6);
            }
            for a in 0..4 {
                assert!((world.rotations[i][a] - ours.rotations[i][a]).abs() < 1e-6);
            }
        }
        for (a, b) in world.sh.iter().zip(&ours.sh) {
            for c in 0..3 {
                assert!((a[c] - b[c]).abs() < 1e-5, "{a:?} vs {b:?}");
            }
        }
    }

    #[test]
    fn pulled_back_gradients_match_finite_differences_in_the_local_frame() {
        let p = local();
        let w = weights();
        let world = to_world(&p, &pose());
        let (_, tape) = forward(&world, &camera(), &RasterOptions::default()).unwrap();
        assert!(tape.splat_count() == p.len(), "every Gaussian is in view");
        let g = pull_back(&backward(&world, &tape, &w), &pose());
        let size = |v: &[[f64; 3]]| v.iter().flatten().map(|x| x.abs()).sum::<f64>();
        assert!(
            size(&g.means) > 1e-3 && size(&g.sh) > 1e-3,
            "the loss sees the cloud"
        );
        let h = 1e-6;
        let fd = |set: &dyn Fn(&mut Params, f64)| {
            let (mut a, mut b) = (p.clone(), p.clone());
            set(&mut a, h);
            set(&mut b, -h);
            (loss(&a, &w) - loss(&b, &w)) / (2.0 * h)
        };
        let close = |analytic: f64, numeric: f64, what: &str| {
            assert!(
                (analytic - numeric).abs() <= 1e-4 * numeric.abs().max(1e-2),
                "{what}: {analytic} vs {numeric}"
            );
        };
        for i in 0..p.len() {
            for a in 0..3 {
                close(g.means[i][a], fd(&|q, e| q.means[i][a] += e), "mean");
            }
            for a in 0..4 {
                close(
                    g.rotations[i][a],
                    fd(&|q, e| q.rotations[i][a] += e),
                    "rotation",
                );
            }
            for kk in [1, 4, 9, 15] {
                for c in 0..3 {
                    let at = i * 16 + kk;
                    close(g.sh[at][c], fd(&|q, e| q.sh[at][c] += e), "sh");
                }
            }
        }
    }
}
