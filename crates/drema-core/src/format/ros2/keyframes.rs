//! Keyframe discovery as PerAct/RLBench define it: one keyframe per gripper open/close change,
//! rests after motion, the last state.

use super::mapping::*;

/// Why a joint state was chosen as a keyframe.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum KeyframeCause {
    /// The gripper opened at this state.
    GripperOpened,
    /// The gripper closed at this state.
    GripperClosed,
    /// The arm came to rest here after moving.
    Rest,
    /// The recording's last state.
    End,
}

impl KeyframeCause {
    fn is_gripper(self) -> bool {
        matches!(self, Self::GripperOpened | Self::GripperClosed)
    }

    fn text(self) -> &'static str {
        match self {
            Self::GripperOpened => "gripper opened",
            Self::GripperClosed => "gripper closed",
            Self::Rest => "rest after motion",
            Self::End => "last state",
        }
    }
}

/// One discovered keyframe: the joint state's index and why it was chosen (several causes when
/// keyframes without arm motion between them were merged into this, the later one).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DiscoveredKeyframe {
    /// Index into the joint states.
    pub index: usize,
    /// Causes, earliest first.
    pub causes: Vec<KeyframeCause>,
}

impl DiscoveredKeyframe {
    /// Why it was chosen, for `inspect`: e.g. `gripper closed (merged: rest after motion)`.
    pub fn reason(&self) -> String {
        let last = self.causes.last().copied().unwrap_or(KeyframeCause::End);
        // The defining cause: a gripper change if there is one, else the latest.
        let main = self
            .causes
            .iter()
            .copied()
            .find(|c| c.is_gripper())
            .unwrap_or(last);
        let others: Vec<&str> = self
            .causes
            .iter()
            .filter(|c| **c != main)
            .map(|c| c.text())
            .collect();
        if others.is_empty() {
            main.text().to_string()
        } else {
            format!(
                "{} (merged with: {}; no arm motion between)",
                main.text(),
                others.join(", ")
            )
        }
    }
}

/// PerAct/RLBench keyframe discovery over the arm's joint states — `times` (ns), `positions`
/// and `velocities` of the arm joints only (rad or m; the gripper's own joints excluded, so
/// finger motion is not arm motion; empty velocities: finite differences) — and the gripper
/// state at each of them:
///
/// 1. a keyframe where the gripper state changes;
/// 2. a keyframe at the end of every rest — a run of states where every arm joint is slower
///    than `velocity_threshold` — once the arm moved more than `min_motion` from the previous
///    keyframe, at least `min_gap_s` after it;
/// 3. the last state;
/// 4. consecutive keyframes with no arm motion (≤ `min_motion`) between them are one: merged
///    into the later, which keeps both causes (a rest just before the gripper closes is the
///    grasp, as RLBench has it) — except two gripper changes, which stay two actions.
pub fn discover_keyframes(
    times: &[u64],
    positions: &[Vec<f64>],
    velocities: &[Vec<f64>],
    gripper_open: &[bool],
    rule: &KeyframeRule,
) -> Vec<DiscoveredKeyframe> {
    let n = times.len();
    if n == 0 {
        return Vec::new();
    }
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
        distance(&positions[a], &positions[b]) / dt
    };
    let mut found: Vec<DiscoveredKeyframe> = Vec::new();
    let mut anchor = 0usize; // the previous keyframe (or the start)
    // A rest is a run of states slower than the threshold; its keyframe is the run's last
    // state, just before the arm moves on (for a via point the expert does not stop at, the
    // slowest stretch; after a grasp, the state once the fingers have closed).
    let mut run_end: Option<usize> = None;
    let close_run = |end: usize, found: &mut Vec<DiscoveredKeyframe>, anchor: &mut usize| {
        // `min_gap_s` separates rests; a gripper change in between does not count.
        let far_enough = found
            .iter()
            .rev()
            .find(|k| !k.causes.iter().any(|c| c.is_gripper()))
            .is_none_or(|k| times[end].saturating_sub(times[k.index]) >= gap);
        if far_enough && distance(&positions[end], &positions[*anchor]) > rule.min_motion {
            found.push(DiscoveredKeyframe {
                index: end,
                causes: vec![KeyframeCause::Rest],
            });
            *anchor = end;
        }
    };
    for i in 1..n {
        if gripper_open[i] != gripper_open[i - 1] {
            // A change inside a rest does not end it: the rest's keyframe comes once the arm
            // moves on, and the two merge (no arm motion between).
            let cause = if gripper_open[i] {
                KeyframeCause::GripperOpened
            } else {
                KeyframeCause::GripperClosed
            };
            found.push(DiscoveredKeyframe {
                index: i,
                causes: vec![cause],
            });
        }
        if speed(i) <= rule.velocity_threshold {
            run_end = Some(i);
        } else if let Some(end) = run_end.take() {
            close_run(end, &mut found, &mut anchor);
        }
    }
    if let Some(end) = run_end.take() {
        close_run(end, &mut found, &mut anchor);
    }
    if found.last().is_none_or(|k| k.index != n - 1) {
        found.push(DiscoveredKeyframe {
            index: n - 1,
            causes: vec![KeyframeCause::End],
        });
    } else if let Some(k) = found.last_mut() {
        k.causes.push(KeyframeCause::End);
    }
    // Merge keyframes with no arm motion between them into the later one.
    let mut merged: Vec<DiscoveredKeyframe> = Vec::new();
    for k in found {
        if let Some(prev) = merged.last() {
            let still = (prev.index..=k.index)
                .all(|j| distance(&positions[j], &positions[prev.index]) <= rule.min_motion);
            let two_actions = prev.causes.iter().any(|c| c.is_gripper())
                && k.causes.iter().any(|c| c.is_gripper());
            if still && !two_actions {
                let prev = merged.pop().expect("a previous keyframe");
                let mut causes = prev.causes;
                causes.extend(k.causes);
                merged.push(DiscoveredKeyframe {
                    index: k.index,
                    causes,
                });
                continue;
            }
        }
        merged.push(k);
    }
    merged
}

/// The largest per-joint difference between two arm configurations.
fn distance(a: &[f64], b: &[f64]) -> f64 {
    a.iter()
        .zip(b)
        .fold(0.0f64, |m, (p, q)| m.max((q - p).abs()))
}

/// Whether a joint is the gripper's rather than the arm's, by the usual names of finger joints
/// (`panda_finger_joint1`, Robotiq's `finger_joint` and `*_knuckle_joint`, xArm's
/// `drive_joint` and `*_finger_joint`).
pub(super) fn is_gripper_joint(name: &str) -> bool {
    let n = name.to_ascii_lowercase();
    ["finger", "gripper", "knuckle", "jaw"]
        .iter()
        .any(|w| n.contains(w))
        || n == "drive_joint"
}
