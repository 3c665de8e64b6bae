//! Gaussians from RGB-D: every selected depth pixel becomes a surfel — at its back-projected
//! point, oriented by the depth normal (cross product of neighbouring back-projections), sized
//! by its pixel footprint (z / f), coloured by its pixel — and the surfels of many views are
//! fused by voxel downsampling (mean position, colour and normal per voxel). The result is a
//! 3DGS cloud of flat Gaussians (thin along the normal), readable by every 3DGS tool.
//!
//! World frame, metres; colours in 0–1 go into the SH DC coefficient.

use std::collections::HashMap;

use drema_core::camera::CameraFrame;
use drema_core::image::{DepthImage, RgbImage};
use nalgebra::{Point3, Rotation3, UnitQuaternion, Vector3};

use crate::cloud::{GaussianCloud, SplatKind};
use crate::sh::SH_C0;
use crate::tsdf::back_project;

/// How surfels become Gaussians.
#[derive(Debug, Clone, Copy)]
pub struct SurfelOptions {
    /// Fusion voxel edge, metres (one Gaussian per occupied voxel).
    pub voxel: f64,
    /// In-plane standard deviation as a multiple of max(voxel, pixel footprint).
    pub size_factor: f64,
    /// Standard deviation along the normal as a fraction of the in-plane one.
    pub flatness: f64,
    /// Opacity of each Gaussian, 0–1.
    pub opacity: f64,
    /// Largest depth jump to a neighbour still used for the normal, as a fraction of depth.
    pub max_relative_jump: f64,
    /// Largest in-plane standard deviation, metres (∞: as large as the pixel footprints say).
    /// Views from afar have large footprints; where many views fill every voxel anyway, a cap
    /// near the voxel keeps close-up renders sharp.
    pub max_sigma: f64,
    /// A voxel becomes a Gaussian only when at least this many views put a pixel in it
    /// (1: every voxel). Real surfaces are seen by many views of a scan; flying pixels and
    /// other single-view depth errors are not, so 2 or 3 drops them. Surfels added by
    /// [`add_surfel`](SurfelFusion::add_surfel) always count.
    pub min_views: u32,
}

impl Default for SurfelOptions {
    fn default() -> Self {
        Self {
            voxel: 0.002,
            size_factor: 0.65,
            flatness: 0.1,
            opacity: 0.95,
            max_relative_jump: 0.03,
            max_sigma: f64::INFINITY,
            min_views: 1,
        }
    }
}

#[derive(Debug, Clone, Default)]
struct Cell {
    position: Vector3<f64>,
    color: Vector3<f64>,
    normal: Vector3<f64>,
    footprint: f64,
    count: u32,
    /// Views that put a pixel in this voxel.
    views: u32,
    /// Added as a known surface (always kept).
    known: bool,
}

/// Accumulates surfels of many views, one cell per voxel.
#[derive(Debug, Clone)]
pub struct SurfelFusion {
    options: SurfelOptions,
    cells: HashMap<(u32, [i32; 3]), Cell>,
}

impl SurfelFusion {
    /// An empty fusion.
    pub fn new(options: SurfelOptions) -> Self {
        Self {
            options,
            cells: HashMap::new(),
        }
    }

    /// Number of occupied voxels so far.
    pub fn len(&self) -> usize {
        self.cells.len()
    }

    /// Whether nothing was added.
    pub fn is_empty(&self) -> bool {
        self.cells.is_empty()
    }

