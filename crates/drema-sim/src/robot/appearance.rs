//! The robot's appearance: Gaussians bound to its links. Where the scan saw a link they come
//! from the scan; everywhere else from the URDF's visual geometry — primitives and meshes
//! (OBJ, STL, COLLADA) sampled on their surface and coloured by the mesh's diffuse texture,
//! its material or the URDF's `<material>`. [`RobotAppearance`] is the reusable asset
//! (`drema-cli robot` writes one, `build --robot-splats` reads it): a 3DGS PLY in link frames
//! whose `label` is the link index and whose header comments name the links.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use drema_splat::cloud::GaussianCloud;
use drema_splat::ply::{ply_comments, write_ply_with_comments};
use drema_splat::recon::{SurfelFusion, SurfelOptions};
use drema_splat::sh::SH_C0;
use kiddo::{ImmutableKdTree, SquaredEuclidean};
use nalgebra::{Isometry3, Point3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rapier3d_urdf::urdf_rs;

use super::chain::{RobotModel, urdf_pose};
use crate::SimError;
use crate::world::{LinkCoverage, append, subset};

/// Colour of visual geometry that names no material, RGB 0–1.
pub const DEFAULT_ROBOT_COLOR: [f64; 3] = [0.7, 0.7, 0.7];

/// One point on a link's visual surface, link frame.
#[derive(Debug, Clone, Copy)]
pub struct SurfaceSample {
    /// Position, link frame, metres.
    pub position: Point3<f64>,
    /// Outward unit normal, link frame.
    pub normal: Vector3<f64>,
    /// Colour from the texture, material or URDF colour, RGB 0–1 (unlit).
    pub color: [f64; 3],
}

/// A link's visual surface as samples about `spacing` apart.
#[derive(Debug, Clone)]
pub struct LinkSurface {
    /// URDF link name.
    pub link: String,
    /// The samples, link frame.
    pub samples: Vec<SurfaceSample>,
    /// Total visual surface area, m².
    pub area: f64,
    /// Spacing the samples were drawn at, metres (also the fusion voxel of Gaussians made
    /// from them).
    pub spacing: f64,
}

/// A triangle of visual geometry in the link frame with how to colour it.
struct Triangle {
    v: [Point3<f64>; 3],
    uv: Option<[[f64; 2]; 3]>,
    texture: Option<usize>,
    color: [f64; 3],
}

/// Decoded textures by path (RGB 0–1, row-major, top-left origin).
#[derive(Default)]
struct Textures {
    index: HashMap<PathBuf, Option<usize>>,
    images: Vec<(u32, u32, Vec<[f64; 3]>)>,
}

impl Textures {
    fn get(&mut self, path: &Path) -> Option<usize> {
        if let Some(i) = self.index.get(path) {
            return *i;
        }
        let loaded = image::open(path).ok().map(|img| {
            let rgb = img.to_rgb8();
            let (w, h) = rgb.dimensions();
            let px = rgb
                .pixels()
                .map(|p| p.0.map(|c| c as f64 / 255.0))
                .collect();
            (w, h, px)
        });
        let i = loaded.map(|t| {
            self.images.push(t);
            self.images.len() - 1
        });
        self.index.insert(path.to_path_buf(), i);
        i
    }

    /// Nearest texel at texture coordinates `uv` (OBJ convention: v up, wrapping).
    fn sample(&self, i: usize, uv: [f64; 2]) -> [f64; 3] {
        let (w, h, px) = &self.images[i];
        let u = uv[0].rem_euclid(1.0);
        let v = 1.0 - uv[1].rem_euclid(1.0);
        let x = ((u * *w as f64) as u32).min(w - 1);
        let y = ((v * *h as f64) as u32).min(h - 1);
        px[(y * w + x) as usize]
    }
}

/// The URDF colour of a visual's material (inline `<color>` or a named global material).
fn urdf_color(robot: &urdf_rs::Robot, material: &Option<urdf_rs::Material>) -> Option<[f64; 3]> {
    let m = material.as_ref()?;
    m.color
        .as_ref()
        .map(|c| c.rgba.0)
        .or_else(|| {
            robot
                .materials
                .iter()
                .find(|g| g.name == m.name)
                .and_then(|g| g.color.as_ref().map(|c| c.rgba.0))
        })
        .map(|c| [c[0], c[1], c[2]])
}

/// Triangles of a primitive in its own frame (z the axis of cylinders and capsules).
fn primitive_triangles(geometry: &urdf_rs::Geometry) -> Vec<[Point3<f64>; 3]> {
    const SEG: usize = 24;
    let ring = |r: f64, z: f64| -> Vec<Point3<f64>> {
        (0..SEG)
            .map(|i| {
                let a = std::f64::consts::TAU * i as f64 / SEG as f64;
                Point3::new(r * a.cos(), r * a.sin(), z)
            })
            .collect()
    };
    // Bands between consecutive rings (and caps to a pole where a ring has radius 0).
    let bands = |rings: &[Vec<Point3<f64>>]| -> Vec<[Point3<f64>; 3]> {
        let mut out = Vec::new();
        for w in rings.windows(2) {
            for i in 0..SEG {
                let j = (i + 1) % SEG;
                out.push([w[0][i], w[1][i], w[1][j]]);
                out.push([w[0][i], w[1][j], w[0][j]]);
            }
        }
        out
    };
    match geometry {
        urdf_rs::Geometry::Box { size } => {
            let h = [size[0] / 2.0, size[1] / 2.0, size[2] / 2.0];
            let mut out = Vec::new();
            for axis in 0..3 {
                let (a, b) = ((axis + 1) % 3, (axis + 2) % 3);
                for sign in [-1.0, 1.0] {
                    let corner = |sa: f64, sb: f64| {
                        let mut p = [0.0; 3];
                        p[axis] = sign * h[axis];
                        p[a] = sa * h[a];
                        p[b] = sb * h[b];
                        Point3::from(p)
                    };
                    out.push([corner(-1.0, -1.0), corner(1.0, -1.0), corner(1.0, 1.0)]);
                    out.push([corner(-1.0, -1.0), corner(1.0, 1.0), corner(-1.0, 1.0)]);
                }
            }
            out
        }
        urdf_rs::Geometry::Cylinder { radius, length } => {
            let hh = length / 2.0;
            bands(&[
                ring(0.0, -hh),
                ring(*radius, -hh),
                ring(*radius, hh),
                ring(0.0, hh),
            ])
        }
        urdf_rs::Geometry::Capsule { radius, length } => {
            let hh = length / 2.0;
            let mut rings = Vec::new();
            for k in 0..=8 {
                let t = -std::f64::consts::FRAC_PI_2 + std::f64::consts::FRAC_PI_2 * k as f64 / 8.0;
                rings.push(ring(radius * t.cos(), -hh + radius * t.sin()));
            }
            for k in 0..=8 {
                let t = std::f64::consts::FRAC_PI_2 * k as f64 / 8.0;
                rings.push(ring(radius * t.cos(), hh + radius * t.sin()));
            }
            bands(&rings)
        }
        urdf_rs::Geometry::Sphere { radius } => {
            let rings: Vec<_> = (0..=16)
                .map(|k| {
                    let t = -std::f64::consts::FRAC_PI_2 + std::f64::consts::PI * k as f64 / 16.0;
                    ring(radius * t.cos(), radius * t.sin())
                })
                .collect();
            bands(&rings)
        }
        urdf_rs::Geometry::Mesh { .. } => Vec::new(),
    }
}

/// The geometry a link is drawn with: its visuals, or its collision geometry where it has none.
fn link_visuals<'a>(
    robot: &'a urdf_rs::Robot,
    link: &'a urdf_rs::Link,
) -> Vec<(&'a urdf_rs::Pose, &'a urdf_rs::Geometry, Option<[f64; 3]>)> {
    if link.visual.is_empty() {
        link.collision
            .iter()
            .map(|c| (&c.origin, &c.geometry, None))
            .collect()
    } else {
        link.visual
            .iter()
            .map(|v| (&v.origin, &v.geometry, urdf_color(robot, &v.material)))
            .collect()
    }
}

