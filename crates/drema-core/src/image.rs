//! Row-major images with a top-left origin: RGB (`rgb8`, H×W×3 u8), metric z-depth (H×W f32
//! metres, 0 or NaN = no value) and instance masks (H×W u16, 0 = background).

use std::fmt;
use std::marker::PhantomData;

/// What one image kind stores per pixel.
pub trait PixelFormat {
    /// The sample type of one channel.
    type Sample: Copy + PartialEq + fmt::Debug + Default;
    /// Samples per pixel.
    const CHANNELS: usize;
    /// A short name for messages (`rgb8`, `32FC1`, `16UC1`).
    const NAME: &'static str;
}

/// 8-bit RGB, three samples per pixel in R, G, B order.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Rgb8;
impl PixelFormat for Rgb8 {
    type Sample = u8;
    const CHANNELS: usize = 3;
    const NAME: &'static str = "rgb8";
}

/// Metric z-depth in metres along the optical axis (not along the ray); 0 or NaN = no value.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DepthMetres;
impl PixelFormat for DepthMetres {
    type Sample = f32;
    const CHANNELS: usize = 1;
    const NAME: &'static str = "32FC1";
}

/// Instance labels; 0 is background, other values index objects.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct InstanceLabel;
impl PixelFormat for InstanceLabel {
    type Sample = u16;
    const CHANNELS: usize = 1;
    const NAME: &'static str = "16UC1";
}

/// A row-major image, top-left origin, `width × height × F::CHANNELS` samples with no padding.
pub struct Image<F: PixelFormat> {
    width: u32,
    height: u32,
    data: Vec<F::Sample>,
    format: PhantomData<F>,
}

/// An `rgb8` image (H×W×3 u8).
pub type RgbImage = Image<Rgb8>;
/// A metric z-depth image (H×W f32, metres).
pub type DepthImage = Image<DepthMetres>;
/// An instance-mask image (H×W u16 labels).
pub type MaskImage = Image<InstanceLabel>;

/// The sample count did not match the stated size.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{format} image of {width}×{height} needs {expected} samples, got {actual}")]
pub struct ImageSizeError {
    /// Pixel format name.
    pub format: &'static str,
    /// Stated width in pixels.
    pub width: u32,
    /// Stated height in pixels.
    pub height: u32,
    /// Samples the size implies.
    pub expected: usize,
    /// Samples given.
    pub actual: usize,
}

impl<F: PixelFormat> Image<F> {
    /// An image from row-major samples; fails unless `data.len() == width·height·CHANNELS`.
    pub fn new(width: u32, height: u32, data: Vec<F::Sample>) -> Result<Self, ImageSizeError> {
        let expected = width as usize * height as usize * F::CHANNELS;
        if data.len() != expected {
            return Err(ImageSizeError {
                format: F::NAME,
                width,
                height,
                expected,
                actual: data.len(),
            });
        }
        Ok(Self {
            width,
            height,
            data,
            format: PhantomData,
        })
    }

    /// An image filled with the default sample (black, no depth, background).
    pub fn zeros(width: u32, height: u32) -> Self {
        let n = width as usize * height as usize * F::CHANNELS;
        Self {
            width,
            height,
            data: vec![F::Sample::default(); n],
            format: PhantomData,
        }
    }

    /// Width in pixels.
    pub fn width(&self) -> u32 {
        self.width
    }

    /// Height in pixels.
    pub fn height(&self) -> u32 {
        self.height
    }

    /// All samples, row-major.
    pub fn data(&self) -> &[F::Sample] {
        &self.data
    }

    /// All samples, row-major, mutable.
    pub fn data_mut(&mut self) -> &mut [F::Sample] {
        &mut self.data
    }

    /// Consumes the image, returning its samples.
    pub fn into_data(self) -> Vec<F::Sample> {
        self.data
    }

    /// The samples of pixel `(x, y)` (column, row), or `None` outside the image.
    pub fn pixel(&self, x: u32, y: u32) -> Option<&[F::Sample]> {
        if x >= self.width || y >= self.height {
            return None;
        }
        let i = (y as usize * self.width as usize + x as usize) * F::CHANNELS;
        Some(&self.data[i..i + F::CHANNELS])
    }

    /// Mutable samples of pixel `(x, y)`, or `None` outside the image.
    pub fn pixel_mut(&mut self, x: u32, y: u32) -> Option<&mut [F::Sample]> {
        if x >= self.width || y >= self.height {
            return None;
        }
        let i = (y as usize * self.width as usize + x as usize) * F::CHANNELS;
        Some(&mut self.data[i..i + F::CHANNELS])
    }
}

impl DepthImage {
    /// Depth of pixel `(x, y)` in metres, `None` outside the image or where there is no value.
    pub fn depth(&self, x: u32, y: u32) -> Option<f32> {
        self.pixel(x, y)
            .map(|p| p[0])
            .filter(|d| d.is_finite() && *d > 0.0)
    }

