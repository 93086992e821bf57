//! Scenes: the TOML description of a simulation (design.md §3), parsed strictly (an unknown key
//! is an error naming it) and turned into initial particles. All lengths in metres, times in
//! seconds, velocities in m/s.
//!
//! ```toml
//! name = "dam_break"            # required
//! description = "..."           # optional
//! spacing = 0.02                # d: initial lattice spacing, m (overridable)
//! frames = 600                  # default number of frames
//! frame_dt = 0.0166667          # s between written frames (default 1/60)
//! [domain]                      # closed box with walls unless open = true
//! min = [0.0, 0.0]
//! max = [2.0, 1.0]
//! open = false
//! [physics]                     # every key optional; defaults in `Physics::default`
//! rho0 = 1000.0                 # kg/m² (2D)
//! gravity = [0.0, -9.81]        # m/s²
//! sound_speed = 44.0            # c in m/s, k = c²; default 10·√(2|g|·domain height)
//! viscosity = 2.0               # μ in Pa·s (Müller's viscosity force)
//! h_factor = 2.8                # support radius h = h_factor · d
//! jitter = 0.0                  # initial random displacement, fraction of d (seeded)
//! drag_speed_cap = 3.0          # m/s cap on a mouse drag's speed (default c/10)
//! kernel = "wendland"           # "wendland" (default): Wendland C2 density and pressure
//!                               #   gradient, boundary force −ψ_b p_i/ρ_i² ∇W, lattice-
//!                               #   normalised; a pool at rest settles (see `sph`).
//!                               # "muller": the paper's poly6 density, spiky gradient and
//!                               #   mirrored boundary pressure 2 p_i/ρ_i², bit for bit the
//!                               #   solver of the study (`isotrack reproduce`); does not
//!                               #   come to rest (~4 % of √(gH)).
//! solver = "wcsph"              # "wcsph" (default): weakly compressible SPH, time step from
//!                               #   the sound speed (~100 steps per frame at d = 0.02).
//!                               # "pbf": position-based fluids (Macklin & Müller 2013; see
//!                               #   `pbf`): a few substeps per frame from the velocity CFL,
//!                               #   density-constraint iterations to a tolerance; for
//!                               #   real-time use. Needs kernel = "wendland"; `viscosity`
//!                               #   does not apply (PBF damps with XSPH), `sound_speed`
//!                               #   only sets the default drag cap.
//! [[fluid]]                     # one shape key each: rect, polygon or circle
//! rect = { min = [0.0, 0.0], max = [0.5, 0.8] }
//! velocity = [0.0, 0.0]
//! [[obstacle]]                  # rect or polygon or circle; static, with boundary particles
//! polygon = [[1.0, 0.0], [1.2, 0.0], [1.1, 0.2]]
//! [[drag]]                      # scripted mouse drag along a path
//! path = [[0.2, 0.3], [1.8, 0.3]]
//! start = 1.0                   # s
//! end = 2.5                     # s
//! radius = 0.12                 # m
//! ```

use crate::error::{Error, Result};
use crate::geometry::Polygon;
pub use crate::kernels::Kernel;
use rand::{Rng, SeedableRng};
use serde::Deserialize;

/// Most lattice cells (domain plus shape bounding boxes, in units of d²) a scene may need.
pub const MAX_LATTICE_CELLS: usize = 200_000_000;

/// Positions or velocities of a set of particles (m or m/s).
pub type Points = Vec<[f64; 2]>;

/// Most particles a scene may create (a memory guard against a typo in `spacing`).
pub const MAX_PARTICLES: usize = 20_000_000;

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SceneFile {
    pub name: String,
    #[serde(default)]
    pub description: String,
    pub spacing: f64,
    #[serde(default = "default_frames")]
    pub frames: u64,
    #[serde(default = "default_frame_dt")]
    pub frame_dt: f64,
    pub domain: Domain,
    #[serde(default)]
    pub physics: Physics,
    #[serde(default)]
    pub fluid: Vec<FluidBlock>,
    #[serde(default)]
    pub obstacle: Vec<Shape>,
    #[serde(default)]
    pub drag: Vec<DragPath>,
}

