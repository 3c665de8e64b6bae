//! Real spherical harmonics up to degree 3 in the convention of the 3DGS reference code (and
//! gsplat): the constants, the sign pattern and the coefficient order of `eval_sh`, and their
//! rotation, so that a rotated Gaussian keeps its view-dependent colour.

use nalgebra::{DMatrix, Matrix3, Vector3};

/// Highest supported degree.
pub const MAX_DEGREE: usize = 3;

/// The degree-0 SH basis constant 1/(2√π): colour = 0.5 + C0 · DC.
pub const SH_C0: f64 = 0.282_094_791_773_878_14;
const C0: f64 = SH_C0;
const C1: f64 = 0.488_602_511_902_919_9;
const C2: [f64; 5] = [
    1.092_548_430_592_079_2,
    -1.092_548_430_592_079_2,
    0.315_391_565_252_520_05,
    -1.092_548_430_592_079_2,
    0.546_274_215_296_039_6,
];
const C3: [f64; 7] = [
    -0.590_043_589_926_643_5,
    2.890_611_442_640_554,
    -0.457_045_799_464_465_8,
    0.373_176_332_590_115_4,
    -0.457_045_799_464_465_8,
    1.445_305_721_320_277,
    -0.590_043_589_926_643_5,
];

/// Number of coefficients per colour channel for `degree`: (degree + 1)².
pub fn coefficient_count(degree: usize) -> usize {
    (degree + 1) * (degree + 1)
}

/// The degree whose coefficient count is `count`, if any.
pub fn degree_of(count: usize) -> Option<usize> {
    (0..=MAX_DEGREE).find(|d| coefficient_count(*d) == count)
}

/// The basis values `Y_k(d)` for a unit direction `d`, k in 3DGS order (at most 16).
pub fn basis(degree: usize, d: &Vector3<f64>) -> Vec<f64> {
    let (x, y, z) = (d.x, d.y, d.z);
    let mut out = vec![C0];
    if degree >= 1 {
        out.extend([-C1 * y, C1 * z, -C1 * x]);
    }
    if degree >= 2 {
        let (xx, yy, zz, xy, yz, xz) = (x * x, y * y, z * z, x * y, y * z, x * z);
        out.extend([
            C2[0] * xy,
            C2[1] * yz,
            C2[2] * (2.0 * zz - xx - yy),
            C2[3] * xz,
            C2[4] * (xx - yy),
        ]);
        if degree >= 3 {
            out.extend([
                C3[0] * y * (3.0 * xx - yy),
                C3[1] * xy * z,
                C3[2] * y * (4.0 * zz - xx - yy),
                C3[3] * z * (2.0 * zz - 3.0 * xx - 3.0 * yy),
                C3[4] * x * (4.0 * zz - xx - yy),
                C3[5] * z * (xx - yy),
                C3[6] * x * (xx - 3.0 * yy),
            ]);
        }
    }
    out
}

/// The gradients `∂Y_k/∂(x, y, z)` of the basis polynomials of [`basis`] at `d` (the
/// polynomials themselves, not restricted to the sphere), k in 3DGS order.
pub fn basis_gradient(degree: usize, d: &Vector3<f64>) -> Vec<[f64; 3]> {
    let (x, y, z) = (d.x, d.y, d.z);
    let mut out = vec![[0.0; 3]];
    if degree >= 1 {
        out.extend([[0.0, -C1, 0.0], [0.0, 0.0, C1], [-C1, 0.0, 0.0]]);
    }
    if degree >= 2 {
        out.extend([
            [C2[0] * y, C2[0] * x, 0.0],
            [0.0, C2[1] * z, C2[1] * y],
            [-2.0 * C2[2] * x, -2.0 * C2[2] * y, 4.0 * C2[2] * z],
            [C2[3] * z, 0.0, C2[3] * x],
            [2.0 * C2[4] * x, -2.0 * C2[4] * y, 0.0],
        ]);
        if degree >= 3 {
            let (xx, yy, zz) = (x * x, y * y, z * z);
            out.extend([
                [6.0 * C3[0] * x * y, C3[0] * (3.0 * xx - 3.0 * yy), 0.0],
                [C3[1] * y * z, C3[1] * x * z, C3[1] * x * y],
                [
                    -2.0 * C3[2] * x * y,
                    C3[2] * (4.0 * zz - xx - 3.0 * yy),
                    8.0 * C3[2] * y * z,
                ],
                [
                    -6.0 * C3[3] * x * z,
                    -6.0 * C3[3] * y * z,
                    C3[3] * (6.0 * zz - 3.0 * xx - 3.0 * yy),
                ],
                [
                    C3[4] * (4.0 * zz - 3.0 * xx - yy),
                    -2.0 * C3[4] * x * y,
                    8.0 * C3[4] * x * z,
                ],
                [2.0 * C3[5] * x * z, -2.0 * C3[5] * y * z, C3[5] * (xx - yy)],
                [C3[6] * (3.0 * xx - 3.0 * yy), -6.0 * C3[6] * x * y, 0.0],
            ]);
        }
    }
    out
}

