//! The Zhu & Bridson (2005) level set of a particle set, and the reconstruction `M` of a
//! level set from per-particle values (design.md §2, §6). All lengths in metres.
//!
//! For a point `x` and the particles within `R` of it, with `k(s) = max(0, (1 − s²)³)`,
//! `s = |x − x_i|/R` and normalised weights `w_i = k_i / Σ k_j`:
//! `φ(x) = |x − x̄| − r̄`, `x̄ = Σ w_i x_i`, `r̄ = Σ w_i r_i`, and `φ = +R` where no particle
//! lies within `R`. The centroid reconstruction replaces `−r̄` by `Σ w_i (φ̂_i + c)`, so with
//! `φ̂_i ≡ −r_i` and `c = 0` it is the Zhu–Bridson field exactly (same operations).

use crate::error::{invalid, Result};
use crate::neighbors::PointIndex;
use crate::surface::SplatSettings;
use rayon::prelude::*;

/// Largest grid (nodes) any grid evaluation will allocate: 10⁸ nodes, 800 MB of f64.
pub const MAX_GRID_NODES: usize = 100_000_000;

/// Particle radius: one value for all particles or one per particle (metres).
#[derive(Clone, Copy, Debug)]
pub enum Radius<'a> {
    Uniform(f64),
    PerParticle(&'a [f64]),
}

impl Radius<'_> {
    #[inline(always)]
    fn get(&self, i: usize) -> f64 {
        match self {
            Radius::Uniform(r) => *r,
            Radius::PerParticle(v) => v[i],
        }
    }
}

/// A node grid: node `(j, i)` sits at `origin + (i·dx, j·dx)`; `shape = (ny, nx)`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GridSpec {
    pub origin: [f64; 2],
    /// Node spacing in metres.
    pub dx: f64,
    pub ny: usize,
    pub nx: usize,
}

impl GridSpec {
    pub fn validate(&self) -> Result<()> {
        if !(self.dx.is_finite() && self.dx > 0.0) {
            return Err(invalid(format!("dx must be a positive finite length, got {}", self.dx)));
        }
        if !(self.origin[0].is_finite() && self.origin[1].is_finite()) {
            return Err(invalid("grid origin must be finite"));
        }
        if self.nx == 0 || self.ny == 0 {
            return Err(invalid(format!(
                "grid shape must be positive, got ({}, {})",
                self.ny, self.nx
            )));
        }
        match self.nx.checked_mul(self.ny) {
            Some(n) if n <= MAX_GRID_NODES => Ok(()),
            _ => Err(invalid(format!(
                "grid of {} x {} nodes exceeds the memory guard of {} nodes",
                self.ny, self.nx, MAX_GRID_NODES
            ))),
        }
    }

    #[inline(always)]
    pub fn node(&self, j: usize, i: usize) -> [f64; 2] {
        [self.origin[0] + i as f64 * self.dx, self.origin[1] + j as f64 * self.dx]
    }
}

/// How per-particle values become a grid field.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Method {
    /// `φ(x) = |x − x̄(x)| + Σ w_i(x)(φ̂_i + c)` (design.md §6 default).
    Centroid,
    /// `φ(x) = −τ log Σ exp(−(|x − x_i| + φ̂_i + c)/τ)` over particles within `R`.
    SoftMin { tau: f64 },
    /// `φ(x) = min(band, min_i (|x − x_i| + (φ̂_i + c)·unit))`, the union of discs of the
    /// learned surface (`surface.rs`), the outermost cut by their tangent lines unless the
    /// settings keep them plain; the values and the offset are in units of `unit` (d), so a
    /// model and its offset serve any spacing.
    Splat(SplatSettings),
}

impl Method {
    /// Metres per unit of the per-particle values this method takes.
    pub fn value_unit(&self) -> f64 {
        match self {
            Method::Splat(s) => s.unit,
            _ => 1.0,
        }
    }
}

/// Whether `v` holds an inf or NaN: a branch-free scan for values with all exponent bits
/// set (an integer OR-reduction, which the compiler vectorises; a bool fold of `is_finite`
/// it did not).
#[inline]
pub(crate) fn any_non_finite(v: &[f64]) -> bool {
    const EXP: u64 = 0x7ff0_0000_0000_0000;
    v.iter().fold(0u64, |acc, x| acc | ((x.to_bits() & EXP) == EXP) as u64) != 0
}

