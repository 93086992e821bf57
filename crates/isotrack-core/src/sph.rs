//! The 2D weakly compressible SPH solver (Müller, Charypar & Gross 2003; design.md §2).
//!
//! State is f32 (positions m, velocities m/s) so the frames written to disk *are* the state
//! and a run can resume bit-identically from its last frame. Each step:
//! 1. particles are counting-sorted by cell (ties by particle id, so the order depends only
//!    on the positions) and the arrays permuted into that order for locality;
//! 2. one pass over the 3×3 cells builds the fluid and boundary neighbor lists (CSR) and the
//!    summation density `ρ_i = Σ_j m W(r_ij) + Σ_b ψ_b W(r_ib)` (self included; W is the
//!    Wendland C2 kernel, the same kernel whose gradient gives the pressure force, by
//!    default; see `physics.kernel` below);
//! 3. pressure `p = k(ρ − ρ0)`, clamped at zero (no tensile attraction: free surfaces do not
//!    clump and walls do not stick; the feature `p` is this clamped value);
//! 4. forces from the neighbor lists: symmetric pressure, Müller viscosity, boundary
//!    pressure, gravity; then the time step from the CFL, force and viscous limits, clipped so
//!    frames land exactly on multiples of `frame_dt`;
//!
//! The pressure forces (fluid and boundary) are exactly minus the gradient of the internal
//! energy `Σ_i m u(ρ_i)` with `du/dρ = p/ρ²` and the density above: the kernel of the
//! density and of the gradient is the same (Wendland C2), and a boundary sample, which enters
//! `ρ_i` as `ψ_b W_ib`, pushes with `−ψ_b p_i/ρ_i² ∇W_ib` (Akinci et al. 2012), not with a
//! mirrored `2 p_i/ρ_i²`. Pressure can then only trade energy with the motion, and viscosity
//! takes it out: a pool released at rest settles (mean speed after 5 s 0.1 % of `√(gH)` at
//! d = 0.02, 0.25 % at d = 0.01, 0.7 % at d = 0.005, where the default viscosity, ∝ h, is
//! a quarter of that at 0.02 and the start-up sloshing decays that much slower; measured).
//! With poly6 density and the spiky gradient, or with the mirrored boundary factor 2, the
//! forces are not a gradient and pump energy into the resting pool (mean speed
//! 4 % of `√(gH)` for ever, particles at the walls twice as fast as inside; either change
//! alone leaves 1.2–3 %).
//!
//! That older solver is kept as `physics.kernel = "muller"` ([`Kernel::Muller`]; the default
//! is `"wendland"`): poly6 density, spiky gradient, the mirrored boundary factor 2 and no
//! lattice normalisation, bit for bit as the paper study (`isotrack reproduce`) ran it
//! (`tests/muller_bits.rs` checks checksums taken on the pre-fix commit). It is there to
//! reproduce the study, not for new work: it does not come to rest (a resting pool keeps
//! ~4 % of `√(gH)` of mean speed; `tests/physics.rs`). Each pass matches on the kernel once
//! and runs a loop monomorphised for it (the `Form` trait), so the choice costs nothing per
//! pair.
//!
//! The pressure acceleration is the standard symmetric form
//! `a_i = −Σ_j m (p_i/ρ_i² + p_j/ρ_j²) ∇W_ij`, not Müller's `−Σ_j m (p_i+p_j)/(2ρ_j) ∇W_ij / ρ_i`:
//! Müller's average is half of a consistent gradient in the interior (`Σ_j V_j ∇W_ij ≈ 0`), so
//! a resting tank settles with twice the hydrostatic pressure (measured: 2.2 ρ0 g z). Both
//! conserve linear momentum exactly (pairwise antisymmetric).
//! 5. a mouse drag (scripted or live) blends velocities toward the drag's capped velocity;
//! 6. symplectic (semi-implicit) Euler, then a safety projection out of walls and obstacles.
//!
//! Every per-particle result is a sum over that particle's neighbors in a fixed order, so
//! the results are bit-identical for any number of threads. Where the CPU has AVX2, the
//! Wendland density scan and force sums run in 256-bit registers with the scalar loops'
//! operations in the same order (`scan_wendland_avx2`, `wendland_sums_avx`), so they too give
//! the scalar bits (`tests/simd_bits.rs`).
//!
//! With `physics.solver = "pbf"` a step is instead one substep of position-based fluids
//! (`crate::pbf`, which reuses this module's sort, neighbor lists, drag and safety
//! projection); the dispatch is in `step_inner`.

use crate::boundary::Boundary;
use crate::error::{Error, Result};
use crate::geometry::Polygon;
use crate::kernels::{Kernel, Kernels};
use crate::neighbors::{CellGrid, NeighborRanges};
use crate::scene::{DragPath, Params, Scene, Solver};
use crate::team;
use rayon::prelude::*;

/// Particles per chunk of the neighbor-list pass (fixed, so results do not depend on the
/// thread count). Small enough that the paper's ~1.5k particles make six chunks, which two
/// threads share evenly: with 512 they made three, one thread took two, and a 1 440-particle
/// PBF frame took 6.2–6.4 ms against 5.1–5.4 ms with 256 (best of 10, same frames; no
/// change measurable for WCSPH at 1.5k–100k).
pub(crate) const CHUNK: usize = 256;
/// Cells per support radius of the fluid neighbor grid.
pub(crate) const FLUID_REACH: usize = 2;
/// CFL number: `dt ≤ CFL · h / (c + v_max)`.
pub const CFL: f64 = 0.15;
/// Velocity-blend time of a drag, s: particles reach the drag velocity in about this time.
pub const DRAG_TAU: f64 = 0.02;

/// A mouse drag at one instant: position (m), velocity (m/s, before the cap) and radius (m).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DragState {
    pub pos: [f64; 2],
    pub vel: [f64; 2],
    pub radius: f64,
}

/// A drag at one step, as the velocity blend each particle gets (`on = false`: no drag).
#[derive(Clone, Copy, Default)]
pub(crate) struct DragBlend {
    on: bool,
    /// The drag velocity after the speed cap, m/s.
    u: [f32; 2],
    /// The blend of this step, `min(dt / DRAG_TAU, 1)`.
    blend: f32,
    pos: [f32; 2],
    rad: f32,
    /// The outward push speed at the cursor's centre, m/s.
    push: f32,
}

impl DragBlend {
    /// Blend the velocity `v` of a particle at `x` toward the drag; returns the particle's
    /// drag flag (1: within the radius).
    #[inline(always)]
    pub(crate) fn apply(&self, x: &[f32; 2], v: &mut [f32; 2]) -> u8 {
        if !self.on {
            return 0;
        }
        let dx = [x[0] - self.pos[0], x[1] - self.pos[1]];
        let r = (dx[0] * dx[0] + dx[1] * dx[1]).sqrt();
        if r >= self.rad {
            return 0;
        }
        let w = (1.0 - r / self.rad) * (1.0 - r / self.rad);
        let rhat = if r > 0.0 { [dx[0] / r, dx[1] / r] } else { [0.0, 0.0] };
        let target = [self.u[0] + self.push * w * rhat[0], self.u[1] + self.push * w * rhat[1]];
        let b = self.blend * w;
        v[0] += b * (target[0] - v[0]);
        v[1] += b * (target[1] - v[1]);
        1
    }
}

/// The velocity kick of [`Simulation::advance`].
#[derive(Clone, Copy, PartialEq, Eq)]
pub(crate) enum Kick {
    /// The force pass's accelerations (WCSPH), then the safety projection.
    Forces,
    /// Gravity alone (PBF's prediction; the projection comes after the constraints).
    Gravity,
}

/// A live drag set from outside between frames; it moves linearly from `from` to `to` over
/// the next frame.
#[derive(Clone, Copy, Debug)]
struct LiveDrag {
    from: [f64; 2],
    to: [f64; 2],
    radius: f64,
}

fn scripted_drag(d: &DragPath, t: f64) -> Option<DragState> {
    if t < d.start || t >= d.end {
        return None;
    }
    let lens: Vec<f64> = d
        .path
        .windows(2)
        .map(|w| ((w[1][0] - w[0][0]).powi(2) + (w[1][1] - w[0][1]).powi(2)).sqrt())
        .collect();
    let total: f64 = lens.iter().sum();
    let speed = total / (d.end - d.start);
    let mut s = (t - d.start) * speed;
    for (k, &l) in lens.iter().enumerate() {
        if s <= l || k + 1 == lens.len() {
            let a = d.path[k];
            let b = d.path[k + 1];
            let u = if l > 0.0 { (s / l).min(1.0) } else { 0.0 };
            let dir = if l > 0.0 {
                [(b[0] - a[0]) / l, (b[1] - a[1]) / l]
            } else {
                [0.0, 0.0]
            };
            return Some(DragState {
                pos: [a[0] + u * (b[0] - a[0]), a[1] + u * (b[1] - a[1])],
                vel: [dir[0] * speed, dir[1] * speed],
                radius: d.radius,
            });
        }
        s -= l;
    }
    None
}

