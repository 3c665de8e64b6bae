//! Imagined frames against the reality renderer's frames of the same states: the whole robot is
//! drawn even when the scan never saw its upper arm and hand.

use drema_tasks::fidelity::{FidelityOptions, measure};
use drema_tasks::record::ScanOptions;
use drema_tasks::tasks::TaskKind;

fn options(complete_robot: bool) -> FidelityOptions {
    let mut o = FidelityOptions {
        candidates: 1,
        scan: ScanOptions {
            views: 60,
            width: 240,
            height: 180,
            robot_views: 0,
            ..Default::default()
        },
        ..Default::default()
    };
    o.build.complete_robot = complete_robot;
    o
}

#[test]
fn a_scan_that_never_sees_the_hand_still_draws_the_whole_robot_at_every_keyframe() {
    let dir = tempfile::tempdir().unwrap();
    let report = measure(
        TaskKind::SlideBlock,
        &options(true),
        dir.path(),
        &mut |_| {},
    )
    .expect("measure");
    assert!(
        report
            .build_warnings
            .iter()
            .any(|w| w.contains("panda_hand") && w.contains("URDF")),
        "{:?}",
        report.build_warnings
    );
    let transforms: std::collections::BTreeSet<&str> =
        report.frames.iter().map(|f| f.transform.as_str()).collect();
    assert!(transforms.len() >= 2, "only {transforms:?}");
    let mut compared = 0;
    for f in &report.frames {
        if let Some(iou) = f.measures.robot_iou {
            compared += 1;
            assert!(
                iou >= 0.9,
                "robot-mask IoU {iou:.3} at snapshot {} of {} (candidate {})",
                f.snapshot,
                f.camera,
                f.candidate
            );
        }
    }
    // Every snapshot of every camera that shows the robot (the wrist always does).
    assert!(compared >= 10, "{compared} frames with the robot");
    // Without the completion the same scan misses the arm: the check above can fail.
    let dir = tempfile::tempdir().unwrap();
    let before = measure(
        TaskKind::SlideBlock,
        &options(false),
        dir.path(),
        &mut |_| {},
    )
    .expect("measure");
    assert!(
        before
            .frames
            .iter()
            .filter_map(|f| f.measures.robot_iou)
            .any(|iou| iou < 0.5)
    );
}
