//! Per-particle features invariant to translation and scale (design.md §12): what a particle's
//! kernel neighbourhood looks like, lengths in units of the spacing `d`, density and pressure
//! dimensionless, no absolute position. The anisotropic ones are the paper's future work.
//!
//! Over the fluid neighbours `j ≠ i` within the SPH support `h` (Wendland C2 weights `W_ij`):
//! - `n`: their count; `n_wide`: the count within `1.6 h` (a coarser look at the depth);
//! - `wsum`: `Σ_j W_ij` (self included) relative to a full square lattice of spacing `d` —
//!   1 in the bulk, about ½ at a flat free surface;
//! - `offset`: `|x̄_i − x_i| / d`, `x̄_i` the `W`-weighted centroid of the neighbours;
//! - `lam1 ≥ lam2`: eigenvalues of the `W`-weighted covariance of the offsets `x_j − x_i`,
//!   in `d²`; `aniso = lam2 / lam1` (0 without neighbours);
//! - `grad`: `|Σ_j d² ∇W_ij| · d`, the colour-field gradient;
//! - `rho = ρ_i / ρ0` and `p = p_i / (k ρ0)`: the solver's own density and pressure, which see
//!   the walls (boundary samples) where the fluid-only sums above do not — the one local,
//!   domain-independent sign of a wall.
//!
//! Every value is a sum over neighbours in a fixed (cell) order: bit-identical for any
//! thread count.

use crate::error::{invalid, Result};
use crate::levelset::check_positions;
use crate::neighbors::PointIndex;
use rayon::prelude::*;
use std::f64::consts::PI;

/// The invariant feature names, in their canonical order.
pub const INVARIANT_FEATURES: [&str; 10] = [
    "n", "n_wide", "wsum", "offset", "lam1", "lam2", "aniso", "grad", "rho", "p",
];

/// The wider count's radius, in units of `h`.
pub const WIDE: f64 = 1.6;

/// What the features need of a simulation (SI units).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FeatureParams {
    /// Particle spacing (m).
    pub d: f64,
    /// SPH support (m).
    pub h: f64,
    /// Rest density.
    pub rho0: f64,
    /// Equation-of-state stiffness (p = k(ρ − ρ0)).
    pub k: f64,
}

impl FeatureParams {
    fn validate(&self) -> Result<()> {
        for (name, v) in [("d", self.d), ("h", self.h), ("rho0", self.rho0), ("k", self.k)] {
            if !(v.is_finite() && v > 0.0) {
                return Err(invalid(format!("{name} must be positive and finite, got {v}")));
            }
        }
        Ok(())
    }
}

fn wendland(r: f64, h: f64) -> f64 {
    let q = r / h;
    if q >= 1.0 {
        return 0.0;
    }
    let a = 7.0 / (PI * h * h);
    a * (1.0 - q).powi(4) * (1.0 + 4.0 * q)
}

/// dW/dr of [`wendland`].
fn wendland_dr(r: f64, h: f64) -> f64 {
    let q = r / h;
    if q >= 1.0 {
        return 0.0;
    }
    let a = 7.0 / (PI * h * h);
    -20.0 * a * q * (1.0 - q).powi(3) / h
}

/// `Σ W` over a full square lattice of spacing `d` around one of its points.
fn lattice_wsum(d: f64, h: f64) -> f64 {
    let n = (h / d).ceil() as i64 + 1;
    let mut s = 0.0;
    for j in -n..=n {
        for i in -n..=n {
            s += wendland(((i * i + j * j) as f64).sqrt() * d, h);
        }
    }
    s
}

/// The [`INVARIANT_FEATURES`] of every particle, row-major `(n, 10)` float32 in the input
/// order. `density` and `pressure` are the solver's (one per particle).
pub fn invariant_features(
    positions: &[[f64; 2]],
    density: &[f32],
    pressure: &[f32],
    fp: FeatureParams,
) -> Result<Vec<f32>> {
    checked_features(positions, density, pressure, fp, None)
}

