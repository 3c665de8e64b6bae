//! Step 5, per object: TSDF mesh closed against the table (or a flat prism for markers) and its
//! convex collider parts.

use std::collections::{BTreeMap, HashMap};
use std::time::Instant;

use drema_core::geometry::{Pose, PoseRecord};
use drema_splat::cloud::GaussianCloud;
use drema_splat::tsdf::{Mesh, PixelClass, TsdfGrid};
use nalgebra::{Point3, Vector3};

use crate::world::{ObjectRecord, WorldObject};

use crate::world::outline::*;

use super::options::*;
use super::table::*;
use super::views::*;

pub(super) fn file_stem(name: &str) -> String {
    name.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' || c == '_' {
                c
            } else {
                '_'
            }
        })
        .collect()
}

/// An object with less of its surface observed than this is warned about.
const UNOBSERVED_WARNING: f64 = 0.6;

/// TSDF fusion of one object's masked depth, cut at the table plane, what no view observed
/// completed by extrusion of its footprint to the table; and the fraction of its surface
/// some view observed.
pub(super) fn fuse_mesh(
    views: &[View],
    labels: &Labels,
    label: u16,
    pts: &[Point3<f64>],
    table: &Table,
    options: &BuildOptions,
) -> Result<(Mesh, f64), BuildError> {
    let pct = |axis: usize, q: f64| {
        let mut v: Vec<f64> = pts.iter().map(|p| p[axis]).collect();
        v.sort_by(f64::total_cmp);
        v[((v.len() - 1) as f64 * q) as usize]
    };
    let pad = 0.01 + options.truncation;
    let mut min = [0.0; 3];
    let mut max = [0.0; 3];
    for a in 0..3 {
        min[a] = pct(a, 0.005) - pad;
        max[a] = pct(a, 0.995) + pad;
    }
    // The table plane's height under the box, so the cut has room below it.
    min[2] = min[2].min(-table.d - 0.01);
    let mut voxel = options.tsdf_voxel;
    let mut grid = loop {
        match TsdfGrid::new(min, max, voxel, options.truncation.max(2.0 * voxel)) {
            Ok(g) => break g,
            Err(_) if voxel < 0.05 => voxel *= 1.5,
            Err(e) => return Err(e.into()),
        }
    };
    // Mask voting across views: where other views' masks put this object, a pixel labelled
    // otherwise (a segmenter's eroded border) does not carve free space.
    const VOTE_CELL: f64 = 0.004;
    let cell = |p: &Point3<f64>| [0, 1, 2].map(|a| (p[a] / VOTE_CELL).floor() as i64);
    let voted: std::collections::HashSet<[i64; 3]> = pts.iter().map(cell).collect();
    let on_object = |p: &Point3<f64>| {
        let k = cell(p);
        (-1..=1).any(|dx| {
            (-1..=1).any(|dy| (-1..=1).any(|dz| voted.contains(&[k[0] + dx, k[1] + dy, k[2] + dz])))
        })
    };
    for (v, lab) in views.iter().zip(labels) {
        let (w, h) = (v.depth.width(), v.depth.height());
        // Pixels at a depth edge (a 4-neighbour over 1 cm or 2 % away, or without depth) are
        // where real sensors read wrong — flying pixels, lateral noise — so they neither give
        // the surface nor carve free space: carving with them eats objects' silhouettes.
        let at_edge = |u: u32, y: u32| -> bool {
            let Some(d) = v.depth.depth(u, y) else {
                return true;
            };
            let jump = (0.01f32).max(0.02 * d);
            [(0i64, 1i64), (0, -1), (1, 0), (-1, 0)]
                .iter()
                .any(|(dx, dy)| {
                    let (x, yy) = (u as i64 + dx, y as i64 + dy);
                    if x < 0 || yy < 0 || x >= w as i64 || yy >= h as i64 {
                        return false;
                    }
                    v.depth
                        .depth(x as u32, yy as u32)
                        .is_none_or(|n| (n - d).abs() > jump)
                })
        };
        grid.integrate(v.camera, v.depth, |u, y| {
            if options.edge_aware_tsdf && at_edge(u, y) {
                PixelClass::Unknown
            } else if lab[(y * w + u) as usize] == label {
                PixelClass::Surface
            } else if options.mask_voting
                && v.depth.depth(u, y).is_some_and(|d| {
                    let p = v
                        .camera
                        .unproject_world(&nalgebra::Point2::new(u as f64, y as f64), d as f64);
                    table.height(&p) > 0.003 && on_object(&p)
                })
            {
                PixelClass::Unknown
            } else {
                PixelClass::Other
            }
        });
    }
    // What no view observed is solid only over the object's observed footprint, up to its
    // observed top: completion by extrusion to the table. With a scan from all around this
    // changes nothing (the far side is observed); with three fixed cameras the far side would
    // otherwise reach out to the grid's padded border.
    let (e1, e2) = plane_basis(&table.normal);
    let flat = |p: &Point3<f64>| (p.coords.dot(&e1), p.coords.dot(&e2));
    // The footprint of its body: a dilated mask's border pixels read the table around the
    // object, and their points would widen the hull by the dilation; and of its dense part:
    // a flying pixel is alone in its 5 mm footprint cell, the object's surface is not.
    let cell = |p: &Point3<f64>| {
        let (a, b) = flat(p);
        ((a / 0.005).floor() as i64, (b / 0.005).floor() as i64)
    };
    let mut counts: HashMap<(i64, i64), usize> = HashMap::new();
    for p in pts.iter().filter(|p| table.height(p) > 0.003) {
        *counts.entry(cell(p)).or_default() += 1;
    }
    let body: Vec<&Point3<f64>> = pts
        .iter()
        .filter(|p| table.height(p) > 0.003 && counts.get(&cell(p)).is_some_and(|n| *n >= 3))
        .collect();
    let mut footprint: Vec<(f64, f64)> = if body.len() >= 10 {
        body.into_iter().map(flat).collect()
    } else {
        pts.iter().map(flat).collect()
    };
    let footprint = convex_hull_2d(&mut footprint);
    let mut heights: Vec<f64> = pts.iter().map(|p| table.height(p)).collect();
    heights.sort_by(f64::total_cmp);
    let top = heights[((heights.len() - 1) as f64 * 0.995) as usize];
    let margin = voxel;
    grid.bound_unobserved(|p| {
        table.height(p) <= top + margin && inside_convex(&footprint, flat(p), margin)
    });
    let n = table.normal;
    let mesh = grid.mesh(Some([n.x, n.y, n.z, table.d]));
    // The observed fraction of its surface: area-uniform samples near a fused observation.
    let samples = mesh.sample_surface(2000, 7);
    let observed = if samples.is_empty() {
        0.0
    } else {
        samples
            .iter()
            .filter(|p| grid.observed_near(&Point3::from(**p)))
            .count() as f64
            / samples.len() as f64
    };
    Ok((mesh, observed))
}

