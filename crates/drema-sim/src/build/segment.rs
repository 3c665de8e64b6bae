//! Step 4, objects: per-view object labels from the scan's instance masks (matched across views in
//! 3D) or, without masks, from Euclidean clustering above the table.

use std::collections::{BTreeMap, HashMap, HashSet};

use drema_core::episode::Episode;
use nalgebra::{Point2, Point3};
use rayon::prelude::*;

use super::options::*;
use super::robot::*;
use super::table::*;
use super::views::*;

/// Mask label names that are never objects (segmenters label the robot, table and floor too).
pub(super) const NOT_OBJECTS: [&str; 4] = ["robot", "table", "floor", "background"];

/// Objects from instance masks: each view's segments are matched to objects by 3D overlap
/// (1 cm voxels), so the per-view label numbers need not agree.
pub(super) fn segment_by_masks(
    views: &[View],
    points: &[ViewPoints],
    table: &Table,
    scan: &Episode,
    options: &BuildOptions,
) -> (Labels, Vec<String>) {
    let key = |p: &Point3<f64>| [0, 1, 2].map(|a| (p[a] / 0.01).floor() as i32);
    let coarse = |p: &Point3<f64>| [0, 1, 2].map(|a| (p[a] / 0.03).floor() as i32);
    let mut objects: Vec<HashSet<[i32; 3]>> = Vec::new();
    let mut votes: Vec<BTreeMap<String, usize>> = Vec::new();
    let mut maps: Vec<HashMap<u16, u16>> = Vec::new();
    // Per view, per mask label: the voxels of the segment's main 3D part (pixels elsewhere —
    // a segmenter's spurious blob, a dilated border reaching the wall behind — are not it).
    let mut parts: Vec<HashMap<u16, HashSet<[i32; 3]>>> = Vec::new();
    for (v, vp) in views.iter().zip(points) {
        let Some(mask) = v.mask else {
            maps.push(HashMap::new());
            parts.push(HashMap::new());
            continue;
        };
        let w = v.depth.width();
        let mut segments: BTreeMap<u16, (Vec<Point3<f64>>, usize)> = BTreeMap::new();
        for ((p, (x, y)), robot) in vp.points.iter().zip(&vp.pixels).zip(&vp.robot) {
            let l = mask.data()[(y * w + x) as usize];
            if l == 0 || table.height(p) < -0.003 {
                continue;
            }
            let s = segments.entry(l).or_default();
            if *robot {
                s.1 += 1;
            } else {
                s.0.push(*p);
            }
        }
        let mut map = HashMap::new();
        let mut part = HashMap::new();
        for (l, (pts, robot)) in segments {
            let not_an_object = scan
                .metadata
                .mask_labels
                .get(&l)
                .is_some_and(|n| NOT_OBJECTS.contains(&n.to_ascii_lowercase().as_str()));
            if pts.len() < 10 || robot > pts.len() || not_an_object {
                continue; // too small, the robot, or the table or background
            }
            // Connectivity on 3 cm cells: the points come every `stride` pixels, sparser than
            // 1 cm on far surfaces, while a blob or the wall behind lies farther away.
            let main = largest_part(pts.iter().map(coarse).collect());
            let voxels: HashSet<[i32; 3]> = pts
                .iter()
                .filter(|p| main.contains(&coarse(p)))
                .map(key)
                .collect();
            part.insert(l, main);
            // A segment voxel overlaps an object when it or one of its 26 neighbours is the
            // object's: views of opposite sides of a thin object share few exact voxels.
            let best = objects
                .iter()
                .enumerate()
                .map(|(i, o)| (i, voxels.iter().filter(|k| near_voxel(o, k)).count()))
                .max_by_key(|&(i, n)| (n, std::cmp::Reverse(i)));
            let id = match best {
                Some((i, n)) if n as f64 >= 0.3 * voxels.len() as f64 => {
                    objects[i].extend(voxels);
                    i
                }
                _ => {
                    objects.push(voxels);
                    votes.push(BTreeMap::new());
                    objects.len() - 1
                }
            };
            if let Some(name) = scan.metadata.mask_labels.get(&l) {
                *votes[id].entry(name.clone()).or_default() += 1;
            }
            map.insert(l, id as u16 + 1);
        }
        maps.push(map);
        parts.push(part);
    }
    // Objects that grew into each other (first seen from views that shared little) are one.
    let mut parent: Vec<usize> = (0..objects.len()).collect();
    pub(super) fn root(parent: &mut [usize], mut i: usize) -> usize {
        while parent[i] != i {
            parent[i] = parent[parent[i]];
            i = parent[i];
        }
        i
    }
    for a in 0..objects.len() {
        for b in a + 1..objects.len() {
            let shared = objects[a]
                .iter()
                .filter(|k| objects[b].contains(*k))
                .count();
            if shared as f64 >= 0.3 * objects[a].len().min(objects[b].len()) as f64 {
                let (ra, rb) = (root(&mut parent, a), root(&mut parent, b));
                if ra != rb {
                    parent[rb.max(ra)] = rb.min(ra);
                }
            }
        }
    }
    let roots: Vec<usize> = (0..objects.len()).map(|i| root(&mut parent, i)).collect();
    // Mask voting across views: an object is what at least `min_object_views` views segmented
    // (a segmenter's blob, or a mislabelled patch, is one view's).
    let mut support: BTreeMap<usize, HashSet<usize>> = BTreeMap::new();
    for (view, map) in maps.iter().enumerate() {
        for id in map.values() {
            support
                .entry(roots[*id as usize - 1])
                .or_default()
                .insert(view);
        }
    }
    let needed = options.min_object_views.min(views.len()).max(1);
    let mut dense: BTreeMap<usize, u16> = BTreeMap::new();
    for &r in &roots {
        if support.get(&r).map_or(0, HashSet::len) < needed {
            continue;
        }
        let next = dense.len() as u16 + 1;
        dense.entry(r).or_insert(next);
    }
    let mut merged_votes: Vec<BTreeMap<String, usize>> = vec![BTreeMap::new(); dense.len()];
    for (i, v) in votes.into_iter().enumerate() {
        let Some(&to) = dense.get(&roots[i]) else {
            continue;
        };
        for (name, n) in v {
            *merged_votes[to as usize - 1].entry(name).or_default() += n;
        }
    }
    let votes = merged_votes;
    for map in &mut maps {
        map.retain(|_, id| dense.contains_key(&roots[*id as usize - 1]));
        for id in map.values_mut() {
            *id = dense[&roots[*id as usize - 1]];
        }
    }
    let labels = views
        .par_iter()
        .zip(&maps)
        .zip(&parts)
        .map(|((v, map), part)| match v.mask {
            Some(mask) => {
                let w = v.depth.width();
                mask.data()
                    .iter()
                    .enumerate()
                    .map(|(i, l)| {
                        let Some(&id) = map.get(l) else {
                            return 0;
                        };
                        let (x, y) = (i as u32 % w, i as u32 / w);
                        // A pixel whose point is outside its segment's main part is not the
                        // object's (pixels without depth keep the label: nothing uses them).
                        let inside = v.depth.depth(x, y).is_none_or(|d| {
                            let p = v
                                .camera
                                .unproject_world(&Point2::new(x as f64, y as f64), d as f64);
                            part.get(l).is_none_or(|main| near_voxel(main, &coarse(&p)))
                        });
                        if inside { id } else { 0 }
                    })
                    .collect()
            }
            None => vec![0; (v.depth.width() * v.depth.height()) as usize],
        })
        .collect();
    let names = votes
        .iter()
        .enumerate()
        .map(|(i, v)| {
            v.iter()
                .max_by_key(|(name, n)| (**n, std::cmp::Reverse((*name).clone())))
                .map_or_else(|| format!("object_{}", i + 1), |(n, _)| n.clone())
        })
        .collect();
    (labels, names)
}