/// The triangles of `visuals` (a link's geometry), link frame.
fn link_triangles(
    robot: &urdf_rs::Robot,
    link: &urdf_rs::Link,
    visuals: Vec<(&urdf_rs::Pose, &urdf_rs::Geometry, Option<[f64; 3]>)>,
    textures: &mut Textures,
) -> Result<Vec<Triangle>, SimError> {
    let mut out = Vec::new();
    for (origin, geometry, color) in visuals {
        let origin: Isometry3<f64> = urdf_pose(origin);
        let urdf_rgb = color.unwrap_or(DEFAULT_ROBOT_COLOR);
        if let urdf_rs::Geometry::Mesh { filename, scale } = geometry {
            let scale = scale.map(|s| s.0).unwrap_or([1.0; 3]);
            let scene =
                mesh_loader::Loader::default()
                    .load(filename)
                    .map_err(|e| SimError::Urdf {
                        file: robot.name.clone(),
                        problem: format!("link {}: visual mesh {filename}: {e}", link.name),
                    })?;
            for (k, mesh) in scene.meshes.iter().enumerate() {
                let material = scene.materials.get(k);
                let texture = material
                    .and_then(|m| m.texture.diffuse.as_ref())
                    .and_then(|p| textures.get(p));
                let mesh_rgb = material
                    .and_then(|m| m.color.diffuse)
                    .map(|c| [c[0] as f64, c[1] as f64, c[2] as f64]);
                // A texture is modulated by the URDF colour (as PyBullet draws it); without
                // one, the URDF's colour wins over the mesh's own material, then the mesh's.
                let rgb = match (texture, color, mesh_rgb) {
                    (Some(_), Some(c), _) => c,
                    (Some(_), None, _) => [1.0; 3],
                    (None, Some(c), _) => c,
                    (None, None, Some(m)) => m,
                    (None, None, None) => DEFAULT_ROBOT_COLOR,
                };
                let uvs = &mesh.texcoords[0];
                let vertex = |i: u32| {
                    let v = mesh.vertices[i as usize];
                    origin
                        * Point3::new(
                            v[0] as f64 * scale[0],
                            v[1] as f64 * scale[1],
                            v[2] as f64 * scale[2],
                        )
                };
                for face in &mesh.faces {
                    let uv = (texture.is_some() && uvs.len() == mesh.vertices.len()).then(|| {
                        face.map(|i| {
                            let t = uvs[i as usize];
                            [t[0] as f64, t[1] as f64]
                        })
                    });
                    out.push(Triangle {
                        v: face.map(vertex),
                        uv,
                        texture: texture.filter(|_| uv.is_some()),
                        color: rgb,
                    });
                }
            }
        } else {
            for v in primitive_triangles(geometry) {
                out.push(Triangle {
                    v: v.map(|p| origin * p),
                    uv: None,
                    texture: None,
                    color: urdf_rgb,
                });
            }
        }
    }
    Ok(out)
}

