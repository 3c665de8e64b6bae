//! Geometry from RGB-D: a truncated signed distance field (TSDF) fused from depth images over an
//! axis-aligned voxel grid, and its zero level set as a closed triangle mesh (marching cubes from
//! the `mcubes` crate, then welded and reduced to its largest connected piece).
//!
//! Conventions: world frame, metres. Inside the surface the field is negative, outside
//! positive, normalised by the truncation distance to −1…1. Voxels no view ever observed count
//! as inside (the object occludes them from every camera), and a cutting plane
//! (`n·x + d = 0`, `n` pointing to the kept side) intersects the solid with its upper half-space,
//! so that the unseen bottom of an object resting on a table is closed flat against the table.

use std::collections::HashMap;

use drema_core::camera::CameraFrame;
use drema_core::image::DepthImage;
use nalgebra::{Point2, Point3};
use rayon::prelude::*;

use crate::SplatError;

/// The largest grid the fusion accepts (voxels), to keep a bad bounding box from exhausting
/// memory: 256³.
pub const MAX_VOXELS: usize = 256 * 256 * 256;

/// A TSDF voxel grid. Voxel `(i, j, k)` has its centre at `origin + voxel · (i, j, k)`.
#[derive(Debug, Clone)]
pub struct TsdfGrid {
    origin: [f64; 3],
    voxel: f64,
    dims: [usize; 3],
    truncation: f64,
    /// Weighted mean of the normalised signed distance.
    sdf: Vec<f32>,
    weight: Vec<f32>,
}

/// What a depth pixel says about the solid being fused.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PixelClass {
    /// The pixel sees the solid's surface (its mask label).
    Surface,
    /// The pixel sees something else: space in front of that is free.
    Other,
    /// Ignore the pixel.
    Unknown,
}

impl TsdfGrid {
    /// A grid covering the box `min`…`max` (world, metres) with cubic voxels of `voxel` metres and
    /// truncation distance `truncation` metres.
    pub fn new(
        min: [f64; 3],
        max: [f64; 3],
        voxel: f64,
        truncation: f64,
    ) -> Result<Self, SplatError> {
        let bad = |problem: String| SplatError::Invalid {
            file: "TSDF grid".into(),
            problem,
        };
        if !(voxel.is_finite() && voxel > 0.0 && truncation.is_finite() && truncation > 0.0) {
            return Err(bad(format!(
                "voxel ({voxel}) and truncation ({truncation}) must be positive"
            )));
        }
        let mut dims = [0usize; 3];
        for a in 0..3 {
            let extent = max[a] - min[a];
            if !extent.is_finite() || extent <= 0.0 {
                return Err(bad(format!("empty or non-finite box on axis {a}")));
            }
            dims[a] = (extent / voxel).ceil() as usize + 1;
        }
        let n = dims[0].saturating_mul(dims[1]).saturating_mul(dims[2]);
        if n > MAX_VOXELS {
            return Err(bad(format!(
                "{}×{}×{} voxels exceed the limit of {MAX_VOXELS}; use a larger voxel",
                dims[0], dims[1], dims[2]
            )));
        }
        Ok(Self {
            origin: min,
            voxel,
            dims,
            truncation,
            sdf: vec![0.0; n],
            weight: vec![0.0; n],
        })
    }

    /// Number of voxels along x, y, z.
    pub fn dims(&self) -> [usize; 3] {
        self.dims
    }

    fn centre(&self, i: usize, j: usize, k: usize) -> Point3<f64> {
        Point3::new(
            self.origin[0] + self.voxel * i as f64,
            self.origin[1] + self.voxel * j as f64,
            self.origin[2] + self.voxel * k as f64,
        )
    }

