//! Expert success of every reference task: `cargo run --release -p drema-sim --example
//! expert_success -- [EPISODES] [id|ood]`.

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let episodes = args.first().and_then(|a| a.parse().ok()).unwrap_or(10);
    let placement = args
        .get(1)
        .map(|a| a.parse())
        .transpose()?
        .unwrap_or(drema_tasks::tasks::Placement::InDistribution);
    for task in drema_tasks::tasks::TaskKind::ALL {
        let t = std::time::Instant::now();
        let robot = drema_tasks::tasks::TaskRobot::panda();
        let r = drema_tasks::tasks::expert_success(task, episodes, 0, placement, &robot)?;
        println!(
            "{:<14} {}/{} in {:.1} s",
            task.name(),
            r.solved,
            r.episodes,
            t.elapsed().as_secs_f64()
        );
        for (seed, variation, reason) in r.failures.iter().take(5) {
            println!("    seed {seed} variation {variation}: {reason}");
        }
    }
    Ok(())
}
