//! Camera frames from `sensor_msgs/Image` and `sensor_msgs/CompressedImage` (rgb8, bgr8, mono,
//! 16UC1 millimetres, 32FC1 metres; JPEG and PNG).

use serde::Deserialize;

use crate::image::{DepthImage, MaskImage, RgbImage};

use super::messages::*;

/// One decoded camera frame.
#[derive(Debug, Clone)]
pub(super) enum Frame {
    Rgb(RgbImage, String),
    Depth(DepthImage, String),
    Mask(MaskImage),
}

/// An instance-mask `sensor_msgs/Image` (a segmenter's labels: `mono8`/`8UC1` or
/// `mono16`/`16UC1`, 0 = background).
pub(super) fn decode_mask(img: &Image) -> Result<Frame, String> {
    let (w, h) = (img.width as usize, img.height as usize);
    let bytes = match img.encoding.as_str() {
        "mono8" | "8UC1" => 1,
        "mono16" | "16UC1" => 2,
        other => {
            return Err(format!(
                "mask encoding {other:?} (masks are mono8, 8UC1, mono16 or 16UC1 labels)"
            ));
        }
    };
    if (img.step as usize) < w * bytes || img.data.len() < img.step as usize * h {
        return Err(format!(
            "{w}×{h} {} mask with step {} has {} bytes",
            img.encoding,
            img.step,
            img.data.len()
        ));
    }
    let mut labels = Vec::with_capacity(w * h);
    for y in 0..h {
        let row = &img.data[y * img.step as usize..y * img.step as usize + w * bytes];
        for b in row.chunks(bytes) {
            labels.push(match (bytes, img.is_bigendian != 0) {
                (1, _) => b[0] as u16,
                (_, true) => u16::from_be_bytes([b[0], b[1]]),
                _ => u16::from_le_bytes([b[0], b[1]]),
            });
        }
    }
    MaskImage::new(img.width, img.height, labels)
        .map(Frame::Mask)
        .map_err(|e| e.to_string())
}

pub(super) fn decode_image(img: &Image, depth_scale: f64) -> Result<Frame, String> {
    let (w, h) = (img.width, img.height);
    let frame = img.header.frame_id.clone();
    let channels = |n: usize| -> Result<Vec<&[u8]>, String> {
        let row = w as usize * n;
        if (img.step as usize) < row || img.data.len() < img.step as usize * h as usize {
            return Err(format!(
                "{}×{} {} image with step {} has {} bytes",
                w,
                h,
                img.encoding,
                img.step,
                img.data.len()
            ));
        }
        Ok((0..h as usize)
            .map(|y| &img.data[y * img.step as usize..y * img.step as usize + row])
            .collect())
    };
    let rgb = |pixels: Vec<u8>| RgbImage::new(w, h, pixels).map_err(|e| e.to_string());
    match img.encoding.as_str() {
        "rgb8" => Ok(Frame::Rgb(rgb(channels(3)?.concat())?, frame)),
        "bgr8" => Ok(Frame::Rgb(
            rgb(channels(3)?
                .concat()
                .chunks(3)
                .flat_map(|p| [p[2], p[1], p[0]])
                .collect())?,
            frame,
        )),
        "rgba8" | "bgra8" => {
            let bgr = img.encoding == "bgra8";
            Ok(Frame::Rgb(
                rgb(channels(4)?
                    .concat()
                    .chunks(4)
                    .flat_map(|p| {
                        if bgr {
                            [p[2], p[1], p[0]]
                        } else {
                            [p[0], p[1], p[2]]
                        }
                    })
                    .collect())?,
                frame,
            ))
        }
        "mono8" => Ok(Frame::Rgb(
            rgb(channels(1)?.concat().iter().flat_map(|v| [*v; 3]).collect())?,
            frame,
        )),
        "16UC1" | "mono16" => {
            let raw = channels(2)?.concat();
            let d = raw
                .chunks(2)
                .map(|b| {
                    let v = if img.is_bigendian != 0 {
                        u16::from_be_bytes([b[0], b[1]])
                    } else {
                        u16::from_le_bytes([b[0], b[1]])
                    };
                    (v as f64 * depth_scale) as f32
                })
                .collect();
            Ok(Frame::Depth(
                DepthImage::new(w, h, d).map_err(|e| e.to_string())?,
                frame,
            ))
        }
        "32FC1" => {
            let raw = channels(4)?.concat();
            let d = raw
                .chunks(4)
                .map(|b| {
                    let b = [b[0], b[1], b[2], b[3]];
                    let v = if img.is_bigendian != 0 {
                        f32::from_be_bytes(b)
                    } else {
                        f32::from_le_bytes(b)
                    };
                    if v.is_finite() && v > 0.0 { v } else { 0.0 }
                })
                .collect();
            Ok(Frame::Depth(
                DepthImage::new(w, h, d).map_err(|e| e.to_string())?,
                frame,
            ))
        }
        other => Err(format!(
            "image encoding {other:?} is not read (rgb8, bgr8, rgba8, bgra8, mono8, 16UC1, mono16, 32FC1)"
        )),
    }
}

pub(super) fn decode_compressed(
    img: &CompressedImage,
    depth: bool,
    depth_scale: f64,
) -> Result<Frame, String> {
    let frame = img.header.frame_id.clone();
    let format = img.format.to_ascii_lowercase();
    let kind = if format.contains("png") {
        image::ImageFormat::Png
    } else if format.contains("jpeg") || format.contains("jpg") {
        image::ImageFormat::Jpeg
    } else {
        return Err(format!(
            "compressed format {:?} is not read (jpeg, png)",
            img.format
        ));
    };
    let decoded = image::load_from_memory_with_format(&img.data, kind)
        .map_err(|e| format!("{} image does not decode: {e}", img.format))?;
    let (w, h) = (decoded.width(), decoded.height());
    if depth {
        let d16 = decoded.into_luma16();
        let d = d16
            .into_raw()
            .into_iter()
            .map(|v| (v as f64 * depth_scale) as f32)
            .collect();
        Ok(Frame::Depth(
            DepthImage::new(w, h, d).map_err(|e| e.to_string())?,
            frame,
        ))
    } else {
        let rgb = decoded.into_rgb8().into_raw();
        Ok(Frame::Rgb(
            RgbImage::new(w, h, rgb).map_err(|e| e.to_string())?,
            frame,
        ))
    }
}

pub(super) fn decode<'de, T: Deserialize<'de>>(data: &'de [u8]) -> Result<T, String> {
    cdr::deserialize::<T>(data).map_err(|e| format!("CDR: {e}"))
}