/// A running simulation. Internal arrays are in cell order; the `*_by_id` snapshots are in
/// particle-id order (the initial order) and refreshed after every `step`/`step_frame`.
pub struct Simulation {
    pub params: Params,
    pub kernels: Kernels,
    /// `1 / (d² Σ_lattice W)`: scales the kernel so that the initial lattice (and a fluid
    /// particle next to a flat wall) sums to exactly ρ0 (see [`lattice_norm`]); 1 for
    /// [`Kernel::Muller`], which the study ran unnormalised.
    pub kernel_norm: f32,
    pub obstacles: Vec<Polygon>,
    drags: Vec<DragPath>,
    live: Option<LiveDrag>,
    pub(crate) boundary: Boundary,
    pub(crate) grid: CellGrid,
    // Cell-ordered state and per-step values.
    pub(crate) x: Vec<[f32; 2]>,
    pub(crate) v: Vec<[f32; 2]>,
    pub(crate) id: Vec<u32>,
    pub(crate) rho: Vec<f32>,
    pub(crate) p: Vec<f32>,
    pub(crate) nnb: Vec<u32>,
    pub(crate) acc: Vec<[f32; 2]>,
    /// Per particle what its neighbors read in the force pass (written by the densities pass).
    aux: Vec<PairState>,
    pub(crate) active: Vec<u8>,
    // Scratch for sorting.
    pub(crate) keys: Vec<u32>,
    order: Vec<u32>,
    pub(crate) tmp2: Vec<[f32; 2]>,
    tmp_v: Vec<[f32; 2]>,
    tmp_id: Vec<u32>,
    tmp_active: Vec<u8>,
    // Neighbor lists, per chunk of CHUNK particles (reused, so no per-step allocation).
    pub(crate) fl_chunks: Vec<ChunkLists>,
    // Snapshots by id.
    pub x_by_id: Vec<[f32; 2]>,
    pub v_by_id: Vec<[f32; 2]>,
    pub rho_by_id: Vec<f32>,
    pub p_by_id: Vec<f32>,
    pub n_by_id: Vec<i32>,
    pub active_by_id: Vec<u8>,
    /// Simulated time, s.
    pub time: f64,
    /// Frames completed.
    pub frame: u64,
    /// Time steps taken.
    pub steps: u64,
    /// The last time step, s.
    pub last_dt: f64,
    /// Position-based-fluids scratch and per-step statistics (empty under WCSPH).
    pub(crate) pbf: crate::pbf::PbfState,
    /// FLIP grid, scratch and per-step statistics (empty under the other solvers).
    pub(crate) flip: crate::flip::FlipState,
    /// Whether the Wendland pair loops run their AVX2 forms (the CPU has AVX2, and not
    /// switched off by [`Simulation::set_simd`]); the results are the same bits either way.
    simd: bool,
}

#[derive(Default, Clone)]
pub(crate) struct ChunkLists {
    /// Offsets into `fluid` per particle of the chunk (len = chunk len + 1).
    pub(crate) fstart: Vec<u32>,
    pub(crate) fluid: Vec<u32>,
    pub(crate) bstart: Vec<u32>,
    pub(crate) bnd: Vec<u32>,
}

impl Simulation {
    /// Build from a validated scene: fluid particles from the scene's shapes (seeded jitter).
    pub fn new(scene: &Scene, seed: u64) -> Result<Self> {
        let (x0, v0) = scene.initial_particles(seed)?;
        Self::build(scene, x0, v0)
    }

    /// Build from a scene (domain, obstacles, physics, resolution) with the given fluid
    /// particles instead of its shapes: positions (m) and velocities (m/s), one per particle.
    /// Every particle must be finite and inside the domain and outside every obstacle.
    pub fn with_particles(scene: &Scene, x: &[[f64; 2]], v: &[[f64; 2]]) -> Result<Self> {
        if x.len() != v.len() {
            return Err(Error::InvalidInput(format!(
                "{} positions but {} velocities",
                x.len(),
                v.len()
            )));
        }
        let p = &scene.params;
        for (i, (q, u)) in x.iter().zip(v).enumerate() {
            if !(q[0].is_finite() && q[1].is_finite() && u[0].is_finite() && u[1].is_finite()) {
                return Err(Error::InvalidInput(format!("particle {i} is not finite")));
            }
            if q[0] < p.domain_min[0] || q[0] > p.domain_max[0] || q[1] < p.domain_min[1] || q[1] > p.domain_max[1] {
                return Err(Error::InvalidInput(format!(
                    "particle {i} at ({}, {}) is outside the domain",
                    q[0], q[1]
                )));
            }
            if scene.obstacles.iter().any(|o| o.contains(*q)) {
                return Err(Error::InvalidInput(format!(
                    "particle {i} at ({}, {}) is inside an obstacle",
                    q[0], q[1]
                )));
            }
        }
        Self::build(scene, x.to_vec(), v.to_vec())
    }

    fn build(scene: &Scene, x0: Vec<[f64; 2]>, v0: Vec<[f64; 2]>) -> Result<Self> {
        let params = scene.params.clone();
        let kernels = Kernels::new(params.h as f32);
        let boundary = Boundary::new(&params, &scene.obstacles);
        let margin = 2.0 * params.h;
        // Cells of side h/2 scanned 5×5: 6.25 h² of candidates per particle instead of 9 h²
        // with h-cells scanned 3×3 (the scan costs per candidate, branch-free).
        let grid = CellGrid::covering(
            [params.domain_min[0] - margin, params.domain_min[1] - margin],
            [params.domain_max[0] + margin, params.domain_max[1] + margin],
            params.h / FLUID_REACH as f64,
        );
        let n = x0.len();
        let x: Vec<[f32; 2]> = x0.iter().map(|q| [q[0] as f32, q[1] as f32]).collect();
        let v: Vec<[f32; 2]> = v0.iter().map(|q| [q[0] as f32, q[1] as f32]).collect();
        let kernel_norm = match params.kernel {
            Kernel::Wendland => lattice_norm(&kernels, params.d as f32),
            Kernel::Muller => 1.0,
        };
        let pbf = match params.solver {
            Solver::Wcsph => crate::pbf::PbfState::default(),
            Solver::Pbf => crate::pbf::PbfState::new(n, &params, &kernels, kernel_norm),
            Solver::Flip => crate::pbf::PbfState::default(),
        };
        let flip = match params.solver {
            Solver::Flip => crate::flip::FlipState::new(&params),
            _ => crate::flip::FlipState::default(),
        };
        let mut sim = Simulation {
            params,
            kernels,
            kernel_norm,
            obstacles: scene.obstacles.clone(),
            drags: scene.drags.clone(),
            live: None,
            boundary,
            grid,
            x: x.clone(),
            v: v.clone(),
            id: (0..n as u32).collect(),
            rho: vec![0.0; n],
            p: vec![0.0; n],
            nnb: vec![0; n],
            acc: vec![[0.0; 2]; n],
            aux: vec![PairState::default(); n],
            active: vec![0; n],
            keys: Vec::with_capacity(n),
            order: Vec::with_capacity(n),
            tmp2: vec![[0.0; 2]; n],
            tmp_v: vec![[0.0; 2]; n],
            tmp_id: vec![0; n],
            tmp_active: vec![0; n],
            fl_chunks: vec![ChunkLists::default(); n.div_ceil(CHUNK)],
            x_by_id: x,
            v_by_id: v,
            rho_by_id: vec![0.0; n],
            p_by_id: vec![0.0; n],
            n_by_id: vec![0; n],
            active_by_id: vec![0; n],
            time: 0.0,
            frame: 0,
            steps: 0,
            last_dt: 0.0,
            pbf,
            flip,
            simd: avx2_available(),
        };
        // Density, pressure and neighbor counts of the initial state.
        if sim.params.solver == Solver::Flip {
            sim.flip_finish();
        } else {
            sim.sort_and_neighbors();
        }
        sim.snapshot();
        Ok(sim)
    }

    /// Runs the Wendland pair loops in their AVX2 forms (`true`, the default where the CPU
    /// has AVX2) or their scalar forms; both give the same bits (for the tests that check it).
    #[doc(hidden)]
    pub fn set_simd(&mut self, on: bool) {
        self.simd = on && avx2_available();
    }

    pub fn len(&self) -> usize {
        self.x.len()
    }

    pub fn is_empty(&self) -> bool {
        self.x.is_empty()
    }

    /// Number of boundary particles (walls and obstacles).
    pub fn boundary_len(&self) -> usize {
        self.boundary.len()
    }

    /// Boundary particle positions (cell order), m.
    pub fn boundary_positions(&self) -> &[[f32; 2]] {
        &self.boundary.x
    }