/// A flat marker's own points among those its masks gave: the points within `band` of its
/// median height `median` (a mask pixel that read a neighbour's depth — lateral depth noise at
/// an object's edge, a flying pixel — lands centimetres away along its ray, at that
/// neighbour's height), then the largest 8-connected patch of 5 mm footprint cells holding at
/// least two points (isolated misreadings go). The prism is the hull of what is left, so one
/// stray point no longer stretches it.
pub(super) fn marker_points(
    pts: &[Point3<f64>],
    table: &Table,
    median: f64,
    band: f64,
) -> Vec<Point3<f64>> {
    const CELL: f64 = 0.005;
    let near: Vec<Point3<f64>> = pts
        .iter()
        .filter(|p| (table.height(p) - median).abs() <= band)
        .copied()
        .collect();
    let key = |p: &Point3<f64>| ((p.x / CELL).floor() as i64, (p.y / CELL).floor() as i64);
    let mut cells: std::collections::HashMap<(i64, i64), usize> = Default::default();
    for p in &near {
        *cells.entry(key(p)).or_default() += 1;
    }
    let occupied: std::collections::BTreeSet<(i64, i64)> = cells
        .iter()
        .filter(|(_, n)| **n >= 2)
        .map(|(k, _)| *k)
        .collect();
    let mut best: std::collections::HashSet<(i64, i64)> = Default::default();
    let mut seen: std::collections::HashSet<(i64, i64)> = Default::default();
    for &start in &occupied {
        if !seen.insert(start) {
            continue;
        }
        let mut component = vec![start];
        let mut i = 0;
        while i < component.len() {
            let (x, y) = component[i];
            i += 1;
            for dx in -1..=1 {
                for dy in -1..=1 {
                    let n = (x + dx, y + dy);
                    if occupied.contains(&n) && seen.insert(n) {
                        component.push(n);
                    }
                }
            }
        }
        if component.len() > best.len() {
            best = component.into_iter().collect();
        }
    }
    let kept: Vec<Point3<f64>> = near
        .into_iter()
        .filter(|p| best.contains(&key(p)))
        .collect();
    if kept.len() < 3 { pts.to_vec() } else { kept }
}

