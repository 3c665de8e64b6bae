//! `build` against the ground truth of the reference tasks: real scans from the reality
//! renderer, real TSDF meshes, real physics on the result.

use std::sync::OnceLock;

use drema_core::episode::Episode;
use drema_sim::build::{BuildError, BuildOptions, build};
use drema_sim::physics::SceneOptions;
use drema_sim::world::WorldModel;
use drema_tasks::record::{ScanOptions, record_scan};
use drema_tasks::tasks::{Placement, TaskInstance, TaskKind};
use nalgebra::{Point3, UnitQuaternion, Vector3};

fn scan_options() -> ScanOptions {
    ScanOptions {
        views: 60,
        width: 240,
        height: 180,
        ..Default::default()
    }
}

fn slide_block() -> &'static (TaskInstance, Episode, WorldModel) {
    static CELL: OnceLock<(TaskInstance, Episode, WorldModel)> = OnceLock::new();
    CELL.get_or_init(|| {
        let instance = TaskKind::SlideBlock.instance(0, 3, Placement::InDistribution);
        let scan = record_scan(&instance, &scan_options()).expect("scan");
        let world = build(
            &scan,
            "slide_block scan",
            &BuildOptions::default(),
            &mut |_| {},
        )
        .expect("build");
        (instance, scan, world)
    })
}

fn no_progress() -> impl FnMut(drema_sim::build::BuildEvent) {
    |_| {}
}

#[test]
fn the_objects_of_a_scan_come_back_where_they_are_with_closed_meshes() {
    let (instance, _, world) = slide_block();
    let (report, _) =
        drema_tasks::quality::assess(instance, world, &BuildOptions::default().policy_cameras)
            .expect("assess");
    assert_eq!(world.objects.len(), instance.objects.len());
    for (o, truth) in report.objects.iter().zip(&instance.objects) {
        assert_eq!(o.name, truth.spec.name);
        assert!(
            o.position_error < 0.003,
            "{}: {} m off",
            o.name,
            o.position_error
        );
        assert!(o.chamfer < 0.003, "{}: Chamfer {} m", o.name, o.chamfer);
    }
    for o in &world.objects {
        assert!(o.mesh.is_closed(), "{}: the mesh has holes", o.record.name);
        assert!(!o.collider.is_empty());
        assert!((o.record.mass - 700.0 * o.record.volume).abs() < 1e-9);
        // Markers are flat: fixed and without contacts; the block is neither.
        let marker = o.record.name.ends_with("_target");
        assert_eq!(o.record.fixed, marker, "{}", o.record.name);
        assert_eq!(o.record.collidable, !marker, "{}", o.record.name);
        // Gaussians in the object frame, around its origin.
        assert!(!o.gaussians.is_empty());
        let far = o
            .gaussians
            .means
            .iter()
            .map(|m| Vector3::new(m[0], m[1], m[2]).norm())
            .fold(0.0f32, f32::max);
        assert!(
            far < 0.06,
            "{}: a Gaussian {far} m from the origin",
            o.record.name
        );
    }
    // Renders of the model look like the reality renders.
    for c in &report.cameras {
        assert!(c.psnr > 25.0, "{}: PSNR {} dB", c.camera, c.psnr);
        assert!(c.coverage > 0.6, "{}: coverage {}", c.camera, c.coverage);
    }
}

