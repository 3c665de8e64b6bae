//! `generate` on a real world model built from a real scan, with a real recorded demo: what the
//! imagined episodes hold, determinism, augmentations.

use std::path::Path;
use std::sync::OnceLock;

use drema_core::format::EpisodeReader;
use drema_core::transform::EquivariantTransform;
use drema_sim::build::{BuildOptions, build};
use drema_sim::imagine::{
    Augmentations, CandidateSource, DemoContext, GenerateOptions, generate, prepare_demo,
};
use drema_sim::world::WorldModel;
use drema_tasks::record::{RecordOptions, ScanOptions, record_demo, record_scan};
use drema_tasks::tasks::{Placement, TaskKind};

fn setup() -> &'static (WorldModel, DemoContext) {
    static CELL: OnceLock<(WorldModel, DemoContext)> = OnceLock::new();
    CELL.get_or_init(|| {
        let instance = TaskKind::SlideBlock.instance(0, 3, Placement::InDistribution);
        let scan = record_scan(
            &instance,
            &ScanOptions {
                views: 60,
                width: 240,
                height: 180,
                ..Default::default()
            },
        )
        .expect("scan");
        let world = build(&scan, "scan", &BuildOptions::default(), &mut |_| {}).expect("build");
        let mut options = RecordOptions::default();
        options.cameras.width = 48;
        options.cameras.height = 48;
        let demo = record_demo(&instance, &options).expect("demo");
        assert!(demo.success.is_ok());
        let context = prepare_demo(&world, "slide_block_000003.mcap", demo.episode, &small(0))
            .expect("prepare");
        (world, context)
    })
}

fn small(count: usize) -> GenerateOptions {
    GenerateOptions {
        candidates: CandidateSource::Random { count },
        supersample: 2,
        ..Default::default()
    }
}

fn files(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut out = Vec::new();
    for sub in ["episodes", "records"] {
        let mut names: Vec<_> = std::fs::read_dir(dir.join(sub))
            .expect("dir")
            .map(|e| e.expect("entry").path())
            .collect();
        names.sort();
        for p in names {
            out.push((
                p.strip_prefix(dir).expect("inside").display().to_string(),
                std::fs::read(&p).expect("read"),
            ));
        }
    }
    out.push((
        "dataset.json".into(),
        std::fs::read(dir.join("dataset.json")).expect("read"),
    ));
    out
}

#[test]
fn imagined_episodes_hold_what_the_imagined_robot_did() {
    let (world, demo) = setup();
    assert_eq!(demo.goal_source, "demo");
    let dir = tempfile::tempdir().expect("tempdir");
    let manifest = generate(
        world,
        "world",
        std::slice::from_ref(demo),
        &small(3),
        dir.path(),
        &|_| {},
    )
    .expect("generate");
    assert_eq!(manifest.candidates.len(), 4);
    let original = &manifest.candidates[0];
    assert_eq!(original.transform, EquivariantTransform::Identity);
    assert!(original.accepted, "{}", original.detail);
    assert!(original.max_error.expect("ran to the end") < 0.015);
    for r in &manifest.candidates {
        assert_eq!(r.accepted, r.reason.is_none(), "{r:?}");
        if !r.accepted {
            continue;
        }
        let path = dir.path().join(r.file.as_ref().expect("a file"));
        let episode = EpisodeReader::open(&path)
            .expect("valid")
            .read_episode()
            .expect("reads");
        assert_eq!(episode.metadata.transform, Some(r.transform));
        assert_eq!(
            episode.metadata.source_demo.as_deref(),
            Some("slide_block_000003.mcap")
        );
        assert_eq!(episode.keyframes.len(), demo.episode.keyframes.len());
        // Observations at the start and after every keyframe, from every demo camera.
        assert_eq!(episode.observations.len(), demo.episode.observations.len());
        for list in episode.observations.values() {
            assert_eq!(list.len(), episode.keyframes.len() + 1);
            assert!(
                list.iter()
                    .all(|o| o.rgb.is_some() && o.depth.is_some() && o.mask.is_some())
            );
        }
        // The object states and the TCP targets moved with the transform.
        let t = r.transform.isometry();
        for (k, (ours, theirs)) in episode
            .keyframes
            .iter()
            .zip(&demo.episode.keyframes)
            .enumerate()
        {
            let want = t * theirs.action.t_world_tcp;
            assert!(
                (ours.action.t_world_tcp.translation.vector - want.translation.vector).norm()
                    < 1e-9,
                "keyframe {k}"
            );
        }
        let block0 = episode.steps[0].objects["block"].translation.vector;
        let want = (t * world.initial_object_poses()["block"])
            .translation
            .vector;
        assert!((block0 - want).norm() < 2e-3, "{block0:?} vs {want:?}");
        // The wrist camera rides on the imagined hand, not the original one.
        let wrist = &episode.observations["wrist"];
        let last = wrist.last().expect("frames");
        let step = episode
            .steps
            .iter()
            .min_by_key(|s| s.time_ns.abs_diff(last.time_ns))
            .expect("steps");
        let hand = step.links["panda_hand"];
        let rel = hand.inverse() * last.camera.t_world_camera;
        let first_rel =
            episode.steps[0].links["panda_hand"].inverse() * wrist[0].camera.t_world_camera;
        assert!((rel.translation.vector - first_rel.translation.vector).norm() < 1e-6);
        if r.transform != EquivariantTransform::Identity {
            // Joint states are the imagined robot's: they differ from the demo's.
            let a = &episode.steps.last().expect("steps").joints.positions;
            let b = &demo.episode.steps.last().expect("steps").joints.positions;
            let diff: f64 = a.iter().zip(b).map(|(x, y)| (x - y).abs()).sum();
            assert!(diff > 1e-3, "joint states were copied from the demo");
        }
    }
}

