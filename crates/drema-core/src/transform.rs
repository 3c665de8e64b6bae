//! Equivariant transforms of a demonstration (DreMa §3.3): roto-translate the whole scene, or
//! rotate the objects about the final end-effector position. Both are rigid world-frame
//! transforms applied alike to object poses and keyframe actions, so the TCP's pose relative to
//! every object — what makes a replay still solve the task — is unchanged.

use nalgebra::{Point3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::action::KeyframeAction;
use crate::geometry::{Pose, rotation_about_vertical_axis};

/// A world-frame rigid transform applied to a demonstration, as stored in episode metadata.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum EquivariantTransform {
    /// The original demonstration.
    Identity,
    /// Move the whole scene (objects, table, background; not the robot): rotate by `yaw`
    /// radians about the vertical axis through `pivot`, then translate by `translation`.
    Environment {
        /// Rotation about world z, radians (counter-clockwise seen from above).
        yaw: f64,
        /// A point on the rotation axis, world frame, metres (its z is ignored).
        pivot: [f64; 3],
        /// Translation applied after the rotation, world frame, metres.
        translation: [f64; 3],
    },
    /// Rotate only the objects (and the actions with them) by `yaw` radians about the vertical
    /// axis through `center` — by default the demo's final TCP position; the environment
    /// stays where it is.
    ObjectRotation {
        /// Rotation about world z, radians.
        yaw: f64,
        /// A point on the rotation axis, world frame, metres (its z is ignored).
        center: [f64; 3],
    },
}

impl EquivariantTransform {
    /// The transform as a world-frame isometry `T` (a pose maps as `T * T_world_x`).
    pub fn isometry(&self) -> Pose {
        match *self {
            EquivariantTransform::Identity => Pose::identity(),
            EquivariantTransform::Environment {
                yaw,
                pivot,
                translation,
            } => {
                Pose::translation(translation[0], translation[1], translation[2])
                    * rotation_about_vertical_axis(yaw, &Point3::from(pivot))
            }
            EquivariantTransform::ObjectRotation { yaw, center } => {
                rotation_about_vertical_axis(yaw, &Point3::from(center))
            }
        }
    }

    /// The inverse transform, in the same family (so it can be stored and named).
    pub fn inverse(&self) -> Self {
        match *self {
            EquivariantTransform::Identity => EquivariantTransform::Identity,
            EquivariantTransform::Environment {
                yaw,
                pivot,
                translation,
            } => {
                // (Tr(t)·R_p(θ))⁻¹ = R_p(−θ)·Tr(−t) = Tr(−R(−θ)·t)·R_p(−θ).
                let back = nalgebra::Rotation3::from_axis_angle(&Vector3::z_axis(), -yaw)
                    * Vector3::from(translation);
                EquivariantTransform::Environment {
                    yaw: -yaw,
                    pivot,
                    translation: [-back.x, -back.y, -back.z],
                }
            }
            EquivariantTransform::ObjectRotation { yaw, center } => {
                EquivariantTransform::ObjectRotation { yaw: -yaw, center }
            }
        }
    }

    /// Whether the table and background move with the objects (environment transforms) or
    /// stay put (object rotations).
    pub fn moves_environment(&self) -> bool {
        matches!(self, EquivariantTransform::Environment { .. })
    }

    /// `T * pose` for a world-frame pose `T_world_x`.
    pub fn apply_to_pose(&self, pose: &Pose) -> Pose {
        self.isometry() * pose
    }

    /// The action with its TCP target transformed; gripper and collision flags unchanged.
    pub fn apply_to_action(&self, action: &KeyframeAction) -> KeyframeAction {
        KeyframeAction {
            t_world_tcp: self.isometry() * action.t_world_tcp,
            ..action.clone()
        }
    }
}

/// A candidate transform of one demonstration, identified by its position in the candidate
/// list (which is a pure function of the grid and the demo, so shards agree on ids).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Candidate {
    /// 0 is the original replay; ids are dense.
    pub id: u32,
    /// The transform to apply.
    pub transform: EquivariantTransform,
}

/// The regular grid of candidate transforms. Defaults are the paper's: x, y ∈ {0, ±0.15} m
/// (8 non-zero pairs), environment yaw every 30° about (0.30, 0, 0) (11 angles), object yaw
/// every 20° about the final TCP position (17 angles): 36 + the original = 37.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct CandidateGrid {
    /// Spacing of the translation grid, metres.
    pub translation_step: f64,
    /// Grid points on each side of 0 per axis (1 gives {−step, 0, +step}).
    pub translation_levels: u32,
    /// Spacing of environment rotations, radians; 0 disables them.
    pub rotation_step: f64,
    /// Point on the environment rotation axis, world frame, metres.
    pub rotation_pivot: [f64; 3],
    /// Spacing of object rotations about the final TCP position, radians; 0 disables them.
    pub object_rotation_step: f64,
}

impl Default for CandidateGrid {
    fn default() -> Self {
        Self {
            translation_step: 0.15,
            translation_levels: 1,
            rotation_step: 30f64.to_radians(),
            rotation_pivot: [0.30, 0.0, 0.0],
            object_rotation_step: 20f64.to_radians(),
        }
    }
}