/// Index of the first non-finite value: [`any_non_finite`], in parallel for long inputs,
/// and the position looked up only when there is one.
pub(crate) fn first_non_finite(v: &[f64]) -> Option<usize> {
    let any = if v.len() >= 1 << 16 {
        v.par_chunks(1 << 14).any(any_non_finite)
    } else {
        any_non_finite(v)
    };
    if any {
        v.iter().position(|x| !x.is_finite())
    } else {
        None
    }
}

pub(crate) fn check_positions(positions: &[[f64; 2]]) -> Result<()> {
    if let Some(i) = first_non_finite(positions.as_flattened()).map(|k| k / 2) {
        return Err(invalid(format!(
            "positions must be finite; particle {i} is {:?}",
            positions[i]
        )));
    }
    Ok(())
}

pub(crate) fn check_radius_r(radius: &Radius, n: usize, r_big: f64) -> Result<()> {
    if !(r_big.is_finite() && r_big > 0.0) {
        return Err(invalid(format!("R must be a positive finite length, got {r_big}")));
    }
    match radius {
        Radius::Uniform(r) => {
            if !(r.is_finite() && *r >= 0.0) {
                return Err(invalid(format!("radius must be a non-negative finite length, got {r}")));
            }
        }
        Radius::PerParticle(v) => {
            if v.len() != n {
                return Err(invalid(format!("radius has {} values for {} particles", v.len(), n)));
            }
            if let Some(i) = v.iter().position(|r| !(r.is_finite() && *r >= 0.0)) {
                return Err(invalid(format!(
                    "radius of particle {i} must be non-negative and finite, got {}",
                    v[i]
                )));
            }
        }
    }
    Ok(())
}

#[inline(always)]
fn zb_weight(d2: f64, inv_r2: f64) -> f64 {
    let t = 1.0 - d2 * inv_r2;
    if t <= 0.0 {
        0.0
    } else {
        t * t * t
    }
}

/// Centroid-form field at `q` from indexed particles carrying `value[i]` (= −r_i for ZB).
#[inline(always)]
fn centroid_at(index: &PointIndex, value: &[f64], q: [f64; 2], r_big: f64, inv_r2: f64) -> f64 {
    let (mut sk, mut sx, mut sy, mut sv) = (0.0, 0.0, 0.0, 0.0);
    let r2 = r_big * r_big;
    for s in index.grid.neighbor_ranges(q[0], q[1]).iter() {
        let p = index.sorted[s as usize];
        let dx = p[0] - q[0];
        let dy = p[1] - q[1];
        let d2 = dx * dx + dy * dy;
        if d2 < r2 {
            let k = zb_weight(d2, inv_r2);
            sk += k;
            sx += k * p[0];
            sy += k * p[1];
            sv += k * value[s as usize];
        }
    }
    if sk <= 0.0 {
        return r_big;
    }
    let cx = sx / sk - q[0];
    let cy = sy / sk - q[1];
    (cx * cx + cy * cy).sqrt() + sv / sk
}

/// Nodes evaluated together by [`centroid_row_span`]: they share one candidate list and each
/// node keeps its own four sums, accumulated in the same (slot) order as [`centroid_at`].
const LANES: usize = 4;

/// Reusable candidate buffers of [`centroid_row_span`] (struct of arrays).
#[derive(Default)]
pub(crate) struct RowScratch {
    px: Vec<f64>,
    py: Vec<f64>,
    pv: Vec<f64>,
    /// Per cell row of the strip: the candidate offset at each cell column (plus the end).
    off: Vec<u32>,
}

