//! The build itself: the seven steps in order, from a scan to a [`WorldModel`].

use std::collections::BTreeMap;
use std::time::Instant;

use drema_core::camera::CameraFrame;
use drema_core::episode::Episode;
use drema_core::geometry::{Pose, PoseRecord};
use drema_splat::cloud::GaussianCloud;

use crate::world::{
    BuildRecord, CameraRecord, RobotRecord, SourceRecord, TableRecord, WORLD_FORMAT, WORLD_VERSION,
    WorldManifest, WorldModel, WorldRobot,
};

use super::appearance::*;
use super::coverage::*;
use super::extrinsics::*;
use super::fill::*;
use super::gaussians::*;
use super::handeye::*;
use super::objects::*;
use super::optimize::*;
use super::options::*;
use super::robot::*;
use super::segment::*;
use super::still::*;
use super::table::*;
use super::views::*;

/// A hand–eye correction is applied only when it lowers the views' RMS depth disagreement
/// below this fraction of what it was.
const MIN_HAND_EYE_GAIN: f64 = 0.97;

/// A camera correction (`T_recorded⁻¹ · T_refined`, camera frame) as world.json records it, and
/// whether it is applied: when it is a correction at all (over 0.3 mm or 0.03°) and the RMS
/// disagreement `rms` (before, after) falls below [`MIN_HAND_EYE_GAIN`] of what it was — under
/// RealSense-like noise (5.4 mm RMS between views) a 0.4 % gain came with a rotation 0.17° off
/// the truth.
struct Judged {
    translation: [f64; 3],
    rpy: [f64; 3],
    distance: f64,
    angle: f64,
    applied: bool,
}

impl Judged {
    fn of(correction: &Pose, rms: (f64, f64)) -> Self {
        let t = correction.translation.vector;
        let (r, p, y) = correction.rotation.euler_angles();
        let (distance, angle) = (t.norm(), correction.rotation.angle());
        Self {
            translation: [t.x, t.y, t.z],
            rpy: [r, p, y],
            distance,
            angle,
            applied: (distance > 3e-4 || angle > 0.03f64.to_radians())
                && rms.1 < MIN_HAND_EYE_GAIN * rms.0,
        }
    }
}

/// Fewer views than this is a few-view scan (three or four fixed cameras), warned about.
const FEW_VIEWS: usize = 8;

