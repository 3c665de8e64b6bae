//! `drema-cli import ros2`: a ROS 2 bag and its mapping → a drema episode.

use std::path::{Path, PathBuf};

use anyhow::Context;
use drema_sim::robot::RobotModel;

/// A measured camera clock offset (s) farther than this (and than three standard errors) from
/// the one the frames are paired with is warned about.
const CLOCK_OFFSET_WARNING_S: f64 = 0.003;

/// The robot of an import: `--urdf`, `--robot` (robot.toml) and `--package-path`.
pub(crate) struct ImportRobot {
    /// The URDF file.
    pub(crate) urdf: Option<PathBuf>,
    /// The robot description file.
    pub(crate) description: Option<PathBuf>,
    /// Package roots for the URDF's meshes.
    pub(crate) package_paths: crate::report::PackagePaths,
}

impl ImportRobot {
    /// The URDF text and description text to attach (none of either without `--urdf` and
    /// `--robot`: `build` then decides, from the joint names, whether the robot is the bundled
    /// Panda) and the parsed robot (the bundled Panda when none is given). Loading notes go to
    /// stderr.
    fn load(&self) -> anyhow::Result<(Option<String>, Option<String>, RobotModel)> {
        let resolver = self.package_paths.resolver();
        let Some((text, description, model)) =
            RobotModel::from_files(self.urdf.as_deref(), self.description.as_deref(), &resolver)?
        else {
            return Ok((None, None, RobotModel::panda()));
        };
        for note in &model.notes {
            eprintln!("note: {}: {note}", model.name());
        }
        Ok((Some(text), description.map(|d| d.to_toml()), model))
    }
}

/// Spacing of the robot's surface samples a still camera's clock is measured against, metres.
const STILL_CLOCK_SPACING: f64 = 0.003;

/// The robot's surface distances a still camera's clock is measured against, the surface
/// sampled on first use (only a still camera with the arm moving asks).
fn still_clock_residuals<'a>(
    model: &'a RobotModel,
    surface: &'a std::sync::OnceLock<Option<drema_sim::robot::RobotSurface>>,
) -> impl Fn(&drema_core::episode::JointState, &[nalgebra::Point3<f64>]) -> Vec<Option<f64>> + Sync + 'a
{
    move |joints, points| match surface
        .get_or_init(|| drema_sim::robot::RobotSurface::new(model, STILL_CLOCK_SPACING).ok())
    {
        Some(s) => s.residuals(model, joints, points, 0.02),
        None => vec![None; points.len()],
    }
}

/// `drema-cli import ros2`: the bag as one episode in `out`, named after the bag.
pub(crate) fn ros2(
    bag: &Path,
    map: &Path,
    out: &Path,
    robot: &ImportRobot,
    estimate_clock: bool,
) -> anyhow::Result<()> {
    use drema_core::format::ros2::import_ros2;
    let mapping = load_mapping(map, estimate_clock)?;
    let (urdf_text, description_text, model) = robot.load()?;
    // `[tcp] link`: forward kinematics of the bag's joint states through the URDF.
    let robot = mapping.tcp.link.as_ref().map(|_| &model);
    let given = urdf_text.is_some();
    let fk = |link: &str, joints: &drema_core::episode::JointState| {
        let robot = robot.ok_or("no URDF loaded")?;
        let missing: Vec<String> = robot
            .arm_joint_names()
            .into_iter()
            .filter(|n| joints.position(n).is_none())
            .collect();
        if !missing.is_empty() {
            return Err(format!(
                "the bag's joint states ({}) are not of {}robot {:?}, whose arm joints {} they \
                 lack{}",
                joints.names.join(", "),
                if given { "the URDF's " } else { "the bundled " },
                robot.name(),
                missing.join(", "),
                if given {
                    ""
                } else {
                    "; give the robot's URDF with --urdf"
                }
            ));
        }
        // The description's TCP link carries its TCP offset (the point between the
        // fingertips); any other link is taken as it is.
        let offset = if link == robot.description.tcp.link {
            robot.tcp_offset
        } else {
            nalgebra::Isometry3::identity()
        };
        robot
            .link_poses_for(joints)
            .into_iter()
            .find(|(name, _)| name == link)
            .map(|(_, pose)| (robot.base_link.clone(), pose * offset))
            .ok_or_else(|| format!("robot {:?} has no link {link:?}", robot.name()))
    };
    let surface = std::sync::OnceLock::new();
    let residuals = still_clock_residuals(&model, &surface);
    let access = drema_core::format::ros2::RobotSurfaceAccess {
        base_link: model.base_link.clone(),
        residuals: &residuals,
    };
    let (mut episode, report) = import_ros2(bag, &mapping, Some(&fk), Some(&access))?;
    episode.robot_urdf = urdf_text;
    episode.robot_description = description_text;
    warn_about(&report, &mapping);
    check_agreement(bag, &episode, &model, &report)?;
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let stem = bag
        .file_stem()
        .map_or("episode".into(), |s| s.to_string_lossy().into_owned());
    let path = out.join(format!("{stem}.mcap"));
    drema_core::format::write_episode(&path, &episode, &Default::default())?;
    println!(
        "{}: {} keyframes ({}), {} joint states, cameras: {}",
        path.display(),
        episode.keyframes.len(),
        if report.explicit_keyframes {
            "from the keyframe topic"
        } else {
            "discovered from gripper changes and rests"
        },
        episode.steps.len(),
        episode
            .observations
            .iter()
            .map(|(c, o)| format!("{c} ({} observations)", o.len()))
            .collect::<Vec<_>>()
            .join(", ")
    );
    Ok(())
}