/// The RGB colour of coefficients `sh` (k-major, `[k][channel]`) seen along unit direction `d`
/// (from the camera to the Gaussian), with the 3DGS offset of 0.5 and clamping at 0.
pub fn eval(degree: usize, sh: &[[f32; 3]], d: &Vector3<f64>) -> [f64; 3] {
    let b = basis(degree, d);
    let mut c = [0.5; 3];
    for (k, coeff) in sh.iter().take(b.len()).enumerate() {
        for ch in 0..3 {
            c[ch] += b[k] * coeff[ch] as f64;
        }
    }
    c.map(|v| v.max(0.0))
}

/// [`eval`] in f32 for 16 Gaussians at once, one per lane, as the renderer's projection runs
/// it: `sh[k][channel][lane]` the coefficients (k-major, the first `(degree + 1)²` used),
/// `(x, y, z)[lane]` unit directions from the camera to each Gaussian. Element-wise code that
/// the compiler vectorizes; multiply-adds are `mul_add`, rounded once on every instruction set.
#[inline(always)]
pub(crate) fn eval_lanes(
    degree: usize,
    sh: &[[[f32; 16]; 3]; 16],
    x: &[f32; 16],
    y: &[f32; 16],
    z: &[f32; 16],
) -> [[f32; 16]; 3] {
    let n = coefficient_count(degree.min(MAX_DEGREE));
    let mut c = [[0.5f32; 16]; 3];
    for i in 0..16 {
        let (x, y, z) = (x[i], y[i], z[i]);
        let mut b = [0.0f32; 16];
        b[0] = C0 as f32;
        let c1 = C1 as f32;
        b[1] = -c1 * y;
        b[2] = c1 * z;
        b[3] = -c1 * x;
        let (xx, yy, zz, xy, yz, xz) = (x * x, y * y, z * z, x * y, y * z, x * z);
        b[4] = C2[0] as f32 * xy;
        b[5] = C2[1] as f32 * yz;
        b[6] = C2[2] as f32 * (2.0 * zz - xx - yy);
        b[7] = C2[3] as f32 * xz;
        b[8] = C2[4] as f32 * (xx - yy);
        b[9] = C3[0] as f32 * y * (3.0 * xx - yy);
        b[10] = C3[1] as f32 * xy * z;
        b[11] = C3[2] as f32 * y * (4.0 * zz - xx - yy);
        b[12] = C3[3] as f32 * z * (2.0 * zz - 3.0 * xx - 3.0 * yy);
        b[13] = C3[4] as f32 * x * (4.0 * zz - xx - yy);
        b[14] = C3[5] as f32 * z * (xx - yy);
        b[15] = C3[6] as f32 * x * (xx - 3.0 * yy);
        for ch in 0..3 {
            let mut acc = c[ch][i];
            for k in 0..n {
                acc = b[k].mul_add(sh[k][ch][i], acc);
            }
            c[ch][i] = acc.max(0.0);
        }
    }
    c
}

/// Per-band rotation matrices that map SH coefficients of a function `f` to those of
/// `f ∘ R⁻¹` (the function rotated by `R`): `sh'_band = D_band · sh_band`.
///
/// Each band's matrix is found by fitting: the basis at `2l + 1` well-spread directions `d_i`
/// must satisfy `Y(R d_i) = Dᵀ`-related identities; solving the small linear system is exact
/// up to rounding and avoids hand-written Wigner formulas for this sign convention.
#[derive(Debug, Clone)]
pub struct ShRotation {
    /// `bands[l]` is the (2l+1)×(2l+1) matrix of band l (band 0 is the identity).
    bands: Vec<DMatrix<f64>>,
}

