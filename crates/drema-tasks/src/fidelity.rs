//! How much imagined observations look like the camera's: every frame of an imagined episode
//! against the reality renderer's frame of the same physical state (the episode's recorded
//! object poses and robot links; the table moved with environment transforms), per policy
//! camera, wrist included. PSNR and SSIM of the colour, IoU of the robot's and the objects'
//! masks, and the fraction of pixels where the camera sees something but the imagined frame
//! has no depth.
//!
//! Fixed rules: PSNR and SSIM count only pixels where the reality frame has depth (the sky is
//! excluded); SSIM is the mean over 7×7 box windows of the luma (Rec. 709 weights,
//! C1 = (0.01·255)², C2 = (0.03·255)²) centred on such pixels; mask IoUs leave out a one-pixel
//! band on either side of the reality mask's edges, because the reality renderer samples one
//! ray per pixel (hard edges) while splats blend (soft edges) — the anti-aliasing difference
//! of the two renderers, not a geometric error.

use std::collections::BTreeMap;
use std::path::Path;

use drema_core::episode::{Episode, ObjectStates};
use drema_core::format::EpisodeReader;
use drema_core::geometry::Pose;
use drema_core::image::{DepthImage, MaskImage, RgbImage};
use drema_core::transform::EquivariantTransform;
use drema_sim::build::{BuildOptions, build};
use drema_sim::imagine::{GenerateOptions, candidates, imagine_candidate, prepare_demo};
use drema_sim::world::WorldModel;
use serde::Serialize;

use crate::reality::render as reality_render;
use crate::record::{RecordOptions, ScanOptions, SceneView, record_demo, record_scan};
use crate::tasks::{Placement, ROBOT_LABEL, TaskInstance, TaskKind};

/// One imagined frame against its reality frame.
#[derive(Debug, Clone, Serialize)]
pub struct FrameFidelity {
    /// Candidate id in the demo's grid (0 = identity).
    pub candidate: u32,
    /// `identity`, `environment` or `object_rotation`.
    pub transform: String,
    /// Snapshot: 0 before the first keyframe, k after keyframe k − 1.
    pub snapshot: usize,
    /// Policy camera.
    pub camera: String,
    /// What was measured.
    #[serde(flatten)]
    pub measures: FrameMeasures,
}

/// Means over a group of frames.
#[derive(Debug, Clone, Serialize)]
pub struct FidelitySummary {
    /// Policy camera.
    pub camera: String,
    /// Transform kind (as in [`FrameFidelity::transform`]).
    pub transform: String,
    /// Frames in the group.
    pub frames: usize,
    /// Mean PSNR, dB.
    pub psnr: f64,
    /// Mean PSNR without the robot's pixels, dB.
    pub psnr_without_robot: f64,
    /// Mean SSIM.
    pub ssim: f64,
    /// Mean and lowest robot-mask IoU.
    pub robot_iou: Option<f64>,
    /// See `robot_iou`.
    pub robot_iou_min: Option<f64>,
    /// Mean object-mask IoU.
    pub object_iou: Option<f64>,
    /// Mean fraction of seen pixels without imagined depth.
    pub depth_missing: f64,
    /// Mean over the group's frames of (identity PSNR − this PSNR) at the same snapshot and
    /// camera, dB (0 for the identity itself).
    pub psnr_drop: f64,
}

/// A whole measurement.
#[derive(Debug, Clone, Serialize)]
pub struct FidelityReport {
    /// Task name.
    pub task: String,
    /// Scan views that circle the robot (0: the scan never looks at the raised arm).
    pub robot_views: usize,
    /// Whether the build completed the robot and the table.
    pub complete_robot: bool,
    /// See `complete_robot`.
    pub fill_table: bool,
    /// Every frame.
    pub frames: Vec<FrameFidelity>,
    /// Per camera and transform kind.
    pub summary: Vec<FidelitySummary>,
    /// Build warnings (coverage of robot links among them).
    pub build_warnings: Vec<String>,
}