/// Refuses a demo whose keyframe TCP poses are not where the forward kinematics of its own
/// joint states puts the description's TCP (issue \[17\] point 5). The base pose is the
/// bag's own where its tf carries the URDF's root link; without it a disagreement that one fixed
/// world-frame transform explains is the unknown base pose, not an error (`generate` checks
/// again against the world model's base).
fn check_agreement(
    bag: &Path,
    episode: &drema_core::episode::Episode,
    model: &RobotModel,
    report: &drema_core::format::ros2::Ros2Report,
) -> anyhow::Result<()> {
    // (A demo without the arm's joint states compares no keyframe, and agrees.)
    let known_base = report
        .frames_in_world
        .get(&model.root_link)
        .or_else(|| episode.steps.first()?.links.get(&model.root_link))
        .map(|root| root * model.t_root_base);
    let base = known_base.unwrap_or_else(nalgebra::Isometry3::identity);
    let agreement = drema_sim::robot::demo_agreement(model, &base, episode);
    if agreement.agrees() || (known_base.is_none() && agreement.base_fix.is_some()) {
        return Ok(());
    }
    anyhow::bail!(
        "{}: the demo disagrees with itself: {}",
        bag.display(),
        agreement.describe(model)
    )
}

/// The mapping at `map`, every camera's `stamp_offset_s` set to `"auto"` when
/// `estimate_clock` (`--estimate-clock-offset`).
fn load_mapping(
    map: &Path,
    estimate_clock: bool,
) -> anyhow::Result<drema_core::format::ros2::Ros2Mapping> {
    let mut mapping = drema_core::format::ros2::Ros2Mapping::load(map)?;
    if estimate_clock {
        for c in &mut mapping.cameras {
            c.stamp_offset_s = drema_core::format::ros2::StampOffset::Auto;
        }
    }
    Ok(mapping)
}

/// The warnings every import prints: skipped types, cut-off files, clock offsets, unpaired
/// frames.
fn warn_about(
    report: &drema_core::format::ros2::Ros2Report,
    mapping: &drema_core::format::ros2::Ros2Mapping,
) {
    for (ty, n) in &report.skipped_types {
        eprintln!(
            "warning: skipped {n} message(s) of type {ty} (a type or topic the mapping does not use)"
        );
    }
    for (file, t) in &report.truncated {
        eprintln!("warning: {}", truncation_warning(file, t));
    }
    for e in &report.clock_estimates {
        let Some(c) = mapping.cameras.iter().find(|c| c.name == e.camera) else {
            continue;
        };
        // `"auto"` (or --estimate-clock-offset) pairs the frames with the measured offset.
        let applied = c.stamp_offset_s == drema_core::format::ros2::StampOffset::Auto;
        let used = if applied {
            e.offset_s
        } else {
            c.stamp_offset_s.seconds()
        };
        let away = e.offset_s - used;
        // Only a confident measurement away from what the frames are paired with.
        if !applied && away.abs() > CLOCK_OFFSET_WARNING_S.max(3.0 * e.uncertainty_s) {
            eprintln!(
                "warning: camera {}: measured from motion ({}, {} frame pairs), its frames \
                 were taken {:.1} ± {:.1} ms {} their stamps say, but they are paired with \
                 stamp_offset_s = {used}: pass --estimate-clock-offset, or set \
                 `stamp_offset_s = {:.4}` (or \"auto\") on the camera in the mapping",
                e.camera,
                e.method,
                e.pairs,
                e.offset_s.abs() * 1e3,
                e.uncertainty_s * 1e3,
                if e.offset_s > 0.0 { "after" } else { "before" },
                e.offset_s
            );
        } else if applied {
            eprintln!(
                "camera {}: clock offset measured from motion: stamp_offset_s = {:+.4} ± \
                 {:.4} s over {} frame pairs ({}), applied",
                e.camera, e.offset_s, e.uncertainty_s, e.pairs, e.method
            );
        }
    }
    for (_, camera, what) in &report.unmatched {
        eprintln!("warning: camera {camera}, {what}: no observation written there");
    }
}