/// One colour's triangles of a link's visual geometry: `(link, RGB 0–1, triangles in the link
/// frame)`.
pub type LinkVisualMesh = (String, [f64; 3], Vec<[Point3<f64>; 3]>);

/// Every link's visual geometry as triangles in its link frame, grouped by colour (RGB 0–1;
/// a textured triangle gets its texture's colour at its centroid): `(link, colour,
/// triangles)`, links in URDF order. Links without geometry are left out.
pub fn link_visual_meshes(model: &RobotModel) -> Result<Vec<LinkVisualMesh>, SimError> {
    let mut textures = Textures::default();
    let mut out: Vec<LinkVisualMesh> = Vec::new();
    for link in &model.urdf.links {
        let visuals = link_visuals(&model.urdf, link);
        for t in link_triangles(&model.urdf, link, visuals, &mut textures)? {
            let color = match (t.texture, t.uv) {
                (Some(i), Some(uv)) => {
                    let c = [0, 1].map(|k| (uv[0][k] + uv[1][k] + uv[2][k]) / 3.0);
                    let s = textures.sample(i, c);
                    [0, 1, 2].map(|k| s[k] * t.color[k])
                }
                _ => t.color,
            };
            // Quantised so that a textured link becomes a few groups, not one per triangle.
            let key = color.map(|c| (c * 15.0).round() / 15.0);
            match out
                .iter_mut()
                .find(|(l, c, _)| *l == link.name && *c == key)
            {
                Some((_, _, tris)) => tris.push(t.v),
                None => out.push((link.name.clone(), key, vec![t.v])),
            }
        }
    }
    Ok(out)
}