    /// Fuses one depth image (metric z-depth, 0 or NaN = none) seen by `camera`
    /// (`T_world_camera`); `class(u, v)` says whether pixel (u, v) shows the solid. Each voxel
    /// takes the nearest pixel its centre projects to: a surface pixel contributes the signed
    /// distance along the optical axis (clamped to the truncation; voxels more than one
    /// truncation behind the surface are left alone, they are occluded), another pixel marks the
    /// voxel free if it lies in front of what that pixel sees.
    pub fn integrate(
        &mut self,
        camera: &CameraFrame,
        depth: &DepthImage,
        class: impl Fn(u32, u32) -> PixelClass + Sync,
    ) {
        let world_to_camera = camera.t_world_camera.inverse();
        let [nx, ny, _] = self.dims;
        let (w, h) = (depth.width(), depth.height());
        let trunc = self.truncation;
        let this = &*self;
        let updates: Vec<Vec<(usize, f32)>> = (0..self.dims[2])
            .into_par_iter()
            .map(|k| {
                let mut out = Vec::new();
                for j in 0..ny {
                    for i in 0..nx {
                        let p = world_to_camera * this.centre(i, j, k);
                        if p.z <= 1e-3 {
                            continue;
                        }
                        let Some(px) = camera.intrinsics.project(&p) else {
                            continue;
                        };
                        let (u, v) = (px.x.round(), px.y.round());
                        if u < 0.0 || v < 0.0 || u >= w as f64 || v >= h as f64 {
                            continue;
                        }
                        let (u, v) = (u as u32, v as u32);
                        let Some(d) = depth.depth(u, v) else {
                            continue;
                        };
                        let sdf = d as f64 - p.z;
                        if sdf < -trunc {
                            continue;
                        }
                        let value = match class(u, v) {
                            PixelClass::Surface => (sdf / trunc).min(1.0) as f32,
                            PixelClass::Other => 1.0,
                            PixelClass::Unknown => continue,
                        };
                        out.push((i + nx * (j + ny * k), value));
                    }
                }
                out
            })
            .collect();
        for (index, value) in updates.into_iter().flatten() {
            let w0 = self.weight[index];
            self.sdf[index] = (self.sdf[index] * w0 + value) / (w0 + 1.0);
            self.weight[index] = w0 + 1.0;
        }
    }

    /// Bounds what is unobserved: every voxel no view observed whose centre (world frame) is
    /// not `inside` counts as free space instead of solid. A few views leave an object's far
    /// side unobserved out to the grid's border; the caller says where the object can be (its
    /// observed footprint extruded to the table, say). A later [`integrate`](Self::integrate)
    /// overrides the mark.
    pub fn bound_unobserved(&mut self, inside: impl Fn(&Point3<f64>) -> bool + Sync) {
        let [nx, ny, _] = self.dims;
        let this = &*self;
        let outside: Vec<usize> = (0..self.weight.len())
            .into_par_iter()
            .filter(|&index| {
                let (i, j, k) = (index % nx, (index / nx) % ny, index / (nx * ny));
                this.weight[index] == 0.0 && !inside(&this.centre(i, j, k))
            })
            .collect();
        for index in outside {
            self.sdf[index] = 1.0;
            self.weight[index] = f32::MIN_POSITIVE;
        }
    }

    /// Whether a view observed the surface near `p` (world frame): one of the eight voxels
    /// around it has a fused signed distance inside the truncation band (not a free-space mark,
    /// not unobserved, not bounded by [`bound_unobserved`](Self::bound_unobserved)).
    pub fn observed_near(&self, p: &Point3<f64>) -> bool {
        let g: [f64; 3] = std::array::from_fn(|a| (p[a] - self.origin[a]) / self.voxel);
        (0..8).any(|corner| {
            let idx: Option<[usize; 3]> = (0..3)
                .map(|a| {
                    let c = g[a].floor() as i64 + ((corner >> a) & 1) as i64;
                    (c >= 0 && (c as usize) < self.dims[a]).then_some(c as usize)
                })
                .collect::<Option<Vec<usize>>>()
                .map(|v| [v[0], v[1], v[2]]);
            idx.is_some_and(|[i, j, k]| {
                let index = i + self.dims[0] * (j + self.dims[1] * k);
                self.weight[index] >= 1.0 && self.sdf[index] < 0.99
            })
        })
    }

    /// Fraction of voxels some view observed.
    pub fn observed_fraction(&self) -> f64 {
        self.weight.iter().filter(|&&w| w > 0.0).count() as f64 / self.weight.len().max(1) as f64
    }

