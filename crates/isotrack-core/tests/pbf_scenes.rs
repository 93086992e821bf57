//! Every built-in scene under each large-step solver (`physics.solver = "pbf"` and
//! `"flip"`) runs with a live mouse drag sweeping through the fluid faster than the drag's
//! speed cap: no NaN, no particle outside the domain or inside an obstacle, the particle
//! count unchanged (the WCSPH version, without the drag, is `tests/scenes.rs`). A PBF
//! substep costs ~10 WCSPH steps, so the test suite runs 4 000 substeps per scene and solver
//! (~2 min on 2 cores for PBF, seconds for FLIP); `make soak` runs the full 20 000
//! (`PBF_SCENE_STEPS=20000`, ~9 min).

use isotrack_core::{Scene, Simulation, Solver};

fn with_solver(text: &str, solver: Solver) -> String {
    let line = format!("solver = \"{}\"", solver.name());
    if text.contains("[physics]") {
        text.replace("[physics]", &format!("[physics]\n{line}"))
    } else {
        text.replace("[domain]", &format!("[physics]\n{line}\n[domain]"))
    }
}

fn steps() -> usize {
    std::env::var("PBF_SCENE_STEPS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(4_000)
}

fn run(text: &str, solver: Solver) -> Simulation {
    let scene = Scene::parse(&with_solver(text, solver), None).unwrap();
    assert_eq!(scene.params.solver, solver);
    let mut sim = Simulation::new(&scene, 0).unwrap();
    let n0 = sim.len();
    let p = sim.params.clone();
    let (lo, hi) = (p.domain_min, p.domain_max);
    // The drag sweeps back and forth through the lower third of the box at twice the cap
    // (the cap then limits what it imposes), moved once per frame as the viewer does.
    let y = lo[1] + 0.2 * (hi[1] - lo[1]);
    let step = 2.0 * p.drag_speed_cap * p.frame_dt;
    let (x0, x1) = (lo[0] + 0.1 * (hi[0] - lo[0]), lo[0] + 0.9 * (hi[0] - lo[0]));
    let (mut x, mut dir) = (x0, 1.0);
    let mut frame = u64::MAX;
    let steps = steps();
    for _ in 0..steps {
        if sim.frame != frame {
            frame = sim.frame;
            x += dir * step;
            if x > x1 || x < x0 {
                dir = -dir;
                x = x.clamp(x0, x1);
            }
            sim.set_drag([x, y], 0.1 * (hi[1] - lo[1])).unwrap();
        }
        sim.step().unwrap();
    }
    sim.check_finite().unwrap();
    assert_eq!(sim.len(), n0);
    for x in &sim.x_by_id {
        let (x, y) = (x[0] as f64, x[1] as f64);
        assert!(x >= lo[0] && x <= hi[0] && y >= lo[1] && y <= hi[1], "{x} {y} escaped");
        for o in &sim.obstacles {
            assert!(!o.contains([x, y]), "particle inside an obstacle at {x} {y}");
        }
    }
    let vmax = sim
        .v_by_id
        .iter()
        .map(|v| ((v[0] * v[0] + v[1] * v[1]) as f64).sqrt())
        .fold(0.0, f64::max);
    println!(
        "{} ({}): {} particles, t = {:.2} s after {steps} substeps ({:.2} per frame, {:.1} iterations each), v_max {vmax:.2} m/s",
        scene.file.name,
        solver.name(),
        n0,
        sim.time,
        steps as f64 / sim.frame as f64,
        (sim.pbf_total_iterations() + sim.flip_total_iterations()) as f64 / sim.steps as f64
    );
    sim
}

macro_rules! scene_test {
    ($name:ident, $file:literal) => {
        mod $name {
            use super::*;
            #[test]
            fn pbf() {
                run(
                    include_str!(concat!("../../../python/isotrack/scenes/", $file)),
                    Solver::Pbf,
                );
            }
            #[test]
            fn flip() {
                run(
                    include_str!(concat!("../../../python/isotrack/scenes/", $file)),
                    Solver::Flip,
                );
            }
        }
    };
}

scene_test!(train_runs_with_a_drag, "train.toml");
scene_test!(train_columns_runs_with_a_drag, "train_columns.toml");
scene_test!(train_drops_runs_with_a_drag, "train_drops.toml");
scene_test!(pool_mouse_runs_with_a_drag, "pool_mouse.toml");
scene_test!(dam_break_runs_with_a_drag, "dam_break.toml");
scene_test!(falling_water_runs_with_a_drag, "falling_water.toml");
scene_test!(bunny_runs_with_a_drag, "bunny.toml");
scene_test!(double_dam_break_runs_with_a_drag, "double_dam_break.toml");

/// Leak and trap: the fluid falls onto a triangle and a block and must neither pass into
/// them nor stay on the triangle's 45° slopes.
fn obstacles_neither_leak_nor_trap_particles(solver: Solver) {
    let text = r#"
name = "obstacle"
spacing = 0.02
[domain]
min = [0.0, 0.0]
max = [1.0, 1.0]
[[fluid]]
rect = { min = [0.2, 0.6], max = [0.8, 0.95] }
[[obstacle]]
polygon = [[0.3, 0.3], [0.7, 0.3], [0.5, 0.5]]
[[obstacle]]
rect = { min = [0.0, 0.0], max = [0.15, 0.2] }
"#;
    let scene = Scene::parse(&with_solver(text, solver), None).unwrap();
    let mut sim = Simulation::new(&scene, 0).unwrap();
    for _ in 0..600 {
        sim.step_frame().unwrap();
    }
    for x in &sim.x_by_id {
        for o in &sim.obstacles {
            assert!(!o.contains([x[0] as f64, x[1] as f64]), "particle inside an obstacle");
        }
    }
    let highest = sim.x_by_id.iter().map(|x| x[1] as f64).fold(f64::MIN, f64::max);
    assert!(
        highest < 0.3,
        "a particle is held at y = {highest} m, on the triangle (base 0.3 m)"
    );
}

#[test]
fn pbf_obstacles_neither_leak_nor_trap_particles() {
    obstacles_neither_leak_nor_trap_particles(Solver::Pbf);
}

#[test]
fn flip_obstacles_neither_leak_nor_trap_particles() {
    obstacles_neither_leak_nor_trap_particles(Solver::Flip);
}