#[test]
fn the_same_inputs_and_seed_give_byte_identical_files() {
    let (world, demo) = setup();
    let a = tempfile::tempdir().expect("tempdir");
    let b = tempfile::tempdir().expect("tempdir");
    let options = small(2);
    generate(
        world,
        "world",
        std::slice::from_ref(demo),
        &options,
        a.path(),
        &|_| {},
    )
    .expect("a");
    generate(
        world,
        "world",
        std::slice::from_ref(demo),
        &options,
        b.path(),
        &|_| {},
    )
    .expect("b");
    let (fa, fb) = (files(a.path()), files(b.path()));
    assert!(fa.iter().any(|(n, _)| n.starts_with("episodes/")));
    assert_eq!(fa.len(), fb.len());
    for ((na, ba), (nb, bb)) in fa.iter().zip(&fb) {
        assert_eq!(na, nb);
        assert!(ba == bb, "{na} differs between two runs");
    }
    // A run that finds some records done (as after a crash) ends with the same files.
    std::fs::remove_file(a.path().join("records/000001.json")).expect("remove");
    std::fs::remove_file(a.path().join("dataset.json")).expect("remove");
    generate(
        world,
        "world",
        std::slice::from_ref(demo),
        &options,
        a.path(),
        &|_| {},
    )
    .expect("resume");
    assert_eq!(files(a.path()), fb);
}

#[test]
fn augmentations_add_distractors_and_recolour_the_table() {
    let (world, demo) = setup();
    let plain = tempfile::tempdir().expect("tempdir");
    let aug = tempfile::tempdir().expect("tempdir");
    let base = small(0);
    let augmented = GenerateOptions {
        augment: Augmentations {
            patches: 3,
            table_color: true,
            distractors: 2,
        },
        ..base.clone()
    };
    let m0 = generate(
        world,
        "world",
        std::slice::from_ref(demo),
        &base,
        plain.path(),
        &|_| {},
    )
    .expect("plain");
    let m1 = generate(
        world,
        "world",
        std::slice::from_ref(demo),
        &augmented,
        aug.path(),
        &|_| {},
    )
    .expect("augmented");
    assert!(
        m0.candidates[0].accepted && m1.candidates[0].accepted,
        "{:?}",
        m1.candidates[0]
    );
    // Distractors are simulated and recorded but not verified.
    assert!(!m1.candidates[0].errors.contains_key("distractor_0"));
    let read = |dir: &Path, m: &drema_sim::imagine::DatasetManifest| {
        EpisodeReader::open(dir.join(m.candidates[0].file.as_ref().expect("file")))
            .expect("open")
            .read_episode()
            .expect("read")
    };
    let (e0, e1) = (read(plain.path(), &m0), read(aug.path(), &m1));
    let objects = &e1.keyframes[0].objects;
    assert!(objects.contains_key("distractor_0") && objects.contains_key("distractor_1"));
    let front0 = e0.observations["front"][0].rgb.as_ref().expect("rgb");
    let front1 = e1.observations["front"][0].rgb.as_ref().expect("rgb");
    let changed = front0
        .data()
        .chunks(3)
        .zip(front1.data().chunks(3))
        .filter(|(a, b)| a.iter().zip(*b).any(|(x, y)| x.abs_diff(*y) > 30))
        .count();
    assert!(
        changed > front0.data().len() / 3 / 5,
        "only {changed} pixels changed"
    );
}

