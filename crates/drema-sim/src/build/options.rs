//! What a build is asked to do ([`BuildOptions`], defaults from DESIGN.md and the paper), what it
//! reports while it runs ([`BuildEvent`]) and what it refuses ([`BuildError`]).

use drema_core::camera::CameraFrame;
use drema_splat::cloud::GaussianCloud;

use crate::robot::RobotAppearance;

/// Build settings (defaults from DESIGN.md and the paper where they give one).
#[derive(Debug, Clone)]
pub struct BuildOptions {
    /// Fewest views accepted.
    pub min_views: usize,
    /// With masks, an object must be segmented in at least this many views (mask voting: a
    /// segmenter's spurious blob is one view's).
    pub min_object_views: usize,
    /// Smallest fraction of a view's reprojected depth that must agree with a neighbouring
    /// view for its pose to count as consistent.
    pub min_pose_agreement: f64,
    /// Pixel stride for the point analyses (robot, table, segmentation).
    pub stride: u32,
    /// Use the scan's masks when it has them (else cluster).
    pub use_masks: bool,
    /// RANSAC iterations and inlier distance, metres.
    pub ransac_iterations: usize,
    /// See `ransac_iterations`.
    pub plane_tolerance: f64,
    /// Seed of every random step.
    pub seed: u64,
    /// Table slab thickness, metres.
    pub table_thickness: f64,
    /// Points closer than this to the robot's geometry are the robot's, metres (0.02).
    pub robot_margin: f64,
    /// Background Gaussians closer than this to an object are dropped, metres (0.01).
    pub object_margin: f64,
    /// Clustering: lowest height above the table, metres.
    pub min_object_height: f64,
    /// Clustering voxel, metres.
    pub cluster_voxel: f64,
    /// Clustering: fewest voxels of an object.
    pub min_cluster_voxels: usize,
    /// TSDF voxel and truncation, metres.
    pub tsdf_voxel: f64,
    /// See `tsdf_voxel`.
    pub truncation: f64,
    /// Depth-edge pixels (a neighbour over 1 cm or 2 % away, or a hole) are left out of the
    /// TSDF: real sensors misread them (flying pixels, lateral noise), and carving free space
    /// with them erodes objects.
    pub edge_aware_tsdf: bool,
    /// A pixel another object's mask does not claim, whose point lies where other views'
    /// masks put this object (within 4–8 mm), does not carve this object's TSDF: a segmenter's
    /// eroded border would (mask voting across views).
    pub mask_voting: bool,
    /// Objects lower than this above the table are flat markers, metres.
    pub flat_height: f64,
    /// Gaussian fusion voxel of objects, background and robot, metres.
    pub object_voxel: f64,
    /// See `object_voxel`.
    pub background_voxel: f64,
    /// A background voxel becomes a Gaussian only when this many views saw it (flying pixels
    /// and other one-view depth errors are dropped; surfaces a scan sees are seen many times).
    pub background_views: u32,
    /// Background Gaussians within this of the fitted table plane are put onto it, their flat
    /// axis along its normal (0: left where the depth put them), metres.
    pub table_band: f64,
    /// See `object_voxel`.
    pub robot_voxel: f64,
    /// Object density, kg/m³, for mass = density × volume.
    pub density: f64,
    /// Friction of objects and table.
    pub friction: f64,
    /// Objects (by name) that never move.
    pub fixed_objects: Vec<String>,
    /// Largest number of convex collider parts per object.
    pub max_convex_parts: u32,
    /// Trained Gaussians to use instead of surfels (world frame): split by mask voting.
    pub splats: Option<(String, GaussianCloud)>,
    /// Policy cameras whose coverage is reported.
    pub policy_cameras: Vec<CameraFrame>,
    /// A robot appearance asset (`drema-cli robot`) whose Gaussians replace the scan's robot
    /// Gaussians, with the file it came from.
    pub robot_splats: Option<(String, RobotAppearance)>,
    /// Per-object physical properties (friction, density or mass, restitution, fixed) over
    /// the defaults above; `default` applies to all.
    pub object_props: crate::world::ObjectPropsTable,
    /// An object whose footprint covers more than this fraction of the table, or whose mass
    /// exceeds `max_object_mass`, is implausible: it becomes background, with a warning naming
    /// it (a table or wall a segmenter called an object).
    pub max_footprint_fraction: f64,
    /// See `max_footprint_fraction`, kg.
    pub max_object_mass: f64,
    /// Complete every robot link from the URDF's visual geometry where the scan (or asset)
    /// did not see it (on by default).
    pub complete_robot: bool,
    /// Complete the table plane where the scan never saw it — under objects, around the
    /// robot's base — by nearest-colour fill (on by default).
    pub fill_table: bool,
    /// Folders searched for the `package://` meshes of the scan's URDF before the
    /// environment's roots (`--package-path`).
    pub package_paths: Vec<std::path::PathBuf>,
    /// The photometric optimisation of every Gaussian against the scan's views (step 6d), or
    /// none (the surfel initialisation as it is).
    pub optimize: Option<OptimizeOptions>,
    /// Refine a moving camera's hand–eye transform (or, off the robot, its mount's calibration)
    /// against the views' depth before fusion (step 2b); applied when it moves the camera by
    /// more than 0.3 mm or 0.03° and lowers the views' RMS depth disagreement by over 3 %.
    pub refine_hand_eye: bool,
}

