//! `cargo bench -p drema-splat`: the CPU renderer on the benchmark scene (see
//! `drema_splat::bench`): 200k Gaussians, five 128×128 views, 4× supersampling; then where its
//! time goes stage by stage, and how the time grows with Gaussian count and resolution.

fn main() {
    println!("{}", drema_splat::bench::run(200_000, 128, 4, 7));
    if std::env::var_os("DREMA_BENCH_QUICK").is_some() {
        return;
    }
    println!("{}", drema_splat::bench::stages(200_000, 128, 4, 7));
    for n in [50_000, 1_000_000] {
        println!("{}", drema_splat::bench::run(n, 128, 4, 3));
    }
    for size in [64, 256] {
        println!("{}", drema_splat::bench::run(200_000, size, 4, 3));
    }
}
