//! Step 6b, table completion: the table where the scan never saw it — under each object,
//! around the robot's base, between the sparse samples of far views — completed on the fitted
//! plane by nearest-colour fill. Every cell of a grid over the table's hull that no seen table
//! Gaussian covers gets a flat surfel on the plane, coloured like the nearest seen one, so a
//! moved object leaves the table as it looks around it, not a hole. The surfels under an
//! object's footprint carry its label in the background: they are drawn only once the object
//! has left its scan pose (a decal-thin marker would otherwise fight the table under it).

use drema_splat::cloud::GaussianCloud;
use drema_splat::recon::{SurfelFusion, SurfelOptions};
use drema_splat::sh::SH_C0;
use kiddo::{ImmutableKdTree, SquaredEuclidean};
use nalgebra::Point3;

use crate::world::{WorldObject, append};

use crate::world::outline::{convex_hull_2d, inside_convex, plane_basis};

use super::table::Table;

/// Background Gaussians closer than this to the plane are the table's, metres.
const ON_TABLE: f64 = 0.01;

/// Completes `background` (world frame) on `table`'s plane at `voxel` spacing, metres; a grid
/// point is empty when no table Gaussian lies within 1.5 voxels. Cells under an object (its
/// mesh's outline on the plane, widened by `margin`) are labelled with the object's label,
/// the others 0. Returns the number of Gaussians added.
pub(super) fn complete_table(
    background: &mut GaussianCloud,
    table: &Table,
    objects: &[WorldObject],
    voxel: f64,
    margin: f64,
) -> usize {
    let on_table: Vec<usize> = (0..background.len())
        .filter(|&i| {
            let m = background.means[i];
            table
                .height(&Point3::new(m[0] as f64, m[1] as f64, m[2] as f64))
                .abs()
                < ON_TABLE
        })
        .collect();
    if on_table.len() < 3 || table.hull.len() < 3 {
        return 0;
    }
    let pts: Vec<[f64; 3]> = on_table
        .iter()
        .map(|&i| background.means[i].map(|v| v as f64))
        .collect();
    let Ok(tree) = ImmutableKdTree::<f64, 3>::new_from_slice(&pts) else {
        return 0;
    };
    let n = table.normal;
    let (e1, e2) = plane_basis(&n);
    let origin = Point3::from(-n * table.d);
    let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
    for p in &table.hull {
        let q = [(p - origin).dot(&e1), (p - origin).dot(&e2)];
        for a in 0..2 {
            lo[a] = lo[a].min(q[a]);
            hi[a] = hi[a].max(q[a]);
        }
    }
    let covered = (1.5 * voxel).powi(2);
    let mut fusion = SurfelFusion::new(SurfelOptions {
        voxel,
        opacity: 0.99,
        ..Default::default()
    });
    let flat = |p: &Point3<f64>| ((p - origin).dot(&e1), (p - origin).dot(&e2));
    let outlines: Vec<(u16, Vec<(f64, f64)>)> = objects
        .iter()
        .map(|o| {
            let mut pts: Vec<(f64, f64)> = o
                .mesh
                .vertices
                .iter()
                .map(|v| flat(&(o.pose * Point3::from(*v))))
                .collect();
            (o.record.label, convex_hull_2d(&mut pts))
        })
        .collect();
    let under = |q: (f64, f64)| -> u32 {
        outlines
            .iter()
            .find(|(_, hull)| inside_convex(hull, q, margin))
            .map_or(0, |(l, _)| *l as u32)
    };
    let steps = [0, 1].map(|a| ((hi[a] - lo[a]) / voxel).ceil() as usize);
    let mut added = 0;
    for i in 0..=steps[0] {
        for j in 0..=steps[1] {
            let p = origin
                + e1 * (lo[0] + (i as f64 + 0.5) * voxel)
                + e2 * (lo[1] + (j as f64 + 0.5) * voxel);
            if !table.contains(&p, 0.0) {
                continue;
            }
            let nn = tree
                .query(&[p.x, p.y, p.z])
                .nearest_one::<SquaredEuclidean<f64>>()
                .execute();
            if nn.distance <= covered {
                continue;
            }
            let dc = background.sh_of(on_table[nn.item as usize])[0];
            let color = dc.map(|c| (c as f64 * SH_C0 + 0.5).clamp(0.0, 1.0));
            // One layer of surfels: a larger footprint than the voxel overlaps them enough to
            // be as opaque as the seen table, where views stack several layers.
            fusion.add_surfel(under(flat(&p)), &p, &n, color, 1.5 * voxel);
            added += 1;
        }
    }
    let fill = fusion.into_cloud();
    let sh = background.sh_degree;
    if background.labels.is_none() {
        background.labels = Some(vec![0; background.len()]);
    }
    append(background, &fill, sh);
    added
}