/// Non-zero multiples `k·step` for k = 1, 2, … while below a full turn (minus half a step, so
/// 30° gives 11 angles and never 360°).
fn angles_below_full_turn(step: f64) -> Vec<f64> {
    if step <= 0.0 || !step.is_finite() {
        return Vec::new();
    }
    let full = std::f64::consts::TAU;
    (1..)
        .map(|k| k as f64 * step)
        .take_while(|a| *a < full - 0.5 * step)
        .collect()
}

impl CandidateGrid {
    /// All candidates for a demo whose final TCP position is `final_tcp` (world, metres):
    /// the original (id 0), then translations (x-major), environment rotations, object
    /// rotations.
    pub fn candidates(&self, final_tcp: &Point3<f64>) -> Vec<Candidate> {
        let mut transforms = vec![EquivariantTransform::Identity];
        let l = self.translation_levels as i64;
        for i in -l..=l {
            for j in -l..=l {
                if i == 0 && j == 0 {
                    continue;
                }
                transforms.push(EquivariantTransform::Environment {
                    yaw: 0.0,
                    pivot: self.rotation_pivot,
                    translation: [
                        i as f64 * self.translation_step,
                        j as f64 * self.translation_step,
                        0.0,
                    ],
                });
            }
        }
        for yaw in angles_below_full_turn(self.rotation_step) {
            transforms.push(EquivariantTransform::Environment {
                yaw,
                pivot: self.rotation_pivot,
                translation: [0.0; 3],
            });
        }
        for yaw in angles_below_full_turn(self.object_rotation_step) {
            transforms.push(EquivariantTransform::ObjectRotation {
                yaw,
                center: [final_tcp.x, final_tcp.y, final_tcp.z],
            });
        }
        transforms
            .into_iter()
            .enumerate()
            .map(|(id, transform)| Candidate {
                id: id as u32,
                transform,
            })
            .collect()
    }
}

/// Ranges for seeded random sampling of transforms (an alternative to the grid).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct TransformSampler {
    /// Uniform range of the x translation, metres.
    pub translation_x: [f64; 2],
    /// Uniform range of the y translation, metres.
    pub translation_y: [f64; 2],
    /// Uniform range of the environment yaw, radians.
    pub yaw: [f64; 2],
    /// Point on the environment rotation axis, world frame, metres.
    pub rotation_pivot: [f64; 3],
    /// Uniform range of the object yaw about the final TCP position, radians.
    pub object_yaw: [f64; 2],
    /// Probability that a sample is an object rotation rather than an environment transform.
    pub object_rotation_probability: f64,
}

impl Default for TransformSampler {
    fn default() -> Self {
        let pi = std::f64::consts::PI;
        Self {
            translation_x: [-0.15, 0.15],
            translation_y: [-0.15, 0.15],
            yaw: [-pi, pi],
            rotation_pivot: [0.30, 0.0, 0.0],
            object_yaw: [-pi, pi],
            object_rotation_probability: 0.5,
        }
    }
}

fn uniform(rng: &mut ChaCha8Rng, range: [f64; 2]) -> f64 {
    let [lo, hi] = range;
    if hi > lo {
        rng.random_range(lo..hi)
    } else {
        lo
    }
}

