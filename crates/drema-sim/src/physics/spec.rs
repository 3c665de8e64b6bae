//! What a scene is made of, before rapier: the table slab, shapes (primitives, triangle meshes,
//! convex parts), objects with their mass, friction and collider kind, and the rapier shapes built
//! from them.

use drema_core::geometry::Pose;
use nalgebra::Vector3;
use rapier3d::prelude::*;

use crate::SimError;
use crate::convert::to_rapier;

/// A fixed table slab whose top face lies on a plane.
#[derive(Debug, Clone, PartialEq)]
pub struct TableSpec {
    /// A point on the table top (its centre), world frame, metres.
    pub top_center: [f64; 3],
    /// Upward unit normal of the top face.
    pub normal: [f64; 3],
    /// Half extents of the top face along the slab's own x and y, metres.
    pub half_extents: [f64; 2],
    /// Rotation of the slab about its normal, radians (its x axis is the tilted world x turned
    /// by this angle).
    pub yaw: f64,
    /// Slab thickness, metres.
    pub thickness: f64,
    /// Coulomb friction coefficient.
    pub friction: f64,
}

impl TableSpec {
    /// A horizontal table whose top is at height `z`, centred at (x, y).
    pub fn horizontal(center_x: f64, center_y: f64, z: f64, half_x: f64, half_y: f64) -> Self {
        Self {
            top_center: [center_x, center_y, z],
            normal: [0.0, 0.0, 1.0],
            half_extents: [half_x, half_y],
            yaw: 0.0,
            thickness: 0.05,
            friction: 0.5,
        }
    }

    /// A table on the plane `n·x + d = 0` (n need not be unit; it is made to point up), centred
    /// at the projection of `(center_x, center_y, 0)` onto the plane.
    pub fn from_plane(
        plane: [f64; 4],
        center_x: f64,
        center_y: f64,
        half_x: f64,
        half_y: f64,
    ) -> Self {
        let mut n = Vector3::new(plane[0], plane[1], plane[2]);
        let mut d = plane[3];
        let len = n.norm();
        n /= len;
        d /= len;
        if n.z < 0.0 {
            n = -n;
            d = -d;
        }
        let p = Vector3::new(center_x, center_y, 0.0);
        let on_plane = p - n * (n.dot(&p) + d);
        Self {
            top_center: [on_plane.x, on_plane.y, on_plane.z],
            normal: [n.x, n.y, n.z],
            ..Self::horizontal(0.0, 0.0, 0.0, half_x, half_y)
        }
    }
}

/// The geometry of an object, in its own frame (metres). Cylinders and capsules lie along z.
#[derive(Debug, Clone, PartialEq)]
pub enum Shape {
    /// A box.
    Cuboid {
        /// Half extents along x, y, z.
        half_extents: [f64; 3],
    },
    /// A ball.
    Sphere {
        /// Radius.
        radius: f64,
    },
    /// A cylinder along z.
    Cylinder {
        /// Radius.
        radius: f64,
        /// Half of the length.
        half_height: f64,
    },
    /// A capsule along z (the half height excludes the caps).
    Capsule {
        /// Radius.
        radius: f64,
        /// Half of the segment length.
        half_height: f64,
    },
    /// A triangle mesh (closed and outward-facing for volumes to be right).
    Mesh {
        /// Vertices, metres.
        vertices: Vec<[f64; 3]>,
        /// Triangles as vertex indices.
        triangles: Vec<[u32; 3]>,
    },
    /// Several primitives rigidly joined, each at its pose in the object frame (a cup, an
    /// open box). Parts should not overlap, for the volume to be right.
    Compound(Vec<(Pose, Shape)>),
}