    /// Replace positions, velocities (id order) and time, e.g. to resume from a written frame.
    pub fn set_state(&mut self, x: &[[f32; 2]], v: &[[f32; 2]], time: f64, frame: u64) -> Result<()> {
        let n = self.len();
        if x.len() != n || v.len() != n {
            return Err(Error::InvalidInput(format!(
                "state has {} positions and {} velocities for {} particles",
                x.len(),
                v.len(),
                n
            )));
        }
        if x.iter()
            .chain(v.iter())
            .any(|q| !(q[0].is_finite() && q[1].is_finite()))
        {
            return Err(Error::InvalidInput("state must be finite".into()));
        }
        if !(time.is_finite() && time >= 0.0) {
            return Err(Error::InvalidInput(format!("time must be finite and >= 0, got {time}")));
        }
        self.x.copy_from_slice(x);
        self.v.copy_from_slice(v);
        for (k, id) in self.id.iter_mut().enumerate() {
            *id = k as u32;
        }
        self.time = time;
        self.frame = frame;
        self.sort_and_neighbors();
        self.snapshot();
        Ok(())
    }

    /// Set (or move) the live mouse drag; it sweeps from its last position to `pos` during the
    /// next frame, pushing particles within `radius` (m).
    pub fn set_drag(&mut self, pos: [f64; 2], radius: f64) -> Result<()> {
        if !(pos[0].is_finite() && pos[1].is_finite()) {
            return Err(Error::InvalidInput("drag position must be finite".into()));
        }
        if !(radius.is_finite() && radius > 0.0) {
            return Err(Error::InvalidInput(format!(
                "drag radius must be positive, got {radius}"
            )));
        }
        let from = self.live.map(|l| l.to).unwrap_or(pos);
        self.live = Some(LiveDrag { from, to: pos, radius });
        Ok(())
    }

    pub fn clear_drag(&mut self) {
        self.live = None;
    }

    /// The drag acting at time `t` within the current frame (live drag first, then scripts).
    pub fn drag_at(&self, t: f64) -> Option<DragState> {
        if let Some(l) = self.live {
            let fdt = self.params.frame_dt;
            let t0 = self.frame as f64 * fdt;
            let u = ((t - t0) / fdt).clamp(0.0, 1.0);
            return Some(DragState {
                pos: [
                    l.from[0] + u * (l.to[0] - l.from[0]),
                    l.from[1] + u * (l.to[1] - l.from[1]),
                ],
                vel: [(l.to[0] - l.from[0]) / fdt, (l.to[1] - l.from[1]) / fdt],
                radius: l.radius,
            });
        }
        self.drags.iter().find_map(|d| scripted_drag(d, t))
    }

    /// Advance by one frame (`frame_dt` of simulated time, several CFL-limited steps).
    pub fn step_frame(&mut self) -> Result<()> {
        // Inside the pool: every parallel pass of every step then runs on its workers, instead
        // of handing each pass from the calling thread to the pool and back (two context
        // switches per pass; at 1.5k particles that was 40 % of a step's time, measured).
        let n = self.x.len();
        pool_run(n, || self.step_frame_inner())
    }

    fn step_frame_inner(&mut self) -> Result<()> {
        let t_end = (self.frame + 1) as f64 * self.params.frame_dt;
        let mut guard = 0u64;
        while self.time < t_end - 1e-12 * t_end.max(1.0) {
            self.step_inner(t_end)?;
            guard += 1;
            if guard > 10_000_000 {
                return Err(Error::Simulation(
                    "time step collapsed (over 10⁷ steps in one frame)".into(),
                ));
            }
        }
        self.time = t_end;
        self.frame += 1;
        if self.params.solver == Solver::Flip {
            self.flip_finish();
        }
        // A live drag holds still unless it is moved again.
        if let Some(l) = self.live.as_mut() {
            l.from = l.to;
        }
        self.snapshot();
        Ok(())
    }

    /// One time step (at most up to the next frame boundary).
    pub fn step(&mut self) -> Result<()> {
        self.step_many(1)
    }

    /// `k` time steps in one call: one hand-off to the thread pool instead of one per step,
    /// and the state (FLIP's SPH pass, the snapshots by id) brought up to date once, after
    /// the last.
    pub fn step_many(&mut self, k: u64) -> Result<()> {
        let n = self.x.len();
        pool_run(n, || {
            (0..k).try_for_each(|_| self.step_once())?;
            if self.params.solver == Solver::Flip {
                self.flip_finish();
            }
            self.snapshot();
            Ok(())
        })
    }

    fn step_once(&mut self) -> Result<()> {
        let t_end = (self.frame + 1) as f64 * self.params.frame_dt;
        self.step_inner(t_end)?;
        if self.time >= t_end - 1e-12 * t_end.max(1.0) {
            self.time = t_end;
            self.frame += 1;
            if let Some(l) = self.live.as_mut() {
                l.from = l.to;
            }
        }
        Ok(())
    }

    fn step_inner(&mut self, t_end: f64) -> Result<()> {
        match self.params.solver {
            Solver::Pbf => return self.pbf_step(t_end),
            Solver::Flip => return self.flip_step(t_end),
            Solver::Wcsph => {}
        }
        // Density and neighbors of the current positions are already known after the last
        // step's sort (done at the end of each step, so snapshots are consistent). Four
        // parallel passes a step: forces, the update, the permutation and the densities
        // (every per-particle stage that can share a pass does: each pass hand-off costs
        // about as much as 100 particles' work).
        let (vmax2, amax2) = self.forces();
        let dt = self.time_step(vmax2, amax2, t_end);
        self.advance(dt, Kick::Forces);
        self.time += dt;
        self.steps += 1;
        self.last_dt = dt;
        self.sort_by_keys();
        Ok(())
    }

    /// Sort by cell, build neighbor lists and compute density, pressure and counts.
    pub(crate) fn sort_and_neighbors(&mut self) {
        let g = &self.grid;
        self.keys.clear();
        self.keys
            .par_extend(self.x.par_iter().map(|q| g.cell_of(q[0] as f64, q[1] as f64) as u32));
        self.sort_by_keys();
    }

    /// [`Simulation::sort_and_neighbors`] with the cells of the positions already in `keys`.
    pub(crate) fn sort_by_keys(&mut self) {
        self.sort_cells();
        // One match per pass: the loops are monomorphised per kernel, no branch per pair.
        match self.params.kernel {
            Kernel::Wendland => self.densities::<WendlandForm>(),
            Kernel::Muller => self.densities::<MullerForm>(),
        }
    }

    /// The particles into cell order by `keys` (ties by id), the per-particle arrays
    /// permuted with them.
    pub(crate) fn sort_cells(&mut self) {
        let grid = &mut self.grid;
        grid.sort(&self.keys, &mut self.order);
        // Ties within a cell by particle id: the order then depends only on the positions.
        // (The counting sort is stable and the last order was sorted, so most cells already
        // are; the check keeps this loop cheap.)
        for c in 0..grid.nx * grid.ny {
            let (a, b) = (grid.cell_start[c] as usize, grid.cell_start[c + 1] as usize);
            let slice = &mut self.order[a..b];
            if slice.len() > 1 {
                let ids = &self.id;
                if !slice.is_sorted_by_key(|&k| ids[k as usize]) {
                    slice.sort_unstable_by_key(|&k| ids[k as usize]);
                }
            }
        }
        // Permute x, v, id and the drag flags of this step (set before the sort) into cell
        // order, in one pass.
        let (x, v, id, act) = (&self.x, &self.v, &self.id, &self.active);
        let parts = self
            .tmp2
            .par_iter_mut()
            .zip(self.tmp_v.par_iter_mut())
            .zip(self.tmp_id.par_iter_mut())
            .zip(self.tmp_active.par_iter_mut())
            .zip(self.order.par_iter());
        team::for_each(parts, CHUNK, |((((xd, vd), idd), ad), &k)| {
            let k = k as usize;
            (*xd, *vd, *idd, *ad) = (x[k], v[k], id[k], act[k]);
        });
        std::mem::swap(&mut self.x, &mut self.tmp2);
        std::mem::swap(&mut self.v, &mut self.tmp_v);
        std::mem::swap(&mut self.id, &mut self.tmp_id);
        std::mem::swap(&mut self.active, &mut self.tmp_active);
    }