    /// Depth at the image point `(u, v)` (pixel centres at integer coordinates), metres:
    /// bilinear between the four pixels around it where all four have depth within
    /// `max_step` metres of each other (one smooth surface), else the nearest pixel's; `None`
    /// outside the image or where that pixel has no value.
    pub fn sample(&self, u: f64, v: f64, max_step: f64) -> Option<f64> {
        if !(u >= 0.0 && v >= 0.0) {
            return None;
        }
        let (x0, y0) = (u.floor() as u32, v.floor() as u32);
        let corners = [(x0, y0), (x0 + 1, y0), (x0, y0 + 1), (x0 + 1, y0 + 1)]
            .map(|(x, y)| self.depth(x, y).map(f64::from));
        if let [Some(a), Some(b), Some(c), Some(d)] = corners {
            let lo = a.min(b).min(c).min(d);
            let hi = a.max(b).max(c).max(d);
            if hi - lo < max_step {
                let (fx, fy) = (u - x0 as f64, v - y0 as f64);
                return Some(
                    (a * (1.0 - fx) + b * fx) * (1.0 - fy) + (c * (1.0 - fx) + d * fx) * fy,
                );
            }
        }
        self.depth(u.round() as u32, v.round() as u32)
            .map(f64::from)
    }

    /// Converts 16-bit millimetre depth (as in 16UC1 PNGs from RGB-D drivers) to metres;
    /// 0 stays "no value".
    pub fn from_millimetres(width: u32, height: u32, mm: &[u16]) -> Result<Self, ImageSizeError> {
        Self::new(width, height, mm.iter().map(|&d| d as f32 * 1e-3).collect())
    }
}

impl RgbImage {
    /// The image as an 8-bit RGB PNG file's bytes.
    pub fn to_png(&self) -> Vec<u8> {
        let mut out = Vec::new();
        {
            let mut encoder = png::Encoder::new(&mut out, self.width, self.height);
            encoder.set_color(png::ColorType::Rgb);
            encoder.set_depth(png::BitDepth::Eight);
            let mut writer = encoder
                .write_header()
                .expect("writing to a Vec cannot fail");
            writer
                .write_image_data(&self.data)
                .expect("the buffer matches the header");
        }
        out
    }
}

impl<F: PixelFormat> Clone for Image<F> {
    fn clone(&self) -> Self {
        Self {
            width: self.width,
            height: self.height,
            data: self.data.clone(),
            format: PhantomData,
        }
    }
}

impl<F: PixelFormat> PartialEq for Image<F> {
    fn eq(&self, other: &Self) -> bool {
        self.width == other.width && self.height == other.height && self.data == other.data
    }
}

impl<F: PixelFormat> fmt::Debug for Image<F> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "Image<{}>({}×{})", F::NAME, self.width, self.height)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn size_is_checked() {
        assert!(RgbImage::new(2, 2, vec![0; 12]).is_ok());
        let err = RgbImage::new(2, 2, vec![0; 11]).unwrap_err();
        assert_eq!(err.expected, 12);
        assert!(DepthImage::new(3, 1, vec![1.0; 3]).is_ok());
    }

    #[test]
    fn pixels_are_row_major_from_the_top_left() {
        let img = MaskImage::new(3, 2, vec![0, 1, 2, 3, 4, 5]).unwrap();
        assert_eq!(img.pixel(0, 1), Some(&[3u16][..]));
        assert_eq!(img.pixel(2, 0), Some(&[2u16][..]));
        assert_eq!(img.pixel(3, 0), None);
        let rgb = RgbImage::new(2, 1, vec![1, 2, 3, 4, 5, 6]).unwrap();
        assert_eq!(rgb.pixel(1, 0), Some(&[4u8, 5, 6][..]));
    }

    #[test]
    fn missing_depth_is_none() {
        let d = DepthImage::new(3, 1, vec![0.0, f32::NAN, 0.75]).unwrap();
        assert_eq!(
            (d.depth(0, 0), d.depth(1, 0), d.depth(2, 0)),
            (None, None, Some(0.75))
        );
        let mm = DepthImage::from_millimetres(2, 1, &[0, 1250]).unwrap();
        // Bilinear on one surface, the nearest pixel across a step, nothing outside.
        let d = DepthImage::new(3, 2, vec![1.0, 1.1, 3.0, 1.2, 1.3, 3.0]).unwrap();
        assert!((d.sample(0.5, 0.5, 0.5).unwrap() - 1.15).abs() < 1e-6);
        assert!((d.sample(0.5, 0.5, 0.02).unwrap() - 1.3).abs() < 1e-6);
        assert!((d.sample(1.6, 0.2, 0.5).unwrap() - 3.0).abs() < 1e-6);
        assert_eq!(d.sample(-0.1, 0.0, 0.02), None);
        assert_eq!(d.sample(9.0, 0.0, 0.02), None);
        assert_eq!(mm.depth(1, 0), Some(1.25));
    }
}