fn default_frames() -> u64 {
    600
}
fn default_frame_dt() -> f64 {
    1.0 / 60.0
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Domain {
    pub min: [f64; 2],
    pub max: [f64; 2],
    #[serde(default)]
    pub open: bool,
}

#[derive(Debug, Clone, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct Physics {
    pub rho0: Option<f64>,
    pub gravity: Option<[f64; 2]>,
    pub sound_speed: Option<f64>,
    pub viscosity: Option<f64>,
    pub h_factor: Option<f64>,
    pub jitter: Option<f64>,
    pub drag_speed_cap: Option<f64>,
    /// `"wendland"` or `"muller"` (see [`Kernel`]).
    pub kernel: Option<String>,
    /// `"wcsph"`, `"pbf"` or `"flip"` (see [`Solver`]).
    pub solver: Option<String>,
}

/// Which time integrator advances the fluid (the scene's `physics.solver`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub enum Solver {
    /// `"wcsph"` (the default): weakly compressible SPH (`sph`), pressure from the equation of
    /// state, time step limited by the sound speed.
    #[default]
    Wcsph,
    /// `"pbf"`: position-based fluids (`pbf`), incompressibility by density-constraint
    /// iterations, time step limited by the fluid's own speed.
    Pbf,
    /// `"flip"`: FLIP (`flip`), incompressibility by one pressure projection a step on a
    /// staggered grid, time step limited by the fluid's own speed.
    Flip,
}

impl Solver {
    /// Every solver, the default first.
    pub const ALL: [Solver; 3] = [Solver::Wcsph, Solver::Pbf, Solver::Flip];

