//! Damped-least-squares inverse kinematics with joint limits and a rest-posture bias.

use drema_core::geometry::Pose;
use nalgebra::{DMatrix, DVector, Matrix6, Vector6};

use super::chain::*;

impl RobotModel {
    /// Solves for arm joint positions that put the TCP at `target` (`T_base_tcp`), starting
    /// from `seed` and, if that fails, from the rest posture. Joint limits are always
    /// respected; an unreachable target is an error carrying the best residual.
    pub fn inverse_kinematics(
        &self,
        target: &Pose,
        seed: &[f64],
        options: &IkOptions,
    ) -> Result<IkSolution, IkError> {
        let first = self.solve_from(target, seed, options);
        if first.converged(options) {
            return Ok(first);
        }
        let second = self.solve_from(target, &self.rest(), options);
        if second.converged(options) {
            return Ok(second);
        }
        let best = if second.position_error + second.orientation_error
            < first.position_error + first.orientation_error
        {
            second
        } else {
            first
        };
        // Would the target be reachable without joint limits? Then the limits blocked it:
        // name the joints the unlimited solution needs past them, and by how much.
        let limits = self.arm_limits();
        let free = vec![[f64::NEG_INFINITY, f64::INFINITY]; limits.len()];
        let names = self.arm_joint_names();
        let blocked_by = [best.q.clone(), self.rest()]
            .iter()
            .map(|s| self.solve_within(target, s, options, &free))
            .find(|s| s.converged(options))
            .map(|s| {
                s.q.iter()
                    .zip(&limits)
                    .zip(&names)
                    .filter_map(|((q, [lo, hi]), name)| {
                        let past = if q < lo {
                            q - lo
                        } else if q > hi {
                            q - hi
                        } else {
                            0.0
                        };
                        (past.abs() > 1e-6).then(|| (name.clone(), past))
                    })
                    .collect()
            })
            .unwrap_or_default();
        Err(IkError {
            position_error: best.position_error,
            orientation_error: best.orientation_error,
            best: best.q,
            blocked_by,
        })
    }

    pub(super) fn solve_from(
        &self,
        target: &Pose,
        seed: &[f64],
        options: &IkOptions,
    ) -> IkSolution {
        self.solve_within(target, seed, options, &self.arm_limits())
    }

    fn solve_within(
        &self,
        target: &Pose,
        seed: &[f64],
        options: &IkOptions,
        limits: &[[f64; 2]],
    ) -> IkSolution {
        let n = self.dof();
        let rest = self.rest();
        let clamp = |q: &mut DVector<f64>| {
            for (qi, [lo, hi]) in q.iter_mut().zip(limits) {
                *qi = qi.clamp(*lo, *hi);
            }
        };
        let rest_distance = |q: &DVector<f64>| {
            q.iter()
                .zip(&rest)
                .map(|(a, b)| (a - b).powi(2))
                .sum::<f64>()
        };
        let mut q = DVector::from_column_slice(seed);
        clamp(&mut q);
        let mut best = IkSolution {
            q: q.as_slice().to_vec(),
            position_error: f64::INFINITY,
            orientation_error: f64::INFINITY,
            iterations: 0,
        };
        let mut best_rest = f64::INFINITY;
        let mut refinements = 0;
        let lambda2 = options.damping * options.damping;
        for iteration in 0..=options.max_iterations {
            let (t, jac) = self.jacobian(q.as_slice());
            let dp = target.translation.vector - t.translation.vector;
            let dr = (target.rotation * t.rotation.inverse()).scaled_axis();
            let (pe, re) = (dp.norm(), dr.norm());
            let converged = pe <= options.position_tolerance && re <= options.orientation_tolerance;
            let candidate = IkSolution {
                q: q.as_slice().to_vec(),
                position_error: pe,
                orientation_error: re,
                iterations: iteration,
            };
            if converged {
                // Among converged solutions, keep the one nearest the rest posture.
                let d = rest_distance(&q);
                if !best.converged(options) || d < best_rest {
                    best = candidate;
                    best_rest = d;
                }
            } else if !best.converged(options)
                && pe + re < best.position_error + best.orientation_error
            {
                best = candidate;
            }
            if best.converged(options) {
                // Refine toward rest for a bounded number of iterations after convergence.
                refinements += 1;
                if options.rest_gain == 0.0 || refinements > options.rest_iterations {
                    break;
                }
            }
            if iteration == options.max_iterations {
                break;
            }
            let e = Vector6::new(dp.x, dp.y, dp.z, dr.x, dr.y, dr.z);
            let jjt: Matrix6<f64> = (&jac * jac.transpose())
                .fixed_view::<6, 6>(0, 0)
                .into_owned()
                + Matrix6::identity() * lambda2;
            let Some(inv) = jjt.try_inverse() else {
                break;
            };
            let pinv = jac.transpose() * DMatrix::from_column_slice(6, 6, inv.as_slice());
            let mut dq = &pinv * DVector::from_column_slice(e.as_slice());
            // Null-space pull toward the rest posture: moves the elbow, not the TCP. Damping
            // leaks a little of it into the TCP, so before the first convergence it fades out
            // as the target nears; afterwards the task term corrects the leak and the
            // nearest-to-rest converged iterate is kept.
            let fade = if refinements > 0 {
                1.0
            } else {
                ((pe / options.position_tolerance).max(re / options.orientation_tolerance) / 10.0)
                    .min(1.0)
            };
            let pull = DVector::from_iterator(n, q.iter().zip(&rest).map(|(qi, r)| r - qi))
                * (options.rest_gain * fade);
            dq += &pull - &pinv * (&jac * &pull);
            let step = dq.amax();
            if step > options.max_step {
                dq *= options.max_step / step;
            }
            q += dq;
            clamp(&mut q);
        }
        best
    }
}

