//! FLIP (Zhu & Bridson 2005, "Animating sand as a fluid"; Bridson, "Fluid Simulation for
//! Computer Graphics", 2nd ed. 2015), the grid-projection solver of `physics.solver =
//! "flip"` (design.md, "The FLIP solver"). Units as in `sph`: m, s, kg/m² (2D), pressure
//! kg/s².
//!
//! The particles carry the fluid; incompressibility is one pressure projection per step on a
//! staggered (MAC) grid of cells of side `dx ≈ 2 d` (four particles a cell), solved by
//! conjugate gradients with the modified incomplete Cholesky preconditioner, MIC(0), warm
//! started from the last step's pressure. The velocity CFL limits the step, and no SPH
//! neighbor sums run inside it, so a displayed frame is one or a few steps of a few grid
//! passes. One call of `Simulation::flip_step` is one step:
//! 1. particle separation (pairs closer than `d` pushed apart) and the density
//!    correction (a position-only projection that spreads cells holding more than their
//!    share of particle mass, and in the interior fills those holding less), then the
//!    safety projection (`d/2` inside the box walls); see the two functions for why;
//! 2. `dt = min(frame_dt / min_substeps, cfl · dx / (v_max + |g| dt))`, clipped to land on
//!    frames as the other solvers;
//! 3. the mouse drag blends the particle velocities (as in WCSPH);
//! 4. particle to grid: each face velocity is the mass-weighted (bilinear) mean of the
//!    particle velocities, `u_f = Σ_p w_pf m v_p / m_f`, `m_f = Σ_p w_pf m`;
//! 5. gravity on every face with mass, solid faces (walls, obstacles: cells whose centre
//!    lies outside the box, or that an obstacle covers) set to rest;
//! 6. the projection: `u_f ← u_f − (dt / (ρ_f dx)) (p_i − p_j)`, `p = 0` in empty cells, `p`
//!    solving `∇·u = 0` in every cell that holds a particle; `ρ_f = ρ0` between interior
//!    cells and the particles' own `m_f / (frac_f dx²)` (at most ρ0) at the free surface, so
//!    a partly filled surface cell weighs what its particles weigh and at rest `p` is the
//!    hydrostatic `ρ0 g z` measured from the particles' surface;
//! 7. grid to particle: `v_p ← α (v_p + Σ_f w_pf Δu_f) + (1 − α) Σ_f w_pf u_f` (FLIP blended
//!    with PIC, `α = flip_ratio`), `x ← x + v dt`, and the safety projection.
//!
//! The state keeps the meaning it has under the other solvers: `ρ` and `N` are the SPH
//! summation density and neighbor count (WCSPH's pass, run at the end of every frame or
//! `step` call, not inside the steps) and `p` is the projection's pressure at the particle
//! (bilinear over the cell centres), so at rest it is hydrostatic.
//!
//! The grid passes run on one thread in a fixed order; the separation and the SPH pass are
//! split in fixed chunks as the other solvers' passes: results do not depend on the thread
//! count.

use crate::scene::Params;
use crate::sph::{Simulation, CHUNK};
use crate::team;
use rayon::prelude::*;

/// The fixed settings of the FLIP solver (recorded in run files as `solver_settings`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FlipSettings {
    /// Velocity CFL number: `dt ≤ cfl · dx / v_max` (cells a particle may cross a step).
    pub cfl: f64,
    /// At least this many steps per displayed frame.
    pub min_substeps: u32,
    /// Cell side over the particle spacing `d`.
    pub cell_factor: f64,
    /// FLIP share of the grid-to-particle update (the rest is PIC).
    pub flip_ratio: f64,
    /// Stop the conjugate gradients once `‖r‖∞ ≤ tolerance · ‖b‖∞`.
    pub tolerance: f64,
    /// At most this many conjugate-gradient iterations a solve.
    pub max_iterations: u32,
    /// The density correction's gain `κ` (the share of a cell's excess mass spread a step)
    /// and its solve's tolerance (relative, as `tolerance`).
    pub density_gain: f64,
    pub density_tolerance: f64,
    /// Particle separation gain `β` and radius (pairs closer than `separation_radius · d`).
    pub separation: f64,
    pub separation_radius: f64,
    /// The safety projection keeps particles this many `d` inside the box walls: the
    /// distance of the lattice's first row, where the SPH density with the walls' boundary
    /// samples is ρ0 (closer, it counts the wall twice: 183 of the 235 particles above
    /// 1.15 ρ0 on the 10k dam break at t = 6 s lay within d of a wall, with a margin of
    /// 10⁻³ d).
    pub wall_margin: f64,
}

/// The shipped settings.
pub const SETTINGS: FlipSettings = FlipSettings {
    cfl: 1.0,
    min_substeps: 1,
    cell_factor: 2.0,
    flip_ratio: 0.9,
    tolerance: 1e-4,
    max_iterations: 500,
    density_gain: 0.5,
    density_tolerance: 1e-3,
    separation: 1.0,
    separation_radius: 1.0,
    wall_margin: 0.5,
};

/// An open domain's grid may hold this many cells per particle (or `MIN_CELL_CAP`).
const MAX_CELLS_PER_PARTICLE: usize = 400;
const MIN_CELL_CAP: usize = 1 << 20;

const AIR: u8 = 0;
const FLUID: u8 = 1;
const SOLID: u8 = 2;

