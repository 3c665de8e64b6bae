//! Gaussian clouds in structure-of-arrays form, and their rigid transforms (spherical harmonics
//! rotated too).

use drema_core::geometry::Pose;
use nalgebra::{Point3, Quaternion, UnitQuaternion};

use crate::SplatError;
use crate::sh::{ShRotation, coefficient_count};

/// 3D Gaussians (3DGS) or 2D surfels (2DGS, two scales, normal along the local z axis).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SplatKind {
    /// Ellipsoidal Gaussians with three scales.
    Gaussian3d,
    /// Flat surfels with two scales.
    Surfel2d,
}

/// A cloud of Gaussians, one entry per Gaussian in each vector. Positions in metres in the
/// cloud's frame (the world, or an object's frame); rotations unit quaternions **x, y, z, w**;
/// scales as natural logarithms of the standard deviations in metres (for surfels the third is
/// unused and 0); opacities as logits; colours as spherical-harmonic coefficients in the 3DGS
/// convention (`f_dc` for k = 0), `(degree + 1)²` per Gaussian, k-major (`[k][rgb]`).
#[derive(Debug, Clone, PartialEq)]
pub struct GaussianCloud {
    /// 3DGS or 2DGS.
    pub kind: SplatKind,
    /// Centres, metres.
    pub means: Vec<[f32; 3]>,
    /// log σ per axis.
    pub log_scales: Vec<[f32; 3]>,
    /// Orientation, unit quaternion x, y, z, w.
    pub rotations: Vec<[f32; 4]>,
    /// Opacity logits (opacity = sigmoid).
    pub opacity_logits: Vec<f32>,
    /// Spherical-harmonic degree, 0–3.
    pub sh_degree: usize,
    /// Coefficients, `len() · (sh_degree + 1)²` entries of `[r, g, b]`.
    pub sh: Vec<[f32; 3]>,
    /// Optional per-Gaussian object label (0 = background).
    pub labels: Option<Vec<u16>>,
}

impl GaussianCloud {
    /// An empty cloud.
    pub fn new(kind: SplatKind, sh_degree: usize) -> Self {
        Self {
            kind,
            means: Vec::new(),
            log_scales: Vec::new(),
            rotations: Vec::new(),
            opacity_logits: Vec::new(),
            sh_degree,
            sh: Vec::new(),
            labels: None,
        }
    }

    /// Number of Gaussians.
    pub fn len(&self) -> usize {
        self.means.len()
    }

    /// Whether the cloud is empty.
    pub fn is_empty(&self) -> bool {
        self.means.is_empty()
    }

    /// Coefficients per Gaussian.
    pub fn coefficients(&self) -> usize {
        coefficient_count(self.sh_degree)
    }

    /// The SH coefficients of Gaussian `i`.
    pub fn sh_of(&self, i: usize) -> &[[f32; 3]] {
        let k = self.coefficients();
        &self.sh[i * k..(i + 1) * k]
    }

    /// Appends one Gaussian.
    pub fn push(
        &mut self,
        mean: [f32; 3],
        log_scale: [f32; 3],
        rotation: [f32; 4],
        opacity_logit: f32,
        sh: &[[f32; 3]],
        label: Option<u16>,
    ) {
        self.means.push(mean);
        self.log_scales.push(log_scale);
        self.rotations.push(rotation);
        self.opacity_logits.push(opacity_logit);
        let k = self.coefficients();
        for j in 0..k {
            self.sh.push(sh.get(j).copied().unwrap_or([0.0; 3]));
        }
        if let Some(l) = label {
            self.labels
                .get_or_insert_with(|| vec![0; self.means.len() - 1])
                .push(l);
        } else if let Some(labels) = &mut self.labels {
            labels.push(0);
        }
    }

    /// Checks lengths, finiteness and quaternions; `what` names the cloud in errors.
    pub fn validate(&self, what: &str) -> Result<(), SplatError> {
        let n = self.len();
        let bad = |problem: String| SplatError::Invalid {
            file: what.to_string(),
            problem,
        };
        if self.sh_degree > crate::sh::MAX_DEGREE {
            return Err(bad(format!("SH degree {} (at most 3)", self.sh_degree)));
        }
        if self.log_scales.len() != n
            || self.rotations.len() != n
            || self.opacity_logits.len() != n
            || self.sh.len() != n * self.coefficients()
        {
            return Err(bad("per-Gaussian arrays differ in length".into()));
        }
        if self.labels.as_ref().is_some_and(|l| l.len() != n) {
            return Err(bad("labels differ in length from the Gaussians".into()));
        }
        for i in 0..n {
            let finite = self.means[i]
                .iter()
                .chain(&self.log_scales[i])
                .chain(&self.rotations[i])
                .all(|v| v.is_finite())
                && self.opacity_logits[i].is_finite()
                && self.sh_of(i).iter().flatten().all(|v| v.is_finite());
            if !finite {
                return Err(bad(format!("Gaussian {i} has a NaN or infinite value")));
            }
            let q = self.rotations[i];
            if q.iter().map(|v| v * v).sum::<f32>() < 1e-12 {
                return Err(bad(format!("Gaussian {i} has a zero quaternion")));
            }
        }
        Ok(())
    }