/// A thin prism on the table under a flat marker's points, `height` metres tall.
pub(super) fn flat_prism(pts: &[Point3<f64>], table: &Table, height: f64) -> Mesh {
    let n = table.normal;
    let e1 = n
        .cross(&if n.x.abs() < 0.9 {
            Vector3::x()
        } else {
            Vector3::y()
        })
        .normalize();
    let e2 = n.cross(&e1);
    let mut p2: Vec<(f64, f64)> = pts
        .iter()
        .map(|p| (p.coords.dot(&e1), p.coords.dot(&e2)))
        .collect();
    let hull = convex_hull_2d(&mut p2);
    let k = hull.len() as u32;
    let mut mesh = Mesh::default();
    for lift in [0.0, height] {
        for &(x, y) in &hull {
            let p = e1 * x + e2 * y + n * (lift - table.d);
            mesh.vertices.push([p.x, p.y, p.z]);
        }
    }
    for i in 1..k.saturating_sub(1) {
        mesh.triangles.push([0, i + 1, i]); // bottom, facing down
        mesh.triangles.push([k, k + i, k + i + 1]); // top, facing up
    }
    for i in 0..k {
        let j = (i + 1) % k;
        mesh.triangles.push([i, j, k + j]);
        mesh.triangles.push([i, k + j, k + i]);
    }
    mesh
}

/// Convex parts of a closed mesh (parry's VHACD, exact hulls), or its hull when that fails.
pub(super) fn convex_parts(
    mesh: &Mesh,
    max_parts: u32,
    warnings: &mut Vec<String>,
    name: &str,
) -> Vec<Mesh> {
    use rapier3d::math::Vector;
    use rapier3d::parry::transformation::vhacd::{VHACD, VHACDParameters};
    let points: Vec<Vector> = mesh
        .vertices
        .iter()
        .map(|v| Vector::new(v[0] as f32, v[1] as f32, v[2] as f32))
        .collect();
    let params = VHACDParameters {
        resolution: 64,
        max_convex_hulls: max_parts.max(1),
        ..Default::default()
    };
    // parry's VHACD can panic inside its convex hull on degenerate voxel parts (seen on a 5 cm
    // cube); that must not take the build down: retry at other resolutions, then fall back to
    // the mesh's convex hull.
    let hulls = [64u32, 48, 80].into_iter().find_map(|resolution| {
        let params = VHACDParameters {
            resolution,
            ..params
        };
        crate::quiet::catch_quietly(|| {
            VHACD::decompose(&params, &points, &mesh.triangles, true)
                .compute_exact_convex_hulls(&points, &mesh.triangles)
        })
        .or_else(|| {
            warnings.push(format!(
                "object {name}: parry's VHACD failed at resolution {resolution} (a caught panic in its convex hull); retried"
            ));
            None
        })
    });
    let parts: Vec<Mesh> = hulls
        .unwrap_or_default()
        .into_iter()
        .filter(|(v, t)| v.len() >= 4 && !t.is_empty())
        .map(|(v, t)| Mesh {
            vertices: v
                .iter()
                .map(|p| [p.x as f64, p.y as f64, p.z as f64])
                .collect(),
            triangles: t,
        })
        .collect();
    if !parts.is_empty() {
        return parts;
    }
    match rapier3d::parry::transformation::try_convex_hull(&points) {
        Ok((v, t)) => vec![Mesh {
            vertices: v
                .iter()
                .map(|p| [p.x as f64, p.y as f64, p.z as f64])
                .collect(),
            triangles: t,
        }],
        Err(_) => Vec::new(),
    }
}