/// The checks every entry point makes, then the features of `which` (all when `None`).
fn checked_features(
    positions: &[[f64; 2]],
    density: &[f32],
    pressure: &[f32],
    fp: FeatureParams,
    which: Option<&[u32]>,
) -> Result<Vec<f32>> {
    check_positions(positions)?;
    fp.validate()?;
    let n = positions.len();
    if density.len() != n || pressure.len() != n {
        return Err(invalid(format!(
            "density ({}) and pressure ({}) need one value per particle ({n})",
            density.len(),
            pressure.len()
        )));
    }
    if let Some(i) = density.iter().chain(pressure).position(|v| !v.is_finite()) {
        return Err(invalid(format!("density and pressure must be finite (value {i})")));
    }
    if let Some(&i) = which.unwrap_or(&[]).iter().find(|&&i| i as usize >= n) {
        return Err(invalid(format!("particle {i} is out of range ({n} particles)")));
    }
    let index = PointIndex::new(positions, WIDE * fp.h);
    Ok(features_with(&index, positions, density, pressure, fp, which))
}

/// The fluid neighbour count (self excluded, within `h`) of a particle deep in a full square
/// lattice of spacing `d`: 20 at the default `h = 2.8 d`.
pub fn lattice_count(d: f64, h: f64) -> i32 {
    let n = (h / d).ceil() as i64 + 1;
    let mut c = 0;
    for j in -n..=n {
        for i in -n..=n {
            let r = ((i * i + j * j) as f64).sqrt() * d;
            if r > 0.0 && r < h {
                c += 1;
            }
        }
    }
    c
}

/// As [`invariant_features`] for the particles `which` only (rows in that order).
pub fn invariant_features_of(
    positions: &[[f64; 2]],
    density: &[f32],
    pressure: &[f32],
    fp: FeatureParams,
    which: &[u32],
) -> Result<Vec<f32>> {
    checked_features(positions, density, pressure, fp, Some(which))
}

