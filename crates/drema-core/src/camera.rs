//! Pinhole cameras in the OpenCV optical frame (+x right, +y down, +z forward), with any
//! principal point and optional lens distortion, and named camera frames posed in the world.

use nalgebra::{Point2, Point3};
use serde::{Deserialize, Serialize};

use crate::geometry::Pose;

/// Lens distortion, with OpenCV's coefficient order and meaning (applied to normalised image
/// coordinates before the intrinsic matrix).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
#[serde(tag = "model", content = "coefficients", rename_all = "snake_case")]
pub enum Distortion {
    /// An ideal pinhole.
    #[default]
    None,
    /// Brown–Conrady as in OpenCV / ROS `plumb_bob`: k1, k2, p1, p2, k3.
    PlumbBob([f64; 5]),
    /// OpenCV's rational model / ROS `rational_polynomial`: k1, k2, p1, p2, k3, k4, k5, k6.
    RationalPolynomial([f64; 8]),
}

impl Distortion {
    /// The ROS / Foxglove model name (`""` for none) and coefficients as stored in a
    /// `foxglove.CameraCalibration`.
    pub fn to_ros(&self) -> (&'static str, Vec<f64>) {
        match self {
            Distortion::None => ("", Vec::new()),
            Distortion::PlumbBob(d) => ("plumb_bob", d.to_vec()),
            Distortion::RationalPolynomial(d) => ("rational_polynomial", d.to_vec()),
        }
    }

    /// Parses a ROS / Foxglove model name and coefficients. All-zero coefficients (as ROS
    /// drivers write for rectified images) become [`Distortion::None`]. Returns a description
    /// of the problem on an unknown model or a wrong coefficient count.
    pub fn from_ros(model: &str, d: &[f64]) -> Result<Self, String> {
        if d.iter().any(|v| !v.is_finite()) {
            return Err("non-finite distortion coefficient".into());
        }
        if d.iter().all(|&v| v == 0.0) {
            return Ok(Distortion::None);
        }
        match model {
            "plumb_bob" | "radtan" if d.len() >= 4 && d.len() <= 5 => {
                let mut c = [0.0; 5];
                c[..d.len()].copy_from_slice(d);
                Ok(Distortion::PlumbBob(c))
            }
            "rational_polynomial" if d.len() == 8 => {
                let mut c = [0.0; 8];
                c.copy_from_slice(d);
                Ok(Distortion::RationalPolynomial(c))
            }
            other => Err(format!(
                "unsupported distortion model {other:?} with {} coefficients (drema reads \
                 plumb_bob with 4-5 and rational_polynomial with 8)",
                d.len()
            )),
        }
    }

    /// Maps undistorted normalised coordinates `(x/z, y/z)` to distorted ones (OpenCV model).
    pub fn distort(&self, p: Point2<f64>) -> Point2<f64> {
        let (k1, k2, p1, p2, k3, k4, k5, k6) = match *self {
            Distortion::None => return p,
            Distortion::PlumbBob([k1, k2, p1, p2, k3]) => (k1, k2, p1, p2, k3, 0.0, 0.0, 0.0),
            Distortion::RationalPolynomial([k1, k2, p1, p2, k3, k4, k5, k6]) => {
                (k1, k2, p1, p2, k3, k4, k5, k6)
            }
        };
        let (x, y) = (p.x, p.y);
        let r2 = x * x + y * y;
        let r4 = r2 * r2;
        let r6 = r4 * r2;
        let radial = (1.0 + k1 * r2 + k2 * r4 + k3 * r6) / (1.0 + k4 * r2 + k5 * r4 + k6 * r6);
        Point2::new(
            x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x),
            y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y,
        )
    }

    /// Inverts [`Distortion::distort`] by fixed-point iteration (as OpenCV's
    /// `undistortPoints`); converges for the moderate distortion of real calibrated lenses.
    pub fn undistort(&self, distorted: Point2<f64>) -> Point2<f64> {
        if matches!(self, Distortion::None) {
            return distorted;
        }
        let mut p = distorted;
        for _ in 0..50 {
            let d = self.distort(p);
            let step = distorted - d;
            p += step;
            if step.norm() < 1e-14 {
                break;
            }
        }
        p
    }
}

