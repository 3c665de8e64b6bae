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
        if m[2].abs() < 0.004 {
            continue; // the table plane, completed under the block
        }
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
        list.truncate(2);
    }
    let err = build(
        &few,
        "few.mcap",
        &BuildOptions::default(),
        &mut no_progress(),
    )
    .expect_err("too few views");
    assert!(
        matches!(err, BuildError::TooFewViews { found: 2, .. }),
        "{err}"
    );
    assert!(err.to_string().starts_with("few.mcap: 2 views"), "{err}");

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
    let (_, _, built) = slide_block();
    // Moving the block uncovers the table patch under it (checked at the end); without the
    // patches' labels every Gaussian keeps its place in the composed cloud.
    let mut world = built.clone();
    world.background.labels = None;
    let world = &world;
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
    // With the labels, the table patch under the block is drawn only once the block moved,
    // and it lies where the block stood.
    let hidden = built.compose(&objects, &links);
    let shown = built.compose(&moved_objects, &links);
    let patch: Vec<usize> = (0..built.background.len())
        .filter(|&i| built.background.labels.as_ref().unwrap()[i] == block_label)
        .collect();
    assert!(patch.len() > 20, "{} patch Gaussians", patch.len());
    assert_eq!(shown.len(), hidden.len() + patch.len());
    let at = built.objects[0].pose.translation.vector;
    for &i in &patch {
        let m = built.background.means[i];
        assert!(m[2].abs() < 0.003, "a patch Gaussian off the table: {m:?}");
        assert!(
            (m[0] as f64 - at.x).hypot(m[1] as f64 - at.y) < 0.06,
            "a patch Gaussian far from the block: {m:?}"
        );
    }
}

/// Colour distance of every pixel of `region` to the mean of `ring`, and the same for the
/// ring's own pixels (its variation): the 95th percentiles of both.
fn region_vs_ring(rgb: &[[f32; 3]], region: &[usize], ring: &[usize]) -> (f64, f64) {
    let mean = ring.iter().fold([0.0f64; 3], |mut m, &i| {
        for c in 0..3 {
            m[c] += rgb[i][c] as f64 / ring.len() as f64;
        }
        m
    });
    let dist = |i: usize| {
        (0..3)
            .map(|c| (rgb[i][c] as f64 - mean[c]).powi(2))
            .sum::<f64>()
            .sqrt()
            * 255.0
    };
    let p95 = |mut v: Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[(v.len() * 95 / 100).min(v.len() - 1)]
    };
    (
        p95(region.iter().map(|&i| dist(i)).collect()),
        p95(ring.iter().map(|&i| dist(i)).collect()),
    )
}

/// The pixels of `camera` whose ray meets the table plane z = 0 within `inner` of (x, y)
/// (region) and between `inner + 0.01` and `outer` (ring), metres.
fn footprint_pixels(
    camera: &drema_core::camera::CameraFrame,
    centre: [f64; 2],
    inner: f64,
    outer: f64,
) -> (Vec<usize>, Vec<usize>) {
    let (mut region, mut ring) = (Vec::new(), Vec::new());
    let eye = camera.t_world_camera.translation.vector;
    for v in 0..camera.height {
        for u in 0..camera.width {
            let p = camera.unproject_world(&nalgebra::Point2::new(u as f64, v as f64), 1.0);
            let dir = p.coords - eye;
            if dir.z >= -1e-9 {
                continue;
            }
            let hit = eye + dir * (-eye.z / dir.z);
            let d = (hit.x - centre[0]).hypot(hit.y - centre[1]);
            let i = (v * camera.width + u) as usize;
            if d < inner {
                region.push(i);
            } else if d > inner + 0.01 && d < outer {
                ring.push(i);
            }
        }
    }
    (region, ring)
}

