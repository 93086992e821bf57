//! Position-based fluids (Macklin & Müller 2013), the large-step solver of
//! `physics.solver = "pbf"` (design.md, "The PBF solver"). Units: positions m, velocities
//! m/s, time s, density kg/m² (2D), pressure kg/s² (2D: force per unit length, the unit of
//! WCSPH's `p = k(ρ − ρ0)`).
//!
//! One call of `Simulation::pbf_step` is one substep:
//! 1. the time step from the velocity CFL, `dt = min(frame_dt / MIN_SUBSTEPS,
//!    CFL · h / (v_max + |g| dt))`, clipped so frames land exactly on multiples of `frame_dt`
//!    (no sound speed: the constraint solve replaces the stiff equation of state);
//! 2. the mouse drag blends velocities (as in WCSPH), gravity is added, positions predicted
//!    `x* = x + v dt`;
//! 3. one sort at `x*` into cell order and one setup pass: each particle's candidate slots
//!    (the rows of its 5 × 5 cells at `x*`) and its boundary-sample list (`r < h`). Every
//!    fluid sum of the substep (the iterations', XSPH's) scans those candidates, contiguous
//!    slots four at a time in SIMD registers (the kernel is zero past `h`, so the extra
//!    candidates add nothing; measured 14 % less time per frame at 1.4k particles than
//!    loops over `r < h` lists). WCSPH's densities pass (fluid lists, equation of state) is
//!    not run;
//! 4. Jacobi iterations of the density constraint `C_i = ρ_i/ρ0 − 1`, unilateral (only
//!    `C_i > 0` acts: a free surface is not pulled together, so no tensile clumping and no
//!    `s_corr` term is needed): `λ_i = −C_i / (Σ_k |∇_k C_i|² + ε)` and
//!    `Δx_i = Σ_j (m/ρ0)(λ_i + λ_j) ∇W_ij + Σ_b (ψ_b/ρ0) λ_i ∇W_ib`, the boundary samples of
//!    `boundary` (Akinci et al. 2012) entering the density as `ψ_b W_ib` and the constraint
//!    gradient as fixed particles (so walls and obstacles do not leak). Each correction is
//!    scaled by `step_scale` and, after `chebyshev_delay` plain ones, accelerated by the
//!    Chebyshev semi-iterative method (Wang 2015): about half the iterations of plain Jacobi
//!    at the same tolerance, and a calmer resting pool (design.md). Iterations run until
//!    the mean compression `mean_i max(C_i, 0)` is at most `TOLERANCE` (at least
//!    `MIN_ITERATIONS`, at most `MAX_ITERATIONS`); the stopping density pass is also the
//!    step's density;
//! 5. velocity from the positions, `v = (x − x_old)/dt` (computed as `v* + (x − x*)/dt`),
//!    XSPH viscosity `v_i += c Σ_j (2m/(ρ_i + ρ_j)) (v_j − v_i) W_ij` (whose loop also
//!    counts the state's neighbors within `h`, at the positions the iterations left), and the
//!    safety projection out of walls and obstacles of `sph`.
//!
//! The state fields keep the WCSPH meaning. `ρ` is the SPH summation density at the end of
//! the iterations (same kernel, normalisation and boundary share as WCSPH). `p` is the
//! pressure that the constraint applied, `p_i = −ρ0 Σ_iterations λ_i / dt²` (≥ 0): the
//! position correction `(m/ρ0)(λ_i + λ_j)∇W` is the symmetric SPH pressure acceleration
//! `−m(p_i/ρ_i² + p_j/ρ_j²)∇W` times `dt²` with `p = −ρ0 λ / dt²`, so at rest `p` is the
//! hydrostatic `ρ0 g z` (`tests/pbf.rs`). The WCSPH equation of state `k(ρ − ρ0)` would not
//! be: the iterations leave the fluid a different (smaller, tolerance-set) compression than
//! the equation of state with the scene's k, so `k(ρ − ρ0)` would mis-state the pressure by
//! that ratio.
//!
//! Every per-particle value is a sum over the particle's neighbor list in a fixed order, and
//! every reduction is either a max or a sum of per-chunk partial sums taken in chunk order
//! over fixed chunks, so results are bit-identical for any number of threads.