/// The centroid-form field at nodes `i0..i1` of grid row `j`, written to `out` (length
/// `i1 − i0`). Bit-identical to calling [`centroid_at`] at every node: the particles of the
/// (up to three) cell rows around the row are gathered once, in slot order, dropping only
/// those whose every term is exactly zero (`dy² ≥ R²`); consecutive nodes in the same
/// (clamped) cell share their neighbor ranges, so they run together in lanes, branch-free
/// over the same candidates in the same order (a zero weight adds `±0.0`, which leaves every
/// sum unchanged).
pub(crate) fn centroid_row_span(
    index: &PointIndex,
    value: &[f64],
    grid: &GridSpec,
    j: usize,
    i0: usize,
    i1: usize,
    r_big: f64,
    scratch: &mut RowScratch,
    out: &mut [f64],
) {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU supports AVX2 (checked just above).
            unsafe { centroid_row_span_avx2(index, value, grid, j, i0, i1, r_big, scratch, out) };
            return;
        }
    }
    centroid_row_span_generic(index, value, grid, j, i0, i1, r_big, scratch, out)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn centroid_row_span_avx2(
    index: &PointIndex,
    value: &[f64],
    grid: &GridSpec,
    j: usize,
    i0: usize,
    i1: usize,
    r_big: f64,
    scratch: &mut RowScratch,
    out: &mut [f64],
) {
    centroid_row_span_generic(index, value, grid, j, i0, i1, r_big, scratch, out)
}

#[inline(always)]
fn centroid_row_span_generic(
    index: &PointIndex,
    value: &[f64],
    grid: &GridSpec,
    j: usize,
    i0: usize,
    i1: usize,
    r_big: f64,
    scratch: &mut RowScratch,
    out: &mut [f64],
) {
    debug_assert_eq!(out.len(), i1 - i0);
    if i0 >= i1 {
        return;
    }
    let cg = &index.grid;
    let r2 = r_big * r_big;
    let inv_r2 = 1.0 / r2;
    let y = grid.node(j, 0)[1];
    // Nodes farther than R (with a margin far above rounding) outside the box of the indexed
    // points have no particle within R: +R without a search. (Only points of a
    // `PointIndex` are indexed, so none lies outside its box.)
    let (lo, hi) = cg.extent();
    let far = 1.01 * r_big;
    if index.sorted.is_empty() || y < lo[1] - far || y > hi[1] + far {
        out.iter_mut().for_each(|v| *v = r_big);
        return;
    }
    let (xa, xb) = (lo[0] - far, hi[0] + far);
    let (mut i0, mut i1) = (i0, i1);
    let mut out = out;
    while i0 < i1 && grid.node(j, i0)[0] < xa {
        out[0] = r_big;
        out = &mut out[1..];
        i0 += 1;
    }
    while i1 > i0 && grid.node(j, i1 - 1)[0] > xb {
        let n = out.len();
        out[n - 1] = r_big;
        out = &mut out[..n - 1];
        i1 -= 1;
    }
    if i0 >= i1 {
        return;
    }
    // The strip of cells any node of the span can reach: cell rows cy−1..cy+1, cell columns
    // from one left of the first node's cell to one right of the last node's.
    let (cx_first, cy) = cg.cell_xy(grid.node(j, i0)[0], y);
    let (cx_last, _) = cg.cell_xy(grid.node(j, i1 - 1)[0], y);
    let (cxa, cxb) = (cx_first.saturating_sub(1), (cx_last + 1).min(cg.nx - 1));
    let (ya, yb) = (cy.saturating_sub(1), (cy + 1).min(cg.ny - 1));
    let ncol = cxb - cxa + 1;
    scratch.px.clear();
    scratch.py.clear();
    scratch.pv.clear();
    scratch.off.clear();
    for row in ya..=yb {
        for c in cxa..=cxb {
            scratch.off.push(scratch.px.len() as u32);
            let (a, b) = (cg.cell_start[row * cg.nx + c], cg.cell_start[row * cg.nx + c + 1]);
            for s in a..b {
                let p = index.sorted[s as usize];
                let dy = p[1] - y;
                if dy * dy < r2 {
                    scratch.px.push(p[0]);
                    scratch.py.push(p[1]);
                    scratch.pv.push(value[s as usize]);
                }
            }
        }
        scratch.off.push(scratch.px.len() as u32);
    }
    let nrows = yb - ya + 1;
    let (px, py, pv, off) = (&scratch.px[..], &scratch.py[..], &scratch.pv[..], &scratch.off[..]);
    let mut i = i0;
    while i < i1 {
        // The run of nodes sharing this node's cell (hence its neighbor ranges).
        let cx = cg.cell_xy(grid.node(j, i)[0], y).0;
        let mut end = i + 1;
        while end < i1 && cg.cell_xy(grid.node(j, end)[0], y).0 == cx {
            end += 1;
        }
        let (x0, x1) = (cx.saturating_sub(1) - cxa, (cx + 1).min(cg.nx - 1) - cxa);
        let mut a = i;
        while a < end {
            let n = (end - a).min(LANES);
            let mut qx = [0.0f64; LANES];
            for l in 0..LANES {
                qx[l] = grid.node(j, a + l.min(n - 1))[0];
            }
            let (mut sk, mut sx, mut sy, mut sv) = ([0.0f64; LANES], [0.0f64; LANES], [0.0f64; LANES], [0.0f64; LANES]);
            for r in 0..nrows {
                let base = r * (ncol + 1);
                for c in off[base + x0] as usize..off[base + x1 + 1] as usize {
                    let (cx, cy, cv) = (px[c], py[c], pv[c]);
                    let dy = cy - y;
                    let dy2 = dy * dy;
                    for l in 0..LANES {
                        let dx = cx - qx[l];
                        let d2 = dx * dx + dy2;
                        let t = 1.0 - d2 * inv_r2;
                        let k = if d2 < r2 && t > 0.0 { t * t * t } else { 0.0 };
                        sk[l] += k;
                        sx[l] += k * cx;
                        sy[l] += k * cy;
                        sv[l] += k * cv;
                    }
                }
            }
            for l in 0..n {
                out[a + l - i0] = if sk[l] <= 0.0 {
                    r_big
                } else {
                    let ex = sx[l] / sk[l] - qx[l];
                    let ey = sy[l] / sk[l] - y;
                    (ex * ex + ey * ey).sqrt() + sv[l] / sk[l]
                };
            }
            a += n;
        }
        i = end;
    }
}