#[test]
fn the_table_is_completed_where_objects_and_the_robot_base_stood() {
    let (instance, _, world) = slide_block();
    // Objects and robot gone: only the background is drawn.
    let mut empty = world.clone();
    empty.objects.clear();
    empty.robot = None;
    let camera = drema_sim::rig::CameraRig::default().fixed_frames()[0].clone();
    let out = &empty.render(std::slice::from_ref(&camera), &Default::default())[0];
    let block = instance.objects[0].spec.pose.translation.vector;
    let (region, ring) = footprint_pixels(&camera, [block.x, block.y], 0.03, 0.08);
    assert!(region.len() > 20, "{} footprint pixels", region.len());
    for &i in &region {
        assert!(
            out.alpha[i] > 0.8,
            "footprint pixel {i} alpha {}",
            out.alpha[i]
        );
        assert!(
            out.depth_median[i] > 0.0,
            "footprint pixel {i} has no depth"
        );
    }
    let (inside, own) = region_vs_ring(&out.color, &region, &ring);
    assert!(
        inside <= own + 4.0,
        "the block's footprint differs from the table by {inside:.1} levels, the table from itself by {own:.1}"
    );
    // Without the completion the footprint is a hole (the check above can fail).
    let (_, scan, _) = slide_block();
    let unfilled = build(
        scan,
        "scan",
        &BuildOptions {
            fill_table: false,
            ..Default::default()
        },
        &mut no_progress(),
    )
    .expect("build");
    let mut bare = unfilled.clone();
    bare.objects.clear();
    bare.robot = None;
    let hole = &bare.render(std::slice::from_ref(&camera), &Default::default())[0];
    assert!(region.iter().any(|&i| hole.alpha[i] < 0.5));
    // Under an environment transform the background moves; where the robot's base stood the
    // table is whole, and no piece of the robot moved with it.
    let t = nalgebra::Translation3::new(0.15, 0.15, 0.0);
    let mut moved = empty.clone();
    moved.background.transform(
        &nalgebra::Isometry3::from_parts(t, Default::default()),
        None,
    );
    let out = &moved.render(std::slice::from_ref(&camera), &Default::default())[0];
    let (region, ring) = footprint_pixels(&camera, [0.15, 0.15], 0.08, 0.16);
    assert!(region.len() > 20);
    for &i in &region {
        assert!(
            out.alpha[i] > 0.8 && out.depth_median[i] > 0.0,
            "a hole where the robot base stood (pixel {i}, alpha {})",
            out.alpha[i]
        );
    }
    let (inside, own) = region_vs_ring(&out.color, &region, &ring);
    assert!(
        inside <= own + 4.0,
        "the base's footprint differs from the table by {inside:.1} levels, the table from itself by {own:.1}"
    );
    let robot = world.robot.as_ref().expect("robot");
    let surfaces = drema_sim::robot::link_surfaces(&robot.model, 0.005, 0).expect("surfaces");
    let poses: std::collections::BTreeMap<String, drema_core::geometry::Pose> =
        world.initial_link_poses().into_iter().collect();
    let cell = |p: &[f64; 3]| [0, 1, 2].map(|a| (p[a] / 0.01).floor() as i32);
    let mut occupied = std::collections::HashSet::new();
    for s in &surfaces {
        if let Some(pose) = poses.get(&s.link) {
            for x in &s.samples {
                let p = pose * x.position;
                occupied.insert(cell(&[p.x, p.y, p.z]));
            }
        }
    }
    let remnants = world
        .background
        .means
        .iter()
        .filter(|m| m[2] > 0.005 && occupied.contains(&cell(&m.map(|v| v as f64))))
        .count();
    assert_eq!(remnants, 0, "background Gaussians on the robot's links");
}