/// Pinhole intrinsics in pixels: `u = fx·x/z + cx`, `v = fy·y/z + cy` (after distortion), with
/// the centre of the top-left pixel at (0, 0) as in OpenCV.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PinholeIntrinsics {
    /// Focal length along image x, pixels.
    pub fx: f64,
    /// Focal length along image y, pixels.
    pub fy: f64,
    /// Principal point x, pixels (anywhere; never assumed to be the image centre).
    pub cx: f64,
    /// Principal point y, pixels.
    pub cy: f64,
    /// Lens distortion of the raw image.
    #[serde(default)]
    pub distortion: Distortion,
}

impl PinholeIntrinsics {
    /// Ideal pinhole intrinsics without distortion.
    pub fn new(fx: f64, fy: f64, cx: f64, cy: f64) -> Self {
        Self {
            fx,
            fy,
            cx,
            cy,
            distortion: Distortion::None,
        }
    }

    /// Intrinsics from a vertical field of view (radians) for a `width`×`height` image with the
    /// principal point at the image centre and square pixels.
    pub fn from_vertical_fov(fov_y: f64, width: u32, height: u32) -> Self {
        let fy = 0.5 * height as f64 / (0.5 * fov_y).tan();
        Self::new(fy, fy, 0.5 * width as f64, 0.5 * height as f64)
    }

    /// The 3×3 row-major intrinsic matrix `K` (as `foxglove.CameraCalibration.K`).
    pub fn k_matrix(&self) -> [f64; 9] {
        [self.fx, 0.0, self.cx, 0.0, self.fy, self.cy, 0.0, 0.0, 1.0]
    }

    /// Checks that the focal lengths are positive and everything is finite.
    pub fn validate(&self) -> Result<(), String> {
        let v = [self.fx, self.fy, self.cx, self.cy];
        if v.iter().any(|x| !x.is_finite()) {
            return Err("non-finite intrinsics".into());
        }
        if self.fx <= 0.0 || self.fy <= 0.0 {
            return Err(format!(
                "focal lengths must be positive (fx = {}, fy = {})",
                self.fx, self.fy
            ));
        }
        Ok(())
    }

    /// Projects a point in the camera's optical frame (metres) to pixel coordinates.
    /// Returns `None` for points at or behind the camera (z ≤ 0).
    pub fn project(&self, p_camera: &Point3<f64>) -> Option<Point2<f64>> {
        if p_camera.z <= 0.0 {
            return None;
        }
        let n = Point2::new(p_camera.x / p_camera.z, p_camera.y / p_camera.z);
        let d = self.distortion.distort(n);
        Some(Point2::new(
            self.fx * d.x + self.cx,
            self.fy * d.y + self.cy,
        ))
    }

    /// The point in the camera's optical frame seen at pixel `(u, v)` with z-depth `depth`
    /// (metres along +z, not along the ray).
    pub fn unproject(&self, pixel: &Point2<f64>, depth: f64) -> Point3<f64> {
        let d = Point2::new((pixel.x - self.cx) / self.fx, (pixel.y - self.cy) / self.fy);
        let n = self.distortion.undistort(d);
        Point3::new(n.x * depth, n.y * depth, depth)
    }
}

/// A named camera at one instant: where it is (`T_world_camera`, camera-to-world, optical
/// frame), how it projects, and its image size in pixels.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraFrame {
    /// Camera name, as in the `/camera/<name>/…` topics (`front`, `wrist`, …).
    pub name: String,
    /// The camera's pose in the world: maps optical-frame coordinates to world coordinates.
    pub t_world_camera: Pose,
    /// Projection model.
    pub intrinsics: PinholeIntrinsics,
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
}