#[inline(always)]
fn softmin_at(index: &PointIndex, value: &[f64], q: [f64; 2], r_big: f64, tau: f64) -> f64 {
    let r2 = r_big * r_big;
    // Two passes over the few neighbors: the minimum, then a shifted log-sum-exp.
    let mut m = f64::INFINITY;
    let ranges = index.grid.neighbor_ranges(q[0], q[1]);
    for s in ranges.iter() {
        let p = index.sorted[s as usize];
        let d2 = (p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2);
        if d2 < r2 {
            m = m.min(d2.sqrt() + value[s as usize]);
        }
    }
    if !m.is_finite() {
        return r_big;
    }
    let mut sum = 0.0;
    for s in ranges.iter() {
        let p = index.sorted[s as usize];
        let d2 = (p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2);
        if d2 < r2 {
            sum += (-(d2.sqrt() + value[s as usize] - m) / tau).exp();
        }
    }
    m - tau * sum.ln()
}

/// Zhu–Bridson φ_i = φ(x_i) at every particle, each particle included in its own sum.
pub fn zhu_bridson_particles(positions: &[[f64; 2]], radius: Radius, r_big: f64) -> Result<Vec<f64>> {
    check_positions(positions)?;
    check_radius_r(&radius, positions.len(), r_big)?;
    let index = PointIndex::new(positions, r_big);
    Ok(particles_indexed(
        &index,
        positions,
        &neg_radius_sorted(&index, radius),
        r_big,
    ))
}

/// `−r_i` in the index's slot order: the values that make the centroid form Zhu–Bridson.
pub(crate) fn neg_radius_sorted(index: &PointIndex, radius: Radius) -> Vec<f64> {
    index.order.iter().map(|&i| -radius.get(i as usize)).collect()
}

/// The centroid-form field at every indexed particle's own position (`positions` in input
/// order), from values in the index's slot order. Inputs already checked.
pub(crate) fn particles_indexed(index: &PointIndex, positions: &[[f64; 2]], value: &[f64], r_big: f64) -> Vec<f64> {
    let inv_r2 = 1.0 / (r_big * r_big);
    positions
        .par_iter()
        .map(|&q| centroid_at(index, value, q, r_big, inv_r2))
        .collect()
}