/// The grid, its per-step fields and the statistics of the last step.
#[derive(Default)]
pub(crate) struct FlipState {
    pub(crate) settings: Option<FlipSettings>,
    /// Origin (lower-left corner of cell (0, 0)), cell side and cells per axis.
    org: [f64; 2],
    dx: f64,
    nx: usize,
    ny: usize,
    /// Cells that are solid whatever the particles do (walls, obstacles).
    solid: Vec<bool>,
    /// Per face, the share of its (bilinear) control volume outside solid cells: the
    /// volume that its particles' mass fills, so `ρ_f = m_f / (frac dx²)` is ρ0 at a wall.
    fu: Vec<f64>,
    fw: Vec<f64>,
    /// The same share for each cell centre's control volume (the density correction's).
    fc: Vec<f64>,
    cell: Vec<u8>,
    /// Fluid cells away from the free surface (see [`deep`]), set with the face coefficients.
    deep: Vec<bool>,
    /// Face velocities and masses: `u` on `(nx + 1) × ny` x-faces, `w` on `nx × (ny + 1)`
    /// y-faces; the `*0` copies hold the velocities before gravity and the projection.
    u: Vec<f64>,
    w: Vec<f64>,
    mu: Vec<f64>,
    mw: Vec<f64>,
    u0: Vec<f64>,
    w0: Vec<f64>,
    /// Cell pressure (kg/s²) of the last step, the warm start of the next.
    p: Vec<f64>,
    // Conjugate-gradient scratch: the fluid cells' index, the operator and the vectors.
    idx: Vec<u32>,
    fluid: Vec<u32>,
    /// Per fluid cell: its neighbors (left, lower, right, upper), its operator row, and the
    /// MIC(0) factor (inverse square-root pivots, the scaled lower and upper couplings).
    nb: Vec<[u32; 4]>,
    coef: Vec<[f64; 5]>,
    pre: Vec<f64>,
    low: Vec<[f64; 2]>,
    up: Vec<[f64; 2]>,
    b: Vec<f64>,
    r: Vec<f64>,
    z: Vec<f64>,
    s: Vec<f64>,
    q: Vec<f64>,
    x: Vec<f64>,
    /// Cell masses (the density correction) and the operator's face coefficients.
    mc: Vec<f64>,
    cu: Vec<f64>,
    cw: Vec<f64>,
    /// `‖r‖∞ / ‖b‖∞` of the latest solve.
    solve_error: f64,
    pub(crate) last_iterations: u32,
    pub(crate) total_iterations: u64,
    /// `‖r‖∞ / ‖b‖∞` after the last step's solve.
    pub(crate) last_error: f64,
}

impl FlipState {
    pub(crate) fn new(pr: &Params) -> FlipState {
        let st = SETTINGS;
        let mut s = FlipState {
            settings: Some(st),
            ..Default::default()
        };
        if !pr.open {
            // Cells tile the box exactly along x; one ring of solid cells outside the box.
            let width = pr.domain_max[0] - pr.domain_min[0];
            let cells = (width / (st.cell_factor * pr.d)).round().max(1.0);
            s.dx = width / cells;
            let height = pr.domain_max[1] - pr.domain_min[1];
            s.org = [pr.domain_min[0] - s.dx, pr.domain_min[1] - s.dx];
            s.nx = cells as usize + 2;
            s.ny = (height / s.dx).ceil() as usize + 2;
        } else {
            s.dx = pr.domain_max[0] - pr.domain_min[0];
            s.dx /= (s.dx / (st.cell_factor * pr.d)).round().max(1.0);
        }
        s
    }
}

/// Bilinear stencil of `q` on nodes at `org + (i, j) dx` (`m × n` of them), clamped inside.
#[inline(always)]
fn stencil(q: [f64; 2], org: [f64; 2], dx: f64, m: usize, n: usize) -> (usize, usize, f64, f64) {
    let fx = ((q[0] - org[0]) / dx).clamp(0.0, (m - 1) as f64 - 1e-9);
    let fy = ((q[1] - org[1]) / dx).clamp(0.0, (n - 1) as f64 - 1e-9);
    // fx, fy ≥ 0: truncation is the floor.
    let (i, j) = (fx as usize, fy as usize);
    (i, j, fx - i as f64, fy - j as f64)
}

impl Simulation {
    /// Conjugate-gradient iterations of the last FLIP step (0 under the other solvers).
    pub fn flip_last_iterations(&self) -> u32 {
        self.flip.last_iterations
    }

    /// Conjugate-gradient iterations of all FLIP steps so far.
    pub fn flip_total_iterations(&self) -> u64 {
        self.flip.total_iterations
    }

    /// `‖r‖∞ / ‖b‖∞` left by the last FLIP step's pressure solve.
    pub fn flip_last_error(&self) -> f64 {
        self.flip.last_error
    }

