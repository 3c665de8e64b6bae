//! Supersampling: a camera at k× the resolution, and the area-average back down (colour, alpha,
//! depths; the label of the most opaque sample).

use drema_core::camera::CameraFrame;

use super::api::*;

/// The camera at `k ×` the resolution: same field of view and principal point in image terms
/// (the camera itself for k = 1).
pub(crate) fn scaled(camera: &CameraFrame, k: u32) -> CameraFrame {
    if k <= 1 {
        return camera.clone();
    }
    let f = k as f64;
    let mut c = camera.clone();
    c.width *= k;
    c.height *= k;
    c.intrinsics.fx *= f;
    c.intrinsics.fy *= f;
    // Pixel centres at integers: pixel u's area [u − ½, u + ½] maps to k sub-pixels.
    c.intrinsics.cx = (camera.intrinsics.cx + 0.5) * f - 0.5;
    c.intrinsics.cy = (camera.intrinsics.cy + 0.5) * f - 0.5;
    c
}

/// `big` (rendered at `k ×`) area-averaged down to `width × height`; `big` itself for k = 1.
pub(crate) fn downsample(big: RenderOutput, k: usize, width: u32, height: u32) -> RenderOutput {
    if k <= 1 {
        return big;
    }
    let (w, h) = (width as usize, height as usize);
    let bw = big.width as usize;
    let mut out = RenderOutput::blank(width, height);
    let mut counts = Vec::new();
    for y in 0..h {
        for x in 0..w {
            let block = (0..k * k).map(|s| {
                let j = (y * k + s / k) * bw + x * k + s % k;
                (
                    big.color[j],
                    big.alpha[j],
                    big.depth_expected[j],
                    big.depth_median[j],
                    big.labels[j],
                )
            });
            out.set(y * w + x, reduce_block(block, k * k, &mut counts));
        }
    }
    out
}

/// One output pixel from the `n` sub-pixels of its block (row-major): mean colour and alpha,
/// alpha-weighted expected depth, the mean median depth when a majority of sub-pixels has one
/// (else 0), the majority label (ties to the larger). `counts` is scratch.
#[inline]
pub(super) fn reduce_block(
    block: impl Iterator<Item = Pixel>,
    n: usize,
    counts: &mut Vec<(u16, usize)>,
) -> Pixel {
    counts.clear();
    let nf = n as f32;
    let mut color = [0.0f32; 3];
    let (mut de, mut dm, mut dm_n, mut a) = (0.0f32, 0.0f32, 0usize, 0.0f32);
    for (c, alpha, expected, median, label) in block {
        for (acc, v) in color.iter_mut().zip(c) {
            *acc += v / nf;
        }
        a += alpha;
        de += expected * alpha;
        if median > 0.0 {
            dm += median;
            dm_n += 1;
        }
        match counts.iter_mut().find(|(l, _)| *l == label) {
            Some(e) => e.1 += 1,
            None => counts.push((label, 1)),
        }
    }
    (
        color,
        a / nf,
        if a > 0.0 { de / a } else { 0.0 },
        // A sub-pixel majority decides whether the pixel has a median depth.
        if 2 * dm_n >= n { dm / dm_n as f32 } else { 0.0 },
        counts
            .iter()
            .max_by_key(|(l, c)| (*c, *l))
            .map_or(0, |e| e.0),
    )
}
