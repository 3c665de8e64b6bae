//! Tests of the kinematic chain, IK and `package://` resolution.

use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Point3, Vector3};

use crate::SimError;

use super::chain::*;
use super::config::*;
use super::ik::*;
use super::package::*;

#[test]
fn panda_chain_has_seven_arm_joints_and_the_tcp_where_expected() {
    let panda = RobotModel::panda();
    assert_eq!(panda.dof(), 7);
    assert_eq!(panda.arm_joint_names()[0], "panda_joint1");
    assert_eq!(panda.gripper.len(), 2);
    // At q = 0 the arm stands straight: flange 0.333 + 0.316 + 0.384 − 0.107 = 0.926 m up
    // after joint 6's offset folds the wrist (x = 0.088); the TCP 0.1034 m below the flange.
    let t = panda.fk(&[0.0; 7]);
    let p = t.translation.vector;
    assert!(
        (p - Vector3::new(0.088, 0.0, 0.926 - 0.1034)).norm() < 1e-9,
        "{p}"
    );
    // The hand points down (TCP z = −world z).
    assert!((t.rotation * Vector3::z() + Vector3::z()).norm() < 1e-9);
}

#[test]
fn jacobian_matches_finite_differences() {
    let panda = RobotModel::panda();
    let q = [0.1, 0.3, -0.2, -1.8, 0.4, 1.9, 0.5];
    let (t0, jac) = panda.jacobian(&q);
    let h = 1e-7;
    for c in 0..7 {
        let mut qh = q;
        qh[c] += h;
        let t1 = panda.fk(&qh);
        let v = (t1.translation.vector - t0.translation.vector) / h;
        let w = (t1.rotation * t0.rotation.inverse()).scaled_axis() / h;
        for r in 0..3 {
            assert!((jac[(r, c)] - v[r]).abs() < 1e-5, "linear {r},{c}");
            assert!((jac[(r + 3, c)] - w[r]).abs() < 1e-5, "angular {r},{c}");
        }
    }
}

#[test]
fn ik_reaches_reachable_targets_within_limits() {
    let panda = RobotModel::panda();
    let limits = panda.arm_limits();
    for (i, q_true) in [
        [0.2, 0.4, -0.1, -2.0, 0.1, 2.3, 0.6],
        [-0.6, 0.1, 0.3, -1.5, -0.2, 1.6, 1.2],
        [0.9, -0.3, -0.4, -2.4, 0.5, 2.8, -0.3],
    ]
    .iter()
    .enumerate()
    {
        let target = panda.fk(q_true);
        let sol = panda
            .inverse_kinematics(&target, &PANDA_REST, &IkOptions::default())
            .unwrap_or_else(|e| panic!("target {i}: {e}"));
        assert!(sol.position_error < 1e-4 && sol.orientation_error < 1e-3);
        let reached = panda.fk(&sol.q);
        assert!((reached.translation.vector - target.translation.vector).norm() < 1e-4);
        for (qi, [lo, hi]) in sol.q.iter().zip(&limits) {
            assert!(qi >= lo && qi <= hi);
        }
    }
}

#[test]
fn the_rest_bias_keeps_the_redundant_joint_near_rest() {
    // The Panda has one redundant DoF: many elbows reach the same TCP pose. Started far
    // from rest, the biased solver ends nearer the rest posture than the unbiased one.
    let panda = RobotModel::panda();
    let target = panda.fk(&PANDA_REST);
    let seed = [0.8, 0.3, -0.9, -1.2, 0.7, 1.0, 0.2];
    let biased = IkOptions::default();
    let unbiased = IkOptions {
        rest_gain: 0.0,
        ..IkOptions::default()
    };
    let a = panda.solve_from(&target, &seed, &biased);
    let b = panda.solve_from(&target, &seed, &unbiased);
    assert!(a.converged(&biased) && b.converged(&unbiased));
    let dist = |q: &[f64]| {
        q.iter()
            .zip(&PANDA_REST)
            .map(|(x, r)| (x - r).powi(2))
            .sum::<f64>()
            .sqrt()
    };
    assert!(
        dist(&a.q) < 0.5 * dist(&b.q),
        "biased {} vs unbiased {}",
        dist(&a.q),
        dist(&b.q)
    );
}

#[test]
fn unreachable_targets_are_reported_with_their_residual() {
    let panda = RobotModel::panda();
    // 2 m away: far beyond the Panda's ~0.85 m reach.
    let target = Isometry3::translation(2.0, 0.0, 0.5);
    let err = panda
        .inverse_kinematics(&target, &PANDA_REST, &IkOptions::default())
        .unwrap_err();
    assert!(err.position_error > 0.9, "{err}");
    assert_eq!(err.best.len(), 7);
}