    /// The closed surface: the field (unobserved voxels inside, the grid's border outside)
    /// intersected with the half-space above `plane` (`[nx, ny, nz, d]`, `n·x + d ≥ 0` kept,
    /// `n` unit) when one is given; welded, outward-facing, largest connected piece only.
    /// Empty when nothing is inside.
    pub fn mesh(&self, plane: Option<[f64; 4]>) -> Mesh {
        let [nx, ny, nz] = self.dims;
        let mut values = vec![1.0f32; nx * ny * nz];
        for k in 0..nz {
            for j in 0..ny {
                for i in 0..nx {
                    let index = i + nx * (j + ny * k);
                    let border =
                        i == 0 || j == 0 || k == 0 || i + 1 == nx || j + 1 == ny || k + 1 == nz;
                    if border {
                        continue;
                    }
                    let mut v = if self.weight[index] > 0.0 {
                        self.sdf[index]
                    } else {
                        -1.0
                    };
                    if let Some([a, b, c, d]) = plane {
                        let p = self.centre(i, j, k);
                        let above = a * p.x + b * p.y + c * p.z + d;
                        v = v.max((-above / self.truncation).clamp(-1.0, 1.0) as f32);
                    }
                    values[index] = v;
                }
            }
        }
        if values.iter().all(|&v| v >= 0.0) {
            return Mesh::default();
        }
        let origin = lin_alg_vec(self.origin);
        let Ok(mc) = mcubes::MarchingCubes::new(
            (nx, ny, nz),
            (self.voxel as f32, self.voxel as f32, self.voxel as f32),
            (1.0, 1.0, 1.0),
            origin,
            values,
            0.0,
        ) else {
            return Mesh::default();
        };
        let soup = mc.generate(mcubes::MeshSide::OutsideOnly);
        let mut mesh = self.weld(&soup);
        mesh.keep_largest_component();
        if mesh.signed_volume() < 0.0 {
            for t in &mut mesh.triangles {
                t.swap(1, 2);
            }
        }
        mesh
    }

    /// One vertex per grid edge: a marching-cubes vertex lies on the edge between two voxel
    /// centres, so it is keyed by that edge (axis and lower corner), not by its float position.
    fn weld(&self, soup: &mcubes::Mesh) -> Mesh {
        let mut index: HashMap<(u8, [i64; 3]), u32> = HashMap::new();
        let mut mesh = Mesh::default();
        let mut ids = Vec::with_capacity(soup.vertices.len());
        for v in &soup.vertices {
            let p = [v.posit.x as f64, v.posit.y as f64, v.posit.z as f64];
            let g: [f64; 3] = std::array::from_fn(|a| (p[a] - self.origin[a]) / self.voxel);
            let off: [f64; 3] = std::array::from_fn(|a| (g[a] - g[a].round()).abs());
            let axis = (0..3)
                .max_by(|&a, &b| off[a].total_cmp(&off[b]))
                .unwrap_or(0);
            let corner: [i64; 3] = std::array::from_fn(|a| {
                if a == axis {
                    g[a].floor() as i64
                } else {
                    g[a].round() as i64
                }
            });
            let id = *index.entry((axis as u8, corner)).or_insert_with(|| {
                mesh.vertices.push(p);
                (mesh.vertices.len() - 1) as u32
            });
            ids.push(id);
        }
        for tri in soup.indices.chunks_exact(3) {
            let t = [ids[tri[0]], ids[tri[1]], ids[tri[2]]];
            if t[0] != t[1] && t[1] != t[2] && t[0] != t[2] {
                mesh.triangles.push(t);
            }
        }
        mesh
    }
}

fn lin_alg_vec(p: [f64; 3]) -> lin_alg::f32::Vec3 {
    lin_alg::f32::Vec3::new(p[0] as f32, p[1] as f32, p[2] as f32)
}

