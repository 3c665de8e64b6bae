//! The reference task suite: experts solve every task, samplers respect their regions, success
//! checks fail on unsolved scenes, recordings and scans read back, evaluation scores policies.

#![allow(clippy::unwrap_used)] // a failed unwrap is a failed test

use drema_core::episode::{EpisodeKind, KeyframeAction};
use drema_core::format::{EpisodeReader, WriteOptions, write_episode};
use drema_sim::execute::ExecutionOptions;
use drema_tasks::evaluate::{EvaluationOptions, ExpertPolicy, Policy, PolicyObservation, evaluate};
use drema_tasks::record::{CameraRig, RecordOptions, ScanOptions, record_demo, record_scan};
use drema_tasks::tasks::{Placement, TaskKind, run_expert};

fn fast() -> ExecutionOptions {
    ExecutionOptions {
        record_stride: usize::MAX,
        ..Default::default()
    }
}

#[test]
fn every_expert_solves_its_task_in_and_out_of_distribution() {
    for task in TaskKind::ALL {
        for (seed, placement) in [
            (0, Placement::InDistribution),
            (1, Placement::OutOfDistribution),
        ] {
            let instance = task.instance(seed as u32, seed, placement);
            let run = run_expert(&instance, &fast()).unwrap();
            assert!(
                run.success.is_ok(),
                "{} seed {seed} {placement:?}: {:?}",
                task.name(),
                run.success
            );
        }
    }
}

#[test]
fn unsolved_scenes_fail_their_check() {
    for task in TaskKind::ALL {
        let instance = task.instance(0, 3, Placement::InDistribution);
        let scene = instance.build_scene().unwrap();
        assert!(
            instance.check(&scene).is_err(),
            "{} is solved before the expert moved",
            task.name()
        );
    }
}

#[test]
fn placements_follow_their_regions_and_seeds() {
    let in_id = |x: f64, y: f64| (0.35..=0.60).contains(&x) && (-0.20..=0.20).contains(&y);
    for task in TaskKind::ALL {
        for seed in 0..10 {
            for (placement, want_inside) in [
                (Placement::InDistribution, true),
                (Placement::OutOfDistribution, false),
            ] {
                let instance = task.instance(0, seed, placement);
                // Every object that was placed by the sampler (not the slide targets, which
                // are offsets from the block).
                for o in instance
                    .objects
                    .iter()
                    .filter(|o| !o.spec.name.ends_with("_target"))
                {
                    let p = o.spec.pose.translation.vector;
                    assert_eq!(
                        in_id(p.x, p.y),
                        want_inside,
                        "{} seed {seed} {placement:?}: {} at ({:.3}, {:.3})",
                        task.name(),
                        o.spec.name,
                        p.x,
                        p.y
                    );
                }
            }
        }
        let a = task.instance(1, 7, Placement::InDistribution);
        let b = task.instance(1, 7, Placement::InDistribution);
        let c = task.instance(1, 8, Placement::InDistribution);
        assert_eq!(a.objects, b.objects);
        assert_ne!(a.objects, c.objects);
        assert_eq!(a.instruction, b.instruction);
    }
    // Variations change what is asked.
    let red = TaskKind::SlideBlock
        .instance(0, 0, Placement::InDistribution)
        .instruction;
    let green = TaskKind::SlideBlock
        .instance(1, 0, Placement::InDistribution)
        .instruction;
    assert!(red.contains("red") && green.contains("green"));
}