#[test]
fn replays_repeat_the_original_with_their_own_augmentations() {
    let (world, demo) = setup();
    let out = tempfile::tempdir().expect("tempdir");
    let options = GenerateOptions {
        candidates: CandidateSource::Replays { count: 2 },
        augment: Augmentations {
            patches: 2,
            table_color: true,
            distractors: 0,
        },
        ..small(0)
    };
    let m = generate(
        world,
        "world",
        std::slice::from_ref(demo),
        &options,
        out.path(),
        &|_| {},
    )
    .expect("replays");
    assert_eq!(m.candidates.len(), 2);
    assert!(
        m.candidates.iter().all(|c| c.accepted),
        "{:?}",
        m.candidates
    );
    let front = |i: usize| {
        EpisodeReader::open(
            out.path()
                .join(m.candidates[i].file.as_ref().expect("file")),
        )
        .expect("open")
        .read_episode()
        .expect("read")
        .observations["front"][0]
            .rgb
            .clone()
            .expect("rgb")
    };
    let (a, b) = (front(0), front(1));
    let changed = a
        .data()
        .chunks(3)
        .zip(b.data().chunks(3))
        .filter(|(x, y)| x.iter().zip(*y).any(|(p, q)| p.abs_diff(*q) > 30))
        .count();
    assert!(
        changed > a.data().len() / 3 / 10,
        "only {changed} pixels differ"
    );
}

#[test]
fn robust_verification_keeps_only_what_survives_perturbed_physics() {
    use drema_sim::imagine::Robustness;
    let (world, demo) = setup();
    let run = |robust: Robustness| {
        let dir = tempfile::tempdir().unwrap();
        let options = GenerateOptions {
            render: false,
            robust,
            ..small(6)
        };
        generate(
            world,
            "world",
            std::slice::from_ref(demo),
            &options,
            dir.path(),
            &|_| {},
        )
        .expect("generate")
    };
    let nominal = run(Robustness::default());
    let accepted: Vec<u32> = nominal
        .candidates
        .iter()
        .filter(|r| r.accepted)
        .map(|r| r.candidate)
        .collect();
    assert!(!accepted.is_empty());
    // Objects moved by up to 3 cm and friction scaled up to ×20 before each trial: a push
    // that ends within 15 mm of its goal every time is not what physics does.
    let harsh = run(Robustness {
        trials: 3,
        friction_factor: 20.0,
        mass_fraction: 0.5,
        position: 0.03,
        yaw: 0.3,
    });
    let mut refused = 0;
    for r in &harsh.candidates {
        if r.accepted {
            assert!(
                accepted.contains(&r.candidate),
                "robust but not nominal: {r:?}"
            );
        } else if accepted.contains(&r.candidate) {
            assert_eq!(r.reason.as_deref(), Some("not_robust"), "{r:?}");
            assert!(
                r.detail.contains("perturbation") && r.detail.contains("friction ×"),
                "{}",
                r.detail
            );
            refused += 1;
        }
    }
    assert!(refused > 0, "no nominal acceptance failed the harsh trials");
}

