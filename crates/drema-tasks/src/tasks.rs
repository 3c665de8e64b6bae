//! The reference task suite (drema's RLBench): table-top tasks with the Panda whose every
//! object pose is known. Each task has variations (colours, targets), in- and
//! out-of-distribution placement samplers, a scripted expert that produces PerAct-style keyframe
//! actions, and a success check on the final object poses.

use std::collections::BTreeMap;
use std::sync::Arc;

use drema_core::episode::{KeyframeAction, ObjectStates};
use drema_core::geometry::Pose;
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector2, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use drema_sim::SimError;
use drema_sim::physics::{MassSpec, ObjectSpec, Scene, SceneOptions, Shape, TableSpec};
use drema_sim::robot::{PANDA_URDF, PackageResolver, RobotModel};

/// Where objects are placed: where the demos put them, or somewhere they never did.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Placement {
    /// The demonstrations' region: x ∈ [0.35, 0.60] m, y ∈ [−0.20, 0.20] m.
    InDistribution,
    /// Outside that region but within reach: x ∈ [0.30, 0.72] m, y ∈ [−0.30, 0.30] m.
    OutOfDistribution,
}

impl std::str::FromStr for Placement {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "id" | "in_distribution" => Ok(Placement::InDistribution),
            "ood" | "out_of_distribution" => Ok(Placement::OutOfDistribution),
            other => Err(format!("unknown placement {other:?} (use id or ood)")),
        }
    }
}

/// Colours of the task objects, by name.
pub const COLORS: [(&str, [u8; 3]); 6] = [
    ("red", [210, 45, 40]),
    ("green", [45, 170, 70]),
    ("blue", [45, 85, 210]),
    ("yellow", [225, 200, 40]),
    ("purple", [140, 60, 170]),
    ("orange", [235, 130, 30]),
];

/// Colour of the table top.
pub const TABLE_COLOR: [u8; 3] = [150, 120, 90];
/// Instance label of the robot in masks (objects are 1, 2, …; the table and background 0).
pub use drema_sim::world::ROBOT_LABEL;
/// Height of the table top, metres.
pub const TABLE_Z: f64 = 0.0;

/// The table every task uses: 1.1 × 1.2 m, top at z = 0, the robot base on its near edge.
pub fn table() -> TableSpec {
    TableSpec::horizontal(0.45, 0.0, TABLE_Z, 0.55, 0.6)
}

/// One object of a task instance, with how it looks.
#[derive(Debug, Clone, PartialEq)]
pub struct TaskObject {
    /// Physics description (name, shape, pose, mass, flags).
    pub spec: ObjectSpec,
    /// Colour for the reality renderer.
    pub color: [u8; 3],
    /// Instance label in masks (1-based, in object order).
    pub label: u16,
}

/// What must hold at the end for the task to count as solved.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Success {
    /// `object` rests within `tolerance` (xy, metres) of `target`, below `max_z`.
    NearXy {
        /// Object name.
        object: String,
        /// Target (x, y), metres.
        target: [f64; 2],
        /// Allowed xy distance, metres.
        tolerance: f64,
        /// Highest allowed centre height, metres.
        max_z: f64,
    },
    /// `object`'s centre is at least `min_z` high; every object of `stay` stays below
    /// `stay_below`.
    Lifted {
        /// The object to lift.
        object: String,
        /// Lowest accepted height, metres.
        min_z: f64,
        /// Objects that must not be lifted.
        stay: Vec<String>,
        /// Their highest accepted height, metres.
        stay_below: f64,
    },
    /// `objects` (bottom first) form a tower: each within `tolerance` of the one below in xy,
    /// at `spacing` above it in z (± `tolerance`).
    Stacked {
        /// Bottom to top.
        objects: Vec<String>,
        /// Centre-to-centre height, metres.
        spacing: f64,
        /// Tolerance, metres.
        tolerance: f64,
    },
    /// `object`'s centre is within the box interior `center ± half_extent` and below `max_z`.
    Inside {
        /// Object name.
        object: String,
        /// Interior centre (x, y), metres.
        center: [f64; 2],
        /// Interior half extents, metres.
        half_extent: [f64; 2],
        /// Highest accepted centre height, metres.
        max_z: f64,
    },
    /// `object` sits on top of something at `(x, y)`: within `tolerance` in xy and its centre
    /// at `z` ± `tolerance`.
    OnTop {
        /// Object name.
        object: String,
        /// Target centre, metres.
        target: [f64; 3],
        /// Tolerance, metres.
        tolerance: f64,
    },
}