#[test]
fn masks_that_name_the_table_never_make_it_an_object_and_huge_objects_are_refused() {
    let (_, scan, world) = slide_block();
    // A segmenter's masks: the table gets a label of its own.
    let relabel = |name: &str| {
        let mut s = scan.clone();
        s.metadata.mask_labels.insert(77, name.to_string());
        for list in s.observations.values_mut() {
            for o in list.iter_mut() {
                let (Some(mask), Some(depth)) = (o.mask.as_mut(), o.depth.as_ref()) else {
                    continue;
                };
                for (m, z) in mask.data_mut().iter_mut().zip(depth.data()) {
                    if *m == 0 && *z > 0.0 {
                        *m = 77;
                    }
                }
            }
        }
        s
    };
    let names = |w: &WorldModel| -> Vec<String> {
        w.objects.iter().map(|o| o.record.name.clone()).collect()
    };
    let table = build(
        &relabel("table"),
        "scan",
        &BuildOptions::default(),
        &mut no_progress(),
    )
    .expect("build");
    assert_eq!(names(&table), names(world));
    let thing = build(
        &relabel("thing"),
        "scan",
        &BuildOptions::default(),
        &mut no_progress(),
    )
    .expect("build");
    assert!(
        !names(&thing).contains(&"thing".to_string()),
        "the table became an object: {:?}",
        names(&thing)
    );
    assert!(
        thing
            .manifest
            .build
            .warnings
            .iter()
            .any(|w| w.contains("object thing") && w.contains("implausible")),
        "{:?}",
        thing.manifest.build.warnings
    );
}

#[test]
fn object_properties_come_from_the_file_and_unknown_names_are_warned_about() {
    let (_, scan, _) = slide_block();
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("props.toml");
    std::fs::write(
        &file,
        "[default]\nfriction = 0.8\n\n[block]\nmass = 0.2\nrestitution = 0.1\n\n[cup]\nfriction = 0.2\n",
    )
    .unwrap();
    let options = BuildOptions {
        object_props: drema_sim::world::read_object_props(&file).expect("props"),
        ..Default::default()
    };
    let world = build(scan, "scan", &options, &mut no_progress()).expect("build");
    let block = world
        .objects
        .iter()
        .find(|o| o.record.name == "block")
        .unwrap();
    assert_eq!(block.record.mass, 0.2);
    assert_eq!(block.record.restitution, 0.1);
    assert_eq!(block.record.friction, 0.8);
    assert!(
        world
            .manifest
            .build
            .warnings
            .iter()
            .any(|w| w.contains("\"cup\""))
    );
    let spec = world.object_spec(block).expect("spec");
    assert_eq!(spec.friction, 0.8);
    std::fs::write(&file, "[block]\nmass = 0.2\ndensity = 300\n").unwrap();
    let err = drema_sim::world::read_object_props(&file)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("not both") && err.contains("props.toml"),
        "{err}"
    );
    std::fs::write(&file, "[block]\nmas = 0.2\n").unwrap();
    let err = drema_sim::world::read_object_props(&file)
        .unwrap_err()
        .to_string();
    assert!(err.contains("mas"), "{err}");
}

#[test]
fn a_robot_appearance_from_one_scan_dresses_the_robot_of_another() {
    use drema_sim::robot::RobotAppearance;
    let (instance, scan, _) = slide_block();
    let (asset, coverage, _) =
        drema_sim::build::robot_appearance(scan, "scan", &BuildOptions::default()).expect("asset");
    let hand = |c: &[drema_sim::world::LinkCoverage]| {
        c.iter()
            .find(|c| c.link == "panda_hand")
            .cloned()
            .expect("hand")
    };
    assert!(hand(&coverage).seen_fraction > 0.3, "{:?}", hand(&coverage));
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("panda.ply");
    asset.save(&path).unwrap();
    let asset = RobotAppearance::load(&path).unwrap();
    // A scan that never circles the robot, dressed with the asset.
    let blind = record_scan(
        instance,
        &ScanOptions {
            robot_views: 0,
            ..scan_options()
        },
    )
    .unwrap();
    let options = BuildOptions {
        robot_splats: Some((path.display().to_string(), asset)),
        ..Default::default()
    };
    let world = build(&blind, "blind scan", &options, &mut no_progress()).expect("build");
    let record = &world.robot.as_ref().unwrap().record;
    for c in &record.link_coverage {
        assert!(
            c.seen_fraction > 0.95 || c.seen_gaussians + c.urdf_gaussians == 0,
            "{c:?}"
        );
    }
    assert!(
        !world
            .manifest
            .build
            .warnings
            .iter()
            .any(|w| w.contains("no Gaussians")),
        "{:?}",
        world.manifest.build.warnings
    );
    // Without the asset the same scan warns, naming the hand.
    let bare = build(
        &blind,
        "blind scan",
        &BuildOptions::default(),
        &mut no_progress(),
    )
    .unwrap();
    assert!(
        bare.manifest
            .build
            .warnings
            .iter()
            .any(|w| w.contains("panda_hand") && w.contains("no Gaussians")),
        "{:?}",
        bare.manifest.build.warnings
    );
}

