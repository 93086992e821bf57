//! Criterion benchmarks of the hot paths. `make bench` runs them.
//! Sizes come from `ISOTRACK_BENCH_SIZES` (comma-separated particle counts).

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use isotrack_core::{Scene, Simulation};

const DAM_BREAK: &str = include_str!("../../../python/isotrack/scenes/dam_break.toml");

fn sizes() -> Vec<usize> {
    std::env::var("ISOTRACK_BENCH_SIZES")
        .ok()
        .map(|s| s.split(',').filter_map(|v| v.trim().parse().ok()).collect())
        .unwrap_or_else(|| vec![1500, 10_000, 100_000, 1_000_000])
}

/// A dam-break simulation with about `n` particles (by the resolution override).
pub fn dam_break(n: usize) -> Simulation {
    let base = Scene::parse(DAM_BREAK, None).unwrap();
    let n0 = base.initial_particles(0).unwrap().0.len() as f64;
    let d = base.params.d * (n0 / n as f64).sqrt();
    let scene = Scene::parse(DAM_BREAK, Some(d)).unwrap();
    Simulation::new(&scene, 0).unwrap()
}

fn sph_step(c: &mut Criterion) {
    let mut g = c.benchmark_group("sph_step");
    g.sample_size(10);
    for n in sizes() {
        let mut sim = dam_break(n);
        for _ in 0..5 {
            sim.step().unwrap();
        }
        g.throughput(Throughput::Elements(sim.len() as u64));
        g.bench_with_input(BenchmarkId::from_parameter(sim.len()), &n, |b, _| b.iter(|| sim.step().unwrap()));
    }
    g.finish();
}

criterion_group!(benches, sph_step);
criterion_main!(benches);
