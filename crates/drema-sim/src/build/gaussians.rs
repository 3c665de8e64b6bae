//! Step 6, Gaussians: background and robot surfels outside the objects' neighbourhoods, or a
//! trained cloud split among objects, background and robot by multi-view mask voting.

use std::collections::{BTreeMap, HashMap};

use drema_splat::cloud::GaussianCloud;
use drema_splat::recon::{SurfelFusion, SurfelOptions};
use kiddo::{ImmutableKdTree, SquaredEuclidean};
use nalgebra::Point3;
use rayon::prelude::*;

use crate::world::{WorldObject, subset};

use super::options::*;
use super::robot::*;
use super::table::*;
use super::views::*;

/// Which points lie within a margin of an object (its Gaussians, world frame).
pub(super) struct ObjectNeighbourhood {
    pub(super) tree: Option<ImmutableKdTree<f32, 3>>,
    pub(super) boxes: Vec<([f64; 3], [f64; 3])>,
    pub(super) margin: f64,
}

impl ObjectNeighbourhood {
    pub(super) fn new(objects: &[WorldObject], margin: f64) -> Self {
        let mut pts: Vec<[f32; 3]> = Vec::new();
        let mut boxes = Vec::new();
        for o in objects {
            let mut lo = [f64::INFINITY; 3];
            let mut hi = [f64::NEG_INFINITY; 3];
            for v in &o.mesh.vertices {
                let p = o.pose * Point3::from(*v);
                pts.push([p.x as f32, p.y as f32, p.z as f32]);
                for a in 0..3 {
                    lo[a] = lo[a].min(p[a] - margin);
                    hi[a] = hi[a].max(p[a] + margin);
                }
            }
            for s in o.mesh.sample_surface(4000, 1) {
                let p = o.pose * Point3::from(s);
                pts.push([p.x as f32, p.y as f32, p.z as f32]);
            }
            boxes.push((lo, hi));
        }
        let tree = (!pts.is_empty())
            .then(|| ImmutableKdTree::new_from_slice(&pts))
            .and_then(|t| t.ok());
        Self {
            tree,
            boxes,
            margin,
        }
    }

    pub(super) fn near(&self, p: &Point3<f64>) -> bool {
        if !self
            .boxes
            .iter()
            .any(|(lo, hi)| (0..3).all(|a| p[a] >= lo[a] && p[a] <= hi[a]))
        {
            return false;
        }
        let Some(tree) = &self.tree else {
            return false;
        };
        let q = [p.x as f32, p.y as f32, p.z as f32];
        let nn = tree
            .query(&q)
            .nearest_one::<SquaredEuclidean<f32>>()
            .execute();
        (nn.distance as f64) < self.margin * self.margin
    }
}