#[test]
fn a_recorded_demo_reads_back_with_four_cameras_and_labelled_masks() {
    let instance = TaskKind::PlaceCube.instance(0, 0, Placement::InDistribution);
    let options = RecordOptions {
        cameras: CameraRig {
            width: 48,
            height: 48,
            ..CameraRig::default()
        },
        ..Default::default()
    };
    let demo = record_demo(&instance, &options).unwrap();
    assert!(demo.success.is_ok(), "{:?}", demo.success);
    let e = &demo.episode;
    assert_eq!(e.keyframes.len(), instance.expert.len());
    assert_eq!(
        e.observations.keys().collect::<Vec<_>>(),
        vec!["front", "left_shoulder", "right_shoulder", "wrist"]
    );
    for (name, obs) in &e.observations {
        assert_eq!(
            obs.len(),
            e.keyframes.len() + 1,
            "{name}: one observation at the start and after each keyframe"
        );
    }
    // The steps are time-ordered and hold joint states of all nine Panda joints.
    assert!(e.steps.windows(2).all(|w| w[0].time_ns < w[1].time_ns));
    assert_eq!(e.steps[0].joints.names.len(), 9);
    // The front camera sees the red cube (label 1) and its depth is set there.
    let front = &e.observations["front"][0];
    let (mask, depth) = (front.mask.as_ref().unwrap(), front.depth.as_ref().unwrap());
    let cube_pixels: Vec<usize> = (0..mask.data().len())
        .filter(|&i| mask.data()[i] == 1)
        .collect();
    assert!(!cube_pixels.is_empty());
    assert!(
        cube_pixels
            .iter()
            .all(|&i| depth.data()[i] > 0.5 && depth.data()[i] < 2.0)
    );
    // The wrist camera moves with the hand.
    let wrist = &e.observations["wrist"];
    assert!(
        (wrist[0].camera.t_world_camera.translation.vector
            - wrist[2].camera.t_world_camera.translation.vector)
            .norm()
            > 0.05
    );
    // Through the file format and back.
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("demo.mcap");
    write_episode(&path, e, &WriteOptions::default()).unwrap();
    let back = EpisodeReader::open(&path).unwrap().read_episode().unwrap();
    assert_eq!(back.keyframes.len(), e.keyframes.len());
    assert_eq!(back.steps.len(), e.steps.len());
    assert_eq!(back.observations["wrist"].len(), e.keyframes.len() + 1);
    assert_eq!(back.metadata.task, "place_cube");
    // The label map names what the masks show.
    assert_eq!(back.metadata.mask_labels[&1], "red_cube");
    assert_eq!(back.metadata.mask_labels[&1000], "robot");
    assert!(back.robot_urdf.unwrap().contains("panda_tcp"));
}

#[test]
fn a_scan_orbits_the_scene() {
    let instance = TaskKind::SlideBlock.instance(0, 0, Placement::InDistribution);
    let options = ScanOptions {
        views: 8,
        width: 64,
        height: 48,
        depth_noise: 0.002,
        robot_views: 3,
        ..Default::default()
    };
    let scan = record_scan(&instance, &options).unwrap();
    assert_eq!(scan.metadata.kind, EpisodeKind::Scan);
    assert!(scan.keyframes.is_empty());
    let all = &scan.observations["scan"];
    assert_eq!(all.len(), 11);
    // The last three circle the robot, 1 m from its base.
    for v in &all[8..] {
        let r = v.camera.t_world_camera.translation.vector.xy().norm();
        assert!((r - 1.0).abs() < 1e-9);
    }
    let views = &all[..8];
    let mut sees_block = 0;
    let centre = nalgebra::Vector3::new(0.45, 0.0, 0.0);
    for v in views {
        let r = (v.camera.t_world_camera.translation.vector - centre)
            .xy()
            .norm();
        assert!((r - 0.75).abs() < 1e-9);
        sees_block += usize::from(v.mask.as_ref().unwrap().data().contains(&1));
    }
    // The arm hides the block from a view or two.
    assert!(sees_block >= 6, "the block is in {sees_block} of 8 views");
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("scan.mcap");
    write_episode(&path, &scan, &WriteOptions::default()).unwrap();
    let reader = EpisodeReader::open(&path).unwrap();
    assert_eq!(reader.metadata().kind, EpisodeKind::Scan);
    assert_eq!(reader.read_camera("scan").unwrap().len(), 11);
    assert_eq!(reader.read_steps().unwrap()[0].joints.names.len(), 9);
    assert!(
        record_scan(
            &instance,
            &ScanOptions {
                width: 2000,
                ..options
            }
        )
        .is_err()
    );
}

struct Idle;
impl Policy for Idle {
    fn act(&mut self, _: &PolicyObservation<'_>) -> Option<KeyframeAction> {
        None
    }
}

#[test]
fn evaluation_scores_the_expert_and_an_idle_policy() {
    let options = EvaluationOptions {
        cameras: CameraRig {
            width: 32,
            height: 32,
            ..CameraRig::default()
        },
        ..Default::default()
    };
    let expert = evaluate(
        &mut ExpertPolicy::default(),
        TaskKind::PlaceCube,
        2,
        10,
        Placement::InDistribution,
        &options,
    )
    .unwrap();
    assert_eq!(expert.success_rate, 1.0, "{:?}", expert.outcomes);
    assert_eq!(
        expert.outcomes[0].keyframes, 5,
        "stops as soon as the cube is placed"
    );
    let idle = evaluate(
        &mut Idle,
        TaskKind::PlaceCube,
        2,
        10,
        Placement::InDistribution,
        &options,
    )
    .unwrap();
    assert_eq!(idle.success_rate, 0.0);
    assert!(
        idle.outcomes
            .iter()
            .all(|o| o.keyframes == 0 && o.reason.is_some())
    );
}