#[test]
fn package_uris_cannot_escape_their_root() {
    let dir = std::env::temp_dir().join(format!("drema-pkg-{}", std::process::id()));
    std::fs::create_dir_all(dir.join("pkg/meshes")).unwrap();
    std::fs::write(dir.join("pkg/meshes/a.stl"), b"solid a\nendsolid a\n").unwrap();
    std::fs::write(dir.join("secret.stl"), b"solid s\nendsolid s\n").unwrap();
    let r = PackageResolver::with_roots_only([dir.clone()]);
    let ok = r
        .resolve("package://pkg/meshes/a.stl", Path::new("/"))
        .unwrap();
    assert!(ok.ends_with("pkg/meshes/a.stl"));
    for bad in [
        "package://pkg/../secret.stl",
        "package://../secret.stl",
        "package:///etc/passwd",
    ] {
        assert!(
            matches!(
                r.resolve(bad, Path::new("/")),
                Err(SimError::PathEscapesRoot { .. })
            ),
            "{bad}"
        );
    }
    match r.resolve("package://pkg/meshes/missing.stl", Path::new("/")) {
        Err(SimError::MissingMesh { uri, searched }) => {
            assert_eq!(uri, "package://pkg/meshes/missing.stl");
            // The root, then the URDF's own folder ("/") as a root and as the package's root.
            assert_eq!(
                searched,
                vec![
                    dir.join("pkg/meshes/missing.stl"),
                    PathBuf::from("/pkg/meshes/missing.stl"),
                    PathBuf::from("/meshes/missing.stl"),
                ]
            );
        }
        other => panic!("{other:?}"),
    }
    std::fs::remove_dir_all(&dir).ok();
}

/// `(triangles, Kd colours)` of one of the bundled Panda's OBJ + MTL files, read with a
/// parser of the test's own (not mesh-loader).
fn bundled_mesh(name: &str) -> (Vec<[Point3<f64>; 3]>, Vec<[f64; 3]>) {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/drema_panda/meshes");
    let obj = std::fs::read_to_string(dir.join(format!("{name}.obj"))).unwrap();
    let mtl = std::fs::read_to_string(dir.join(format!("{name}.mtl"))).unwrap();
    let mut v = Vec::new();
    let mut tris = Vec::new();
    for line in obj.lines() {
        let p: Vec<&str> = line.split_whitespace().collect();
        match p.first() {
            Some(&"v") => v.push(Point3::new(
                p[1].parse().unwrap(),
                p[2].parse().unwrap(),
                p[3].parse().unwrap(),
            )),
            Some(&"f") => {
                let i: Vec<usize> = p[1..]
                    .iter()
                    .map(|t| t.parse::<usize>().unwrap() - 1)
                    .collect();
                tris.push([v[i[0]], v[i[1]], v[i[2]]]);
            }
            _ => {}
        }
    }
    let kd = mtl
        .lines()
        .filter_map(|l| l.strip_prefix("Kd "))
        .map(|l| {
            let c: Vec<f64> = l.split_whitespace().map(|x| x.parse().unwrap()).collect();
            [c[0], c[1], c[2]]
        })
        .collect();
    (tris, kd)
}

#[test]
fn the_panda_surface_lies_on_its_own_meshes_in_their_colours() {
    use super::appearance::*;
    let panda = RobotModel::panda();
    // The visuals are the built-in package's meshes, resolved to files that exist.
    for link in &panda.urdf.links {
        for v in &link.visual {
            match &v.geometry {
                rapier3d_urdf::urdf_rs::Geometry::Mesh { filename, .. } => {
                    assert!(Path::new(filename).is_file(), "{filename}")
                }
                other => panic!("link {}: a primitive visual {other:?}", link.name),
            }
        }
    }
    let surfaces = link_surfaces(&panda, 0.004, 0).unwrap();
    let area = |t: &[Point3<f64>; 3]| 0.5 * (t[1] - t[0]).cross(&(t[2] - t[0])).norm();
    for (link, mesh) in [
        ("panda_leftfinger", "finger"),
        ("panda_rightfinger", "finger"),
        ("panda_link1", "link1"),
        ("panda_hand", "hand"),
    ] {
        let (tris, kd) = bundled_mesh(mesh);
        let surface = surfaces.iter().find(|s| s.link == link).unwrap();
        let expected: f64 = tris.iter().map(area).sum();
        assert!(
            (surface.area - expected).abs() < 1e-6 * expected,
            "{link}: {} against {expected} m²",
            surface.area
        );
        assert!(surface.samples.len() as f64 >= 0.9 * expected / 0.004f64.powi(2));
        // Every sample has one of the mesh's own material colours (no URDF colour wins).
        for s in &surface.samples {
            assert!(
                kd.iter()
                    .any(|c| (0..3).all(|k| (c[k] - s.color[k]).abs() < 1e-6)),
                "{link}: colour {:?} is none of {kd:?}",
                s.color
            );
        }
    }
    // The right finger is the left one turned half a turn about z: mirrored in y.
    let side = |link: &str| {
        let s = surfaces.iter().find(|s| s.link == link).unwrap();
        s.samples.iter().map(|p| p.position.y).sum::<f64>() / s.samples.len() as f64
    };
    let (left, right) = (side("panda_leftfinger"), side("panda_rightfinger"));
    assert!(left > 0.005 && right < -0.005, "{left} {right}");
    // Links without geometry have no samples.
    let tcp = surfaces.iter().find(|s| s.link == "panda_tcp").unwrap();
    assert!(tcp.samples.is_empty());
}