    /// The grid for this step: fixed for a closed box; for an open domain the cells around
    /// the particles on a lattice anchored at the domain's corner. Marks the fixed solids.
    fn flip_fit_grid(&mut self) -> crate::Result<()> {
        let pr = &self.params;
        let f = &mut self.flip;
        if pr.open {
            let (mut lo, mut hi) = ([f64::MAX; 2], [f64::MIN; 2]);
            for q in &self.x {
                for a in 0..2 {
                    lo[a] = lo[a].min(q[a] as f64);
                    hi[a] = hi[a].max(q[a] as f64);
                }
            }
            let dx = f.dx;
            let i0 = ((lo[0] - pr.domain_min[0]) / dx).floor() - 3.0;
            let j0 = ((lo[1] - pr.domain_min[1]) / dx).floor() - 3.0;
            let org = [pr.domain_min[0] + i0 * dx, pr.domain_min[1] + j0 * dx];
            let (wx, wy) = ((hi[0] - org[0]) / dx + 3.0, (hi[1] - org[1]) / dx + 3.0);
            // An open domain's grid spans its particles: one thrown far away would make it
            // huge (and a falling fluid's grows without end). Past this many cells, an error.
            let most = (MAX_CELLS_PER_PARTICLE * self.x.len()).max(MIN_CELL_CAP) as f64;
            if (wx * wy).is_nan() || wx * wy > most {
                return Err(crate::Error::Simulation(format!(
                    "the FLIP grid of this open domain would need {:.3e} cells at t = {:.3} s (more than {most:.0}): \
                     its particles spread over {:.3} m × {:.3} m; close the domain or keep the fluid together",
                    wx * wy,
                    self.time,
                    hi[0] - lo[0],
                    hi[1] - lo[1]
                )));
            }
            let (nx, ny) = (wx.ceil() as usize, wy.ceil() as usize);
            if org == f.org && nx == f.nx && ny == f.ny && !f.solid.is_empty() {
                return Ok(());
            }
            (f.org, f.nx, f.ny) = (org, nx, ny);
            f.p.clear();
        } else if !f.solid.is_empty() {
            return Ok(());
        }
        let (nx, ny, dx, org) = (f.nx, f.ny, f.dx, f.org);
        f.solid = vec![false; nx * ny];
        for j in 0..ny {
            for i in 0..nx {
                let c = [org[0] + (i as f64 + 0.5) * dx, org[1] + (j as f64 + 0.5) * dx];
                let outside = !pr.open
                    && (c[0] < pr.domain_min[0]
                        || c[0] > pr.domain_max[0]
                        || c[1] < pr.domain_min[1]
                        || c[1] > pr.domain_max[1]);
                // An obstacle's cell is solid only when the obstacle covers it (centre and
                // corners inside): a staircase of half-covered cells would hold fluid on a
                // slope. Near the obstacle's edge the safety projection keeps particles out
                // and lets them slide along the true surface.
                let h = 0.5 * dx;
                let covered = |o: &crate::geometry::Polygon| {
                    o.contains(c)
                        && [(-h, -h), (h, -h), (-h, h), (h, h)]
                            .iter()
                            .all(|&(a, b)| o.contains([c[0] + a, c[1] + b]))
                };
                f.solid[j * nx + i] = outside || self.obstacles.iter().any(covered);
            }
        }
        // A face's control volume: the tent of one cell around it along the face normal
        // (its two cells, 1/2 each) and across it (its own column or row 3/4, the two beside
        // 1/8 each). Cells past the grid count as solid in a closed box, as empty otherwise.
        let open = pr.open;
        let non_solid = |i: isize, j: isize| -> f64 {
            if i < 0 || j < 0 || i >= nx as isize || j >= ny as isize {
                return if open { 1.0 } else { 0.0 };
            }
            if f.solid[j as usize * nx + i as usize] {
                0.0
            } else {
                1.0
            }
        };
        let across = [(-1isize, 0.125), (0, 0.75), (1, 0.125)];
        f.fu = vec![0.0; (nx + 1) * ny];
        for j in 0..ny as isize {
            for i in 0..=nx as isize {
                let mut v = 0.0;
                for (dj, wy) in across {
                    v += wy * 0.5 * (non_solid(i - 1, j + dj) + non_solid(i, j + dj));
                }
                f.fu[j as usize * (nx + 1) + i as usize] = v;
            }
        }
        // A cell centre's control volume (the bilinear splat's tent): its own cell 9/16, the
        // four beside 3/32 each, the four diagonal 1/64 each.
        f.fc = vec![0.0; nx * ny];
        for j in 0..ny as isize {
            for i in 0..nx as isize {
                let mut v = 0.0;
                for (dj, wy) in across {
                    for (di, wx) in across {
                        v += wx * wy * non_solid(i + di, j + dj);
                    }
                }
                f.fc[j as usize * nx + i as usize] = v;
            }
        }
        f.fw = vec![0.0; nx * (ny + 1)];
        for j in 0..=ny as isize {
            for i in 0..nx as isize {
                let mut v = 0.0;
                for (di, wx) in across {
                    v += wx * 0.5 * (non_solid(i + di, j - 1) + non_solid(i + di, j));
                }
                f.fw[j as usize * nx + i as usize] = v;
            }
        }
        f.p.clear();
        Ok(())
    }

    /// One FLIP step, ending at most at `t_end` (the next frame boundary).
    pub(crate) fn flip_step(&mut self, t_end: f64) -> crate::Result<()> {
        let st = self.flip.settings.expect("FLIP state of a FLIP simulation");
        self.flip_fit_grid()?;
        self.flip_separate(st);
        self.flip_density_correction(st);
        self.project_all_within(st.wall_margin);
        let pr = &self.params;
        let gmag = (pr.gravity[0].powi(2) + pr.gravity[1].powi(2)).sqrt();
        let vmax = self
            .v
            .iter()
            .map(|v| (v[0] * v[0] + v[1] * v[1]) as f64)
            .fold(0.0, f64::max)
            .sqrt();
        let mut dt = pr.frame_dt / st.min_substeps as f64;
        let vlim = vmax + gmag * dt;
        if vlim > 0.0 {
            dt = dt.min(st.cfl * self.flip.dx / vlim);
        }
        let dt = self.clip_to_frame(dt, t_end);
        let drag = self.drag_blend(dt);
        for ((x, v), a) in self.x.iter().zip(self.v.iter_mut()).zip(self.active.iter_mut()) {
            *a = drag.apply(x, v);
        }
        self.flip_to_grid();
        self.flip_forces(dt);
        self.flip_project(dt, st);
        self.flip_to_particles(dt, st);
        self.project_all_within(st.wall_margin);
        self.time += dt;
        self.steps += 1;
        self.last_dt = dt;
        Ok(())
    }