/// A triangle mesh, metres, in whatever frame its producer says.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Mesh {
    /// Vertex positions.
    pub vertices: Vec<[f64; 3]>,
    /// Counter-clockwise (outward) triangles as vertex indices.
    pub triangles: Vec<[u32; 3]>,
}

impl Mesh {
    /// Signed volume, m³ (positive for a closed outward-facing mesh).
    pub fn signed_volume(&self) -> f64 {
        self.triangles
            .iter()
            .map(|t| {
                let [a, b, c] = t.map(|i| Point3::from(self.vertices[i as usize]).coords);
                a.dot(&b.cross(&c)) / 6.0
            })
            .sum()
    }

    /// The centroid of the enclosed solid (divergence theorem), metres; the vertex mean for a
    /// mesh that encloses no volume.
    pub fn volume_centroid(&self) -> [f64; 3] {
        let mut sum = nalgebra::Vector3::zeros();
        let mut volume = 0.0;
        for t in &self.triangles {
            let [a, b, c] = t.map(|i| Point3::from(self.vertices[i as usize]).coords);
            let v = a.dot(&b.cross(&c)) / 6.0;
            volume += v;
            sum += (a + b + c) * (v / 4.0);
        }
        if volume.abs() > 1e-15 {
            let c = sum / volume;
            [c.x, c.y, c.z]
        } else {
            let n = self.vertices.len().max(1) as f64;
            let s = self.vertices.iter().fold([0.0; 3], |acc, v| {
                [acc[0] + v[0], acc[1] + v[1], acc[2] + v[2]]
            });
            s.map(|x| x / n)
        }
    }

    /// Total surface area, m².
    pub fn area(&self) -> f64 {
        self.triangles
            .iter()
            .map(|t| {
                let [a, b, c] = t.map(|i| Point3::from(self.vertices[i as usize]));
                (b - a).cross(&(c - a)).norm() / 2.0
            })
            .sum()
    }

    /// Whether every edge is shared by exactly two triangles (a closed 2-manifold surface).
    pub fn is_closed(&self) -> bool {
        let mut edges: HashMap<(u32, u32), i32> = HashMap::new();
        for t in &self.triangles {
            for e in 0..3 {
                let (a, b) = (t[e], t[(e + 1) % 3]);
                *edges.entry((a.min(b), a.max(b))).or_default() += 1;
            }
        }
        !edges.is_empty() && edges.values().all(|&n| n == 2)
    }

    /// `n` points spread over the surface by area (seeded, deterministic), metres.
    pub fn sample_surface(&self, n: usize, seed: u64) -> Vec<[f64; 3]> {
        let areas: Vec<f64> = self
            .triangles
            .iter()
            .map(|t| {
                let [a, b, c] = t.map(|i| Point3::from(self.vertices[i as usize]));
                (b - a).cross(&(c - a)).norm() / 2.0
            })
            .collect();
        let total: f64 = areas.iter().sum();
        if total <= 0.0 || n == 0 {
            return Vec::new();
        }
        let mut state = seed ^ 0x9E37_79B9_7F4A_7C15;
        let mut next = move || {
            state = state
                .wrapping_mul(6_364_136_223_846_793_005)
                .wrapping_add(1_442_695_040_888_963_407);
            (state >> 11) as f64 / (1u64 << 53) as f64
        };
        let mut out = Vec::with_capacity(n);
        let mut acc = 0.0;
        let mut t = 0usize;
        for s in 0..n {
            // Stratified along the cumulative area: every triangle gets its share.
            let target = (s as f64 + next()) / n as f64 * total;
            while t + 1 < areas.len() && acc + areas[t] < target {
                acc += areas[t];
                t += 1;
            }
            let [a, b, c] = self.triangles[t].map(|i| Point3::from(self.vertices[i as usize]));
            let (mut r1, mut r2) = (next(), next());
            if r1 + r2 > 1.0 {
                r1 = 1.0 - r1;
                r2 = 1.0 - r2;
            }
            let p = a + (b - a) * r1 + (c - a) * r2;
            out.push([p.x, p.y, p.z]);
        }
        out
    }

