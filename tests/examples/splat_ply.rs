//! Gaussian PLY fixtures for the Python interop tests:
//! `splat_ply write OUT.ply` writes a deterministic degree-3 cloud with labels;
//! `splat_ply dump IN.ply` prints every value drema read, as JSON (rotations x, y, z, w).

use std::path::Path;

use drema_splat::cloud::{GaussianCloud, SplatKind};
use drema_splat::ply::{read_ply, write_ply};

fn reference_cloud() -> GaussianCloud {
    let mut c = GaussianCloud::new(SplatKind::Gaussian3d, 3);
    for i in 0..7 {
        let f = i as f32;
        let sh: Vec<[f32; 3]> = (0..16)
            .map(|k| [0.01 * k as f32 + f, -0.02 * k as f32, 0.5 - 0.03 * f])
            .collect();
        let q = [0.1 * f, -0.2, 0.3, 1.0];
        let n = q.iter().map(|v| v * v).sum::<f32>().sqrt();
        c.push(
            [f * 0.1, -f * 0.2, 0.3 + f],
            [-3.0 + 0.1 * f, -3.5, -4.0],
            q.map(|v| v / n),
            f - 3.0,
            &sh,
            Some(i as u16 % 3),
        );
    }
    c
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    match args.as_slice() {
        [mode, path] if mode == "write" => write_ply(Path::new(path), &reference_cloud())?,
        [mode, path] if mode == "dump" => {
            let c = read_ply(Path::new(path))?;
            let json = serde_json::json!({
                "kind": format!("{:?}", c.kind),
                "sh_degree": c.sh_degree,
                "means": c.means,
                "log_scales": c.log_scales,
                "rotations": c.rotations,
                "opacity_logits": c.opacity_logits,
                "sh": c.sh,
                "labels": c.labels,
            });
            println!("{json}");
        }
        _ => return Err("usage: splat_ply write OUT.ply | splat_ply dump IN.ply".into()),
    }
    Ok(())
}