    /// The scene name of the solver (`"wcsph"`, `"pbf"`, `"flip"`).
    pub fn name(self) -> &'static str {
        match self {
            Solver::Wcsph => "wcsph",
            Solver::Pbf => "pbf",
            Solver::Flip => "flip",
        }
    }

    /// The solver of a scene name, `None` for an unknown one.
    pub fn from_name(name: &str) -> Option<Solver> {
        Solver::ALL.into_iter().find(|k| k.name() == name)
    }
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RectSpec {
    pub min: [f64; 2],
    pub max: [f64; 2],
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CircleSpec {
    pub center: [f64; 2],
    pub radius: f64,
}

/// A solid or fluid region: exactly one of `rect`, `polygon`, `circle`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Shape {
    pub rect: Option<RectSpec>,
    pub polygon: Option<Vec<[f64; 2]>>,
    pub circle: Option<CircleSpec>,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FluidBlock {
    pub rect: Option<RectSpec>,
    pub polygon: Option<Vec<[f64; 2]>>,
    pub circle: Option<CircleSpec>,
    #[serde(default)]
    pub velocity: [f64; 2],
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DragPath {
    pub path: Vec<[f64; 2]>,
    pub start: f64,
    pub end: f64,
    pub radius: f64,
}

/// Physical parameters after defaults are applied (SI units).
#[derive(Debug, Clone, PartialEq)]
pub struct Params {
    /// Initial lattice spacing d, m.
    pub d: f64,
    /// Kernel support radius h, m.
    pub h: f64,
    /// Rest density ρ0, kg/m² (2D).
    pub rho0: f64,
    /// Particle mass ρ0·d², kg (per unit depth).
    pub mass: f64,
    /// EOS stiffness k = c², m²/s².
    pub k: f64,
    /// Dynamic viscosity μ, Pa·s.
    pub mu: f64,
    pub gravity: [f64; 2],
    pub frame_dt: f64,
    pub domain_min: [f64; 2],
    pub domain_max: [f64; 2],
    pub open: bool,
    pub jitter: f64,
    /// Cap on the speed of a mouse drag, m/s.
    pub drag_speed_cap: f64,
    /// Density and pressure-force kernels (`physics.kernel`, default Wendland C2).
    pub kernel: Kernel,
    /// Time integrator (`physics.solver`, default WCSPH).
    pub solver: Solver,
    /// Level-set particle radius r = 0.5 d and Zhu–Bridson radius R = 2 d (design.md §6).
    pub radius: f64,
    pub r_zb: f64,
}

/// A parsed, validated scene, ready to build a simulation.
#[derive(Debug, Clone)]
pub struct Scene {
    pub file: SceneFile,
    pub toml: String,
    pub params: Params,
    pub obstacles: Vec<Polygon>,
    pub fluids: Vec<(Polygon, [f64; 2])>,
    pub drags: Vec<DragPath>,
}

fn scene_err(msg: impl Into<String>) -> Error {
    Error::Scene(msg.into())
}

fn finite2(v: [f64; 2], what: &str) -> Result<()> {
    if v[0].is_finite() && v[1].is_finite() {
        Ok(())
    } else {
        Err(scene_err(format!("{what} must be finite, got {v:?}")))
    }
}

impl Shape {
    fn to_polygon(&self, what: &str, d: f64) -> Result<Polygon> {
        shape_polygon(&self.rect, &self.polygon, &self.circle, what, d)
    }
}

fn shape_polygon(
    rect: &Option<RectSpec>,
    polygon: &Option<Vec<[f64; 2]>>,
    circle: &Option<CircleSpec>,
    what: &str,
    d: f64,
) -> Result<Polygon> {
    let n = rect.is_some() as u8 + polygon.is_some() as u8 + circle.is_some() as u8;
    if n != 1 {
        return Err(scene_err(format!(
            "{what} needs exactly one of `rect`, `polygon`, `circle`"
        )));
    }
    if let Some(r) = rect {
        finite2(r.min, &format!("{what}.rect.min"))?;
        finite2(r.max, &format!("{what}.rect.max"))?;
        if !(r.max[0] > r.min[0] && r.max[1] > r.min[1]) {
            return Err(scene_err(format!("{what}.rect: max must exceed min in x and y")));
        }
        return Ok(Polygon::rect(r.min, r.max));
    }
    if let Some(p) = polygon {
        if p.len() < 3 {
            return Err(scene_err(format!("{what}.polygon needs at least 3 vertices")));
        }
        for v in p {
            finite2(*v, &format!("{what}.polygon vertex"))?;
        }
        let poly = Polygon::new(p.clone());
        if poly.signed_area().abs() <= 0.0 {
            return Err(scene_err(format!("{what}.polygon has zero area")));
        }
        return Ok(poly);
    }
    let c = circle.as_ref().unwrap();
    finite2(c.center, &format!("{what}.circle.center"))?;
    if !(c.radius.is_finite() && c.radius > 0.0) {
        return Err(scene_err(format!("{what}.circle.radius must be positive")));
    }
    // A polygon fine enough that its deviation from the circle is far below d.
    let n = ((2.0 * std::f64::consts::PI * c.radius / (0.25 * d)).ceil() as usize).clamp(16, 4096);
    let verts = (0..n)
        .map(|k| {
            let a = 2.0 * std::f64::consts::PI * k as f64 / n as f64;
            [c.center[0] + c.radius * a.cos(), c.center[1] + c.radius * a.sin()]
        })
        .collect();
    Ok(Polygon::new(verts))
}

impl Scene {
    /// Parse and validate a scene; `spacing` overrides the file's `spacing` (the resolution).
    pub fn parse(toml_text: &str, spacing: Option<f64>) -> Result<Scene> {
        let file: SceneFile = toml::from_str(toml_text).map_err(|e| {
            // One line: "line L: <what is wrong>" (the key is named in the message).
            let line = e
                .span()
                .map(|s| toml_text[..s.start.min(toml_text.len())].matches('\n').count() + 1);
            let msg = e.message().trim().replace('\n', " ");
            match line {
                Some(l) => scene_err(format!("line {l}: {msg}")),
                None => scene_err(msg),
            }
        })?;
        let d = spacing.unwrap_or(file.spacing);
        if !(d.is_finite() && d > 0.0) {
            return Err(scene_err(format!(
                "spacing must be a positive length in metres, got {d}"
            )));
        }
        if file.frames == 0 {
            return Err(scene_err("frames must be at least 1"));
        }
        if !(file.frame_dt.is_finite() && file.frame_dt > 0.0) {
            return Err(scene_err(format!("frame_dt must be positive, got {}", file.frame_dt)));
        }
        let dom = &file.domain;
        finite2(dom.min, "domain.min")?;
        finite2(dom.max, "domain.max")?;
        if !(dom.max[0] > dom.min[0] && dom.max[1] > dom.min[1]) {
            return Err(scene_err("domain.max must exceed domain.min in x and y"));
        }
        let ph = &file.physics;
        let pos = |v: Option<f64>, name: &str, dflt: f64| -> Result<f64> {
            let x = v.unwrap_or(dflt);
            if x.is_finite() && x > 0.0 {
                Ok(x)
            } else {
                Err(scene_err(format!("physics.{name} must be positive, got {x}")))
            }
        };
        let rho0 = pos(ph.rho0, "rho0", 1000.0)?;
        let gravity = ph.gravity.unwrap_or([0.0, -9.81]);
        finite2(gravity, "physics.gravity")?;
        let height = dom.max[1] - dom.min[1];
        let g = (gravity[0].powi(2) + gravity[1].powi(2)).sqrt();
        // Weakly compressible: c at least ten times the free-fall speed over the domain.
        let c = pos(
            ph.sound_speed,
            "sound_speed",
            (10.0 * (2.0 * g.max(1.0) * height).sqrt()).max(10.0),
        )?;
        let h_factor = pos(ph.h_factor, "h_factor", DEFAULT_H_FACTOR)?;
        let mu = ph
            .viscosity
            .unwrap_or(DEFAULT_VISCOSITY_FACTOR * rho0 * h_factor * d * c);
        if !(mu.is_finite() && mu >= 0.0) {
            return Err(scene_err(format!("physics.viscosity must be non-negative, got {mu}")));
        }
        let jitter = ph.jitter.unwrap_or(0.0);
        if !(jitter.is_finite() && (0.0..=0.5).contains(&jitter)) {
            return Err(scene_err(format!(
                "physics.jitter must be within [0, 0.5], got {jitter}"
            )));
        }
        let drag_speed_cap = pos(ph.drag_speed_cap, "drag_speed_cap", c / 10.0)?;
        let kernel = match ph.kernel.as_deref() {
            None => Kernel::default(),
            Some(name) => Kernel::from_name(name).ok_or_else(|| {
                let allowed: Vec<String> = Kernel::ALL.iter().map(|k| format!("\"{}\"", k.name())).collect();
                scene_err(format!(
                    "physics.kernel must be one of {} (default \"{}\"), got {name:?}",
                    allowed.join(", "),
                    Kernel::default().name()
                ))
            })?,
        };
        let solver = match ph.solver.as_deref() {
            None => Solver::default(),
            Some(name) => Solver::from_name(name).ok_or_else(|| {
                let allowed: Vec<String> = Solver::ALL.iter().map(|k| format!("\"{}\"", k.name())).collect();
                scene_err(format!(
                    "physics.solver must be one of {} (default \"{}\"), got {name:?}",
                    allowed.join(", "),
                    Solver::default().name()
                ))
            })?,
        };
        // The Müller kernels are kept only to reproduce the study's WCSPH runs bit for bit;
        // PBF's constraint and its gradient are written for the normalised Wendland kernel.
        if solver == Solver::Pbf && kernel != Kernel::Wendland {
            return Err(scene_err(format!(
                "physics.solver = \"pbf\" needs physics.kernel = \"wendland\", got \"{}\"",
                kernel.name()
            )));
        }
        let params = Params {
            d,
            h: h_factor * d,
            rho0,
            mass: rho0 * d * d,
            k: c * c,
            mu,
            gravity,
            frame_dt: file.frame_dt,
            domain_min: dom.min,
            domain_max: dom.max,
            open: dom.open,
            jitter,
            drag_speed_cap,
            kernel,
            solver,
            radius: 0.5 * d,
            r_zb: 2.0 * d,
        };
        let mut obstacles = Vec::new();
        for (i, o) in file.obstacle.iter().enumerate() {
            obstacles.push(o.to_polygon(&format!("obstacle[{i}]"), d)?);
        }
        let mut fluids = Vec::new();
        for (i, f) in file.fluid.iter().enumerate() {
            let what = format!("fluid[{i}]");
            let poly = shape_polygon(&f.rect, &f.polygon, &f.circle, &what, d)?;
            finite2(f.velocity, &format!("{what}.velocity"))?;
            let (lo, hi) = poly.bounds();
            if lo[0] < dom.min[0] || lo[1] < dom.min[1] || hi[0] > dom.max[0] || hi[1] > dom.max[1] {
                return Err(scene_err(format!("{what} lies (partly) outside the domain")));
            }
            fluids.push((poly, f.velocity));
        }
        if fluids.is_empty() {
            return Err(scene_err("a scene needs at least one [[fluid]] block"));
        }
        for (i, dr) in file.drag.iter().enumerate() {
            if dr.path.len() < 2 {
                return Err(scene_err(format!("drag[{i}].path needs at least 2 points")));
            }
            for p in &dr.path {
                finite2(*p, &format!("drag[{i}].path point"))?;
            }
            if !(dr.start.is_finite() && dr.end.is_finite() && dr.end > dr.start && dr.start >= 0.0) {
                return Err(scene_err(format!("drag[{i}]: need 0 <= start < end")));
            }
            if !(dr.radius.is_finite() && dr.radius > 0.0) {
                return Err(scene_err(format!("drag[{i}].radius must be positive")));
            }
        }
        // Estimate the particle count before allocating anything.
        let area: f64 = fluids.iter().map(|(p, _)| p.signed_area().abs()).sum();
        let estimate = area / (d * d);
        if estimate > MAX_PARTICLES as f64 {
            return Err(scene_err(format!(
                "spacing {d} m would create about {estimate:.0} particles, more than the limit of {MAX_PARTICLES}"
            )));
        }
        // Bound the lattice work of `Simulation::new` before anything is allocated: the wall
        // band loops over the domain's cells, the fluid and obstacle fills over their bounding
        // boxes, so a thin polygon or a huge box at a small spacing would otherwise hang.
        let cells = |lo: [f64; 2], hi: [f64; 2]| ((hi[0] - lo[0]) / d + 3.0) * ((hi[1] - lo[1]) / d + 3.0);
        let work: f64 = cells(dom.min, dom.max)
            + fluids
                .iter()
                .map(|(p, _)| p)
                .chain(obstacles.iter())
                .map(|p| {
                    let (lo, hi) = p.bounds();
                    cells(lo, hi)
                })
                .sum::<f64>();
        // NaN fails the limit too.
        if work.is_nan() || work > MAX_LATTICE_CELLS as f64 {
            return Err(scene_err(format!(
                "spacing {d} m needs about {work:.1e} lattice cells for the domain and shapes, more than the limit of {MAX_LATTICE_CELLS}"
            )));
        }
        let drags = file.drag.clone();
        Ok(Scene {
            file,
            toml: toml_text.to_string(),
            params,
            obstacles,
            fluids,
            drags,
        })
    }

    /// Initial fluid particles: a lattice of spacing d (cell centres), inside the fluid shapes,
    /// at least d/2 from the walls and outside every obstacle, optionally jittered (seeded).
    pub fn initial_particles(&self, seed: u64) -> Result<(Points, Points)> {
        let p = &self.params;
        let d = p.d;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let mut x = Vec::new();
        let mut v = Vec::new();
        for (poly, vel) in &self.fluids {
            let (lo, hi) = poly.bounds();
            let i0 = ((lo[0] - p.domain_min[0]) / d).floor() as i64;
            let i1 = ((hi[0] - p.domain_min[0]) / d).ceil() as i64;
            let j0 = ((lo[1] - p.domain_min[1]) / d).floor() as i64;
            let j1 = ((hi[1] - p.domain_min[1]) / d).ceil() as i64;
            for j in j0..=j1 {
                for i in i0..=i1 {
                    let q = [
                        p.domain_min[0] + (i as f64 + 0.5) * d,
                        p.domain_min[1] + (j as f64 + 0.5) * d,
                    ];
                    if !poly.contains(q) || self.obstacles.iter().any(|o| o.contains(q)) {
                        continue;
                    }
                    if !p.open
                        && (q[0] < p.domain_min[0] + 0.5 * d * 0.999
                            || q[0] > p.domain_max[0] - 0.5 * d * 0.999
                            || q[1] < p.domain_min[1] + 0.5 * d * 0.999
                            || q[1] > p.domain_max[1] - 0.5 * d * 0.999)
                    {
                        continue;
                    }
                    // Overlapping fluid blocks must not stack particles.
                    let mut q = q;
                    if p.jitter > 0.0 {
                        q[0] += rng.random_range(-p.jitter..p.jitter) * d;
                        q[1] += rng.random_range(-p.jitter..p.jitter) * d;
                    }
                    x.push(q);
                    v.push(*vel);
                }
            }
        }
        // Remove duplicates from overlapping blocks (same lattice site).
        let mut seen = std::collections::HashSet::new();
        let mut keep_x = Vec::with_capacity(x.len());
        let mut keep_v = Vec::with_capacity(v.len());
        for (q, vel) in x.into_iter().zip(v) {
            let key = (
                ((q[0] - p.domain_min[0]) / d).floor() as i64,
                ((q[1] - p.domain_min[1]) / d).floor() as i64,
            );
            if seen.insert(key) {
                keep_x.push(q);
                keep_v.push(vel);
            }
        }
        if keep_x.is_empty() {
            return Err(scene_err("the fluid blocks contain no particle at this spacing"));
        }
        if keep_x.len() > MAX_PARTICLES {
            return Err(scene_err(format!(
                "{} particles exceed the limit of {MAX_PARTICLES}",
                keep_x.len()
            )));
        }
        Ok((keep_x, keep_v))
    }
}

/// Default dynamic viscosity as a fraction of `ρ0·h·c`: `μ = α ρ0 h c / 8` with Monaghan's
/// artificial-viscosity `α = 0.1`. It was chosen with the Müller kernels (`kernel =
/// "muller"`), whose pressure force makes energy: there `α = 0.02` boils a resting pool
/// (0.6 m tank, 0.3 m deep, d = 0.01: mean speed 62 % of `√(gH)` over 4–5 s, particles at
/// 6 m/s) and `α = 0.1` holds it at 4.3 %. With the default Wendland kernels the damping is
/// no longer needed for stability: the same pool keeps 0.39 % at `α = 0.02` and 0.21 % at
/// `α = 0.1` (measured, `tests/rest_probe.rs`); 0.1 stays the default, for the faster
/// settling and because the study ran with it.
pub const DEFAULT_VISCOSITY_FACTOR: f64 = 0.1 / 8.0;

/// Default support radius in units of d. At `h = 2.8 d` a lattice particle has 20 neighbors
/// (the paper's 15–20) and the Wendland C2 gradient of a linear field on the lattice is 99 %
/// of exact (the spiky gradient the solver used before: 96 %; 90.5 % at the often quoted
/// `2.4 d`, which steepened the hydrostatic profile by over 10 %, measured). The Wendland
/// lattice sum, 1.0067, is normalised away (`sph::lattice_norm`).
pub const DEFAULT_H_FACTOR: f64 = 2.8;

#[cfg(test)]
mod tests {
    use super::*;

    const MIN: &str = r#"
name = "t"
spacing = 0.05
[domain]
min = [0.0, 0.0]
max = [1.0, 1.0]
[[fluid]]
rect = { min = [0.0, 0.0], max = [0.5, 0.5] }
"#;

    #[test]
    fn minimal_scene_parses_and_fills_a_lattice() {
        let s = Scene::parse(MIN, None).unwrap();
        let (x, _) = s.initial_particles(0).unwrap();
        assert_eq!(x.len(), 100);
        assert!((s.params.h - 0.14).abs() < 1e-12);
    }

    #[test]
    fn unknown_key_is_an_error_naming_it() {
        let bad = MIN.replace("spacing = 0.05", "spacing = 0.05\nspacingg = 1");
        let e = Scene::parse(&bad, None).unwrap_err().to_string();
        assert!(e.contains("spacingg"), "{e}");
        let bad = MIN.replace("max = [0.5, 0.5] }", "max = [0.5, 0.5], colour = 1 }");
        let e = Scene::parse(&bad, None).unwrap_err().to_string();
        assert!(e.contains("colour"), "{e}");
    }

    #[test]
    fn bad_values_are_errors() {
        assert!(Scene::parse(MIN, Some(0.0))
            .unwrap_err()
            .to_string()
            .contains("spacing"));
        assert!(Scene::parse(MIN, Some(-1.0))
            .unwrap_err()
            .to_string()
            .contains("spacing"));
        let out = MIN.replace("max = [0.5, 0.5]", "max = [1.5, 0.5]");
        assert!(Scene::parse(&out, None)
            .unwrap_err()
            .to_string()
            .contains("outside the domain"));
        assert!(Scene::parse("name = ", None).is_err());
        assert!(Scene::parse(MIN, Some(1e-6)).unwrap_err().to_string().contains("limit"));
    }

    #[test]
    fn kernel_defaults_to_wendland_and_muller_is_selectable() {
        assert_eq!(Scene::parse(MIN, None).unwrap().params.kernel, Kernel::Wendland);
        for (name, k) in [("wendland", Kernel::Wendland), ("muller", Kernel::Muller)] {
            let text = format!("{MIN}[physics]\nkernel = \"{name}\"\n");
            assert_eq!(Scene::parse(&text, None).unwrap().params.kernel, k);
            assert_eq!(k.name(), name);
        }
    }

    #[test]
    fn unknown_kernel_is_an_error_naming_the_allowed_values() {
        for bad in ["\"cubic\"", "\"Muller\"", "\"\""] {
            let text = format!("{MIN}[physics]\nkernel = {bad}\n");
            let e = Scene::parse(&text, None).unwrap_err().to_string();
            assert!(
                e.contains("physics.kernel") && e.contains("\"wendland\"") && e.contains("\"muller\""),
                "{e}"
            );
        }
        // Not a string at all: the TOML error names the key.
        let e = Scene::parse(&format!("{MIN}[physics]\nkernel = 2\n"), None)
            .unwrap_err()
            .to_string();
        assert!(e.contains("string"), "{e}");
    }

    #[test]
    fn solver_defaults_to_wcsph_and_pbf_is_selectable() {
        assert_eq!(Scene::parse(MIN, None).unwrap().params.solver, Solver::Wcsph);
        for (name, k) in [("wcsph", Solver::Wcsph), ("pbf", Solver::Pbf)] {
            let text = format!("{MIN}[physics]\nsolver = \"{name}\"\n");
            assert_eq!(Scene::parse(&text, None).unwrap().params.solver, k);
            assert_eq!(k.name(), name);
        }
    }

    #[test]
    fn unknown_solver_is_an_error_naming_the_allowed_values() {
        for bad in ["\"dfsph\"", "\"PBF\"", "\"\""] {
            let text = format!("{MIN}[physics]\nsolver = {bad}\n");
            let e = Scene::parse(&text, None).unwrap_err().to_string();
            assert!(
                e.contains("physics.solver") && e.contains("\"wcsph\"") && e.contains("\"pbf\""),
                "{e}"
            );
        }
        let e = Scene::parse(&format!("{MIN}[physics]\nsolver = 1\n"), None)
            .unwrap_err()
            .to_string();
        assert!(e.contains("string"), "{e}");
        // PBF with the study's Müller kernels is refused, naming both settings.
        let text = format!("{MIN}[physics]\nsolver = \"pbf\"\nkernel = \"muller\"\n");
        let e = Scene::parse(&text, None).unwrap_err().to_string();
        assert!(e.contains("physics.kernel") && e.contains("pbf"), "{e}");
    }

    #[test]
    fn spacing_override_scales_the_particle_count() {
        let s = Scene::parse(MIN, Some(0.025)).unwrap();
        assert_eq!(s.initial_particles(0).unwrap().0.len(), 400);
    }
}