/// What the objects are reconstructed from: the views, their back-projected points and
/// per-view object labels, the table, and (without trained splats) each object's surfels.
pub(super) struct ObjectInputs<'a> {
    pub(super) views: &'a [View<'a>],
    pub(super) points: &'a [ViewPoints],
    pub(super) labels: &'a Labels,
    pub(super) table: &'a Table,
    pub(super) surfels: &'a BTreeMap<u32, GaussianCloud>,
}

/// Every named object (label = index + 1) as mesh, collider parts, mass and Gaussians in its own
/// frame; an object with too few points or no closed surface is skipped with a warning.
pub(super) fn reconstruct_objects(
    names: &[String],
    inputs: &ObjectInputs,
    options: &BuildOptions,
    warnings: &mut Vec<String>,
    say: &mut dyn FnMut(BuildStage, usize, usize, String),
) -> Result<Vec<WorldObject>, BuildError> {
    let mut objects = Vec::new();
    for (k, name) in names.iter().enumerate() {
        let t0 = Instant::now();
        let label = k as u16 + 1;
        say(
            BuildStage::Objects,
            k,
            names.len(),
            format!("object {name}"),
        );
        let pts: Vec<Point3<f64>> = inputs
            .points
            .iter()
            .zip(inputs.views)
            .zip(inputs.labels)
            .flat_map(|((vp, v), lab)| {
                let w = v.depth.width();
                vp.points
                    .iter()
                    .zip(&vp.pixels)
                    .filter(move |(_, (x, y))| lab[(y * w + x) as usize] == label)
                    .map(|(p, _)| *p)
            })
            .collect();
        if pts.len() < 10 {
            warnings.push(format!("object {name}: only {} points; skipped", pts.len()));
            continue;
        }
        let mut heights: Vec<f64> = pts.iter().map(|p| inputs.table.height(p)).collect();
        heights.sort_by(f64::total_cmp);
        // Robust to depth noise: a marker's 75th-percentile height stays near its top (under
        // RealSense-like noise and a hand–eye error the 90th went past 6 mm and the targets
        // became 1 mm "blocks" the pushed block shoved), and its median height is its top
        // (only the top face is seen).
        let p75 = heights[(heights.len() * 3 / 4).min(heights.len() - 1)];
        let median = heights[heights.len() / 2];
        let flat = p75 < options.flat_height;
        let (mesh, collider, observed) = if flat {
            let top = marker_points(&pts, inputs.table, median, options.flat_height);
            let prism = flat_prism(&top, inputs.table, median.max(0.001));
            (prism.clone(), vec![prism], None)
        } else {
            let (mesh, observed) = fuse_mesh(
                inputs.views,
                inputs.labels,
                label,
                &pts,
                inputs.table,
                options,
            )?;
            if mesh.triangles.is_empty() || mesh.signed_volume() <= 0.0 {
                warnings.push(format!("object {name}: no closed surface; skipped"));
                continue;
            }
            let parts = convex_parts(&mesh, options.max_convex_parts, warnings, name);
            if observed < UNOBSERVED_WARNING {
                warnings.push(format!(
                    "object {name}: {:.0} % of its surface was observed; the rest is completed \
                     by extrusion of its footprint to the table (scan it from more sides to \
                     see its true shape)",
                    observed * 100.0
                ));
            }
            (mesh, parts, Some(observed))
        };
        // Collider parts (VHACD voxelises) may reach a little below the table top; an object
        // that starts interpenetrating the table is pushed out and slides. Raise it clear.
        let lowest = collider
            .iter()
            .flat_map(|m| m.vertices.iter())
            .map(|v| inputs.table.height(&Point3::from(*v)))
            .fold(f64::INFINITY, f64::min);
        let (mesh, collider) = if lowest.is_finite() && lowest < 2e-4 && !flat {
            let up = inputs.table.normal * (2e-4 - lowest);
            let lift = [up.x, up.y, up.z];
            (
                mesh.translated(lift),
                collider
                    .iter()
                    .map(|m| m.translated(lift))
                    .collect::<Vec<_>>(),
            )
        } else {
            (mesh, collider)
        };
        let c = mesh.volume_centroid();
        let to_object = [-c[0], -c[1], -c[2]];
        let mesh_local = mesh.translated(to_object);
        let collider_local: Vec<Mesh> = collider.iter().map(|m| m.translated(to_object)).collect();
        let volume = mesh.signed_volume();
        let pose = Pose::translation(c[0], c[1], c[2]);
        let mut gaussians = inputs
            .surfels
            .get(&(label as u32))
            .cloned()
            .unwrap_or_else(|| GaussianCloud::new(drema_splat::cloud::SplatKind::Gaussian3d, 0));
        gaussians.transform(&pose.inverse(), None);
        gaussians.labels = None;
        let file_name = file_stem(name);
        objects.push(WorldObject {
            record: ObjectRecord {
                name: name.clone(),
                label,
                gaussians: format!("objects/{file_name}.ply"),
                mesh: format!("objects/{file_name}.obj"),
                collider: format!("objects/{file_name}.collider.obj"),
                pose: PoseRecord::from_pose(&pose),
                mass: options.density * volume,
                volume,
                friction: options.friction,
                restitution: 0.0,
                fixed: flat || options.fixed_objects.contains(name),
                collidable: !flat,
                build_seconds: 0.0,
                observed_fraction: observed,
                seen_through: None,
            },
            pose,
            gaussians,
            mesh: mesh_local,
            collider: collider_local,
        });
        let seconds = t0.elapsed().as_secs_f64();
        if let Some(o) = objects.last_mut() {
            o.record.build_seconds = seconds;
        }
    }
    Ok(objects)
}