    /// Particles to faces (mass-weighted bilinear), and the cells marked.
    fn flip_to_grid(&mut self) {
        let m = self.params.mass;
        let f = &mut self.flip;
        let (nx, ny, dx, org) = (f.nx, f.ny, f.dx, f.org);
        for a in [&mut f.u, &mut f.mu] {
            a.clear();
            a.resize((nx + 1) * ny, 0.0);
        }
        for a in [&mut f.w, &mut f.mw] {
            a.clear();
            a.resize(nx * (ny + 1), 0.0);
        }
        f.cell.clear();
        f.cell.extend(f.solid.iter().map(|&s| if s { SOLID } else { AIR }));
        let (ou, ow) = ([org[0], org[1] + 0.5 * dx], [org[0] + 0.5 * dx, org[1]]);
        for (x, v) in self.x.iter().zip(&self.v) {
            let q = [x[0] as f64, x[1] as f64];
            let ci = (((q[0] - org[0]) / dx) as usize).min(nx - 1);
            let cj = (((q[1] - org[1]) / dx) as usize).min(ny - 1);
            let c = cj * nx + ci;
            if f.cell[c] == AIR {
                f.cell[c] = FLUID;
            }
            let (i, j, tx, ty) = stencil(q, ou, dx, nx + 1, ny);
            let row = nx + 1;
            for (k, wt) in [
                (0, (1.0 - tx) * (1.0 - ty)),
                (1, tx * (1.0 - ty)),
                (row, (1.0 - tx) * ty),
                (row + 1, tx * ty),
            ] {
                let at = j * row + i + k;
                f.mu[at] += wt * m;
                f.u[at] += wt * m * v[0] as f64;
            }
            let (i, j, tx, ty) = stencil(q, ow, dx, nx, ny + 1);
            for (k, wt) in [
                (0, (1.0 - tx) * (1.0 - ty)),
                (1, tx * (1.0 - ty)),
                (nx, (1.0 - tx) * ty),
                (nx + 1, tx * ty),
            ] {
                let at = j * nx + i + k;
                f.mw[at] += wt * m;
                f.w[at] += wt * m * v[1] as f64;
            }
        }
        for (u, &mm) in f.u.iter_mut().zip(&f.mu) {
            if mm > 0.0 {
                *u /= mm;
            }
        }
        for (w, &mm) in f.w.iter_mut().zip(&f.mw) {
            if mm > 0.0 {
                *w /= mm;
            }
        }
        f.u0.clone_from(&f.u);
        f.w0.clone_from(&f.w);
    }

    /// Gravity on every face that carries mass; faces of solid cells to rest.
    fn flip_forces(&mut self, dt: f64) {
        let g = self.params.gravity;
        let f = &mut self.flip;
        let (nx, ny) = (f.nx, f.ny);
        for j in 0..ny {
            for i in 0..=nx {
                let at = j * (nx + 1) + i;
                let solid = (i == 0 || f.cell[j * nx + i - 1] == SOLID) || (i == nx || f.cell[j * nx + i] == SOLID);
                if solid {
                    f.u[at] = 0.0;
                } else if f.mu[at] > 0.0 {
                    f.u[at] += g[0] * dt;
                }
            }
        }
        for j in 0..=ny {
            for i in 0..nx {
                let at = j * nx + i;
                let solid = (j == 0 || f.cell[(j - 1) * nx + i] == SOLID) || (j == ny || f.cell[j * nx + i] == SOLID);
                if solid {
                    f.w[at] = 0.0;
                } else if f.mw[at] > 0.0 {
                    f.w[at] += g[1] * dt;
                }
            }
        }
    }

    /// The pressure projection (module header, step 5): assemble, MIC(0)-PCG, apply.
    fn flip_project(&mut self, dt: f64, st: FlipSettings) {
        let rho0 = self.params.rho0;
        let f = &mut self.flip;
        let (nx, dx) = (f.nx, f.dx);
        // Face coefficient ρ0/ρ_f, the unknown `P = p dt / (ρ0 dx)` (m/s). Between two fluid
        // cells ρ_f = ρ0: with the particles' mass there, a denser patch would sink as a
        // heavier fluid and a resting pool would stir itself (measured: 10 % of √(gH) at
        // d = 0.01). At the free surface `ρ_f = m_f / (frac dx²)` (at most ρ0): a partly
        // filled cell weighs what its particles weigh.
        let full = rho0 * dx * dx;
        face_coefficients(f, |m, frac, interior| {
            if interior {
                1.0
            } else if m > 0.0 {
                (full * frac / m).max(1.0)
            } else {
                0.0
            }
        });
        let warm = f.p.len() == f.cell.len();
        let to_p = dt / (rho0 * dx);
        assemble(f);
        for k in 0..f.fluid.len() {
            let c = f.fluid[k] as usize;
            let (i, j) = (c % nx, c / nx);
            let (ul, ur) = (j * (nx + 1) + i, j * (nx + 1) + i + 1);
            let (wd, wu) = (j * nx + i, (j + 1) * nx + i);
            f.b[k] = -(f.u[ur] - f.u[ul] + f.w[wu] - f.w[wd]);
            if warm {
                f.x[k] = f.p[c] * to_p;
            }
        }
        let iters = pcg(f, st.tolerance, st.max_iterations);
        f.last_error = f.solve_error;
        apply_gradient(f);
        f.p.clear();
        f.p.resize(f.cell.len(), 0.0);
        for k in 0..f.fluid.len() {
            f.p[f.fluid[k] as usize] = f.x[k] / to_p;
        }
        f.last_iterations = iters;
        f.total_iterations += iters as u64;
    }