impl ShRotation {
    /// The rotation of SH coefficients by the rotation matrix `r`.
    pub fn new(r: &Matrix3<f64>, degree: usize) -> Self {
        let mut bands = vec![DMatrix::identity(1, 1)];
        for l in 1..=degree.min(MAX_DEGREE) {
            let n = 2 * l + 1;
            let offset = l * l;
            // Sample directions spread over the sphere (a fixed spiral, more than needed,
            // solved in the least-squares sense for conditioning).
            let m = 4 * n;
            let mut a = DMatrix::zeros(m, n);
            let mut b = DMatrix::zeros(m, n);
            for i in 0..m {
                let t = (i as f64 + 0.5) / m as f64;
                let z = 1.0 - 2.0 * t;
                let rho = (1.0 - z * z).sqrt();
                let phi = i as f64 * 2.399_963_229_728_653; // golden angle
                let d = Vector3::new(rho * phi.cos(), rho * phi.sin(), z);
                let y = basis(l, &d);
                // f'(R d) = f(d): Σ sh'_k Y_k(R d) = Σ sh_k Y_k(d) for all sh, so
                // Y(R d)ᵀ · D = Y(d)ᵀ.
                let yr = basis(l, &(r * d));
                for k in 0..n {
                    a[(i, k)] = yr[offset + k];
                    b[(i, k)] = y[offset + k];
                }
            }
            let d = (a.transpose() * &a)
                .try_inverse()
                .map(|inv| inv * a.transpose() * b)
                .unwrap_or_else(|| DMatrix::identity(n, n));
            // Σ_k sh'_k Y_k(R d) = Σ_j sh_j Y_j(d) with Y(R d)ᵀ D = Y(d)ᵀ gives sh' = D sh.
            bands.push(d);
        }
        Self { bands }
    }

    /// [`apply`](Self::apply) in f64.
    pub fn apply_f64(&self, sh: &mut [[f64; 3]]) {
        self.apply_bands(sh, false);
    }

    /// The transpose of [`apply_f64`](Self::apply_f64): gradients with respect to rotated
    /// coefficients become gradients with respect to the coefficients before the rotation.
    pub fn apply_transpose_f64(&self, sh: &mut [[f64; 3]]) {
        self.apply_bands(sh, true);
    }

    fn apply_bands(&self, sh: &mut [[f64; 3]], transpose: bool) {
        for (l, band) in self.bands.iter().enumerate().skip(1) {
            let offset = l * l;
            let n = 2 * l + 1;
            if sh.len() < offset + n {
                break;
            }
            let mut v = [[0.0f64; 3]; 2 * MAX_DEGREE + 1];
            v[..n].copy_from_slice(&sh[offset..offset + n]);
            for (row, slot) in sh[offset..offset + n].iter_mut().enumerate() {
                let mut acc = [0.0f64; 3];
                for (k, vk) in v[..n].iter().enumerate() {
                    let d = if transpose {
                        band[(k, row)]
                    } else {
                        band[(row, k)]
                    };
                    for ch in 0..3 {
                        acc[ch] += d * vk[ch];
                    }
                }
                *slot = acc;
            }
        }
    }