    /// The mesh moved by `offset` (added to every vertex).
    pub fn translated(&self, offset: [f64; 3]) -> Mesh {
        Mesh {
            vertices: self
                .vertices
                .iter()
                .map(|v| [v[0] + offset[0], v[1] + offset[1], v[2] + offset[2]])
                .collect(),
            triangles: self.triangles.clone(),
        }
    }

    /// Drops every triangle not connected (through shared vertices) to the largest piece, and
    /// the vertices no triangle uses.
    pub fn keep_largest_component(&mut self) {
        if self.triangles.is_empty() {
            return;
        }
        let mut parent: Vec<u32> = (0..self.vertices.len() as u32).collect();
        fn find(parent: &mut [u32], mut x: u32) -> u32 {
            while parent[x as usize] != x {
                parent[x as usize] = parent[parent[x as usize] as usize];
                x = parent[x as usize];
            }
            x
        }
        for t in &self.triangles {
            let a = find(&mut parent, t[0]);
            for &v in &t[1..] {
                let b = find(&mut parent, v);
                if a != b {
                    parent[b as usize] = a;
                }
            }
        }
        let mut count: HashMap<u32, usize> = HashMap::new();
        for t in &self.triangles {
            *count.entry(find(&mut parent, t[0])).or_default() += 1;
        }
        let Some((&best, _)) = count
            .iter()
            .max_by_key(|&(root, n)| (*n, std::cmp::Reverse(*root)))
        else {
            return;
        };
        let mut remap = vec![u32::MAX; self.vertices.len()];
        let mut vertices = Vec::new();
        let mut triangles = Vec::new();
        for t in &self.triangles {
            if find(&mut parent, t[0]) != best {
                continue;
            }
            triangles.push(t.map(|v| {
                if remap[v as usize] == u32::MAX {
                    remap[v as usize] = vertices.len() as u32;
                    vertices.push(self.vertices[v as usize]);
                }
                remap[v as usize]
            }));
        }
        self.vertices = vertices;
        self.triangles = triangles;
    }

    /// Wavefront OBJ text (`v` and 1-based `f` lines), optionally split into named groups of
    /// triangles (`o` lines) by `groups` (start index of each group's triangles).
    pub fn to_obj(&self, header: &str) -> String {
        let mut s = String::new();
        for line in header.lines() {
            s.push_str("# ");
            s.push_str(line);
            s.push('\n');
        }
        for v in &self.vertices {
            s.push_str(&format!("v {:.6} {:.6} {:.6}\n", v[0], v[1], v[2]));
        }
        for t in &self.triangles {
            s.push_str(&format!("f {} {} {}\n", t[0] + 1, t[1] + 1, t[2] + 1));
        }
        s
    }

    /// Parses the `v` and `f` lines of a Wavefront OBJ (polygons are fanned into triangles;
    /// `f a/b/c` forms and negative indices are accepted), returning one mesh per `o`/`g` group
    /// (or one for the whole file when it has none). `source` names the file in errors.
    pub fn from_obj(source: &str, text: &str) -> Result<Vec<Mesh>, SplatError> {
        let bad = |line: usize, problem: String| SplatError::Invalid {
            file: source.to_string(),
            problem: format!("line {line}: {problem}"),
        };
        let mut vertices: Vec<[f64; 3]> = Vec::new();
        let mut groups: Vec<Vec<[u32; 3]>> = vec![Vec::new()];
        for (n, line) in text.lines().enumerate() {
            let mut words = line.split_whitespace();
            match words.next() {
                Some("v") => {
                    let xyz: Vec<f64> = words
                        .take(3)
                        .map(|w| w.parse::<f64>())
                        .collect::<Result<_, _>>()
                        .map_err(|e| bad(n + 1, format!("bad vertex: {e}")))?;
                    if xyz.len() != 3 || xyz.iter().any(|v| !v.is_finite()) {
                        return Err(bad(n + 1, "a vertex needs three finite numbers".into()));
                    }
                    vertices.push([xyz[0], xyz[1], xyz[2]]);
                }
                Some("f") => {
                    let mut ids = Vec::new();
                    for w in words {
                        let first = w.split('/').next().unwrap_or("");
                        let i: i64 = first
                            .parse()
                            .map_err(|e| bad(n + 1, format!("bad face index {w:?}: {e}")))?;
                        let i = if i < 0 {
                            vertices.len() as i64 + i
                        } else {
                            i - 1
                        };
                        if i < 0 || i as usize >= vertices.len() {
                            return Err(bad(n + 1, format!("face index {w} out of range")));
                        }
                        ids.push(i as u32);
                    }
                    if ids.len() < 3 {
                        return Err(bad(n + 1, "a face needs three vertices".into()));
                    }
                    let group = groups.last_mut().expect("one group");
                    for k in 1..ids.len() - 1 {
                        group.push([ids[0], ids[k], ids[k + 1]]);
                    }
                }
                Some("o") | Some("g") if !groups.last().expect("one group").is_empty() => {
                    groups.push(Vec::new());
                }
                _ => {}
            }
        }
        let meshes: Vec<Mesh> = groups
            .into_iter()
            .filter(|g| !g.is_empty())
            .map(|triangles| {
                let mut m = Mesh {
                    vertices: vertices.clone(),
                    triangles,
                };
                m.compact();
                m
            })
            .collect();
        if meshes.is_empty() {
            return Err(SplatError::Invalid {
                file: source.to_string(),
                problem: "no faces".into(),
            });
        }
        Ok(meshes)
    }