/// Every link's visual surface, sampled area-uniformly with about one sample per
/// `spacing`² (metres), seeded. Links without geometry get no samples.
pub fn link_surfaces(
    model: &RobotModel,
    spacing: f64,
    seed: u64,
) -> Result<Vec<LinkSurface>, SimError> {
    link_surfaces_spaced(model, |_| spacing, seed)
}

/// [`link_surfaces`] with each link's spacing (metres) given by `spacing_of(link name)`.
pub fn link_surfaces_spaced(
    model: &RobotModel,
    spacing_of: impl Fn(&str) -> f64,
    seed: u64,
) -> Result<Vec<LinkSurface>, SimError> {
    let mut textures = Textures::default();
    let mut out = Vec::new();
    for (k, link) in model.urdf.links.iter().enumerate() {
        let spacing = spacing_of(&link.name);
        let visuals = link_visuals(&model.urdf, link);
        let tris = link_triangles(&model.urdf, link, visuals, &mut textures)?;
        let areas: Vec<f64> = tris
            .iter()
            .map(|t| 0.5 * (t.v[1] - t.v[0]).cross(&(t.v[2] - t.v[0])).norm())
            .collect();
        let area: f64 = areas.iter().sum();
        let n = (area / (spacing * spacing)).ceil() as usize;
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ (k as u64).wrapping_mul(0x9E37_79B9));
        let mut cumulative = Vec::with_capacity(areas.len());
        let mut acc = 0.0;
        for a in &areas {
            acc += a;
            cumulative.push(acc);
        }
        let mut samples = Vec::with_capacity(n);
        for _ in 0..n {
            if area <= 0.0 {
                break;
            }
            let r = rng.random::<f64>() * area;
            let i = cumulative.partition_point(|&c| c < r).min(tris.len() - 1);
            let t = &tris[i];
            let (mut a, mut b) = (rng.random::<f64>(), rng.random::<f64>());
            if a + b > 1.0 {
                (a, b) = (1.0 - a, 1.0 - b);
            }
            let c = 1.0 - a - b;
            let p = Point3::from(t.v[0].coords * c + t.v[1].coords * a + t.v[2].coords * b);
            let normal = (t.v[1] - t.v[0])
                .cross(&(t.v[2] - t.v[0]))
                .try_normalize(1e-18)
                .unwrap_or_else(Vector3::z);
            let color = match (t.texture, t.uv) {
                (Some(tex), Some(uv)) => {
                    let st = [0, 1].map(|d| uv[0][d] * c + uv[1][d] * a + uv[2][d] * b);
                    let texel = textures.sample(tex, st);
                    [0, 1, 2].map(|j| texel[j] * t.color[j])
                }
                _ => t.color,
            };
            samples.push(SurfaceSample {
                position: p,
                normal,
                color,
            });
        }
        out.push(LinkSurface {
            link: link.name.clone(),
            samples,
            area,
            spacing,
        });
    }
    Ok(out)
}

/// [`link_surfaces`] of a URDF file on its own (no TCP, no gripper asked for): what drema
/// would draw of that robot, for tools and for checks against other renderers.
pub fn urdf_link_surfaces(
    path: &Path,
    resolver: &super::PackageResolver,
    spacing: f64,
    seed: u64,
) -> Result<Vec<LinkSurface>, SimError> {
    let file = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|e| SimError::Urdf {
        file: file.clone(),
        problem: e.to_string(),
    })?;
    let robot = urdf_rs::read_from_string(&text).map_err(|e| SimError::Urdf {
        file: file.clone(),
        problem: e.to_string(),
    })?;
    let root = robot
        .links
        .iter()
        .find(|l| !robot.joints.iter().any(|j| j.child.link == l.name))
        .map(|l| l.name.clone())
        .ok_or_else(|| SimError::Urdf {
            file: file.clone(),
            problem: "no root link".into(),
        })?;
    let description = super::RobotDescription::without_gripper(&root);
    let model = RobotModel::from_urdf_file(path, resolver, Some(description))?;
    link_surfaces(&model, spacing, seed)
}