    /// Particle separation before a step's transfer: each pair closer than `r_s = d` is
    /// pushed apart, `δx_i = ½ β d Σ_j (1 − r_ij/r_s)² x̂_ij` (pairwise antisymmetric, so the
    /// centre of mass stays; velocities untouched; nothing acts on a lattice at spacing d).
    /// The grid correction below sees a cell's mass, not how the mass sits in it: without
    /// this, particles gather into clumps within cells (measured on the 10k dam break: 1 %
    /// of the particles above 1.5 ρ0, the densest 2.9 ρ0), which the SPH features and the
    /// surface stages then see as holes and spikes. One sort into the `h/2` cells and one
    /// pass over each particle's cells within `d`.
    fn flip_separate(&mut self, st: FlipSettings) {
        let g = &self.grid;
        self.keys.clear();
        self.keys
            .par_extend(self.x.par_iter().map(|q| g.cell_of(q[0] as f64, q[1] as f64) as u32));
        self.sort_cells();
        let d = (st.separation_radius * self.params.d) as f32;
        let inv_d = 1.0 / d;
        let gain = (0.5 * st.separation * self.params.d) as f32;
        let (x, grid) = (&self.x, &self.grid);
        self.acc.resize(x.len(), [0.0; 2]);
        let parts = self.acc.par_chunks_mut(CHUNK).enumerate();
        team::for_each(parts, 1, |(ci, out)| {
            for (k, o) in out.iter_mut().enumerate() {
                let i = ci * CHUNK + k;
                let xi = x[i];
                let mut s = [0.0f32; 2];
                let rg = grid.ranges_box(xi[0] as f64, xi[1] as f64, d as f64);
                for j in rg.iter() {
                    let xj = x[j as usize];
                    let dx = [xi[0] - xj[0], xi[1] - xj[1]];
                    let r2 = dx[0] * dx[0] + dx[1] * dx[1];
                    if r2 < d * d && r2 > 0.0 {
                        let r = r2.sqrt();
                        let w = (1.0 - r * inv_d) * (1.0 - r * inv_d) / r;
                        s[0] += w * dx[0];
                        s[1] += w * dx[1];
                    }
                }
                *o = [gain * s[0], gain * s[1]];
            }
        });
        let parts = self.x.par_iter_mut().zip(self.acc.par_iter());
        team::for_each(parts, CHUNK, |(x, o)| {
            x[0] += o[0];
            x[1] += o[1];
        });
    }

    /// The density correction before a step's transfer: each cell's particle mass `m_c`
    /// (bilinear at the cell centres) against its share `ρ0 frac_c dx²`, corrected by a
    /// position-only projection, `∇²Q = κ (m_c / (ρ0 frac_c dx²) − 1)`, `x −= dx ∇Q`
    /// (Kugelstadt et al. 2019, "Implicit density projection for volume conserving
    /// liquids"); velocities are untouched. At the free surface (a cell next to an empty
    /// one) only an excess acts, as PBF's unilateral constraint, so a surface is not pulled
    /// together. Without it the particles drift together where the flow converges at the
    /// scale of a cell, which a divergence-free grid velocity cannot see: under a drag the
    /// 1 400-particle pool's densest particle reached 24 ρ0 and its surface fell from 0.28
    /// to 0.12 m in 30 s. With the excess alone the fluid swelled instead (on the 10k dam
    /// break at t = 2–6 s the median SPH density 0.90 ρ0); with the interior's deficit
    /// filled too, 1.01 ρ0.
    fn flip_density_correction(&mut self, st: FlipSettings) {
        let m = self.params.mass;
        let full = self.params.rho0 * self.flip.dx * self.flip.dx;
        let f = &mut self.flip;
        let (nx, ny, dx, org) = (f.nx, f.ny, f.dx, f.org);
        f.cell.clear();
        f.cell.extend(f.solid.iter().map(|&s| if s { SOLID } else { AIR }));
        f.mc.clear();
        f.mc.resize(nx * ny, 0.0);
        let oc = [org[0] + 0.5 * dx, org[1] + 0.5 * dx];
        for x in &self.x {
            let q = [x[0] as f64, x[1] as f64];
            let c = cell_of(q, org, dx, nx, ny);
            if f.cell[c] == AIR {
                f.cell[c] = FLUID;
            }
            let (i, j, tx, ty) = stencil(q, oc, dx, nx, ny);
            for (k, wt) in weights(nx, tx, ty) {
                f.mc[j * nx + i + k] += wt * m;
            }
        }
        face_coefficients(f, |_, _, _| 1.0);
        assemble(f);
        let mut any = false;
        for k in 0..f.fluid.len() {
            let c = f.fluid[k] as usize;
            let nominal = full * f.fc[c];
            let mut excess = if nominal > 0.0 { f.mc[c] / nominal - 1.0 } else { 0.0 };
            if !f.deep[c] {
                excess = excess.max(0.0);
            }
            f.b[k] = st.density_gain * excess;
            any |= excess != 0.0;
        }
        if !any {
            return;
        }
        pcg(f, st.density_tolerance, st.max_iterations);
        f.u.clear();
        f.u.resize((nx + 1) * ny, 0.0);
        f.w.clear();
        f.w.resize(nx * (ny + 1), 0.0);
        apply_gradient(f);
        let (ou, ow) = ([org[0], org[1] + 0.5 * dx], [org[0] + 0.5 * dx, org[1]]);
        for x in self.x.iter_mut() {
            let q = [x[0] as f64, x[1] as f64];
            let (i, j, tx, ty) = stencil(q, ou, dx, nx + 1, ny);
            let sx: f64 = weights(nx + 1, tx, ty)
                .map(|(k, wt)| wt * f.u[j * (nx + 1) + i + k])
                .sum();
            let (i, j, tx, ty) = stencil(q, ow, dx, nx, ny + 1);
            let sy: f64 = weights(nx, tx, ty).map(|(k, wt)| wt * f.w[j * nx + i + k]).sum();
            x[0] += (sx * dx) as f32;
            x[1] += (sy * dx) as f32;
        }
    }