/// Labels renumbered 1, 2, … in object order (skipped objects leave gaps), in the objects and in
/// the per-view label images alike; returns the new label images.
pub(super) fn relabel_densely(objects: &mut [WorldObject], labels: Labels) -> Labels {
    let relabel: HashMap<u16, u16> = objects
        .iter()
        .enumerate()
        .map(|(i, o)| (o.record.label, i as u16 + 1))
        .collect();
    for o in objects.iter_mut() {
        o.record.label = relabel[&o.record.label];
    }
    labels
        .into_iter()
        .map(|l| {
            l.into_iter()
                .map(|v| relabel.get(&v).copied().unwrap_or(0))
                .collect()
        })
        .collect()
}

/// Objects found by clustering smaller than this are background (a fragment of table edge or
/// arm that views disagree about), m³; a mask's object is kept at any size.
const MIN_CLUSTER_VOLUME: f64 = 2e-6;
/// An object that more of its surface's sightings contradict than support is a phantom.
const MAX_CONTRADICTED: f64 = 0.5;

/// How much the views see through a surface (`mesh`, world frame): of 300 area-uniform points
/// on it, each sighting in a view's image (`T_world_camera` and metric z-depth) where the depth
/// meets the point (within 1 cm or 2 %) supports it; one where the view sees more than 2 cm
/// or 3 % beyond it contradicts it (points behind something nearer say nothing). The
/// contradicting fraction of the sightings, 0 (every view agrees it is there) to 1 (a
/// phantom); `None` when no view sights it.
pub fn seen_through(
    mesh: &drema_splat::tsdf::Mesh,
    views: &[(
        &drema_core::camera::CameraFrame,
        &drema_core::image::DepthImage,
    )],
) -> Option<f64> {
    let samples = mesh.sample_surface(300, 11);
    let (mut support, mut contradict) = (0usize, 0usize);
    for (camera, depth) in views {
        for s in &samples {
            let Some((px, z)) = camera.project_world(&Point3::from(*s)) else {
                continue;
            };
            let (x, y) = (px.x.round(), px.y.round());
            if x < 0.0 || y < 0.0 || x >= depth.width() as f64 || y >= depth.height() as f64 {
                continue;
            }
            let Some(d) = depth.depth(x as u32, y as u32) else {
                continue;
            };
            let d = d as f64;
            if (d - z).abs() <= (0.01f64).max(0.02 * z) {
                support += 1;
            } else if d > z + (0.02f64).max(0.03 * z) {
                contradict += 1;
            }
        }
    }
    let seen = support + contradict;
    (seen > 0).then(|| contradict as f64 / seen as f64)
}