    /// Adds the pixels of one view for which `select(u, v, p_world)` names a group (depth
    /// valid; `p_world` the back-projected point, metres); groups fuse separately (objects,
    /// robot links). `stride` > 1 takes every stride-th pixel.
    pub fn add_view(
        &mut self,
        camera: &CameraFrame,
        rgb: &RgbImage,
        depth: &DepthImage,
        stride: u32,
        mut select: impl FnMut(u32, u32, &Point3<f64>) -> Option<u32>,
    ) {
        let (w, h) = (depth.width(), depth.height());
        let f = 0.5 * (camera.intrinsics.fx + camera.intrinsics.fy);
        let eye = Point3::from(camera.t_world_camera.translation.vector);
        let stride = stride.max(1);
        let jump = self.options.max_relative_jump;
        let neighbour = |u: u32, v: u32, d: f32| -> Option<Point3<f64>> {
            let dn = depth.depth(u, v)?;
            if ((dn - d).abs() as f64) > jump * d as f64 {
                return None;
            }
            Some(back_project(camera, u, v, dn))
        };
        let mut touched: std::collections::HashSet<(u32, [i32; 3])> = Default::default();
        for v in (0..h).step_by(stride as usize) {
            for u in (0..w).step_by(stride as usize) {
                let Some(d) = depth.depth(u, v) else {
                    continue;
                };
                let p = back_project(camera, u, v, d);
                let Some(group) = select(u, v, &p) else {
                    continue;
                };
                // Central-ish differences: the neighbour on either side that exists.
                let du = if u + 1 < w {
                    neighbour(u + 1, v, d)
                } else {
                    None
                }
                .map(|q| q - p)
                .or_else(|| {
                    (u > 0)
                        .then(|| neighbour(u - 1, v, d))
                        .flatten()
                        .map(|q| p - q)
                });
                let dv = if v + 1 < h {
                    neighbour(u, v + 1, d)
                } else {
                    None
                }
                .map(|q| q - p)
                .or_else(|| {
                    (v > 0)
                        .then(|| neighbour(u, v - 1, d))
                        .flatten()
                        .map(|q| p - q)
                });
                let to_eye = (eye - p).normalize();
                let normal = match (du, dv) {
                    (Some(a), Some(b)) => a.cross(&b).try_normalize(1e-12).unwrap_or(to_eye),
                    _ => to_eye,
                };
                let normal = if normal.dot(&to_eye) < 0.0 {
                    -normal
                } else {
                    normal
                };
                let px = rgb.pixel(u, v).unwrap_or(&[0, 0, 0]);
                let color = Vector3::new(px[0] as f64, px[1] as f64, px[2] as f64) / 255.0;
                let key = (
                    group,
                    [0, 1, 2].map(|a| (p[a] / self.options.voxel).floor() as i32),
                );
                let cell = self.cells.entry(key).or_default();
                cell.position += p.coords;
                cell.color += color;
                cell.normal += normal;
                cell.footprint += d as f64 / f * stride as f64;
                cell.count += 1;
                touched.insert(key);
            }
        }
        for key in touched {
            if let Some(cell) = self.cells.get_mut(&key) {
                cell.views += 1;
            }
        }
    }

    /// Adds one surfel that did not come from a depth pixel (a sample of a known surface, a
    /// completed table patch): `position` world frame, metres; `normal` need not be unit;
    /// `color` RGB 0–1; `footprint` its in-plane size, metres (the fused standard deviation is
    /// `size_factor · max(voxel, footprint)`). It fuses with pixels in the same voxel and group.
    pub fn add_surfel(
        &mut self,
        group: u32,
        position: &Point3<f64>,
        normal: &Vector3<f64>,
        color: [f64; 3],
        footprint: f64,
    ) {
        let key = (
            group,
            [0, 1, 2].map(|a| (position[a] / self.options.voxel).floor() as i32),
        );
        let cell = self.cells.entry(key).or_default();
        cell.position += position.coords;
        cell.color += Vector3::from(color);
        cell.normal += normal.try_normalize(1e-12).unwrap_or_else(Vector3::z);
        cell.footprint += footprint;
        cell.count += 1;
        cell.known = true;
    }

    /// Adds `other`'s accumulated surfels (fusing views in parallel, then merging them in view
    /// order, keeps the result deterministic).
    pub fn merge(&mut self, other: SurfelFusion) {
        for (key, c) in other.cells {
            let cell = self.cells.entry(key).or_default();
            cell.position += c.position;
            cell.color += c.color;
            cell.normal += c.normal;
            cell.footprint += c.footprint;
            cell.count += c.count;
            cell.views += c.views;
            cell.known |= c.known;
        }
    }

    /// The fused clouds by group (degree-0 SH), voxels in sorted order so that the same input
    /// gives the same file; every Gaussian labelled with its group.
    pub fn into_groups(self) -> std::collections::BTreeMap<u32, GaussianCloud> {
        let o = self.options;
        let mut keys: Vec<(u32, [i32; 3])> = self.cells.keys().copied().collect();
        keys.sort_unstable();
        let mut out = std::collections::BTreeMap::new();
        let opacity = o.opacity.clamp(1e-4, 1.0 - 1e-4);
        let logit = (opacity / (1.0 - opacity)).ln() as f32;
        for key in keys {
            let c = &self.cells[&key];
            if !c.known && c.views < o.min_views {
                continue;
            }
            let cloud = out
                .entry(key.0)
                .or_insert_with(|| GaussianCloud::new(SplatKind::Gaussian3d, 0));
            let n = c.count as f64;
            let p = c.position / n;
            let color = c.color / n;
            let normal = c.normal.try_normalize(1e-9).unwrap_or_else(Vector3::z);
            let sigma = (o.size_factor * o.voxel.max(c.footprint / n)).min(o.max_sigma);
            let rotation = frame_with_z(&normal);
            let q = rotation.quaternion();
            let dc = color.map(|v| ((v - 0.5) / SH_C0) as f32);
            cloud.push(
                [p.x as f32, p.y as f32, p.z as f32],
                [
                    sigma.ln() as f32,
                    sigma.ln() as f32,
                    (sigma * o.flatness).ln() as f32,
                ],
                [q.i as f32, q.j as f32, q.k as f32, q.w as f32],
                logit,
                &[[dc.x, dc.y, dc.z]],
                Some(key.0.min(u16::MAX as u32) as u16),
            );
        }
        out
    }