impl Success {
    /// Whether the condition holds for these object poses, and a reason when it does not.
    pub fn check(&self, objects: &ObjectStates) -> Result<(), String> {
        let get = |name: &str| {
            objects
                .get(name)
                .map(|p| p.translation.vector)
                .ok_or_else(|| format!("object {name} is missing"))
        };
        match self {
            Success::NearXy {
                object,
                target,
                tolerance,
                max_z,
            } => {
                let p = get(object)?;
                let d = (p.xy() - Vector2::from(*target)).norm();
                if d > *tolerance {
                    return Err(format!(
                        "{object} is {d:.3} m from its target (allowed {tolerance})"
                    ));
                }
                if p.z > *max_z {
                    return Err(format!("{object} is not on the table (z = {:.3} m)", p.z));
                }
                Ok(())
            }
            Success::Lifted {
                object,
                min_z,
                stay,
                stay_below,
            } => {
                let p = get(object)?;
                if p.z < *min_z {
                    return Err(format!(
                        "{object} is at z = {:.3} m, not lifted to {min_z}",
                        p.z
                    ));
                }
                for other in stay {
                    let q = get(other)?;
                    if q.z > *stay_below {
                        return Err(format!("{other} was lifted too (z = {:.3} m)", q.z));
                    }
                }
                Ok(())
            }
            Success::Stacked {
                objects: tower,
                spacing,
                tolerance,
            } => {
                for pair in tower.windows(2) {
                    let (a, b) = (get(&pair[0])?, get(&pair[1])?);
                    let dxy = (b.xy() - a.xy()).norm();
                    let dz = b.z - a.z - spacing;
                    if dxy > *tolerance || dz.abs() > *tolerance {
                        return Err(format!(
                            "{} is not on {} (off by {dxy:.3} m sideways, {dz:.3} m in height)",
                            pair[1], pair[0]
                        ));
                    }
                }
                Ok(())
            }
            Success::Inside {
                object,
                center,
                half_extent,
                max_z,
            } => {
                let p = get(object)?;
                let inside = (p.x - center[0]).abs() <= half_extent[0]
                    && (p.y - center[1]).abs() <= half_extent[1];
                if !inside || p.z > *max_z {
                    return Err(format!(
                        "{object} at ({:.3}, {:.3}, {:.3}) is not in the box",
                        p.x, p.y, p.z
                    ));
                }
                Ok(())
            }
            Success::OnTop {
                object,
                target,
                tolerance,
            } => {
                let p = get(object)?;
                let d = (p - Vector3::from(*target)).abs();
                if d.x.hypot(d.y) > *tolerance || d.z > *tolerance {
                    return Err(format!(
                        "{object} at ({:.3}, {:.3}, {:.3}) is not in place",
                        p.x, p.y, p.z
                    ));
                }
                Ok(())
            }
        }
    }
}

/// The robot a task runs with, at the world origin: the bundled Panda, or any arm from its
/// URDF and robot description (`tasks … --robot robot.toml`).
#[derive(Debug, Clone)]
pub struct TaskRobot {
    /// The parsed robot.
    pub model: RobotModel,
    /// The URDF text recorded episodes carry (as given: `package://` URIs unresolved).
    pub urdf: String,
}

impl TaskRobot {
    /// The bundled Franka Panda (shared).
    pub fn panda() -> Arc<Self> {
        static PANDA: std::sync::OnceLock<Arc<TaskRobot>> = std::sync::OnceLock::new();
        PANDA
            .get_or_init(|| {
                Arc::new(TaskRobot {
                    model: RobotModel::panda(),
                    urdf: PANDA_URDF.to_string(),
                })
            })
            .clone()
    }