/// A one-link robot whose visual is an OBJ cube with an MTL and a two-colour PNG texture
/// (left half of the image red, right half blue), in `dir`.
fn textured_cube_robot(dir: &Path) -> RobotModel {
    let mut obj = String::from("mtllib cube.mtl\n");
    let v = [
        [-1, -1, -1],
        [1, -1, -1],
        [1, 1, -1],
        [-1, 1, -1],
        [-1, -1, 1],
        [1, -1, 1],
        [1, 1, 1],
        [-1, 1, 1],
    ];
    for p in v {
        obj += &format!(
            "v {} {} {}\n",
            p[0] as f64 * 0.05,
            p[1] as f64 * 0.05,
            p[2] as f64 * 0.05
        );
    }
    // u = 0.25 on the −x half, 0.75 on the +x half.
    obj += "vt 0.25 0.5\nvt 0.75 0.5\nusemtl skin\n";
    let faces = [
        [1, 2, 3, 4],
        [5, 8, 7, 6],
        [1, 5, 6, 2],
        [2, 6, 7, 3],
        [3, 7, 8, 4],
        [4, 8, 5, 1],
    ];
    for f in faces {
        let t = |i: usize| if v[i - 1][0] < 0 { 1 } else { 2 };
        obj += &format!(
            "f {}/{} {}/{} {}/{}\nf {}/{} {}/{} {}/{}\n",
            f[0],
            t(f[0]),
            f[1],
            t(f[1]),
            f[2],
            t(f[2]),
            f[0],
            t(f[0]),
            f[2],
            t(f[2]),
            f[3],
            t(f[3])
        );
    }
    std::fs::write(dir.join("cube.obj"), obj).unwrap();
    std::fs::write(
        dir.join("cube.mtl"),
        "newmtl skin\nKd 1 1 1\nmap_Kd skin.png\n",
    )
    .unwrap();
    let mut png = drema_core::image::RgbImage::zeros(4, 4);
    for y in 0..4 {
        for x in 0..4 {
            let c = if x < 2 { [255, 0, 0] } else { [0, 0, 255] };
            png.pixel_mut(x, y).unwrap().copy_from_slice(&c);
        }
    }
    std::fs::write(dir.join("skin.png"), png.to_png()).unwrap();
    let urdf = r#"<robot name="cube">
  <link name="base"/>
  <link name="box">
    <visual><geometry><mesh filename="cube.obj"/></geometry></visual>
  </link>
  <link name="tip"/>
  <joint name="j1" type="revolute"><parent link="base"/><child link="box"/>
    <axis xyz="0 0 1"/><limit lower="-1" upper="1" effort="10" velocity="1"/></joint>
  <joint name="j2" type="fixed"><parent link="box"/><child link="tip"/></joint>
</robot>"#;
    std::fs::write(dir.join("cube.urdf"), urdf).unwrap();
    let config = Some(RobotDescription::without_gripper("tip"));
    RobotModel::from_urdf_file(
        &dir.join("cube.urdf"),
        &PackageResolver::with_roots_only([]),
        config,
    )
    .unwrap()
}