/// How an object's collider is made from its shape.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ColliderKind {
    /// The primitive itself; a mesh gets its convex hull.
    Exact,
    /// The convex hull of the shape.
    ConvexHull,
    /// Approximate convex decomposition (parry's VHACD) of a mesh.
    ConvexDecomposition {
        /// Voxel resolution of the decomposition (parry's default is 64).
        resolution: u32,
        /// Largest number of convex parts.
        max_convex_hulls: u32,
    },
    /// The triangle mesh as is (fixed objects only: dynamic trimeshes are unstable).
    TriMesh,
}

/// How an object's mass is given.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum MassSpec {
    /// The mass in kg.
    Kilograms(f64),
    /// Density in kg/m³, times the shape's volume (the mesh's own volume for meshes).
    Density(f64),
}

/// One object of the scene.
#[derive(Debug, Clone, PartialEq)]
pub struct ObjectSpec {
    /// Unique name (as in `/drema/objects`).
    pub name: String,
    /// Geometry in the object frame.
    pub shape: Shape,
    /// How the collider is built.
    pub collider: ColliderKind,
    /// `T_world_object` at the start.
    pub pose: Pose,
    /// Mass.
    pub mass: MassSpec,
    /// Coulomb friction coefficient.
    pub friction: f64,
    /// Restitution (bounciness), 0…1.
    pub restitution: f64,
    /// Never moves.
    pub fixed: bool,
    /// Takes part in contacts (false: a visual marker such as a target zone).
    pub collidable: bool,
}

impl ObjectSpec {
    /// A dynamic, collidable object with density 700 kg/m³, friction 0.5, no bounce.
    pub fn new(name: impl Into<String>, shape: Shape, pose: Pose) -> Self {
        Self {
            name: name.into(),
            shape,
            collider: ColliderKind::Exact,
            pose,
            mass: MassSpec::Density(700.0),
            friction: 0.5,
            restitution: 0.0,
            fixed: false,
            collidable: true,
        }
    }

    /// A `size`-metre cube of `mass` kg resting on the plane z = `table_z` at (x, y).
    pub fn cube(
        name: impl Into<String>,
        size: f64,
        mass: f64,
        x: f64,
        y: f64,
        table_z: f64,
    ) -> Self {
        Self {
            mass: MassSpec::Kilograms(mass),
            ..Self::new(
                name,
                Shape::Cuboid {
                    half_extents: [size / 2.0; 3],
                },
                Pose::translation(x, y, table_z + size / 2.0),
            )
        }
    }
}

/// The volume of a closed triangle mesh, m³ (divergence theorem; orientation-independent).
pub fn mesh_volume(vertices: &[[f64; 3]], triangles: &[[u32; 3]]) -> f64 {
    triangles
        .iter()
        .map(|t| {
            let [a, b, c] = t.map(|i| Vector3::from(vertices[i as usize]));
            a.dot(&b.cross(&c)) / 6.0
        })
        .sum::<f64>()
        .abs()
}

pub(super) fn shape_volume(shape: &Shape) -> f64 {
    use std::f64::consts::PI;
    match shape {
        Shape::Cuboid { half_extents: h } => 8.0 * h[0] * h[1] * h[2],
        Shape::Sphere { radius: r } => 4.0 / 3.0 * PI * r.powi(3),
        Shape::Cylinder {
            radius: r,
            half_height: h,
        } => PI * r * r * 2.0 * h,
        Shape::Capsule {
            radius: r,
            half_height: h,
        } => PI * r * r * 2.0 * h + 4.0 / 3.0 * PI * r.powi(3),
        Shape::Mesh {
            vertices,
            triangles,
        } => mesh_volume(vertices, triangles),
        Shape::Compound(parts) => parts.iter().map(|(_, s)| shape_volume(s)).sum(),
    }
}

pub(super) fn build_shape(spec: &ObjectSpec) -> Result<SharedShape, SimError> {
    let (offset, shape) = build_part(spec, &spec.shape)?;
    Ok(if offset == Pose3::IDENTITY {
        shape
    } else {
        SharedShape::compound(vec![(offset, shape)])
    })
}

