//! Physics validation of the FLIP solver (`physics.solver = "flip"`) at the default settings
//! users get (`isotrack_core::flip::SETTINGS`, the scene's default physics): the checks of
//! `tests/pbf.rs` — a pool at rest at two spacings with its hydrostatic pressure, the
//! Martin & Moyce surge front, momentum, the walls taking the weight, 1 and 2 threads
//! bit-identical. (`tests/pbf_scenes.rs` runs every built-in scene under a live drag.)

mod common;

use common::{
    assert_front_follows_martin_and_moyce, assert_threads_bit_identical, blob_momentum_error, mean_speed,
    resting_momentum_ratio, slope,
};
use isotrack_core::{Scene, Simulation, Solver};

const FLIP: &str = "[physics]\nsolver = \"flip\"\n";

/// Issue 16's acceptance for a pool released at rest: after 5 s its mean speed is at most
/// 0.5 % of `√(gH)`, no particle has risen more than 1.5 d above the still surface at any
/// time, the density is within 1 % of ρ0, and the pressure written to the state is
/// hydrostatic. Returns the pressure solve's conjugate-gradient iterations per step.
///
/// The density is the SPH summation density of the particles deeper than `h` below the
/// still surface (and `h` from the walls' corners of the sample, as the pressure's): FLIP
/// does not compress, so the interior is at ρ0, and within `h` of the free surface the
/// summation lacks the neighbors above; the mean over every particle is printed as well
/// (1.6 % below ρ0 at d = 0.02, 0.8 % at d = 0.01, the surface layer's share).
fn pool_stays_at_rest(spacing: f64) -> f64 {
    let (depth, width, g) = (0.3, 0.6, 9.81);
    let scene = Scene::parse(&common::tank(spacing, depth, FLIP), None).unwrap();
    assert_eq!(scene.params.solver, Solver::Flip);
    let mut sim = Simulation::new(&scene, 0).unwrap();
    let (n, rho0, d, h) = (sim.len(), sim.params.rho0, sim.params.d, sim.params.h);
    let top = n as f64 * sim.params.mass / (rho0 * width);
    let mut highest = f64::MIN;
    let mut pts = Vec::new();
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
                }
            }
        }
    }
    let speed = mean_speed(&sim) / (g * depth).sqrt();
    let mean = |keep: &dyn Fn(usize) -> bool| {
        let v: Vec<f64> = (0..n).filter(|&i| keep(i)).map(|i| sim.rho_by_id[i] as f64).collect();
        (v.iter().sum::<f64>() / v.len() as f64 - rho0).abs() / rho0
    };
    let rho_err = mean(&|i| top - (sim.x_by_id[i][1] as f64) > h);
    let rho_err_all = mean(&|_| true);
    let grad = slope(&pts) / (rho0 * g);
    let iters = sim.flip_total_iterations() as f64 / sim.steps as f64;
    println!(
        "flip d = {d}: {n} particles, {} steps ({:.2} per frame), {iters:.2} pressure iterations per \
         step; mean speed {:.4} % of sqrt(gH), highest {:.2} d above the still surface, density \
         error {:.3} % below the surface layer ({:.3} % over every particle), dp/dz = {grad:.4} rho0 g",
        sim.steps,
        sim.steps as f64 / 300.0,
        100.0 * speed,
        highest / d,
        100.0 * rho_err,
        100.0 * rho_err_all
    );
    assert!(speed <= 0.005, "mean speed {:.3} % of sqrt(gH)", 100.0 * speed);
    assert!(
        highest <= 1.5 * d,
        "a particle rose {:.2} d above the still surface",
        highest / d
    );
    assert!(rho_err <= 0.01, "interior density off by {:.3} %", 100.0 * rho_err);
    // The projection's pressure is the exact discrete hydrostatic one (measured 1.0000 at
    // both spacings); 3 % still catches a wrong face density or a misplaced surface.
    assert!((grad - 1.0).abs() < 0.03, "hydrostatic gradient {grad:.4} rho0 g");
    iters
}

