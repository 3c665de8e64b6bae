//! Renders a PLY with drema's CPU renderer for the parity tests:
//! `render_ply CLOUD.ply CAMERA.json` prints `{color, alpha, depth_expected, depth_median}` as
//! JSON (row-major). CAMERA.json: `{width, height, fx, fy, cx, cy, t_world_camera: 4×4 row-major,
//! supersample}` with drema's pixel-centre convention (centres at integer coordinates).

use std::path::Path;

use drema_core::camera::{CameraFrame, PinholeIntrinsics};
use drema_splat::render::{RenderOptions, render};
use nalgebra::{Matrix3, Rotation3, Translation3, UnitQuaternion};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [ply, camera] = args.as_slice() else {
        return Err("usage: render_ply CLOUD.ply CAMERA.json".into());
    };
    let cloud = drema_splat::ply::read_ply(Path::new(ply))?;
    let c: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(camera)?)?;
    let num = |k: &str| c[k].as_f64().ok_or(format!("camera.{k} missing"));
    let m: Vec<f64> = c["t_world_camera"]
        .as_array()
        .ok_or("camera.t_world_camera missing")?
        .iter()
        .filter_map(|v| v.as_f64())
        .collect();
    if m.len() != 16 {
        return Err("t_world_camera must have 16 numbers".into());
    }
    let r = Matrix3::new(m[0], m[1], m[2], m[4], m[5], m[6], m[8], m[9], m[10]);
    let pose = nalgebra::Isometry3::from_parts(
        Translation3::new(m[3], m[7], m[11]),
        UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix(&r)),
    );
    let frame = CameraFrame {
        name: "parity".into(),
        t_world_camera: pose,
        intrinsics: PinholeIntrinsics::new(num("fx")?, num("fy")?, num("cx")?, num("cy")?),
        width: num("width")? as u32,
        height: num("height")? as u32,
    };
    let options = RenderOptions {
        supersample: c["supersample"].as_u64().unwrap_or(1) as u32,
        ..Default::default()
    };
    let out = &render(&cloud, &[frame], &options)[0];
    println!(
        "{}",
        serde_json::json!({
            "color": out.color,
            "alpha": out.alpha,
            "depth_expected": out.depth_expected,
            "depth_median": out.depth_median,
        })
    );
    Ok(())
}