    /// The robot of `description` (a `robot.toml`), its URDF `urdf` or, without one, the
    /// description's own `urdf` (relative to the description's folder); `package://` meshes
    /// through `package_paths` and then the environment's roots.
    pub fn load(
        description: &std::path::Path,
        urdf: Option<&std::path::Path>,
        package_paths: &[std::path::PathBuf],
    ) -> Result<Self, SimError> {
        let resolver = PackageResolver::new(package_paths.iter().cloned());
        let (text, _, model) = RobotModel::from_files(urdf, Some(description), &resolver)?
            .expect("a description was given");
        Ok(Self { model, urdf: text })
    }
}

/// One sampled episode of a task: objects, the instruction, the expert's keyframes and the
/// success condition.
#[derive(Debug, Clone)]
pub struct TaskInstance {
    /// Task name.
    pub task: TaskKind,
    /// Variation index.
    pub variation: u32,
    /// Seed it was sampled with.
    pub seed: u64,
    /// Placement distribution it was sampled from.
    pub placement: Placement,
    /// Natural-language instruction.
    pub instruction: String,
    /// The objects, in label order.
    pub objects: Vec<TaskObject>,
    /// The scripted expert's keyframe actions.
    pub expert: Vec<KeyframeAction>,
    /// What must hold at the end.
    pub success: Success,
    /// The robot (the bundled Panda unless [`TaskInstance::with_robot`] says otherwise).
    pub robot: Arc<TaskRobot>,
}

impl TaskInstance {
    /// The same instance with another robot.
    pub fn with_robot(mut self, robot: Arc<TaskRobot>) -> Self {
        self.robot = robot;
        self
    }

    /// A fresh scene: the table, the robot at rest at the origin, the objects.
    pub fn build_scene(&self) -> Result<Scene, SimError> {
        let mut scene = Scene::new(&SceneOptions::default());
        scene.add_table(&table());
        let model = &self.robot.model;
        scene.add_robot(model, Pose::identity(), &model.rest())?;
        for o in &self.objects {
            scene.add_object(&o.spec)?;
        }
        Ok(scene)
    }

    /// Checks the success condition on `scene`'s current object poses.
    pub fn check(&self, scene: &Scene) -> Result<(), String> {
        self.success.check(&scene.object_poses())
    }
}

/// The tasks of the suite.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum TaskKind {
    /// Push a block onto one of four coloured targets (variation: the target's colour).
    SlideBlock,
    /// Pick the cube of a colour (of three) and put it on the target spot.
    PlaceCube,
    /// Pick up the cup of a named colour (of two); the other stays.
    PickCup,
    /// Stack two or three blocks on a base block (variation: how many).
    StackBlocks,
    /// Put the object of a colour (of two) into an open box.
    PutInBox,
    /// Place the lid on the jar of a colour (of two fixed jars).
    LidOnJar,
}

impl TaskKind {
    /// Every task.
    pub const ALL: [TaskKind; 6] = [
        TaskKind::SlideBlock,
        TaskKind::PlaceCube,
        TaskKind::PickCup,
        TaskKind::StackBlocks,
        TaskKind::PutInBox,
        TaskKind::LidOnJar,
    ];

    /// The task's name (`slide_block`, …).
    pub fn name(self) -> &'static str {
        match self {
            TaskKind::SlideBlock => "slide_block",
            TaskKind::PlaceCube => "place_cube",
            TaskKind::PickCup => "pick_cup",
            TaskKind::StackBlocks => "stack_blocks",
            TaskKind::PutInBox => "put_in_box",
            TaskKind::LidOnJar => "lid_on_jar",
        }
    }

    /// The task called `name`.
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|t| t.name() == name)
    }

    /// Number of variations.
    pub fn variations(self) -> u32 {
        match self {
            TaskKind::SlideBlock => 4,
            TaskKind::PlaceCube => 3,
            TaskKind::PickCup => 2,
            TaskKind::StackBlocks => 2,
            TaskKind::PutInBox => 2,
            TaskKind::LidOnJar => 2,
        }
    }

    /// Samples an instance of `variation` (taken modulo the variation count) with `seed`.
    pub fn instance(self, variation: u32, seed: u64, placement: Placement) -> TaskInstance {
        let variation = variation % self.variations();
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ (self as u64) << 32);
        let mut b = Builder {
            rng: &mut rng,
            placement,
            taken: Vec::new(),
            objects: Vec::new(),
        };
        let (instruction, expert, success) = match self {
            TaskKind::SlideBlock => slide_block(&mut b, variation),
            TaskKind::PlaceCube => place_cube(&mut b, variation),
            TaskKind::PickCup => pick_cup(&mut b, variation),
            TaskKind::StackBlocks => stack_blocks(&mut b, variation),
            TaskKind::PutInBox => put_in_box(&mut b, variation),
            TaskKind::LidOnJar => lid_on_jar(&mut b, variation),
        };
        TaskInstance {
            task: self,
            variation,
            seed,
            placement,
            instruction,
            objects: b.objects,
            expert,
            success,
            robot: TaskRobot::panda(),
        }
    }
}

