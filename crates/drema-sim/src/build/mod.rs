//! `build` (real2sim): from an RGB-D scan in the episode format to an object-centric world model
//! ([`crate::world`]). The steps, in order:
//!
//! 1. **Views**: every camera observation with RGB and depth; too few views, a view without
//!    depth, or camera poses that do not agree with their neighbours (depth reprojected into the
//!    next view) refuse the scan with a [`BuildError`] naming the file and the view. A still
//!    camera's frames from one pose are merged into one view first (`still`: median depth,
//!    mean colour, most frequent label), so a rig of three or four fixed cameras builds.
//! 2. **Robot**: the URDF (the scan's attachment, else the bundled Panda) posed at the scan's
//!    joint state; back-projected points within `robot_margin` of its link geometry are the
//!    robot's, not the scene's. A moving camera's hand–eye (or mount) transform is refined
//!    against the views' depth first, and a rig of fixed cameras' poses against the robot's
//!    URDF surface (`extrinsics`) (`handeye`, [`BuildOptions::refine_hand_eye`]).
//! 3. **Table**: RANSAC plane (seeded) on the remaining points, refined by least squares; the
//!    convex hull of its inliers is the slab's outline.
//! 4. **Objects**: from the scan's instance masks (any segmenter: per-view labels are matched
//!    across views by 3D overlap, so they need not agree) or, without masks, by Euclidean
//!    clustering of the points above the table on a voxel grid; both give per-view object-label
//!    images.
//! 5. **Per object**: TSDF fusion of its masked depth (other pixels carve free space), marching
//!    cubes, cut at the table plane so the unseen bottom is closed flat against the table;
//!    convex decomposition (parry's VHACD) for the collider; mass = density × volume; surfel
//!    Gaussians from its pixels, fused by voxel downsampling. Flat markers (lower than
//!    `flat_height`) become fixed, non-colliding thin prisms.
//! 6. **Background and robot Gaussians**: the remaining pixels, minus the neighbourhoods of the
//!    objects and the robot; the robot's pixels go to the nearest link, in that link's frame.
//!    Or, with `splats`, a trained 3DGS/2DGS cloud is split the same way by multi-view mask
//!    voting.
//!    Then the table is completed where the scan never saw it, and the robot's links from the
//!    URDF's visual geometry. With [`BuildOptions::optimize`] (`build --optimize`), every
//!    Gaussian is then fitted photometrically to the scan's views — objects in their frames,
//!    the background in the world's, the robot in its link frames at each view's joint state
//!    — with every 8th view held out and measured before and after.
//! 7. **Coverage** of each policy camera by the finished model.
//!
//! One file per step — `still`, `views`, `robot`, `handeye`, `extrinsics`, `table`, `segment`, `objects`, `gaussians`,
//! `optimize`, `coverage` — with `options` (settings, events, errors) beneath them and `pipeline` (the
//! [`build`] that runs them in order) above.

mod appearance;
mod asset;
mod coverage;
mod extrinsics;
mod fill;
mod gaussians;
mod handeye;
mod objects;
mod optimize;
mod options;
mod pipeline;
mod robot;
mod segment;
mod still;
mod table;
mod views;

pub use asset::robot_appearance;
pub use coverage::coverage;
pub use objects::seen_through;
pub use options::{BuildError, BuildEvent, BuildOptions, BuildStage, OptimizeOptions};
pub use pipeline::build;
