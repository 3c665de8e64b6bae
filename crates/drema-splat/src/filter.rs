//! Depth post-filters on rendered (or sensed) depth images: radius outlier removal on the
//! back-projected point cloud (DreMa's default: fewer than 16 neighbours within 5 cm → removed)
//! and a fast gradient filter that drops "flying pixels" at depth discontinuities.

use std::num::NonZeroUsize;

use drema_core::camera::CameraFrame;
use drema_core::image::DepthImage;
use kiddo::{ImmutableKdTree, SquaredEuclidean};
use nalgebra::Point2;

/// Removes depth pixels whose back-projected point (camera frame) has fewer than
/// `min_neighbours` other points within `radius` metres. Removed pixels become 0 (no value).
///
/// Exact, and fast on surfaces: a pixel's image neighbours (a 9×9 window) are counted first,
/// and only a pixel with too few within the radius there asks the kd-tree over all points.
pub fn radius_outlier_removal(
    depth: &DepthImage,
    camera: &CameraFrame,
    radius: f32,
    min_neighbours: usize,
) -> DepthImage {
    let (w, h) = (depth.width(), depth.height());
    let mut grid: Vec<Option<[f32; 3]>> = vec![None; (w * h) as usize];
    let mut pixels = Vec::new();
    let mut points: Vec<[f32; 3]> = Vec::new();
    for y in 0..h {
        for x in 0..w {
            if let Some(d) = depth.depth(x, y) {
                let p = camera
                    .intrinsics
                    .unproject(&Point2::new(x as f64, y as f64), d as f64);
                let p = [p.x as f32, p.y as f32, p.z as f32];
                grid[(y * w + x) as usize] = Some(p);
                pixels.push((x, y));
                points.push(p);
            }
        }
    }
    let mut out = DepthImage::zeros(w, h);
    if points.is_empty() {
        return out;
    }
    let r2 = radius * radius;
    let dist2 = |a: &[f32; 3], b: &[f32; 3]| {
        let (dx, dy, dz) = (a[0] - b[0], a[1] - b[1], a[2] - b[2]);
        dx * dx + dy * dy + dz * dz
    };
    const HALF: i64 = 4;
    let mut tree: Option<Option<ImmutableKdTree<f32, 3>>> = None;
    let want = NonZeroUsize::new(min_neighbours + 1).expect("at least one");
    for (p, &(x, y)) in points.iter().zip(&pixels) {
        let mut found = 0usize;
        'window: for ny in (y as i64 - HALF).max(0)..(y as i64 + HALF + 1).min(h as i64) {
            for nx in (x as i64 - HALF).max(0)..(x as i64 + HALF + 1).min(w as i64) {
                if (nx, ny) == (x as i64, y as i64) {
                    continue;
                }
                if let Some(q) = &grid[(ny as u32 * w + nx as u32) as usize] {
                    if dist2(p, q) <= r2 {
                        found += 1;
                        if found >= min_neighbours {
                            break 'window;
                        }
                    }
                }
            }
        }
        let keep = found >= min_neighbours || {
            let tree = tree.get_or_insert_with(|| ImmutableKdTree::new_from_slice(&points).ok());
            // The point itself is among its nearest, at distance 0.
            tree.as_ref().is_some_and(|t| {
                t.query(p)
                    .nearest_n::<SquaredEuclidean<f32>>(want)
                    .within(r2)
                    .execute()
                    .len()
                    > min_neighbours
            })
        };
        if keep {
            out.pixel_mut(x, y).expect("in bounds")[0] = p[2];
        }
    }
    out
}