#[test]
fn the_table_is_the_plane_z_0_and_the_background_keeps_clear_of_objects_and_robot() {
    let (instance, _, world) = slide_block();
    let p = world.manifest.table.plane;
    assert!(p[2] > 0.9999 && p[3].abs() < 0.001, "plane {p:?}");
    // The hull spans the visible table (1.1 × 1.2 m, partly hidden by the robot).
    let xs: Vec<f64> = world.manifest.table.hull.iter().map(|v| v[0]).collect();
    let span = xs.iter().cloned().fold(f64::NEG_INFINITY, f64::max)
        - xs.iter().cloned().fold(f64::INFINITY, f64::min);
    assert!(span > 0.7, "table hull spans {span} m in x");
    let block = &instance.objects[0];
    assert_eq!(block.spec.name, "block");
    let to_block = block.spec.pose.inverse();
    for m in &world.background.means {
        let q = to_block * Point3::new(m[0] as f64, m[1] as f64, m[2] as f64);
        let outside = Vector3::new(q.x.abs() - 0.025, q.y.abs() - 0.025, q.z.abs() - 0.025)
            .map(|v| v.max(0.0))
            .norm();
        assert!(
            outside > 0.005,
            "a background Gaussian {outside} m from the block"
        );
    }
    let robot = world.robot.as_ref().expect("a robot");
    assert!(robot.gaussians.len() > 1000);
    assert_eq!(
        robot.gaussians.labels.as_ref().map(|l| l.len()),
        Some(robot.gaussians.len())
    );
}

#[test]
fn a_saved_world_loads_back_and_its_objects_rest_on_its_table() {
    let (_, _, world) = slide_block();
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("world");
    world.save(&path).expect("save");
    // Saving again replaces the world in place.
    world.save(&path).expect("save again");
    let back = WorldModel::load(&path).expect("load");
    assert_eq!(back.manifest, world.manifest);
    assert_eq!(back.background.len(), world.background.len());
    for (a, b) in back.objects.iter().zip(&world.objects) {
        assert_eq!(a.gaussians.len(), b.gaussians.len());
        assert_eq!(a.mesh.triangles.len(), b.mesh.triangles.len());
        assert_eq!(a.collider.len(), b.collider.len());
    }
    let mut scene = back.scene(&SceneOptions::default()).expect("scene");
    let before = scene.object_pose("block").expect("block");
    scene.step_n(240);
    let after = scene.object_pose("block").expect("block");
    let moved = (after.translation.vector - before.translation.vector).norm();
    assert!(
        moved < 0.003,
        "the block moved {moved} m resting on the table"
    );
    // A directory that is not a world is never replaced.
    let other = dir.path().join("precious");
    std::fs::create_dir_all(&other).expect("mkdir");
    std::fs::write(other.join("notes.txt"), "keep").expect("write");
    assert!(world.save(&other).is_err());
    assert!(other.join("notes.txt").exists());
}

#[test]
fn per_view_mask_labels_need_not_agree_and_no_masks_means_clustering() {
    let (instance, scan, world) = slide_block();
    // Scramble every view's label numbers (as a per-frame segmenter would) and drop names.
    let mut scrambled = scan.clone();
    scrambled.metadata.mask_labels.clear();
    for (i, o) in scrambled.observations.values_mut().flatten().enumerate() {
        if let Some(mask) = &mut o.mask {
            for l in mask.data_mut() {
                if *l != 0 {
                    *l = (*l + 7 * i as u16) % 50 + 1;
                }
            }
        }
    }
    let rebuilt = build(
        &scrambled,
        "scrambled",
        &BuildOptions::default(),
        &mut no_progress(),
    )
    .expect("build");
    assert_eq!(rebuilt.objects.len(), world.objects.len());
    for o in &world.objects {
        let p = o.pose.translation.vector;
        let nearest = rebuilt
            .objects
            .iter()
            .map(|r| (r.pose.translation.vector - p).norm())
            .fold(f64::INFINITY, f64::min);
        assert!(
            nearest < 0.002,
            "{} not found again ({nearest} m)",
            o.record.name
        );
    }
    // Without masks the block is found by clustering (the 2 mm markers are part of the table).
    let options = BuildOptions {
        use_masks: false,
        ..Default::default()
    };
    let clustered = build(scan, "scan", &options, &mut no_progress()).expect("build");
    assert!(!clustered.manifest.build.from_masks);
    assert_eq!(clustered.objects.len(), 1);
    let truth = instance.objects[0].spec.pose.translation.vector;
    let found = clustered.objects[0].pose.translation.vector;
    assert!((found - truth).norm() < 0.003, "{found:?} vs {truth:?}");
}