struct Builder<'a> {
    rng: &'a mut ChaCha8Rng,
    placement: Placement,
    /// Footprints already placed: (x, y, radius).
    taken: Vec<(f64, f64, f64)>,
    objects: Vec<TaskObject>,
}

impl Builder<'_> {
    /// A free spot for a footprint of `radius`, sampled from the placement region.
    fn spot(&mut self, radius: f64) -> (f64, f64) {
        let id = |x: f64, y: f64| (0.35..=0.60).contains(&x) && (-0.20..=0.20).contains(&y);
        for _ in 0..10_000 {
            let (x, y) = match self.placement {
                Placement::InDistribution => (
                    self.rng.random_range(0.35..0.60),
                    self.rng.random_range(-0.20..0.20),
                ),
                Placement::OutOfDistribution => {
                    let (x, y) = (
                        self.rng.random_range(0.30..0.72),
                        self.rng.random_range(-0.30..0.30),
                    );
                    if id(x, y) {
                        continue;
                    }
                    (x, y)
                }
            };
            if self
                .taken
                .iter()
                .all(|(tx, ty, tr)| (x - tx).hypot(y - ty) > radius + tr + 0.02)
            {
                self.taken.push((x, y, radius));
                return (x, y);
            }
        }
        // The regions are large enough for every task; this is unreachable in practice.
        let (x, y) = (0.45, 0.0);
        self.taken.push((x, y, radius));
        (x, y)
    }

    fn yaw(&mut self) -> f64 {
        self.rng
            .random_range(-std::f64::consts::FRAC_PI_4..std::f64::consts::FRAC_PI_4)
    }

    fn add(&mut self, spec: ObjectSpec, color: [u8; 3]) -> String {
        let label = self.objects.len() as u16 + 1;
        let name = spec.name.clone();
        self.objects.push(TaskObject { spec, color, label });
        name
    }
}

fn at(x: f64, y: f64, z: f64, yaw: f64) -> Pose {
    Isometry3::from_parts(
        Translation3::new(x, y, z),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw),
    )
}

/// The TCP pointing down at (x, y, z), the fingers closing along world (−sin yaw, cos yaw).
fn down(x: f64, y: f64, z: f64, yaw: f64) -> Pose {
    Isometry3::from_parts(
        Translation3::new(x, y, z),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw)
            * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI),
    )
}

fn key(pose: Pose, gripper_open: bool, ignore_collisions: bool) -> KeyframeAction {
    KeyframeAction {
        t_world_tcp: pose,
        gripper_open,
        ignore_collisions,
    }
}

/// The yaw in (−π/4, π/4] equivalent to `yaw` for a shape with 90° symmetry (a cube), so the
/// hand turns as little as possible.
fn square_yaw(yaw: f64) -> f64 {
    let q = std::f64::consts::FRAC_PI_2;
    yaw - (yaw / q).round() * q
}

fn cube(name: &str, size: f64, mass: f64, pose: Pose) -> ObjectSpec {
    ObjectSpec {
        mass: MassSpec::Kilograms(mass),
        ..ObjectSpec::new(
            name,
            Shape::Cuboid {
                half_extents: [size / 2.0; 3],
            },
            pose,
        )
    }
}

fn marker(name: &str, shape: Shape, x: f64, y: f64, yaw: f64) -> ObjectSpec {
    ObjectSpec {
        fixed: true,
        collidable: false,
        ..ObjectSpec::new(name, shape, at(x, y, TABLE_Z + 0.001, yaw))
    }
}

