//! `cargo bench -p drema-sim`: median wall time per waypoint of the pick-and-place benchmark
//! (see `drema_sim::bench`). The same numbers come from `drema-cli bench sim`.

fn main() {
    let runs = std::env::var("DREMA_BENCH_RUNS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(10);
    match drema_sim::bench::run_pick_and_place(runs) {
        Ok(b) => {
            println!(
                "pick-and-place, 5 cubes, {} runs × {} waypoints",
                b.runs, b.waypoints_per_run
            );
            println!(
                "  median per waypoint   {:.2} ms (min {:.2}, max {:.2})",
                b.median_waypoint_s * 1e3,
                b.min_waypoint_s * 1e3,
                b.max_waypoint_s * 1e3
            );
            println!("  median steps/waypoint {:.0}", b.median_steps_per_waypoint);
            println!(
                "  median per step       {:.1} µs (physics + IK + recording)",
                b.median_step_us
            );
            println!(
                "  all reached {}, place error {:.4} m",
                b.all_reached, b.place_error_m
            );
        }
        Err(e) => {
            eprintln!("error: {e}");
            std::process::exit(1);
        }
    }
}