    /// Applies the rigid transform `t` (a world-frame `T`, so `mean' = T·mean`) to every
    /// Gaussian, or only to those with `label` when given: means, orientations and the
    /// view-dependent colour (SH bands 1–3 rotated).
    pub fn transform(&mut self, t: &Pose, label: Option<u16>) {
        let r = t.rotation.to_rotation_matrix().into_inner();
        let rotation = ShRotation::new(&r, self.sh_degree);
        let k = self.coefficients();
        for i in 0..self.len() {
            if let (Some(want), Some(labels)) = (label, &self.labels) {
                if labels[i] != want {
                    continue;
                }
            } else if label.is_some() {
                continue;
            }
            let m = self.means[i];
            let p = t * Point3::new(m[0] as f64, m[1] as f64, m[2] as f64);
            self.means[i] = [p.x as f32, p.y as f32, p.z as f32];
            let [x, y, z, w] = self.rotations[i].map(|v| v as f64);
            let q = t.rotation * UnitQuaternion::new_normalize(Quaternion::new(w, x, y, z));
            let c = q.quaternion().coords; // (i, j, k, w)
            self.rotations[i] = [c.x as f32, c.y as f32, c.z as f32, c.w as f32];
            rotation.apply(&mut self.sh[i * k..(i + 1) * k]);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Isometry3, Translation3, Vector3};

    fn two_gaussians() -> GaussianCloud {
        let mut c = GaussianCloud::new(SplatKind::Gaussian3d, 1);
        c.push(
            [1.0, 0.0, 0.0],
            [-3.0; 3],
            [0.0, 0.0, 0.0, 1.0],
            2.0,
            &[[0.1; 3], [0.3, 0.0, 0.0], [0.0; 3], [0.0; 3]],
            Some(1),
        );
        c.push(
            [0.0, 1.0, 0.0],
            [-3.0; 3],
            [0.0, 0.0, 0.0, 1.0],
            2.0,
            &[[0.1; 3]],
            Some(2),
        );
        c
    }

    #[test]
    fn transforms_move_means_rotations_and_colours() {
        let mut c = two_gaussians();
        let t = Isometry3::from_parts(
            Translation3::new(0.0, 0.0, 0.5),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f64::consts::FRAC_PI_2),
        );
        let before = c.clone();
        c.transform(&t, Some(1));
        // Only label 1 moved: (1, 0, 0) → (0, 1, 0.5).
        assert!(
            (c.means[0][0]).abs() < 1e-6
                && (c.means[0][1] - 1.0).abs() < 1e-6
                && (c.means[0][2] - 0.5).abs() < 1e-6
        );
        assert_eq!(c.means[1], before.means[1]);
        let s = std::f32::consts::FRAC_1_SQRT_2;
        assert!((c.rotations[0][2] - s).abs() < 1e-6 && (c.rotations[0][3] - s).abs() < 1e-6);
        // The band-1 colour lobe turned with it; the DC term did not change.
        assert_eq!(c.sh_of(0)[0], before.sh_of(0)[0]);
        assert_ne!(c.sh_of(0)[1..], before.sh_of(0)[1..]);
        assert_eq!(c.sh_of(1), before.sh_of(1));
    }

    #[test]
    fn validation_catches_bad_values() {
        let mut c = two_gaussians();
        assert!(c.validate("test").is_ok());
        c.rotations[1] = [0.0; 4];
        assert!(
            c.validate("test")
                .unwrap_err()
                .to_string()
                .contains("zero quaternion")
        );
        let mut c = two_gaussians();
        c.means[0][2] = f32::NAN;
        assert!(c.validate("test").unwrap_err().to_string().contains("NaN"));
        let mut c = two_gaussians();
        c.sh.pop();
        assert!(c.validate("test").is_err());
    }
}