/// `drema-cli import ros2 --scan`: the scan bag as one scan episode written to `out`.
pub(crate) fn ros2_scan(
    bag: &Path,
    map: &Path,
    out: &Path,
    robot: &ImportRobot,
    estimate_clock: bool,
) -> anyhow::Result<()> {
    use drema_core::format::ros2::import_ros2_scan;
    let mapping = load_mapping(map, estimate_clock)?;
    let (urdf_text, description_text, model) = robot.load()?;
    let surface = std::sync::OnceLock::new();
    let residuals = still_clock_residuals(&model, &surface);
    let access = drema_core::format::ros2::RobotSurfaceAccess {
        base_link: model.base_link.clone(),
        residuals: &residuals,
    };
    let (mut episode, report) = import_ros2_scan(bag, &mapping, Some(&access))?;
    episode.robot_urdf = urdf_text;
    episode.robot_description = description_text;
    warn_about(&report, &mapping);
    if let Some(parent) = out.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent)
            .with_context(|| format!("creating {}", parent.display()))?;
    }
    drema_core::format::write_episode(out, &episode, &Default::default())?;
    let cameras: Vec<String> = report
        .scan_frames
        .iter()
        .map(|f| {
            let unmatched: usize = f.unmatched.values().sum();
            let why = f
                .unmatched
                .iter()
                .map(|(w, n)| format!("{n} {w}"))
                .collect::<Vec<_>>()
                .join(", ");
            format!(
                "{}: {} frames, {} kept{}, {} blurred, {} redundant{}",
                f.camera,
                f.frames,
                f.kept,
                if f.still {
                    " (a still camera: build merges them into one view)"
                } else {
                    ""
                },
                f.blurred,
                f.redundant,
                if unmatched > 0 {
                    format!(", {unmatched} unusable ({why})")
                } else {
                    String::new()
                }
            )
        })
        .collect();
    println!(
        "{}: scan of {} views, {} joint states; {}",
        out.display(),
        episode.observations.values().map(Vec::len).sum::<usize>(),
        episode.steps.len(),
        cameras.join("; ")
    );
    Ok(())
}

/// The warning for a bag file that was cut off and read up to its last complete record.
fn truncation_warning(file: &Path, t: &drema_core::format::Truncation) -> String {
    let start = t.kept_span_ns.map_or(0, |s| s.0);
    let secs = |ns: u64| ns.saturating_sub(start) as f64 * 1e-9;
    let head = format!(
        "{} was cut off (no footer): read up to its last complete record, {} of {} bytes, {} \
         messages",
        file.display(),
        t.readable_bytes,
        t.file_bytes,
        t.kept_messages
    );
    if !t.in_data {
        return format!("{head}; the cut fell in the summary (indexes only): no message lost");
    }
    match (t.lost_span_ns, t.estimated_lost()) {
        (Some((a, b)), Some(estimate)) => format!(
            "{head}; lost: the cut chunk, log times {:.3}–{:.3} s after the first message: \
             about {estimate} messages at the recording's rate ({} of them decoded from its \
             surviving bytes)",
            secs(a),
            secs(b),
            t.lost_messages_at_least
        ),
        _ => format!(
            "{head}; lost: the record cut at byte {} (at least {} messages), and whatever \
             followed it",
            t.readable_bytes, t.lost_messages_at_least
        ),
    }
}
