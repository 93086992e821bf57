//! Physics validation of the SPH solver: tests that fail if the physics breaks.

mod common;

use common::{blob_momentum_error, column, front_at, surge, MARTIN_MOYCE_N2_2};
use isotrack_core::{Scene, Simulation};

/// A pool 0.3 m deep in a 0.6 m × 0.6 m box, at the default physics (what users get).
fn tank(spacing: f64, depth: f64) -> String {
    format!(
        r#"
name = "tank"
spacing = {spacing}
[domain]
min = [0.0, 0.0]
max = [0.6, 0.6]
[[fluid]]
rect = {{ min = [0.0, 0.0], max = [0.6, {depth}] }}
"#
    )
}

/// A pool released at rest from the lattice must come to rest: after 5 s its mean speed is
/// at most 0.5 % of `√(gH)`, no particle has risen more than 1.5 d above the still surface
/// at any time, the density is within 1 % of ρ0 and the pressure is hydrostatic. (Before the
/// pressure forces were made the gradient of the internal energy, the mean speed stayed at
/// 4 % of `√(gH)` and dp/dz came out 9–16 % steep.)
fn pool_settles(spacing: f64) {
    let depth = 0.3;
    let width = 0.6;
    let g = 9.81;
    let scene = Scene::parse(&tank(spacing, depth), None).unwrap();
    let mut sim = Simulation::new(&scene, 0).unwrap();
    let (n, rho0, d, h) = (sim.len(), sim.params.rho0, sim.params.d, sim.params.h);
    // Still surface: the height of the column at rest density.
    let top = n as f64 * sim.params.mass / (rho0 * width);
    let u = (g * depth).sqrt();
    let speed = |sim: &Simulation| {
        sim.v_by_id
            .iter()
            .map(|v| ((v[0] * v[0] + v[1] * v[1]) as f64).sqrt())
            .sum::<f64>()
            / n as f64
    };
    let mut highest = f64::MIN;
    // Pressure against depth over the last second, below the top layers and 2h from the walls.
    let mut pts: Vec<(f64, f64)> = Vec::new();
    // Bins of 5 cm: at least two full ones below the top 2h and above the floor's 2h at
    // d = 0.02, several at d = 0.01.
    let bin = depth / 6.0;
    let nb = ((top / bin).ceil() as usize).max(1);
    let mut sums = vec![(0.0f64, 0.0f64, 0usize); nb];
    for f in 0..300 {
        sim.step_frame().unwrap();
        let ymax = sim.x_by_id.iter().map(|x| x[1] as f64).fold(f64::MIN, f64::max);
        highest = highest.max(ymax - top);
        if f >= 240 {
            for i in 0..n {
                let x = sim.x_by_id[i];
                let (xx, yy) = (x[0] as f64, x[1] as f64);
                let z = top - yy;
                if z > 2.0 * h && yy > 2.0 * h && xx > 2.0 * h && xx < width - 2.0 * h {
                    let p = sim.p_by_id[i] as f64;
                    pts.push((z, p));
                    let b = ((z / bin) as usize).min(nb - 1);
                    sums[b].0 += p;
                    sums[b].1 += z;
                    sums[b].2 += 1;
                }
            }
        }
    }
    let mean_speed = speed(&sim) / u;
    let mean_rho = sim.rho_by_id.iter().map(|&r| r as f64).sum::<f64>() / n as f64;
    let rho_err = (mean_rho - rho0).abs() / rho0;
    let mz = pts.iter().map(|p| p.0).sum::<f64>() / pts.len() as f64;
    let mp = pts.iter().map(|p| p.1).sum::<f64>() / pts.len() as f64;
    let slope =
        pts.iter().map(|p| (p.0 - mz) * (p.1 - mp)).sum::<f64>() / pts.iter().map(|p| (p.0 - mz).powi(2)).sum::<f64>();
    let grad = slope / (rho0 * g);
    println!(
        "d = {d}: {n} particles, mean speed {:.3} % of sqrt(gH), highest {:.2} d above the still \
         surface, mean density error {:.3} %, dp/dz = {grad:.4} rho0 g",
        100.0 * mean_speed,
        highest / d,
        100.0 * rho_err
    );
    assert!(
        mean_speed <= 0.005,
        "mean speed {:.3} % of sqrt(gH)",
        100.0 * mean_speed
    );
    assert!(
        highest <= 1.5 * d,
        "a particle rose {:.2} d above the still surface",
        highest / d
    );
    assert!(rho_err <= 0.01, "mean density off by {:.3} %", 100.0 * rho_err);
    // The Wendland gradient of a linear field on the lattice is 99 % of exact, and at the
    // floor the pressure is carried by the boundary samples' share of the density: measured
    // dp/dz within +2 % (d = 0.01) and +5 % (d = 0.02, 15 rows deep) of ρ0 g.
    assert!((grad - 1.0).abs() < 0.06, "hydrostatic gradient {grad:.4} rho0 g");
    // Depth bins at least half as full as the fullest (the partial top and bottom bins are
    // left out): each within 10 % of ρ0 g z.
    let full = sums.iter().map(|b| b.2).max().unwrap_or(0);
    let mut count = 0;
    for (ps, zs, c) in sums {
        if 2 * c >= full {
            let (pm, zm) = (ps / c as f64, zs / c as f64);
            let expect = rho0 * g * zm;
            println!("depth {zm:.3} m: p {pm:.0} Pa, rho0 g z {expect:.0} Pa ({c} samples)");
            assert!(
                (pm - expect).abs() / expect < 0.10,
                "pressure at {zm:.3} m: {pm:.0} Pa, expected {expect:.0}"
            );
            count += 1;
        }
    }
    assert!(count >= 2);
}