#[test]
fn a_scan_without_a_urdf_gets_the_panda_only_when_its_joints_are_the_pandas() {
    let (_, scan, _) = slide_block();
    // The Panda's joint names and no URDF: the bundled Panda, and the build says so.
    let mut bare = scan.clone();
    bare.robot_urdf = None;
    bare.robot_description = None;
    let mut messages = Vec::new();
    let world = build(&bare, "bare.mcap", &BuildOptions::default(), &mut |e| {
        messages.push(e.message)
    })
    .expect("a Panda scan without its URDF builds");
    let robot = world.robot.as_ref().expect("a robot");
    assert_eq!(robot.model.name(), "Franka Emika Panda");
    assert!(
        world
            .manifest
            .build
            .warnings
            .iter()
            .chain(&messages)
            .any(|w| w.contains("no URDF") && w.contains("bundled Panda")),
        "{:?}",
        world.manifest.build.warnings
    );
    // Another robot's joint names and no URDF: refused, naming both robots' joints.
    let mut other = bare.clone();
    for step in &mut other.steps {
        for name in &mut step.joints.names {
            *name = name.replace("panda_", "xarm_");
        }
    }
    let err = build(
        &other,
        "xarm.mcap",
        &BuildOptions::default(),
        &mut no_progress(),
    )
    .expect_err("another robot's joints");
    let text = err.to_string();
    for needle in [
        "xarm.mcap",
        "no URDF",
        "xarm_joint1",
        "panda_joint1",
        "--urdf",
    ] {
        assert!(text.contains(needle), "{needle}: {text}");
    }
    // The Panda's URDF with another robot's joint state: refused, naming both.
    let mut mismatched = scan.clone();
    mismatched.steps = other.steps.clone();
    let err = build(
        &mismatched,
        "mixed.mcap",
        &BuildOptions::default(),
        &mut no_progress(),
    )
    .expect_err("joint state of another robot");
    let text = err.to_string();
    for needle in ["xarm_joint1", "panda_joint1", "different robots", "Franka"] {
        assert!(text.contains(needle), "{needle}: {text}");
    }
}