    /// Grid to particles (FLIP/PIC blend) and the move.
    fn flip_to_particles(&mut self, dt: f64, st: FlipSettings) {
        let f = &self.flip;
        let (nx, ny, dx, org) = (f.nx, f.ny, f.dx, f.org);
        let (ou, ow) = ([org[0], org[1] + 0.5 * dx], [org[0] + 0.5 * dx, org[1]]);
        let alpha = st.flip_ratio;
        let interp = |a: &[f64], b: &[f64], row: usize, (i, j, tx, ty): (usize, usize, f64, f64)| {
            let mut s = [0.0, 0.0];
            for (k, wt) in [
                (0, (1.0 - tx) * (1.0 - ty)),
                (1, tx * (1.0 - ty)),
                (row, (1.0 - tx) * ty),
                (row + 1, tx * ty),
            ] {
                s[0] += wt * a[j * row + i + k];
                s[1] += wt * b[j * row + i + k];
            }
            s
        };
        for (x, v) in self.x.iter_mut().zip(self.v.iter_mut()) {
            let q = [x[0] as f64, x[1] as f64];
            let [un, uo] = interp(&f.u, &f.u0, nx + 1, stencil(q, ou, dx, nx + 1, ny));
            let [wn, wo] = interp(&f.w, &f.w0, nx, stencil(q, ow, dx, nx, ny + 1));
            let vx = alpha * (v[0] as f64 + un - uo) + (1.0 - alpha) * un;
            let vy = alpha * (v[1] as f64 + wn - wo) + (1.0 - alpha) * wn;
            *v = [vx as f32, vy as f32];
            x[0] += (vx * dt) as f32;
            x[1] += (vy * dt) as f32;
        }
    }
    /// The state at the end of a frame or single step: the SPH pass (sort, summation
    /// density, neighbor counts) at the current positions, then each particle's pressure
    /// from the last projection, bilinear over the cell centres (empty cells 0; a solid cell
    /// takes the value of the particle's own cell, so a particle by a wall reads no drop).
    pub(crate) fn flip_finish(&mut self) {
        self.sort_and_neighbors();
        let f = &self.flip;
        let (nx, ny, dx, org) = (f.nx, f.ny, f.dx, f.org);
        if nx == 0 || f.p.len() != nx * ny || f.cell.len() != nx * ny {
            self.p.iter_mut().for_each(|p| *p = 0.0);
            return;
        }
        let oc = [org[0] + 0.5 * dx, org[1] + 0.5 * dx];
        for (x, p) in self.x.iter().zip(self.p.iter_mut()) {
            let q = [x[0] as f64, x[1] as f64];
            let ci = (((q[0] - org[0]) / dx).max(0.0) as usize).min(nx - 1);
            let cj = (((q[1] - org[1]) / dx).max(0.0) as usize).min(ny - 1);
            let own = f.p[cj * nx + ci];
            let (i, j, tx, ty) = stencil(q, oc, dx, nx, ny);
            let mut pp = 0.0;
            for (k, wt) in [
                (0, (1.0 - tx) * (1.0 - ty)),
                (1, tx * (1.0 - ty)),
                (nx, (1.0 - tx) * ty),
                (nx + 1, tx * ty),
            ] {
                let c = j * nx + i + k;
                pp += wt
                    * match f.cell[c] {
                        SOLID => own,
                        FLUID => f.p[c],
                        _ => 0.0,
                    };
            }
            *p = pp.max(0.0) as f32;
        }
    }
}

/// The cell holding `q` (clamped into the grid).
#[inline(always)]
fn cell_of(q: [f64; 2], org: [f64; 2], dx: f64, nx: usize, ny: usize) -> usize {
    let ci = (((q[0] - org[0]) / dx).max(0.0) as usize).min(nx - 1);
    let cj = (((q[1] - org[1]) / dx).max(0.0) as usize).min(ny - 1);
    cj * nx + ci
}

