//! `cargo bench -p drema-sim`: median wall time per waypoint of the pick-and-place benchmark
//! (see `drema_sim::bench`). The same numbers come from `drema-cli bench sim`.

fn main() {
    let runs = std::env::var("DREMA_BENCH_RUNS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(10);
    match drema_sim::bench::run_pick_and_place(&drema_sim::robot::RobotModel::panda(), runs) {
        Ok(b) => println!("{b}"),
        Err(e) => {
            eprintln!("error: {e}");
            std::process::exit(1);
        }
    }
}
