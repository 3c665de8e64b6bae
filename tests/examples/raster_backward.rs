//! The differentiable rasteriser for the autograd parity tests:
//! `raster_backward SCENE.json` renders the scene's f64 parameters from its camera and prints
//! `{color, alpha, depth, grad: {means, log_scales, rotations, opacity_logits, sh}}` as JSON,
//! the gradients being those of the linear loss Σ w·image with the scene's `weights`, and
//! `boxes` (per Gaussian its footprint box x0, y0, x1, y1 in whole pixels, or null where it is
//! not drawn).
//!
//! SCENE.json: `{kind: "3dgs" | "2dgs", sh_degree, means [[x, y, z]], log_scales [[3]],
//! rotations [[x, y, z, w]], opacity_logits [..], sh [[r, g, b]] (k-major per Gaussian),
//! camera: {width, height, fx, fy, cx, cy, t_world_camera: 4×4 row-major}, background [3],
//! weights: {color [[3]], alpha [..], depth [..]}}` — drema's pixel-centre convention.

use drema_core::camera::{CameraFrame, PinholeIntrinsics};
use drema_splat::cloud::SplatKind;
use drema_splat::optimize::Params;
use drema_splat::optimize::raster::{FrameGrad, RasterOptions, backward, forward};
use nalgebra::{Matrix3, Rotation3, Translation3, UnitQuaternion};
use serde_json::Value;

fn rows<const N: usize>(v: &Value, key: &str) -> Result<Vec<[f64; N]>, String> {
    v[key]
        .as_array()
        .ok_or(format!("{key} missing"))?
        .iter()
        .map(|row| {
            let r: Vec<f64> = row
                .as_array()
                .ok_or(format!("{key}: rows of {N}"))?
                .iter()
                .filter_map(Value::as_f64)
                .collect();
            r.try_into().map_err(|_| format!("{key}: rows of {N}"))
        })
        .collect()
}

fn values(v: &Value, key: &str) -> Result<Vec<f64>, String> {
    Ok(v[key]
        .as_array()
        .ok_or(format!("{key} missing"))?
        .iter()
        .filter_map(Value::as_f64)
        .collect())
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [scene] = args.as_slice() else {
        return Err("usage: raster_backward SCENE.json".into());
    };
    let s: Value = serde_json::from_str(&std::fs::read_to_string(scene)?)?;
    let params = Params {
        kind: match s["kind"].as_str() {
            Some("2dgs") => SplatKind::Surfel2d,
            _ => SplatKind::Gaussian3d,
        },
        sh_degree: s["sh_degree"].as_u64().ok_or("sh_degree missing")? as usize,
        means: rows(&s, "means")?,
        log_scales: rows(&s, "log_scales")?,
        rotations: rows(&s, "rotations")?,
        opacity_logits: values(&s, "opacity_logits")?,
        sh: rows(&s, "sh")?,
    };
    let c = &s["camera"];
    let num = |k: &str| c[k].as_f64().ok_or(format!("camera.{k} missing"));
    let m = values(c, "t_world_camera")?;
    if m.len() != 16 {
        return Err("t_world_camera must have 16 numbers".into());
    }
    let r = Matrix3::new(m[0], m[1], m[2], m[4], m[5], m[6], m[8], m[9], m[10]);
    let camera = CameraFrame {
        name: "parity".into(),
        t_world_camera: nalgebra::Isometry3::from_parts(
            Translation3::new(m[3], m[7], m[11]),
            UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix(&r)),
        ),
        intrinsics: PinholeIntrinsics::new(num("fx")?, num("fy")?, num("cx")?, num("cy")?),
        width: num("width")? as u32,
        height: num("height")? as u32,
    };
    let bg = values(&s, "background")?;
    let options = RasterOptions {
        background: [bg[0], bg[1], bg[2]],
        sh_degree: params.sh_degree,
        ..RasterOptions::default()
    };
    let (frame, tape) = forward(&params, &camera, &options)?;
    let w = &s["weights"];
    let grad = FrameGrad {
        color: rows(w, "color")?,
        alpha: values(w, "alpha")?,
        depth: values(w, "depth")?,
        normal: Vec::new(),
    };
    let g = backward(&params, &tape, &grad);
    let mut boxes = vec![None; params.len()];
    for (i, b) in tape.footprints() {
        boxes[i] = Some(b);
    }
    println!(
        "{}",
        serde_json::json!({
            "color": frame.color,
            "alpha": frame.alpha,
            "depth": frame.depth,
            "boxes": boxes,
            "grad": {
                "means": g.means,
                "log_scales": g.log_scales,
                "rotations": g.rotations,
                "opacity_logits": g.opacity_logits,
                "sh": g.sh,
            },
        })
    );
    Ok(())
}
