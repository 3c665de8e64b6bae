//! Sensors as they are: what a real RGB-D camera, its calibration and a segmenter do to the
//! reality renderer's exact frames. Applied to each rendered observation after the render:
//!
//! - **depth** as a structured-light / active-stereo camera (RealSense D4xx-like) measures it:
//!   axial noise σ = `axial`·z², lateral noise (each pixel reads the depth `lateral_px`
//!   pixels off, Gaussian), holes at depth edges (a jump over `edge_jump_m` to a neighbour)
//!   except for the `flying` fraction of those pixels, which read a depth between the two
//!   sides (flying pixels), and holes on dark (luminance < 40) and specular (> 240) pixels
//!   with probabilities `dark_holes` and `specular_holes`;
//! - **hand–eye calibration error**: the recorded camera pose is the true one times a fixed
//!   error of `hand_eye_mm` and `hand_eye_deg` about seeded directions (in the camera frame: for
//!   a camera on the hand this is exactly a wrong hand–eye transform);
//! - **colour**: per frame an exposure gain (σ `exposure`) and per-channel white-balance gains
//!   (σ `white_balance`);
//! - **masks**: exact, none, or an imperfect segmenter's — each object's mask eroded or dilated
//!   by 1–`mask_px` pixels per frame, plus `mask_blobs` spurious blobs (discs of 2–4 px labelled
//!   with one of the frame's objects) per frame.
//!
//! Everything is seeded: the same model, seed and frame index give the same frame.

use drema_core::episode::CameraObservation;
use drema_core::geometry::Pose;
use drema_core::image::{DepthImage, MaskImage, RgbImage};
use nalgebra::{Translation3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

/// What the segmenter gives (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Masks {
    /// The renderer's exact instance masks.
    Exact,
    /// An imperfect segmenter's: eroded or dilated, with spurious blobs.
    Imperfect,
    /// No masks at all (`build` clusters).
    None,
}

/// A sensor model (see the module docs); [`SensorModel::clean`] changes nothing.
#[derive(Debug, Clone, PartialEq)]
pub struct SensorModel {
    /// Axial depth noise: σ = `axial` · z² metres.
    pub axial: f64,
    /// Lateral depth noise: σ of the pixel offset a depth is read from, pixels.
    pub lateral_px: f64,
    /// A depth jump to a 4-neighbour over this makes an edge pixel, metres (0: no edge holes).
    pub edge_jump_m: f64,
    /// Fraction of edge pixels that are flying pixels (a depth between the two sides); the
    /// others are holes.
    pub flying: f64,
    /// Probability of no depth on a dark pixel (luminance < 40).
    pub dark_holes: f64,
    /// Probability of no depth on a specular pixel (luminance > 240).
    pub specular_holes: f64,
    /// Hand–eye calibration error: translation, millimetres.
    pub hand_eye_mm: f64,
    /// Hand–eye calibration error: rotation, degrees.
    pub hand_eye_deg: f64,
    /// σ of the per-frame exposure gain.
    pub exposure: f64,
    /// σ of the per-frame, per-channel white-balance gains.
    pub white_balance: f64,
    /// The masks.
    pub masks: Masks,
    /// Largest erosion or dilation of an imperfect mask, pixels.
    pub mask_px: u32,
    /// Spurious blobs per frame of an imperfect mask.
    pub mask_blobs: u32,
    /// Seed of every random choice.
    pub seed: u64,
}

/// The named sensor models of `--sensor`: `clean`, `realistic` (all perturbations at once) and
/// one perturbation at a time.
pub const SENSOR_NAMES: [&str; 7] = [
    "clean",
    "realistic",
    "depth",
    "hand-eye",
    "colour",
    "segmenter",
    "no-masks",
];

impl SensorModel {
    /// Exact frames, poses and masks.
    pub fn clean() -> Self {
        Self {
            axial: 0.0,
            lateral_px: 0.0,
            edge_jump_m: 0.0,
            flying: 0.0,
            dark_holes: 0.0,
            specular_holes: 0.0,
            hand_eye_mm: 0.0,
            hand_eye_deg: 0.0,
            exposure: 0.0,
            white_balance: 0.0,
            masks: Masks::Exact,
            mask_px: 0,
            mask_blobs: 0,
            seed: 0,
        }
    }