impl CameraFrame {
    /// Projects a world point (metres) to pixel coordinates and its z-depth in metres; `None`
    /// when the point is behind the camera. Pixels outside the image are returned as they are.
    pub fn project_world(&self, p_world: &Point3<f64>) -> Option<(Point2<f64>, f64)> {
        let p_camera = self.t_world_camera.inverse_transform_point(p_world);
        self.intrinsics
            .project(&p_camera)
            .map(|uv| (uv, p_camera.z))
    }

    /// The world point seen at pixel `(u, v)` with z-depth `depth` metres.
    pub fn unproject_world(&self, pixel: &Point2<f64>, depth: f64) -> Point3<f64> {
        self.t_world_camera * self.intrinsics.unproject(pixel, depth)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Isometry3, Translation3, UnitQuaternion};

    #[test]
    fn off_centre_principal_point_projects_the_optical_axis_there() {
        let k = PinholeIntrinsics::new(500.0, 510.0, 100.0, 37.5);
        let uv = k.project(&Point3::new(0.0, 0.0, 2.0)).unwrap();
        assert_eq!((uv.x, uv.y), (100.0, 37.5));
        // 0.2 m right at 2 m depth: 500 · 0.1 pixels right of the principal point.
        let uv = k.project(&Point3::new(0.2, -0.4, 2.0)).unwrap();
        assert!((uv.x - 150.0).abs() < 1e-12 && (uv.y - (37.5 - 102.0)).abs() < 1e-12);
        assert!(k.project(&Point3::new(0.0, 0.0, -1.0)).is_none());
    }

    #[test]
    fn unproject_inverts_project_with_distortion() {
        for distortion in [
            Distortion::None,
            Distortion::PlumbBob([-0.28, 0.07, 0.001, -0.0005, 0.0]),
            Distortion::RationalPolynomial([0.1, -0.05, 0.001, 0.002, 0.01, 0.05, -0.01, 0.002]),
        ] {
            let k = PinholeIntrinsics {
                distortion,
                ..PinholeIntrinsics::new(600.0, 600.0, 330.0, 250.0)
            };
            for p in [
                Point3::new(0.1, -0.05, 1.0),
                Point3::new(-0.3, 0.2, 1.5),
                Point3::new(0.0, 0.0, 0.7),
            ] {
                let uv = k.project(&p).unwrap();
                let back = k.unproject(&uv, p.z);
                assert!((back - p).norm() < 1e-9, "{distortion:?}: {p} -> {back}");
            }
        }
    }

    #[test]
    fn world_projection_uses_camera_to_world_extrinsics() {
        // Camera 1 m above the origin looking straight down (+z optical = −z world).
        let rot = UnitQuaternion::from_euler_angles(std::f64::consts::PI, 0.0, 0.0);
        let cam = CameraFrame {
            name: "top".into(),
            t_world_camera: Isometry3::from_parts(Translation3::new(0.0, 0.0, 1.0), rot),
            intrinsics: PinholeIntrinsics::new(100.0, 100.0, 32.0, 24.0),
            width: 64,
            height: 48,
        };
        let (uv, depth) = cam.project_world(&Point3::new(0.0, 0.0, 0.0)).unwrap();
        assert!((depth - 1.0).abs() < 1e-12);
        assert!((uv.x - 32.0).abs() < 1e-12 && (uv.y - 24.0).abs() < 1e-12);
        let p = cam.unproject_world(&Point2::new(42.0, 24.0), 1.0);
        // Image +x is world +x for this camera (rotated π about x): 10 px = 0.1 m.
        assert!((p - Point3::new(0.1, 0.0, 0.0)).norm() < 1e-12);
    }

    #[test]
    fn ros_distortion_round_trip() {
        let d = Distortion::PlumbBob([0.1, 0.2, 0.3, 0.4, 0.5]);
        let (model, c) = d.to_ros();
        assert_eq!(Distortion::from_ros(model, &c).unwrap(), d);
        assert_eq!(
            Distortion::from_ros("plumb_bob", &[0.0; 5]).unwrap(),
            Distortion::None
        );
        assert!(Distortion::from_ros("kannala_brandt", &[0.1, 0.0, 0.0, 0.0]).is_err());
    }
}
