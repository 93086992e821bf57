//! Criterion benchmarks of the hot paths. `make bench` runs them.
//! Sizes come from `ISOTRACK_BENCH_SIZES` (comma-separated particle counts).

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use isotrack_core::levelset::{zhu_bridson_grid, zhu_bridson_particles, GridSpec, Radius};
use isotrack_core::mlp::{Activation, Mlp};
use isotrack_core::narrowband::narrowband_grid;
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
        g.bench_with_input(BenchmarkId::from_parameter(sim.len()), &n, |b, _| {
            b.iter(|| sim.step().unwrap())
        });
    }
    g.finish();
}

/// Positions (f64) and the domain grid at dx = d/2 of a dam break with about `n` particles.
fn frame(n: usize) -> (Vec<[f64; 2]>, GridSpec, f64) {
    let mut sim = dam_break(n);
    for _ in 0..5 {
        sim.step().unwrap();
    }
    let p = &sim.params;
    let dx = 0.5 * p.d;
    let nx = ((p.domain_max[0] - p.domain_min[0]) / dx).round() as usize + 1;
    let ny = ((p.domain_max[1] - p.domain_min[1]) / dx).round() as usize + 1;
    let pos = sim.x_by_id.iter().map(|q| [q[0] as f64, q[1] as f64]).collect();
    (
        pos,
        GridSpec {
            origin: p.domain_min,
            dx,
            ny,
            nx,
        },
        p.d,
    )
}

fn levelset(c: &mut Criterion) {
    let mut g = c.benchmark_group("levelset");
    g.sample_size(10);
    for n in sizes() {
        let (pos, grid, d) = frame(n);
        let (r, r_big) = (0.5 * d, 2.0 * d);
        g.throughput(Throughput::Elements((grid.nx * grid.ny) as u64));
        g.bench_with_input(BenchmarkId::new("zb_grid", pos.len()), &n, |b, _| {
            b.iter(|| zhu_bridson_grid(&pos, Radius::Uniform(r), r_big, grid).unwrap())
        });
        // Narrow band gated by the particles' own φ (> −0.41 d).
        let phi = zhu_bridson_particles(&pos, Radius::Uniform(r), r_big).unwrap();
        let near: Vec<bool> = phi.iter().map(|&f| f > -0.41 * d).collect();
        let values = vec![-r; pos.len()];
        g.bench_with_input(BenchmarkId::new("narrowband", pos.len()), &n, |b, _| {
            b.iter(|| narrowband_grid(&pos, &values, &near, r_big, r_big + 2.0 * grid.dx, grid, 0.0).unwrap())
        });
    }
    g.finish();
}

fn mlp(c: &mut Criterion) {
    let layers = [5usize, 64, 32, 1];
    let wb: Vec<(Vec<f32>, Vec<f32>)> = (0..3)
        .map(|k| {
            let w = (0..layers[k] * layers[k + 1])
                .map(|i| ((i * 37 % 101) as f32 / 101.0 - 0.5) * 0.3)
                .collect();
            (w, vec![0.01; layers[k + 1]])
        })
        .collect();
    let m = Mlp::new(&layers, wb, Activation::LeakyRelu(0.01)).unwrap();
    let mut g = c.benchmark_group("mlp_forward");
    for n in sizes() {
        let x: Vec<f32> = (0..n * 5).map(|i| (i % 17) as f32 * 0.1).collect();
        let mut out = vec![0.0f32; n];
        g.throughput(Throughput::Elements(n as u64));
        g.bench_with_input(BenchmarkId::from_parameter(n), &n, |b, _| {
            b.iter(|| m.forward(&x, &[0.0; 5], &[1.0; 5], &mut out))
        });
    }
    g.finish();
}

criterion_group!(benches, sph_step, levelset, mlp);
criterion_main!(benches);