/// A link's name and points on its geometry, link frame.
pub(crate) type LinkPoints = (String, Vec<Point3<f64>>);

/// Points on every mesh geometry (visual and collision) of every link, about `spacing` apart,
/// link frame, with the link's name: what primitive distance tests cannot cover when telling
/// robot pixels from the scene's.
pub(crate) fn mesh_surface_points(
    model: &RobotModel,
    spacing: f64,
) -> Result<Vec<LinkPoints>, SimError> {
    let mut textures = Textures::default();
    let mut out = Vec::new();
    for link in &model.urdf.links {
        let meshes: Vec<_> = link
            .visual
            .iter()
            .map(|v| (&v.origin, &v.geometry, None))
            .chain(
                link.collision
                    .iter()
                    .map(|c| (&c.origin, &c.geometry, None)),
            )
            .filter(|(_, g, _)| matches!(g, urdf_rs::Geometry::Mesh { .. }))
            .collect();
        if meshes.is_empty() {
            continue;
        }
        let tris = link_triangles(&model.urdf, link, meshes, &mut textures)?;
        let mut points = Vec::new();
        for t in &tris {
            // Enough barycentric grid points that no spot of the triangle is farther than
            // about `spacing` from one.
            let longest = (0..3)
                .map(|i| (t.v[(i + 1) % 3] - t.v[i]).norm())
                .fold(0.0, f64::max);
            let n = (longest / spacing).ceil().max(1.0) as usize;
            for i in 0..=n {
                for j in 0..=n - i {
                    let (a, b) = (i as f64 / n as f64, j as f64 / n as f64);
                    points.push(Point3::from(
                        t.v[0].coords * (1.0 - a - b) + t.v[1].coords * a + t.v[2].coords * b,
                    ));
                }
            }
        }
        out.push((link.name.clone(), points));
    }
    Ok(out)
}

/// How unseen parts of the robot are completed.
#[derive(Debug, Clone, Copy)]
pub struct CompletionOptions {
    /// Fusion voxel of URDF Gaussians for surfaces that do not say their spacing, metres
    /// (0.004).
    pub voxel: f64,
    /// A surface sample with a seen Gaussian closer than this is seen, metres (0.008).
    pub cover_radius: f64,
    /// Fewest seen Gaussians for a link's own median colour to fill it (30).
    pub min_seen_for_color: usize,
    /// Seed of the surface sampling.
    pub seed: u64,
}

impl Default for CompletionOptions {
    fn default() -> Self {
        Self {
            voxel: 0.004,
            cover_radius: 0.008,
            min_seen_for_color: 30,
            seed: 0,
        }
    }
}

/// Colour of Gaussian `i` from its DC coefficient, RGB 0–1.
fn dc_color(cloud: &GaussianCloud, i: usize) -> [f64; 3] {
    cloud.sh_of(i)[0].map(|c| (c as f64 * SH_C0 + 0.5).clamp(0.0, 1.0))
}

fn luminance(c: [f64; 3]) -> f64 {
    0.2126 * c[0] + 0.7152 * c[1] + 0.0722 * c[2]
}

fn median(mut v: Vec<f64>) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    Some(v[v.len() / 2])
}