#[test]
fn bad_scans_are_refused_with_the_reason() {
    let (_, scan, _) = slide_block();
    let mut few = scan.clone();
    for list in few.observations.values_mut() {
        list.truncate(5);
    }
    let err = build(
        &few,
        "few.mcap",
        &BuildOptions::default(),
        &mut no_progress(),
    )
    .expect_err("too few views");
    assert!(
        matches!(err, BuildError::TooFewViews { found: 5, .. }),
        "{err}"
    );
    assert!(err.to_string().starts_with("few.mcap: 5 views"), "{err}");

    let mut no_depth = scan.clone();
    no_depth.observations.values_mut().next().expect("camera")[3].depth = None;
    let err = build(
        &no_depth,
        "nodepth.mcap",
        &BuildOptions::default(),
        &mut no_progress(),
    )
    .expect_err("no depth");
    assert!(
        err.to_string().contains("view 3") && err.to_string().contains("no depth"),
        "{err}"
    );

    let mut bad_pose = scan.clone();
    let view = &mut bad_pose.observations.values_mut().next().expect("camera")[10];
    view.camera.t_world_camera.rotation *=
        UnitQuaternion::from_axis_angle(&Vector3::x_axis(), 5f64.to_radians());
    let err = build(
        &bad_pose,
        "pose.mcap",
        &BuildOptions::default(),
        &mut no_progress(),
    )
    .expect_err("a bad pose");
    assert!(
        matches!(err, BuildError::PosesDisagree { view: 10, .. }),
        "{err}"
    );
}

#[test]
fn progress_covers_every_stage() {
    let (_, scan, _) = slide_block();
    let mut stages = Vec::new();
    build(scan, "scan", &BuildOptions::default(), &mut |e| {
        if stages.last() != Some(&e.stage) {
            stages.push(e.stage);
        }
    })
    .expect("build");
    use drema_sim::build::BuildStage::*;
    assert_eq!(
        stages,
        vec![Views, Segmentation, Objects, Background, Coverage]
    );
}

#[test]
fn robot_gaussians_follow_their_links_and_objects_their_poses() {
    let (_, _, world) = slide_block();
    let links = world.initial_link_poses();
    let objects = world.initial_object_poses();
    let at_scan = world.compose(&objects, &links);
    // Lift the hand's links and the fingers by 10 cm, and move the block 5 cm along y.
    let lift = nalgebra::Translation3::new(0.0, 0.0, 0.1);
    let moved_links: Vec<_> = links
        .iter()
        .map(|(n, p)| {
            let hand = n.contains("hand") || n.contains("finger") || n.contains("tcp");
            (n.clone(), if hand { lift * p } else { *p })
        })
        .collect();
    let mut moved_objects = objects.clone();
    let block = moved_objects.get_mut("block").expect("block");
    *block = nalgebra::Translation3::new(0.0, 0.05, 0.0) * *block;
    let moved = world.compose(&moved_objects, &moved_links);
    assert_eq!(moved.len(), at_scan.len());
    let labels = at_scan.labels.as_ref().expect("labels");
    let block_label = world.objects[0].record.label;
    let (mut lifted, mut robot) = (0, 0);
    for ((m, s), label) in moved.means.iter().zip(&at_scan.means).zip(labels) {
        let d: Vec<f32> = (0..3).map(|a| m[a] - s[a]).collect();
        match *label {
            0 => assert_eq!(d, vec![0.0; 3], "the background stays"),
            1000 => {
                robot += 1;
                if (d[2] - 0.1).abs() < 1e-5 {
                    lifted += 1;
                } else {
                    assert!(
                        d.iter().all(|v| v.abs() < 1e-6),
                        "only hand links moved: {d:?}"
                    );
                }
            }
            l if l == block_label => assert!((d[1] - 0.05).abs() < 1e-5 && d[0].abs() < 1e-5),
            _ => assert!(d.iter().all(|v| v.abs() < 1e-6)),
        }
    }
    assert!(
        lifted > 100 && lifted < robot,
        "{lifted} of {robot} robot Gaussians lifted"
    );
}