/// Removes depth pixels that differ from any of their four neighbours by more than
/// `max_relative_jump` times their own depth (the smeared samples between a foreground edge
/// and the background). Missing neighbours do not count.
pub fn gradient_filter(depth: &DepthImage, max_relative_jump: f32) -> DepthImage {
    let (w, h) = (depth.width(), depth.height());
    let mut out = depth.clone();
    for y in 0..h {
        for x in 0..w {
            let Some(d) = depth.depth(x, y) else {
                out.pixel_mut(x, y).expect("in bounds")[0] = 0.0;
                continue;
            };
            let neighbours = [
                (x.wrapping_sub(1), y),
                (x + 1, y),
                (x, y.wrapping_sub(1)),
                (x, y + 1),
            ];
            let jump = neighbours
                .iter()
                .filter_map(|&(nx, ny)| depth.depth(nx, ny))
                .any(|n| (n - d).abs() > max_relative_jump * d);
            if jump {
                out.pixel_mut(x, y).expect("in bounds")[0] = 0.0;
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use drema_core::camera::PinholeIntrinsics;
    use drema_core::geometry::Pose;

    fn camera(w: u32, h: u32) -> CameraFrame {
        CameraFrame {
            name: "c".into(),
            t_world_camera: Pose::identity(),
            intrinsics: PinholeIntrinsics::new(100.0, 100.0, w as f64 / 2.0, h as f64 / 2.0),
            width: w,
            height: h,
        }
    }

    #[test]
    fn isolated_points_are_removed_and_surfaces_kept() {
        // A flat wall at 1 m (1 px = 1 cm there), plus one stray sample floating at 0.4 m.
        let (w, h) = (32, 24);
        let mut depth = DepthImage::new(w, h, vec![1.0; (w * h) as usize]).unwrap();
        depth.pixel_mut(10, 10).unwrap()[0] = 0.4;
        let filtered = radius_outlier_removal(&depth, &camera(w, h), 0.05, 16);
        assert_eq!(filtered.depth(10, 10), None, "the stray sample goes");
        assert_eq!(filtered.depth(20, 12), Some(1.0), "the wall stays");
        // Even a corner of the wall has 16 neighbours within 5 cm (a quarter disc of 5 px).
        assert_eq!(filtered.depth(0, 0), Some(1.0));
        let kept = filtered.data().iter().filter(|d| **d > 0.0).count();
        assert_eq!(kept, (w * h) as usize - 1);
    }

    /// The plain definition: a kd-tree query for every point.
    fn reference(depth: &DepthImage, camera: &CameraFrame, radius: f32, k: usize) -> Vec<f32> {
        let mut pts = Vec::new();
        for y in 0..depth.height() {
            for x in 0..depth.width() {
                if let Some(d) = depth.depth(x, y) {
                    let p = camera
                        .intrinsics
                        .unproject(&Point2::new(x as f64, y as f64), d as f64);
                    pts.push(((x, y), [p.x as f32, p.y as f32, p.z as f32]));
                }
            }
        }
        let only: Vec<[f32; 3]> = pts.iter().map(|(_, p)| *p).collect();
        let tree = ImmutableKdTree::new_from_slice(&only).unwrap();
        let mut out = vec![0.0; (depth.width() * depth.height()) as usize];
        for ((x, y), p) in &pts {
            let n = tree
                .query(p)
                .nearest_n::<SquaredEuclidean<f32>>(NonZeroUsize::new(k + 1).unwrap())
                .within(radius * radius)
                .execute()
                .len();
            if n > k {
                out[(y * depth.width() + x) as usize] = p[2];
            }
        }
        out
    }

    #[test]
    fn the_window_shortcut_keeps_exactly_what_the_kd_tree_keeps() {
        // A sloped, noisy surface with holes, a step and scattered flying pixels.
        let (w, h) = (96, 64);
        let mut state = 7u64;
        let mut next = move || {
            state = state
                .wrapping_mul(6_364_136_223_846_793_005)
                .wrapping_add(1);
            (state >> 40) as f32 / (1u64 << 24) as f32
        };
        let data = (0..w * h)
            .map(|i| {
                let (x, y) = (i % w, i / w);
                let r = next();
                if r < 0.05 {
                    0.0
                } else if r < 0.08 {
                    0.3 + next()
                } else {
                    0.8 + 0.004 * x as f32 + if y > 40 { 0.2 } else { 0.0 } + 0.003 * next()
                }
            })
            .collect();
        let depth = DepthImage::new(w, h, data).unwrap();
        let cam = camera(w, h);
        for (radius, k) in [(0.05, 16), (0.02, 16), (0.01, 8)] {
            let fast = radius_outlier_removal(&depth, &cam, radius, k);
            assert_eq!(
                fast.data(),
                reference(&depth, &cam, radius, k).as_slice(),
                "r = {radius}, k = {k}"
            );
        }
    }

    #[test]
    fn the_gradient_filter_drops_pixels_at_discontinuities() {
        // Foreground at 0.5 m in the left half, background at 1 m in the right.
        let (w, h) = (8, 4);
        let data = (0..w * h)
            .map(|i| if i % w < 4 { 0.5 } else { 1.0 })
            .collect();
        let depth = DepthImage::new(w, h, data).unwrap();
        let out = gradient_filter(&depth, 0.05);
        for y in 0..h {
            assert_eq!(out.depth(3, y), None);
            assert_eq!(out.depth(4, y), None);
            assert_eq!(out.depth(1, y), Some(0.5));
            assert_eq!(out.depth(6, y), Some(1.0));
        }
    }
}
