//! Rigid poses in drema's conventions: `T_a_b` maps coordinates in frame b to frame a, metres,
//! quaternions stored x, y, z, w. Everything here is f64 nalgebra; rendering and physics convert
//! at their own boundaries.

use nalgebra::{Isometry3, Point3, Quaternion, Translation3, UnitQuaternion, Vector3};
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

/// A rigid transform `T_a_b` (frame b expressed in frame a): metres and a unit quaternion.
///
/// `pose * p_b = p_a`. The alias keeps drema's geometry on nalgebra so that composition,
/// inversion and interpolation come from a well-tested library.
pub type Pose = Isometry3<f64>;

/// How far a stored quaternion's norm may be from 1 before it is rejected rather than
/// renormalised (files written in f32 carry ~1e-7 of error; 1e-3 leaves room for hand-typed
/// JSON with four decimals).
pub const QUATERNION_NORM_TOLERANCE: f64 = 1e-3;

/// Why a stored pose was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PoseError {
    /// A translation or quaternion component is NaN or infinite.
    #[error("non-finite component in {0}")]
    NonFinite(&'static str),
    /// The quaternion is far from unit length (zero quaternions included).
    #[error("quaternion norm {0} is not 1 (tolerance {QUATERNION_NORM_TOLERANCE})")]
    NotUnit(f64),
}

/// Builds `T_a_b` from a position (metres) and a quaternion stored **x, y, z, w**.
///
/// Rejects NaN/Inf and quaternions whose norm is not within [`QUATERNION_NORM_TOLERANCE`] of 1;
/// near-unit quaternions are renormalised.
pub fn pose_from_xyz_xyzw(position: [f64; 3], xyzw: [f64; 4]) -> Result<Pose, PoseError> {
    if position.iter().any(|v| !v.is_finite()) {
        return Err(PoseError::NonFinite("position"));
    }
    let rotation = unit_quaternion_from_xyzw(xyzw)?;
    Ok(Isometry3::from_parts(
        Translation3::new(position[0], position[1], position[2]),
        rotation,
    ))
}

/// A unit quaternion from components stored **x, y, z, w** (see [`pose_from_xyz_xyzw`]).
pub fn unit_quaternion_from_xyzw(xyzw: [f64; 4]) -> Result<UnitQuaternion<f64>, PoseError> {
    if xyzw.iter().any(|v| !v.is_finite()) {
        return Err(PoseError::NonFinite("orientation"));
    }
    let [x, y, z, w] = xyzw;
    let q = Quaternion::new(w, x, y, z);
    let norm = q.norm();
    if (norm - 1.0).abs() > QUATERNION_NORM_TOLERANCE {
        return Err(PoseError::NotUnit(norm));
    }
    Ok(UnitQuaternion::new_normalize(q))
}

/// The quaternion of `rotation` as **x, y, z, w**, with w ≥ 0 so equal rotations store equally.
pub fn xyzw(rotation: &UnitQuaternion<f64>) -> [f64; 4] {
    let q = rotation.quaternion();
    let s = if q.w < 0.0 { -1.0 } else { 1.0 };
    [s * q.i, s * q.j, s * q.k, s * q.w]
}

/// The translation of `pose` in metres, in its parent frame.
pub fn position(pose: &Pose) -> [f64; 3] {
    let t = pose.translation.vector;
    [t.x, t.y, t.z]
}

/// A rotation of `angle` radians about the vertical (world z) axis through `pivot`
/// (only the pivot's x and y matter), as a world-frame transform.
pub fn rotation_about_vertical_axis(angle: f64, pivot: &Point3<f64>) -> Pose {
    let axis_point = Vector3::new(pivot.x, pivot.y, 0.0);
    Isometry3::translation(axis_point.x, axis_point.y, axis_point.z)
        * Isometry3::rotation(Vector3::z() * angle)
        * Isometry3::translation(-axis_point.x, -axis_point.y, -axis_point.z)
}

/// A pose as it appears in drema's JSON records: position in metres, orientation x, y, z, w.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct PoseRecord {
    /// Translation in metres, in the parent frame (the world unless stated).
    pub position: [f64; 3],
    /// Unit quaternion, **x, y, z, w**.
    pub orientation: [f64; 4],
}

impl PoseRecord {
    /// The record of `pose`.
    pub fn from_pose(pose: &Pose) -> Self {
        Self {
            position: position(pose),
            orientation: xyzw(&pose.rotation),
        }
    }

    /// The pose this record stores, validated (see [`pose_from_xyz_xyzw`]).
    pub fn to_pose(&self) -> Result<Pose, PoseError> {
        pose_from_xyz_xyzw(self.position, self.orientation)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::FRAC_PI_2;

    #[test]
    fn quaternion_storage_order_is_xyzw() {
        // 90° about z: (x, y, z, w) = (0, 0, sin 45°, cos 45°).
        let s = FRAC_PI_2.sin() / 2f64.sqrt();
        let pose = pose_from_xyz_xyzw([1.0, 2.0, 3.0], [0.0, 0.0, s, s]).unwrap();
        let p = pose * Point3::new(1.0, 0.0, 0.0);
        assert!((p - Point3::new(1.0, 3.0, 3.0)).norm() < 1e-12);
        let back = xyzw(&pose.rotation);
        assert!((back[2] - s).abs() < 1e-12 && (back[3] - s).abs() < 1e-12);
    }

    #[test]
    fn bad_quaternions_are_refused() {
        assert_eq!(
            pose_from_xyz_xyzw([0.0; 3], [0.0; 4]),
            Err(PoseError::NotUnit(0.0))
        );
        assert!(matches!(
            pose_from_xyz_xyzw([f64::NAN, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]),
            Err(PoseError::NonFinite("position"))
        ));
        assert!(matches!(
            pose_from_xyz_xyzw([0.0; 3], [0.0, f64::INFINITY, 0.0, 1.0]),
            Err(PoseError::NonFinite("orientation"))
        ));
    }

    #[test]
    fn rotation_about_vertical_axis_keeps_the_pivot_fixed() {
        let pivot = Point3::new(0.3, 0.0, 0.7);
        let t = rotation_about_vertical_axis(1.1, &pivot);
        // Every point on the axis stays put, whatever its height.
        for z in [-1.0, 0.0, 2.5] {
            let p = Point3::new(0.3, 0.0, z);
            assert!((t * p - p).norm() < 1e-12);
        }
        // A point 0.1 m in +x of the pivot goes to angle 1.1 about it.
        let q = t * Point3::new(0.4, 0.0, 0.0);
        assert!((q.x - (0.3 + 0.1 * 1.1f64.cos())).abs() < 1e-12);
        assert!((q.y - 0.1 * 1.1f64.sin()).abs() < 1e-12);
    }
}
