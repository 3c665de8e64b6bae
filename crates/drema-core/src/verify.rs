//! Verification of an imagined episode (DreMa §3.4): the objects must end within τ of where
//! the transformed demonstration put them. Every error is kept, accepted or not, so that
//! acceptance can be studied afterwards.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::episode::ObjectStates;
use crate::transform::EquivariantTransform;

/// The default acceptance threshold τ on final object positions, metres (the paper's 0.015 m;
/// the released code used 0.035 m).
pub const DEFAULT_TAU: f64 = 0.015;

/// Why a candidate was rejected.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "reason", rename_all = "snake_case")]
pub enum Rejection {
    /// The worst object ended farther than τ from its goal.
    ErrorAboveThreshold {
        /// The object with the largest error.
        object: String,
        /// Its error, metres.
        error: f64,
        /// The threshold, metres.
        tau: f64,
    },
    /// An object of the goal is absent from the final state.
    MissingObject {
        /// The absent object's name.
        object: String,
    },
    /// An object's final position is NaN or infinite (the simulation blew up).
    NonFinite {
        /// The object's name.
        object: String,
    },
    /// The goal names no objects, so nothing can be verified.
    NoObjects,
}

/// The outcome of verifying one episode.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Verification {
    /// Euclidean distance of each object's final position from its goal, metres.
    pub errors: BTreeMap<String, f64>,
    /// The largest of `errors` (NaN when there is none).
    pub max_error: f64,
    /// The threshold used, metres.
    pub tau: f64,
    /// `true` iff every goal object is present, finite, and `max_error < tau`.
    pub accepted: bool,
    /// The first reason for rejection; `None` when accepted.
    pub rejection: Option<Rejection>,
}

/// The goal of a transformed demo: the source demo's final object poses under `transform`.
pub fn transformed_goal(
    source_final: &ObjectStates,
    transform: &EquivariantTransform,
) -> ObjectStates {
    let t = transform.isometry();
    source_final
        .iter()
        .map(|(name, pose)| (name.clone(), t * pose))
        .collect()
}

/// Compares final object positions (world frame) against the goal's, accepting iff every goal
/// object is present with a finite position and the largest error is below `tau` (metres).
/// Objects in `final_objects` but not in the goal are ignored.
pub fn verify_final_positions(
    final_objects: &ObjectStates,
    goal: &ObjectStates,
    tau: f64,
) -> Verification {
    let mut errors = BTreeMap::new();
    let mut rejection = None;
    if goal.is_empty() {
        rejection = Some(Rejection::NoObjects);
    }
    for (name, target) in goal {
        match final_objects.get(name) {
            None => {
                rejection.get_or_insert(Rejection::MissingObject {
                    object: name.clone(),
                });
            }
            Some(pose) => {
                let error = (pose.translation.vector - target.translation.vector).norm();
                if !error.is_finite() {
                    rejection.get_or_insert(Rejection::NonFinite {
                        object: name.clone(),
                    });
                }
                errors.insert(name.clone(), error);
            }
        }
    }
    let worst = errors
        .iter()
        .filter(|(_, e)| e.is_finite())
        .max_by(|a, b| a.1.total_cmp(b.1));
    let max_error = if errors.values().any(|e| !e.is_finite()) {
        f64::INFINITY
    } else {
        worst.map_or(f64::NAN, |(_, e)| *e)
    };
    if rejection.is_none() {
        if let Some((object, &error)) = worst {
            if error >= tau {
                rejection = Some(Rejection::ErrorAboveThreshold {
                    object: object.clone(),
                    error,
                    tau,
                });
            }
        }
    }
    Verification {
        errors,
        max_error,
        tau,
        accepted: rejection.is_none(),
        rejection,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::Pose;

    fn at(x: f64, y: f64, z: f64) -> Pose {
        Pose::translation(x, y, z)
    }

    #[test]
    fn accepts_below_tau_and_keeps_every_error() {
        let goal = ObjectStates::from([
            ("a".into(), at(0.5, 0.0, 0.1)),
            ("b".into(), at(0.4, 0.2, 0.1)),
        ]);
        let fin = ObjectStates::from([
            ("a".into(), at(0.51, 0.0, 0.1)),
            ("b".into(), at(0.4, 0.2, 0.1)),
        ]);
        let v = verify_final_positions(&fin, &goal, DEFAULT_TAU);
        assert!(v.accepted, "{v:?}");
        assert!((v.errors["a"] - 0.01).abs() < 1e-12 && v.errors["b"] == 0.0);
        assert!((v.max_error - 0.01).abs() < 1e-12);
    }

    #[test]
    fn rejects_with_the_reason() {
        let goal = ObjectStates::from([
            ("a".into(), at(0.5, 0.0, 0.1)),
            ("b".into(), at(0.4, 0.2, 0.1)),
        ]);
        let fin = ObjectStates::from([
            ("a".into(), at(0.5, 0.02, 0.1)),
            ("b".into(), at(0.4, 0.2, 0.1)),
        ]);
        let v = verify_final_positions(&fin, &goal, DEFAULT_TAU);
        assert!(!v.accepted);
        match v.rejection {
            Some(Rejection::ErrorAboveThreshold { object, error, tau }) => {
                assert_eq!(object, "a");
                assert!((error - 0.02).abs() < 1e-12 && tau == DEFAULT_TAU);
            }
            other => panic!("unexpected {other:?}"),
        }
        let missing = verify_final_positions(
            &ObjectStates::from([("a".into(), at(0.5, 0.0, 0.1))]),
            &goal,
            0.015,
        );
        assert_eq!(
            missing.rejection,
            Some(Rejection::MissingObject { object: "b".into() })
        );
        assert_eq!(missing.errors.len(), 1);
        let nan = verify_final_positions(
            &ObjectStates::from([
                ("a".into(), at(f64::NAN, 0.0, 0.1)),
                ("b".into(), at(0.4, 0.2, 0.1)),
            ]),
            &goal,
            0.015,
        );
        assert_eq!(
            nan.rejection,
            Some(Rejection::NonFinite { object: "a".into() })
        );
        assert!(!verify_final_positions(&goal, &ObjectStates::new(), 0.015).accepted);
    }

    #[test]
    fn goal_follows_the_transform() {
        let source = ObjectStates::from([("a".into(), at(0.4, 0.0, 0.1))]);
        let t = EquivariantTransform::Environment {
            yaw: 0.0,
            pivot: [0.3, 0.0, 0.0],
            translation: [0.15, -0.15, 0.0],
        };
        let goal = transformed_goal(&source, &t);
        let v = verify_final_positions(
            &ObjectStates::from([("a".into(), at(0.55, -0.15, 0.1))]),
            &goal,
            DEFAULT_TAU,
        );
        assert!(v.accepted && v.max_error < 1e-12);
        // The untransformed final state is 0.21 m away from the transformed goal.
        assert!(!verify_final_positions(&source, &goal, DEFAULT_TAU).accepted);
    }
}