    /// Neighbor lists, density, pressure and counts of the cell-ordered particles.
    fn densities<F: Form>(&mut self) {
        let kern = self.kernels;
        // × kernel_norm: 1 for Müller, so its constants are bit for bit the study's.
        let w_coef = F::density_coef(&kern) * self.kernel_norm;
        let m_w = self.params.mass as f32 * w_coef;
        let (h2, inv_h) = (kern.h2, kern.inv_h());
        let (x, v) = (&self.x, &self.v);
        let grid = &self.grid;
        let bnd = &self.boundary;
        let k_eos = self.params.k as f32;
        let rho0 = self.params.rho0 as f32;
        let simd = F::WENDLAND && self.simd;
        let chunks = self
            .fl_chunks
            .par_iter_mut()
            .zip(self.rho.par_chunks_mut(CHUNK))
            .zip(self.p.par_chunks_mut(CHUNK))
            .zip(self.nnb.par_chunks_mut(CHUNK))
            .zip(self.aux.par_chunks_mut(CHUNK))
            .enumerate();
        team::for_each(chunks, 1, |(ci, ((((lists, rho), p), nnb), aux))| {
            lists.fstart.clear();
            lists.fluid.clear();
            lists.bstart.clear();
            lists.bnd.clear();
            for k in 0..rho.len() {
                let i = ci * CHUNK + k;
                let xi = x[i];
                lists.fstart.push(lists.fluid.len() as u32);
                lists.bstart.push(lists.bnd.len() as u32);
                // Branch-free scan of the candidates: every candidate is written and the
                // list grows only by the accepted ones (about a third), so the loop has
                // no data-dependent branch to mispredict. `F::shape` sums the density
                // (Wendland `(1 − q)₊⁴(1 + 4q)`, poly6 `(h² − r²)₊³`); the particle
                // itself (r = 0) gives the self term.
                let rg = grid.ranges_within(xi[0] as f64, xi[1] as f64, FLUID_REACH);
                let (fl, w_sum) = if simd {
                    // SAFETY: `simd` holds only where the CPU has AVX2 and POPCNT; `rg` indexes `x`.
                    #[cfg(target_arch = "x86_64")]
                    unsafe {
                        scan_wendland_avx2(&mut lists.fluid, x, &rg, xi, h2, inv_h, i as u32)
                    }
                    #[cfg(not(target_arch = "x86_64"))]
                    unreachable!()
                } else {
                    scan::<F>(&mut lists.fluid, x, &rg, xi, h2, inv_h, i as u32)
                };
                nnb[k] = fl;
                let mut dens = m_w * w_sum;
                if !bnd.is_empty() {
                    let rb = bnd.grid.neighbor_ranges(xi[0] as f64, xi[1] as f64);
                    // ψ_b is already a mass (ρ0·d²), so no m here.
                    let wb = if simd {
                        // SAFETY: as the fluid scan's; `rb` indexes `bnd.x` and `bnd.psi`.
                        #[cfg(target_arch = "x86_64")]
                        unsafe {
                            scan_weighted_wendland_avx2(&mut lists.bnd, &bnd.x, &bnd.psi, &rb, xi, h2, inv_h)
                        }
                        #[cfg(not(target_arch = "x86_64"))]
                        unreachable!()
                    } else {
                        scan_weighted::<F>(&mut lists.bnd, &bnd.x, &bnd.psi, &rb, xi, h2, inv_h)
                    };
                    dens += w_coef * wb;
                }
                rho[k] = dens;
                let pk = (k_eos * (dens - rho0)).max(0.0);
                p[k] = pk;
                // p/ρ² and 1/ρ for the force pass, so its pair loop has no division.
                let inv = 1.0 / dens;
                aux[k] = PairState([xi[0], xi[1], v[i][0], v[i][1], pk * inv * inv, inv, 0.0, 0.0]);
            }
            lists.fstart.push(lists.fluid.len() as u32);
            lists.bstart.push(lists.bnd.len() as u32);
        });
    }

    /// Accelerations (m/s²) from pressure, viscosity, boundaries and gravity; returns the
    /// largest `|v|²` and `|a|²` (for the time step).
    fn forces(&mut self) -> (f64, f64) {
        match self.params.kernel {
            Kernel::Wendland => self.pair_forces::<WendlandForm>(),
            Kernel::Muller => self.pair_forces::<MullerForm>(),
        }
    }

    /// The pair loops of [`Simulation::forces`] for one kernel (`aux` filled by the
    /// densities pass).
    fn pair_forces<F: Form>(&mut self) -> (f64, f64) {
        let kern = self.kernels;
        let pc = PairConsts {
            m: self.params.mass as f32,
            h: kern.h,
            inv_h: kern.inv_h(),
            c_grad: F::grad_coef(&kern) * self.kernel_norm,
            c_visc: self.params.mu as f32 * self.params.mass as f32 * kern.visc_lap_coef(),
        };
        let g = [self.params.gravity[0] as f32, self.params.gravity[1] as f32];
        let (aux, bnd, chunks) = (&self.aux, &self.boundary, &self.fl_chunks);
        let simd = F::WENDLAND && self.simd;
        let chunk_max = |(ci, acc): (usize, &mut [[f32; 2]])| {
            let lists = &chunks[ci];
            let base = ci * CHUNK;
            let (mut vmax2, mut amax2) = (0.0f64, 0.0f64);
            // Per particle of a group: the fluid pairs' pressure acceleration and viscous force
            // density, [ap_x, ap_y, f_x, f_y].
            let mut sums = [[0.0f32; 4]; LANES_F];
            let mut k = 0;
            while k < acc.len() {
                let group = if simd && k + LANES_F <= acc.len() {
                    // SAFETY: `simd` holds only where the CPU has AVX2; the lists of these
                    // particles index `aux` (built by the densities pass over the same state).
                    #[cfg(target_arch = "x86_64")]
                    unsafe {
                        wendland_sums_avx(aux, lists, base, k, &pc, &mut sums)
                    };
                    #[cfg(not(target_arch = "x86_64"))]
                    unreachable!("`simd` is never set off x86-64");
                    LANES_F
                } else {
                    let nb = &lists.fluid[lists.fstart[k] as usize..lists.fstart[k + 1] as usize];
                    sums[0] = fluid_sums::<F>(aux, nb, base + k, &pc);
                    1
                };
                for (kk, &[ap0, ap1, f0, f1]) in (k..k + group).zip(&sums) {
                    let [_, _, vi0, vi1, pi_rho2, inv_rhoi, ..] = aux[base + kk].0;
                    let xi = &aux[base + kk].0[..2];
                    let mut a = [ap0 + f0 * inv_rhoi + g[0], ap1 + f1 * inv_rhoi + g[1]];
                    // Boundary samples push with `−ψ_b p_i/ρ_i² ∇W` (Akinci 2012): the gradient
                    // of their `ψ_b W` share of the density, so no energy is made at the walls.
                    // (Mirroring the particle's pressure, `2 p_i/ρ_i²`, as Müller does, is not
                    // a gradient: it made the particles at the walls twice as fast as inside a
                    // resting pool.)
                    for &b in &lists.bnd[lists.bstart[kk] as usize..lists.bstart[kk + 1] as usize] {
                        let b = b as usize;
                        let xb = bnd.x[b];
                        let dx = [xi[0] - xb[0], xi[1] - xb[1]];
                        let r = (dx[0] * dx[0] + dx[1] * dx[1]).sqrt();
                        let s = F::boundary(bnd.psi[b], pi_rho2, r, &kern, pc.inv_h, pc.c_grad);
                        a[0] += s * dx[0];
                        a[1] += s * dx[1];
                    }
                    acc[kk] = a;
                    vmax2 = vmax2.max((vi0 * vi0 + vi1 * vi1) as f64);
                    amax2 = amax2.max((a[0] * a[0] + a[1] * a[1]) as f64);
                }
                k += group;
            }
            (vmax2, amax2)
        };
        // A max, so the same whatever the chunks each thread took.
        team::map_collect(self.acc.par_chunks_mut(CHUNK).enumerate(), 1, chunk_max)
            .into_iter()
            .fold((0.0, 0.0), |a, b| (a.0.max(b.0), a.1.max(b.1)))
    }

    /// The step from the CFL, force and viscous limits, given the largest `|v|²` and `|a|²`.
    fn time_step(&self, vmax2: f64, amax2: f64, t_end: f64) -> f64 {
        let pr = &self.params;
        let c = pr.k.sqrt();
        let mut dt = CFL * pr.h / (c + vmax2.sqrt());
        if amax2 > 0.0 {
            dt = dt.min(0.25 * (pr.h / amax2.sqrt()).sqrt());
        }
        if pr.mu > 0.0 {
            dt = dt.min(0.125 * pr.h * pr.h * pr.rho0 / pr.mu);
        }
        self.clip_to_frame(dt, t_end)
    }

    /// `dt` clipped so that the step ends exactly on the frame boundary `t_end`.
    pub(crate) fn clip_to_frame(&self, dt: f64, t_end: f64) -> f64 {
        let remaining = t_end - self.time;
        if remaining <= dt * 1.05 {
            remaining.max(0.0)
        } else if remaining < 2.0 * dt {
            // Split the remainder evenly rather than leave a sliver step.
            0.5 * remaining
        } else {
            dt
        }
    }

    /// The drag of this step (at the current time) as a per-particle velocity blend.
    pub(crate) fn drag_blend(&self, dt: f64) -> DragBlend {
        let Some(drag) = self.drag_at(self.time) else {
            return DragBlend::default();
        };
        let cap = self.params.drag_speed_cap;
        let sp = (drag.vel[0].powi(2) + drag.vel[1].powi(2)).sqrt();
        let scale = if sp > cap { cap / sp } else { 1.0 };
        DragBlend {
            on: true,
            u: [(drag.vel[0] * scale) as f32, (drag.vel[1] * scale) as f32],
            blend: (dt / DRAG_TAU).min(1.0) as f32,
            pos: [drag.pos[0] as f32, drag.pos[1] as f32],
            rad: drag.radius as f32,
            // Particles also get pushed out of the cursor's core, so a still cursor
            // displaces fluid.
            push: (0.25 * cap) as f32,
        }
    }

