//! Tests of the kinematic chain, IK and `package://` resolution.

use std::path::Path;

use nalgebra::{Isometry3, Vector3};

use crate::SimError;

use super::chain::*;
use super::config::*;
use super::ik::*;
use super::package::*;

#[test]
fn panda_chain_has_seven_arm_joints_and_the_tcp_where_expected() {
    let panda = RobotModel::panda();
    assert_eq!(panda.dof(), 7);
    assert_eq!(panda.arm_joint_names()[0], "panda_joint1");
    assert_eq!(panda.gripper.len(), 2);
    // At q = 0 the arm stands straight: flange 0.333 + 0.316 + 0.384 − 0.107 = 0.926 m up
    // after joint 6's offset folds the wrist (x = 0.088); the TCP 0.1034 m below the flange.
    let t = panda.fk(&[0.0; 7]);
    let p = t.translation.vector;
    assert!(
        (p - Vector3::new(0.088, 0.0, 0.926 - 0.1034)).norm() < 1e-9,
        "{p}"
    );
    // The hand points down (TCP z = −world z).
    assert!((t.rotation * Vector3::z() + Vector3::z()).norm() < 1e-9);
}

#[test]
fn jacobian_matches_finite_differences() {
    let panda = RobotModel::panda();
    let q = [0.1, 0.3, -0.2, -1.8, 0.4, 1.9, 0.5];
    let (t0, jac) = panda.jacobian(&q);
    let h = 1e-7;
    for c in 0..7 {
        let mut qh = q;
        qh[c] += h;
        let t1 = panda.fk(&qh);
        let v = (t1.translation.vector - t0.translation.vector) / h;
        let w = (t1.rotation * t0.rotation.inverse()).scaled_axis() / h;
        for r in 0..3 {
            assert!((jac[(r, c)] - v[r]).abs() < 1e-5, "linear {r},{c}");
            assert!((jac[(r + 3, c)] - w[r]).abs() < 1e-5, "angular {r},{c}");
        }
    }
}

#[test]
fn ik_reaches_reachable_targets_within_limits() {
    let panda = RobotModel::panda();
    let limits = panda.arm_limits();
    for (i, q_true) in [
        [0.2, 0.4, -0.1, -2.0, 0.1, 2.3, 0.6],
        [-0.6, 0.1, 0.3, -1.5, -0.2, 1.6, 1.2],
        [0.9, -0.3, -0.4, -2.4, 0.5, 2.8, -0.3],
    ]
    .iter()
    .enumerate()
    {
        let target = panda.fk(q_true);
        let sol = panda
            .inverse_kinematics(&target, &PANDA_REST, &IkOptions::default())
            .unwrap_or_else(|e| panic!("target {i}: {e}"));
        assert!(sol.position_error < 1e-4 && sol.orientation_error < 1e-3);
        let reached = panda.fk(&sol.q);
        assert!((reached.translation.vector - target.translation.vector).norm() < 1e-4);
        for (qi, [lo, hi]) in sol.q.iter().zip(&limits) {
            assert!(qi >= lo && qi <= hi);
        }
    }
}

#[test]
fn the_rest_bias_keeps_the_redundant_joint_near_rest() {
    // The Panda has one redundant DoF: many elbows reach the same TCP pose. Started far
    // from rest, the biased solver ends nearer the rest posture than the unbiased one.
    let panda = RobotModel::panda();
    let target = panda.fk(&PANDA_REST);
    let seed = [0.8, 0.3, -0.9, -1.2, 0.7, 1.0, 0.2];
    let biased = IkOptions::default();
    let unbiased = IkOptions {
        rest_gain: 0.0,
        ..IkOptions::default()
    };
    let a = panda.solve_from(&target, &seed, &biased);
    let b = panda.solve_from(&target, &seed, &unbiased);
    assert!(a.converged(&biased) && b.converged(&unbiased));
    let dist = |q: &[f64]| {
        q.iter()
            .zip(&PANDA_REST)
            .map(|(x, r)| (x - r).powi(2))
            .sum::<f64>()
            .sqrt()
    };
    assert!(
        dist(&a.q) < 0.5 * dist(&b.q),
        "biased {} vs unbiased {}",
        dist(&a.q),
        dist(&b.q)
    );
}

#[test]
fn unreachable_targets_are_reported_with_their_residual() {
    let panda = RobotModel::panda();
    // 2 m away: far beyond the Panda's ~0.85 m reach.
    let target = Isometry3::translation(2.0, 0.0, 0.5);
    let err = panda
        .inverse_kinematics(&target, &PANDA_REST, &IkOptions::default())
        .unwrap_err();
    assert!(err.position_error > 0.9, "{err}");
    assert_eq!(err.best.len(), 7);
}

#[test]
fn package_uris_cannot_escape_their_root() {
    let dir = std::env::temp_dir().join(format!("drema-pkg-{}", std::process::id()));
    std::fs::create_dir_all(dir.join("pkg/meshes")).unwrap();
    std::fs::write(dir.join("pkg/meshes/a.stl"), b"solid a\nendsolid a\n").unwrap();
    std::fs::write(dir.join("secret.stl"), b"solid s\nendsolid s\n").unwrap();
    let r = PackageResolver::with_roots_only([dir.clone()]);
    let ok = r
        .resolve("package://pkg/meshes/a.stl", Path::new("/"))
        .unwrap();
    assert!(ok.ends_with("pkg/meshes/a.stl"));
    for bad in [
        "package://pkg/../secret.stl",
        "package://../secret.stl",
        "package:///etc/passwd",
    ] {
        assert!(
            matches!(
                r.resolve(bad, Path::new("/")),
                Err(SimError::PathEscapesRoot { .. })
            ),
            "{bad}"
        );
    }
    match r.resolve("package://pkg/meshes/missing.stl", Path::new("/")) {
        Err(SimError::MissingMesh { uri, searched }) => {
            assert_eq!(uri, "package://pkg/meshes/missing.stl");
            assert_eq!(searched, vec![dir.join("pkg/meshes/missing.stl")]);
        }
        other => panic!("{other:?}"),
    }
    std::fs::remove_dir_all(&dir).ok();
}