/// Pick at `grasp` (TCP pose) and place so that the TCP ends at `place`; PerAct-style keyframes:
/// above, grasp (close), lift, above the place, place (open), retreat.
fn pick_and_place(grasp: Pose, place: Pose, clearance: f64) -> Vec<KeyframeAction> {
    let up = |p: &Pose, dz: f64| Translation3::new(0.0, 0.0, dz) * p;
    vec![
        key(up(&grasp, clearance), true, false),
        key(grasp, false, false),
        key(up(&grasp, clearance), false, true),
        key(up(&place, clearance), false, true),
        key(place, true, false),
        key(up(&place, clearance), true, true),
    ]
}

fn color(i: usize) -> (&'static str, [u8; 3]) {
    COLORS[i % COLORS.len()]
}

fn slide_block(b: &mut Builder, variation: u32) -> (String, Vec<KeyframeAction>, Success) {
    const SIZE: f64 = 0.05;
    const REACH: f64 = 0.15;
    // The block and, around it, four targets 15 cm away in the four directions, all within
    // the arm's comfortable reach.
    let reachable = |x: f64, y: f64| (0.25..=0.78).contains(&x) && y.abs() <= 0.35;
    let (mut bx, mut by, mut phi) = (0.45, 0.0, 0.0);
    for _ in 0..1000 {
        let (x, y) = b.spot(REACH + 0.05);
        let a = b.yaw();
        let ok = (0..4).all(|k| {
            let t = a + k as f64 * std::f64::consts::FRAC_PI_2;
            reachable(x + REACH * t.cos(), y + REACH * t.sin())
        });
        if ok {
            (bx, by, phi) = (x, y, a);
            break;
        }
        b.taken.pop();
    }
    let block = b.add(
        cube("block", SIZE, 0.1, at(bx, by, TABLE_Z + SIZE / 2.0, 0.0)),
        [70, 70, 75],
    );
    let mut targets = Vec::new();
    for k in 0..4 {
        let a = phi + k as f64 * std::f64::consts::FRAC_PI_2;
        let (tx, ty) = (bx + REACH * a.cos(), by + REACH * a.sin());
        let (cname, c) = color(k);
        b.add(
            marker(
                &format!("{cname}_target"),
                Shape::Cuboid {
                    half_extents: [0.04, 0.04, 0.001],
                },
                tx,
                ty,
                a,
            ),
            c,
        );
        targets.push((tx, ty, a, cname));
    }
    let (tx, ty, a, cname) = targets[variation as usize];
    let d = Vector2::new(a.cos(), a.sin());
    // The closed pads are symmetric front to back: turn the hand by a or a + π, whichever is
    // nearer its natural yaw, to stay inside joint 7's range.
    let hand_yaw = a - (a / std::f64::consts::PI).round() * std::f64::consts::PI;
    // Closed finger pads are 2 cm deep along the hand's x axis, which points along the push.
    let standoff = SIZE / 2.0 + 0.01;
    let start = Vector2::new(bx, by) - d * (standoff + 0.04);
    // Stop 1 cm short: the block slides on a little after the hand decelerates.
    let end = Vector2::new(tx, ty) - d * (standoff + 0.01);
    let z = TABLE_Z + 0.02;
    let expert = vec![
        key(down(start.x, start.y, z + 0.12, hand_yaw), false, false),
        key(down(start.x, start.y, z, hand_yaw), false, false),
        key(down(end.x, end.y, z, hand_yaw), false, false),
        key(down(end.x, end.y, z + 0.12, hand_yaw), false, true),
    ];
    let success = Success::NearXy {
        object: block,
        target: [tx, ty],
        tolerance: 0.035,
        max_z: TABLE_Z + SIZE,
    };
    (
        format!("slide the block to the {cname} target"),
        expert,
        success,
    )
}