    /// Drag, the velocity kick (`Kick::Forces`: the accelerations of the force pass, then
    /// the safety projection; `Kick::Gravity`: gravity alone, PBF's prediction), the position
    /// update and the cells of the new positions into `keys` for the sort: one pass.
    pub(crate) fn advance(&mut self, dt: f64, kick: Kick) {
        let drag = self.drag_blend(dt);
        let dt = dt as f32;
        let forces = kick == Kick::Forces;
        let g = [self.params.gravity[0] as f32, self.params.gravity[1] as f32];
        let walls = Walls::of(&self.params);
        let obstacles = &self.obstacles;
        let grid = &self.grid;
        let n = self.x.len();
        self.keys.resize(n, 0);
        let parts = self
            .x
            .par_iter_mut()
            .zip(self.v.par_iter_mut())
            .zip(self.acc.par_iter())
            .zip(self.active.par_iter_mut())
            .zip(self.keys.par_iter_mut());
        team::for_each(parts, CHUNK, |((((x, v), a), act), key)| {
            *act = drag.apply(x, v);
            let a = if forces { *a } else { g };
            v[0] += a[0] * dt;
            v[1] += a[1] * dt;
            x[0] += v[0] * dt;
            x[1] += v[1] * dt;
            if forces {
                walls.project(x, v, obstacles);
            }
            *key = grid.cell_of(x[0] as f64, x[1] as f64) as u32;
        });
    }

    /// The safety projection of every particle out of walls and obstacles (see [`Walls`]).
    pub(crate) fn project_all(&mut self) {
        self.project_all_within(1e-3);
    }

    /// [`Simulation::project_all`] keeping particles `margin · d` inside the box walls (and
    /// as far out of an obstacle they entered).
    pub(crate) fn project_all_within(&mut self, margin: f64) {
        let mut walls = Walls::of(&self.params);
        walls.eps = (margin * self.params.d) as f32;
        let obstacles = &self.obstacles;
        let parts = self.x.par_iter_mut().zip(self.v.par_iter_mut());
        team::for_each(parts, CHUNK, |(x, v)| walls.project(x, v, obstacles));
    }

    /// Copy the cell-ordered arrays into id order.
    fn snapshot(&mut self) {
        for (s, &id) in self.id.iter().enumerate() {
            let id = id as usize;
            self.x_by_id[id] = self.x[s];
            self.v_by_id[id] = self.v[s];
            self.rho_by_id[id] = self.rho[s];
            self.p_by_id[id] = self.p[s];
            self.n_by_id[id] = self.nnb[s] as i32;
            self.active_by_id[id] = self.active[s];
        }
    }

    /// Check the state for non-finite values (returns the first offending particle id).
    pub fn check_finite(&self) -> Result<()> {
        for (s, (x, v)) in self.x.iter().zip(&self.v).enumerate() {
            if !(x[0].is_finite() && x[1].is_finite() && v[0].is_finite() && v[1].is_finite()) {
                return Err(Error::Simulation(format!(
                    "particle {} became non-finite at t = {:.4} s",
                    self.id[s], self.time
                )));
            }
        }
        Ok(())
    }

    /// Total linear momentum Σ m v (kg·m/s per unit depth), accumulated in f64.
    pub fn momentum(&self) -> [f64; 2] {
        let m = self.params.mass;
        self.v.iter().fold([0.0, 0.0], |acc, v| {
            [acc[0] + m * v[0] as f64, acc[1] + m * v[1] as f64]
        })
    }
}

/// The box walls and the margin of the safety projection.
#[derive(Clone, Copy)]
struct Walls {
    lo: [f32; 2],
    hi: [f32; 2],
    open: bool,
    eps: f32,
}

impl Walls {
    fn of(pr: &Params) -> Walls {
        Walls {
            lo: [pr.domain_min[0] as f32, pr.domain_min[1] as f32],
            hi: [pr.domain_max[0] as f32, pr.domain_max[1] as f32],
            open: pr.open,
            eps: (1e-3 * pr.d) as f32,
        }
    }

    /// Safety projection: the boundary particles should already stop the fluid; this only
    /// catches a rare particle that got through, without adding energy (the velocity into
    /// the wall or obstacle is removed, nothing is reflected).
    #[inline(always)]
    fn project(&self, x: &mut [f32; 2], v: &mut [f32; 2], obstacles: &[Polygon]) {
        let (lo, hi, eps) = (self.lo, self.hi, self.eps);
        if !self.open {
            for ax in 0..2 {
                if x[ax] < lo[ax] + eps {
                    x[ax] = lo[ax] + eps;
                    v[ax] = v[ax].max(0.0);
                } else if x[ax] > hi[ax] - eps {
                    x[ax] = hi[ax] - eps;
                    v[ax] = v[ax].min(0.0);
                }
            }
        }
        for o in obstacles {
            let q = [x[0] as f64, x[1] as f64];
            if o.contains(q) {
                // Not out through an edge that lies on a closed box wall (an obstacle standing
                // on the floor): that would put the particle outside the box.
                let on_wall = |a: [f64; 2], b: [f64; 2]| {
                    !self.open
                        && (0..2).any(|ax| {
                            let (l, h) = (lo[ax] as f64, hi[ax] as f64);
                            let tol = 1e-6 * (h - l).abs().max(1.0);
                            ((a[ax] - l).abs() < tol && (b[ax] - l).abs() < tol)
                                || ((a[ax] - h).abs() < tol && (b[ax] - h).abs() < tol)
                        })
                };
                let (c, dist) = o.closest_boundary_point_except(q, on_wall);
                let n = if dist > 0.0 {
                    [(c[0] - q[0]) / dist, (c[1] - q[1]) / dist]
                } else {
                    [0.0, 1.0]
                };
                x[0] = (c[0] + n[0] * eps as f64) as f32;
                x[1] = (c[1] + n[1] * eps as f64) as f32;
                let vn = v[0] * n[0] as f32 + v[1] * n[1] as f32;
                if vn < 0.0 {
                    v[0] -= vn * n[0] as f32;
                    v[1] -= vn * n[1] as f32;
                }
            }
        }
    }
}

/// `1 / (d² Σ W)` over the square lattice of spacing `d` (self included), so that the lattice
/// the fluid starts on, and a particle at a flat wall of boundary samples, sum to ρ0. The
/// Wendland sum at `h = 2.8 d` is 1.0067: unnormalised, the fluid starts 0.67 % over-dense
/// (7.8 kPa at the default stiffness, more than the hydrostatic pressure at the bottom of a
/// 0.3 m pool) and the start-up rings. Density and pressure force are scaled alike, so the
/// force stays the gradient of the energy.
pub fn lattice_norm(kern: &Kernels, d: f32) -> f32 {
    let n = (kern.h / d).ceil() as i32 + 1;
    let mut s = 0.0f64;
    for j in -n..=n {
        for i in -n..=n {
            let r = ((i * i + j * j) as f64).sqrt() * d as f64;
            s += kern.wendland(r as f32) as f64;
        }
    }
    (1.0 / (s * (d as f64) * (d as f64))) as f32
}

/// Up to this many particles a step runs on one thread: they fill one chunk of the pair
/// passes, so there is nothing to split. Two threads used to lose below 2 048 particles;
/// since a step is four parallel passes, not eleven, they win from two chunks up (measured,
/// 2 cores, developed dam break, best of 15 runs, 512-particle chunks: 800 particles
/// 247–263 µs per WCSPH step on one thread, 185–258 µs on two; 1.5k 499–523 µs on one,
/// 381–431 µs on two; 400 particles in two 256-particle chunks: no difference measurable).
pub const SERIAL_MAX: usize = CHUNK;

/// Runs `f` on a worker of rayon's global pool (directly when already on one), or for
/// small systems on the one thread of a private pool, where every parallel pass runs
/// inline. Results do not depend on the pool (every pass is deterministic).
pub(crate) fn pool_run<R: Send>(n: usize, f: impl FnOnce() -> R + Send) -> R {
    if rayon::current_thread_index().is_some() {
        f()
    } else if n <= SERIAL_MAX && rayon::current_num_threads() > 1 {
        static SERIAL: std::sync::OnceLock<Option<rayon::ThreadPool>> = std::sync::OnceLock::new();
        match SERIAL.get_or_init(|| rayon::ThreadPoolBuilder::new().num_threads(1).build().ok()) {
            Some(pool) => pool.install(f),
            None => rayon::scope(|_| f()),
        }
    } else {
        rayon::scope(|_| f())
    }
}