#[test]
fn pool_released_at_rest_settles_at_d_0_02() {
    pool_settles(0.02);
}

#[test]
fn pool_released_at_rest_settles_at_d_0_01() {
    pool_settles(0.01);
}

/// Why the default kernel changed: with `kernel = "muller"` (the paper's poly6 density,
/// spiky gradient and mirrored boundary pressure, kept to reproduce the study) the pressure
/// force is not the gradient of an energy and the same pool never comes to rest: its mean
/// speed over 4–5 s stays above 2 % of `√(gH)` (measured: 5.9 % here, 4.3 % at d = 0.01),
/// against at most 0.5 % with the default.
#[test]
fn pool_does_not_settle_with_the_muller_kernel() {
    let (spacing, depth) = (0.02, 0.3);
    let text = tank(spacing, depth).replace("[domain]", "[physics]\nkernel = \"muller\"\n[domain]");
    let scene = Scene::parse(&text, None).unwrap();
    assert_eq!(scene.params.kernel, isotrack_core::Kernel::Muller);
    let mut sim = Simulation::new(&scene, 0).unwrap();
    let n = sim.len();
    let u = (9.81 * depth).sqrt();
    let (mut sum, mut frames) = (0.0, 0usize);
    for f in 0..300 {
        sim.step_frame().unwrap();
        if f >= 240 {
            sum += sim
                .v_by_id
                .iter()
                .map(|v| ((v[0] * v[0] + v[1] * v[1]) as f64).sqrt())
                .sum::<f64>()
                / n as f64;
            frames += 1;
        }
    }
    let mean_speed = sum / frames as f64 / u;
    println!(
        "muller, d = {spacing}: mean speed over 4-5 s {:.3} % of sqrt(gH)",
        100.0 * mean_speed
    );
    assert!(
        mean_speed > 0.02,
        "the muller pool settled ({:.3} % of sqrt(gH)): has the study's solver changed?",
        100.0 * mean_speed
    );
}

#[test]
fn momentum_is_conserved_without_gravity_and_walls() {
    // WCSPH at a sound speed of 20 m/s (the blobs' closing speed 2.5 m/s).
    let err = blob_momentum_error("sound_speed = 20.0");
    assert!(err < 1e-6, "relative momentum error {err}");
}

/// The dam-break surge front against Martin & Moyce (1952) (`common::MARTIN_MOYCE_N2_2`):
/// measured +0.8 to +12.5 % ahead of the experiment, whose diaphragm release delays the
/// start; a fifth ahead or any lag fails (tests/pbf.rs checks PBF the same way).
#[test]
fn dam_break_front_follows_martin_and_moyce() {
    let (sim, series) = surge(&column(0.01, ""));
    println!(
        "wcsph column: {} particles, {} steps over {:.2} s",
        sim.len(),
        sim.steps,
        sim.time
    );
    for &(t, z) in &MARTIN_MOYCE_N2_2 {
        let zs = front_at(&series, t);
        println!(
            "T = {t:.3}: Z = {zs:.3} simulated, {z:.3} measured ({:+.1} %)",
            100.0 * (zs / z - 1.0)
        );
        assert!(
            zs < 1.20 * z && zs > 0.95 * z,
            "front at T = {t}: Z = {zs:.3}, measured {z:.3}"
        );
    }
}

/// The particles a frame reports as pushed by the mouse (`active_by_id`) are the ones under
/// the cursor, for both solvers: the flags follow their particles through the cell sort.
#[test]
fn the_dragged_particles_are_the_ones_under_the_cursor() {
    for solver in ["", "[physics]\nsolver = \"pbf\"\n"] {
        let text = tank(0.02, 0.3).replace("[domain]", &format!("{solver}[domain]"));
        let scene = Scene::parse(&text, None).unwrap();
        let mut sim = Simulation::new(&scene, 0).unwrap();
        let (c, rad) = ([0.3, 0.15], 0.06);
        sim.set_drag(c, rad).unwrap();
        for _ in 0..3 {
            sim.step_frame().unwrap();
        }
        let (mut flagged, mut wrong) = (0, 0);
        for (x, &a) in sim.x_by_id.iter().zip(&sim.active_by_id) {
            let r = ((x[0] as f64 - c[0]).powi(2) + (x[1] as f64 - c[1]).powi(2)).sqrt();
            // The flags are those of the frame's last step, before its position update: a
            // margin of a tenth of the radius covers that motion.
            if (a == 1 && r > 1.1 * rad) || (a == 0 && r < 0.9 * rad) {
                wrong += 1;
            }
            flagged += a as usize;
        }
        assert!(flagged > 10, "{solver:?}: {flagged} particles flagged");
        assert_eq!(
            wrong, 0,
            "{solver:?}: {wrong} of {flagged} flags on the wrong particles"
        );
    }
}