/// As [`invariant_features`] with an index built for radius `≥ WIDE · h`, for every particle
/// or only those in `which`.
pub(crate) fn features_with(
    index: &PointIndex,
    positions: &[[f64; 2]],
    density: &[f32],
    pressure: &[f32],
    fp: FeatureParams,
    which: Option<&[u32]>,
) -> Vec<f32> {
    let width = INVARIANT_FEATURES.len();
    let FeatureParams { d, h, rho0, k } = fp;
    let norm = 1.0 / lattice_wsum(d, h);
    let wide = WIDE * h;
    let rows = which.map_or(positions.len(), <[u32]>::len);
    let mut out = vec![0f32; rows * width];
    out.par_chunks_mut(width).enumerate().for_each(|(r, row)| {
        let i = which.map_or(r, |w| w[r] as usize);
        let q = positions[i];
        let (mut cnt, mut cnt_wide) = (0u32, 0u32);
        let mut wsum = wendland(0.0, h);
        let (mut w_nb, mut cx, mut cy) = (0.0, 0.0, 0.0);
        let (mut cxx, mut cxy, mut cyy) = (0.0, 0.0, 0.0);
        let (mut gx, mut gy) = (0.0, 0.0);
        index.for_each_within(q, wide, |j, d2| {
            if j == i {
                return;
            }
            cnt_wide += 1;
            let r = d2.sqrt();
            if r >= h {
                return;
            }
            cnt += 1;
            let w = wendland(r, h);
            let (rx, ry) = (positions[j][0] - q[0], positions[j][1] - q[1]);
            wsum += w;
            w_nb += w;
            cx += w * rx;
            cy += w * ry;
            cxx += w * rx * rx;
            cxy += w * rx * ry;
            cyy += w * ry * ry;
            if r > 0.0 {
                let g = wendland_dr(r, h) / r;
                gx += g * rx;
                gy += g * ry;
            }
        });
        let (offset, lam1, lam2) = if w_nb > 0.0 {
            let (mx, my) = (cx / w_nb, cy / w_nb);
            let (a, b, c) = (cxx / w_nb, cxy / w_nb, cyy / w_nb);
            let tr = 0.5 * (a + c);
            let disc = (0.25 * (a - c) * (a - c) + b * b).sqrt();
            (
                (mx * mx + my * my).sqrt() / d,
                (tr + disc) / (d * d),
                (tr - disc).max(0.0) / (d * d),
            )
        } else {
            (0.0, 0.0, 0.0)
        };
        let aniso = if lam1 > 0.0 { lam2 / lam1 } else { 0.0 };
        let grad = (gx * gx + gy * gy).sqrt() * d * d * d;
        let vals = [
            cnt as f64,
            cnt_wide as f64,
            wsum * norm,
            offset,
            lam1,
            lam2,
            aniso,
            grad,
            density[i] as f64 / rho0,
            pressure[i] as f64 / (k * rho0),
        ];
        for (o, v) in row.iter_mut().zip(vals) {
            *o = v as f32;
        }
    });
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn lattice(nx: usize, ny: usize, d: f64, o: [f64; 2]) -> Vec<[f64; 2]> {
        (0..ny)
            .flat_map(|j| (0..nx).map(move |i| [o[0] + i as f64 * d, o[1] + j as f64 * d]))
            .collect()
    }

    fn feats(pts: &[[f64; 2]], d: f64) -> Vec<f32> {
        let n = pts.len();
        let fp = FeatureParams {
            d,
            h: 2.8 * d,
            rho0: 1000.0,
            k: 2000.0,
        };
        invariant_features(pts, &vec![1000.0; n], &vec![0.0; n], fp).unwrap()
    }

    #[test]
    fn bulk_and_surface_of_a_lattice() {
        let d = 0.02;
        let pts = lattice(30, 30, d, [0.0, 0.0]);
        let f = feats(&pts, d);
        let row = |i: usize, j: usize| &f[(j * 30 + i) * 10..(j * 30 + i + 1) * 10];
        let bulk = row(15, 15);
        assert!((bulk[2] - 1.0).abs() < 1e-5, "wsum in the bulk {}", bulk[2]);
        assert!(
            bulk[3] < 1e-5 && (bulk[6] - 1.0).abs() < 1e-4 && bulk[7] < 1e-4,
            "{bulk:?}"
        );
        let top = row(15, 29);
        assert!(top[2] > 0.55 && top[2] < 0.85, "wsum at a flat surface {}", top[2]);
        assert!(top[3] > 0.4 && top[7] > 0.3 && top[6] < 0.8, "{top:?}");
        assert!(top[0] < bulk[0] && top[1] < bulk[1]);
    }

    #[test]
    fn features_do_not_change_with_translation_or_scale() {
        let a = lattice(12, 9, 0.02, [0.0, 0.0]);
        let b: Vec<[f64; 2]> = a.iter().map(|p| [3.0 + 0.5 * p[0], -1.0 + 0.5 * p[1]]).collect();
        let (fa, fb) = (feats(&a, 0.02), feats(&b, 0.01));
        for (x, y) in fa.iter().zip(&fb) {
            assert!((x - y).abs() <= 1e-4 * x.abs().max(1.0), "{x} vs {y}");
        }
    }

    #[test]
    fn a_subset_gets_the_rows_of_the_full_call_and_the_lattice_count_is_twenty() {
        let d = 0.02;
        let pts = lattice(15, 12, d, [0.1, 0.2]);
        let n = pts.len();
        let fp = FeatureParams {
            d,
            h: 2.8 * d,
            rho0: 1000.0,
            k: 2000.0,
        };
        let (rho, p) = (vec![1000.0; n], vec![3.0; n]);
        let all = invariant_features(&pts, &rho, &p, fp).unwrap();
        let which = [7u32, 0, 90, 179];
        let sub = invariant_features_of(&pts, &rho, &p, fp, &which).unwrap();
        for (r, &i) in which.iter().enumerate() {
            assert_eq!(&sub[r * 10..(r + 1) * 10], &all[i as usize * 10..(i as usize + 1) * 10]);
        }
        assert!(invariant_features_of(&pts, &rho, &p, fp, &[n as u32]).is_err());
        assert_eq!(lattice_count(d, 2.8 * d), 20);
    }

    #[test]
    fn bad_input_is_refused() {
        let fp = FeatureParams {
            d: 0.02,
            h: 0.056,
            rho0: 1000.0,
            k: 2000.0,
        };
        assert!(invariant_features(&[[0.0, 0.0]], &[1.0, 2.0], &[0.0], fp).is_err());
        assert!(invariant_features(&[[0.0, 0.0]], &[f32::NAN], &[0.0], fp).is_err());
        let bad = FeatureParams { h: 0.0, ..fp };
        assert!(invariant_features(&[[0.0, 0.0]], &[1.0], &[0.0], bad)
            .unwrap_err()
            .to_string()
            .contains("h must"));
    }
}