/// Surfel background (world frame) and robot Gaussians (link frames, label = link index).
pub(super) fn fuse_background(
    views: &[View],
    labels: &Labels,
    table: &Table,
    robot: Option<&RobotPostures>,
    near_objects: &ObjectNeighbourhood,
    options: &BuildOptions,
) -> (GaussianCloud, GaussianCloud) {
    let surfel = |voxel| SurfelOptions {
        voxel,
        ..Default::default()
    };
    let background_surfel = SurfelOptions {
        min_views: options.background_views,
        ..surfel(options.background_voxel)
    };
    let per_view: Vec<(SurfelFusion, SurfelFusion)> = views
        .par_iter()
        .zip(labels)
        .enumerate()
        .map(|(i, (v, lab))| {
            let geometry = robot.map(|r| r.at(i));
            let w = v.depth.width();
            let mut bg = SurfelFusion::new(surfel(options.background_voxel));
            let mut rb = SurfelFusion::new(surfel(options.robot_voxel));
            // One classification per pixel, used by both passes.
            let mut class: HashMap<(u32, u32), Option<usize>> = HashMap::new();
            bg.add_view(v.camera, v.rgb, v.depth, 1, |u, y, p| {
                if lab[(y * w + u) as usize] != 0 {
                    return None;
                }
                let robot = geometry.and_then(|g| g.nearest(p, options.robot_margin));
                if let Some((_, link)) = robot {
                    if table.height(p) > 0.005 {
                        class.insert((u, y), Some(link));
                    }
                    return None;
                }
                if near_objects.near(p) {
                    return None;
                }
                Some(0)
            });
            if !class.is_empty() {
                rb.add_view(v.camera, v.rgb, v.depth, 1, |u, y, _| {
                    class.get(&(u, y)).copied().flatten().map(|l| l as u32)
                });
            }
            (bg, rb)
        })
        .collect();
    let mut bg = SurfelFusion::new(background_surfel);
    let mut rb = SurfelFusion::new(surfel(options.robot_voxel));
    // A robot that moved during the scan: each view's robot surfels go to the link frames of
    // that view's posture before they are joined (in the world they do not line up).
    let moving = robot.is_some_and(|r| r.moves());
    let mut in_links = robot.map(|_| SurfelFusion::new(surfel(options.robot_voxel)).into_cloud());
    for (i, (b, r)) in per_view.into_iter().enumerate() {
        bg.merge(b);
        match (&mut in_links, robot) {
            (Some(all), Some(postures)) if moving => {
                let mut cloud = r.into_cloud();
                to_link_frames(&mut cloud, &postures.at(i).links);
                append(all, &cloud);
            }
            _ => rb.merge(r),
        }
    }
    let mut background = bg.into_cloud();
    background.labels = None;
    onto_table(&mut background, table, options.table_band);
    let robot_cloud = match (in_links, robot) {
        (Some(all), Some(_)) if moving => all,
        (_, postures) => {
            let mut cloud = rb.into_cloud();
            if let Some(p) = postures {
                to_link_frames(&mut cloud, &p.first().links);
            }
            cloud
        }
    };
    (background, robot_cloud)
}

/// Background Gaussians within `band` of the table plane are the table: their means go onto
/// the plane and their flat axis along its normal. Depth noise scatters a table's surfels
/// above and below it and tilts the normals estimated from neighbouring noisy pixels; the
/// fitted plane (RANSAC over every view) knows better.
fn onto_table(cloud: &mut GaussianCloud, table: &Table, band: f64) {
    if band <= 0.0 {
        return;
    }
    let n = table.normal;
    let rotation = nalgebra::UnitQuaternion::rotation_between(&nalgebra::Vector3::z(), &n)
        .unwrap_or_else(|| {
            nalgebra::UnitQuaternion::from_axis_angle(
                &nalgebra::Vector3::x_axis(),
                std::f64::consts::PI,
            )
        });
    let q = rotation.quaternion();
    let q = [q.i as f32, q.j as f32, q.k as f32, q.w as f32];
    for i in 0..cloud.len() {
        let m = cloud.means[i];
        let p = Point3::new(m[0] as f64, m[1] as f64, m[2] as f64);
        let h = table.height(&p);
        if h.abs() > band {
            continue;
        }
        let on = p - n * h;
        cloud.means[i] = [on.x as f32, on.y as f32, on.z as f32];
        cloud.rotations[i] = q;
        // The flat axis is the smallest scale; keep the in-plane sizes.
        let s = cloud.log_scales[i];
        let (big, small) = (s[0].max(s[1]).max(s[2]), s[0].min(s[1]).min(s[2]));
        cloud.log_scales[i] = [big, big, small];
    }
}

/// Appends `other`'s Gaussians (same kind and SH degree) to `all`, labels included.
fn append(all: &mut GaussianCloud, other: &GaussianCloud) {
    if all.is_empty() {
        *all = other.clone();
        return;
    }
    all.means.extend_from_slice(&other.means);
    all.log_scales.extend_from_slice(&other.log_scales);
    all.rotations.extend_from_slice(&other.rotations);
    all.opacity_logits.extend_from_slice(&other.opacity_logits);
    all.sh.extend_from_slice(&other.sh);
    if let (Some(a), Some(b)) = (&mut all.labels, &other.labels) {
        a.extend_from_slice(b);
    }
}