/// A particle's state as its neighbors read it in the force pass, written by the densities
/// pass: `[x, y, v_x, v_y, p/ρ², 1/ρ, 0, 0]`, one aligned 32-byte row, so a neighbor is one
/// load (and eight of them one transpose in the AVX pair loop).
#[derive(Clone, Copy, Default)]
#[repr(C, align(32))]
pub(crate) struct PairState(pub(crate) [f32; 8]);

/// Constants of the fluid pair loop.
struct PairConsts {
    m: f32,
    h: f32,
    inv_h: f32,
    c_grad: f32,
    c_visc: f32,
}

/// Particles per group of the AVX pair loop (one per lane).
const LANES_F: usize = 8;

/// `[ap_x, ap_y, f_x, f_y]` of particle `i` over its fluid neighbors `nb`: the pressure
/// acceleration `−Σ_j m (p_i/ρ_i² + p_j/ρ_j²) ∇W_ij` and the viscous force density
/// `Σ_j μ m ∇²W_ij (v_j − v_i)/ρ_j` (divided by ρ_i by the caller). The list holds only r < h;
/// coincident particles (r = 0) exert nothing (∇W = s(r)·dx: Wendland's s is finite, the
/// spiky s is set to 0).
#[inline(always)]
fn fluid_sums<F: Form>(aux: &[PairState], nb: &[u32], i: usize, pc: &PairConsts) -> [f32; 4] {
    let [xi0, xi1, vi0, vi1, pi_rho2, ..] = aux[i].0;
    let mut ap = [0.0f32; 2];
    let mut f = [0.0f32; 2];
    for &j in nb {
        let [xj0, xj1, vj0, vj1, pj_rho2, inv_rhoj, ..] = aux[j as usize].0;
        let dx = [xi0 - xj0, xi1 - xj1];
        let r = (dx[0] * dx[0] + dx[1] * dx[1]).sqrt();
        let t = pc.h - r;
        let pa = -pc.m * (pi_rho2 + pj_rho2) * F::grad(r, pc.h, pc.inv_h, pc.c_grad);
        let vf = pc.c_visc * inv_rhoj * t;
        ap[0] += pa * dx[0];
        ap[1] += pa * dx[1];
        f[0] += vf * (vj0 - vi0);
        f[1] += vf * (vj1 - vi1);
    }
    [ap[0], ap[1], f[0], f[1]]
}

/// Columns 0–5 of eight `PairState` rows: x, y, v_x, v_y, p/ρ², 1/ρ of eight particles.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx")]
#[inline]
unsafe fn transpose6(r: &[std::arch::x86_64::__m256; 8]) -> [std::arch::x86_64::__m256; 6] {
    use std::arch::x86_64::*;
    let t0 = _mm256_unpacklo_ps(r[0], r[1]); // x0 x1 y0 y1 | p0 p1 i0 i1
    let t1 = _mm256_unpackhi_ps(r[0], r[1]); // u0 u1 w0 w1 | pads
    let t2 = _mm256_unpacklo_ps(r[2], r[3]);
    let t3 = _mm256_unpackhi_ps(r[2], r[3]);
    let t4 = _mm256_unpacklo_ps(r[4], r[5]);
    let t5 = _mm256_unpackhi_ps(r[4], r[5]);
    let t6 = _mm256_unpacklo_ps(r[6], r[7]);
    let t7 = _mm256_unpackhi_ps(r[6], r[7]);
    let s0 = _mm256_shuffle_ps::<0x44>(t0, t2); // x0..x3 | p0..p3
    let s1 = _mm256_shuffle_ps::<0xEE>(t0, t2); // y0..y3 | i0..i3
    let s2 = _mm256_shuffle_ps::<0x44>(t1, t3); // u0..u3
    let s3 = _mm256_shuffle_ps::<0xEE>(t1, t3); // w0..w3
    let s4 = _mm256_shuffle_ps::<0x44>(t4, t6);
    let s5 = _mm256_shuffle_ps::<0xEE>(t4, t6);
    let s6 = _mm256_shuffle_ps::<0x44>(t5, t7);
    let s7 = _mm256_shuffle_ps::<0xEE>(t5, t7);
    [
        _mm256_permute2f128_ps::<0x20>(s0, s4),
        _mm256_permute2f128_ps::<0x20>(s1, s5),
        _mm256_permute2f128_ps::<0x20>(s2, s6),
        _mm256_permute2f128_ps::<0x20>(s3, s7),
        _mm256_permute2f128_ps::<0x31>(s0, s4),
        _mm256_permute2f128_ps::<0x31>(s1, s5),
    ]
}

/// [`fluid_sums`] (Wendland) of the eight particles `base + k .. base + k + 8` at once, one
/// per lane: lane l walks particle l's list in order, with the same operations in the same
/// order as the scalar loop (no fused multiply-add), so every sum is bit for bit the
/// scalar one. Lanes whose list has ended read their own row and keep their sums (blend).
///
/// # Safety
/// The CPU has AVX; `lists` indexes `aux` and has an entry for each of the eight particles.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx")]
unsafe fn wendland_sums_avx(
    aux: &[PairState],
    lists: &ChunkLists,
    base: usize,
    k: usize,
    pc: &PairConsts,
    out: &mut [[f32; 4]; LANES_F],
) {
    use std::arch::x86_64::*;
    let (fs, fluid) = (&lists.fstart, &lists.fluid);
    let mut start = [0usize; LANES_F];
    let mut len = [0usize; LANES_F];
    let mut lenf = [0.0f32; LANES_F];
    let mut rows = [_mm256_setzero_ps(); LANES_F];
    for l in 0..LANES_F {
        start[l] = fs[k + l] as usize;
        len[l] = fs[k + l + 1] as usize - start[l];
        lenf[l] = len[l] as f32;
        rows[l] = _mm256_load_ps(aux[base + k + l].0.as_ptr());
    }
    let maxlen = len.iter().copied().max().unwrap_or(0);
    debug_assert!(start[LANES_F - 1] + len[LANES_F - 1] <= fluid.len());
    let [xi, yi, ui, wi, pi, _] = transpose6(&rows);
    let lenv = _mm256_loadu_ps(lenf.as_ptr());
    let h = _mm256_set1_ps(pc.h);
    let inv_h = _mm256_set1_ps(pc.inv_h);
    let c = _mm256_set1_ps(pc.c_grad);
    let neg_m = _mm256_set1_ps(-pc.m);
    let cv = _mm256_set1_ps(pc.c_visc);
    let one = _mm256_set1_ps(1.0);
    let (mut ax, mut ay, mut fx, mut fy) = (
        _mm256_setzero_ps(),
        _mm256_setzero_ps(),
        _mm256_setzero_ps(),
        _mm256_setzero_ps(),
    );
    for t in 0..maxlen {
        for l in 0..LANES_F {
            let j = if t < len[l] {
                *fluid.get_unchecked(start[l] + t) as usize
            } else {
                base + k + l
            };
            rows[l] = _mm256_load_ps(aux.get_unchecked(j).0.as_ptr());
        }
        let [xj, yj, uj, wj, pj, ij] = transpose6(&rows);
        let live = _mm256_cmp_ps::<_CMP_LT_OQ>(_mm256_set1_ps(t as f32), lenv);
        let dx = _mm256_sub_ps(xi, xj);
        let dy = _mm256_sub_ps(yi, yj);
        let r = _mm256_sqrt_ps(_mm256_add_ps(_mm256_mul_ps(dx, dx), _mm256_mul_ps(dy, dy)));
        let tt = _mm256_sub_ps(h, r);
        let q = _mm256_sub_ps(one, _mm256_mul_ps(r, inv_h));
        let grad = _mm256_mul_ps(_mm256_mul_ps(_mm256_mul_ps(c, q), q), q);
        let pa = _mm256_mul_ps(_mm256_mul_ps(neg_m, _mm256_add_ps(pi, pj)), grad);
        let vf = _mm256_mul_ps(_mm256_mul_ps(cv, ij), tt);
        ax = _mm256_blendv_ps(ax, _mm256_add_ps(ax, _mm256_mul_ps(pa, dx)), live);
        ay = _mm256_blendv_ps(ay, _mm256_add_ps(ay, _mm256_mul_ps(pa, dy)), live);
        fx = _mm256_blendv_ps(fx, _mm256_add_ps(fx, _mm256_mul_ps(vf, _mm256_sub_ps(uj, ui))), live);
        fy = _mm256_blendv_ps(fy, _mm256_add_ps(fy, _mm256_mul_ps(vf, _mm256_sub_ps(wj, wi))), live);
    }
    let mut lanes = [[0.0f32; LANES_F]; 4];
    for (dst, v) in lanes.iter_mut().zip([ax, ay, fx, fy]) {
        _mm256_storeu_ps(dst.as_mut_ptr(), v);
    }
    for (l, o) in out.iter_mut().enumerate() {
        *o = [lanes[0][l], lanes[1][l], lanes[2][l], lanes[3][l]];
    }
}