/// The whole robot: `seen` (link frames, label = index into `links`) kept as it is, plus URDF
/// Gaussians on every part of each link's visual surface (`surfaces`, by link name) that no
/// seen Gaussian covers. Links named in `redraw` are drawn wholly from their surface (their
/// seen Gaussians only lend their colour): what a wrist camera sees from a few centimetres
/// needs the URDF's exact outline, not the scan's coarser one. Returns the completed cloud
/// (same frames and labels) and the coverage of every link in `links`.
pub fn complete_robot(
    seen: &GaussianCloud,
    links: &[String],
    surfaces: &[LinkSurface],
    redraw: &[String],
    options: &CompletionOptions,
) -> (GaussianCloud, Vec<LinkCoverage>) {
    let by_name: HashMap<&str, &LinkSurface> =
        surfaces.iter().map(|s| (s.link.as_str(), s)).collect();
    let label_of = |i: usize| seen.labels.as_ref().map_or(0, |l| l[i] as usize);
    let mut per_link: Vec<Vec<usize>> = vec![Vec::new(); links.len()];
    for i in 0..seen.len() {
        if let Some(v) = per_link.get_mut(label_of(i)) {
            v.push(i);
        }
    }
    // Brightness gain of seen links over their unlit material colour (lighting, exposure):
    // the median over links seen well enough, applied to the material colour of unseen ones.
    let mut uncovered: Vec<Vec<SurfaceSample>> = vec![Vec::new(); links.len()];
    let mut fractions = vec![1.0; links.len()];
    let mut gains = Vec::new();
    for (k, name) in links.iter().enumerate() {
        let Some(surface) = by_name.get(name.as_str()) else {
            continue;
        };
        if surface.samples.is_empty() {
            continue;
        }
        let pts: Vec<[f64; 3]> = per_link[k]
            .iter()
            .map(|&i| seen.means[i].map(|v| v as f64))
            .collect();
        let tree = ImmutableKdTree::<f64, 3>::new_from_slice(&pts).ok();
        let r2 = options.cover_radius * options.cover_radius;
        let mut covered = 0;
        for s in &surface.samples {
            let q = [s.position.x, s.position.y, s.position.z];
            let hit = tree.as_ref().is_some_and(|t| {
                t.query(&q)
                    .nearest_one::<SquaredEuclidean<f64>>()
                    .execute()
                    .distance
                    <= r2
            });
            if hit {
                covered += 1;
            }
            if !hit || redraw.contains(name) {
                uncovered[k].push(*s);
            }
        }
        fractions[k] = covered as f64 / surface.samples.len() as f64;
        if per_link[k].len() >= options.min_seen_for_color && fractions[k] > 0.2 {
            let seen_l = median(
                per_link[k]
                    .iter()
                    .map(|&i| luminance(dc_color(seen, i)))
                    .collect(),
            );
            let mat_l = median(surface.samples.iter().map(|s| luminance(s.color)).collect());
            if let (Some(s), Some(m)) = (seen_l, mat_l)
                && m > 0.02
            {
                gains.push(s / m);
            }
        }
    }
    let gain = median(gains).unwrap_or(1.0).clamp(0.3, 1.5);
    let mut synthetic = GaussianCloud::new(seen.kind, 0);
    let mut fill_color = vec!["none".to_string(); links.len()];
    for (k, samples) in uncovered.iter().enumerate() {
        if samples.is_empty() {
            continue;
        }
        let own = (per_link[k].len() >= options.min_seen_for_color).then(|| {
            let c: Vec<[f64; 3]> = per_link[k].iter().map(|&i| dc_color(seen, i)).collect();
            [0, 1, 2].map(|j| median(c.iter().map(|v| v[j]).collect()).unwrap_or(0.5))
        });
        fill_color[k] = if own.is_some() { "seen" } else { "material" }.into();
        let spacing = by_name
            .get(links[k].as_str())
            .map_or(options.voxel, |s| s.spacing);
        let mut fusion = SurfelFusion::new(SurfelOptions {
            voxel: spacing,
            ..Default::default()
        });
        for s in samples {
            let color = own.unwrap_or_else(|| s.color.map(|c| (c * gain).clamp(0.0, 1.0)));
            fusion.add_surfel(k as u32, &s.position, &s.normal, color, spacing);
        }
        append(&mut synthetic, &fusion.into_cloud(), 0);
    }
    let redrawn: Vec<bool> = links.iter().map(|l| redraw.contains(l)).collect();
    let mut out = subset(seen, |i| {
        !redrawn.get(label_of(i)).copied().unwrap_or(false)
    });
    if out.labels.is_none() {
        out.labels = Some(vec![0; out.len()]);
    }
    append(&mut out, &synthetic, seen.sh_degree);
    let synth_labels = synthetic.labels.unwrap_or_default();
    let coverage = links
        .iter()
        .enumerate()
        .map(|(k, name)| LinkCoverage {
            link: name.clone(),
            seen_fraction: fractions[k],
            seen_gaussians: if redrawn[k] { 0 } else { per_link[k].len() },
            urdf_gaussians: synth_labels.iter().filter(|&&l| l as usize == k).count(),
            fill_color: fill_color[k].clone(),
        })
        .collect();
    (out, coverage)
}

