//! The invariant augmentations rendered through the same path: distractor cubes, random table
//! patches and table colour.

use drema_core::episode::KeyframeAction;
use drema_core::geometry::Pose;
use drema_splat::cloud::{GaussianCloud, SplatKind};
use nalgebra::{Point3, UnitQuaternion, Vector3};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

use crate::physics::{MassSpec, ObjectSpec, Shape};
use crate::world::WorldModel;

use super::context::*;
use super::options::*;

pub(super) fn place_distractors(
    world: &WorldModel,
    t_objects: &Pose,
    t_env: &Pose,
    actions: &[KeyframeAction],
    augment: &Augmentations,
    rng: &mut ChaCha8Rng,
) -> Vec<Distractor> {
    let mut out = Vec::new();
    let hull: Vec<Point3<f64>> = world
        .manifest
        .table
        .hull
        .iter()
        .map(|p| t_env * Point3::from(*p))
        .collect();
    let (lo, hi) = hull.iter().fold(
        ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]),
        |(lo, hi), p| {
            (
                [lo[0].min(p.x), lo[1].min(p.y)],
                [hi[0].max(p.x), hi[1].max(p.y)],
            )
        },
    );
    let mut taken: Vec<[f64; 2]> = world
        .objects
        .iter()
        .map(|o| {
            let p = (t_objects * o.pose).translation.vector;
            [p.x, p.y]
        })
        .chain(actions.iter().map(|a| {
            let p = a.t_world_tcp.translation.vector;
            [p.x, p.y]
        }))
        .collect();
    let z = -world.manifest.table.plane[3];
    for k in 0..augment.distractors {
        let size = rng.random_range(0.03..0.05);
        let color = [0; 3].map(|_| rng.random_range(0.1..0.9));
        let mut spot = None;
        for _ in 0..200 {
            // Within reach of the arm and on the table.
            let x = rng.random_range(lo[0].max(0.25)..hi[0].min(0.75).max(lo[0].max(0.25) + 1e-3));
            let y = rng.random_range(lo[1].max(-0.4)..hi[1].min(0.4).max(lo[1].max(-0.4) + 1e-3));
            if taken.iter().all(|t| (t[0] - x).hypot(t[1] - y) > 0.1) {
                spot = Some((x, y));
                break;
            }
        }
        let Some((x, y)) = spot else { continue };
        taken.push([x, y]);
        let yaw = rng.random_range(-std::f64::consts::PI..std::f64::consts::PI);
        let pose = Pose::from_parts(
            nalgebra::Translation3::new(x, y, z + size / 2.0 + 1e-4),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw),
        );
        out.push(Distractor {
            spec: ObjectSpec {
                mass: MassSpec::Kilograms(0.05),
                ..ObjectSpec::new(
                    format!("distractor_{k}"),
                    Shape::Cuboid {
                        half_extents: [size / 2.0; 3],
                    },
                    pose,
                )
            },
            gaussians: cube_gaussians(size, color),
        });
    }
    out
}

/// Flat Gaussians on the surface of a cube of edge `size` (object frame, centred), 3 mm apart.
pub(super) fn cube_gaussians(size: f64, color: [f64; 3]) -> GaussianCloud {
    let mut g = GaussianCloud::new(SplatKind::Gaussian3d, 0);
    let n = (size / 0.003).ceil() as usize;
    let h = size / 2.0;
    let sigma = (size / n as f64 * 0.75) as f32;
    let dc = color.map(|c| ((c - 0.5) / drema_splat::sh::SH_C0) as f32);
    for axis in 0..3 {
        for sign in [-1.0, 1.0] {
            let mut normal = Vector3::zeros();
            normal[axis] = sign;
            let q = UnitQuaternion::rotation_between(&Vector3::z(), &normal).unwrap_or_else(|| {
                UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI)
            });
            for i in 0..n {
                for j in 0..n {
                    let a = -h + (i as f64 + 0.5) * size / n as f64;
                    let b = -h + (j as f64 + 0.5) * size / n as f64;
                    let mut p = [0.0; 3];
                    p[axis] = sign * h;
                    p[(axis + 1) % 3] = a;
                    p[(axis + 2) % 3] = b;
                    g.push(
                        p.map(|v| v as f32),
                        [sigma.ln(), sigma.ln(), (sigma * 0.1).ln()],
                        [q.i as f32, q.j as f32, q.k as f32, q.w as f32],
                        3.0,
                        &[dc],
                        None,
                    );
                }
            }
        }
    }
    g
}

/// Recolours table Gaussians (background within 4 mm of the table plane): a random table colour
/// and/or random square patches.
pub(super) fn augment_table(
    world: &WorldModel,
    background: &mut GaussianCloud,
    augment: &Augmentations,
    rng: &mut ChaCha8Rng,
) {
    if !augment.table_color && augment.patches == 0 {
        return;
    }
    let p = world.manifest.table.plane;
    let dc = |c: [f64; 3]| c.map(|v| ((v - 0.5) / drema_splat::sh::SH_C0) as f32);
    let table_color = augment
        .table_color
        .then(|| dc([0; 3].map(|_| rng.random_range(0.15..0.85))));
    let hull = &world.manifest.table.hull;
    let (lo, hi) = hull.iter().fold(
        ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]),
        |(lo, hi), v| {
            (
                [lo[0].min(v[0]), lo[1].min(v[1])],
                [hi[0].max(v[0]), hi[1].max(v[1])],
            )
        },
    );
    let patches: Vec<([f64; 2], f64, [f32; 3])> = (0..augment.patches)
        .map(|_| {
            (
                [
                    rng.random_range(lo[0]..hi[0].max(lo[0] + 1e-3)),
                    rng.random_range(lo[1]..hi[1].max(lo[1] + 1e-3)),
                ],
                rng.random_range(0.02..0.06),
                dc([0; 3].map(|_| rng.random_range(0.05..0.95))),
            )
        })
        .collect();
    let k = background.coefficients();
    for i in 0..background.len() {
        let m = background.means[i];
        let h = p[0] * m[0] as f64 + p[1] * m[1] as f64 + p[2] * m[2] as f64 + p[3];
        if h.abs() > 0.004 {
            continue;
        }
        let mut c = table_color;
        for (centre, half, color) in &patches {
            if (m[0] as f64 - centre[0]).abs() < *half && (m[1] as f64 - centre[1]).abs() < *half {
                c = Some(*color);
            }
        }
        if let Some(c) = c {
            background.sh[i * k] = c;
        }
    }
}
