//! Outlines on a plane (the table's): an orthonormal basis of the plane, convex hulls of
//! projected points, and whether a point lies inside one. Shared by the build (the table's
//! outline, object footprints, table completion) and the world model (what lies under a flat
//! object).

use nalgebra::Vector3;

/// Two unit vectors spanning the plane with unit normal `n`, such that `(e1, e2, n)` is
/// right-handed (so hulls counter-clockwise in `(e1, e2)` are counter-clockwise seen from
/// above).
pub(crate) fn plane_basis(n: &Vector3<f64>) -> (Vector3<f64>, Vector3<f64>) {
    let e1 = if n.x.abs() < 0.9 {
        Vector3::x()
    } else {
        Vector3::y()
    };
    let e1 = (e1 - n * n.dot(&e1)).normalize();
    (e1, n.cross(&e1))
}

/// Andrew's monotone chain: the counter-clockwise hull of `points`.
pub(crate) fn convex_hull_2d(points: &mut [(f64, f64)]) -> Vec<(f64, f64)> {
    points.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.total_cmp(&b.1)));
    let cross = |o: (f64, f64), a: (f64, f64), b: (f64, f64)| {
        (a.0 - o.0) * (b.1 - o.1) - (a.1 - o.1) * (b.0 - o.0)
    };
    let mut hull: Vec<(f64, f64)> = Vec::new();
    for pass in 0..2 {
        let start = hull.len();
        let iter: Box<dyn Iterator<Item = &(f64, f64)>> = if pass == 0 {
            Box::new(points.iter())
        } else {
            Box::new(points.iter().rev())
        };
        for &p in iter {
            while hull.len() >= start + 2
                && cross(hull[hull.len() - 2], hull[hull.len() - 1], p) <= 0.0
            {
                hull.pop();
            }
            hull.push(p);
        }
        hull.pop();
    }
    hull
}

/// Whether `q` lies inside the counter-clockwise convex polygon `hull`, or within `margin` of
/// it (a polygon of fewer than three corners contains nothing).
pub(crate) fn inside_convex(hull: &[(f64, f64)], q: (f64, f64), margin: f64) -> bool {
    let n = hull.len();
    n >= 3
        && (0..n).all(|i| {
            let (a, b) = (hull[i], hull[(i + 1) % n]);
            let (ex, ey) = (b.0 - a.0, b.1 - a.1);
            let cross = ex * (q.1 - a.1) - ey * (q.0 - a.0);
            cross / ex.hypot(ey).max(1e-12) >= -margin
        })
}