/// The per-pair formulas of one [`Kernel`]. Each pass matches on `Params::kernel` once and
/// runs its loops monomorphised for that form, so no pair loop branches on the choice.
pub(crate) trait Form {
    /// The Wendland form (the one the AVX pair loop implements).
    const WENDLAND: bool;
    /// Constant of the density shape, before `kernel_norm`.
    fn density_coef(k: &Kernels) -> f32;
    /// Constant of the gradient factor, before `kernel_norm`.
    fn grad_coef(k: &Kernels) -> f32;
    /// Density shape of a candidate at squared distance `r2`; zero for `r2 ≥ h²`.
    fn shape(r2: f32, h2: f32, inv_h: f32) -> f32;
    /// `s(r)` of `∇W = s(r)·(x_i − x_j)` times `c` (the gradient constant, normalised) for a
    /// fluid pair of the list (`r < h`).
    fn grad(r: f32, h: f32, inv_h: f32, c: f32) -> f32;
    /// Factor `s` of the acceleration `s·(x_i − x_b)` a boundary sample of mass `psi` at
    /// distance `r` gives a particle with `p_i/ρ_i² = pi_rho2` (zero for `r ≥ h`).
    fn boundary(psi: f32, pi_rho2: f32, r: f32, k: &Kernels, inv_h: f32, c: f32) -> f32;
}

/// [`Kernel::Wendland`]: Wendland C2 density and gradient, boundary force `−ψ_b p_i/ρ_i² ∇W`.
pub(crate) struct WendlandForm;

impl Form for WendlandForm {
    const WENDLAND: bool = true;
    #[inline(always)]
    fn density_coef(k: &Kernels) -> f32 {
        k.wendland_coef()
    }
    #[inline(always)]
    fn grad_coef(k: &Kernels) -> f32 {
        k.wendland_grad_coef()
    }
    /// `(1 − q)₊⁴(1 + 4q)` at `q = √r2 / h` (zero from `q = 1` on).
    #[inline(always)]
    fn shape(r2: f32, _h2: f32, inv_h: f32) -> f32 {
        let q = r2.sqrt() * inv_h;
        let t = (1.0 - q).max(0.0);
        let t2 = t * t;
        t2 * t2 * (1.0 + 4.0 * q)
    }
    #[inline(always)]
    fn grad(r: f32, _h: f32, inv_h: f32, c: f32) -> f32 {
        let q = 1.0 - r * inv_h;
        c * q * q * q
    }
    #[inline(always)]
    fn boundary(psi: f32, pi_rho2: f32, r: f32, _k: &Kernels, inv_h: f32, c: f32) -> f32 {
        -psi * pi_rho2 * c * {
            let q = (1.0 - r * inv_h).max(0.0);
            q * q * q
        }
    }
}

/// [`Kernel::Muller`]: poly6 density, spiky gradient, boundary samples that mirror the
/// particle's pressure (`2 p_i/ρ_i²`); the study's solver, operation for operation.
struct MullerForm;

impl Form for MullerForm {
    const WENDLAND: bool = false;
    #[inline(always)]
    fn density_coef(k: &Kernels) -> f32 {
        k.poly6_coef()
    }
    #[inline(always)]
    fn grad_coef(k: &Kernels) -> f32 {
        k.spiky_grad_coef()
    }
    /// `(h² − r²)₊³`.
    #[inline(always)]
    fn shape(r2: f32, h2: f32, _inv_h: f32) -> f32 {
        let t = (h2 - r2).max(0.0);
        t * t * t
    }
    #[inline(always)]
    fn grad(r: f32, h: f32, _inv_h: f32, c: f32) -> f32 {
        let t = h - r;
        let inv_r = if r > 0.0 { 1.0 / r } else { 0.0 };
        c * t * t * inv_r
    }
    #[inline(always)]
    fn boundary(psi: f32, pi_rho2: f32, r: f32, k: &Kernels, _inv_h: f32, _c: f32) -> f32 {
        -psi * (2.0 * pi_rho2) * k.spiky_grad_factor(r)
    }
}

/// Appends to `out` the candidates of `rg` within `h2` of `xi` (excluding `self_slot`) and
/// returns their number and the density sum `Σ F::shape` over all candidates, the particle
/// itself included.
#[inline(always)]
fn scan<F: Form>(
    out: &mut Vec<u32>,
    x: &[[f32; 2]],
    rg: &NeighborRanges,
    xi: [f32; 2],
    h2: f32,
    inv_h: f32,
    self_slot: u32,
) -> (u32, f32) {
    let start = out.len();
    let mut n = start;
    let mut w = [0.0f32; LANES];
    // Room for every candidate at once (one fill per particle, not one per cell row).
    out.resize(start + candidates(rg), 0);
    for &(a, b) in &rg.ranges[..rg.len] {
        let (a, b) = (a as usize, b as usize);
        let mut s = a;
        // LANES candidates at a time into LANES partial sums: independent add chains that the
        // compiler can keep in one SIMD register.
        for blk in x[a..b].chunks_exact(LANES) {
            let mut r2 = [0.0f32; LANES];
            for l in 0..LANES {
                let (ex, ey) = (xi[0] - blk[l][0], xi[1] - blk[l][1]);
                r2[l] = ex * ex + ey * ey;
            }
            for l in 0..LANES {
                w[l] += F::shape(r2[l], h2, inv_h);
            }
            for (l, &q) in r2.iter().enumerate() {
                out[n] = (s + l) as u32;
                n += ((q < h2) & ((s + l) as u32 != self_slot)) as usize;
            }
            s += LANES;
        }
        for xj in &x[s..b] {
            let (ex, ey) = (xi[0] - xj[0], xi[1] - xj[1]);
            let r2 = ex * ex + ey * ey;
            w[0] += F::shape(r2, h2, inv_h);
            out[n] = s as u32;
            n += ((r2 < h2) & (s as u32 != self_slot)) as usize;
            s += 1;
        }
    }
    out.truncate(n);
    ((n - start) as u32, w.iter().sum())
}

/// AVX2 and POPCNT (the packed scan counts its accepted lanes with it), detected at run time.
fn avx2_available() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("popcnt")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// For each 8-bit mask, the lanes whose bit is set, in order (then zeros): the permutation
/// that packs a block's accepted candidates to the front.
#[cfg(target_arch = "x86_64")]
static COMPACT: [[u32; 8]; 256] = {
    let mut t = [[0u32; 8]; 256];
    let mut m = 0;
    while m < 256 {
        let (mut n, mut l) = (0, 0);
        while l < 8 {
            if m & (1 << l) != 0 {
                t[m][n] = l as u32;
                n += 1;
            }
            l += 1;
        }
        m += 1;
    }
    t
};

/// Wendland's [`Form::shape`] of eight squared distances, with the scalar form's operations.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx")]
#[inline]
unsafe fn wendland_shape8(r2: std::arch::x86_64::__m256, inv_h: f32) -> std::arch::x86_64::__m256 {
    use std::arch::x86_64::*;
    let q = _mm256_mul_ps(_mm256_sqrt_ps(r2), _mm256_set1_ps(inv_h));
    let t = _mm256_max_ps(_mm256_sub_ps(_mm256_set1_ps(1.0), q), _mm256_setzero_ps());
    let t2 = _mm256_mul_ps(t, t);
    _mm256_mul_ps(
        _mm256_mul_ps(t2, t2),
        _mm256_add_ps(_mm256_set1_ps(1.0), _mm256_mul_ps(_mm256_set1_ps(4.0), q)),
    )
}