impl Default for BuildOptions {
    fn default() -> Self {
        let policy_cameras = crate::rig::CameraRig::default().fixed_frames();
        Self {
            min_views: 3,
            min_object_views: 3,
            min_pose_agreement: 0.5,
            stride: 2,
            use_masks: true,
            ransac_iterations: 400,
            plane_tolerance: 0.004,
            seed: 0,
            table_thickness: 0.05,
            robot_margin: 0.02,
            refine_hand_eye: true,
            object_margin: 0.01,
            min_object_height: 0.004,
            cluster_voxel: 0.003,
            min_cluster_voxels: 40,
            tsdf_voxel: 0.002,
            truncation: 0.006,
            edge_aware_tsdf: true,
            mask_voting: true,
            flat_height: 0.006,
            object_voxel: 0.002,
            background_voxel: 0.005,
            background_views: 2,
            table_band: 0.006,
            robot_voxel: 0.004,
            density: 700.0,
            friction: 0.5,
            fixed_objects: Vec::new(),
            max_convex_parts: 8,
            splats: None,
            policy_cameras,
            robot_splats: None,
            object_props: Default::default(),
            max_footprint_fraction: 1.0 / 3.0,
            max_object_mass: 5.0,
            complete_robot: true,
            fill_table: true,
            package_paths: Vec::new(),
            optimize: None,
        }
    }
}

/// The stages `build` reports progress in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum BuildStage {
    /// Checking views and camera poses.
    Views,
    /// Robot removal, table plane and segmentation.
    Segmentation,
    /// Meshes, colliders and Gaussians of each object (`done` of `total` objects).
    Objects,
    /// Background and robot Gaussians.
    Background,
    /// The photometric optimisation (`done` of `total` iterations), with `optimize`.
    Optimize,
    /// Coverage of the policy cameras.
    Coverage,
}

/// One progress event.
#[derive(Debug, Clone, serde::Serialize)]
pub struct BuildEvent {
    /// The stage.
    pub stage: BuildStage,
    /// Units of work done in it.
    pub done: usize,
    /// Units in it.
    pub total: usize,
    /// What it is doing, for people.
    pub message: String,
}

/// Why a scan cannot be built.
#[derive(Debug, thiserror::Error)]
pub enum BuildError {
    /// The scan does not have enough views with RGB and depth.
    #[error("{file}: {found} views with RGB and depth, at least {needed} are needed")]
    TooFewViews {
        /// The scan.
        file: String,
        /// Views found.
        found: usize,
        /// Views needed.
        needed: usize,
    },
    /// A view lacks depth or colour.
    #[error("{file}: view {index} of camera {camera} has no {what}")]
    MissingImage {
        /// The scan.
        file: String,
        /// Camera name.
        camera: String,
        /// View index within that camera.
        index: usize,
        /// `depth` or `RGB`.
        what: &'static str,
    },
    /// A view's camera pose disagrees with its neighbours' (its depth does not reproject onto
    /// theirs).
    #[error(
        "{file}: the camera pose of view {view} disagrees with its neighbours: only {:.0} % of its depth reprojects consistently (at least {:.0} % needed)",
        agreement * 100.0,
        threshold * 100.0
    )]
    PosesDisagree {
        /// The scan.
        file: String,
        /// View index (in scan order).
        view: usize,
        /// Its best agreement with a neighbour, 0–1.
        agreement: f64,
        /// The threshold.
        threshold: f64,
    },
    /// No table plane was found.
    #[error("{file}: no table plane: {problem}")]
    NoTable {
        /// The scan.
        file: String,
        /// Why.
        problem: String,
    },
    /// Anything else wrong with the scan.
    #[error("{file}: {problem}")]
    Scan {
        /// The scan.
        file: String,
        /// What is wrong.
        problem: String,
    },
    /// Reading the scan failed.
    #[error(transparent)]
    Format(#[from] drema_core::format::FormatError),
    /// The robot or an object cannot be simulated.
    #[error(transparent)]
    Sim(#[from] crate::SimError),
    /// A Gaussian cloud is bad.
    #[error(transparent)]
    Splat(#[from] drema_splat::SplatError),
}

/// Settings of the photometric optimisation (`build --optimize`).
#[derive(Debug, Clone, PartialEq)]
pub struct OptimizeOptions {
    /// The optimiser: iterations, learning rates, loss weights, density control.
    pub fit: drema_splat::optimize::fit::FitOptions,
    /// Every this many views (the 1st, the 9th, … for 8) is kept out of the fit and measured;
    /// 0 fits every view and measures none.
    pub holdout_every: usize,
    /// SH degree the clouds are raised to (0–3), grown progressively during the fit.
    pub sh_degree: usize,
    /// The views are fitted at 1/`downscale` of their resolution (box-filtered), 1 = full.
    /// Measured on place_cube: at 2, 600 iterations reach 30.1 dB on the full-resolution
    /// held-out views against 35.4 dB for 300 at full resolution in less time — Gaussians
    /// fitted to coarse pixels leave gaps between them at full resolution.
    pub downscale: u32,
}

impl Default for OptimizeOptions {
    fn default() -> Self {
        Self {
            fit: drema_splat::optimize::fit::FitOptions {
                iterations: 300,
                ..drema_splat::optimize::fit::FitOptions::default()
            },
            holdout_every: 8,
            sh_degree: 3,
            downscale: 1,
        }
    }
}