use crate::kernels::Kernels;
use crate::neighbors::NeighborRanges;
use crate::scene::Params;
use crate::sph::{scan_weighted, Kick, Simulation, WendlandForm, CHUNK, FLUID_REACH};
use crate::team;
use rayon::prelude::*;
use wide::{f32x4, CmpGt, CmpLt};

/// The fixed settings of the PBF solver (recorded in run files as `solver_settings`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PbfSettings {
    /// Velocity CFL number: `dt ≤ cfl · h / v_max`.
    pub cfl: f64,
    /// At least this many substeps per displayed frame (`dt ≤ frame_dt / min_substeps`).
    pub min_substeps: u32,
    /// Constraint iterations per substep, at least and at most.
    pub min_iterations: u32,
    pub max_iterations: u32,
    /// Stop iterating once the mean compression `mean max(ρ/ρ0 − 1, 0)` is at most this.
    pub tolerance: f64,
    /// Constraint-force mixing `ε` as a fraction of `Σ|∇C|²` of a full-lattice particle.
    pub relaxation: f64,
    /// XSPH viscosity coefficient `c` (dimensionless).
    pub xsph: f64,
    /// Chebyshev acceleration of the Jacobi iterations (Wang 2015): the estimated spectral
    /// radius `ρ` of one (scaled) Jacobi iteration; 0 turns it off.
    pub chebyshev_rho: f64,
    /// Plain Jacobi iterations before the acceleration starts.
    pub chebyshev_delay: u32,
    /// Each Jacobi correction is scaled by this (under-relaxation `γ`, which keeps the
    /// accelerated iteration stable).
    pub step_scale: f64,
}

impl Default for PbfSettings {
    fn default() -> Self {
        SETTINGS
    }
}

/// The settings every PBF simulation uses. Chosen on the resting pool of `tests/pbf.rs`
/// (0.3 m deep, d = 0.02 and 0.01), measured: a looser tolerance (0.3 %, 1 %) lets the
/// iteration count vary from substep to substep and the pool jitters (mean speed 0.7 % and
/// 3.8 % of `√(gH)` at d = 0.02); more substeps per frame (4, 6) cost more neighbor searches
/// and did not cut the iterations in proportion; XSPH 0.02 → 0.05 took the d = 0.02 pool
/// from 0.26 % to 0.18 %, 0.1 made it no calmer. The dam-break front hardly moves with any
/// of them (within 0.5 %). A CFL of 0.8 halves the substeps of a splashing frame and doubles
/// the iterations of each: no faster (design.md, "The PBF solver"). The Chebyshev
/// acceleration (session 15) was chosen on the same pool at d = 0.02, 0.018, 0.015, 0.012,
/// 0.01 and 0.0075 and the dam break at d = 0.0075: ρ = 0.97 with `step_scale` 0.7 took
/// 9 / 11 / 15.5 / 26 iterations per substep where plain Jacobi took 26 / 32 / 45 / 50 (the
/// cap), pools as calm (0.08–0.19 % of `√(gH)`) and dp/dz 0.97–1.03 ρ0 g; ρ ≥ 0.93 unscaled,
/// or a delay of 1, blew up; `step_scale` 0.6 was calmer still but its pressure gradient
/// drifted to 0.92 and 1.15 ρ0 g at d = 0.02 and 0.018 (the multipliers of a short,
/// accelerated solve are a poorer pressure estimate); ρ = 0.98–0.99 at 0.5–0.6 left the
/// d = 0.02 pool at 2.5–5 % of `√(gH)`.
pub const SETTINGS: PbfSettings = PbfSettings {
    cfl: 0.4,
    min_substeps: 2,
    min_iterations: 2,
    max_iterations: 50,
    tolerance: 1e-3,
    relaxation: 0.01,
    xsph: 0.05,
    chebyshev_rho: 0.97,
    chebyshev_delay: 2,
    step_scale: 0.7,
};

/// The over-relaxation weights of the Chebyshev semi-iterative method (Wang 2015, "A
/// Chebyshev semi-iterative approach for accelerating projective and position-based
/// dynamics"): `ω = 1` for the first `delay` corrections, then `2/(2 − ρ²)`, then
/// `4/(4 − ρ² ω_prev)`, tending to `2/(1 + √(1 − ρ²))`.
struct Chebyshev {
    rho2: f64,
    delay: u32,
    omega: f64,
}