fn place_cube(b: &mut Builder, variation: u32) -> (String, Vec<KeyframeAction>, Success) {
    const SIZE: f64 = 0.05;
    let mut cubes = Vec::new();
    for k in 0..3 {
        let (x, y) = b.spot(0.045);
        let yaw = b.yaw();
        let (cname, c) = color(k);
        let name = b.add(
            cube(
                &format!("{cname}_cube"),
                SIZE,
                0.1,
                at(x, y, TABLE_Z + SIZE / 2.0, yaw),
            ),
            c,
        );
        cubes.push((name, x, y, yaw, cname));
    }
    let (sx, sy) = b.spot(0.05);
    b.add(
        marker(
            "target_spot",
            Shape::Cylinder {
                radius: 0.04,
                half_height: 0.001,
            },
            sx,
            sy,
            0.0,
        ),
        [235, 235, 235],
    );
    let (name, x, y, yaw, cname) = cubes[variation as usize].clone();
    let z = TABLE_Z + SIZE / 2.0;
    let expert = pick_and_place(
        down(x, y, z, square_yaw(yaw)),
        down(sx, sy, z + 0.005, square_yaw(yaw)),
        0.12,
    );
    let success = Success::NearXy {
        object: name,
        target: [sx, sy],
        tolerance: 0.02,
        max_z: TABLE_Z + SIZE,
    };
    (
        format!("put the {cname} cube on the target spot"),
        expert,
        success,
    )
}

/// An open cup: a bottom disc and an octagon of wall slabs, 7.5 cm tall, 6.4 cm across.
fn cup_shape() -> Shape {
    const R: f64 = 0.029;
    const H: f64 = 0.075;
    const T: f64 = 0.004;
    let mut parts = vec![(
        Pose::translation(0.0, 0.0, T / 2.0),
        Shape::Cylinder {
            radius: R + T / 2.0,
            half_height: T / 2.0,
        },
    )];
    for k in 0..8 {
        let a = k as f64 * std::f64::consts::FRAC_PI_4;
        let side = 2.0 * (R + T / 2.0) * (std::f64::consts::PI / 8.0).tan();
        parts.push((
            at(R * a.cos(), R * a.sin(), T + (H - T) / 2.0, a),
            Shape::Cuboid {
                half_extents: [T / 2.0, side / 2.0, (H - T) / 2.0],
            },
        ));
    }
    Shape::Compound(parts)
}

fn pick_cup(b: &mut Builder, variation: u32) -> (String, Vec<KeyframeAction>, Success) {
    let mut cups = Vec::new();
    for k in 0..2 {
        let (x, y) = b.spot(0.07);
        let (cname, c) = color(k + 2);
        let spec = ObjectSpec {
            mass: MassSpec::Kilograms(0.08),
            friction: 0.8,
            ..ObjectSpec::new(format!("{cname}_cup"), cup_shape(), at(x, y, TABLE_Z, 0.0))
        };
        cups.push((b.add(spec, c), x, y, cname));
    }
    let (name, x, y, cname) = cups[variation as usize].clone();
    let other = cups[1 - variation as usize].0.clone();
    // Grasp the walls at mid-height (the cup is round: any yaw will do; face the robot).
    let yaw = y.atan2(x);
    let grasp = down(x, y, TABLE_Z + 0.04, yaw);
    let up = |p: &Pose, dz: f64| Translation3::new(0.0, 0.0, dz) * p;
    let expert = vec![
        key(up(&grasp, 0.12), true, false),
        key(grasp, false, false),
        key(up(&grasp, 0.15), false, true),
    ];
    let success = Success::Lifted {
        object: name,
        min_z: TABLE_Z + 0.10,
        stay: vec![other],
        stay_below: TABLE_Z + 0.01,
    };
    (format!("pick up the {cname} cup"), expert, success)
}

fn stack_blocks(b: &mut Builder, variation: u32) -> (String, Vec<KeyframeAction>, Success) {
    const SIZE: f64 = 0.05;
    let n = 2 + variation as usize; // blocks to stack on the base
    let (bx, by) = b.spot(0.05);
    let base_yaw = b.yaw();
    let base = b.add(
        cube(
            "base_block",
            SIZE,
            0.2,
            at(bx, by, TABLE_Z + SIZE / 2.0, base_yaw),
        ),
        [90, 90, 95],
    );
    let mut tower = vec![base];
    let mut expert = Vec::new();
    for k in 0..n {
        let (x, y) = b.spot(0.045);
        let yaw = b.yaw();
        let (cname, c) = color(k);
        let name = b.add(
            cube(
                &format!("{cname}_block"),
                SIZE,
                0.1,
                at(x, y, TABLE_Z + SIZE / 2.0, yaw),
            ),
            c,
        );
        let grasp = down(x, y, TABLE_Z + SIZE / 2.0, square_yaw(yaw));
        let level = (k + 1) as f64;
        let place = down(
            bx,
            by,
            TABLE_Z + SIZE / 2.0 + level * SIZE + 0.004,
            square_yaw(base_yaw),
        );
        expert.extend(pick_and_place(grasp, place, 0.10 + level * SIZE));
        tower.push(name);
    }
    let success = Success::Stacked {
        objects: tower,
        spacing: SIZE,
        tolerance: 0.015,
    };
    (
        format!("stack {n} blocks on the grey block"),
        expert,
        success,
    )
}

