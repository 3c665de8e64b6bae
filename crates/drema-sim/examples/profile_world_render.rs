//! Times world-model renders from the policy cameras (development aid):
//! `cargo run --release -p drema-sim --example profile_world_render -- WORLD_DIR`.
use std::time::Instant;

use drema_sim::build::BuildOptions;
use drema_sim::world::WorldModel;

fn main() {
    let dir = std::env::args()
        .nth(1)
        .unwrap_or_else(|| "drema-out/world".into());
    let world = WorldModel::load(std::path::Path::new(&dir)).expect("a world directory");
    let cameras = BuildOptions::default().policy_cameras;
    let cloud = world.compose(&world.initial_object_poses(), &world.initial_link_poses());
    println!("{} Gaussians", cloud.len());
    for ss in [1, 2, 4] {
        let options = drema_splat::render::RenderOptions {
            supersample: ss,
            ..Default::default()
        };
        for c in &cameras {
            let t = Instant::now();
            let _ = drema_splat::render::render(&cloud, std::slice::from_ref(c), &options);
            println!(
                "{ss}x {}: {:.1} ms",
                c.name,
                t.elapsed().as_secs_f64() * 1e3
            );
        }
        let t = Instant::now();
        let _ = drema_splat::render::render(&cloud, &cameras, &options);
        println!(
            "{ss}x all three in one call: {:.1} ms",
            t.elapsed().as_secs_f64() * 1e3
        );
    }
}
