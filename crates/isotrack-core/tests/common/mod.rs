//! Shared by the physics tests: the dam-break surge-front data of Martin & Moyce (1952)
//! and the column that reproduces their experiment; the scenes and the state hash of the
//! bit-identity tests.
#![allow(dead_code)]

use isotrack_core::{Scene, Simulation};

/// Martin & Moyce (1952), "Part IV. An experimental study of the collapse of liquid columns
/// on a rigid horizontal plane", Phil. Trans. R. Soc. A 244, 312–324, Fig. 3: the surge front
/// of a column of width a = 2.25 in and height 2a (n² = 2), as (T, Z) with T = t·√(2g/a) and
/// Z = x/a (x from the back wall).
pub const MARTIN_MOYCE_N2_2: [(f64, f64); 9] = [
    (0.832, 1.217),
    (1.219, 1.474),
    (1.997, 2.292),
    (2.547, 2.995),
    (3.345, 4.134),
    (4.034, 4.944),
    (4.418, 5.881),
    (5.091, 6.980),
    (5.685, 7.945),
];

/// The column of Martin & Moyce's n² = 2 experiment, a = 0.3 m wide and 0.6 m high, in a
/// 3 m × 1 m tank, under `physics` (empty: WCSPH defaults).
pub fn column(spacing: f64, physics: &str) -> String {
    format!(
        "name = \"column\"\nspacing = {spacing}\n{physics}[domain]\nmin = [0.0, 0.0]\nmax = [3.0, 1.0]\n\
         [[fluid]]\nrect = {{ min = [0.0, 0.0], max = [0.3, 0.6] }}\n"
    )
}

/// (T, Z) of the simulated surge front, one per frame until Z = 8.
pub fn surge(text: &str) -> (Simulation, Vec<(f64, f64)>) {
    let a: f64 = 0.3;
    let scene = Scene::parse(text, None).unwrap();
    let mut sim = Simulation::new(&scene, 0).unwrap();
    let mut out = vec![(0.0, 1.0)];
    let scale = (2.0 * 9.81 / a).sqrt();
    while out.last().unwrap().1 < 8.0 && sim.time < 2.0 {
        sim.step_frame().unwrap();
        let front = sim.x_by_id.iter().map(|x| x[0] as f64).fold(f64::MIN, f64::max);
        out.push((sim.time * scale, front / a));
    }
    (sim, out)
}

/// Z of the simulated front at T (linear between frames).
pub fn front_at(series: &[(f64, f64)], t: f64) -> f64 {
    for w in series.windows(2) {
        if t <= w[1].0 {
            let u = (t - w[0].0) / (w[1].0 - w[0].0);
            return w[0].1 + u * (w[1].1 - w[0].1);
        }
    }
    series.last().unwrap().1
}

/// The built-in dam break.
pub const DAM_BREAK: &str = include_str!("../../../../python/isotrack/scenes/dam_break.toml");

/// A falling block on a pool with two obstacles in it (a triangle and a circle) and a
/// scripted drag, at spacing `spacing`: every boundary kind and the drag take part within
/// 2000 steps.
pub fn obstacles(spacing: f64) -> String {
    format!(
        r#"
name = "obstacles"
spacing = {spacing}
[domain]
min = [0.0, 0.0]
max = [1.0, 1.0]
[[fluid]]
rect = {{ min = [0.2, 0.6], max = [0.8, 0.95] }}
[[fluid]]
rect = {{ min = [0.0, 0.0], max = [1.0, 0.35] }}
[[obstacle]]
polygon = [[0.3, 0.3], [0.7, 0.3], [0.5, 0.5]]
[[obstacle]]
circle = {{ center = [0.85, 0.35], radius = 0.08 }}
[[drag]]
path = [[0.1, 0.2], [0.6, 0.25]]
start = 0.1
end = 0.3
radius = 0.1
"#
    )
}

/// One FNV-1a round over the eight bytes of `bits`.
fn fnv(h: &mut u64, bits: u64) {
    for k in 0..8 {
        *h ^= (bits >> (8 * k)) & 0xff;
        *h = h.wrapping_mul(0x100000001b3);
    }
}