/// An open box 18 × 18 cm inside, walls 6 cm high.
fn box_shape() -> Shape {
    const HALF: f64 = 0.09;
    const WALL: f64 = 0.01;
    const H: f64 = 0.06;
    let mut parts = vec![(
        Pose::translation(0.0, 0.0, WALL / 2.0),
        Shape::Cuboid {
            half_extents: [HALF + WALL, HALF + WALL, WALL / 2.0],
        },
    )];
    for (dx, dy, hx, hy) in [
        (HALF + WALL / 2.0, 0.0, WALL / 2.0, HALF + WALL),
        (-HALF - WALL / 2.0, 0.0, WALL / 2.0, HALF + WALL),
        (0.0, HALF + WALL / 2.0, HALF, WALL / 2.0),
        (0.0, -HALF - WALL / 2.0, HALF, WALL / 2.0),
    ] {
        parts.push((
            Pose::translation(dx, dy, WALL + (H - WALL) / 2.0),
            Shape::Cuboid {
                half_extents: [hx, hy, (H - WALL) / 2.0],
            },
        ));
    }
    Shape::Compound(parts)
}

fn put_in_box(b: &mut Builder, variation: u32) -> (String, Vec<KeyframeAction>, Success) {
    let (bx, by) = b.spot(0.14);
    let box_spec = ObjectSpec {
        fixed: true,
        ..ObjectSpec::new("box", box_shape(), at(bx, by, TABLE_Z, 0.0))
    };
    b.add(box_spec, [120, 90, 60]);
    let mut items = Vec::new();
    for k in 0..2 {
        let (x, y) = b.spot(0.04);
        let (cname, c) = color(k * 3);
        let spec = ObjectSpec {
            mass: MassSpec::Kilograms(0.08),
            ..ObjectSpec::new(
                format!("{cname}_cylinder"),
                Shape::Cylinder {
                    radius: 0.022,
                    half_height: 0.03,
                },
                at(x, y, TABLE_Z + 0.03, 0.0),
            )
        };
        items.push((b.add(spec, c), x, y, cname));
    }
    let (name, x, y, cname) = items[variation as usize].clone();
    let yaw = y.atan2(x);
    let grasp = down(x, y, TABLE_Z + 0.035, yaw);
    // Release 2 cm above the box floor: the cylinder drops into the box.
    let place = down(bx, by, TABLE_Z + 0.01 + 0.03 + 0.02 + 0.005, yaw);
    let expert = pick_and_place(grasp, place, 0.14);
    let success = Success::Inside {
        object: name,
        center: [bx, by],
        half_extent: [0.09, 0.09],
        max_z: TABLE_Z + 0.06,
    };
    (
        format!("put the {cname} cylinder in the box"),
        expert,
        success,
    )
}