#[test]
fn mesh_visuals_are_sampled_on_their_triangles_and_coloured_by_their_texture() {
    use super::appearance::*;
    let dir = tempfile::tempdir().unwrap();
    let model = textured_cube_robot(dir.path());
    let surfaces = link_surfaces(&model, 0.005, 3).unwrap();
    let cube = surfaces.iter().find(|s| s.link == "box").unwrap();
    // f32 vertices: areas to about 1e-7 m².
    assert!((cube.area - 6.0 * 0.01).abs() < 1e-6, "{}", cube.area);
    let (mut red, mut blue) = (0, 0);
    for s in &cube.samples {
        let m = s.position.coords.amax();
        assert!((m - 0.05).abs() < 1e-7, "a sample {m} m from the centre");
        // Texture coordinates interpolate across a face: samples well inside a half take its
        // colour.
        if s.position.x < -0.02 {
            assert_eq!(s.color, [1.0, 0.0, 0.0], "at {:?}", s.position);
            red += 1;
        } else if s.position.x > 0.02 {
            assert_eq!(s.color, [0.0, 0.0, 1.0], "at {:?}", s.position);
            blue += 1;
        }
    }
    assert!(red > 100 && blue > 100, "{red} red, {blue} blue");
    // The distance points of robot removal cover the mesh too.
    let points = mesh_surface_points(&model, 0.003).unwrap();
    assert_eq!(points.len(), 1);
    assert!(
        points[0]
            .1
            .iter()
            .all(|p| (p.coords.amax() - 0.05).abs() < 1e-7)
    );
}

#[test]
fn unseen_links_are_completed_and_an_appearance_asset_reads_back() {
    use super::appearance::*;
    use drema_splat::cloud::{GaussianCloud, SplatKind};
    let panda = RobotModel::panda();
    let surfaces = link_surfaces(&panda, 0.004, 0).unwrap();
    let links: Vec<String> = panda.urdf.links.iter().map(|l| l.name.clone()).collect();
    // "Seen": Gaussians on link 1's whole surface, nothing elsewhere.
    let k1 = links.iter().position(|l| l == "panda_link1").unwrap();
    let mut seen = GaussianCloud::new(SplatKind::Gaussian3d, 0);
    for s in &surfaces[k1].samples {
        let p = s.position;
        seen.push(
            [p.x as f32, p.y as f32, p.z as f32],
            [-6.0; 3],
            [0.0, 0.0, 0.0, 1.0],
            3.0,
            &[[0.5, 0.5, 0.5]],
            Some(k1 as u16),
        );
    }
    let (whole, coverage) =
        complete_robot(&seen, &links, &surfaces, &[], &CompletionOptions::default());
    let c1 = &coverage[k1];
    assert!(c1.seen_fraction > 0.99 && c1.urdf_gaussians == 0, "{c1:?}");
    let hand = coverage.iter().find(|c| c.link == "panda_hand").unwrap();
    assert_eq!(hand.seen_fraction, 0.0);
    assert!(
        hand.urdf_gaussians > 500 && hand.fill_color == "material",
        "{hand:?}"
    );
    assert_eq!(whole.labels.as_ref().unwrap().len(), whole.len());
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("panda.ply");
    let asset = RobotAppearance {
        robot: panda.urdf.name.clone(),
        links: links.clone(),
        gaussians: whole.clone(),
    };
    asset.save(&path).unwrap();
    let back = RobotAppearance::load(&path).unwrap();
    assert_eq!(back.links, links);
    assert_eq!(back.robot, panda.urdf.name);
    assert_eq!(back.gaussians.len(), whole.len());
    // Relabelled to another link order by name; unknown links dropped.
    let other = vec!["panda_hand".to_string(), "elsewhere".to_string()];
    let hand_only = back.for_links(&other);
    assert_eq!(hand_only.len(), hand.urdf_gaussians);
    assert!(hand_only.labels.unwrap().iter().all(|&l| l == 0));
    // A plain 3DGS PLY is not an asset.
    drema_splat::ply::write_ply(&path, &whole).unwrap();
    let err = RobotAppearance::load(&path).unwrap_err().to_string();
    assert!(
        err.contains("panda.ply") && err.contains("not a drema robot appearance"),
        "{err}"
    );
}

#[test]
fn an_ik_failure_names_the_joint_limit_that_blocked_it() {
    // One revolute joint limited to ±1 rad: a TCP turned 1.5 rad is reachable only 0.5 rad
    // past the upper limit.
    let dir = tempfile::tempdir().unwrap();
    let model = textured_cube_robot(dir.path());
    let target = model.fk(&[1.5]);
    let e = model
        .inverse_kinematics(&target, &[0.0], &IkOptions::default())
        .unwrap_err();
    assert_eq!(e.blocked_by.len(), 1, "{:?}", e.blocked_by);
    assert_eq!(e.blocked_by[0].0, "j1");
    assert!((e.blocked_by[0].1 - 0.5).abs() < 1e-3, "{:?}", e.blocked_by);
    // Out of reach altogether: no joint limit is to blame.
    let panda = RobotModel::panda();
    let far = Isometry3::translation(2.0, 0.0, 0.5) * panda.fk(&PANDA_REST).rotation;
    let e = panda
        .inverse_kinematics(&far, &PANDA_REST, &IkOptions::default())
        .unwrap_err();
    assert!(e.blocked_by.is_empty(), "{:?}", e.blocked_by);
}