#[test]
fn optimisation_fits_the_scan_and_the_world_keeps_it() {
    // A short optimisation: the held-out views get closer to the scan, the manifest records
    // what was done, every Gaussian keeps its part and link, and the world saves and loads at
    // SH degree 3.
    let (_, scan, plain) = slide_block();
    let mut optimize = drema_sim::build::OptimizeOptions::default();
    optimize.fit.iterations = 80;
    optimize.fit.compositing = drema_splat::render::Backend::Cpu;
    let options = BuildOptions {
        optimize: Some(optimize),
        ..BuildOptions::default()
    };
    let mut stages = Vec::new();
    let world = build(scan, "slide_block scan", &options, &mut |e| {
        if stages.last() != Some(&e.stage) {
            stages.push(e.stage);
        }
    })
    .expect("build");
    use drema_sim::build::BuildStage::*;
    assert_eq!(
        stages,
        vec![Views, Segmentation, Objects, Background, Optimize, Coverage]
    );
    let record = world.manifest.build.optimize.clone().expect("recorded");
    assert_eq!(record.iterations, 80);
    assert_eq!(record.compositor, "CPU");
    assert_eq!(
        record.held_out_views + record.train_views,
        plain.manifest.build.views
    );
    assert_eq!(
        record.held_out_views,
        plain.manifest.build.views.div_ceil(8)
    );
    let (before, after) = (record.before.unwrap(), record.after.unwrap());
    assert!(
        after.psnr > before.psnr + 1.0 && after.ssim > before.ssim,
        "held-out views {before:?} → {after:?}"
    );
    // The same objects, background patches and links as the plain build.
    assert_eq!(world.objects.len(), plain.objects.len());
    let patches = |w: &drema_sim::world::WorldModel| {
        w.background
            .labels
            .as_ref()
            .map_or(0, |l| l.iter().filter(|&&l| l != 0).count())
    };
    assert_eq!(patches(&world), patches(plain));
    let robot = world.robot.as_ref().expect("robot");
    let links = robot.record.links.len() as u16;
    assert!(
        robot
            .gaussians
            .labels
            .as_ref()
            .unwrap()
            .iter()
            .all(|&l| l < links)
    );
    assert_eq!(robot.gaussians.sh_degree, 3);
    assert!(world.objects.iter().all(|o| o.gaussians.sh_degree == 3));
    let dir = tempfile::tempdir().unwrap();
    world.save(dir.path()).expect("save");
    let back = drema_sim::world::WorldModel::load(dir.path()).expect("load");
    assert_eq!(back.manifest.build.optimize, world.manifest.build.optimize);
    assert_eq!(back.background.sh_degree, 3);
    assert_eq!(back.background.len(), world.background.len());
}

#[test]
fn a_wrist_scans_hand_eye_error_is_found_and_corrected() {
    // place_cube scanned by the hand camera (the arm moves), its recorded camera poses then
    // published with a hand–eye error of 3 mm and 0.3° (in the camera frame).
    let instance = TaskKind::PlaceCube.instance(0, 1, Placement::InDistribution);
    let options = ScanOptions {
        wrist: true,
        views: 48,
        width: 160,
        height: 120,
        ..Default::default()
    };
    let clean = record_scan(&instance, &options).expect("scan");
    let error = nalgebra::Isometry3::from_parts(
        nalgebra::Translation3::new(0.0, 0.003, 0.0),
        UnitQuaternion::from_scaled_axis(Vector3::new(0.3f64.to_radians(), 0.0, 0.0)),
    );
    let mut wrong = clean.clone();
    for list in wrong.observations.values_mut() {
        for o in list {
            o.camera.t_world_camera *= error;
        }
    }
    let built = |scan: &Episode| build(scan, "wrist scan", &BuildOptions::default(), &mut |_| {});
    let (a, b) = (built(&clean).expect("clean"), built(&wrong).expect("wrong"));
    let (ha, hb) = (
        a.manifest
            .build
            .hand_eye
            .clone()
            .expect("a wrist scan is refined"),
        b.manifest
            .build
            .hand_eye
            .clone()
            .expect("a wrist scan is refined"),
    );
    eprintln!("clean: {ha:?}\nwith the error: {hb:?}");
    // The clean scan needs nothing.
    assert!(
        !ha.applied && ha.distance < 3e-4 && ha.angle < 0.03f64.to_radians(),
        "{ha:?}"
    );
    // The error's rotation is recovered within 0.1°, and the views agree again.
    assert!(hb.applied, "{hb:?}");
    let found = UnitQuaternion::from_euler_angles(hb.rpy[0], hb.rpy[1], hb.rpy[2]);
    let off = (found * error.rotation).angle().to_degrees();
    assert!(off < 0.1, "rotation recovered to within {off}°: {hb:?}");
    // … and its translation (across the hand's motion: 3 mm along the camera's y) within 1 mm.
    let t = Vector3::from(hb.translation);
    let t_off = (found * error.translation.vector + t).norm();
    eprintln!("recovered to within {:.2} mm and {off:.3}°", t_off * 1e3);
    assert!(
        t_off < 1e-3,
        "translation recovered to within {t_off} m: {hb:?}"
    );
    assert!(hb.rms_after < hb.rms_before, "{hb:?}");
    // The objects stand where the clean scan's do, within 1.5 mm.
    for (oa, ob) in a.objects.iter().zip(&b.objects) {
        let d = (oa.pose.translation.vector - ob.pose.translation.vector).norm();
        assert!(
            d < 1.5e-3,
            "{}: {:.2} mm from the clean build",
            oa.record.name,
            d * 1e3
        );
    }
    assert_eq!(a.objects.len(), b.objects.len(), "no spurious objects");
}

