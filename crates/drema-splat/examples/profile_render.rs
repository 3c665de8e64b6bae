//! Times the renderer's phases on the benchmark scene (development aid):
//! `cargo run --release -p drema-splat --example profile_render -- [N] [SIZE] [SS]`.
use std::time::Instant;
fn main() {
    let a: Vec<usize> = std::env::args()
        .skip(1)
        .filter_map(|v| v.parse().ok())
        .collect();
    let (n, size, ss) = (
        a.first().copied().unwrap_or(200_000),
        a.get(1).copied().unwrap_or(128) as u32,
        a.get(2).copied().unwrap_or(4) as u32,
    );
    let t = Instant::now();
    let cloud = drema_splat::bench::random_scene(n, 1);
    println!("scene {:.1} ms", t.elapsed().as_secs_f64() * 1e3);
    let cams = drema_splat::bench::cameras(size);
    for (i, c) in cams.iter().enumerate() {
        let t = Instant::now();
        let o = drema_splat::render::RenderOptions {
            supersample: ss,
            ..Default::default()
        };
        let out = drema_splat::render::render(&cloud, std::slice::from_ref(c), &o);
        let covered = out[0].alpha.iter().filter(|a| **a > 0.5).count();
        println!(
            "view {i}: {:.1} ms, {covered} px covered",
            t.elapsed().as_secs_f64() * 1e3
        );
    }
}
