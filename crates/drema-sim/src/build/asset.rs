//! A robot appearance asset from a scan: the robot's Gaussians (link frames) as the scan saw
//! it, completed from the URDF where it did not — reusable in builds of scans that see the
//! robot badly (`build --robot-splats`).

use drema_core::episode::Episode;
use drema_core::geometry::Pose;

use crate::robot::RobotAppearance;
use crate::world::LinkCoverage;

use super::appearance::*;
use super::gaussians::*;
use super::options::*;
use super::robot::*;
use super::table::*;
use super::views::*;

/// The robot appearance of `scan` (`source` names it in errors), its per-link coverage and the
/// build's warnings. Pixels whose mask label names anything but `robot` are left out, so an
/// object in the gripper does not become part of the hand.
pub fn robot_appearance(
    scan: &Episode,
    source: &str,
    options: &BuildOptions,
) -> Result<(RobotAppearance, Vec<LinkCoverage>, Vec<String>), BuildError> {
    let file = source.to_string();
    let views = collect_views(scan, &file, options)?;
    check_poses(&views, options, &file)?;
    if scan.steps.is_empty() {
        return Err(BuildError::Scan {
            file: file.clone(),
            problem: "the scan has no joint state, so the robot's pose is unknown".into(),
        });
    }
    let steps: Vec<(u64, &drema_core::episode::JointState)> =
        scan.steps.iter().map(|s| (s.time_ns, &s.joints)).collect();
    let (_, model, mut warnings) = scan_robot(scan, &file, options)?;
    let times: Vec<u64> = views.iter().map(|v| v.time_ns).collect();
    let postures = RobotPostures::new(&model, &Pose::identity(), &steps, &times)?;
    let geometry = postures.first();
    let points = back_project(&views, Some(&postures), options);
    let table = fit_table(&points, options).map_err(|problem| BuildError::NoTable {
        file: file.clone(),
        problem,
    })?;
    let names = &scan.metadata.mask_labels;
    let labels: Labels = views
        .iter()
        .map(|v| match v.mask {
            Some(mask) => mask
                .data()
                .iter()
                .map(|&l| u16::from(l != 0 && names.get(&l).is_none_or(|n| n != "robot")))
                .collect(),
            None => vec![0; (v.depth.width() * v.depth.height()) as usize],
        })
        .collect();
    let nothing = ObjectNeighbourhood::new(&[], options.object_margin);
    let (_, seen) = fuse_background(&views, &labels, &table, Some(&postures), &nothing, options);
    let own = BuildOptions {
        robot_splats: None,
        ..options.clone()
    };
    let (gaussians, coverage) = whole_robot(&model, geometry, seen, &table, &own, &mut warnings)?;
    let appearance = RobotAppearance {
        robot: model.urdf.name.clone(),
        links: geometry.links.iter().map(|(n, _)| n.clone()).collect(),
        gaussians,
    };
    Ok((appearance, coverage, warnings))
}