#[test]
fn three_fixed_cameras_build_the_scene_their_frames_merged_and_the_unseen_completed() {
    // stack_blocks seen only by the policy rig's three fixed cameras (front, two shoulders),
    // 12 frames each with RealSense-like depth noise and holes (issue [17] point 4).
    let instance = TaskKind::StackBlocks.instance(0, 0, Placement::InDistribution);
    let scan_with = |frames: usize| {
        record_scan(
            &instance,
            &ScanOptions {
                width: 240,
                height: 180,
                fixed_frames: Some(frames),
                sensor: drema_tasks::sensor::SensorModel::named("depth").expect("a sensor"),
                ..Default::default()
            },
        )
        .expect("a fixed-camera scan")
    };
    let scan = scan_with(12);
    assert_eq!(scan.observations.len(), 3);
    let world = build(
        &scan,
        "fixed.mcap",
        &BuildOptions::default(),
        &mut no_progress(),
    )
    .expect("three fixed cameras build");
    let m = &world.manifest.build;
    assert_eq!(m.views, 3, "one view per still camera");
    assert_eq!(m.still_cameras.len(), 3);
    assert!(
        m.still_cameras
            .iter()
            .all(|c| c.frames == 12 && c.views == 1)
    );
    assert!(
        m.warnings.iter().any(|w| w.starts_with("only 3 views")),
        "{:?}",
        m.warnings
    );
    let (report, _) =
        drema_tasks::quality::assess(&instance, &world, &BuildOptions::default().policy_cameras)
            .expect("assess");
    // Every block, nothing else.
    assert_eq!(world.objects.len(), instance.objects.len());
    for (o, r) in world.objects.iter().zip(&report.objects) {
        assert!(
            r.position_error < 0.003,
            "{}: {} m off",
            r.name,
            r.position_error
        );
        // 125 cm³ blocks: the far sides no camera sees are completed by extrusion, not by the
        // grid's padding (which made them 3 % too large before).
        assert!(
            (o.record.volume * 1e6 - 125.0).abs() < 15.0,
            "{}: {} cm³",
            r.name,
            o.record.volume * 1e6
        );
        let f = o.record.observed_fraction.expect("a fused object has one");
        assert!(f > 0.5 && f < 0.97, "{}: {f} observed", r.name);
    }
    // Merging is what makes it work: the same cameras' single frames place the blocks worse.
    let single = build(
        &scan_with(1),
        "single.mcap",
        &BuildOptions::default(),
        &mut no_progress(),
    )
    .expect("single frames build");
    assert!(single.manifest.build.still_cameras.is_empty());
    let (one, _) =
        drema_tasks::quality::assess(&instance, &single, &BuildOptions::default().policy_cameras)
            .expect("assess");
    let mean = |r: &drema_tasks::quality::QualityReport| {
        r.objects.iter().map(|o| o.chamfer).sum::<f64>() / r.objects.len().max(1) as f64
    };
    eprintln!(
        "Chamfer, 12 frames merged: {} m; one frame: {} m",
        mean(&report),
        mean(&one)
    );
    assert!(mean(&report) < mean(&one), "merging did not help");
}

