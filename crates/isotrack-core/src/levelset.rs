//! The Zhu & Bridson (2005) level set of a particle set, and the reconstruction `M` of a
//! level set from per-particle values (DESIGN §2, §6). All lengths in metres.
//!
//! For a point `x` and the particles within `R` of it, with `k(s) = max(0, (1 − s²)³)`,
//! `s = |x − x_i|/R` and normalised weights `w_i = k_i / Σ k_j`:
//! `φ(x) = |x − x̄| − r̄`, `x̄ = Σ w_i x_i`, `r̄ = Σ w_i r_i`, and `φ = +R` where no particle
//! lies within `R`. The centroid reconstruction replaces `−r̄` by `Σ w_i (φ̂_i + c)`, so with
//! `φ̂_i ≡ −r_i` and `c = 0` it is the Zhu–Bridson field exactly (same operations).

use crate::error::{invalid, Result};
use crate::neighbors::PointIndex;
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
            return Err(invalid(format!("grid shape must be positive, got ({}, {})", self.ny, self.nx)));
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
    /// `φ(x) = |x − x̄(x)| + Σ w_i(x)(φ̂_i + c)` (DESIGN §6 default).
    Centroid,
    /// `φ(x) = −τ log Σ exp(−(|x − x_i| + φ̂_i + c)/τ)` over particles within `R`.
    SoftMin { tau: f64 },
}

pub(crate) fn check_positions(positions: &[[f64; 2]]) -> Result<()> {
    if let Some(i) = positions.iter().position(|p| !(p[0].is_finite() && p[1].is_finite())) {
        return Err(invalid(format!("positions must be finite; particle {i} is {:?}", positions[i])));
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
                return Err(invalid(format!("radius of particle {i} must be non-negative and finite, got {}", v[i])));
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
    for s in index.grid.neighbour_ranges(q[0], q[1]).iter() {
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

#[inline(always)]
fn softmin_at(index: &PointIndex, value: &[f64], q: [f64; 2], r_big: f64, tau: f64) -> f64 {
    let r2 = r_big * r_big;
    // Two passes over the few neighbours: the minimum, then a shifted log-sum-exp.
    let mut m = f64::INFINITY;
    let ranges = index.grid.neighbour_ranges(q[0], q[1]);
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
    let value: Vec<f64> = index.order.iter().map(|&i| -radius.get(i as usize)).collect();
    let inv_r2 = 1.0 / (r_big * r_big);
    Ok(positions.par_iter().map(|&q| centroid_at(&index, &value, q, r_big, inv_r2)).collect())
}

/// Zhu–Bridson φ on a node grid, row-major `(ny, nx)`.
pub fn zhu_bridson_grid(positions: &[[f64; 2]], radius: Radius, r_big: f64, grid: GridSpec) -> Result<Vec<f64>> {
    check_radius_r(&radius, positions.len(), r_big)?;
    let neg_r: Vec<f64> = (0..positions.len()).map(|i| -radius.get(i)).collect();
    reconstruct_grid(positions, &neg_r, r_big, grid, 0.0, Method::Centroid)
}

/// Reconstruction `M` of a grid field from per-particle values `phi` (metres) plus the
/// calibration `offset` (metres), by `method`. Row-major `(ny, nx)`.
pub fn reconstruct_grid(
    positions: &[[f64; 2]],
    phi: &[f64],
    r_big: f64,
    grid: GridSpec,
    offset: f64,
    method: Method,
) -> Result<Vec<f64>> {
    check_positions(positions)?;
    grid.validate()?;
    if !(r_big.is_finite() && r_big > 0.0) {
        return Err(invalid(format!("R must be a positive finite length, got {r_big}")));
    }
    if phi.len() != positions.len() {
        return Err(invalid(format!("phi has {} values for {} particles", phi.len(), positions.len())));
    }
    if let Some(i) = phi.iter().position(|v| !v.is_finite()) {
        return Err(invalid(format!("phi must be finite; particle {i} is {}", phi[i])));
    }
    if !offset.is_finite() {
        return Err(invalid("offset must be finite"));
    }
    if let Method::SoftMin { tau } = method {
        if !(tau.is_finite() && tau > 0.0) {
            return Err(invalid(format!("tau must be positive, got {tau}")));
        }
    }
    let index = PointIndex::new(positions, r_big);
    let value: Vec<f64> = index.order.iter().map(|&i| phi[i as usize] + offset).collect();
    let inv_r2 = 1.0 / (r_big * r_big);
    let mut out = vec![0.0; grid.nx * grid.ny];
    out.par_chunks_mut(grid.nx).enumerate().for_each(|(j, row)| {
        for (i, v) in row.iter_mut().enumerate() {
            let q = grid.node(j, i);
            *v = match method {
                Method::Centroid => centroid_at(&index, &value, q, r_big, inv_r2),
                Method::SoftMin { tau } => softmin_at(&index, &value, q, r_big, tau),
            };
        }
    });
    Ok(out)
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
        let g = GridSpec { origin: [-0.05, -0.05], dx: d / 4.0, ny: 50, nx: 60 };
        let zb = zhu_bridson_grid(&p, Radius::Uniform(0.01), 0.04, g).unwrap();
        let m = reconstruct_grid(&p, &vec![-0.01; p.len()], 0.04, g, 0.0, Method::Centroid).unwrap();
        assert_eq!(zb, m);
    }

    #[test]
    fn empty_particle_set_is_outside_everywhere() {
        let g = GridSpec { origin: [0.0, 0.0], dx: 0.1, ny: 3, nx: 4 };
        let f = zhu_bridson_grid(&[], Radius::Uniform(0.01), 0.04, g).unwrap();
        assert!(f.iter().all(|&v| v == 0.04));
    }

    #[test]
    fn bad_inputs_are_rejected_with_messages() {
        let g = GridSpec { origin: [0.0, 0.0], dx: 0.1, ny: 3, nx: 4 };
        let p = vec![[0.0, f64::NAN]];
        assert!(zhu_bridson_particles(&p, Radius::Uniform(0.01), 0.04).unwrap_err().to_string().contains("finite"));
        let p = vec![[0.0, 0.0]];
        assert!(zhu_bridson_particles(&p, Radius::Uniform(0.01), 0.0).unwrap_err().to_string().contains("R must"));
        assert!(zhu_bridson_particles(&p, Radius::Uniform(-0.01), 0.1).unwrap_err().to_string().contains("radius"));
        let big = GridSpec { ny: 100_000, nx: 100_000, ..g };
        assert!(zhu_bridson_grid(&p, Radius::Uniform(0.01), 0.04, big).unwrap_err().to_string().contains("memory guard"));
        let neg = GridSpec { dx: -1.0, ..g };
        assert!(zhu_bridson_grid(&p, Radius::Uniform(0.01), 0.04, neg).unwrap_err().to_string().contains("dx"));
    }
}