impl Chebyshev {
    fn new(st: &PbfSettings) -> Chebyshev {
        Chebyshev {
            rho2: st.chebyshev_rho * st.chebyshev_rho,
            // At least one plain correction: the first accelerated one needs the iterate
            // before it, which the first correction of a substep writes.
            delay: st.chebyshev_delay.max(1),
            omega: 1.0,
        }
    }

    /// The weight of correction number `k` (from 0) of a substep.
    fn next(&mut self, k: u32) -> f32 {
        self.omega = if self.rho2 == 0.0 || k < self.delay {
            1.0
        } else if k == self.delay {
            2.0 / (2.0 - self.rho2)
        } else {
            4.0 / (4.0 - self.rho2 * self.omega)
        };
        self.omega as f32
    }
}

/// PBF scratch (cell order, like the state) and statistics of the last substep.
#[derive(Default, Clone)]
pub(crate) struct PbfState {
    /// Predicted positions `x*` after the sort, m.
    xs: Vec<[f32; 2]>,
    /// Per particle, the slot ranges of the cell rows around it at `x*` (the candidates of
    /// the iterations' passes).
    ranges: Vec<NeighborRanges>,
    /// The current positions as columns (x and y), for the SIMD candidate loops.
    px: Vec<f32>,
    py: Vec<f32>,
    /// The columns the position correction writes (swapped with `px`, `py`).
    px2: Vec<f32>,
    py2: Vec<f32>,
    /// Velocities and densities as columns, for XSPH's candidate loop.
    vx: Vec<f32>,
    vy: Vec<f32>,
    rc: Vec<f32>,
    /// `λ_i` of the current iteration and `Σ λ_i` over the substep's iterations.
    lambda: Vec<f32>,
    lam_sum: Vec<f32>,
    /// Chebyshev: the positions and `Σ λ` of the iterate before the current one.
    x_prev: Vec<[f32; 2]>,
    lam_prev: Vec<f32>,
    /// `ε`, 1/m² (as `Σ|∇C|²`).
    eps: f32,
    settings: PbfSettings,
    /// Iterations of the last substep and in all.
    pub(crate) last_iterations: u32,
    pub(crate) total_iterations: u64,
    /// Mean compression after the last substep's iterations.
    pub(crate) last_error: f64,
}

impl PbfState {
    pub(crate) fn new(n: usize, pr: &Params, kern: &Kernels, norm: f32) -> PbfState {
        let st = SETTINGS;
        PbfState {
            settings: st,
            xs: vec![[0.0; 2]; n],
            ranges: Vec::with_capacity(n),
            px: vec![0.0; n + LANES],
            py: vec![0.0; n + LANES],
            px2: vec![0.0; n + LANES],
            py2: vec![0.0; n + LANES],
            vx: vec![0.0; n + LANES],
            vy: vec![0.0; n + LANES],
            rc: vec![0.0; n + LANES],
            lambda: vec![0.0; n + LANES],
            lam_sum: vec![0.0; n],
            x_prev: vec![[0.0; 2]; n],
            lam_prev: vec![0.0; n],
            eps: (st.relaxation * lattice_grad2(pr, kern, norm)) as f32,
            last_iterations: 0,
            total_iterations: 0,
            last_error: 0.0,
        }
    }
}

/// `Σ_j |∇_j C_i|²` of a particle inside the square lattice of spacing d (its own gradient
/// is zero there by symmetry): the scale of the constraint's denominator.
fn lattice_grad2(pr: &Params, kern: &Kernels, norm: f32) -> f64 {
    let d = pr.d;
    let n = (pr.h / d).ceil() as i32 + 1;
    let c = (pr.mass / pr.rho0) * (kern.wendland_grad_coef() * norm) as f64;
    let mut s = 0.0;
    for j in -n..=n {
        for i in -n..=n {
            let r = ((i * i + j * j) as f64).sqrt() * d;
            let q = (1.0 - r / pr.h).max(0.0);
            let g = c * q * q * q * r;
            s += g * g;
        }
    }
    s
}

/// `(1 − q)₊` and the Wendland shape `(1 − q)₊⁴(1 + 4q)` at distance `r`. Pairs of the
/// lists may have moved past `h` during the iterations, hence the clamp.
#[inline(always)]
fn wendland(r: f32, inv_h: f32) -> (f32, f32) {
    let q = r * inv_h;
    let t = (1.0 - q).max(0.0);
    let t2 = t * t;
    (t, t2 * t2 * (1.0 + 4.0 * q))
}