#[test]
fn flip_pool_released_at_rest_stays_at_rest_at_d_0_02() {
    let iters = pool_stays_at_rest(0.02);
    // Warm-started from the last step's pressure, the solve of a still pool has almost
    // nothing left to do (measured 0.45 iterations a step, 0.47 at d = 0.01; 15 on the
    // first step, from a cold start).
    assert!(iters < 3.0, "{iters:.2} pressure iterations per step");
}

#[test]
fn flip_pool_released_at_rest_stays_at_rest_at_d_0_01() {
    pool_stays_at_rest(0.01);
}

#[test]
fn flip_dam_break_front_follows_martin_and_moyce() {
    // Measured −0.3 to +18.3 % (WCSPH +1 to +12.5 %, PBF +2 to +18.4 %).
    assert_front_follows_martin_and_moyce(FLIP, "flip");
}

/// Without walls and gravity the projection changes the grid's momentum by
/// `dt dx Σ (p_j − p_i)` over the faces, which telescopes to zero along every grid row. The
/// particles' momentum follows the grid's where a face's particle mass is the fluid's
/// (`ρ0 dx²`); in the interior the operator takes ρ0 (see `flip.rs`: the particles' own
/// masses there make a resting pool convect), so the particles' momentum drifts with the
/// particle-mass non-uniformity. Measured here, two jittered blobs colliding head-on at
/// 2.5 m/s over 0.5 s: 0.7 % (the particles' masses in the operator everywhere: 3·10⁻⁹, but
/// the d = 0.01 pool then stirs itself to 10–12 % of √(gH)). The bound is that price,
/// stated; a sign or index error in the transfers or the gradient gives tens of per cent.
#[test]
fn flip_momentum_is_nearly_conserved_without_gravity_and_walls() {
    let err = blob_momentum_error(r#"solver = "flip""#);
    assert!(err < 0.05, "relative momentum error {err}");
}

/// With gravity and a closed box the walls take the weight: a pool at rest gains no net
/// momentum, so after 2 s its momentum is below 0.1 % of the gravity impulse `M g t`.
#[test]
fn flip_walls_take_the_weight_of_a_resting_pool() {
    let ratio = resting_momentum_ratio(FLIP);
    assert!(ratio < 1e-3, "net momentum {ratio:e} of the gravity impulse");
}

/// Results are bit-identical on 1 and 2 threads: a dam break of ~3.1k particles with a
/// live drag (the grid passes run on one thread; the end-of-frame SPH pass is split).
#[test]
fn flip_is_bit_identical_for_1_and_2_threads() {
    assert_threads_bit_identical("flip");
}

/// An open domain's grid spans its particles; particles far apart would need a huge one. The
/// step says so instead of allocating it (or growing it without end).
#[test]
fn flip_open_domain_refuses_a_grid_spanning_far_apart_particles() {
    let text = "name = \"far\"\nspacing = 0.02\n[domain]\nmin = [-1.0, -1.0]\nmax = [100.0, 100.0]\nopen = true\n[physics]\nsolver = \"flip\"\n[[fluid]]\nrect = { min = [0.0, 0.0], max = [0.1, 0.1] }\n";
    let scene = Scene::parse(text, None).unwrap();
    let x = [[0.0, 0.0], [0.02, 0.0], [90.0, 90.0]];
    let mut sim = Simulation::with_particles(&scene, &x, &[[0.0; 2]; 3]).unwrap();
    let err = sim.step_frame().unwrap_err().to_string();
    assert!(err.contains("FLIP grid") && err.contains("open domain"), "{err}");
    // Together, the same particles step.
    let mut near = Simulation::with_particles(&scene, &x[..2], &[[0.0; 2]; 2]).unwrap();
    near.step_frame().unwrap();
}