fn lid_on_jar(b: &mut Builder, variation: u32) -> (String, Vec<KeyframeAction>, Success) {
    const JAR_R: f64 = 0.04;
    const JAR_H: f64 = 0.1;
    const LID_R: f64 = 0.032;
    const LID_T: f64 = 0.02;
    let mut jars = Vec::new();
    for k in 0..2 {
        let (x, y) = b.spot(JAR_R);
        let (cname, c) = color(k + 4);
        let spec = ObjectSpec {
            fixed: true,
            ..ObjectSpec::new(
                format!("{cname}_jar"),
                Shape::Cylinder {
                    radius: JAR_R,
                    half_height: JAR_H / 2.0,
                },
                at(x, y, TABLE_Z + JAR_H / 2.0, 0.0),
            )
        };
        jars.push((b.add(spec, c), x, y, cname));
    }
    // The open hand spans 20 cm across the lid: keep the jars out of its way.
    let (lx, ly) = b.spot(0.1);
    let lid_spec = ObjectSpec {
        mass: MassSpec::Kilograms(0.05),
        friction: 0.8,
        ..ObjectSpec::new(
            "lid",
            Shape::Cylinder {
                radius: LID_R,
                half_height: LID_T / 2.0,
            },
            at(lx, ly, TABLE_Z + LID_T / 2.0, 0.0),
        )
    };
    let lid = b.add(lid_spec, [230, 230, 230]);
    let (_, jx, jy, cname) = jars[variation as usize].clone();
    let yaw = ly.atan2(lx);
    let grasp = down(lx, ly, TABLE_Z + LID_T / 2.0 + 0.004, yaw);
    let place = down(jx, jy, TABLE_Z + JAR_H + LID_T / 2.0 + 0.008, yaw);
    let expert = pick_and_place(grasp, place, 0.16);
    let success = Success::OnTop {
        object: lid,
        target: [jx, jy, TABLE_Z + JAR_H + LID_T / 2.0],
        tolerance: 0.012,
    };
    (format!("put the lid on the {cname} jar"), expert, success)
}

/// The object names of an instance, by label.
pub fn labels(instance: &TaskInstance) -> BTreeMap<u16, String> {
    instance
        .objects
        .iter()
        .map(|o| (o.label, o.spec.name.clone()))
        .collect()
}

/// The outcome of running an instance's expert in physics.
#[derive(Debug, Clone)]
pub struct ExpertRun {
    /// The execution (keyframe reports and the recorded trajectory).
    pub execution: drema_sim::execute::Execution,
    /// `Ok` when the task was solved, else why not.
    pub success: Result<(), String>,
    /// The scene after the run.
    pub final_objects: ObjectStates,
}

/// Seconds the scene settles after the last keyframe before success is checked.
pub use drema_sim::execute::SETTLE_S;

/// Executes the expert's keyframes on a fresh scene, lets it settle, checks success.
pub fn run_expert(
    instance: &TaskInstance,
    options: &drema_sim::execute::ExecutionOptions,
) -> Result<ExpertRun, SimError> {
    let mut scene = instance.build_scene()?;
    let execution = drema_sim::execute::execute_keyframes(&mut scene, &instance.expert, options)?;
    scene.step_n((SETTLE_S / scene.timestep()).round() as usize);
    let success = if let Some(k) = execution.keyframes.iter().find(|k| !k.outcome.reached()) {
        Err(format!("keyframe {} not reached: {:?}", k.index, k.outcome))
    } else {
        instance.check(&scene)
    };
    Ok(ExpertRun {
        execution,
        success,
        final_objects: scene.object_poses(),
    })
}

/// Expert success over `episodes` seeds (`seed`, `seed + 1`, …, variations cycling).
#[derive(Debug, Clone, Serialize)]
pub struct ExpertSuccess {
    /// Task.
    pub task: TaskKind,
    /// Placement distribution.
    pub placement: Placement,
    /// Episodes run.
    pub episodes: usize,
    /// Episodes solved.
    pub solved: usize,
    /// Failures as (seed, variation, reason).
    pub failures: Vec<(u64, u32, String)>,
}

/// Runs the expert of `task` on `episodes` instances.
pub fn expert_success(
    task: TaskKind,
    episodes: usize,
    seed: u64,
    placement: Placement,
    robot: &Arc<TaskRobot>,
) -> Result<ExpertSuccess, SimError> {
    let options = drema_sim::execute::ExecutionOptions {
        record_stride: 1_000_000,
        ..Default::default()
    };
    let mut solved = 0;
    let mut failures = Vec::new();
    for i in 0..episodes {
        let s = seed + i as u64;
        let variation = i as u32 % task.variations();
        let instance = task
            .instance(variation, s, placement)
            .with_robot(robot.clone());
        match run_expert(&instance, &options)?.success {
            Ok(()) => solved += 1,
            Err(reason) => failures.push((s, variation, reason)),
        }
    }
    Ok(ExpertSuccess {
        task,
        placement,
        episodes,
        solved,
        failures,
    })
}