    /// Rotates one Gaussian's coefficients (k-major `[k][channel]`) in place.
    pub fn apply(&self, sh: &mut [[f32; 3]]) {
        let mut wide: Vec<[f64; 3]> = sh.iter().map(|c| c.map(f64::from)).collect();
        self.apply_bands(&mut wide, false);
        for (slot, v) in sh.iter_mut().zip(&wide) {
            *slot = v.map(|x| x as f32);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Rotation3;

    #[test]
    fn the_f32_lane_evaluation_matches_the_f64_one() {
        let sh: Vec<[f32; 3]> = (0..16)
            .map(|k| [0.1 * k as f32 - 0.5, 0.2, -0.03 * k as f32])
            .collect();
        let d = Vector3::new(0.3, -0.5, 0.81).normalize();
        // Every degree, the same Gaussian in all 16 lanes but for a scale per lane.
        for degree in 0..=MAX_DEGREE {
            let mut lanes = [[[0.0f32; 16]; 3]; 16];
            for (k, coeff) in sh.iter().enumerate() {
                for ch in 0..3 {
                    for (i, v) in lanes[k][ch].iter_mut().enumerate() {
                        *v = coeff[ch] * (1.0 + i as f32 / 16.0);
                    }
                }
            }
            let d32 = d.cast::<f32>();
            let b = eval_lanes(degree, &lanes, &[d32.x; 16], &[d32.y; 16], &[d32.z; 16]);
            for (i, _) in b[0].iter().enumerate() {
                let scaled: Vec<[f32; 3]> = sh
                    .iter()
                    .map(|c| c.map(|v| v * (1.0 + i as f32 / 16.0)))
                    .collect();
                let a = eval(degree, &scaled, &d);
                for c in 0..3 {
                    assert!((a[c] - b[c][i] as f64).abs() < 1e-5, "degree {degree}");
                }
            }
        }
    }

    #[test]
    fn the_basis_gradient_matches_finite_differences() {
        let d = Vector3::new(0.31, -0.52, 0.79);
        let g = basis_gradient(3, &d);
        assert_eq!(g.len(), 16);
        let h = 1e-6;
        for axis in 0..3 {
            let (mut a, mut b) = (d, d);
            a[axis] += h;
            b[axis] -= h;
            let (ya, yb) = (basis(3, &a), basis(3, &b));
            for k in 0..16 {
                let fd = (ya[k] - yb[k]) / (2.0 * h);
                assert!(
                    (fd - g[k][axis]).abs() < 1e-8,
                    "k {k} axis {axis}: {fd} vs {}",
                    g[k][axis]
                );
            }
        }
    }

    #[test]
    fn the_dc_term_gives_the_3dgs_colour() {
        // 3DGS stores colour c as (c − 0.5) / C0 in f_dc.
        let sh = [[((0.8 - 0.5) / C0) as f32, ((0.2 - 0.5) / C0) as f32, 0.0]];
        let c = eval(0, &sh, &Vector3::z());
        assert!(
            (c[0] - 0.8).abs() < 1e-6 && (c[1] - 0.2).abs() < 1e-6 && (c[2] - 0.5).abs() < 1e-9
        );
    }

    #[test]
    fn rotated_coefficients_evaluate_the_rotated_function() {
        let r = Rotation3::from_euler_angles(0.3, -1.1, 2.0).into_inner();
        let rot = ShRotation::new(&r, 3);
        let mut sh: Vec<[f32; 3]> = (0..16)
            .map(|k| {
                [
                    0.1 * k as f32 - 0.7,
                    (k as f32 * 0.37).sin(),
                    0.05 * k as f32,
                ]
            })
            .collect();
        let original = sh.clone();
        rot.apply(&mut sh);
        for i in 0..50 {
            let t = i as f64 * 0.731;
            let d = Vector3::new(
                t.cos() * (1.3 * t).sin(),
                t.sin() * (1.3 * t).sin(),
                (1.3 * t).cos(),
            )
            .normalize();
            // The rotated function seen from R d equals the original seen from d (before the
            // clamp at zero, so compare the raw sums).
            let raw = |sh: &[[f32; 3]], d: &Vector3<f64>| {
                let b = basis(3, d);
                (0..3)
                    .map(|c| (0..16).map(|k| b[k] * sh[k][c] as f64).sum::<f64>())
                    .collect::<Vec<_>>()
            };
            let a = raw(&sh, &(r * d));
            let b = raw(&original, &d);
            for c in 0..3 {
                assert!(
                    (a[c] - b[c]).abs() < 1e-5,
                    "direction {i} channel {c}: {} vs {}",
                    a[c],
                    b[c]
                );
            }
        }
    }

    #[test]
    fn identity_rotation_changes_nothing_and_degrees_are_counted() {
        let rot = ShRotation::new(&Matrix3::identity(), 3);
        let mut sh: Vec<[f32; 3]> = (0..16).map(|k| [k as f32; 3]).collect();
        let before = sh.clone();
        rot.apply(&mut sh);
        for (a, b) in sh.iter().zip(&before) {
            for c in 0..3 {
                assert!((a[c] - b[c]).abs() < 1e-4);
            }
        }
        assert_eq!(degree_of(16), Some(3));
        assert_eq!(degree_of(9), Some(2));
        assert_eq!(degree_of(10), None);
    }
}