/// Objects without masks: points above the table (not the robot's, inside the table's outline)
/// on a voxel grid, connected within two voxels; each pixel then takes the cluster of its voxel.
pub(super) fn segment_by_clustering(
    views: &[View],
    points: &[ViewPoints],
    table: &Table,
    robot: Option<&RobotPostures>,
    options: &BuildOptions,
) -> (Labels, Vec<String>) {
    let vox = options.cluster_voxel;
    let key = |p: &Point3<f64>| [0, 1, 2].map(|a| (p[a] / vox).floor() as i32);
    let above = |p: &Point3<f64>| {
        let h = table.height(p);
        h >= options.min_object_height && h < 0.5 && table.contains(p, 0.01)
    };
    let mut cells: BTreeMap<[i32; 3], usize> = BTreeMap::new();
    for vp in points {
        for (p, robot) in vp.points.iter().zip(&vp.robot) {
            if !*robot && above(p) {
                *cells.entry(key(p)).or_default() += 1;
            }
        }
    }
    // Connected components over the occupied voxels (BTreeMap order: deterministic).
    let mut cluster_of: HashMap<[i32; 3], usize> = HashMap::new();
    let mut clusters: Vec<Vec<[i32; 3]>> = Vec::new();
    for &start in cells.keys() {
        if cluster_of.contains_key(&start) {
            continue;
        }
        let id = clusters.len();
        let mut members = vec![start];
        cluster_of.insert(start, id);
        let mut i = 0;
        while i < members.len() {
            let c = members[i];
            i += 1;
            for dx in -2..=2 {
                for dy in -2..=2 {
                    for dz in -2..=2 {
                        let n = [c[0] + dx, c[1] + dy, c[2] + dz];
                        if cells.contains_key(&n) && !cluster_of.contains_key(&n) {
                            cluster_of.insert(n, id);
                            members.push(n);
                        }
                    }
                }
            }
        }
        clusters.push(members);
    }
    // Keep the large clusters, named by position (x, then y) so names are stable.
    let mut kept: Vec<(usize, [f64; 3])> = clusters
        .iter()
        .enumerate()
        .filter(|(_, m)| m.len() >= options.min_cluster_voxels)
        .map(|(i, m)| {
            let n = m.len() as f64;
            let c = m.iter().fold([0.0; 3], |s, k| {
                [s[0] + k[0] as f64, s[1] + k[1] as f64, s[2] + k[2] as f64]
            });
            (i, c.map(|v| v / n * vox))
        })
        .collect();
    kept.sort_by(|a, b| a.1[0].total_cmp(&b.1[0]).then(a.1[1].total_cmp(&b.1[1])));
    let label_of: HashMap<usize, u16> = kept
        .iter()
        .enumerate()
        .map(|(k, (i, _))| (*i, k as u16 + 1))
        .collect();
    let labels = views
        .par_iter()
        .enumerate()
        .map(|(i, v)| {
            let geometry = robot.map(|r| r.at(i));
            let (w, h) = (v.depth.width(), v.depth.height());
            let mut out = vec![0u16; (w * h) as usize];
            for y in 0..h {
                for x in 0..w {
                    let Some(d) = v.depth.depth(x, y) else {
                        continue;
                    };
                    let p = v
                        .camera
                        .unproject_world(&Point2::new(x as f64, y as f64), d as f64);
                    if table.height(&p) < options.min_object_height * 0.5 {
                        continue;
                    }
                    if geometry.is_some_and(|g| g.nearest(&p, options.robot_margin).is_some()) {
                        continue;
                    }
                    let k = key(&p);
                    let found = cluster_of.get(&k).or_else(|| {
                        (-1..=1)
                            .flat_map(|dx| {
                                (-1..=1).flat_map(move |dy| (-1..=1).map(move |dz| [dx, dy, dz]))
                            })
                            .find_map(|o| cluster_of.get(&[k[0] + o[0], k[1] + o[1], k[2] + o[2]]))
                    });
                    if let Some(l) = found.and_then(|c| label_of.get(c)) {
                        out[(y * w + x) as usize] = *l;
                    }
                }
            }
            out
        })
        .collect();
    let names = (1..=kept.len()).map(|k| format!("object_{k}")).collect();
    (labels, names)
}