impl Simulation {
    /// Iterations of the last PBF substep (0 under WCSPH).
    pub fn pbf_last_iterations(&self) -> u32 {
        self.pbf.last_iterations
    }

    /// Constraint iterations of all PBF substeps so far (0 under WCSPH).
    pub fn pbf_total_iterations(&self) -> u64 {
        self.pbf.total_iterations
    }

    /// Mean compression `mean max(ρ/ρ0 − 1, 0)` left by the last PBF substep.
    pub fn pbf_last_error(&self) -> f64 {
        self.pbf.last_error
    }

    /// One PBF substep, ending at most at `t_end` (the next frame boundary).
    pub(crate) fn pbf_step(&mut self, t_end: f64) -> crate::Result<()> {
        let pr = &self.params;
        let st = self.pbf.settings;
        let gmag = (pr.gravity[0].powi(2) + pr.gravity[1].powi(2)).sqrt();
        let chunk_max = |c: &[[f32; 2]]| c.iter().map(|v| (v[0] * v[0] + v[1] * v[1]) as f64).fold(0.0, f64::max);
        let vmax = team::map_collect(self.v.par_chunks(CHUNK), 1, chunk_max)
            .into_iter()
            .fold(0.0, f64::max)
            .sqrt();
        let mut dt = pr.frame_dt / st.min_substeps as f64;
        // The speed the step may reach: what the particles have plus what gravity adds.
        let vlim = vmax + gmag * dt;
        if vlim > 0.0 {
            dt = dt.min(st.cfl * pr.h / vlim);
        }
        let dt = self.clip_to_frame(dt, t_end);
        // Drag, gravity and the prediction, and the cells of `x*` for the sort: one pass.
        self.advance(dt, Kick::Gravity);
        // One neighbor search per substep, at the predicted positions: the cell order, the
        // candidates of each particle and its boundary-sample list (the WCSPH densities pass,
        // whose fluid lists and equation of state PBF does not use, is skipped).
        self.sort_cells();
        self.pbf_setup();
        let mut iters = 0u32;
        let mut chebyshev = Chebyshev::new(&st);
        let err = loop {
            let err = self.pbf_lambda();
            if iters >= st.max_iterations || (iters >= st.min_iterations && err <= st.tolerance) {
                break err;
            }
            let omega = chebyshev.next(iters);
            self.pbf_correct(omega, st.step_scale as f32);
            iters += 1;
        };
        self.pbf.last_iterations = iters;
        self.pbf.total_iterations += iters as u64;
        self.pbf.last_error = err;
        // v = (x − x_old)/dt = v* + (x − x*)/dt, and the pressure the constraint applied
        // (see the module header), clamped like WCSPH's: one pass.
        let inv_dt = 1.0 / dt as f32;
        let p_scale = -(self.params.rho0 / (dt * dt)) as f32;
        let pbf = &mut self.pbf;
        let parts = self
            .v
            .par_iter_mut()
            .zip(self.p.par_iter_mut())
            .zip(self.x.par_iter().zip(pbf.xs.par_iter()))
            .zip(pbf.lam_sum.par_iter().zip(self.rho.par_iter()))
            .zip(
                pbf.vx
                    .par_iter_mut()
                    .zip(pbf.vy.par_iter_mut())
                    .zip(pbf.rc.par_iter_mut()),
            );
        team::for_each(parts, CHUNK, |((((v, p), (x, xs)), (&l, &r)), ((vx, vy), rc))| {
            v[0] += (x[0] - xs[0]) * inv_dt;
            v[1] += (x[1] - xs[1]) * inv_dt;
            *p = (p_scale * l).max(0.0);
            (*vx, *vy, *rc) = (v[0], v[1], r);
        });
        self.pbf_xsph();
        self.project_all();
        self.time += dt;
        self.steps += 1;
        self.last_dt = dt;
        Ok(())
    }

