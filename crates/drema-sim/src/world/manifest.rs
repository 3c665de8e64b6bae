//! `world.json`, the world model's manifest: its records (table, objects, robot, cameras,
//! coverage, build) as serde types, versioned.

use drema_core::camera::{CameraFrame, PinholeIntrinsics};
use drema_core::geometry::PoseRecord;
use serde::{Deserialize, Serialize};

/// Instance label of the robot in masks and Gaussian labels (objects are 1, 2, …; the table and
/// background 0).
pub const ROBOT_LABEL: u16 = 1000;

/// The manifest's `format` string.
pub const WORLD_FORMAT: &str = "drema.world";
/// The manifest version this build writes and reads.
pub const WORLD_VERSION: u32 = 1;

/// `world.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WorldManifest {
    /// Always [`WORLD_FORMAT`].
    pub format: String,
    /// [`WORLD_VERSION`].
    pub version: u32,
    /// drema version that wrote it.
    pub drema_version: String,
    /// The scan it was built from (as given to `build`), its task and instruction.
    pub source: SourceRecord,
    /// The table slab.
    pub table: TableRecord,
    /// The objects, label order (labels 1, 2, …).
    pub objects: Vec<ObjectRecord>,
    /// Background Gaussians PLY (world frame).
    pub background: String,
    /// The robot, when the scan had one.
    pub robot: Option<RobotRecord>,
    /// The scan's cameras (one per view).
    pub scan_cameras: Vec<CameraRecord>,
    /// Per policy camera, the fraction of its pixels the world model covers (alpha > 0.5).
    pub coverage: Vec<CoverageRecord>,
    /// How it was built.
    pub build: BuildRecord,
}

/// Where a world model came from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SourceRecord {
    /// Scan file as given.
    pub scan: String,
    /// Task name from the scan's metadata.
    pub task: String,
    /// Language instruction from the scan's metadata.
    pub instruction: String,
    /// Trained splats PLY given with `--splats`, if any.
    pub splats: Option<String>,
}

/// The table: plane `n·x + d = 0` (n unit, pointing up, world frame), the convex hull of its
/// points on that plane (world, metres, counter-clockwise seen from above) and the slab below.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TableRecord {
    /// `[nx, ny, nz, d]`.
    pub plane: [f64; 4],
    /// Hull vertices on the plane.
    pub hull: Vec<[f64; 3]>,
    /// Slab thickness below the plane, metres.
    pub thickness: f64,
    /// Coulomb friction.
    pub friction: f64,
    /// Fraction of the RANSAC sample on the plane.
    pub inlier_fraction: f64,
}

/// One object.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObjectRecord {
    /// Unique name (the scan's mask label name when it has one, else `object_N`).
    pub name: String,
    /// Instance label in renders (1-based).
    pub label: u16,
    /// Gaussians PLY, object frame.
    pub gaussians: String,
    /// Closed surface mesh OBJ, object frame.
    pub mesh: String,
    /// Convex collider parts OBJ (one `o` group per part), object frame.
    pub collider: String,
    /// `T_world_object` at scan time (position = volume centroid).
    pub pose: PoseRecord,
    /// Mass, kg (density × mesh volume unless configured).
    pub mass: f64,
    /// Mesh volume, m³.
    pub volume: f64,
    /// Coulomb friction.
    pub friction: f64,
    /// Restitution.
    pub restitution: f64,
    /// Never moves.
    pub fixed: bool,
    /// Takes part in contacts (flat markers do not).
    pub collidable: bool,
    /// Seconds its reconstruction took.
    pub build_seconds: f64,
    /// Fraction of its mesh's surface some scan view observed (0–1); the rest was completed
    /// by extrusion of its observed footprint to the table. Absent for flat markers (a prism
    /// under their seen top) and for worlds built before it was recorded.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub observed_fraction: Option<f64>,
    /// Fraction of the scan views' sightings of its surface that saw through it (0: every
    /// view agrees it is there; over 0.5 and the build made it background as a phantom).
    /// Absent for flat markers and worlds built before it was recorded.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub seen_through: Option<f64>,
}

/// The robot.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotRecord {
    /// URDF file.
    pub urdf: String,
    /// `T_world_base`.
    pub base: PoseRecord,
    /// Joint names at scan time.
    pub joint_names: Vec<String>,
    /// Joint positions at scan time (rad or m).
    pub joint_positions: Vec<f64>,
    /// Gaussians PLY: each Gaussian in its link's frame, its label the index into `links`.
    pub gaussians: String,
    /// Link names by Gaussian label.
    pub links: Vec<String>,
    /// How drema drives the robot (base, TCP, arm joints, gripper, rest, gains); absent in
    /// worlds built before descriptions, which drive the URDF as the bundled Panda's.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub description: Option<crate::robot::RobotDescription>,
    /// Per link: how much of it the scan (or robot appearance asset) saw and how many
    /// Gaussians were completed from the URDF's visual geometry.
    #[serde(default)]
    pub link_coverage: Vec<LinkCoverage>,
}