/// Why a measurement could not be made.
#[derive(Debug, thiserror::Error)]
pub enum FidelityError {
    /// Scene, recording or physics.
    #[error(transparent)]
    Sim(#[from] drema_sim::SimError),
    /// The build.
    #[error(transparent)]
    Build(#[from] drema_sim::build::BuildError),
    /// Imagining.
    #[error(transparent)]
    Generate(#[from] drema_sim::imagine::GenerateError),
    /// Reading an imagined episode back.
    #[error(transparent)]
    Format(#[from] drema_core::format::FormatError),
    /// Anything else.
    #[error("{0}")]
    Other(String),
}

fn kind(t: &EquivariantTransform) -> &'static str {
    match t {
        EquivariantTransform::Identity => "identity",
        EquivariantTransform::Environment { .. } => "environment",
        EquivariantTransform::ObjectRotation { .. } => "object_rotation",
    }
}

/// Pixels on either side of an edge of `mask`'s class `inside` (4-neighbourhood).
fn edge_band(inside: &[bool], w: usize, h: usize) -> Vec<bool> {
    let mut band = vec![false; w * h];
    for y in 0..h {
        for x in 0..w {
            let i = y * w + x;
            let differs = |j: usize| inside[j] != inside[i];
            if (x > 0 && differs(i - 1))
                || (x + 1 < w && differs(i + 1))
                || (y > 0 && differs(i - w))
                || (y + 1 < h && differs(i + w))
            {
                band[i] = true;
            }
        }
    }
    band
}

/// IoU of `a` (imagined) and `b` (reality) outside `b`'s edge band; `None` when both are empty.
fn iou(a: &[bool], b: &[bool], w: usize, h: usize) -> Option<f64> {
    let band = edge_band(b, w, h);
    let (mut inter, mut union) = (0usize, 0usize);
    for i in 0..a.len() {
        if band[i] {
            continue;
        }
        inter += usize::from(a[i] && b[i]);
        union += usize::from(a[i] || b[i]);
    }
    (union > 0).then(|| inter as f64 / union as f64)
}

fn luma(rgb: &RgbImage) -> Vec<f64> {
    rgb.data()
        .chunks_exact(3)
        .map(|p| 0.2126 * p[0] as f64 + 0.7152 * p[1] as f64 + 0.0722 * p[2] as f64)
        .collect()
}

/// PSNR (dB) of `a` against `b` over `valid` pixels (255 peak; 99 dB when identical).
pub fn psnr(a: &RgbImage, b: &RgbImage, valid: &[bool]) -> f64 {
    match crate::quality::mean_squared_error(a, b, Some(valid)) {
        None => f64::NAN,
        Some(mse) if mse <= 0.0 => 99.0,
        Some(mse) => 10.0 * (255.0 * 255.0 / mse).log10(),
    }
}

/// Mean SSIM of the luma of `a` against `b` over 7×7 windows centred on `valid` pixels.
pub fn ssim(a: &RgbImage, b: &RgbImage, valid: &[bool]) -> f64 {
    let (w, h) = (a.width() as usize, a.height() as usize);
    let (la, lb) = (luma(a), luma(b));
    let (c1, c2) = ((0.01f64 * 255.0).powi(2), (0.03f64 * 255.0).powi(2));
    let (mut sum, mut n) = (0.0, 0usize);
    for y in 3..h.saturating_sub(3) {
        for x in 3..w.saturating_sub(3) {
            if !valid[y * w + x] {
                continue;
            }
            let (mut ma, mut mb, mut va, mut vb, mut cov) = (0.0, 0.0, 0.0, 0.0, 0.0);
            for dy in 0..7 {
                for dx in 0..7 {
                    let i = (y + dy - 3) * w + x + dx - 3;
                    ma += la[i];
                    mb += lb[i];
                }
            }
            ma /= 49.0;
            mb /= 49.0;
            for dy in 0..7 {
                for dx in 0..7 {
                    let i = (y + dy - 3) * w + x + dx - 3;
                    let (da, db) = (la[i] - ma, lb[i] - mb);
                    va += da * da;
                    vb += db * db;
                    cov += da * db;
                }
            }
            let (va, vb, cov) = (va / 48.0, vb / 48.0, cov / 48.0);
            sum += ((2.0 * ma * mb + c1) * (2.0 * cov + c2))
                / ((ma * ma + mb * mb + c1) * (va + vb + c2));
            n += 1;
        }
    }
    if n == 0 { f64::NAN } else { sum / n as f64 }
}

/// One frame's measures.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct FrameMeasures {
    /// PSNR of the colour over the pixels with reality depth, dB.
    pub psnr: f64,
    /// The same over the pixels where neither frame shows the robot, dB: the scene without
    /// the arm, whose baked shading follows the scan's posture.
    pub psnr_without_robot: f64,
    /// Mean SSIM of the luma over windows centred on pixels with reality depth.
    pub ssim: f64,
    /// IoU of the robot masks (`None` when neither frame shows the robot).
    pub robot_iou: Option<f64>,
    /// Mean IoU over the objects either frame shows (`None` when none).
    pub object_iou: Option<f64>,
    /// Fraction of the pixels with reality depth that have no imagined depth.
    pub depth_missing: f64,
}

/// Compares one imagined frame with its reality frame; `objects` pairs each object's label in
/// the imagined mask with its label in the reality mask.
pub fn compare_frame(
    imagined: (&RgbImage, &DepthImage, &MaskImage),
    reality: (&RgbImage, &DepthImage, &MaskImage),
    objects: &[(u16, u16)],
) -> FrameMeasures {
    let (w, h) = (reality.0.width() as usize, reality.0.height() as usize);
    let valid: Vec<bool> = reality.1.data().iter().map(|&z| z > 0.0).collect();
    let p = psnr(imagined.0, reality.0, &valid);
    let scene: Vec<bool> = (0..valid.len())
        .map(|i| {
            valid[i] && imagined.2.data()[i] != ROBOT_LABEL && reality.2.data()[i] != ROBOT_LABEL
        })
        .collect();
    let p_scene = psnr(imagined.0, reality.0, &scene);
    let s = ssim(imagined.0, reality.0, &valid);
    let of = |m: &MaskImage, l: u16| -> Vec<bool> { m.data().iter().map(|&v| v == l).collect() };
    let robot = iou(
        &of(imagined.2, ROBOT_LABEL),
        &of(reality.2, ROBOT_LABEL),
        w,
        h,
    );
    let ious: Vec<f64> = objects
        .iter()
        .filter_map(|&(li, lr)| iou(&of(imagined.2, li), &of(reality.2, lr), w, h))
        .collect();
    let object = (!ious.is_empty()).then(|| ious.iter().sum::<f64>() / ious.len() as f64);
    let seen = valid.iter().filter(|v| **v).count();
    let missing = valid
        .iter()
        .zip(imagined.1.data())
        .filter(|(v, z)| **v && z.partial_cmp(&&0.0) != Some(std::cmp::Ordering::Greater))
        .count();
    FrameMeasures {
        psnr: p,
        psnr_without_robot: p_scene,
        ssim: s,
        robot_iou: robot,
        object_iou: object,
        depth_missing: missing as f64 / seen.max(1) as f64,
    }
}

/// Every frame of an imagined `episode` (of `instance`'s scene, built as `world`) against the
/// reality renderer at the same state.
/// With `previews`, each frame is also written there as a PNG (imagined left, reality right)
/// named `<task>_c<candidate>_<camera>_<snapshot>.png`.
pub fn compare_episode(
    instance: &TaskInstance,
    world: &WorldModel,
    episode: &Episode,
    candidate: u32,
    previews: Option<&Path>,
) -> Result<Vec<FrameFidelity>, drema_sim::SimError> {
    let view = SceneView::of(instance)?;
    let transform = episode
        .metadata
        .transform
        .unwrap_or(EquivariantTransform::Identity);
    let t_table = if transform.moves_environment() {
        transform.isometry()
    } else {
        Pose::identity()
    };
    // World-model object frames (volume centroids) → the task's own object frames.
    let initial = world.initial_object_poses();
    let offsets: BTreeMap<String, Pose> = instance
        .objects
        .iter()
        .filter_map(|o| {
            initial
                .get(&o.spec.name)
                .map(|w| (o.spec.name.clone(), w.inverse() * o.spec.pose))
        })
        .collect();
    let imagined_label: BTreeMap<&str, u16> = episode
        .metadata
        .mask_labels
        .iter()
        .map(|(l, n)| (n.as_str(), *l))
        .collect();
    let pairs: Vec<(u16, u16)> = instance
        .objects
        .iter()
        .filter_map(|o| {
            imagined_label
                .get(o.spec.name.as_str())
                .map(|l| (*l, o.label))
        })
        .collect();
    let mut out = Vec::new();
    for (camera, list) in &episode.observations {
        for (snapshot, obs) in list.iter().enumerate() {
            let (Some(rgb), Some(depth), Some(mask)) = (&obs.rgb, &obs.depth, &obs.mask) else {
                continue;
            };
            let Some(step) = episode
                .steps
                .iter()
                .min_by_key(|s| s.time_ns.abs_diff(obs.time_ns))
            else {
                continue;
            };
            let objects: ObjectStates = step
                .objects
                .iter()
                .filter_map(|(n, p)| offsets.get(n).map(|o| (n.clone(), p * o)))
                .collect();
            let items = view.items_at(&objects, &step.links, &t_table);
            let (rr, rd, rm) = reality_render(&obs.camera, &items, &view.options);
            let m = compare_frame((rgb, depth, mask), (&rr, &rd, &rm), &pairs);
            if let Some(dir) = previews {
                let name = format!(
                    "{}_c{candidate}_{camera}_{snapshot}.png",
                    instance.task.name()
                );
                // Previews are for people; a failed write does not spoil the measurement.
                let _ = std::fs::write(
                    dir.join(name),
                    crate::quality::side_by_side(rgb, &rr).to_png(),
                );
            }
            out.push(FrameFidelity {
                candidate,
                transform: kind(&transform).into(),
                snapshot,
                camera: camera.clone(),
                measures: m,
            });
        }
    }
    Ok(out)
}

/// What [`measure`] does.
#[derive(Debug, Clone)]
pub struct FidelityOptions {
    /// The scan (its `robot_views` decide whether the raised arm is ever seen).
    pub scan: ScanOptions,
    /// The build (`complete_robot`, `fill_table` switch this completions).
    pub build: BuildOptions,
    /// How many transformed candidates to compare besides the identity (spread over the grid).
    pub candidates: usize,
    /// Imagining (rendering on).
    pub generate: GenerateOptions,
    /// Folder for side-by-side previews of every frame (imagined left, reality right).
    pub previews: Option<std::path::PathBuf>,
    /// A world model of the task's scene built elsewhere (another build, another version) to
    /// measure instead of scanning and building here.
    pub world: Option<WorldModel>,
}

impl Default for FidelityOptions {
    fn default() -> Self {
        Self {
            scan: ScanOptions::default(),
            build: BuildOptions::default(),
            candidates: 8,
            generate: GenerateOptions::default(),
            previews: None,
            world: None,
        }
    }
}

fn mean(v: impl Iterator<Item = f64>) -> Option<f64> {
    let v: Vec<f64> = v.filter(|x| x.is_finite()).collect();
    (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
}

/// Per camera and transform kind, the means of `frames`.
pub fn summarize(frames: &[FrameFidelity]) -> Vec<FidelitySummary> {
    let identity: BTreeMap<(&str, usize), f64> = frames
        .iter()
        .filter(|f| f.transform == "identity")
        .map(|f| ((f.camera.as_str(), f.snapshot), f.measures.psnr))
        .collect();
    let mut groups: BTreeMap<(String, String), Vec<&FrameFidelity>> = BTreeMap::new();
    for f in frames {
        groups
            .entry((f.camera.clone(), f.transform.clone()))
            .or_default()
            .push(f);
    }
    groups
        .into_iter()
        .map(|((camera, transform), g)| FidelitySummary {
            frames: g.len(),
            psnr: mean(g.iter().map(|f| f.measures.psnr)).unwrap_or(f64::NAN),
            psnr_without_robot: mean(g.iter().map(|f| f.measures.psnr_without_robot))
                .unwrap_or(f64::NAN),
            ssim: mean(g.iter().map(|f| f.measures.ssim)).unwrap_or(f64::NAN),
            robot_iou: mean(g.iter().filter_map(|f| f.measures.robot_iou)),
            robot_iou_min: g
                .iter()
                .filter_map(|f| f.measures.robot_iou)
                .min_by(f64::total_cmp),
            object_iou: mean(g.iter().filter_map(|f| f.measures.object_iou)),
            depth_missing: mean(g.iter().map(|f| f.measures.depth_missing)).unwrap_or(f64::NAN),
            psnr_drop: mean(g.iter().filter_map(|f| {
                identity
                    .get(&(f.camera.as_str(), f.snapshot))
                    .map(|i| i - f.measures.psnr)
            }))
            .unwrap_or(f64::NAN),
            camera,
            transform,
        })
        .collect()
}

/// Scans `task`'s scene (seed 0, variation 0), records the expert's demo, builds the world
/// model, imagines the identity and up to `options.candidates` accepted transformed candidates
/// (spread over the demo's grid) in `work` and compares every frame with reality.
pub fn measure(
    task: TaskKind,
    options: &FidelityOptions,
    work: &Path,
    progress: &mut dyn FnMut(String),
) -> Result<FidelityReport, FidelityError> {
    let instance = task.instance(0, 0, Placement::InDistribution);
    let world = match &options.world {
        Some(w) => w.clone(),
        None => {
            let scan = record_scan(&instance, &options.scan)?;
            progress(format!("{}: scan recorded", task.name()));
            let world = build(&scan, "scan", &options.build, &mut |_| {})?;
            progress(format!("{}: world model built", task.name()));
            world
        }
    };
    let demo = record_demo(&instance, &RecordOptions::default())?;
    demo.success
        .clone()
        .map_err(|e| FidelityError::Other(format!("the expert failed: {e}")))?;
    let context = prepare_demo(&world, "demo", demo.episode, &options.generate)?;
    let grid = candidates(&context, &options.generate, 0);
    let identity = grid
        .iter()
        .position(|c| c.transform == EquivariantTransform::Identity);
    // Identity first, then the others in an order that spreads over the grid.
    let mut order: Vec<usize> = identity.into_iter().collect();
    let rest: Vec<usize> = (0..grid.len()).filter(|i| Some(*i) != identity).collect();
    let stride = (rest.len() / options.candidates.max(1)).max(1);
    for offset in 0..stride {
        order.extend(rest.iter().skip(offset).step_by(stride));
    }
    std::fs::create_dir_all(work.join("episodes"))
        .map_err(|e| FidelityError::Other(format!("{}: {e}", work.display())))?;
    let mut frames = Vec::new();
    let mut accepted = 0;
    for (n, &i) in order.iter().enumerate() {
        if n > 0 && accepted >= options.candidates {
            break;
        }
        let record = imagine_candidate(&world, &context, &grid[i], i, &options.generate, work)?;
        let Some(file) = &record.file else {
            continue;
        };
        let episode = EpisodeReader::open(work.join(file))?.read_episode()?;
        frames.extend(compare_episode(
            &instance,
            &world,
            &episode,
            grid[i].id,
            options.previews.as_deref(),
        )?);
        if n > 0 {
            accepted += 1;
        }
        progress(format!(
            "{}: candidate {} ({}) compared",
            task.name(),
            grid[i].id,
            kind(&grid[i].transform)
        ));
    }
    Ok(FidelityReport {
        task: task.name().into(),
        robot_views: options.scan.robot_views,
        complete_robot: options.build.complete_robot,
        fill_table: options.build.fill_table,
        summary: summarize(&frames),
        frames,
        build_warnings: world.manifest.build.warnings.clone(),
    })
}