    /// Density, constraint and `λ` of every particle at the current positions (fixed
    /// neighbor lists); returns the mean compression `mean max(ρ/ρ0 − 1, 0)`.
    fn pbf_lambda(&mut self) -> f64 {
        let kern = self.kernels;
        let w_coef = kern.wendland_coef() * self.kernel_norm;
        let m = self.params.mass as f32;
        let rho0 = self.params.rho0 as f32;
        let inv_rho0 = 1.0 / rho0;
        let m_w = m * w_coef;
        let inv_h = kern.inv_h();
        let c_grad = kern.wendland_grad_coef() * self.kernel_norm;
        // ∇_j C_i = −(m/ρ0) ∇W_ij: the factor of (x_i − x_j) is cg·(1 − q)³.
        let cg = m * inv_rho0 * c_grad;
        let cgb = inv_rho0 * c_grad;
        let eps = self.pbf.eps;
        let (x, bnd, chunks, ranges) = (&self.x, &self.boundary, &self.fl_chunks, &self.pbf.ranges);
        let (px, py) = (&self.pbf.px, &self.pbf.py);
        let passes = self
            .rho
            .par_chunks_mut(CHUNK)
            .zip(self.pbf.lambda.par_chunks_mut(CHUNK))
            .zip(chunks.par_iter())
            .enumerate();
        let parts: Vec<f64> = team::map_collect(passes, 1, |(ci, ((rho, lam), lists))| {
            let mut err = 0.0f64;
            for k in 0..rho.len() {
                let i = ci * CHUNK + k;
                let xi = x[i];
                let (w, mut gi, g2) = lambda_sums(px, py, &ranges[i], xi, inv_h, cg);
                let mut wb = 0.0f32;
                for &b in &lists.bnd[lists.bstart[k] as usize..lists.bstart[k + 1] as usize] {
                    let b = b as usize;
                    let xb = bnd.x[b];
                    let dx = [xi[0] - xb[0], xi[1] - xb[1]];
                    let r = (dx[0] * dx[0] + dx[1] * dx[1]).sqrt();
                    let (t, s) = wendland(r, inv_h);
                    wb += bnd.psi[b] * s;
                    let f = cgb * bnd.psi[b] * t * t * t;
                    gi[0] += f * dx[0];
                    gi[1] += f * dx[1];
                }
                let dens = m_w * w + w_coef * wb;
                rho[k] = dens;
                let c = dens * inv_rho0 - 1.0;
                lam[k] = if c > 0.0 {
                    err += c as f64;
                    -c / (gi[0] * gi[0] + gi[1] * gi[1] + g2 + eps)
                } else {
                    0.0
                };
            }
            err
        });
        // Chunk order, whatever the thread count.
        parts.iter().sum::<f64>() / self.x.len().max(1) as f64
    }

    /// After the sort, in one pass: `x*` kept, the cell rows around each particle at `x*`
    /// (the iterations' candidates), its boundary samples within `h` (the lists of the
    /// boundary sums), the positions as columns and `Σ λ` zeroed.
    fn pbf_setup(&mut self) {
        let (grid, bnd) = (&self.grid, &self.boundary);
        let (h2, inv_h) = (self.kernels.h2, self.kernels.inv_h());
        let n = self.x.len();
        let far = NeighborRanges {
            ranges: [(0, 0); 5],
            len: 0,
        };
        self.pbf.ranges.resize(n, far);
        let (x, pbf) = (&self.x, &mut self.pbf);
        let passes = self
            .fl_chunks
            .par_iter_mut()
            .zip(pbf.xs.par_chunks_mut(CHUNK))
            .zip(pbf.ranges.par_chunks_mut(CHUNK))
            .zip(pbf.px.par_chunks_mut(CHUNK).zip(pbf.py.par_chunks_mut(CHUNK)))
            .zip(pbf.lam_sum.par_chunks_mut(CHUNK))
            .enumerate();
        team::for_each(passes, 1, |(ci, ((((lists, xs), rg), (a, b)), l))| {
            // The fluid lists are WCSPH's; none are built here, so none linger.
            lists.fstart.clear();
            lists.fluid.clear();
            lists.bstart.clear();
            lists.bnd.clear();
            for k in 0..xs.len() {
                let q = x[ci * CHUNK + k];
                xs[k] = q;
                rg[k] = grid.ranges_within(q[0] as f64, q[1] as f64, FLUID_REACH);
                (a[k], b[k]) = (q[0], q[1]);
                l[k] = 0.0;
                lists.bstart.push(lists.bnd.len() as u32);
                if !bnd.is_empty() {
                    let rb = bnd.grid.neighbor_ranges(q[0] as f64, q[1] as f64);
                    scan_weighted::<WendlandForm>(&mut lists.bnd, &bnd.x, &bnd.psi, &rb, q, h2, inv_h);
                }
            }
            lists.bstart.push(lists.bnd.len() as u32);
        });
    }

