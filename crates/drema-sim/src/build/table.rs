//! Step 3, table: a seeded RANSAC plane refined by least squares, and the convex hull of its
//! inliers.

use nalgebra::{Matrix3, Point3, SymmetricEigen, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::world::outline::*;

use super::options::*;
use super::views::*;

/// The table plane `[n, d]` (n unit, up) and the hull of its inliers.
#[derive(Debug, Clone)]
pub(super) struct Table {
    pub(super) normal: Vector3<f64>,
    pub(super) d: f64,
    pub(super) hull: Vec<Point3<f64>>,
    pub(super) inlier_fraction: f64,
}

impl Table {
    pub(super) fn height(&self, p: &Point3<f64>) -> f64 {
        self.normal.dot(&p.coords) + self.d
    }

    /// Whether `p`'s projection lies inside the hull, at least `margin` metres from its edges.
    pub(super) fn contains(&self, p: &Point3<f64>, margin: f64) -> bool {
        let n = self.hull.len();
        (0..n).all(|i| {
            let a = self.hull[i];
            let b = self.hull[(i + 1) % n];
            let edge = b - a;
            let cross = edge.cross(&(p - a)).dot(&self.normal);
            cross / edge.norm().max(1e-12) >= margin
        })
    }
}

/// RANSAC plane (seeded) on the non-robot points, refined by least squares on its inliers, and
/// the convex hull of the inliers.
pub(super) fn fit_table(points: &[ViewPoints], options: &BuildOptions) -> Result<Table, String> {
    let all: Vec<Point3<f64>> = points
        .iter()
        .flat_map(|v| {
            v.points
                .iter()
                .zip(&v.robot)
                .filter(|(_, r)| !**r)
                .map(|(p, _)| *p)
        })
        .collect();
    if all.len() < 100 {
        return Err(format!("only {} scene points", all.len()));
    }
    let step = (all.len() / 30_000).max(1);
    let sample: Vec<Point3<f64>> = all.iter().step_by(step).copied().collect();
    let mut rng = ChaCha8Rng::seed_from_u64(options.seed);
    let tol = options.plane_tolerance;
    let mut best: Option<(usize, Vector3<f64>, f64)> = None;
    for _ in 0..options.ransac_iterations {
        let [a, b, c] = [0; 3].map(|_| sample[rng.random_range(0..sample.len())]);
        let Some(n) = (b - a).cross(&(c - a)).try_normalize(1e-12) else {
            continue;
        };
        let d = -n.dot(&a.coords);
        let count = sample
            .iter()
            .filter(|p| (n.dot(&p.coords) + d).abs() < tol)
            .count();
        if best.as_ref().is_none_or(|(c, _, _)| count > *c) {
            best = Some((count, n, d));
        }
    }
    let (_, n, d) = best.ok_or("every RANSAC sample was degenerate")?;
    let inliers: Vec<Point3<f64>> = sample
        .iter()
        .filter(|p| (n.dot(&p.coords) + d).abs() < tol)
        .copied()
        .collect();
    let fraction = inliers.len() as f64 / sample.len() as f64;
    if fraction < 0.2 {
        return Err(format!(
            "the best plane holds only {:.0} % of the points",
            fraction * 100.0
        ));
    }
    // Least-squares refinement: the covariance's smallest eigenvector.
    let mean = inliers.iter().fold(Vector3::zeros(), |s, p| s + p.coords) / inliers.len() as f64;
    let cov = inliers.iter().fold(Matrix3::zeros(), |s, p| {
        let q = p.coords - mean;
        s + q * q.transpose()
    });
    let eig = SymmetricEigen::new(cov);
    let (imin, _) = eig
        .eigenvalues
        .iter()
        .enumerate()
        .min_by(|a, b| a.1.total_cmp(b.1))
        .ok_or("no eigenvalues")?;
    let mut normal = eig.eigenvectors.column(imin).into_owned().normalize();
    // World z is up (DESIGN.md): the normal points to +z.
    if normal.z < 0.0 {
        normal = -normal;
    }
    let d = -normal.dot(&mean);
    // Hull of the inliers in the plane.
    let e1 = normal
        .cross(&if normal.x.abs() < 0.9 {
            Vector3::x()
        } else {
            Vector3::y()
        })
        .normalize();
    let e2 = normal.cross(&e1);
    let mut pts2: Vec<(f64, f64)> = inliers
        .iter()
        .map(|p| (p.coords.dot(&e1), p.coords.dot(&e2)))
        .collect();
    let hull2 = convex_hull_2d(&mut pts2);
    let hull = hull2
        .into_iter()
        .map(|(x, y)| Point3::from(e1 * x + e2 * y - normal * d))
        .collect();
    Ok(Table {
        normal,
        d,
        hull,
        inlier_fraction: fraction,
    })
}
