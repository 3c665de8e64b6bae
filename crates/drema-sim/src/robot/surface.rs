//! The robot's visual surface as a distance field for measurements against depth: samples of
//! every link's visual geometry about 2 mm apart with their outward normals, in a k-d tree per
//! link (link frame), posed by forward kinematics at any joint state.

use drema_core::episode::JointState;
use kiddo::{ImmutableKdTree, SquaredEuclidean};
use nalgebra::{Point3, Vector3};
use rayon::prelude::*;

use super::{RobotModel, link_surfaces};
use crate::SimError;

/// One link's samples.
struct LinkSamples {
    link: String,
    /// Bounding sphere of the samples, link frame: centre and radius.
    centre: Point3<f64>,
    radius: f64,
    tree: ImmutableKdTree<f64, 3>,
    points: Vec<Point3<f64>>,
    normals: Vec<Vector3<f64>>,
}

/// The robot's visual surface (see the module docs).
pub struct RobotSurface {
    links: Vec<LinkSamples>,
}

impl RobotSurface {
    /// Samples `model`'s visual geometry `spacing` metres apart (seeded); links without visual
    /// geometry are left out.
    pub fn new(model: &RobotModel, spacing: f64) -> Result<Self, SimError> {
        let mut links = Vec::new();
        for s in link_surfaces(model, spacing, 5)? {
            if s.samples.is_empty() {
                continue;
            }
            let points: Vec<Point3<f64>> = s.samples.iter().map(|x| x.position).collect();
            let normals: Vec<Vector3<f64>> = s.samples.iter().map(|x| x.normal).collect();
            let flat: Vec<[f64; 3]> = points.iter().map(|p| [p.x, p.y, p.z]).collect();
            let Ok(tree) = ImmutableKdTree::new_from_slice(&flat) else {
                continue;
            };
            let centre = Point3::from(
                points.iter().map(|p| p.coords).sum::<Vector3<f64>>() / points.len() as f64,
            );
            let radius = points
                .iter()
                .map(|p| (p - centre).norm())
                .fold(0.0, f64::max);
            links.push(LinkSamples {
                link: s.link,
                centre,
                radius,
                tree,
                points,
                normals,
            });
        }
        Ok(Self { links })
    }

    /// For each point (the description's base-link frame, metres), its signed point-to-plane
    /// distance to the nearest surface sample of the robot posed at `joints`, where that sample
    /// is within `reach` metres (positive outside), else `None`.
    pub fn residuals(
        &self,
        model: &RobotModel,
        joints: &JointState,
        points: &[Point3<f64>],
        reach: f64,
    ) -> Vec<Option<f64>> {
        self.nearest(model, joints, points, reach)
            .into_iter()
            .map(|n| n.map(|(r, _)| r))
            .collect()
    }

    /// [`residuals`](Self::residuals) with the nearest sample's outward unit normal (base-link
    /// frame) beside each: what a point-to-plane fit against the robot needs.
    pub fn nearest(
        &self,
        model: &RobotModel,
        joints: &JointState,
        points: &[Point3<f64>],
        reach: f64,
    ) -> Vec<Option<(f64, Vector3<f64>)>> {
        let poses = model.link_poses_for(joints);
        let posed: Vec<(&LinkSamples, nalgebra::Isometry3<f64>)> = self
            .links
            .iter()
            .filter_map(|l| {
                poses
                    .iter()
                    .find(|(n, _)| *n == l.link)
                    .map(|(_, p)| (l, *p))
            })
            .collect();
        points
            .par_iter()
            .map(|p| {
                let mut best: Option<(f64, f64, Vector3<f64>)> = None;
                for (l, t_base_link) in &posed {
                    let q = t_base_link.inverse_transform_point(p);
                    if (q - l.centre).norm() - l.radius > reach {
                        continue;
                    }
                    let nn = l
                        .tree
                        .query(&[q.x, q.y, q.z])
                        .nearest_one::<SquaredEuclidean<f64>>()
                        .execute();
                    if nn.distance > reach * reach || best.is_some_and(|(d, _, _)| d <= nn.distance)
                    {
                        continue;
                    }
                    let k = nn.item as usize;
                    let n = l.normals[k];
                    best = Some((nn.distance, n.dot(&(q - l.points[k])), t_base_link * n));
                }
                best.map(|(_, r, n)| (r, n))
            })
            .collect()
    }
}