    /// One Jacobi position correction from the current `λ` (all particles at once), scaled
    /// by `gamma`, into the positions and their columns; with `omega ≠ 1` the Chebyshev
    /// step `x ← ω (x_jacobi − x_prev) + x_prev` from the iterate before the current one.
    /// `Σ λ` follows the same recurrence, so the pressure stays the one the positions felt
    /// (`x − x*` is `Σ λ` through the constraint gradients, to first order).
    fn pbf_correct(&mut self, omega: f32, gamma: f32) {
        let kern = self.kernels;
        let m = self.params.mass as f32;
        let inv_rho0 = 1.0 / self.params.rho0 as f32;
        let inv_h = kern.inv_h();
        let c_grad = kern.wendland_grad_coef() * self.kernel_norm;
        let cg = m * inv_rho0 * c_grad;
        let cgb = inv_rho0 * c_grad;
        let (x, bnd, chunks, lam) = (&self.x, &self.boundary, &self.fl_chunks, &self.pbf.lambda);
        let (ranges, px, py) = (&self.pbf.ranges, &self.pbf.px, &self.pbf.py);
        let passes = self
            .tmp2
            .par_chunks_mut(CHUNK)
            .zip(self.pbf.lam_sum.par_chunks_mut(CHUNK))
            .zip(self.pbf.px2.par_chunks_mut(CHUNK))
            .zip(self.pbf.py2.par_chunks_mut(CHUNK))
            .zip(
                self.pbf
                    .x_prev
                    .par_chunks_mut(CHUNK)
                    .zip(self.pbf.lam_prev.par_chunks_mut(CHUNK)),
            )
            .zip(chunks.par_iter())
            .enumerate();
        team::for_each(passes, 1, |(ci, (((((out, lsum), ox), oy), (xp, lp)), lists))| {
            for k in 0..out.len() {
                let i = ci * CHUNK + k;
                let (xi, li) = (x[i], lam[i]);
                let mut d = correct_sums(px, py, lam, &ranges[i], xi, li, inv_h, cg);
                if li != 0.0 {
                    for &b in &lists.bnd[lists.bstart[k] as usize..lists.bstart[k + 1] as usize] {
                        let b = b as usize;
                        let xb = bnd.x[b];
                        let dx = [xi[0] - xb[0], xi[1] - xb[1]];
                        let (t, _) = wendland((dx[0] * dx[0] + dx[1] * dx[1]).sqrt(), inv_h);
                        let f = cgb * bnd.psi[b] * t * t * t * li;
                        d[0] += f * dx[0];
                        d[1] += f * dx[1];
                    }
                }
                let mut q = [xi[0] + gamma * d[0], xi[1] + gamma * d[1]];
                let mut l = lsum[k] + gamma * li;
                if omega != 1.0 {
                    let p = xp[k];
                    q = [omega * (q[0] - p[0]) + p[0], omega * (q[1] - p[1]) + p[1]];
                    l = omega * (l - lp[k]) + lp[k];
                }
                xp[k] = xi;
                lp[k] = lsum[k];
                out[k] = q;
                (ox[k], oy[k]) = (q[0], q[1]);
                lsum[k] = l;
            }
        });
        std::mem::swap(&mut self.x, &mut self.tmp2);
        std::mem::swap(&mut self.pbf.px, &mut self.pbf.px2);
        std::mem::swap(&mut self.pbf.py, &mut self.pbf.py2);
    }

