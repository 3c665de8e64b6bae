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
pub fn radius_outlier_removal(
    depth: &DepthImage,
    camera: &CameraFrame,
    radius: f32,
    min_neighbours: usize,
) -> DepthImage {
    let (w, h) = (depth.width(), depth.height());
    let mut pixels = Vec::new();
    let mut points: Vec<[f32; 3]> = Vec::new();
    for y in 0..h {
        for x in 0..w {
            if let Some(d) = depth.depth(x, y) {
                let p = camera
                    .intrinsics
                    .unproject(&Point2::new(x as f64, y as f64), d as f64);
                pixels.push((x, y));
                points.push([p.x as f32, p.y as f32, p.z as f32]);
            }
        }
    }
    let mut out = DepthImage::zeros(w, h);
    if points.is_empty() {
        return out;
    }
    let Ok(tree) = ImmutableKdTree::new_from_slice(&points) else {
        return out;
    };
    let want = NonZeroUsize::new(min_neighbours + 1).expect("at least one");
    for (i, p) in points.iter().enumerate() {
        // The point itself is among its nearest, at distance 0.
        let found = tree
            .query(p)
            .nearest_n::<SquaredEuclidean<f32>>(want)
            .within(radius * radius)
            .execute();
        if found.len() > min_neighbours {
            let (x, y) = pixels[i];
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