/// Removes phantom objects, warning with each one's name; their pixels become background.
/// An object needs consistent support across views ([`seen_through`]: views that see through
/// it, to the table behind, contradict it): more contradiction than support, or (found by
/// clustering, `from_masks` false) a volume under 2 cm³, and it is background. Records each
/// kept object's `seen_through`.
pub(super) fn refuse_unsupported(
    objects: &mut Vec<WorldObject>,
    views: &[View],
    from_masks: bool,
    warnings: &mut Vec<String>,
) {
    objects.retain_mut(|o| {
        if o.record.fixed && !o.record.collidable {
            return true; // a flat marker: its prism lies on the table the views see
        }
        if !from_masks && o.record.volume < MIN_CLUSTER_VOLUME {
            warnings.push(format!(
                "object {} ({:.2} cm³, found by clustering) is smaller than {:.0} cm³ and was \
                 made background (a fragment views disagree about); a mask naming it keeps it",
                o.record.name,
                o.record.volume * 1e6,
                MIN_CLUSTER_VOLUME * 1e6
            ));
            return false;
        }
        let world = Mesh {
            vertices: o
                .mesh
                .vertices
                .iter()
                .map(|v| {
                    let p = o.pose * Point3::from(*v);
                    [p.x, p.y, p.z]
                })
                .collect(),
            triangles: o.mesh.triangles.clone(),
        };
        let cameras: Vec<_> = views.iter().map(|v| (v.camera, v.depth)).collect();
        let Some(contradicted) = seen_through(&world, &cameras) else {
            return true;
        };
        o.record.seen_through = Some(contradicted);
        if contradicted > MAX_CONTRADICTED {
            warnings.push(format!(
                "object {} is a phantom and was made background: the views see through {:.0} % \
                 of its surface where they see it at all (camera poses that disagree, a \
                 segmenter's mistake)",
                o.record.name,
                contradicted * 100.0
            ));
            return false;
        }
        true
    });
}

/// Area of the convex hull of `points` projected on the table plane, m².
fn footprint_area(points: impl Iterator<Item = Point3<f64>>, table: &Table) -> f64 {
    let (e1, e2) = plane_basis(&table.normal);
    let mut flat: Vec<(f64, f64)> = points
        .map(|p| (p.coords.dot(&e1), p.coords.dot(&e2)))
        .collect();
    let hull = convex_hull_2d(&mut flat);
    let k = hull.len();
    (0..k)
        .map(|i| {
            let (a, b) = (hull[i], hull[(i + 1) % k]);
            a.0 * b.1 - b.0 * a.1
        })
        .sum::<f64>()
        .abs()
        / 2.0
}

/// Removes objects too large to be one (footprint over a fraction of the table, or too
/// heavy), warning with each one's name; their pixels become background.
pub(super) fn refuse_implausible(
    objects: &mut Vec<WorldObject>,
    table: &Table,
    options: &BuildOptions,
    warnings: &mut Vec<String>,
) {
    let table_area = footprint_area(table.hull.iter().copied(), table);
    objects.retain(|o| {
        let area = footprint_area(
            o.mesh.vertices.iter().map(|v| o.pose * Point3::from(*v)),
            table,
        );
        let fraction = area / table_area.max(1e-9);
        let too_large = fraction > options.max_footprint_fraction;
        let too_heavy = !o.record.fixed && o.record.mass > options.max_object_mass;
        if too_large || too_heavy {
            warnings.push(format!(
                "object {} ({:.0} % of the table, {:.1} kg) is implausible as an object and was made background; name its mask label `table` or `background` to say so, or raise the bound",
                o.record.name,
                fraction * 100.0,
                o.record.mass
            ));
        }
        !(too_large || too_heavy)
    });
}