impl TransformSampler {
    /// `count` random candidates (ids 1…count; id 0, the original, is prepended) for a demo
    /// whose final TCP position is `final_tcp`. The same seed gives the same candidates on
    /// every platform (ChaCha8).
    pub fn sample(&self, count: usize, seed: u64, final_tcp: &Point3<f64>) -> Vec<Candidate> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut out = vec![Candidate {
            id: 0,
            transform: EquivariantTransform::Identity,
        }];
        for id in 1..=count as u32 {
            let transform = if rng.random_bool(self.object_rotation_probability.clamp(0.0, 1.0)) {
                EquivariantTransform::ObjectRotation {
                    yaw: uniform(&mut rng, self.object_yaw),
                    center: [final_tcp.x, final_tcp.y, final_tcp.z],
                }
            } else {
                let yaw = uniform(&mut rng, self.yaw);
                let x = uniform(&mut rng, self.translation_x);
                let y = uniform(&mut rng, self.translation_y);
                EquivariantTransform::Environment {
                    yaw,
                    pivot: self.rotation_pivot,
                    translation: [x, y, 0.0],
                }
            };
            out.push(Candidate { id, transform });
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::pose_from_xyz_xyzw;
    use proptest::prelude::*;

    fn any_transform() -> impl Strategy<Value = EquivariantTransform> {
        let c = -1.0f64..1.0;
        prop_oneof![
            Just(EquivariantTransform::Identity),
            (
                -7.0f64..7.0,
                [c.clone(), c.clone(), c.clone()],
                [c.clone(), c.clone(), c.clone()]
            )
                .prop_map(|(yaw, pivot, translation)| {
                    EquivariantTransform::Environment {
                        yaw,
                        pivot,
                        translation,
                    }
                }),
            (-7.0f64..7.0, [c.clone(), c.clone(), c])
                .prop_map(|(yaw, center)| EquivariantTransform::ObjectRotation { yaw, center }),
        ]
    }

    fn any_pose() -> impl Strategy<Value = Pose> {
        let c = -2.0f64..2.0;
        let q = -1.0f64..1.0;
        (
            [c.clone(), c.clone(), c],
            [q.clone(), q.clone(), q.clone(), q],
        )
            .prop_filter("non-degenerate quaternion", |(_, q)| {
                q.iter().map(|v| v * v).sum::<f64>() > 1e-3
            })
            .prop_map(|(p, q)| {
                let n = q.iter().map(|v| v * v).sum::<f64>().sqrt();
                pose_from_xyz_xyzw(p, [q[0] / n, q[1] / n, q[2] / n, q[3] / n]).unwrap()
            })
    }

    fn pose_distance(a: &Pose, b: &Pose) -> f64 {
        let dt = (a.translation.vector - b.translation.vector).norm();
        dt + a.rotation.angle_to(&b.rotation)
    }

    proptest! {
        #[test]
        fn transform_then_inverse_is_identity(t in any_transform(), pose in any_pose()) {
            let there = t.apply_to_pose(&pose);
            let back = t.inverse().apply_to_pose(&there);
            prop_assert!(pose_distance(&back, &pose) < 1e-9);
            // The stored inverse is also the matrix inverse.
            let m = t.inverse().isometry() * t.isometry();
            prop_assert!(pose_distance(&m, &Pose::identity()) < 1e-9);
        }

        #[test]
        fn tcp_relative_to_objects_is_invariant(
            t in any_transform(),
            tcps in proptest::collection::vec(any_pose(), 1..6),
            objects in proptest::collection::vec(any_pose(), 1..4),
        ) {
            for tcp in &tcps {
                let action = KeyframeAction { t_world_tcp: *tcp, gripper_open: true, ignore_collisions: false };
                let moved = t.apply_to_action(&action);
                for object in &objects {
                    let before = object.inverse() * tcp;
                    let after = t.apply_to_pose(object).inverse() * moved.t_world_tcp;
                    prop_assert!(pose_distance(&before, &after) < 1e-9);
                }
            }
        }
    }

    #[test]
    fn default_grid_has_the_papers_37_candidates() {
        let grid = CandidateGrid::default();
        let c = grid.candidates(&Point3::new(0.5, 0.1, 0.2));
        assert_eq!(c.len(), 37);
        assert_eq!(c[0].transform, EquivariantTransform::Identity);
        let translations = c
            .iter()
            .filter(|c| matches!(c.transform, EquivariantTransform::Environment { yaw, .. } if yaw == 0.0))
            .count();
        let rotations = c
            .iter()
            .filter(|c| matches!(c.transform, EquivariantTransform::Environment { yaw, .. } if yaw != 0.0))
            .count();
        let object = c
            .iter()
            .filter(|c| matches!(c.transform, EquivariantTransform::ObjectRotation { .. }))
            .count();
        assert_eq!((translations, rotations, object), (8, 11, 17));
        assert!(c.iter().enumerate().all(|(i, c)| c.id == i as u32));
        // Object rotations turn about the final TCP position; no angle reaches 360°.
        if let EquivariantTransform::ObjectRotation { yaw, center } = c[36].transform {
            assert_eq!(center, [0.5, 0.1, 0.2]);
            assert!((yaw.to_degrees() - 340.0).abs() < 1e-9);
        } else {
            panic!("last candidate should be an object rotation");
        }
    }

    #[test]
    fn sampling_is_seeded() {
        let s = TransformSampler::default();
        let p = Point3::new(0.4, 0.0, 0.1);
        let a = s.sample(20, 7, &p);
        assert_eq!(a, s.sample(20, 7, &p));
        assert_ne!(a, s.sample(20, 8, &p));
        assert_eq!(a.len(), 21);
        for c in &a[1..] {
            match c.transform {
                EquivariantTransform::Environment {
                    translation, yaw, ..
                } => {
                    assert!(translation[0].abs() <= 0.15 && translation[1].abs() <= 0.15);
                    assert!(yaw.abs() <= std::f64::consts::PI);
                }
                EquivariantTransform::ObjectRotation { center, .. } => {
                    assert_eq!(center, [0.4, 0.0, 0.1])
                }
                EquivariantTransform::Identity => panic!("identity sampled"),
            }
        }
    }

    #[test]
    fn environment_transform_moves_a_point_analytically() {
        // 90° about (0.3, 0, 0), then +0.15 in y: (0.4, 0, 0) → (0.3, 0.1, 0) → (0.3, 0.25, 0).
        let t = EquivariantTransform::Environment {
            yaw: std::f64::consts::FRAC_PI_2,
            pivot: [0.3, 0.0, 0.0],
            translation: [0.0, 0.15, 0.0],
        };
        let p = t.isometry() * Point3::new(0.4, 0.0, 0.0);
        assert!((p - Point3::new(0.3, 0.25, 0.0)).norm() < 1e-12);
    }
}