/// The scene `text` (seed 0) after `steps` single steps on a pool of `threads` threads, with
/// the AVX2 pair loops on or off.
pub fn stepped(text: &str, steps: u64, threads: usize, simd: bool) -> Simulation {
    let scene = Scene::parse(text, None).unwrap();
    let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
    pool.install(|| {
        let mut sim = Simulation::new(&scene, 0).unwrap();
        sim.set_simd(simd);
        for _ in 0..steps {
            sim.step().unwrap();
        }
        sim
    })
}

/// FNV-1a over the f32 bits of the positions and velocities in id order, then (with
/// `fields`) each particle's density and neighbor count, then the f64 bits of the time.
pub fn state_hash(sim: &Simulation, fields: bool) -> u64 {
    let mut h = 0xcbf29ce484222325u64;
    for q in sim.x_by_id.iter().chain(&sim.v_by_id) {
        fnv(&mut h, q[0].to_bits() as u64);
        fnv(&mut h, q[1].to_bits() as u64);
    }
    if fields {
        for (&r, &n) in sim.rho_by_id.iter().zip(&sim.n_by_id) {
            fnv(&mut h, r.to_bits() as u64);
            fnv(&mut h, n as u64);
        }
    }
    fnv(&mut h, sim.time.to_bits());
    h
}

/// A pool `depth` deep in a 0.6 m × 0.6 m box, `physics` the scene's `[physics]` table.
pub fn tank(spacing: f64, depth: f64, physics: &str) -> String {
    format!(
        r#"
name = "tank"
spacing = {spacing}
{physics}[domain]
min = [0.0, 0.0]
max = [0.6, 0.6]
[[fluid]]
rect = {{ min = [0.0, 0.0], max = [0.6, {depth}] }}
"#
    )
}

/// Mean particle speed, m/s.
pub fn mean_speed(sim: &Simulation) -> f64 {
    sim.v_by_id
        .iter()
        .map(|v| ((v[0] * v[0] + v[1] * v[1]) as f64).sqrt())
        .sum::<f64>()
        / sim.len() as f64
}

/// Least-squares slope of `p` against `z`.
pub fn slope(pts: &[(f64, f64)]) -> f64 {
    let n = pts.len() as f64;
    let mz = pts.iter().map(|p| p.0).sum::<f64>() / n;
    let mp = pts.iter().map(|p| p.1).sum::<f64>() / n;
    pts.iter().map(|p| (p.0 - mz) * (p.1 - mp)).sum::<f64>() / pts.iter().map(|p| (p.0 - mz).powi(2)).sum::<f64>()
}

/// FNV-1a of positions, velocities, densities and pressures after `frames` frames of the
/// scene `text` on a pool of `threads` threads, with a live drag moved at frames 10 and 11.
pub fn drag_checksum(text: &str, frames: usize, threads: usize) -> u64 {
    let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
    pool.install(|| {
        let scene = Scene::parse(text, None).unwrap();
        let mut sim = Simulation::new(&scene, 0).unwrap();
        for f in 0..frames {
            if f == 10 {
                sim.set_drag([0.5, 0.3], 0.1).unwrap();
            }
            if f == 11 {
                sim.set_drag([0.9, 0.3], 0.1).unwrap();
            }
            sim.step_frame().unwrap();
        }
        let mut h = 0xcbf29ce484222325u64;
        for q in sim.x_by_id.iter().chain(&sim.v_by_id) {
            fnv(&mut h, q[0].to_bits() as u64);
            fnv(&mut h, q[1].to_bits() as u64);
        }
        // Density and pressure too: they are features written to disk.
        for (&r, &p) in sim.rho_by_id.iter().zip(&sim.p_by_id) {
            fnv(&mut h, r.to_bits() as u64);
            fnv(&mut h, p.to_bits() as u64);
        }
        h
    })
}