    /// XSPH viscosity with the symmetric weight `2m/(ρ_i + ρ_j)`, so linear momentum is
    /// conserved pair by pair, over the candidates of the iterations (at the positions the
    /// iterations left); the same loop counts each particle's fluid neighbors within `h`
    /// (the state's `N`).
    fn pbf_xsph(&mut self) {
        let c = self.pbf.settings.xsph as f32;
        let kern = self.kernels;
        let cw = 2.0 * self.params.mass as f32 * kern.wendland_coef() * self.kernel_norm * c;
        let inv_h = kern.inv_h();
        let (x, v, rho, pbf) = (&self.x, &self.v, &self.rho, &self.pbf);
        let passes = self
            .tmp2
            .par_chunks_mut(CHUNK)
            .zip(self.nnb.par_chunks_mut(CHUNK))
            .enumerate();
        team::for_each(passes, 1, |(ci, (out, nnb))| {
            for k in 0..out.len() {
                let i = ci * CHUNK + k;
                let vi = v[i];
                let (dv, n) = xsph_sums(pbf, &pbf.ranges[i], x[i], vi, rho[i], inv_h, cw);
                out[k] = [vi[0] + dv[0], vi[1] + dv[1]];
                nnb[k] = n;
            }
        });
        std::mem::swap(&mut self.v, &mut self.tmp2);
    }
}

/// SIMD width of the candidate loops (SSE, the baseline x86-64 target; the rows of the 5 × 5
/// cells of side h/2 hold about ten candidates each at h = 2.8 d, so wider lanes would
/// mostly run masked).
const LANES: usize = 4;

/// Lanes `0..rem` on, the others off (all bits), for a row's last, partial block.
#[inline(always)]
fn lane_mask(rem: usize) -> f32x4 {
    f32x4::from([0.0, 1.0, 2.0, 3.0]).cmp_lt(f32x4::splat(rem as f32))
}

#[inline(always)]
fn load(v: &[f32], k: usize) -> f32x4 {
    f32x4::from(<[f32; LANES]>::try_from(&v[k..k + LANES]).unwrap())
}

/// Calls `f(k, ex, ey, r2, q, t)` for each block of `LANES` candidate slots `k..k + LANES` of
/// the cell rows `rg` (positions as columns `px`, `py`, padded by `LANES` slots): the offsets
/// `x_i − x_j`, `r²`, `q = r/h` and the Wendland factor `t = (1 − q)₊`, zero in the lanes past
/// a row's end.
#[inline(always)]
fn for_each_block(
    px: &[f32],
    py: &[f32],
    rg: &NeighborRanges,
    xi: [f32; 2],
    inv_h: f32,
    mut f: impl FnMut(usize, f32x4, f32x4, f32x4, f32x4, f32x4),
) {
    let (xi0, xi1, one, ih) = (
        f32x4::splat(xi[0]),
        f32x4::splat(xi[1]),
        f32x4::splat(1.0),
        f32x4::splat(inv_h),
    );
    for &(a, b) in &rg.ranges[..rg.len] {
        let (a, b) = (a as usize, b as usize);
        let mut k = a;
        while k < b {
            let ex = xi0 - load(px, k);
            let ey = xi1 - load(py, k);
            let r2 = ex * ex + ey * ey;
            let q = r2.sqrt() * ih;
            let mut t = (one - q).fast_max(f32x4::ZERO);
            if b - k < LANES {
                t &= lane_mask(b - k);
            }
            f(k, ex, ey, r2, q, t);
            k += LANES;
        }
    }
}

/// The lanes of `v` summed in lane order.
#[inline(always)]
fn lane_sum(v: f32x4) -> f32 {
    v.to_array().iter().fold(0.0f32, |s, &x| s + x)
}

/// The fluid part of particle `i`'s constraint at `xi`: the kernel sum `Σ_j W̃_ij` (shape
/// only, self included: 1 at r = 0), the offsets weighted by the constraint gradient
/// `Σ_j cg (1 − q)³ (x_i − x_j)` and `Σ_j |∇_j C_i|²`, over every candidate slot of the
/// cell rows `rg` ([`for_each_block`]). The candidates of a row are contiguous, so the loop
/// runs `LANES` at a time in SIMD registers without gathers; a candidate at `r ≥ h` adds
/// exactly zero (the Wendland factors vanish there) and the self slot adds only its shape 1
/// (zero offset). The lanes are summed in lane order, so the result does not depend on the
/// machine. Scanning candidates instead of the substep's `r < h` lists also counts a pair
/// that came within `h` during the iterations.
#[inline(always)]
fn lambda_sums(px: &[f32], py: &[f32], rg: &NeighborRanges, xi: [f32; 2], inv_h: f32, cg: f32) -> (f32, [f32; 2], f32) {
    let (one, four, c) = (f32x4::splat(1.0), f32x4::splat(4.0), f32x4::splat(cg));
    let (mut w, mut gx, mut gy, mut g2) = (f32x4::ZERO, f32x4::ZERO, f32x4::ZERO, f32x4::ZERO);
    for_each_block(px, py, rg, xi, inv_h, |_, ex, ey, r2, q, t| {
        let t2 = t * t;
        w += t2 * t2 * (one + four * q);
        let f = c * t2 * t;
        gx += f * ex;
        gy += f * ey;
        g2 += f * f * r2;
    });
    (lane_sum(w), [lane_sum(gx), lane_sum(gy)], lane_sum(g2))
}