/// The four bilinear weights of a stencil, as offsets from its lower-left node in a grid
/// of rows `row` long.
#[inline(always)]
fn weights(row: usize, tx: f64, ty: f64) -> impl Iterator<Item = (usize, f64)> {
    [
        (0, (1.0 - tx) * (1.0 - ty)),
        (1, tx * (1.0 - ty)),
        (row, (1.0 - tx) * ty),
        (row + 1, tx * ty),
    ]
    .into_iter()
}

/// A fluid cell none of whose eight neighbors is empty (not at the free surface).
fn deep(cell: &[u8], nx: usize, ny: usize, c: usize) -> bool {
    let (i, j) = ((c % nx) as isize, (c / nx) as isize);
    cell[c] == FLUID
        && (-1..=1).all(|dj| {
            (-1..=1).all(|di| {
                let (a, b) = (i + di, j + dj);
                a < 0 || b < 0 || a >= nx as isize || b >= ny as isize || cell[b as usize * nx + a as usize] != AIR
            })
        })
}

/// Each face's operator coefficient `coef(m_f, frac_f, interior)`, for the faces between a
/// fluid cell and a non-solid one; 0 elsewhere (solid or wholly empty). `interior`: both
/// cells are fluid and neither touches an empty cell (of its eight neighbors).
fn face_coefficients(f: &mut FlipState, coef: impl Fn(f64, f64, bool) -> f64) {
    let (nx, ny) = (f.nx, f.ny);
    f.cu.clear();
    f.cu.resize((nx + 1) * ny, 0.0);
    f.cw.clear();
    f.cw.resize(nx * (ny + 1), 0.0);
    f.deep.clear();
    f.deep.extend((0..nx * ny).map(|c| deep(&f.cell, nx, ny, c)));
    let (cell, deep) = (&f.cell, &f.deep);
    let deep = |c: usize| deep[c];
    let active = |a: u8, b: u8| a != SOLID && b != SOLID && (a == FLUID || b == FLUID);
    for j in 0..ny {
        for i in 1..nx {
            let (ca, cb) = (j * nx + i - 1, j * nx + i);
            if active(cell[ca], cell[cb]) {
                let at = j * (nx + 1) + i;
                f.cu[at] = coef(f.mu.get(at).copied().unwrap_or(0.0), f.fu[at], deep(ca) && deep(cb));
            }
        }
    }
    for j in 1..ny {
        for i in 0..nx {
            let (ca, cb) = ((j - 1) * nx + i, j * nx + i);
            if active(cell[ca], cell[cb]) {
                let at = j * nx + i;
                f.cw[at] = coef(f.mw.get(at).copied().unwrap_or(0.0), f.fw[at], deep(ca) && deep(cb));
            }
        }
    }
}

/// The operator of the fluid cells from the face coefficients: each cell's neighbors (left,
/// lower, right, upper; `n` where none is fluid) and row (diagonal, then the four
/// couplings), its MIC(0) factor (Bridson 2015, fig. 5.7: τ = 0.97, σ = 0.25, in row-major
/// cell order), and `b`, `x` zeroed (with the trailing zero of [`pcg`]).
fn assemble(f: &mut FlipState) {
    let (nx, ny) = (f.nx, f.ny);
    f.idx.clear();
    f.idx.resize(nx * ny, u32::MAX);
    f.fluid.clear();
    for c in 0..nx * ny {
        if f.cell[c] == FLUID {
            f.idx[c] = f.fluid.len() as u32;
            f.fluid.push(c as u32);
        }
    }
    let n = f.fluid.len();
    let none = n as u32;
    f.nb.clear();
    f.coef.clear();
    for k in 0..n {
        let c = f.fluid[k] as usize;
        let (i, j) = (c % nx, c / nx);
        let (ul, ur) = (j * (nx + 1) + i, j * (nx + 1) + i + 1);
        let (wd, wu) = (j * nx + i, (j + 1) * nx + i);
        let at = |ok: bool, cc: usize| if ok { f.idx[cc].min(none) } else { none };
        let nb = [
            at(i > 0, c.wrapping_sub(1)),
            at(j > 0, c.wrapping_sub(nx)),
            at(i + 1 < nx, c + 1),
            at(j + 1 < ny, c + nx),
        ];
        // A face to a non-solid neighbor enters the diagonal (its coefficient is 0 when
        // solid); to a fluid one, the off-diagonal too.
        let cf = [f.cu[ul], f.cw[wd], f.cu[ur], f.cw[wu]];
        let mut row = [cf.iter().sum(), 0.0, 0.0, 0.0, 0.0];
        for e in 0..4 {
            if nb[e] != none {
                row[e + 1] = -cf[e];
            }
        }
        f.nb.push(nb);
        f.coef.push(row);
    }
    for a in [&mut f.pre, &mut f.b, &mut f.x] {
        a.clear();
        a.resize(n + 1, 0.0);
    }
    f.low.clear();
    f.low.resize(n, [0.0; 2]);
    f.up.clear();
    f.up.resize(n, [0.0; 2]);
    let (tau, sigma) = (0.97, 0.25);
    for k in 0..n {
        let [l, d, _, _] = f.nb[k];
        let diag = f.coef[k][0];
        let mut e = diag;
        // The left neighbor's coupling to this cell is its right one (index 3), the lower
        // one's its upper one (index 4); each also couples up / right (fill-in, τ).
        if l != none {
            let (a, p) = (f.coef[l as usize][3], f.pre[l as usize]);
            e -= (a * p) * (a * p) + tau * a * f.coef[l as usize][4] * p * p;
        }
        if d != none {
            let (a, p) = (f.coef[d as usize][4], f.pre[d as usize]);
            e -= (a * p) * (a * p) + tau * a * f.coef[d as usize][3] * p * p;
        }
        if e < sigma * diag {
            e = diag;
        }
        f.pre[k] = if e > 0.0 { 1.0 / e.sqrt() } else { 0.0 };
        f.low[k] = [
            if l != none {
                f.coef[l as usize][3] * f.pre[l as usize]
            } else {
                0.0
            },
            if d != none {
                f.coef[d as usize][4] * f.pre[d as usize]
            } else {
                0.0
            },
        ];
    }
    for k in 0..n {
        f.up[k] = [f.coef[k][3] * f.pre[k], f.coef[k][4] * f.pre[k]];
    }
}