/// Zhu–Bridson φ on a node grid, row-major `(ny, nx)`.
pub fn zhu_bridson_grid(positions: &[[f64; 2]], radius: Radius, r_big: f64, grid: GridSpec) -> Result<Vec<f64>> {
    check_radius_r(&radius, positions.len(), r_big)?;
    let neg_r: Vec<f64> = (0..positions.len()).map(|i| -radius.get(i)).collect();
    reconstruct_grid(positions, &neg_r, r_big, grid, 0.0, Method::Centroid)
}

/// Reconstruction `M` of a grid field from per-particle values `phi` (metres) plus the
/// calibration `offset_c` (in the values' unit: metres, or d for the splat), by `method`.
/// Row-major `(ny, nx)`.
pub fn reconstruct_grid(
    positions: &[[f64; 2]],
    phi: &[f64],
    r_big: f64,
    grid: GridSpec,
    offset_c: f64,
    method: Method,
) -> Result<Vec<f64>> {
    check_positions(positions)?;
    grid.validate()?;
    check_reconstruction(phi, positions.len(), r_big, offset_c, method)?;
    let index = PointIndex::new(positions, r_big);
    let u = method.value_unit();
    let value: Vec<f64> = index.order.iter().map(|&i| (phi[i as usize] + offset_c) * u).collect();
    Ok(grid_indexed(&index, &value, r_big, grid, method))
}

/// The field of `method` on `grid` from indexed particles carrying `value` (slot order,
/// offset_c included). Inputs already checked.
pub(crate) fn grid_indexed(index: &PointIndex, value: &[f64], r_big: f64, grid: GridSpec, method: Method) -> Vec<f64> {
    let mut out = vec![0.0; grid.nx * grid.ny];
    match method {
        Method::Centroid => {
            out.par_chunks_mut(grid.nx)
                .enumerate()
                .for_each_init(RowScratch::default, |scratch, (j, row)| {
                    centroid_row_span(index, value, &grid, j, 0, grid.nx, r_big, scratch, row)
                });
        }
        Method::SoftMin { tau } => {
            out.par_chunks_mut(grid.nx).enumerate().for_each(|(j, row)| {
                for (i, v) in row.iter_mut().enumerate() {
                    *v = softmin_at(index, value, grid.node(j, i), r_big, tau);
                }
            });
        }
        Method::Splat(st) => {
            out = crate::surface::splat_grid(&index.sorted, value, st, grid)
                .expect("inputs checked")
                .field;
        }
    }
    out
}

