//! Step 6c, the whole robot: its Gaussians from the scan (or a robot appearance asset) where a
//! link was seen, completed from the URDF's visual geometry elsewhere, with each link's
//! coverage and a warning naming the links the policy cameras see but the scan did not.

use drema_core::camera::CameraFrame;
use drema_splat::cloud::GaussianCloud;

use crate::robot::{CompletionOptions, RobotModel, complete_robot, link_surfaces_spaced};
use crate::world::LinkCoverage;

use super::options::*;
use super::robot::RobotGeometry;
use super::table::Table;

/// A link counts as unseen below this seen fraction.
const UNSEEN: f64 = 0.05;

/// Links whose origin is this close to the TCP's get finer URDF Gaussians, metres.
const NEAR_TCP: f64 = 0.15;

/// The completed robot Gaussians (link frames, label = index into `geometry.links`) and the
/// coverage of every link; warnings go to `warnings`.
pub(super) fn whole_robot(
    model: &RobotModel,
    geometry: &RobotGeometry,
    scanned: GaussianCloud,
    table: &Table,
    options: &BuildOptions,
    warnings: &mut Vec<String>,
) -> Result<(GaussianCloud, Vec<LinkCoverage>), BuildError> {
    let links: Vec<String> = geometry.links.iter().map(|(n, _)| n.clone()).collect();
    let (seen, source) = match &options.robot_splats {
        Some((file, asset)) => {
            let cloud = asset.for_links(&links);
            if cloud.is_empty() {
                return Err(BuildError::Sim(crate::SimError::Appearance {
                    file: file.clone(),
                    problem: format!(
                        "none of its links ({}) belong to the scan's robot {:?}",
                        asset.links.join(", "),
                        model.urdf.name
                    ),
                }));
            }
            if asset.robot != model.urdf.name {
                warnings.push(format!(
                    "robot appearance {file} was made for robot {:?}, the scan's is {:?}: its links are matched by name",
                    asset.robot, model.urdf.name
                ));
            }
            (cloud, "the robot appearance")
        }
        None => (scanned, "the scan"),
    };
    let completion = CompletionOptions {
        voxel: options.robot_voxel,
        seed: options.seed,
        ..Default::default()
    };
    // Links near the TCP are what a wrist camera sees from a few centimetres: they are drawn
    // from the URDF at a quarter of the voxel, in the colour of their seen parts (a third
    // gives back 10 % of generate's throughput but blurs the hand that occludes objects:
    // wrist object-mask IoU on slide_block 0.93 → 0.84).
    let tcp = geometry
        .links
        .iter()
        .find(|(n, _)| *n == model.description.tcp.link)
        .map(|(_, p)| (p * model.tcp_offset).translation.vector);
    let near_tcp = |k: usize| {
        tcp.is_some_and(|t| (geometry.links[k].1.translation.vector - t).norm() < NEAR_TCP)
    };
    let surfaces = link_surfaces_spaced(
        model,
        |name| match links.iter().position(|l| l == name) {
            Some(k) if near_tcp(k) => completion.voxel / 4.0,
            _ => completion.voxel,
        },
        completion.seed,
    )?;
    let redraw: Vec<String> = (0..links.len())
        .filter(|&k| near_tcp(k))
        .map(|k| links[k].clone())
        .collect();
    let (completed, mut coverage) = complete_robot(&seen, &links, &surfaces, &redraw, &completion);
    // The policy cameras see the arm at work, not only as it stood in the scan: links are
    // checked at the scan pose and with the TCP 10 cm above the table's middle.
    let mut postures = vec![geometry.links.clone()];
    if let Some(reach) = reaching_posture(model, geometry, table) {
        postures.push(reach);
    }
    let visible = |k: usize| -> bool {
        let Some(surface) = surfaces.iter().find(|s| s.link == links[k]) else {
            return false;
        };
        postures.iter().any(|links| {
            let pose = links[k].1;
            surface.samples.iter().step_by(7).any(|s| {
                options
                    .policy_cameras
                    .iter()
                    .any(|c| in_view(c, &(pose * s.position)))
            })
        })
    };
    let unseen: Vec<&str> = coverage
        .iter()
        .enumerate()
        .filter(|(_, c)| c.seen_fraction < UNSEEN && c.urdf_gaussians + c.seen_gaussians > 0)
        .filter(|(k, _)| visible(*k))
        .map(|(_, c)| c.link.as_str())
        .collect();
    if !unseen.is_empty() {
        warnings.push(if options.complete_robot {
            format!(
                "robot links {} have no Gaussians from {source} although the policy cameras see them: they are drawn from the URDF's visual geometry",
                unseen.join(", ")
            )
        } else {
            format!(
                "robot links {} have no Gaussians from {source} although the policy cameras see them: imagined images will miss them (robot completion is off)",
                unseen.join(", ")
            )
        });
    }
    if options.complete_robot {
        Ok((completed, coverage))
    } else {
        let labels = seen.labels.as_deref().unwrap_or(&[]);
        for (k, c) in coverage.iter_mut().enumerate() {
            c.seen_gaussians = labels.iter().filter(|&&l| l as usize == k).count();
            c.urdf_gaussians = 0;
            c.fill_color = "none".into();
        }
        Ok((seen, coverage))
    }
}

/// `T_world_link` of every link (in `geometry.links` order) with the TCP 10 cm above the middle
/// of the table's outline, oriented as in the scan; `None` when IK finds no such posture.
fn reaching_posture(
    model: &RobotModel,
    geometry: &RobotGeometry,
    table: &Table,
) -> Option<Vec<(String, drema_core::geometry::Pose)>> {
    let base = geometry.links.first()?.1;
    let tcp = geometry
        .links
        .iter()
        .find(|(n, _)| *n == model.description.tcp.link)?
        .1
        * model.tcp_offset;
    let n = table.hull.len().max(1) as f64;
    let middle = table
        .hull
        .iter()
        .fold(nalgebra::Vector3::zeros(), |a, p| a + p.coords / n);
    let target =
        nalgebra::Isometry3::from_parts((middle + table.normal * 0.1).into(), tcp.rotation);
    let names = model.arm_joint_names();
    let seed: Vec<f64> = names
        .iter()
        .zip(model.rest())
        .map(|(name, rest)| geometry.joints.position(name).unwrap_or(rest))
        .collect();
    let q = model
        .inverse_kinematics(&(base.inverse() * target), &seed, &Default::default())
        .ok()?
        .q;
    let mut joints = geometry.joints.clone();
    for (name, v) in names.iter().zip(&q) {
        match joints.names.iter().position(|n| n == name) {
            Some(i) => joints.positions[i] = *v,
            None => {
                joints.names.push(name.clone());
                joints.positions.push(*v);
            }
        }
    }
    let posed: std::collections::HashMap<String, drema_core::geometry::Pose> = model
        .link_poses_for(&joints)
        .into_iter()
        .map(|(n, t)| (n, base * t))
        .collect();
    geometry
        .links
        .iter()
        .map(|(n, _)| posed.get(n).map(|p| (n.clone(), *p)))
        .collect()
}

/// Whether `p` (world frame) projects inside `camera`'s image in front of it.
fn in_view(camera: &CameraFrame, p: &nalgebra::Point3<f64>) -> bool {
    camera.project_world(p).is_some_and(|(px, z)| {
        z > 0.0
            && px.x >= 0.0
            && px.y >= 0.0
            && px.x < camera.width as f64
            && px.y < camera.height as f64
    })
}
