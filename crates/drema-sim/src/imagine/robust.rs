//! Robust verification: an accepted candidate is simulated again under seeded perturbations of
//! the world's physics (friction, mass) and its objects' initial poses, and stays accepted only
//! if every trial also ends within τ of the goal — physics as uncertain as reality.

use drema_core::episode::ObjectStates;
use drema_core::geometry::Pose;
use drema_core::transform::Candidate;
use drema_core::verify::verify_final_positions;
use nalgebra::{Translation3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::world::WorldModel;

use super::context::*;
use super::manifest::*;
use super::options::*;
use super::simulate::*;

/// The first perturbation under which `candidate` fails, in words (`None`: it held under all
/// `options.robust.trials`, or robustness is off).
pub(super) fn robust_failure(
    world: &WorldModel,
    demo: &DemoContext,
    candidate: &Candidate,
    options: &GenerateOptions,
    index: usize,
    goal: &ObjectStates,
) -> Result<Option<String>, GenerateError> {
    let r = &options.robust;
    if r.trials == 0 {
        return Ok(None);
    }
    let quiet = GenerateOptions {
        render: false,
        ..options.clone()
    };
    for trial in 0..r.trials {
        let mut rng = ChaCha8Rng::seed_from_u64(
            options.seed
                ^ ((index as u64) << 16 | trial as u64).wrapping_mul(0xA24B_AED4_963E_E407),
        );
        let mut perturbed = world.clone();
        let mut what = Vec::new();
        for o in &mut perturbed.objects {
            let f = r.friction_factor.max(1.0);
            let friction = f.powf(rng.random_range(-1.0..=1.0));
            let mass = 1.0 + rng.random_range(-r.mass_fraction..=r.mass_fraction);
            let (dx, dy) = (
                rng.random_range(-r.position..=r.position),
                rng.random_range(-r.position..=r.position),
            );
            let yaw = rng.random_range(-r.yaw..=r.yaw);
            o.record.friction *= friction;
            o.record.mass *= mass;
            let c = o.pose.translation.vector;
            let turn: Pose = Translation3::from(c)
                * UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw)
                * Translation3::from(-c);
            o.pose = Translation3::new(dx, dy, 0.0) * turn * o.pose;
            what.push(format!(
                "{} friction ×{friction:.2}, mass {:+.0} %, moved {:.1} mm, turned {:.1}°",
                o.record.name,
                (mass - 1.0) * 100.0,
                dx.hypot(dy) * 1e3,
                yaw.to_degrees()
            ));
        }
        let (final_objects, outcome, _) =
            simulate(&perturbed, demo, candidate, &quiet, None, index)?;
        let failure = match final_objects {
            None => Some(outcome.detail),
            Some(objects) => {
                let v = verify_final_positions(&objects, goal, options.tau);
                v.rejection.map(|_| {
                    format!(
                        "largest error {:.1} mm (τ = {:.1} mm)",
                        v.max_error * 1e3,
                        options.tau * 1e3
                    )
                })
            }
        };
        if let Some(f) = failure {
            return Ok(Some(format!(
                "fails under perturbation {} of {} ({}): {f}",
                trial + 1,
                r.trials,
                what.join("; ")
            )));
        }
    }
    Ok(None)
}