    /// Drops unused vertices, renumbering the triangles.
    fn compact(&mut self) {
        let mut remap = vec![u32::MAX; self.vertices.len()];
        let mut vertices = Vec::new();
        for t in &mut self.triangles {
            for v in t.iter_mut() {
                if remap[*v as usize] == u32::MAX {
                    remap[*v as usize] = vertices.len() as u32;
                    vertices.push(self.vertices[*v as usize]);
                }
                *v = remap[*v as usize];
            }
        }
        self.vertices = vertices;
    }
}

/// Pixel (u, v) → world point for z-depth `d` (a convenience over the camera model).
pub(crate) fn back_project(camera: &CameraFrame, u: u32, v: u32, d: f32) -> Point3<f64> {
    camera.unproject_world(&Point2::new(u as f64, v as f64), d as f64)
}

#[cfg(test)]
mod tests {
    use super::*;
    use drema_core::camera::PinholeIntrinsics;
    use drema_core::geometry::Pose;
    use nalgebra::{Isometry3, Rotation3, Translation3, UnitQuaternion, Vector3};

    fn look_at(eye: Point3<f64>, target: Point3<f64>) -> Pose {
        let forward = (target - eye).normalize();
        let right = forward.cross(&Vector3::z()).normalize();
        let down = forward.cross(&right);
        Isometry3::from_parts(
            Translation3::from(eye.coords),
            UnitQuaternion::from_rotation_matrix(&Rotation3::from_basis_unchecked(&[
                right, down, forward,
            ])),
        )
    }

    /// Ray-cast depth of a sphere (centre c, radius r) resting on the plane z = 0: (depth, is
    /// sphere) per pixel.
    fn sphere_view(camera: &CameraFrame, c: Point3<f64>, r: f64) -> (DepthImage, Vec<bool>) {
        let (w, h) = (camera.width, camera.height);
        let mut depth = DepthImage::zeros(w, h);
        let mut hit = vec![false; (w * h) as usize];
        let o = camera.t_world_camera.translation.vector;
        for v in 0..h {
            for u in 0..w {
                let pc = camera
                    .intrinsics
                    .unproject(&Point2::new(u as f64, v as f64), 1.0);
                let dir_c = pc.coords;
                let dir = camera.t_world_camera.rotation * dir_c;
                // Sphere.
                let oc = o - c.coords;
                let b = oc.dot(&dir);
                let a = dir.dot(&dir);
                let disc = b * b - a * (oc.dot(&oc) - r * r);
                let mut t = f64::INFINITY;
                let mut is_sphere = false;
                if disc >= 0.0 {
                    let ts = (-b - disc.sqrt()) / a;
                    if ts > 0.0 {
                        t = ts;
                        is_sphere = true;
                    }
                }
                // Ground plane.
                if dir.z < 0.0 {
                    let tp = -o.z / dir.z;
                    if tp < t {
                        t = tp;
                        is_sphere = false;
                    }
                }
                if t.is_finite() {
                    // dir has unit z in the camera frame, so t is the z-depth.
                    depth.pixel_mut(u, v).expect("in bounds")[0] = t as f32;
                    hit[(v * w + u) as usize] = is_sphere;
                }
            }
        }
        (depth, hit)
    }