/// How much of one link the scan saw, and where its Gaussians came from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LinkCoverage {
    /// URDF link name.
    pub link: String,
    /// Fraction of the link's visual surface with a scan (or asset) Gaussian within the cover
    /// radius, 0–1 (1 for a link without visual geometry).
    pub seen_fraction: f64,
    /// Gaussians that came from the scan or the asset.
    pub seen_gaussians: usize,
    /// Gaussians sampled from the URDF's visual geometry where nothing was seen.
    pub urdf_gaussians: usize,
    /// Where the colour of the URDF Gaussians came from: `seen` (the median colour of the
    /// link's seen Gaussians), `material` (texture or material colour, scaled by the
    /// brightness gain measured on the seen links) or `none` (no URDF Gaussians).
    pub fill_color: String,
}

/// A pinhole camera (no distortion is kept: scans are undistorted on input).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraRecord {
    /// Name.
    pub name: String,
    /// `T_world_camera` (OpenCV optical frame).
    pub pose: PoseRecord,
    /// Focal lengths and principal point, pixels.
    pub fx: f64,
    /// See `fx`.
    pub fy: f64,
    /// See `fx`.
    pub cx: f64,
    /// See `fx`.
    pub cy: f64,
    /// Image size, pixels.
    pub width: u32,
    /// See `width`.
    pub height: u32,
}

impl CameraRecord {
    /// The record of `camera`.
    pub fn of(camera: &CameraFrame) -> Self {
        let k = &camera.intrinsics;
        Self {
            name: camera.name.clone(),
            pose: PoseRecord::from_pose(&camera.t_world_camera),
            fx: k.fx,
            fy: k.fy,
            cx: k.cx,
            cy: k.cy,
            width: camera.width,
            height: camera.height,
        }
    }

    /// Back to a camera frame.
    pub fn to_camera(&self) -> Result<CameraFrame, String> {
        Ok(CameraFrame {
            name: self.name.clone(),
            t_world_camera: self.pose.to_pose().map_err(|e| e.to_string())?,
            intrinsics: PinholeIntrinsics::new(self.fx, self.fy, self.cx, self.cy),
            width: self.width,
            height: self.height,
        })
    }
}

/// Coverage of one policy camera.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CoverageRecord {
    /// Camera name.
    pub camera: String,
    /// Fraction of pixels with rendered alpha > 0.5, 0–1.
    pub fraction: f64,
}

fn one_posture() -> usize {
    1
}

/// Build settings and timing.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BuildRecord {
    /// Wall time of the whole build, seconds.
    pub seconds: f64,
    /// Views used.
    pub views: usize,
    /// Whether objects came from the scan's masks (else from clustering).
    pub from_masks: bool,
    /// Distinct robot postures the views were taken at (more than 1: the arm moved during the
    /// scan, as in a wrist scan, and each view was posed at its own joint state).
    #[serde(default = "one_posture")]
    pub robot_postures: usize,
    /// TSDF voxel, metres.
    pub tsdf_voxel: f64,
    /// Object Gaussian voxel, metres.
    pub object_voxel: f64,
    /// Background Gaussian voxel, metres.
    pub background_voxel: f64,
    /// Warnings the build printed.
    pub warnings: Vec<String>,
    /// The photometric optimisation, when the build ran one (`build --optimize`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub optimize: Option<OptimizeRecord>,
    /// The hand–eye refinement of a wrist scan, when the scan's camera rides on the robot.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub hand_eye: Option<HandEyeRecord>,
    /// Still cameras whose frames from one pose were merged into one view each (step 1a).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub still_cameras: Vec<StillCameraRecord>,
    /// Fixed cameras' poses refined against the robot (step 2c), one per refined view.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub camera_corrections: Vec<CameraCorrectionRecord>,
}

/// What the refinement of a fixed camera's pose against the robot found (`build`, step 2c).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraCorrectionRecord {
    /// The camera.
    pub camera: String,
    /// The correction `T_recorded⁻¹ · T_refined` in the camera frame: translation, metres.
    pub translation: [f64; 3],
    /// … and rotation, URDF roll, pitch, yaw, radians.
    pub rpy: [f64; 3],
    /// Its length, metres, and angle, radians.
    pub distance: f64,
    /// See `distance`.
    pub angle: f64,
    /// RMS distance of the camera's robot pixels to the robot's surface before and after,
    /// metres.
    pub rms_before: f64,
    /// See `rms_before`.
    pub rms_after: f64,
    /// Robot pixels compared.
    pub points: usize,
    /// Whether the view was posed with the refined pose.
    pub applied: bool,
}