/// [`scan`] for the Wendland form, eight candidates a step: the density terms of a block
/// of eight go into the four partial sums as two blocks of four would, and the accepted
/// candidates are packed with one permute, so the list and the sum are bit for bit
/// [`scan`]'s.
///
/// # Safety
/// The CPU has AVX2; the ranges of `rg` index `x`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,popcnt")]
unsafe fn scan_wendland_avx2(
    out: &mut Vec<u32>,
    x: &[[f32; 2]],
    rg: &NeighborRanges,
    xi: [f32; 2],
    h2: f32,
    inv_h: f32,
    self_slot: u32,
) -> (u32, f32) {
    use std::arch::x86_64::*;
    let start = out.len();
    // Room for every candidate and seven more: a block writes eight lanes at `n`, and `n`
    // never passes the number of candidates before the block.
    out.reserve(candidates(rg) + 8);
    let op = out.as_mut_ptr();
    let xp = x.as_ptr() as *const f32;
    let mut n = start;
    let mut w = _mm_setzero_ps();
    let xi8 = _mm256_setr_ps(xi[0], xi[1], xi[0], xi[1], xi[0], xi[1], xi[0], xi[1]);
    let h2v = _mm256_set1_ps(h2);
    let h2_skip = _mm256_set1_ps(h2 * 1.0001);
    let lane = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
    for &(a, b) in &rg.ranges[..rg.len] {
        let (a, b) = (a as usize, b as usize);
        debug_assert!(b <= x.len());
        let mut s = a;
        // Blocks of eight, the last one partial where the array has room to read eight.
        while s < b && s + 8 <= x.len() {
            let m = (b - s).min(8);
            let d0 = _mm256_sub_ps(xi8, _mm256_loadu_ps(xp.add(2 * s)));
            let d1 = _mm256_sub_ps(xi8, _mm256_loadu_ps(xp.add(2 * s + 8)));
            // ex² + ey² of candidates 0 1 4 5 | 2 3 6 7, then in order.
            let r2 = _mm256_hadd_ps(_mm256_mul_ps(d0, d0), _mm256_mul_ps(d1, d1));
            let r2 = _mm256_castpd_ps(_mm256_permute4x64_pd::<0xD8>(_mm256_castps_pd(r2)));
            let live = (1u32 << m) - 1;
            // A block with every candidate past h (with a margin: q = √r² / h > 1 in f32
            // arithmetic, so every shape is exactly +0) adds nothing to the sums.
            let near = _mm256_movemask_ps(_mm256_cmp_ps::<_CMP_LT_OQ>(r2, h2_skip)) as u32 & live;
            if near == 0 {
                s += m;
                continue;
            }
            let sh = wendland_shape8(r2, inv_h);
            if m == 8 {
                w = _mm_add_ps(w, _mm256_castps256_ps128(sh));
                w = _mm_add_ps(w, _mm256_extractf128_ps::<1>(sh));
            } else {
                // The tail as `scan` sums it: a block of four if there is one, then one
                // candidate at a time into the first partial sum.
                let mut shs = [0.0f32; 8];
                _mm256_storeu_ps(shs.as_mut_ptr(), sh);
                let mut l0 = 0;
                if m >= 4 {
                    w = _mm_add_ps(w, _mm256_castps256_ps128(sh));
                    l0 = 4;
                }
                for &v in &shs[l0..m] {
                    w = _mm_add_ss(w, _mm_set_ss(v));
                }
            }
            let mut bits = _mm256_movemask_ps(_mm256_cmp_ps::<_CMP_LT_OQ>(r2, h2v)) as u32 & live;
            let off = self_slot.wrapping_sub(s as u32);
            if off < 8 {
                bits &= !(1 << off);
            }
            let perm = _mm256_loadu_si256(COMPACT[bits as usize].as_ptr() as *const __m256i);
            let idx = _mm256_add_epi32(_mm256_set1_epi32(s as i32), lane);
            _mm256_storeu_si256(op.add(n) as *mut __m256i, _mm256_permutevar8x32_epi32(idx, perm));
            n += bits.count_ones() as usize;
            s += m;
        }
        // The end of the array: `scan`'s loop.
        if s + 4 <= b {
            let d0 = _mm_sub_ps(_mm256_castps256_ps128(xi8), _mm_loadu_ps(xp.add(2 * s)));
            let d1 = _mm_sub_ps(_mm256_castps256_ps128(xi8), _mm_loadu_ps(xp.add(2 * s + 4)));
            let r2 = _mm_hadd_ps(_mm_mul_ps(d0, d0), _mm_mul_ps(d1, d1));
            let sh = wendland_shape8(_mm256_castps128_ps256(r2), inv_h);
            w = _mm_add_ps(w, _mm256_castps256_ps128(sh));
            let mut r2s = [0.0f32; 4];
            _mm_storeu_ps(r2s.as_mut_ptr(), r2);
            for (l, &q) in r2s.iter().enumerate() {
                *op.add(n) = (s + l) as u32;
                n += ((q < h2) & ((s + l) as u32 != self_slot)) as usize;
            }
            s += 4;
        }
        for t in s..b {
            let xj = *x.get_unchecked(t);
            let (ex, ey) = (xi[0] - xj[0], xi[1] - xj[1]);
            let r2 = ex * ex + ey * ey;
            w = _mm_add_ss(w, _mm_set_ss(WendlandForm::shape(r2, h2, inv_h)));
            *op.add(n) = t as u32;
            n += ((r2 < h2) & (t as u32 != self_slot)) as usize;
        }
    }
    out.set_len(n);
    let mut ws = [0.0f32; 4];
    _mm_storeu_ps(ws.as_mut_ptr(), w);
    ((n - start) as u32, ws.iter().sum())
}

/// Number of candidates in the ranges.
#[inline(always)]
fn candidates(rg: &NeighborRanges) -> usize {
    rg.ranges[..rg.len].iter().map(|&(a, b)| (b - a) as usize).sum()
}

/// Lanes of the candidate scan.
const LANES: usize = 4;

/// [`scan_weighted`] for the Wendland form, eight boundary samples a step: their weighted
/// shapes are computed at once and added one by one in order (the scalar loop's single sum),
/// the accepted ones packed with one permute; a block all past h (every shape exactly +0)
/// adds nothing and is skipped. Bit for bit [`scan_weighted`].
///
/// # Safety
/// The CPU has AVX2 and POPCNT; the ranges of `rg` index `x` and `psi` (of equal length).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,popcnt")]
unsafe fn scan_weighted_wendland_avx2(
    out: &mut Vec<u32>,
    x: &[[f32; 2]],
    psi: &[f32],
    rg: &NeighborRanges,
    xi: [f32; 2],
    h2: f32,
    inv_h: f32,
) -> f32 {
    use std::arch::x86_64::*;
    debug_assert_eq!(x.len(), psi.len());
    let mut n = out.len();
    out.reserve(candidates(rg) + 8);
    let op = out.as_mut_ptr();
    let xp = x.as_ptr() as *const f32;
    let mut w = 0.0f32;
    let xi8 = _mm256_setr_ps(xi[0], xi[1], xi[0], xi[1], xi[0], xi[1], xi[0], xi[1]);
    let (h2v, h2_skip) = (_mm256_set1_ps(h2), _mm256_set1_ps(h2 * 1.0001));
    let lane = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
    for &(a, b) in &rg.ranges[..rg.len] {
        let (a, b) = (a as usize, b as usize);
        let mut s = a;
        while s < b && s + 8 <= x.len() {
            let m = (b - s).min(8);
            let live = (1u32 << m) - 1;
            let d0 = _mm256_sub_ps(xi8, _mm256_loadu_ps(xp.add(2 * s)));
            let d1 = _mm256_sub_ps(xi8, _mm256_loadu_ps(xp.add(2 * s + 8)));
            let r2 = _mm256_hadd_ps(_mm256_mul_ps(d0, d0), _mm256_mul_ps(d1, d1));
            let r2 = _mm256_castpd_ps(_mm256_permute4x64_pd::<0xD8>(_mm256_castps_pd(r2)));
            if _mm256_movemask_ps(_mm256_cmp_ps::<_CMP_LT_OQ>(r2, h2_skip)) as u32 & live == 0 {
                s += m;
                continue;
            }
            let terms = _mm256_mul_ps(_mm256_loadu_ps(psi.as_ptr().add(s)), wendland_shape8(r2, inv_h));
            let mut ts = [0.0f32; 8];
            _mm256_storeu_ps(ts.as_mut_ptr(), terms);
            for &t in &ts[..m] {
                w += t;
            }
            let bits = _mm256_movemask_ps(_mm256_cmp_ps::<_CMP_LT_OQ>(r2, h2v)) as u32 & live;
            let perm = _mm256_loadu_si256(COMPACT[bits as usize].as_ptr() as *const __m256i);
            let idx = _mm256_add_epi32(_mm256_set1_epi32(s as i32), lane);
            _mm256_storeu_si256(op.add(n) as *mut __m256i, _mm256_permutevar8x32_epi32(idx, perm));
            n += bits.count_ones() as usize;
            s += m;
        }
        // The end of the array: `scan_weighted`'s loop.
        for t in s..b {
            let xj = *x.get_unchecked(t);
            let r2 = (xi[0] - xj[0]) * (xi[0] - xj[0]) + (xi[1] - xj[1]) * (xi[1] - xj[1]);
            w += *psi.get_unchecked(t) * WendlandForm::shape(r2, h2, inv_h);
            *op.add(n) = t as u32;
            n += (r2 < h2) as usize;
        }
    }
    out.set_len(n);
    w
}

/// As [`scan`] for boundary samples, weighting each by its `psi` (no self to skip).
#[inline(always)]
pub(crate) fn scan_weighted<F: Form>(
    out: &mut Vec<u32>,
    x: &[[f32; 2]],
    psi: &[f32],
    rg: &NeighborRanges,
    xi: [f32; 2],
    h2: f32,
    inv_h: f32,
) -> f32 {
    let mut n = out.len();
    let mut w = 0.0f32;
    out.resize(n + candidates(rg), 0);
    for &(a, b) in &rg.ranges[..rg.len] {
        let (a, b) = (a as usize, b as usize);
        for ((s, xj), &ps) in (a..b).zip(&x[a..b]).zip(&psi[a..b]) {
            let r2 = (xi[0] - xj[0]) * (xi[0] - xj[0]) + (xi[1] - xj[1]) * (xi[1] - xj[1]);
            w += ps * F::shape(r2, h2, inv_h);
            out[n] = s as u32;
            n += (r2 < h2) as usize;
        }
    }
    out.truncate(n);
    w
}