/// Builds the world model of `scan` (`source` names it in errors and the manifest),
/// reporting progress to `progress`.
pub fn build(
    scan: &Episode,
    source: &str,
    options: &BuildOptions,
    progress: &mut dyn FnMut(BuildEvent),
) -> Result<WorldModel, BuildError> {
    let started = Instant::now();
    let file = source.to_string();
    let mut warnings = Vec::new();
    let mut say = |stage, done, total, message: String| {
        progress(BuildEvent {
            stage,
            done,
            total,
            message,
        })
    };

    // 1a. A still camera's frames from one pose become one view.
    let (scan, merged) = merge_still_frames(scan);
    let scan = scan.as_ref();
    for m in &merged {
        say(BuildStage::Views, 0, 1, m.summary());
    }
    // Merged views are each a consensus of several frames: a one-frame error (a flying pixel,
    // a segmenter's blob) is already voted out, and with three or four cameras a surface that
    // one camera sees is all there is of it. Few views are cheap to use at every pixel.
    let few = BuildOptions {
        // Every pixel: three views at the orbit's stride leave a flat marker too few points
        // to outline it.
        stride: 1,
        background_views: 1,
        min_object_views: options.min_object_views.min(2),
        ..options.clone()
    };
    let options = if !merged.is_empty() { &few } else { options };

    // 1. Views.
    let views = collect_views(scan, &file, options)?;
    say(BuildStage::Views, 0, 1, format!("{} views", views.len()));
    if views.len() < FEW_VIEWS {
        warnings.push(format!(
            "only {} views: what no camera saw (the far sides of objects, the table behind \
             them) is completed — objects closed by extrusion to the table (observed fraction \
             per object in world.json), the table by nearest-colour fill",
            views.len()
        ));
    }
    check_poses(&views, options, &file)?;
    say(BuildStage::Views, 1, 1, "camera poses agree".into());

    // 2. Robot: posed at every view's joint state (a wrist scan moves the arm).
    let steps: Vec<(u64, &drema_core::episode::JointState)> =
        scan.steps.iter().map(|s| (s.time_ns, &s.joints)).collect();
    let robot = match (&scan.robot_urdf, steps.is_empty()) {
        (_, true) => {
            warnings.push("the scan has no joint state: no robot in the world model".into());
            None
        }
        (_, false) => {
            let (text, model, notes) = scan_robot(scan, &file, options)?;
            for n in notes {
                say(BuildStage::Views, 1, 1, n.clone());
                warnings.push(n);
            }
            let base = Pose::identity();
            let times: Vec<u64> = views.iter().map(|v| v.time_ns).collect();
            let postures = RobotPostures::new(&model, &base, &steps, &times)?;
            if postures.moves() {
                say(
                    BuildStage::Views,
                    1,
                    1,
                    format!(
                        "the robot moves during the scan: {} postures, each view posed at its \
                         own joint state",
                        postures.count()
                    ),
                );
            }
            let joints = postures.first().joints.clone();
            Some((text, model, base, joints, postures))
        }
    };
    let postures = robot.as_ref().map(|r| &r.4);

    // 2b. A wrist scan's hand–eye transform, refined against the views' depth.
    let refined = options
        .refine_hand_eye
        .then(|| {
            refine_hand_eye(
                &views,
                postures,
                robot.as_ref().map(|r| r.1.wrist_link()),
                options.robot_margin,
            )
        })
        .flatten();
    let mut hand_eye_record = None;
    let views: Vec<View> = match &refined {
        Some((cameras, found)) => {
            let j = Judged::of(&found.correction, found.rms);
            let record = crate::world::HandEyeRecord {
                link: found.link.clone(),
                translation: j.translation,
                rpy: j.rpy,
                distance: j.distance,
                angle: j.angle,
                rms_before: found.rms.0,
                rms_after: found.rms.1,
                pairs: found.pairs,
                applied: j.applied,
            };
            say(
                BuildStage::Views,
                1,
                1,
                format!("hand–eye {}", record.summary()),
            );
            hand_eye_record = Some(record);
            if j.applied {
                views
                    .into_iter()
                    .zip(cameras)
                    .map(|(v, camera)| View { camera, ..v })
                    .collect()
            } else {
                views
            }
        }
        None => views,
    };
    // 2c. A rig of fixed cameras (one view each), each refined against the robot.
    let one_view_each = {
        let mut names: Vec<&String> = views.iter().map(|v| &v.camera.name).collect();
        names.sort();
        names.windows(2).all(|w| w[0] != w[1])
    };
    let found: Vec<ViewCorrection> = match &robot {
        Some((_, model, _, _, postures))
            if options.refine_hand_eye && refined.is_none() && one_view_each =>
        {
            refine_against_robot(&views, model, postures, options.robot_margin).unwrap_or_default()
        }
        _ => Vec::new(),
    };
    let mut camera_corrections = Vec::new();
    let mut applied_to: Vec<Option<&CameraFrame>> = vec![None; views.len()];
    for f in &found {
        let j = Judged::of(&f.correction, f.rms);
        let record = crate::world::CameraCorrectionRecord {
            camera: views[f.view].camera.name.clone(),
            translation: j.translation,
            rpy: j.rpy,
            distance: j.distance,
            angle: j.angle,
            rms_before: f.rms.0,
            rms_after: f.rms.1,
            points: f.points,
            applied: j.applied,
        };
        say(
            BuildStage::Views,
            1,
            1,
            format!("camera {}", record.summary()),
        );
        camera_corrections.push(record);
        if j.applied {
            applied_to[f.view] = Some(&f.camera);
        }
    }
    let views: Vec<View> = views
        .into_iter()
        .zip(applied_to)
        .map(|(v, c)| match c {
            Some(camera) => View { camera, ..v },
            None => v,
        })
        .collect();
    let points = back_project(&views, postures, options);

    // 3. Table.
    let table = fit_table(&points, options).map_err(|problem| BuildError::NoTable {
        file: file.clone(),
        problem,
    })?;
    say(
        BuildStage::Segmentation,
        0,
        2,
        format!(
            "table plane {:.3} {:.3} {:.3} {:+.4} ({:.0} % inliers)",
            table.normal.x,
            table.normal.y,
            table.normal.z,
            table.d,
            table.inlier_fraction * 100.0
        ),
    );

    // 4. Objects.
    let has_masks = views.iter().all(|v| v.mask.is_some());
    let from_masks = has_masks && options.use_masks;
    let (labels, mut names) = if from_masks {
        segment_by_masks(&views, &points, &table, scan, options)
    } else {
        segment_by_clustering(&views, &points, &table, postures, options)
    };
    if names.is_empty() {
        return Err(BuildError::Scan {
            file,
            problem: "no objects found above the table".into(),
        });
    }
    unique_names(&mut names);
    say(
        BuildStage::Segmentation,
        2,
        2,
        format!("{} objects: {}", names.len(), names.join(", ")),
    );

    // 5. Per object: mesh, collider, Gaussians.
    let splats = options.splats.as_ref();
    let object_clouds: BTreeMap<u32, GaussianCloud> = if splats.is_none() {
        object_surfels(&views, &labels, options)
    } else {
        BTreeMap::new()
    };
    let inputs = ObjectInputs {
        views: &views,
        points: &points,
        labels: &labels,
        table: &table,
        surfels: &object_clouds,
    };
    let mut objects = reconstruct_objects(&names, &inputs, options, &mut warnings, &mut say)?;
    if objects.is_empty() {
        return Err(BuildError::Scan {
            file,
            problem: "no object could be reconstructed".into(),
        });
    }
    warnings.extend(crate::world::apply_object_props(
        &mut objects,
        &options.object_props,
    ));
    refuse_unsupported(&mut objects, &views, from_masks, &mut warnings);
    refuse_implausible(&mut objects, &table, options, &mut warnings);
    if objects.is_empty() {
        return Err(BuildError::Scan {
            file,
            problem: "every object found was implausible (see the warnings)".into(),
        });
    }
    let labels = relabel_densely(&mut objects, labels);
    say(
        BuildStage::Objects,
        names.len(),
        names.len(),
        format!("{} objects reconstructed", objects.len()),
    );

    // 6. Background and robot Gaussians.
    say(
        BuildStage::Background,
        0,
        1,
        "background and robot Gaussians".into(),
    );
    let near_objects = ObjectNeighbourhood::new(&objects, options.object_margin);
    let (mut background, robot_gaussians) = match splats {
        None => fuse_background(&views, &labels, &table, postures, &near_objects, options),
        Some((_, cloud)) => split_splats(
            cloud,
            &views,
            &labels,
            postures,
            &near_objects,
            &mut objects,
            options,
        ),
    };
    say(
        BuildStage::Background,
        1,
        1,
        format!("{} background Gaussians", background.len()),
    );

    // 6b. The table where the scan never saw it.
    if options.fill_table {
        let added = complete_table(
            &mut background,
            &table,
            &objects,
            options.background_voxel,
            options.object_margin,
        );
        say(
            BuildStage::Background,
            1,
            1,
            format!("table completed with {added} Gaussians (nearest-colour fill)"),
        );
    }
    // 6c. The whole robot.
    let (mut robot_gaussians, link_coverage) = match &robot {
        Some((_, model, _, _, postures)) => whole_robot(
            model,
            postures.first(),
            robot_gaussians,
            &table,
            options,
            &mut warnings,
        )?,
        None => (robot_gaussians, Vec::new()),
    };
    if !link_coverage.is_empty() {
        let seen = link_coverage
            .iter()
            .filter(|c| c.seen_fraction >= 0.5)
            .count();
        let completed = link_coverage
            .iter()
            .filter(|c| c.urdf_gaussians > 0)
            .count();
        say(
            BuildStage::Background,
            1,
            1,
            format!(
                "robot: {seen} of {} links at least half seen, {completed} completed from the URDF",
                link_coverage.len()
            ),
        );
    }

    // 6d. The photometric optimisation.
    let optimized = match &options.optimize {
        Some(o) => Some(optimize_world(
            &views,
            robot.as_ref().map(|r| &r.4),
            &mut objects,
            &mut background,
            robot.is_some().then_some(&mut robot_gaussians),
            o,
            &mut warnings,
            &mut say,
        )?),
        None => None,
    };

    let robot_postures = robot.as_ref().map_or(1, |r| r.4.count());
    let world_robot = robot.map(|(urdf, model, base, joints, postures)| {
        let links: Vec<String> = postures
            .first()
            .links
            .iter()
            .map(|(n, _)| n.clone())
            .collect();
        WorldRobot {
            record: RobotRecord {
                urdf: "robot/robot.urdf".into(),
                base: PoseRecord::from_pose(&base),
                joint_names: joints.names.clone(),
                joint_positions: joints.positions.clone(),
                gaussians: "robot/gaussians.ply".into(),
                links,
                link_coverage,
                description: Some(model.description.clone()),
            },
            urdf,
            model,
            base,
            joints,
            gaussians: robot_gaussians,
        }
    });
    let hull: Vec<[f64; 3]> = table.hull.iter().map(|p| [p.x, p.y, p.z]).collect();
    let manifest = WorldManifest {
        format: WORLD_FORMAT.into(),
        version: WORLD_VERSION,
        drema_version: env!("CARGO_PKG_VERSION").into(),
        source: SourceRecord {
            scan: source.into(),
            task: scan.metadata.task.clone(),
            instruction: scan.metadata.instruction.clone(),
            splats: splats.map(|(n, _)| n.clone()),
        },
        table: TableRecord {
            plane: [table.normal.x, table.normal.y, table.normal.z, table.d],
            hull,
            thickness: options.table_thickness,
            friction: options.friction,
            inlier_fraction: table.inlier_fraction,
        },
        objects: objects.iter().map(|o| o.record.clone()).collect(),
        background: "background.ply".into(),
        robot: world_robot.as_ref().map(|r| r.record.clone()),
        scan_cameras: views.iter().map(|v| CameraRecord::of(v.camera)).collect(),
        coverage: Vec::new(),
        build: BuildRecord {
            seconds: 0.0,
            views: views.len(),
            from_masks,
            robot_postures,
            tsdf_voxel: options.tsdf_voxel,
            object_voxel: options.object_voxel,
            background_voxel: options.background_voxel,
            warnings: Vec::new(),
            optimize: optimized,
            hand_eye: hand_eye_record,
            camera_corrections,
            still_cameras: merged,
        },
    };
    let mut world = WorldModel {
        manifest,
        objects,
        background,
        robot: world_robot,
    };

    // 7. Coverage.
    say(
        BuildStage::Coverage,
        0,
        1,
        "coverage of the policy cameras".into(),
    );
    world.manifest.coverage = coverage(&world, &options.policy_cameras);
    for c in &world.manifest.coverage {
        if c.fraction < 0.7 {
            warnings.push(format!(
                "policy camera {} is only {:.0} % covered: where the scan saw nothing its views will be background",
                c.camera,
                c.fraction * 100.0
            ));
        }
    }
    say(BuildStage::Coverage, 1, 1, "done".into());
    world.manifest.build.warnings = warnings;
    world.manifest.build.seconds = started.elapsed().as_secs_f64();
    Ok(world)
}
