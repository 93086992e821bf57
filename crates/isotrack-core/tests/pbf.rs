//! Physics validation of the position-based-fluids solver (`physics.solver = "pbf"`) at the
//! default settings users get (`isotrack_core::pbf::SETTINGS`, the scene's default physics):
//! the same checks as `tests/physics.rs` for WCSPH, plus a dam-break surge front against
//! experiment, bit-identical results for 1 and 2 threads, and the built-in scenes under a
//! live drag.

mod common;

use common::{
    assert_front_follows_martin_and_moyce, assert_threads_bit_identical, blob_momentum_error, mean_speed,
    resting_momentum_ratio, slope,
};
use isotrack_core::{Scene, Simulation, Solver};

const PBF: &str = "[physics]\nsolver = \"pbf\"\n";

fn tank(spacing: f64, depth: f64) -> String {
    common::tank(spacing, depth, PBF)
}

/// A pool released at rest must stay at rest (issue 16's acceptance): after 5 s its mean
/// speed is at most 0.5 % of `√(gH)`, no particle has risen more than 1.5 d above the still
/// surface at any time, the mean density is within 1 % of ρ0, and the pressure written to
/// the state is hydrostatic (dp/dz within 10 % of ρ0 g; see below). Returns the constraint
/// iterations per substep.
fn pool_stays_at_rest(spacing: f64) -> f64 {
    let (depth, width, g) = (0.3, 0.6, 9.81);
    let scene = Scene::parse(&tank(spacing, depth), None).unwrap();
    assert_eq!(scene.params.solver, Solver::Pbf);
    let mut sim = Simulation::new(&scene, 0).unwrap();
    let (n, rho0, d, h) = (sim.len(), sim.params.rho0, sim.params.d, sim.params.h);
    let top = n as f64 * sim.params.mass / (rho0 * width);
    let mut highest = f64::MIN;
    let mut pts = Vec::new();
    let mut eos = Vec::new();
    let k = sim.params.k;
    for f in 0..300 {
        sim.step_frame().unwrap();
        let ymax = sim.x_by_id.iter().map(|x| x[1] as f64).fold(f64::MIN, f64::max);
        highest = highest.max(ymax - top);
        if f >= 240 {
            for i in 0..n {
                let (xx, yy) = (sim.x_by_id[i][0] as f64, sim.x_by_id[i][1] as f64);
                let z = top - yy;
                if z > 2.0 * h && yy > 2.0 * h && xx > 2.0 * h && xx < width - 2.0 * h {
                    pts.push((z, sim.p_by_id[i] as f64));
                    eos.push((z, (k * (sim.rho_by_id[i] as f64 - rho0)).max(0.0)));
                }
            }
        }
    }
    let speed = mean_speed(&sim) / (g * depth).sqrt();
    let mean_rho = sim.rho_by_id.iter().map(|&r| r as f64).sum::<f64>() / n as f64;
    let rho_err = (mean_rho - rho0).abs() / rho0;
    let grad = slope(&pts) / (rho0 * g);
    let grad_eos = slope(&eos) / (rho0 * g);
    println!(
        "pbf d = {d}: {n} particles, {} substeps ({:.2} per frame), {:.2} iterations per substep; \
         mean speed {:.3} % of sqrt(gH), highest {:.2} d above the still surface, mean density \
         error {:.3} %, dp/dz = {grad:.4} rho0 g (k(rho - rho0) would give {grad_eos:.3} rho0 g)",
        sim.steps,
        sim.steps as f64 / 300.0,
        sim.pbf_total_iterations() as f64 / sim.steps as f64,
        100.0 * speed,
        highest / d,
        100.0 * rho_err
    );
    assert!(speed <= 0.005, "mean speed {:.3} % of sqrt(gH)", 100.0 * speed);
    assert!(
        highest <= 1.5 * d,
        "a particle rose {:.2} d above the still surface",
        highest / d
    );
    assert!(rho_err <= 0.01, "mean density off by {:.3} %", 100.0 * rho_err);
    // The PBF pressure is the constraint's multiplier over the last second's substeps, a
    // noisier estimate than WCSPH's equation of state: measured dp/dz 0.967 (d = 0.02) and
    // 1.026 (d = 0.01) ρ0 g at the shipped settings, 0.87–1.15 at d = 0.02–0.018 across the
    // settings tried; hence 10 % (WCSPH: 6 %).
    assert!((grad - 1.0).abs() < 0.10, "hydrostatic gradient {grad:.4} rho0 g");
    sim.pbf_total_iterations() as f64 / sim.steps as f64
}

#[test]
fn pbf_pool_released_at_rest_stays_at_rest_at_d_0_02() {
    let iters = pool_stays_at_rest(0.02);
    // The Chebyshev-accelerated iterations: 9 per substep measured, plain Jacobi 26.
    assert!(iters < 15.0, "{iters:.1} iterations per substep");
}

#[test]
fn pbf_pool_released_at_rest_stays_at_rest_at_d_0_01() {
    pool_stays_at_rest(0.01);
}

#[test]
fn pbf_dam_break_front_follows_martin_and_moyce() {
    // Measured +2 to +18.4 % (WCSPH on this column +1 to +12.5 %); the insensitivity of the
    // PBF front to its substeps, tolerance and XSPH says it is converged at this resolution.
    assert_front_follows_martin_and_moyce(PBF, "pbf");
}

/// Without walls and gravity every PBF term is pairwise antisymmetric (the position
/// corrections `(λ_i + λ_j)∇W_ij`, XSPH with the weight `2m/(ρ_i + ρ_j)`), so the total
/// momentum stays what it was up to f32 rounding.
#[test]
fn pbf_momentum_is_conserved_without_gravity_and_walls() {
    let err = blob_momentum_error(r#"solver = "pbf""#);
    assert!(err < 1e-5, "relative momentum error {err}");
}

/// With gravity and a closed box the walls take the weight: a pool at rest gains no net
/// momentum (the gravity impulse `M g t` is cancelled by the boundary samples), so after
/// 2 s its momentum is below 0.1 % of `M g t`.
#[test]
fn pbf_walls_take_the_weight_of_a_resting_pool() {
    let ratio = resting_momentum_ratio(PBF);
    assert!(ratio < 1e-3, "net momentum {ratio:e} of the gravity impulse");
}

/// Results are bit-identical on 1 and 2 threads: a dam break of ~3.1k particles (above
/// `sph::SERIAL_MAX`, so two threads really split the passes), with a live drag.
#[test]
fn pbf_is_bit_identical_for_1_and_2_threads() {
    assert_threads_bit_identical("pbf");
}
