//! Every built-in scene runs 20 000 time steps with no NaN, no particle outside the domain
//! or inside an obstacle, and the particle count unchanged.

use isotrack_core::{Scene, Simulation};

fn run(text: &str) -> Simulation {
    let scene = Scene::parse(text, None).unwrap();
    let mut sim = Simulation::new(&scene, 0).unwrap();
    let n0 = sim.len();
    for _ in 0..20_000 {
        sim.step().unwrap();
    }
    sim.check_finite().unwrap();
    assert_eq!(sim.len(), n0);
    let p = &sim.params;
    for x in &sim.x_by_id {
        let (x, y) = (x[0] as f64, x[1] as f64);
        assert!(
            x >= p.domain_min[0] && x <= p.domain_max[0] && y >= p.domain_min[1] && y <= p.domain_max[1],
            "{x} {y} escaped"
        );
        for o in &sim.obstacles {
            assert!(!o.contains([x, y]), "particle inside an obstacle at {x} {y}");
        }
    }
    println!(
        "{}: {} particles, t = {:.2} s after 20000 steps",
        scene.file.name, n0, sim.time
    );
    sim
}

macro_rules! scene_test {
    ($name:ident, $file:literal) => {
        #[test]
        fn $name() {
            run(include_str!(concat!("../../../python/isotrack/scenes/", $file)));
        }
    };
}

scene_test!(train_runs_20000_steps_cleanly, "train.toml");
scene_test!(train_columns_runs_20000_steps_cleanly, "train_columns.toml");
scene_test!(train_drops_runs_20000_steps_cleanly, "train_drops.toml");
scene_test!(pool_mouse_runs_20000_steps_cleanly, "pool_mouse.toml");
scene_test!(dam_break_runs_20000_steps_cleanly, "dam_break.toml");
scene_test!(falling_water_runs_20000_steps_cleanly, "falling_water.toml");
scene_test!(bunny_runs_20000_steps_cleanly, "bunny.toml");
scene_test!(double_dam_break_runs_20000_steps_cleanly, "double_dam_break.toml");

#[test]
fn obstacles_neither_leak_nor_trap_particles() {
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
    // Leak: `run` checks that no particle is inside an obstacle or outside the domain.
    let sim = run(text);
    // Trap: after 20 000 steps (3.6 s) the fluid has slid off the triangle's 45° slopes into
    // the pool below it (surface at ~0.22 m); a sticky boundary would hold particles on them.
    let highest = sim.x_by_id.iter().map(|x| x[1] as f64).fold(f64::MIN, f64::max);
    assert!(
        highest < 0.3,
        "a particle is held at y = {highest} m, on the triangle (base 0.3 m)"
    );
}