    /// All groups as one cloud (labelled by group).
    pub fn into_cloud(self) -> GaussianCloud {
        let mut all = GaussianCloud::new(SplatKind::Gaussian3d, 0);
        for (_, g) in self.into_groups() {
            for i in 0..g.len() {
                all.push(
                    g.means[i],
                    g.log_scales[i],
                    g.rotations[i],
                    g.opacity_logits[i],
                    g.sh_of(i),
                    g.labels.as_ref().map(|l| l[i]),
                );
            }
        }
        all
    }
}

/// A rotation whose z axis is `n` (unit).
fn frame_with_z(n: &Vector3<f64>) -> UnitQuaternion<f64> {
    let helper = if n.x.abs() < 0.9 {
        Vector3::x()
    } else {
        Vector3::y()
    };
    let x = helper.cross(n).normalize();
    let y = n.cross(&x);
    UnitQuaternion::from_rotation_matrix(&Rotation3::from_basis_unchecked(&[x, y, *n]))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::render::{RenderOptions, render};
    use drema_core::camera::PinholeIntrinsics;
    use drema_core::geometry::Pose;
    use nalgebra::{Isometry3, Translation3};

    #[test]
    fn a_textured_plane_seen_from_above_comes_back_as_flat_gaussians_of_its_colour() {
        // Camera 0.5 m above the plane z = 0, looking down (optical z = world −z).
        let camera = CameraFrame {
            name: "c".into(),
            t_world_camera: Isometry3::from_parts(
                Translation3::new(0.0, 0.0, 0.5),
                UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI),
            ),
            intrinsics: PinholeIntrinsics::new(200.0, 200.0, 40.0, 30.0),
            width: 80,
            height: 60,
        };
        let mut rgb = RgbImage::zeros(80, 60);
        let mut depth = DepthImage::zeros(80, 60);
        for v in 0..60 {
            for u in 0..80 {
                let c = if u < 40 { [200, 40, 40] } else { [40, 40, 200] };
                rgb.pixel_mut(u, v).expect("in").copy_from_slice(&c);
                depth.pixel_mut(u, v).expect("in")[0] = 0.5;
            }
        }
        let mut fusion = SurfelFusion::new(SurfelOptions::default());
        fusion.add_view(&camera, &rgb, &depth, 1, |_, _, _| Some(3));
        let cloud = fusion.into_cloud();
        assert!(!cloud.is_empty());
        for i in 0..cloud.len() {
            assert!(cloud.means[i][2].abs() < 1e-5, "on the plane");
            // The normal (rotated z) is ±world z.
            let [x, y, z, w] = cloud.rotations[i];
            let q = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
                w as f64, x as f64, y as f64, z as f64,
            ));
            let n = q * Vector3::z();
            assert!(n.z > 0.999, "normal {n:?} faces the camera");
        }
        assert_eq!(cloud.labels.as_deref().map(|l| l[0]), Some(3));
        // Rendered back from the same camera it reproduces the image.
        let out = render(&cloud, &[camera], &RenderOptions::default());
        let (back, _, _) = out[0].to_images();
        let mut worst = 0i32;
        for v in 5..55 {
            for u in 5..75 {
                if (36..44).contains(&u) {
                    continue; // the colour edge is blurred by one Gaussian's width
                }
                let (a, b) = (rgb.pixel(u, v).expect("in"), back.pixel(u, v).expect("in"));
                for c in 0..3 {
                    worst = worst.max((a[c] as i32 - b[c] as i32).abs());
                }
            }
        }
        assert!(worst <= 6, "rendered surfels differ by {worst}/255");
        let _ = Pose::identity();
    }
}