/// The checks of [`reconstruct_grid`] on everything but the positions.
pub(crate) fn check_reconstruction(phi: &[f64], n: usize, r_big: f64, offset_c: f64, method: Method) -> Result<()> {
    if !(r_big.is_finite() && r_big > 0.0) {
        return Err(invalid(format!("R must be a positive finite length, got {r_big}")));
    }
    if phi.len() != n {
        return Err(invalid(format!("phi has {} values for {} particles", phi.len(), n)));
    }
    if let Some(i) = phi.iter().position(|v| !v.is_finite()) {
        return Err(invalid(format!("phi must be finite; particle {i} is {}", phi[i])));
    }
    if !offset_c.is_finite() {
        return Err(invalid("offset_c must be finite"));
    }
    if let Method::SoftMin { tau } = method {
        if !(tau.is_finite() && tau > 0.0) {
            return Err(invalid(format!("tau must be positive, got {tau}")));
        }
    }
    if let Method::Splat(st) = method {
        st.validate()?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn lattice(n: usize, d: f64) -> Vec<[f64; 2]> {
        let mut v = Vec::new();
        for j in 0..n {
            for i in 0..n {
                v.push([i as f64 * d, j as f64 * d]);
            }
        }
        v
    }

    #[test]
    fn isolated_particle_has_phi_minus_r() {
        let p = vec![[0.3, 0.2], [5.0, 5.0]];
        let phi = zhu_bridson_particles(&p, Radius::Uniform(0.01), 0.04).unwrap();
        assert_eq!(phi, vec![-0.01, -0.01]);
    }

    #[test]
    fn interior_lattice_particle_has_phi_minus_r() {
        let d = 0.02;
        let p = lattice(11, d);
        let phi = zhu_bridson_particles(&p, Radius::Uniform(0.5 * d), 2.0 * d).unwrap();
        let centre = 5 * 11 + 5;
        assert!((phi[centre] + 0.5 * d).abs() < 1e-15, "{}", phi[centre]);
    }

    #[test]
    fn centroid_with_minus_r_equals_zhu_bridson_exactly() {
        let d = 0.02;
        let mut p = lattice(9, d);
        p.push([0.5, 0.5]);
        let g = GridSpec {
            origin: [-0.05, -0.05],
            dx: d / 4.0,
            ny: 50,
            nx: 60,
        };
        let zb = zhu_bridson_grid(&p, Radius::Uniform(0.01), 0.04, g).unwrap();
        let m = reconstruct_grid(&p, &vec![-0.01; p.len()], 0.04, g, 0.0, Method::Centroid).unwrap();
        assert_eq!(zb, m);
    }

    #[test]
    fn row_evaluator_is_bit_identical_to_the_per_node_sum() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let d = 0.01;
        let mut p: Vec<[f64; 2]> = (0..3000)
            .map(|_| [rng.random_range(0.1..0.6), rng.random_range(0.05..0.4)])
            .collect();
        p.extend([[0.9, 0.9], [0.91, 0.9], [-0.2, 0.5]]);
        let values: Vec<f64> = p.iter().map(|_| rng.random_range(-0.006..-0.001)).collect();
        for dx in [d / 2.0, d / 4.0, 0.37 * d, 3.0 * d] {
            let g = GridSpec {
                origin: [-0.3, -0.1],
                dx,
                ny: (1.4 / dx) as usize,
                nx: (1.3 / dx) as usize,
            };
            let r_big = 2.0 * d;
            let f = reconstruct_grid(&p, &values, r_big, g, 0.001, Method::Centroid).unwrap();
            let index = PointIndex::new(&p, r_big);
            let v: Vec<f64> = index.order.iter().map(|&i| values[i as usize] + 0.001).collect();
            let inv_r2 = 1.0 / (r_big * r_big);
            for j in 0..g.ny {
                for i in 0..g.nx {
                    let want = centroid_at(&index, &v, g.node(j, i), r_big, inv_r2);
                    assert_eq!(f[j * g.nx + i].to_bits(), want.to_bits(), "dx {dx} node ({j}, {i})");
                }
            }
        }
    }

    #[test]
    fn empty_particle_set_is_outside_everywhere() {
        let g = GridSpec {
            origin: [0.0, 0.0],
            dx: 0.1,
            ny: 3,
            nx: 4,
        };
        let f = zhu_bridson_grid(&[], Radius::Uniform(0.01), 0.04, g).unwrap();
        assert!(f.iter().all(|&v| v == 0.04));
    }

    #[test]
    fn bad_inputs_are_rejected_with_messages() {
        let g = GridSpec {
            origin: [0.0, 0.0],
            dx: 0.1,
            ny: 3,
            nx: 4,
        };
        let p = vec![[0.0, f64::NAN]];
        assert!(zhu_bridson_particles(&p, Radius::Uniform(0.01), 0.04)
            .unwrap_err()
            .to_string()
            .contains("finite"));
        let p = vec![[0.0, 0.0]];
        assert!(zhu_bridson_particles(&p, Radius::Uniform(0.01), 0.0)
            .unwrap_err()
            .to_string()
            .contains("R must"));
        assert!(zhu_bridson_particles(&p, Radius::Uniform(-0.01), 0.1)
            .unwrap_err()
            .to_string()
            .contains("radius"));
        let big = GridSpec {
            ny: 100_000,
            nx: 100_000,
            ..g
        };
        assert!(zhu_bridson_grid(&p, Radius::Uniform(0.01), 0.04, big)
            .unwrap_err()
            .to_string()
            .contains("memory guard"));
        let neg = GridSpec { dx: -1.0, ..g };
        assert!(zhu_bridson_grid(&p, Radius::Uniform(0.01), 0.04, neg)
            .unwrap_err()
            .to_string()
            .contains("dx"));
    }
}