    #[test]
    fn a_sphere_on_a_plane_fuses_into_a_closed_mesh_of_the_right_size() {
        let (c, r) = (Point3::new(0.0, 0.0, 0.03), 0.03);
        let mut grid =
            TsdfGrid::new([-0.05, -0.05, -0.01], [0.05, 0.05, 0.08], 0.002, 0.006).expect("grid");
        for i in 0..24 {
            let a = i as f64 / 24.0 * std::f64::consts::TAU;
            let eye = Point3::new(0.4 * a.cos(), 0.4 * a.sin(), 0.15 + 0.2 * (i % 3) as f64);
            let camera = CameraFrame {
                name: "c".into(),
                t_world_camera: look_at(eye, c),
                intrinsics: PinholeIntrinsics::from_vertical_fov(0.5, 160, 120),
                width: 160,
                height: 120,
            };
            let (depth, hit) = sphere_view(&camera, c, r);
            grid.integrate(&camera, &depth, |u, v| {
                if hit[(v * 160 + u) as usize] {
                    PixelClass::Surface
                } else {
                    PixelClass::Other
                }
            });
        }
        let mesh = grid.mesh(Some([0.0, 0.0, 1.0, 0.0]));
        assert!(mesh.is_closed(), "the mesh has holes");
        // The sphere touches the plane at one point: the solid is the sphere (closed below by
        // the plane only where the unseen region under it is).
        let v = mesh.signed_volume();
        let truth = 4.0 / 3.0 * std::f64::consts::PI * r.powi(3);
        assert!(
            (v - truth).abs() / truth < 0.15,
            "volume {v} vs {truth} (the unseen wedge under the sphere adds a little)"
        );
        let centroid = mesh.volume_centroid();
        assert!(
            (centroid[0]).abs() < 1e-3 && centroid[1].abs() < 1e-3,
            "{centroid:?}"
        );
        // Every vertex lies near the sphere or on the plane z = 0.
        let worst = mesh
            .vertices
            .iter()
            .map(|p| {
                let ds = ((Point3::from(*p) - c).norm() - r).abs();
                ds.min(p[2].abs())
            })
            .fold(0.0, f64::max);
        assert!(worst < 0.003, "a vertex is {worst} m off the surface");
    }

    #[test]
    fn obj_text_round_trips_and_bad_obj_is_refused() {
        let mesh = Mesh {
            vertices: vec![
                [0.0, 0.0, 0.0],
                [1.0, 0.0, 0.0],
                [0.0, 1.0, 0.0],
                [0.0, 0.0, 1.0],
            ],
            triangles: vec![[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]],
        };
        assert!(mesh.is_closed());
        assert!((mesh.signed_volume() - 1.0 / 6.0).abs() < 1e-12);
        let back = Mesh::from_obj("t.obj", &mesh.to_obj("tetrahedron")).expect("parses");
        assert_eq!(back.len(), 1);
        assert_eq!(back[0].triangles.len(), 4);
        assert!(back[0].is_closed());
        assert!((back[0].signed_volume() - mesh.signed_volume()).abs() < 1e-9);
        let err = Mesh::from_obj("bad.obj", "v 0 0 0\nf 1 2 3\n").expect_err("index past end");
        assert!(err.to_string().contains("bad.obj: line 2"), "{err}");
    }

    #[test]
    fn an_oversized_grid_is_refused() {
        let err = TsdfGrid::new([0.0; 3], [10.0; 3], 0.001, 0.003).expect_err("too big");
        assert!(err.to_string().contains("exceed"), "{err}");
    }
}