    /// A RealSense-like camera at table-top range with a good calibration and an off-the-shelf
    /// segmenter: σ = 0.004·z², 0.5 px lateral, holes at 2 cm depth edges (30 % flying),
    /// half the dark and specular pixels without depth, 3 mm / 0.3° hand–eye error, 8 %
    /// exposure and 4 % white-balance variation, masks off by up to 2 px with 2 blobs a frame.
    pub fn realistic() -> Self {
        Self {
            axial: 0.004,
            lateral_px: 0.5,
            edge_jump_m: 0.02,
            flying: 0.3,
            dark_holes: 0.5,
            specular_holes: 0.5,
            hand_eye_mm: 3.0,
            hand_eye_deg: 0.3,
            exposure: 0.08,
            white_balance: 0.04,
            masks: Masks::Imperfect,
            mask_px: 2,
            mask_blobs: 2,
            seed: 0,
        }
    }

    /// A model by name (see [`SENSOR_NAMES`]): one of the realistic model's perturbations
    /// alone, or all, or none.
    pub fn named(name: &str) -> Result<Self, String> {
        let r = Self::realistic();
        let mut m = Self::clean();
        match name {
            "clean" => {}
            "realistic" => m = r,
            "depth" => {
                m.axial = r.axial;
                m.lateral_px = r.lateral_px;
                m.edge_jump_m = r.edge_jump_m;
                m.flying = r.flying;
                m.dark_holes = r.dark_holes;
                m.specular_holes = r.specular_holes;
            }
            "hand-eye" => {
                m.hand_eye_mm = r.hand_eye_mm;
                m.hand_eye_deg = r.hand_eye_deg;
            }
            "colour" => {
                m.exposure = r.exposure;
                m.white_balance = r.white_balance;
            }
            "segmenter" => {
                m.masks = Masks::Imperfect;
                m.mask_px = r.mask_px;
                m.mask_blobs = r.mask_blobs;
            }
            "no-masks" => m.masks = Masks::None,
            other => {
                return Err(format!(
                    "unknown sensor model {other:?} (one of {})",
                    SENSOR_NAMES.join(", ")
                ));
            }
        }
        Ok(m)
    }

    /// Whether the model changes nothing.
    pub fn is_clean(&self) -> bool {
        *self
            == Self {
                seed: self.seed,
                ..Self::clean()
            }
    }

    /// The fixed hand–eye error `T_camera_recorded` (recorded pose = true pose · this).
    pub fn hand_eye_error(&self) -> Pose {
        let mut rng = ChaCha8Rng::seed_from_u64(self.seed ^ 0x4841_4E44_4559_4521);
        let unit = |rng: &mut ChaCha8Rng| loop {
            let v = Vector3::new(
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
            );
            if let Some(u) = v.try_normalize(1e-6).filter(|_| v.norm() <= 1.0) {
                return u;
            }
        };
        let t = unit(&mut rng) * self.hand_eye_mm * 1e-3;
        let axis = nalgebra::Unit::new_normalize(unit(&mut rng));
        Pose::from_parts(
            Translation3::from(t),
            UnitQuaternion::from_axis_angle(&axis, self.hand_eye_deg.to_radians()),
        )
    }

    /// Applies the model to one rendered observation, the `index`-th of its recording.
    pub fn apply(&self, obs: &mut CameraObservation, index: u64) {
        if self.is_clean() {
            return;
        }
        let mut rng = ChaCha8Rng::seed_from_u64(self.seed.wrapping_mul(1_000_003) ^ index);
        if let (Some(depth), Some(rgb)) = (&mut obs.depth, &obs.rgb) {
            self.perturb_depth(depth, rgb, &mut rng);
        }
        if let Some(rgb) = &mut obs.rgb {
            self.perturb_colour(rgb, &mut rng);
        }
        match self.masks {
            Masks::Exact => {}
            Masks::None => obs.mask = None,
            Masks::Imperfect => {
                if let Some(mask) = &mut obs.mask {
                    self.perturb_mask(mask, &mut rng);
                }
            }
        }
        if self.hand_eye_mm > 0.0 || self.hand_eye_deg > 0.0 {
            obs.camera.t_world_camera *= self.hand_eye_error();
        }
    }

