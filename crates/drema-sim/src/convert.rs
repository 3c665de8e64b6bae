//! The one place where drema's f64 nalgebra geometry meets rapier's f32 glam types.

use drema_core::geometry::Pose;
use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};
use rapier3d::math::{Pose as RPose, Vector as RVector};

/// f64 `T_a_b` → rapier pose.
pub(crate) fn to_rapier(p: &Pose) -> RPose {
    let iso: Isometry3<f32> = p.cast::<f32>();
    RPose::from(iso)
}

/// rapier pose → f64 `T_a_b` (quaternion renormalised in f64).
pub(crate) fn from_rapier(p: &RPose) -> Pose {
    let q = p.rotation;
    let t = p.translation;
    Isometry3::from_parts(
        Translation3::new(t.x as f64, t.y as f64, t.z as f64),
        UnitQuaternion::new_normalize(Quaternion::new(
            q.w as f64, q.x as f64, q.y as f64, q.z as f64,
        )),
    )
}

/// f64 vector → rapier vector.
pub(crate) fn vec_to_rapier(v: &nalgebra::Vector3<f64>) -> RVector {
    RVector::new(v.x as f32, v.y as f32, v.z as f32)
}