#[test]
fn an_object_the_views_see_through_is_a_phantom() {
    // Issue [17] point 3: an object needs consistent support across views.
    let (_, scan, world) = slide_block();
    let views: Vec<_> = scan
        .observations
        .values()
        .flatten()
        .filter_map(|o| Some((&o.camera, o.depth.as_ref()?)))
        .collect();
    let in_world =
        |o: &drema_sim::world::WorldObject, offset: Vector3<f64>| drema_splat::tsdf::Mesh {
            vertices: o
                .mesh
                .vertices
                .iter()
                .map(|v| {
                    let p = o.pose * Point3::from(*v) + offset;
                    [p.x, p.y, p.z]
                })
                .collect(),
            triangles: o.mesh.triangles.clone(),
        };
    let block = world
        .objects
        .iter()
        .find(|o| o.record.name == "block")
        .expect("the block");
    // The built block is where the views see it; the build recorded as much.
    let here = drema_sim::build::seen_through(&in_world(block, Vector3::zeros()), &views)
        .expect("the views see the block");
    assert!(here < 0.15, "the block itself is seen through {here}");
    assert_eq!(block.record.seen_through.map(|f| f < 0.15), Some(true));
    // The same block 15 cm up in the air, or 8 cm aside on bare table, is a phantom.
    for offset in [Vector3::new(0.0, 0.0, 0.15), Vector3::new(0.0, 0.08, 0.0)] {
        let there = drema_sim::build::seen_through(&in_world(block, offset), &views)
            .expect("the views see there");
        assert!(
            there > 0.5,
            "a block moved by {offset:?} is seen through only {there}"
        );
    }
}

#[test]
fn fixed_cameras_calibration_errors_are_found_against_the_robot() {
    // Issue [17] point 2 for fixed cameras: the policy rig's three cameras, each published
    // 3 mm / 0.3° off (in its camera frame), refined one by one against the robot's surface.
    let instance = TaskKind::PlaceCube.instance(0, 0, Placement::InDistribution);
    let sensor = drema_tasks::sensor::SensorModel::named("hand-eye").expect("a sensor");
    let error = sensor.hand_eye_error();
    let scan_with = |sensor: drema_tasks::sensor::SensorModel| {
        record_scan(
            &instance,
            &ScanOptions {
                width: 240,
                height: 180,
                fixed_frames: Some(2),
                sensor,
                ..Default::default()
            },
        )
        .expect("a fixed-camera scan")
    };
    let built = |scan: &Episode| {
        build(
            scan,
            "fixed.mcap",
            &BuildOptions::default(),
            &mut no_progress(),
        )
        .expect("builds")
    };
    let clean = built(&scan_with(drema_tasks::sensor::SensorModel::clean()));
    let wrong = built(&scan_with(sensor));
    // The clean rig needs nothing.
    for c in &clean.manifest.build.camera_corrections {
        assert!(!c.applied, "{c:?}");
    }
    let found = &wrong.manifest.build.camera_corrections;
    assert_eq!(found.len(), 3, "{found:?}");
    for c in found {
        assert!(c.applied, "{c:?}");
        assert!(c.rms_after < 0.6 * c.rms_before, "{c:?}");
        let r = UnitQuaternion::from_euler_angles(c.rpy[0], c.rpy[1], c.rpy[2]);
        let off = (r * error.rotation).angle().to_degrees();
        let t_off = (r * error.translation.vector + Vector3::from(c.translation)).norm();
        eprintln!(
            "{}: recovered within {:.2} mm and {off:.3}°",
            c.camera,
            t_off * 1e3
        );
        assert!(off < 0.1, "{}: rotation off by {off}°", c.camera);
        assert!(t_off < 1e-3, "{}: translation off by {t_off} m", c.camera);
    }
    for (a, b) in clean.objects.iter().zip(&wrong.objects) {
        let d = (a.pose.translation.vector - b.pose.translation.vector).norm();
        assert!(d < 1.5e-3, "{}: {d} m from the clean rig's", a.record.name);
    }
}