/// A collider shape and its pose in the object frame (rapier's cylinders lie along y, so
/// drema's z-cylinders come with a rotation; compounds fold it into their parts, since parry
/// forbids nesting compounds).
pub(super) fn build_part(
    spec: &ObjectSpec,
    shape: &Shape,
) -> Result<(Pose3, SharedShape), SimError> {
    let bad = |problem: String| SimError::InvalidObject {
        object: spec.name.clone(),
        problem,
    };
    let positive = |v: f64, what: &str| {
        if v.is_finite() && v > 0.0 {
            Ok(v as f32)
        } else {
            Err(bad(format!("{what} must be positive and finite, got {v}")))
        }
    };
    let mesh_points = |vertices: &[[f64; 3]]| -> Vec<Vector> {
        vertices
            .iter()
            .map(|v| Vector::new(v[0] as f32, v[1] as f32, v[2] as f32))
            .collect()
    };
    let hull_of = |points: &[Vector]| {
        SharedShape::convex_hull(points)
            .ok_or_else(|| bad("the convex hull is degenerate (flat or too few points)".into()))
    };
    let built = match (shape, spec.collider) {
        (Shape::Compound(parts), _) => {
            if parts.is_empty() {
                return Err(bad("a compound needs at least one part".into()));
            }
            let mut built = Vec::new();
            for (pose, part) in parts {
                if matches!(part, Shape::Compound(_)) {
                    return Err(bad("compounds cannot nest".into()));
                }
                let (offset, shape) = build_part(spec, part)?;
                built.push((to_rapier(pose) * offset, shape));
            }
            return Ok((Pose3::IDENTITY, SharedShape::compound(built)));
        }
        (Shape::Cuboid { half_extents: h }, _) => SharedShape::cuboid(
            positive(h[0], "half extent")?,
            positive(h[1], "half extent")?,
            positive(h[2], "half extent")?,
        ),
        (Shape::Sphere { radius }, _) => SharedShape::ball(positive(*radius, "radius")?),
        (
            Shape::Cylinder {
                radius,
                half_height,
            },
            _,
        ) => {
            // rapier's cylinders lie along y; drema's along z.
            let c = SharedShape::cylinder(
                positive(*half_height, "half height")?,
                positive(*radius, "radius")?,
            );
            return Ok((Pose3::rotation(Vector::X * std::f32::consts::FRAC_PI_2), c));
        }
        (
            Shape::Capsule {
                radius,
                half_height,
            },
            _,
        ) => SharedShape::capsule_z(
            positive(*half_height, "half height")?,
            positive(*radius, "radius")?,
        ),
        (
            Shape::Mesh {
                vertices,
                triangles,
            },
            kind,
        ) => {
            if vertices.iter().flatten().any(|v| !v.is_finite()) {
                return Err(bad("mesh has non-finite vertices".into()));
            }
            if triangles
                .iter()
                .flatten()
                .any(|&i| i as usize >= vertices.len())
            {
                return Err(bad("a triangle indexes past the vertex list".into()));
            }
            let points = mesh_points(vertices);
            match kind {
                ColliderKind::Exact | ColliderKind::ConvexHull => hull_of(&points)?,
                ColliderKind::ConvexDecomposition {
                    resolution,
                    max_convex_hulls,
                } => {
                    let params = rapier3d::parry::transformation::vhacd::VHACDParameters {
                        resolution,
                        max_convex_hulls,
                        ..Default::default()
                    };
                    SharedShape::convex_decomposition_with_params(&points, triangles, &params)
                }
                ColliderKind::TriMesh => {
                    if !spec.fixed {
                        return Err(bad("a triangle-mesh collider needs a fixed object; use a convex hull or decomposition".into()));
                    }
                    SharedShape::trimesh(points, triangles.clone())
                        .map_err(|e| bad(format!("bad triangle mesh: {e}")))?
                }
            }
        }
    };
    Ok((Pose3::IDENTITY, built))
}

use rapier3d::math::Pose as Pose3;