/// Whether `k` or one of its 26 neighbours is in `set`.
/// The largest 26-connected set of `voxels`.
fn largest_part(voxels: HashSet<[i32; 3]>) -> HashSet<[i32; 3]> {
    let mut seen: HashSet<[i32; 3]> = HashSet::new();
    let mut best: Vec<[i32; 3]> = Vec::new();
    let mut sorted: Vec<[i32; 3]> = voxels.iter().copied().collect();
    sorted.sort_unstable();
    for start in sorted {
        if !seen.insert(start) {
            continue;
        }
        let mut part = vec![start];
        let mut i = 0;
        while i < part.len() {
            let c = part[i];
            i += 1;
            for dx in -1..=1 {
                for dy in -1..=1 {
                    for dz in -1..=1 {
                        let n = [c[0] + dx, c[1] + dy, c[2] + dz];
                        if voxels.contains(&n) && seen.insert(n) {
                            part.push(n);
                        }
                    }
                }
            }
        }
        if part.len() > best.len() {
            best = part;
        }
    }
    best.into_iter().collect()
}

pub(super) fn near_voxel(set: &HashSet<[i32; 3]>, k: &[i32; 3]) -> bool {
    (-1..=1).any(|dx| {
        (-1..=1).any(|dy| (-1..=1).any(|dz| set.contains(&[k[0] + dx, k[1] + dy, k[2] + dz])))
    })
}

pub(super) fn unique_names(names: &mut [String]) {
    let mut seen: HashMap<String, usize> = HashMap::new();
    for n in names.iter_mut() {
        let c = seen.entry(n.clone()).or_default();
        *c += 1;
        if *c > 1 {
            *n = format!("{n}_{c}");
        }
    }
}
