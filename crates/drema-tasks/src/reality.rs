//! The "reality" renderer of the reference scenes: a CPU triangle-mesh z-buffer rasterizer with
//! Lambert shading and flat colours, giving RGB, metric z-depth and instance masks for any
//! camera. Imagined (splatted) observations are compared against it, so it shares no code with
//! the splat path: its meshes are built here from drema-sim's primitive shapes.

use std::sync::Arc;

use drema_core::camera::CameraFrame;
use drema_core::geometry::Pose;
use drema_core::image::{DepthImage, MaskImage, RgbImage};
use nalgebra::{Point2, Point3, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

use drema_sim::physics::Shape;

/// A triangle mesh in its own frame, metres; triangles wind counter-clockwise seen from outside.
#[derive(Debug, Clone, PartialEq)]
pub struct TriangleMesh {
    /// Vertex positions.
    pub vertices: Vec<Point3<f64>>,
    /// Triangles as vertex indices.
    pub triangles: Vec<[u32; 3]>,
}

impl TriangleMesh {
    /// A mesh of `shape` (cylinders and capsules along z), with `segments` around round ones.
    pub fn from_shape(shape: &Shape, segments: usize) -> Self {
        let n = segments.max(6);
        match shape {
            Shape::Cuboid { half_extents: h } => cuboid(h[0], h[1], h[2]),
            Shape::Sphere { radius } => sphere(*radius, 0.0, n),
            Shape::Cylinder {
                radius,
                half_height,
            } => cylinder(*radius, *half_height, n),
            Shape::Capsule {
                radius,
                half_height,
            } => sphere(*radius, *half_height, n),
            Shape::Mesh {
                vertices,
                triangles,
            } => Self {
                vertices: vertices.iter().map(|v| Point3::from(*v)).collect(),
                triangles: triangles.clone(),
            },
            Shape::Compound(parts) => {
                let mut out = Self {
                    vertices: Vec::new(),
                    triangles: Vec::new(),
                };
                for (pose, part) in parts {
                    let m = Self::from_shape(part, segments);
                    let base = out.vertices.len() as u32;
                    out.vertices.extend(m.vertices.iter().map(|v| pose * v));
                    out.triangles.extend(
                        m.triangles
                            .iter()
                            .map(|t| [t[0] + base, t[1] + base, t[2] + base]),
                    );
                }
                out
            }
        }
    }
}

fn cuboid(hx: f64, hy: f64, hz: f64) -> TriangleMesh {
    let mut vertices = Vec::new();
    for i in 0..8 {
        let s = |bit: usize| if i & bit != 0 { 1.0 } else { -1.0 };
        vertices.push(Point3::new(s(1) * hx, s(2) * hy, s(4) * hz));
    }
    // Faces as quads of corner indices (bit 1 = +x, 2 = +y, 4 = +z), counter-clockwise outside.
    let quads = [
        [0, 2, 3, 1], // −z
        [4, 5, 7, 6], // +z
        [0, 1, 5, 4], // −y
        [2, 6, 7, 3], // +y
        [0, 4, 6, 2], // −x
        [1, 3, 7, 5], // +x
    ];
    let triangles = quads
        .iter()
        .flat_map(|q| [[q[0], q[1], q[2]], [q[0], q[2], q[3]]])
        .collect();
    TriangleMesh {
        vertices,
        triangles,
    }
}

fn cylinder(r: f64, h: f64, n: usize) -> TriangleMesh {
    let mut vertices = vec![Point3::new(0.0, 0.0, -h), Point3::new(0.0, 0.0, h)];
    for i in 0..n {
        let a = i as f64 / n as f64 * std::f64::consts::TAU;
        vertices.push(Point3::new(r * a.cos(), r * a.sin(), -h));
        vertices.push(Point3::new(r * a.cos(), r * a.sin(), h));
    }
    let mut triangles = Vec::new();
    for i in 0..n as u32 {
        let j = (i + 1) % n as u32;
        let (b0, t0, b1, t1) = (2 + 2 * i, 3 + 2 * i, 2 + 2 * j, 3 + 2 * j);
        triangles.push([0, b1, b0]);
        triangles.push([1, t0, t1]);
        triangles.push([b0, b1, t1]);
        triangles.push([b0, t1, t0]);
    }
    TriangleMesh {
        vertices,
        triangles,
    }
}

/// A UV sphere of radius `r`, its two hemispheres `2·h` apart along z (a capsule when h > 0).
fn sphere(r: f64, h: f64, n: usize) -> TriangleMesh {
    let rings = n / 2 + (n / 2) % 2; // even, so the equator is a ring
    let mut vertices = Vec::new();
    for ring in 0..=rings {
        let phi = std::f64::consts::PI * ring as f64 / rings as f64;
        let z = r * phi.cos() + if ring <= rings / 2 { h } else { -h };
        for i in 0..n {
            let a = i as f64 / n as f64 * std::f64::consts::TAU;
            vertices.push(Point3::new(
                r * phi.sin() * a.cos(),
                r * phi.sin() * a.sin(),
                z,
            ));
        }
        if ring == rings / 2 && h > 0.0 {
            // The lower copy of the equator ring closes the cylindrical middle.
            for i in 0..n {
                let a = i as f64 / n as f64 * std::f64::consts::TAU;
                vertices.push(Point3::new(r * a.cos(), r * a.sin(), -h));
            }
        }
    }
    let ring_count = vertices.len() / n;
    let mut triangles = Vec::new();
    for ring in 0..ring_count - 1 {
        for i in 0..n {
            let j = (i + 1) % n;
            let a = (ring * n + i) as u32;
            let b = (ring * n + j) as u32;
            let c = ((ring + 1) * n + i) as u32;
            let d = ((ring + 1) * n + j) as u32;
            triangles.push([a, c, d]);
            triangles.push([a, d, b]);
        }
    }
    TriangleMesh {
        vertices,
        triangles,
    }
}

/// One thing to draw: a mesh at `T_world_item` with a colour and an instance label.
#[derive(Debug, Clone)]
pub struct RenderItem {
    /// The geometry.
    pub mesh: Arc<TriangleMesh>,
    /// `T_world_item`.
    pub pose: Pose,
    /// Base colour, linear 0–255 sRGB-ish.
    pub color: [u8; 3],
    /// Instance label written to the mask (0 = background).
    pub label: u16,
}

/// Rendering settings.
#[derive(Debug, Clone)]
pub struct RealityOptions {
    /// Direction toward the light, world frame (need not be unit).
    pub light_direction: [f64; 3],
    /// Ambient light fraction, 0–1.
    pub ambient: f64,
    /// Colour of pixels that see nothing.
    pub background: [u8; 3],
    /// Nearest depth drawn, metres (small, so a wrist camera sees what is right in front of it).
    pub near: f64,
    /// Depth noise: standard deviation `depth_noise · z²` metres (0 = exact depth), as
    /// structured-light sensors behave.
    pub depth_noise: f64,
    /// Seed of the depth noise.
    pub seed: u64,
}

impl Default for RealityOptions {
    fn default() -> Self {
        Self {
            light_direction: [0.4, 0.3, 1.0],
            ambient: 0.35,
            background: [40, 40, 48],
            near: 0.01,
            depth_noise: 0.0,
            seed: 0,
        }
    }
}

/// Renders `items` as seen by `camera`: RGB, metric z-depth (0 = nothing) and instance labels.
/// Pixel (u, v) samples the ray through its centre at integer coordinates, as in OpenCV.
pub fn render(
    camera: &CameraFrame,
    items: &[RenderItem],
    options: &RealityOptions,
) -> (RgbImage, DepthImage, MaskImage) {
    let (w, h) = (camera.width as usize, camera.height as usize);
    let mut rgb = RgbImage::zeros(camera.width, camera.height);
    for px in rgb.data_mut().chunks_exact_mut(3) {
        px.copy_from_slice(&options.background);
    }
    let mut depth = vec![f64::INFINITY; w * h];
    let mut mask = MaskImage::zeros(camera.width, camera.height);
    let light = Vector3::from(options.light_direction).normalize();
    let world_to_camera = camera.t_world_camera.inverse();
    let k = &camera.intrinsics;
    for item in items {
        let to_camera = world_to_camera * item.pose;
        let cam: Vec<Point3<f64>> = item.mesh.vertices.iter().map(|v| to_camera * v).collect();
        let world_rotation = item.pose.rotation;
        for tri in &item.mesh.triangles {
            let [a, b, c] = tri.map(|i| cam[i as usize]);
            // Lambert shading from the world-frame face normal (two-sided).
            let normal_local =
                (item.mesh.vertices[tri[1] as usize] - item.mesh.vertices[tri[0] as usize]).cross(
                    &(item.mesh.vertices[tri[2] as usize] - item.mesh.vertices[tri[0] as usize]),
                );
            let n = world_rotation * normal_local;
            let Some(n) = n.try_normalize(1e-18) else {
                continue;
            };
            let shade = options.ambient + (1.0 - options.ambient) * n.dot(&light).abs();
            let color = item
                .color
                .map(|c| (c as f64 * shade).round().clamp(0.0, 255.0) as u8);
            for clipped in clip_near([a, b, c], options.near) {
                raster_triangle(&clipped, k, w, h, &mut depth, |i| {
                    rgb.data_mut()[3 * i..3 * i + 3].copy_from_slice(&color);
                    mask.data_mut()[i] = item.label;
                });
            }
        }
    }
    let mut rng = ChaCha8Rng::seed_from_u64(options.seed);
    let noise = Normal::new(0.0, 1.0).expect("unit normal");
    let depth = depth
        .into_iter()
        .map(|z| {
            if !z.is_finite() {
                0.0
            } else if options.depth_noise > 0.0 {
                (z + options.depth_noise * z * z * noise.sample(&mut rng)).max(0.0) as f32
            } else {
                z as f32
            }
        })
        .collect();
    let depth = DepthImage::new(camera.width, camera.height, depth).expect("sized to the camera");
    (rgb, depth, mask)
}

/// Clips a camera-frame triangle against the plane z = near; 0, 1 or 2 triangles result.
fn clip_near(tri: [Point3<f64>; 3], near: f64) -> Vec<[Point3<f64>; 3]> {
    let inside: Vec<bool> = tri.iter().map(|p| p.z >= near).collect();
    let count = inside.iter().filter(|x| **x).count();
    if count == 3 {
        return vec![tri];
    }
    if count == 0 {
        return Vec::new();
    }
    let mut poly = Vec::with_capacity(4);
    for i in 0..3 {
        let (p, q) = (tri[i], tri[(i + 1) % 3]);
        if inside[i] {
            poly.push(p);
        }
        if inside[i] != inside[(i + 1) % 3] {
            let t = (near - p.z) / (q.z - p.z);
            poly.push(p + (q - p) * t);
        }
    }
    (1..poly.len() - 1)
        .map(|i| [poly[0], poly[i], poly[i + 1]])
        .collect()
}

/// Rasterizes one camera-frame triangle (all z ≥ near) into the z-buffer, calling `write` with
/// the index of every pixel it wins.
fn raster_triangle(
    tri: &[Point3<f64>; 3],
    k: &drema_core::camera::PinholeIntrinsics,
    w: usize,
    h: usize,
    depth: &mut [f64],
    mut write: impl FnMut(usize),
) {
    let Some(s0) = k.project(&tri[0]) else { return };
    let Some(s1) = k.project(&tri[1]) else { return };
    let Some(s2) = k.project(&tri[2]) else { return };
    let edge = |a: &Point2<f64>, b: &Point2<f64>, p: &Point2<f64>| {
        (b.x - a.x) * (p.y - a.y) - (b.y - a.y) * (p.x - a.x)
    };
    let area = edge(&s0, &s1, &s2);
    if area.abs() < 1e-12 || !area.is_finite() {
        return;
    }
    let (min_x, max_x) = (s0.x.min(s1.x).min(s2.x), s0.x.max(s1.x).max(s2.x));
    let (min_y, max_y) = (s0.y.min(s1.y).min(s2.y), s0.y.max(s1.y).max(s2.y));
    let x0 = min_x.ceil().max(0.0) as usize;
    let y0 = min_y.ceil().max(0.0) as usize;
    let x1 = (max_x.floor() as i64).min(w as i64 - 1);
    let y1 = (max_y.floor() as i64).min(h as i64 - 1);
    if x1 < 0 || y1 < 0 {
        return;
    }
    let inv_z = [1.0 / tri[0].z, 1.0 / tri[1].z, 1.0 / tri[2].z];
    for y in y0..=y1 as usize {
        for x in x0..=x1 as usize {
            let p = Point2::new(x as f64, y as f64);
            let w0 = edge(&s1, &s2, &p) / area;
            let w1 = edge(&s2, &s0, &p) / area;
            let w2 = edge(&s0, &s1, &p) / area;
            if w0 < 0.0 || w1 < 0.0 || w2 < 0.0 {
                continue;
            }
            // 1/z is affine in screen space: perspective-correct z-depth.
            let z = 1.0 / (w0 * inv_z[0] + w1 * inv_z[1] + w2 * inv_z[2]);
            let i = y * w + x;
            if z < depth[i] {
                depth[i] = z;
                write(i);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use drema_core::camera::PinholeIntrinsics;
    use nalgebra::{Isometry3, Translation3, UnitQuaternion};

    fn top_camera(height: f64) -> CameraFrame {
        CameraFrame {
            name: "top".into(),
            t_world_camera: Isometry3::from_parts(
                Translation3::new(0.0, 0.0, height),
                UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI),
            ),
            intrinsics: PinholeIntrinsics::new(100.0, 100.0, 31.5, 23.5),
            width: 64,
            height: 48,
        }
    }

    /// A grey floor slab (label 1) whose top is the plane z = 0, `half` metres each way.
    fn floor(half: f64) -> RenderItem {
        RenderItem {
            mesh: Arc::new(TriangleMesh::from_shape(
                &Shape::Cuboid {
                    half_extents: [half, half, 0.01],
                },
                8,
            )),
            pose: Pose::translation(0.0, 0.0, -0.01),
            color: [200, 200, 200],
            label: 1,
        }
    }

    #[test]
    fn a_plane_has_exact_depth_and_a_cube_its_footprint() {
        let floor = floor(2.0);
        let cube = RenderItem {
            mesh: Arc::new(TriangleMesh::from_shape(
                &Shape::Cuboid {
                    half_extents: [0.05; 3],
                },
                8,
            )),
            pose: Pose::translation(0.0, 0.0, 0.05),
            color: [255, 0, 0],
            label: 2,
        };
        let cam = top_camera(1.0);
        let (rgb, depth, mask) = render(&cam, &[floor, cube], &RealityOptions::default());
        // The floor's top is 1 m away; the cube's top 0.9 m.
        assert!((depth.depth(2, 2).unwrap() - 1.0).abs() < 1e-6);
        assert!((depth.depth(31, 23).unwrap() - 0.9).abs() < 1e-6);
        assert_eq!(mask.pixel(31, 23), Some(&[2][..]));
        assert_eq!(mask.pixel(2, 2), Some(&[1][..]));
        // The cube top spans ±0.05 m at 0.9 m: ±5.56 px around the principal point.
        let labelled: usize = mask.data().iter().filter(|l| **l == 2).count();
        let side = 2.0 * 0.05 / 0.9 * 100.0;
        assert!(
            (labelled as f64 - side * side).abs() < 2.0 * 4.0 * side,
            "{labelled} vs {}",
            side * side
        );
        // Red and lit from above: the cube top is red, brighter than ambient.
        let px = rgb.pixel(31, 23).unwrap();
        assert!(px[0] > 200 && px[1] == 0 && px[2] == 0, "{px:?}");
    }

    #[test]
    fn triangles_through_the_near_plane_are_clipped_not_dropped() {
        // A floor seen by a camera tilted to look along it: the floor crosses the near plane.
        let floor = floor(5.0);
        let mut cam = top_camera(0.2);
        cam.t_world_camera = Isometry3::from_parts(
            Translation3::new(0.0, 0.0, 0.2),
            UnitQuaternion::from_axis_angle(&Vector3::x_axis(), -std::f64::consts::FRAC_PI_2 - 0.4),
        );
        let (_, depth, mask) = render(&cam, &[floor], &RealityOptions::default());
        let seen = mask.data().iter().filter(|l| **l == 1).count();
        assert!(seen > 64 * 10, "only {seen} floor pixels");
        // Every depth drawn is analytic: the ray through the pixel meets z = 0.
        for y in 0..48 {
            for x in 0..64 {
                if let Some(d) = depth.depth(x, y) {
                    let p = cam.unproject_world(&Point2::new(x as f64, y as f64), d as f64);
                    assert!(
                        p.z.abs() < 1e-4,
                        "pixel ({x},{y}) depth {d} lands at z = {}",
                        p.z
                    );
                }
            }
        }
    }

    #[test]
    fn depth_noise_is_seeded_and_grows_with_distance() {
        let floor = floor(2.0);
        let noisy = RealityOptions {
            depth_noise: 0.01,
            seed: 3,
            ..Default::default()
        };
        let (_, a, _) = render(&top_camera(1.0), std::slice::from_ref(&floor), &noisy);
        let (_, b, _) = render(&top_camera(1.0), std::slice::from_ref(&floor), &noisy);
        assert_eq!(a, b);
        let err: Vec<f64> = a.data().iter().map(|d| *d as f64 - 1.0).collect();
        let std = (err.iter().map(|e| e * e).sum::<f64>() / err.len() as f64).sqrt();
        assert!((std - 0.01).abs() < 0.002, "std {std}");
    }

    #[test]
    fn meshes_of_round_shapes_are_closed_and_outward() {
        for shape in [
            Shape::Sphere { radius: 0.1 },
            Shape::Capsule {
                radius: 0.05,
                half_height: 0.1,
            },
            Shape::Cylinder {
                radius: 0.05,
                half_height: 0.1,
            },
            Shape::Cuboid {
                half_extents: [0.1, 0.2, 0.3],
            },
        ] {
            let m = TriangleMesh::from_shape(&shape, 24);
            let v: Vec<[f64; 3]> = m.vertices.iter().map(|p| [p.x, p.y, p.z]).collect();
            // Signed volume is positive (outward) and close to the analytic one.
            let signed: f64 = m
                .triangles
                .iter()
                .map(|t| {
                    let [a, b, c] = t.map(|i| Vector3::from(v[i as usize]));
                    a.dot(&b.cross(&c)) / 6.0
                })
                .sum();
            let exact = match shape {
                Shape::Sphere { radius } => 4.0 / 3.0 * std::f64::consts::PI * radius.powi(3),
                Shape::Capsule {
                    radius,
                    half_height,
                } => {
                    std::f64::consts::PI * radius * radius * 2.0 * half_height
                        + 4.0 / 3.0 * std::f64::consts::PI * radius.powi(3)
                }
                Shape::Cylinder {
                    radius,
                    half_height,
                } => std::f64::consts::PI * radius * radius * 2.0 * half_height,
                Shape::Cuboid { half_extents: h } => 8.0 * h[0] * h[1] * h[2],
                _ => unreachable!(),
            };
            assert!(
                signed > 0.0 && (signed - exact).abs() < 0.05 * exact,
                "{shape:?}: {signed} vs {exact}"
            );
        }
    }
}