/// The fluid part of particle `i`'s position correction,
/// `Σ_j cg (1 − q)³ (λ_i + λ_j)(x_i − x_j)`, over the candidate slots of `rg` (as
/// [`lambda_sums`]; the self slot adds zero; `lam` padded like the positions).
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn correct_sums(
    px: &[f32],
    py: &[f32],
    lam: &[f32],
    rg: &NeighborRanges,
    xi: [f32; 2],
    li: f32,
    inv_h: f32,
    cg: f32,
) -> [f32; 2] {
    let (c, l0) = (f32x4::splat(cg), f32x4::splat(li));
    let (mut dx, mut dy) = (f32x4::ZERO, f32x4::ZERO);
    for_each_block(px, py, rg, xi, inv_h, |k, ex, ey, _, _, t| {
        let f = c * t * t * t * (l0 + load(lam, k));
        dx += f * ex;
        dy += f * ey;
    });
    [lane_sum(dx), lane_sum(dy)]
}

/// XSPH's `Σ_j cw W̃_ij (v_j − v_i) / (ρ_i + ρ_j)` over the candidate slots of `rg` (the
/// self slot adds zero) and the number of candidates within `h` other than the particle
/// itself.
#[inline(always)]
fn xsph_sums(
    pbf: &PbfState,
    rg: &NeighborRanges,
    xi: [f32; 2],
    vi: [f32; 2],
    ri: f32,
    inv_h: f32,
    cw: f32,
) -> ([f32; 2], u32) {
    let (one, four, c) = (f32x4::splat(1.0), f32x4::splat(4.0), f32x4::splat(cw));
    let (vi0, vi1, ri) = (f32x4::splat(vi[0]), f32x4::splat(vi[1]), f32x4::splat(ri));
    let (mut dx, mut dy, mut n) = (f32x4::ZERO, f32x4::ZERO, 0u32);
    for_each_block(&pbf.px, &pbf.py, rg, xi, inv_h, |k, _, _, _, q, t| {
        let t2 = t * t;
        let f = c * t2 * t2 * (one + four * q) / (ri + load(&pbf.rc, k));
        dx += f * (load(&pbf.vx, k) - vi0);
        dy += f * (load(&pbf.vy, k) - vi1);
        n += t.cmp_gt(f32x4::ZERO).move_mask().count_ones();
    });
    // The particle's own slot is a candidate at r = 0 (`saturating_sub`: a non-finite
    // position counts nothing, and the step then reports it).
    ([lane_sum(dx), lane_sum(dy)], n.saturating_sub(1))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn chebyshev_weights_start_plain_then_fall_to_the_optimal_over_relaxation() {
        let st = SETTINGS;
        let mut c = Chebyshev::new(&st);
        let w: Vec<f32> = (0..200).map(|k| c.next(k)).collect();
        assert!(w[..st.chebyshev_delay as usize].iter().all(|&x| x == 1.0));
        let rho2 = st.chebyshev_rho * st.chebyshev_rho;
        assert_eq!(w[st.chebyshev_delay as usize], (2.0 / (2.0 - rho2)) as f32);
        let limit = 2.0 / (1.0 + (1.0 - rho2).sqrt());
        assert!(((w[199] as f64) - limit).abs() < 1e-4, "{} against {limit}", w[199]);
        assert!(w.windows(2).skip(st.chebyshev_delay as usize).all(|p| p[1] <= p[0]));
        let mut off = Chebyshev::new(&PbfSettings {
            chebyshev_rho: 0.0,
            ..st
        });
        assert!((0..50).all(|k| off.next(k) == 1.0));
    }
}