    fn perturb_depth(&self, depth: &mut DepthImage, rgb: &RgbImage, rng: &mut ChaCha8Rng) {
        let (w, h) = (depth.width() as usize, depth.height() as usize);
        let clean: Vec<f32> = depth.data().to_vec();
        let valid = |z: f32| z.is_finite() && z > 0.0;
        let normal = Normal::new(0.0, 1.0).expect("unit normal");
        let mut out = vec![0.0f32; w * h];
        let luminance = |i: usize| {
            let p = &rgb.data()[3 * i..3 * i + 3];
            0.299 * p[0] as f64 + 0.587 * p[1] as f64 + 0.114 * p[2] as f64
        };
        for y in 0..h {
            for x in 0..w {
                let i = y * w + x;
                // Lateral: read the depth a little off.
                let (mut sx, mut sy) = (x, y);
                if self.lateral_px > 0.0 {
                    let dx = (self.lateral_px * normal.sample(rng)).round() as i64;
                    let dy = (self.lateral_px * normal.sample(rng)).round() as i64;
                    sx = (x as i64 + dx).clamp(0, w as i64 - 1) as usize;
                    sy = (y as i64 + dy).clamp(0, h as i64 - 1) as usize;
                }
                let mut z = clean[sy * w + sx];
                if !valid(z) {
                    continue;
                }
                // Depth edges: holes, or flying pixels between the two sides.
                if self.edge_jump_m > 0.0 {
                    let far = [(0i64, 1i64), (0, -1), (1, 0), (-1, 0)]
                        .iter()
                        .filter_map(|(dx, dy)| {
                            let (nx, ny) = (x as i64 + dx, y as i64 + dy);
                            if nx < 0 || ny < 0 || nx >= w as i64 || ny >= h as i64 {
                                return None;
                            }
                            let zn = clean[ny as usize * w + nx as usize];
                            (valid(zn) && (zn - z).abs() as f64 > self.edge_jump_m).then_some(zn)
                        })
                        .fold(None, |m: Option<f32>, zn| Some(m.map_or(zn, |m| m.max(zn))));
                    if let Some(zn) = far {
                        if rng.random_bool(self.flying.clamp(0.0, 1.0)) {
                            let s: f32 = rng.random_range(0.2..0.8);
                            z += s * (zn - z);
                        } else {
                            continue;
                        }
                    }
                }
                let l = luminance(i);
                if (l < 40.0 && rng.random_bool(self.dark_holes.clamp(0.0, 1.0)))
                    || (l > 240.0 && rng.random_bool(self.specular_holes.clamp(0.0, 1.0)))
                {
                    continue;
                }
                let zf = z as f64;
                out[i] = (zf + self.axial * zf * zf * normal.sample(rng)).max(0.0) as f32;
            }
        }
        depth.data_mut().copy_from_slice(&out);
    }

    fn perturb_colour(&self, rgb: &mut RgbImage, rng: &mut ChaCha8Rng) {
        if self.exposure <= 0.0 && self.white_balance <= 0.0 {
            return;
        }
        let normal = Normal::new(0.0, 1.0).expect("unit normal");
        let gain = 1.0 + self.exposure * normal.sample(rng);
        let balance: [f64; 3] =
            std::array::from_fn(|_| 1.0 + self.white_balance * normal.sample(rng));
        for px in rgb.data_mut().chunks_exact_mut(3) {
            for (c, v) in px.iter_mut().enumerate() {
                *v = (*v as f64 * gain * balance[c]).round().clamp(0.0, 255.0) as u8;
            }
        }
    }

    fn perturb_mask(&self, mask: &mut MaskImage, rng: &mut ChaCha8Rng) {
        let (w, h) = (mask.width() as usize, mask.height() as usize);
        let mut labels: Vec<u16> = mask.data().iter().copied().filter(|l| *l != 0).collect();
        labels.sort_unstable();
        labels.dedup();
        for &label in &labels {
            let steps = rng.random_range(1..=self.mask_px.max(1));
            let dilate = rng.random_bool(0.5);
            for _ in 0..steps {
                let before = mask.data().to_vec();
                let data = mask.data_mut();
                for y in 0..h {
                    for x in 0..w {
                        let i = y * w + x;
                        let near =
                            [(0i64, 1i64), (0, -1), (1, 0), (-1, 0)]
                                .iter()
                                .any(|(dx, dy)| {
                                    let (nx, ny) = (x as i64 + dx, y as i64 + dy);
                                    nx >= 0
                                        && ny >= 0
                                        && nx < w as i64
                                        && ny < h as i64
                                        && (before[ny as usize * w + nx as usize] == label)
                                            != (before[i] == label)
                                });
                        if !near {
                            continue;
                        }
                        if dilate && before[i] == 0 {
                            data[i] = label;
                        } else if !dilate && before[i] == label {
                            data[i] = 0;
                        }
                    }
                }
            }
        }
        if labels.is_empty() {
            return;
        }
        for _ in 0..self.mask_blobs {
            let label = labels[rng.random_range(0..labels.len())];
            let (cx, cy) = (rng.random_range(0..w) as i64, rng.random_range(0..h) as i64);
            let r: i64 = rng.random_range(2..=4);
            let data = mask.data_mut();
            for y in (cy - r).max(0)..=(cy + r).min(h as i64 - 1) {
                for x in (cx - r).max(0)..=(cx + r).min(w as i64 - 1) {
                    if (x - cx).pow(2) + (y - cy).pow(2) <= r * r {
                        data[y as usize * w + x as usize] = label;
                    }
                }
            }
        }
    }
}