/// Splits a trained cloud by multi-view mask voting: each Gaussian's mean is projected into
/// every view where its depth agrees with the view's (visible there) and votes for that
/// pixel's object label; Gaussians near the robot's geometry go to its nearest link.
pub(super) fn split_splats(
    cloud: &GaussianCloud,
    views: &[View],
    labels: &Labels,
    robot: Option<&RobotPostures>,
    near_objects: &ObjectNeighbourhood,
    objects: &mut [WorldObject],
    options: &BuildOptions,
) -> (GaussianCloud, GaussianCloud) {
    #[derive(Clone, Copy, PartialEq)]
    enum Owner {
        Background,
        Object(u16),
        Robot(usize),
        Drop,
    }
    // Trained splats have no view of their own: the robot is taken at its first posture.
    let geometry = robot.map(|r| r.first());
    let owners: Vec<Owner> = (0..cloud.len())
        .into_par_iter()
        .map(|i| {
            let m = cloud.means[i];
            let p = Point3::new(m[0] as f64, m[1] as f64, m[2] as f64);
            if let Some((_, link)) = geometry.and_then(|g| g.nearest(&p, options.robot_margin)) {
                return Owner::Robot(link);
            }
            let mut votes: BTreeMap<u16, usize> = BTreeMap::new();
            for (v, lab) in views.iter().zip(labels) {
                let Some((px, z)) = v.camera.project_world(&p) else {
                    continue;
                };
                let (u, y) = (px.x.round(), px.y.round());
                if u < 0.0 || y < 0.0 || u >= v.depth.width() as f64 || y >= v.depth.height() as f64
                {
                    continue;
                }
                let (u, y) = (u as u32, y as u32);
                let Some(d) = v.depth.depth(u, y) else {
                    continue;
                };
                if (d as f64 - z).abs() > 0.01 {
                    continue;
                }
                *votes
                    .entry(lab[(y * v.depth.width() + u) as usize])
                    .or_default() += 1;
            }
            match votes
                .iter()
                .max_by_key(|(l, n)| (**n, std::cmp::Reverse(**l)))
            {
                Some((&0, _)) | None => {
                    if near_objects.near(&p) {
                        Owner::Drop
                    } else {
                        Owner::Background
                    }
                }
                Some((&l, _)) => Owner::Object(l),
            }
        })
        .collect();
    for o in objects.iter_mut() {
        let label = o.record.label;
        let mut g = subset(cloud, |i| owners[i] == Owner::Object(label));
        g.transform(&o.pose.inverse(), None);
        g.labels = None;
        o.gaussians = g;
    }
    let mut background = subset(cloud, |i| owners[i] == Owner::Background);
    background.labels = None;
    let mut robot = subset(cloud, |i| matches!(owners[i], Owner::Robot(_)));
    let links: Vec<u16> = owners
        .iter()
        .filter_map(|o| match o {
            Owner::Robot(l) => Some(*l as u16),
            _ => None,
        })
        .collect();
    robot.labels = Some(links);
    if let Some(g) = geometry {
        to_link_frames(&mut robot, &g.links);
    }
    (background, robot)
}

/// Surfel Gaussians of every object, from its labelled pixels in every view, fused on
/// `options.object_voxel`; keyed by object label.
pub(super) fn object_surfels(
    views: &[View],
    labels: &Labels,
    options: &BuildOptions,
) -> BTreeMap<u32, GaussianCloud> {
    let fusion = views
        .par_iter()
        .zip(labels)
        .map(|(v, lab)| {
            let mut f = SurfelFusion::new(object_surfel_options(options));
            let w = v.depth.width();
            f.add_view(v.camera, v.rgb, v.depth, 1, |u, y, _| {
                let l = lab[(y * w + u) as usize];
                (l != 0).then_some(l as u32)
            });
            f
        })
        .collect::<Vec<_>>();
    // Only voxels several views saw (flying pixels at an object's outline are one view's).
    let mut all = SurfelFusion::new(SurfelOptions {
        min_views: options.background_views,
        ..object_surfel_options(options)
    });
    for f in fusion {
        all.merge(f);
    }
    all.into_groups()
}

/// Object surfels: many views fill every object voxel, so their in-plane size follows the
/// voxel, not the (larger) pixel footprints of far scan views; close-up views (a wrist camera
/// a few centimetres away) stay sharp.
fn object_surfel_options(options: &BuildOptions) -> SurfelOptions {
    let defaults = SurfelOptions::default();
    SurfelOptions {
        voxel: options.object_voxel,
        max_sigma: defaults.size_factor * options.object_voxel,
        ..defaults
    }
}