/// A still camera of the scan: its frames and the views they were merged into (`build`,
/// step 1a: per pixel the median depth, the mean colour, the most frequent label).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StillCameraRecord {
    /// The camera.
    pub camera: String,
    /// Frames it recorded.
    pub frames: usize,
    /// Views they became (one per still pose).
    pub views: usize,
}

/// What the hand–eye (or mount) refinement of a moving camera's scan found (`build`, step 2b).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HandEyeRecord {
    /// The link the camera rides on, or `camera <name> mount` for a moving camera on no link.
    pub link: String,
    /// The correction `X_published⁻¹ · X_refined` in the camera frame: translation, metres.
    pub translation: [f64; 3],
    /// … and rotation, URDF roll, pitch, yaw, radians.
    pub rpy: [f64; 3],
    /// Its length, metres, and angle, radians.
    pub distance: f64,
    /// See `distance`.
    pub angle: f64,
    /// RMS depth disagreement between neighbouring views before and after, metres.
    pub rms_before: f64,
    /// See `rms_before`.
    pub rms_after: f64,
    /// View pairs compared.
    pub pairs: usize,
    /// Whether the views were posed with the refined transform.
    pub applied: bool,
}

fn applied(applied: bool) -> &'static str {
    if applied {
        ", applied"
    } else {
        ", not applied"
    }
}

impl HandEyeRecord {
    /// One line for people: the link, the correction, the views' disagreement before and
    /// after, and whether it was applied.
    pub fn summary(&self) -> String {
        format!(
            "{}: correction {:.2} mm, {:.3}° over {} view pairs (depth disagreement {:.2} → {:.2} mm RMS){}",
            self.link,
            self.distance * 1e3,
            self.angle.to_degrees(),
            self.pairs,
            self.rms_before * 1e3,
            self.rms_after * 1e3,
            applied(self.applied)
        )
    }
}

impl CameraCorrectionRecord {
    /// One line for people: the camera, the correction, its robot pixels' distance to the
    /// robot's surface before and after, and whether it was applied.
    pub fn summary(&self) -> String {
        format!(
            "{} against the robot ({} pixels): correction {:.2} mm, {:.3}° (distance to its surface {:.2} → {:.2} mm RMS){}",
            self.camera,
            self.points,
            self.distance * 1e3,
            self.angle.to_degrees(),
            self.rms_before * 1e3,
            self.rms_after * 1e3,
            applied(self.applied)
        )
    }
}

impl StillCameraRecord {
    /// One line for people: the camera's frames and the views they became.
    pub fn summary(&self) -> String {
        let s = if self.views == 1 { "" } else { "s" };
        format!(
            "camera {}: {} frames from {} still pose{s} merged into {} view{s} (median depth)",
            self.camera, self.frames, self.views, self.views
        )
    }
}

/// What the photometric optimisation of a build did and measured.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OptimizeRecord {
    /// Iterations (one view each).
    pub iterations: usize,
    /// Wall time of the optimisation, seconds (the held-out measurements included).
    pub seconds: f64,
    /// Gaussians fitted, before and after density control.
    pub gaussians: (usize, usize),
    /// Views fitted.
    pub train_views: usize,
    /// Views kept out and measured.
    pub held_out_views: usize,
    /// The views were fitted at 1/`downscale` of their resolution.
    pub downscale: u32,
    /// SH degree of the optimised clouds.
    pub sh_degree: usize,
    /// Where it composited ("CPU", "wgpu on …"; empty in manifests written before it was
    /// recorded).
    #[serde(default)]
    pub compositor: String,
    /// The held-out views before the optimisation (none without held-out views).
    pub before: Option<ViewQuality>,
    /// The held-out views after it.
    pub after: Option<ViewQuality>,
}

impl OptimizeRecord {
    /// `N held-out views: PSNR a → b dB, SSIM …, depth error … mm`, or none without
    /// held-out views.
    pub fn held_out_summary(&self) -> Option<String> {
        let (b, a) = (self.before.as_ref()?, self.after.as_ref()?);
        Some(format!(
            "{} held-out views: PSNR {:.2} → {:.2} dB, SSIM {:.3} → {:.3}, depth error {:.1} → {:.1} mm",
            self.held_out_views,
            b.psnr,
            a.psnr,
            b.ssim,
            a.ssim,
            b.depth_error * 1e3,
            a.depth_error * 1e3
        ))
    }
}

/// Image quality of renders against views, averaged over the views.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ViewQuality {
    /// PSNR of the colour, dB (over every pixel).
    pub psnr: f64,
    /// SSIM of the colour (11×11 Gaussian window, σ 1.5).
    pub ssim: f64,
    /// Mean absolute depth error, metres, where the view has depth and the render's alpha is
    /// above 0.5.
    pub depth_error: f64,
}