impl Default for SensorModel {
    fn default() -> Self {
        Self::clean()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use drema_core::camera::{CameraFrame, PinholeIntrinsics};

    /// A 40×30 frame: a box 0.5 m away in front of a wall at 1 m, dark on its left half.
    fn frame() -> CameraObservation {
        let (w, h) = (40u32, 30u32);
        let mut depth = vec![1.0f32; (w * h) as usize];
        let mut rgb = vec![128u8; (w * h * 3) as usize];
        let mut mask = vec![0u16; (w * h) as usize];
        for y in 10..20 {
            for x in 10..30 {
                let i = (y * w + x) as usize;
                depth[i] = 0.5;
                mask[i] = 1;
                if x < 20 {
                    rgb[3 * i..3 * i + 3].copy_from_slice(&[10, 10, 10]);
                }
            }
        }
        CameraObservation {
            time_ns: 0,
            camera: CameraFrame {
                name: "c".into(),
                t_world_camera: Pose::identity(),
                intrinsics: PinholeIntrinsics::new(40.0, 40.0, 20.0, 15.0),
                width: w,
                height: h,
            },
            rgb: Some(RgbImage::new(w, h, rgb).unwrap()),
            depth: Some(DepthImage::new(w, h, depth).unwrap()),
            mask: Some(MaskImage::new(w, h, mask).unwrap()),
        }
    }

    #[test]
    fn clean_changes_nothing_and_every_name_is_known() {
        let mut obs = frame();
        SensorModel::clean().apply(&mut obs, 3);
        assert_eq!(obs, frame());
        for name in SENSOR_NAMES {
            assert!(SensorModel::named(name).is_ok(), "{name}");
        }
        assert!(
            SensorModel::named("lidar")
                .unwrap_err()
                .contains("realistic")
        );
    }

    #[test]
    fn depth_gets_noise_growing_with_z_holes_at_edges_and_on_dark_pixels() {
        let model = SensorModel::named("depth").unwrap();
        let mut obs = frame();
        model.apply(&mut obs, 0);
        let d = obs.depth.as_ref().unwrap();
        let at = |x: u32, y: u32| d.depth(x, y);
        // Flat interiors: noisy around the truth, σ = 0.004·z² (1 mm at 0.5 m, 4 mm at 1 m).
        let wall: Vec<f64> = (0..40)
            .filter_map(|x| at(x, 2))
            .map(|z| z as f64 - 1.0)
            .collect();
        let sd = (wall.iter().map(|e| e * e).sum::<f64>() / wall.len() as f64).sqrt();
        assert!(sd > 0.002 && sd < 0.007, "{sd}");
        // The box's bright half keeps its depth inside; its dark half loses about half.
        let dark = (12..18).flat_map(|x| (12..18).map(move |y| (x, y)));
        let holes = dark.filter(|(x, y)| at(*x, *y).is_none()).count();
        assert!((8..=28).contains(&holes), "{holes} of 36");
        // Edge pixels are holes or flying (between 0.5 and 1 m), never exact.
        for y in 11..19 {
            if let Some(z) = at(30, y) {
                assert!(z > 0.55 && z < 0.95, "{z}");
            }
        }
        // Seeded: the same frame index gives the same frame.
        let mut again = frame();
        model.apply(&mut again, 0);
        assert_eq!(again, obs);
    }

    #[test]
    fn hand_eye_error_moves_the_recorded_pose_by_its_size() {
        let model = SensorModel::named("hand-eye").unwrap();
        let e = model.hand_eye_error();
        assert!((e.translation.vector.norm() - 0.003).abs() < 1e-12);
        assert!((e.rotation.angle().to_degrees() - 0.3).abs() < 1e-9);
        let mut obs = frame();
        model.apply(&mut obs, 5);
        assert_eq!(obs.camera.t_world_camera, e);
        assert_eq!(obs.depth, frame().depth);
    }

    #[test]
    fn an_imperfect_segmenter_moves_mask_borders_and_adds_blobs() {
        let model = SensorModel::named("segmenter").unwrap();
        let mut obs = frame();
        model.apply(&mut obs, 1);
        let a = obs.mask.as_ref().unwrap().data();
        let b = frame().mask.unwrap();
        let changed = a.iter().zip(b.data()).filter(|(x, y)| x != y).count();
        assert!(changed >= 20, "{changed}");
        let mut none = frame();
        SensorModel::named("no-masks").unwrap().apply(&mut none, 1);
        assert!(none.mask.is_none());
    }
}
