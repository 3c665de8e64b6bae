//! Keyframe discovery as PerAct/ARM do it: gripper state changes, rests after motion, the last state.

use super::mapping::*;

/// PerAct/ARM keyframe discovery over joint states `(time, positions, velocities)` and the
/// gripper state at each of them; returns indices into `states`.
pub fn discover_keyframes(
    times: &[u64],
    positions: &[Vec<f64>],
    velocities: &[Vec<f64>],
    gripper_open: &[bool],
    rule: &KeyframeRule,
) -> Vec<usize> {
    let n = times.len();
    let mut out: Vec<usize> = Vec::new();
    let gap = (rule.min_gap_s * 1e9) as u64;
    let speed = |i: usize| -> f64 {
        let v = &velocities[i];
        if !v.is_empty() && v.iter().all(|x| x.is_finite()) {
            return v.iter().fold(0.0f64, |m, x| m.max(x.abs()));
        }
        // Finite differences where the bag has no velocities.
        let (a, b) = if i == 0 {
            (0, 1.min(n - 1))
        } else {
            (i - 1, i)
        };
        let dt = times[b].saturating_sub(times[a]) as f64 * 1e-9;
        if dt <= 0.0 {
            return 0.0;
        }
        positions[a]
            .iter()
            .zip(&positions[b])
            .fold(0.0f64, |m, (p, q)| m.max((q - p).abs() / dt))
    };
    let mut moving = false;
    for i in 1..n {
        let s = speed(i);
        let far_enough = out
            .last()
            .is_none_or(|&k| times[i].saturating_sub(times[k]) >= gap);
        if gripper_open[i] != gripper_open[i - 1] {
            // The gripper state changed: the keyframe is the state where it did.
            out.push(i);
            moving = false;
            continue;
        }
        if s > rule.velocity_threshold {
            moving = true;
        } else if moving && far_enough && i + 1 < n {
            out.push(i);
            moving = false;
        }
    }
    if n > 0 && out.last() != Some(&(n - 1)) {
        out.push(n - 1);
    }
    out.dedup();
    out
}
