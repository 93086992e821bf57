//! Diagnostic (ignored): a pool released at rest; prints mean speed / sqrt(gH) over the last
//! second, the highest particle above the still surface (in d), density errors, the speed
//! ratio of particles within 2 d of the walls to the interior and dp/dz / (rho0 g).
//! `P_SPACING=0.01 P_W=0.6 P_DH=0.6 P_DEPTH=0.3 P_T=5 cargo test --release -p isotrack-core
//! --test rest_probe -- --ignored --nocapture` (optional `P_VISC` sets the viscosity,
//! `P_KERNEL` the kernel, `wendland` or `muller`).
use isotrack_core::{Scene, Simulation};

fn envf(k: &str, d: f64) -> f64 {
    std::env::var(k).ok().and_then(|v| v.parse().ok()).unwrap_or(d)
}

#[test]
#[ignore]
fn probe() {
    let d = envf("P_SPACING", 0.01);
    let w = envf("P_W", 0.6);
    let dh = envf("P_DH", 0.6);
    let depth = envf("P_DEPTH", 0.3);
    let t_end = envf("P_T", 5.0);
    let mut phys = String::from("[physics]\n");
    if let Ok(v) = std::env::var("P_VISC") {
        phys += &format!("viscosity = {v}\n");
    }
    if let Ok(k) = std::env::var("P_KERNEL") {
        phys += &format!("kernel = \"{k}\"\n");
    }
    let text = format!(
        "name = \"tank\"\nspacing = {d}\n{phys}[domain]\nmin = [0.0, 0.0]\nmax = [{w}, {dh}]\n[[fluid]]\nrect = {{ min = [0.0, 0.0], max = [{w}, {depth}] }}\n"
    );
    let scene = Scene::parse(&text, None).unwrap();
    let mut sim = Simulation::new(&scene, 0).unwrap();
    let n = sim.len();
    let p = sim.params.clone();
    let g = 9.81;
    let u = (g * depth).sqrt();
    let top = n as f64 * p.d * p.d / w;
    let frames = (t_end / p.frame_dt).round() as usize;
    let f_avg = frames - (1.0 / p.frame_dt).round() as usize;
    let (mut sp_sum, mut sp_n) = (0.0, 0usize);
    let (mut wall_sum, mut wall_n, mut int_sum, mut int_n) = (0.0, 0usize, 0.0, 0usize);
    let mut hmax_avg: f64 = f64::MIN;
    let mut hmax_all: f64 = f64::MIN;
    let (mut rho_err_sum, mut rho_int_sum, mut rho_int_n) = (0.0, 0.0, 0usize);
    let mut pts: Vec<(f64, f64)> = Vec::new();
    let t0 = std::time::Instant::now();
    let mut series = String::new();
    let mut seg = (0.0, 0usize);
    for f in 0..frames {
        sim.step_frame().unwrap();
        let speeds: Vec<f64> = sim
            .v_by_id
            .iter()
            .map(|v| ((v[0] * v[0] + v[1] * v[1]) as f64).sqrt())
            .collect();
        let mean_sp = speeds.iter().sum::<f64>() / n as f64;
        seg.0 += mean_sp;
        seg.1 += 1;
        if (f + 1) % 30 == 0 {
            series += &format!(" {:.2}", 100.0 * seg.0 / seg.1 as f64 / u);
            seg = (0.0, 0);
        }
        let ymax = sim.x_by_id.iter().map(|x| x[1] as f64).fold(f64::MIN, f64::max);
        hmax_all = hmax_all.max((ymax - top) / p.d);
        if f >= f_avg {
            sp_sum += mean_sp;
            sp_n += 1;
            hmax_avg = hmax_avg.max((ymax - top) / p.d);
            let mrho = sim.rho_by_id.iter().map(|&r| r as f64).sum::<f64>() / n as f64;
            rho_err_sum += (mrho - p.rho0).abs() / p.rho0;
            for i in 0..n {
                let x = sim.x_by_id[i];
                let (xx, yy) = (x[0] as f64, x[1] as f64);
                let z = top - yy;
                let near = yy < 2.0 * d || xx < 2.0 * d || xx > w - 2.0 * d;
                let inner = z > 2.0 * p.h && yy > 2.0 * p.h && xx > 2.0 * p.h && xx < w - 2.0 * p.h;
                if near {
                    wall_sum += speeds[i];
                    wall_n += 1;
                }
                if inner {
                    int_sum += speeds[i];
                    int_n += 1;
                    rho_int_sum += (sim.rho_by_id[i] as f64 - p.rho0).abs() / p.rho0;
                    rho_int_n += 1;
                    pts.push((z, sim.p_by_id[i] as f64));
                }
            }
        }
    }
    let mz = pts.iter().map(|p| p.0).sum::<f64>() / pts.len() as f64;
    let mp = pts.iter().map(|p| p.1).sum::<f64>() / pts.len() as f64;
    let slope =
        pts.iter().map(|p| (p.0 - mz) * (p.1 - mp)).sum::<f64>() / pts.iter().map(|p| (p.0 - mz).powi(2)).sum::<f64>();
    let vmax = sim
        .v_by_id
        .iter()
        .map(|v| ((v[0] * v[0] + v[1] * v[1]) as f64).sqrt())
        .fold(0.0, f64::max);
    println!(
        "RESULT tag={} d={d} n={n} steps={} | speed%={:.3} hmax_last1s={:.2}d hmax_all={:.2}d | rho_mean_err%={:.3} rho_int_abs%={:.3} | wall/int={:.2} | dpdz/rho0g={:.4} | vmax%={:.2} | {:.0}s",
        std::env::var("TAG").unwrap_or_default(),
        sim.steps,
        100.0 * sp_sum / sp_n as f64 / u,
        hmax_avg,
        hmax_all,
        100.0 * rho_err_sum / sp_n as f64,
        100.0 * rho_int_sum / rho_int_n as f64,
        (wall_sum / wall_n as f64) / (int_sum / int_n as f64),
        slope / (p.rho0 * g),
        100.0 * vmax / u,
        t0.elapsed().as_secs_f64()
    );
    println!("SERIES speed% per 0.5 s:{series}");
}

#[test]
#[ignore]
fn surge() {
    let text = include_str!("../../../python/isotrack/scenes/dam_break.toml");
    let scene = Scene::parse(text, None).unwrap();
    let mut sim = Simulation::new(&scene, 0).unwrap();
    for f in 1..=30 {
        sim.step_frame().unwrap();
        if f % 6 == 0 {
            let xmax = sim.x_by_id.iter().map(|x| x[0] as f64).fold(f64::MIN, f64::max);
            println!("SURGE t={:.2} front x={xmax:.3} m", sim.time);
        }
    }
}