/// A reusable robot appearance: Gaussians in link frames (label = index into `links`).
#[derive(Debug, Clone)]
pub struct RobotAppearance {
    /// The URDF's robot name.
    pub robot: String,
    /// Link names, in label order.
    pub links: Vec<String>,
    /// The Gaussians, link frames.
    pub gaussians: GaussianCloud,
}

const ROBOT_COMMENT: &str = "drema.robot ";
const LINK_COMMENT: &str = "drema.robot_link ";

impl RobotAppearance {
    /// Writes the asset as one 3DGS PLY (atomically): other 3DGS tools read its Gaussians
    /// (in link frames), drema reads the link names from its header comments.
    pub fn save(&self, path: &Path) -> Result<(), SimError> {
        let mut comments = vec![format!("{ROBOT_COMMENT}{}", self.robot)];
        for (k, l) in self.links.iter().enumerate() {
            comments.push(format!("{LINK_COMMENT}{k} {l}"));
        }
        write_ply_with_comments(path, &self.gaussians, &comments)?;
        Ok(())
    }

    /// Reads an asset written by [`RobotAppearance::save`].
    pub fn load(path: &Path) -> Result<Self, SimError> {
        let file = path.display().to_string();
        let bad = |problem: String| SimError::Appearance {
            file: file.clone(),
            problem,
        };
        let bytes = std::fs::read(path).map_err(|e| bad(e.to_string()))?;
        let comments = ply_comments(&file, &bytes)?;
        let gaussians = drema_splat::ply::read_ply_bytes(&file, &bytes)?;
        let robot = comments
            .iter()
            .find_map(|c| c.strip_prefix(ROBOT_COMMENT))
            .ok_or_else(|| {
                bad("not a drema robot appearance (no `comment drema.robot` header line)".into())
            })?
            .to_string();
        let mut links = Vec::new();
        for c in comments.iter().filter_map(|c| c.strip_prefix(LINK_COMMENT)) {
            let (k, name) = c
                .split_once(' ')
                .ok_or_else(|| bad(format!("bad link comment {c:?}")))?;
            if k.parse::<usize>().ok() != Some(links.len()) {
                return Err(bad(format!("link comments out of order at {c:?}")));
            }
            links.push(name.to_string());
        }
        let Some(labels) = &gaussians.labels else {
            return Err(bad("its Gaussians have no link labels".into()));
        };
        if let Some(l) = labels.iter().find(|&&l| l as usize >= links.len()) {
            return Err(bad(format!(
                "a Gaussian names link {l}, but only {} links are listed",
                links.len()
            )));
        }
        Ok(Self {
            robot,
            links,
            gaussians,
        })
    }

    /// The asset's Gaussians relabelled to `links` (by name); links it lacks get none.
    pub fn for_links(&self, links: &[String]) -> GaussianCloud {
        let index: HashMap<&str, u16> = links
            .iter()
            .enumerate()
            .map(|(k, l)| (l.as_str(), k as u16))
            .collect();
        let labels = self.gaussians.labels.as_deref().unwrap_or(&[]);
        let map: Vec<Option<u16>> = self
            .links
            .iter()
            .map(|l| index.get(l.as_str()).copied())
            .collect();
        let mut out = subset(&self.gaussians, |i| map[labels[i] as usize].is_some());
        out.labels = Some(labels.iter().filter_map(|&l| map[l as usize]).collect());
        out
    }
}