/// The Martin & Moyce column (d = 0.01) under `physics`: prints the front against the
/// experiment and asserts it within a fifth of it and nowhere behind by more than 5 %.
/// Numerical fronts commonly lead this experiment by 10–15 % early on (its column was
/// released by removing a paper diaphragm, which delays the start); a front that lags, or
/// leads by a fifth, fails: wrong gravity, a sticky floor or a boundary leak do.
pub fn assert_front_follows_martin_and_moyce(physics: &str, label: &str) {
    let (sim, series) = surge(&column(0.01, physics));
    println!(
        "{label} column: {} particles, {} steps over {:.2} s",
        sim.len(),
        sim.steps,
        sim.time
    );
    let mut worst: f64 = 0.0;
    for &(t, z) in &MARTIN_MOYCE_N2_2 {
        let zs = front_at(&series, t);
        worst = worst.max((zs / z - 1.0).abs());
        println!(
            "T = {t:.3}: Z = {zs:.3} simulated, {z:.3} measured ({:+.1} %)",
            100.0 * (zs / z - 1.0)
        );
    }
    assert!(worst < 0.20, "front off by {:.1} %", 100.0 * worst);
    for &(t, z) in &MARTIN_MOYCE_N2_2 {
        assert!(
            front_at(&series, t) > 0.95 * z,
            "front behind the experiment at T = {t}"
        );
    }
}

/// Two jittered blobs colliding head-on at 2.5 m/s in an open domain without gravity, with
/// `physics` (lines of the `[physics]` table, e.g. the solver): the relative change of the
/// total momentum over 0.5 s.
pub fn blob_momentum_error(physics: &str) -> f64 {
    let text = format!(
        r#"
name = "blob"
spacing = 0.02
[domain]
min = [-1.0, -1.0]
max = [3.0, 3.0]
open = true
[physics]
{physics}
gravity = [0.0, 0.0]
jitter = 0.3
[[fluid]]
rect = {{ min = [0.0, 0.0], max = [0.3, 0.3] }}
velocity = [1.0, 0.5]
[[fluid]]
circle = {{ center = [0.8, 0.2], radius = 0.12 }}
velocity = [-1.5, 0.0]
"#
    );
    let scene = Scene::parse(&text, None).unwrap();
    let mut sim = Simulation::new(&scene, 3).unwrap();
    let p0 = sim.momentum();
    for _ in 0..30 {
        sim.step_frame().unwrap();
    }
    let p1 = sim.momentum();
    let mag = (p0[0].powi(2) + p0[1].powi(2)).sqrt();
    let err = ((p1[0] - p0[0]).powi(2) + (p1[1] - p0[1]).powi(2)).sqrt() / mag;
    println!(
        "{physics}: momentum {p0:?} -> {p1:?}, relative error {err:e}, {} steps",
        sim.steps
    );
    err
}

/// A 0.2 m pool at rest in the 0.6 m box (`physics` its table) after 2 s: its momentum over
/// the gravity impulse `M g t` the walls must have taken.
pub fn resting_momentum_ratio(physics: &str) -> f64 {
    let scene = Scene::parse(&tank(0.02, 0.2, physics), None).unwrap();
    let mut sim = Simulation::new(&scene, 0).unwrap();
    for _ in 0..120 {
        sim.step_frame().unwrap();
    }
    let p = sim.momentum();
    let impulse = sim.len() as f64 * sim.params.mass * 9.81 * sim.time;
    let ratio = (p[0].powi(2) + p[1].powi(2)).sqrt() / impulse;
    println!("resting pool: momentum {p:?}, gravity impulse {impulse:.3}, ratio {ratio:e}");
    ratio
}

/// The dam break at d = 0.014 (~3.1k particles, above `sph::SERIAL_MAX`, so two threads
/// really split the passes) under `solver` with a live drag: 30 frames on 1 and on 2 threads
/// must give the same bits.
pub fn assert_threads_bit_identical(solver: &str) {
    let text = DAM_BREAK
        .replace("spacing = 0.02", "spacing = 0.014")
        .replace("[domain]", &format!("[physics]\nsolver = \"{solver}\"\n[domain]"));
    let one = drag_checksum(&text, 30, 1);
    let two = drag_checksum(&text, 30, 2);
    assert_eq!(one, two, "1 thread {one:#x}, 2 threads {two:#x}");
}