/// Parameters of [`RobotModel::inverse_kinematics`]; defaults reach 0.1 mm / 1 mrad on the
/// Panda in a few iterations when warm-started.
#[derive(Debug, Clone)]
pub struct IkOptions {
    /// Accepted TCP position error, metres.
    pub position_tolerance: f64,
    /// Accepted TCP orientation error, radians.
    pub orientation_tolerance: f64,
    /// Iterations per start.
    pub max_iterations: usize,
    /// Damping λ of the least-squares step.
    pub damping: f64,
    /// Largest joint change per iteration, rad or m.
    pub max_step: f64,
    /// Gain of the null-space pull toward the rest posture (0 disables it).
    pub rest_gain: f64,
    /// Extra iterations after convergence spent moving toward the rest posture in the null
    /// space (the nearest-to-rest converged iterate is returned).
    pub rest_iterations: usize,
}

impl Default for IkOptions {
    fn default() -> Self {
        Self {
            position_tolerance: 1e-4,
            orientation_tolerance: 1e-3,
            max_iterations: 300,
            damping: 0.02,
            max_step: 0.2,
            rest_gain: 0.1,
            rest_iterations: 10,
        }
    }
}

/// A converged IK solution.
#[derive(Debug, Clone, PartialEq)]
pub struct IkSolution {
    /// Arm joint positions, base to tip.
    pub q: Vec<f64>,
    /// Remaining TCP position error, metres.
    pub position_error: f64,
    /// Remaining TCP orientation error, radians.
    pub orientation_error: f64,
    /// Iterations used.
    pub iterations: usize,
}

impl IkSolution {
    pub(super) fn converged(&self, o: &IkOptions) -> bool {
        self.position_error <= o.position_tolerance
            && self.orientation_error <= o.orientation_tolerance
    }
}

/// The target is out of reach (or only reachable outside the joint limits).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("unreachable TCP target: best residual {position_error:.4} m, {orientation_error:.4} rad")]
pub struct IkError {
    /// Best remaining position error, metres.
    pub position_error: f64,
    /// Best remaining orientation error, radians.
    pub orientation_error: f64,
    /// The joint positions that achieved it.
    pub best: Vec<f64>,
    /// When the target is reachable without joint limits: the joints that would have to pass
    /// theirs, with how far past (signed: below the lower limit negative), rad or m. Empty
    /// when the limits are not what blocks it (out of reach, or an orientation the arm
    /// cannot take there).
    pub blocked_by: Vec<(String, f64)>,
}