/// `u_f −= c_f (x_j − x_i)` on every active face (`x` = 0 outside the fluid cells).
fn apply_gradient(f: &mut FlipState) {
    let (nx, ny) = (f.nx, f.ny);
    let val = |f: &FlipState, c: usize| match f.idx[c] {
        u32::MAX => 0.0,
        k => f.x[k as usize],
    };
    for j in 0..ny {
        for i in 1..nx {
            let at = j * (nx + 1) + i;
            if f.cu[at] != 0.0 {
                let d = val(f, j * nx + i) - val(f, j * nx + i - 1);
                f.u[at] -= f.cu[at] * d;
            }
        }
    }
    for j in 1..ny {
        for i in 0..nx {
            let at = j * nx + i;
            if f.cw[at] != 0.0 {
                let d = val(f, j * nx + i) - val(f, (j - 1) * nx + i);
                f.w[at] -= f.cw[at] * d;
            }
        }
    }
}

/// MIC(0)-preconditioned conjugate gradients on the assembled system, from the warm start in
/// `f.x`; returns the iterations. Vectors carry one trailing zero, the value of the missing
/// neighbor `n` in `f.nb`.
fn pcg(f: &mut FlipState, tolerance: f64, max_iterations: u32) -> u32 {
    let n = f.fluid.len();
    if n == 0 {
        f.solve_error = 0.0;
        return 0;
    }
    for a in [&mut f.r, &mut f.z, &mut f.s, &mut f.q] {
        a.clear();
        a.resize(n + 1, 0.0);
    }
    let bnorm = f.b[..n].iter().fold(0.0f64, |a, &v| a.max(v.abs()));
    // r = b − A x
    apply(f, true);
    for k in 0..n {
        f.r[k] = f.b[k] - f.q[k];
    }
    let tol = tolerance * bnorm;
    let mut rnorm = f.r[..n].iter().fold(0.0f64, |a, &v| a.max(v.abs()));
    if bnorm == 0.0 || rnorm <= tol {
        f.solve_error = if bnorm > 0.0 { rnorm / bnorm } else { 0.0 };
        return 0;
    }
    precondition(f);
    f.s.clone_from(&f.z);
    let mut sigma: f64 = f.z[..n].iter().zip(&f.r).map(|(a, b)| a * b).sum();
    let mut it = 0;
    while it < max_iterations {
        it += 1;
        apply(f, false);
        let sq: f64 = f.s[..n].iter().zip(&f.q).map(|(a, b)| a * b).sum();
        if sq == 0.0 {
            break;
        }
        let alpha = sigma / sq;
        rnorm = 0.0;
        for k in 0..n {
            f.x[k] += alpha * f.s[k];
            f.r[k] -= alpha * f.q[k];
            rnorm = rnorm.max(f.r[k].abs());
        }
        if rnorm <= tol {
            break;
        }
        precondition(f);
        let sigma_new: f64 = f.z[..n].iter().zip(&f.r).map(|(a, b)| a * b).sum();
        let beta = sigma_new / sigma;
        sigma = sigma_new;
        for k in 0..n {
            f.s[k] = f.z[k] + beta * f.s[k];
        }
    }
    f.solve_error = rnorm / bnorm;
    it
}

/// `q = A v` with `v = x` (`of_x`) or the search direction `s`.
fn apply(f: &mut FlipState, of_x: bool) {
    let v = if of_x { &f.x } else { &f.s };
    for (k, (nb, c)) in f.nb.iter().zip(&f.coef).enumerate() {
        let [l, d, r, u] = nb.map(|i| v[i as usize]);
        f.q[k] = c[0] * v[k] + c[1] * l + c[2] * d + c[3] * r + c[4] * u;
    }
}

/// `z = M⁻¹ r` with the MIC(0) factor `L = (E + F) E⁻¹`: forward then backward substitution.
fn precondition(f: &mut FlipState) {
    // Forward: L y = r (y in z), through the left and lower neighbors.
    for k in 0..f.nb.len() {
        let [l, d, _, _] = f.nb[k];
        let t = f.r[k] - f.low[k][0] * f.z[l as usize] - f.low[k][1] * f.z[d as usize];
        f.z[k] = t * f.pre[k];
    }
    // Backward: Lᵀ z = y, through the right and upper ones.
    for k in (0..f.nb.len()).rev() {
        let [_, _, r, u] = f.nb[k];
        let t = f.z[k] - f.up[k][0] * f.z[r as usize] - f.up[k][1] * f.z[u as usize];
        f.z[k] = t * f.pre[k];
    }
}