#[test]
fn a_demo_recorded_at_another_tcp_is_refused_with_the_tcp_that_fixes_it() {
    let (world, demo) = setup();
    // The demo replays in its own world model, and its keyframes agree with its joints.
    assert_eq!(demo.replay_failure, None);
    let robot = world.robot.as_ref().expect("robot");
    let agreement = drema_sim::robot::demo_agreement(&robot.model, &robot.base, &demo.episode);
    assert!(agreement.agrees(), "{agreement:?}");
    assert!(
        agreement.compared >= 3 && agreement.distance_m < 3e-3,
        "{agreement:?}"
    );
    // Keyframes recorded 16 cm further along the TCP's z (the fingertips where the
    // description's TCP is the hand): refused, with the [tcp] that makes them agree (within
    // the arm's own tracking of its keyframes, a millimetre or so while it pushes).
    let along = nalgebra::Isometry3::translation(0.0, 0.0, 0.16);
    let mut shifted = demo.episode.clone();
    for k in &mut shifted.keyframes {
        k.action.t_world_tcp *= along;
    }
    let fix = drema_sim::robot::demo_agreement(&robot.model, &robot.base, &shifted)
        .tcp_fix
        .expect("one fixed transform in the TCP frame");
    let want = robot.model.tcp_offset * along;
    let off = (fix.translation.vector - want.translation.vector).norm();
    assert!(off < 3e-3, "the suggested [tcp] is {off} m from the truth");
    let err = prepare_demo(world, "shifted.mcap", shifted, &small(0))
        .expect_err("a demo whose keyframes are not where its joints put the TCP");
    let text = err.to_string();
    eprintln!("{text}");
    assert!(
        text.contains("shifted.mcap") && text.contains("mm apart"),
        "{text}"
    );
    let t = fix
        .translation
        .vector
        .map(|v| if v.abs() < 5e-5 { 0.0 } else { v });
    let xyz = format!("xyz = [{:.4}, {:.4}, {:.4}]", t.x, t.y, t.z);
    assert!(
        text.contains("[tcp]") && text.contains(&xyz),
        "{text} should suggest {xyz}"
    );
    // The same offset in the world frame (the base 5 cm off): the base is named instead.
    let mut moved = demo.episode.clone();
    let base = nalgebra::Isometry3::translation(0.05, -0.02, 0.0);
    for k in &mut moved.keyframes {
        k.action.t_world_tcp = base * k.action.t_world_tcp;
    }
    let fix = drema_sim::robot::demo_agreement(&robot.model, &robot.base, &moved)
        .base_fix
        .expect("one fixed transform in the world frame");
    let off = (fix.translation.vector - (base * robot.base).translation.vector).norm();
    assert!(off < 3e-3, "the suggested base is {off} m from the truth");
    let text = prepare_demo(world, "moved.mcap", moved, &small(0))
        .expect_err("a demo whose base is elsewhere")
        .to_string();
    // (Its TCP keeps one orientation, so a fixed TCP offset explains it too.)
    assert!(text.contains("base is elsewhere"), "{text}");
    // Keyframes and joints of different motions: neither fix is offered.
    let mut scrambled = demo.episode.clone();
    let n = scrambled.keyframes.len();
    for i in 0..n / 2 {
        let (a, b) = (
            scrambled.keyframes[i].action.t_world_tcp,
            scrambled.keyframes[n - 1 - i].action.t_world_tcp,
        );
        scrambled.keyframes[i].action.t_world_tcp = b;
        scrambled.keyframes[n - 1 - i].action.t_world_tcp = a;
    }
    let text = prepare_demo(world, "scrambled.mcap", scrambled, &small(0))
        .expect_err("scrambled keyframes")
        .to_string();
    assert!(text.contains("not of the same motion"), "{text}");
}

#[test]
fn a_demo_whose_own_replay_fails_is_reported_before_any_candidate() {
    let (world, demo) = setup();
    // The block's recorded goal moved 10 cm: the replay cannot reach it.
    let mut episode = demo.episode.clone();
    let last = episode.keyframes.len() - 1;
    for (_, pose) in episode.keyframes[last].objects.iter_mut() {
        pose.translation.vector.y += 0.10;
    }
    if let Some(step) = episode.steps.last_mut() {
        for (_, pose) in step.objects.iter_mut() {
            pose.translation.vector.y += 0.10;
        }
    }
    let context = prepare_demo(world, "moved_goal.mcap", episode, &small(1)).expect("prepared");
    let why = context.replay_failure.clone().expect("the replay fails");
    assert!(
        why.contains("error_above_tau") && why.contains("mm from its goal"),
        "{why}"
    );
    let dir = tempfile::tempdir().expect("tempdir");
    let manifest =
        generate(world, "world", &[context], &small(1), dir.path(), &|_| {}).expect("generate");
    assert_eq!(manifest.failed_replays.get("moved_goal.mcap"), Some(&why));
}
