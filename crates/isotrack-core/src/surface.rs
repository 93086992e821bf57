//! The learned-surface pair (design.md §12): a per-particle target that carries the surface,
//! and the reconstruction that turns per-particle values back into a level set.
//!
//! **Target** `s_i` ([`surface_distance`]): the signed distance from particle `i` to the
//! Zhu–Bridson zero isoline (drawn on the reference grid `dx = d/4`), in metres, negative
//! inside, clipped at `±S_CLIP · d`. Callers divide by `d`: the model file stores it in units
//! of `d`, so one model serves any spacing.
//!
//! **Reconstruction** ([`splat_grid`]): `φ(x) = min(band, min_i (|x − x_i| + v_i))` with
//! `v_i = s_i` (metres) — the union of discs of radius `−v_i` around the particles, what a GPU
//! draws as point sprites with a depth test. With the exact `s_i` the discs are tangent to
//! the true surface from inside, so their envelope is the surface. Each particle is splatted
//! onto the grid nodes where it can matter:
//! - particles with `v_i ≥ −gate` (the narrow band, gated by the values themselves) onto
//!   every node within `band − v_i`, where their term is below the clamp `band`: those nodes
//!   hold the exact clamped min over all such particles;
//! - deeper particles only onto the nodes within `core` of themselves, where their term is
//!   below `core − gate < 0`: enough to mark the interior as inside (particles are `d`
//!   apart, so discs of radius `core ≥ d` cover it), at a fraction of the cost.
//!
//! Nodes no splat reaches hold `+band` (outside). The min is exact in floating point and
//! order-independent, so the field is bit-identical for any thread count.

use crate::contour::{self, Polyline};
use crate::error::{invalid, Result};
use crate::levelset::{self, check_positions, GridSpec, Radius};
use crate::neighbors::bounds;
use rayon::prelude::*;

/// Clip of the target, in units of d: deeper particles carry `−S_CLIP`.
pub const S_CLIP: f64 = 3.5;
/// Particles with `s ≥ −GATE` (units of d) are splatted exactly (the narrow band).
pub const GATE: f64 = 2.0;
/// Deeper particles are splatted within `CORE` (units of d) of themselves.
pub const CORE: f64 = 1.0;
/// The field is clamped at `+BAND` (units of d) outside.
pub const BAND: f64 = 1.0;

/// The signed distance (metres) from every particle to the Zhu–Bridson zero isoline of the
/// particles (radius `radius`, kernel radius `r_big`, metres), drawn on a grid of spacing
/// `dx` over the particles' bounds; clipped at `±clip` (metres). Negative where the
/// particle's own `φ_ZB` is negative (inside; every particle of a fluid in practice).
pub fn surface_distance(positions: &[[f64; 2]], radius: f64, r_big: f64, dx: f64, clip: f64) -> Result<Vec<f64>> {
    check_positions(positions)?;
    for (name, v) in [("radius", radius), ("R", r_big), ("dx", dx), ("clip", clip)] {
        if !(v.is_finite() && v > 0.0) {
            return Err(invalid(format!("{name} must be a positive finite length, got {v}")));
        }
    }
    if positions.is_empty() {
        return Ok(Vec::new());
    }
    let (lo, hi) = bounds(positions);
    let pad = r_big + 2.0 * dx;
    let origin = [lo[0] - pad, lo[1] - pad];
    let nx = ((hi[0] - lo[0] + 2.0 * pad) / dx).ceil() as usize + 1;
    let ny = ((hi[1] - lo[1] + 2.0 * pad) / dx).ceil() as usize + 1;
    let grid = GridSpec { origin, dx, ny, nx };
    grid.validate()?;
    let field = levelset::zhu_bridson_grid(positions, Radius::Uniform(radius), r_big, grid)?;
    let lines = contour::isolines(&field, grid, 0.0)?;
    let inside = levelset::zhu_bridson_particles(positions, Radius::Uniform(radius), r_big)?;
    let index = SegmentIndex::new(&lines, lo, hi, clip);
    Ok(positions
        .par_iter()
        .zip(inside.par_iter())
        .map(|(p, phi)| {
            let dist = index.nearest(*p).min(clip);
            if *phi < 0.0 {
                -dist
            } else {
                dist
            }
        })
        .collect())
}

/// Segments bucketed into square cells of side `cell` (≥ the query radius): a query looks
/// at the 3×3 cells around its own.
struct SegmentIndex {
    origin: [f64; 2],
    cell: f64,
    nx: usize,
    ny: usize,
    /// CSR: cell → segments.
    start: Vec<u32>,
    segs: Vec<[[f64; 2]; 2]>,
}

impl SegmentIndex {
    fn new(lines: &[Polyline], lo: [f64; 2], hi: [f64; 2], cell: f64) -> Self {
        let origin = [lo[0] - cell, lo[1] - cell];
        let nx = ((hi[0] - lo[0]) / cell).ceil() as usize + 3;
        let ny = ((hi[1] - lo[1]) / cell).ceil() as usize + 3;
        let cell_of = |p: [f64; 2]| -> Option<usize> {
            let i = ((p[0] - origin[0]) / cell).floor();
            let j = ((p[1] - origin[1]) / cell).floor();
            (i >= 0.0 && j >= 0.0 && (i as usize) < nx && (j as usize) < ny).then(|| j as usize * nx + i as usize)
        };
        // A segment is shorter than a cell (it lies in one grid cell of dx ≤ cell), so the
        // cell of its midpoint, searched 3×3 around a query, finds it within `cell`.
        let mut keyed: Vec<(usize, [[f64; 2]; 2])> = Vec::new();
        for line in lines {
            for w in line.windows(2) {
                let mid = [(w[0][0] + w[1][0]) * 0.5, (w[0][1] + w[1][1]) * 0.5];
                if let Some(c) = cell_of(mid) {
                    keyed.push((c, [w[0], w[1]]));
                }
            }
        }
        keyed.sort_by_key(|(c, _)| *c);
        let mut start = vec![0u32; nx * ny + 1];
        for (c, _) in &keyed {
            start[c + 1] += 1;
        }
        for k in 0..nx * ny {
            start[k + 1] += start[k];
        }
        SegmentIndex {
            origin,
            cell,
            nx,
            ny,
            start,
            segs: keyed.into_iter().map(|(_, s)| s).collect(),
        }
    }

    /// Distance to the nearest segment in the 3×3 cells around `q` (∞ when there is none).
    fn nearest(&self, q: [f64; 2]) -> f64 {
        let ci = ((q[0] - self.origin[0]) / self.cell).floor() as isize;
        let cj = ((q[1] - self.origin[1]) / self.cell).floor() as isize;
        let mut best = f64::INFINITY;
        for j in cj - 1..=cj + 1 {
            for i in ci - 1..=ci + 1 {
                if i < 0 || j < 0 || i as usize >= self.nx || j as usize >= self.ny {
                    continue;
                }
                let c = j as usize * self.nx + i as usize;
                for s in &self.segs[self.start[c] as usize..self.start[c + 1] as usize] {
                    best = best.min(point_segment(q, s[0], s[1]));
                }
            }
        }
        best
    }
}

fn point_segment(q: [f64; 2], a: [f64; 2], b: [f64; 2]) -> f64 {
    let (ex, ey) = (b[0] - a[0], b[1] - a[1]);
    let (qx, qy) = (q[0] - a[0], q[1] - a[1]);
    let len2 = ex * ex + ey * ey;
    let t = if len2 > 0.0 {
        ((qx * ex + qy * ey) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    let (dx, dy) = (qx - t * ex, qy - t * ey);
    (dx * dx + dy * dy).sqrt()
}

/// Lengths of the splat reconstruction, metres (see the module docs), and the unit of the
/// per-particle values it is given (`unit` metres each: `d` for the model's `s_i / d`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SplatSettings {
    /// Metres per unit of the values (the spacing `d`).
    pub unit: f64,
    /// Particles with value `≥ −gate` are splatted exactly.
    pub gate: f64,
    /// Deeper particles are splatted within `core` of themselves.
    pub core: f64,
    /// Clamp of the field outside.
    pub band: f64,
}

impl SplatSettings {
    /// The defaults (`GATE`, `CORE`, `BAND`) at particle spacing `d` (metres).
    pub fn for_spacing(d: f64) -> Self {
        SplatSettings {
            unit: d,
            gate: GATE * d,
            core: CORE * d,
            band: BAND * d,
        }
    }

    pub fn validate(&self) -> Result<()> {
        for (name, v) in [
            ("unit", self.unit),
            ("gate", self.gate),
            ("core", self.core),
            ("band", self.band),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(invalid(format!(
                    "splat {name} must be a positive finite length, got {v}"
                )));
            }
        }
        Ok(())
    }
}

/// The splat field plus what it cost.
#[derive(Clone, Debug)]
pub struct Splat {
    /// Row-major `(ny, nx)` field, metres, at most `band`.
    pub field: Vec<f64>,
    /// Particles splatted exactly (value `≥ −gate`): the narrow band's gate.
    pub gated: usize,
}

/// Rows per parallel strip of the splat.
const STRIP: usize = 32;

/// `φ(x) = min(band, min_i (|x − x_i| + value_i))` on `grid` (values in metres, the
/// particles' `s_i` plus any offset), splatted as the module docs say.
pub fn splat_grid(positions: &[[f64; 2]], value: &[f64], settings: SplatSettings, grid: GridSpec) -> Result<Splat> {
    check_positions(positions)?;
    grid.validate()?;
    settings.validate()?;
    if value.len() != positions.len() {
        return Err(invalid(format!(
            "{} values for {} particles",
            value.len(),
            positions.len()
        )));
    }
    if let Some(i) = value.iter().position(|v| !v.is_finite()) {
        return Err(invalid(format!(
            "values must be finite; element ({i},) is {}",
            value[i]
        )));
    }
    let SplatSettings { gate, core, band, .. } = settings;
    let (nx, ny, dx) = (grid.nx, grid.ny, grid.dx);
    let reach = |v: f64| if v >= -gate { band - v } else { core };
    // Particles bucketed by the strips their splat rows touch (CSR, in particle order).
    let n_strips = ny.div_ceil(STRIP);
    let row_range = |i: usize| -> Option<(usize, usize)> {
        let rad = reach(value[i]);
        let y = positions[i][1] - grid.origin[1];
        let j0 = ((y - rad) / dx).ceil().max(0.0);
        let j1 = ((y + rad) / dx).floor().min(ny as f64 - 1.0);
        (j0 <= j1).then_some((j0 as usize, j1 as usize))
    };
    let mut count = vec![0u32; n_strips + 1];
    for i in 0..positions.len() {
        if let Some((j0, j1)) = row_range(i) {
            for s in j0 / STRIP..=j1 / STRIP {
                count[s + 1] += 1;
            }
        }
    }
    for s in 0..n_strips {
        count[s + 1] += count[s];
    }
    let mut fill = count.clone();
    let mut members = vec![0u32; count[n_strips] as usize];
    for i in 0..positions.len() {
        if let Some((j0, j1)) = row_range(i) {
            for s in j0 / STRIP..=j1 / STRIP {
                members[fill[s] as usize] = i as u32;
                fill[s] += 1;
            }
        }
    }
    let mut field = vec![band; nx * ny];
    field.par_chunks_mut(STRIP * nx).enumerate().for_each(|(s, rows)| {
        let jbase = s * STRIP;
        let jend = jbase + rows.len() / nx;
        for &i in &members[count[s] as usize..count[s + 1] as usize] {
            let (p, v) = (positions[i as usize], value[i as usize]);
            let rad = reach(v);
            let (px, py) = (p[0] - grid.origin[0], p[1] - grid.origin[1]);
            let j0 = (((py - rad) / dx).ceil().max(0.0) as usize).max(jbase);
            let j1 = (((py + rad) / dx).floor().min(ny as f64 - 1.0) as usize).min(jend - 1);
            let i0 = ((px - rad) / dx).ceil().max(0.0) as usize;
            let i1x = ((px + rad) / dx).floor().min(nx as f64 - 1.0);
            if i1x < 0.0 {
                continue;
            }
            let i1 = i1x as usize;
            let r2 = rad * rad;
            for j in j0..=j1 {
                let ddy = j as f64 * dx - py;
                let row = &mut rows[(j - jbase) * nx..(j - jbase + 1) * nx];
                for (ii, node) in row.iter_mut().enumerate().take(i1 + 1).skip(i0) {
                    let ddx = ii as f64 * dx - px;
                    let d2 = ddx * ddx + ddy * ddy;
                    if d2 < r2 {
                        let t = d2.sqrt() + v;
                        if t < *node {
                            *node = t;
                        }
                    }
                }
            }
        }
    });
    let gated = value.iter().filter(|v| **v >= -gate).count();
    Ok(Splat { field, gated })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn lattice_disk(center: [f64; 2], r: f64, d: f64) -> Vec<[f64; 2]> {
        let n = (r / d).ceil() as i64;
        let mut out = Vec::new();
        for j in -n..=n {
            for i in -n..=n {
                let p = [center[0] + i as f64 * d, center[1] + j as f64 * d];
                if ((p[0] - center[0]).powi(2) + (p[1] - center[1]).powi(2)).sqrt() <= r {
                    out.push(p);
                }
            }
        }
        out
    }

    #[test]
    fn distance_to_the_zb_isoline_of_a_disk_is_its_depth() {
        // Against a brute force over every segment of the ZB isolines (the definition), and
        // against the geometry: the ZB isoline of a lattice disk of radius ρ lies about
        // r = d/2 beyond its outer particles, so a particle at depth t has s ≈ −(t + r).
        let d = 0.02;
        let (r, rb, dx, clip) = (0.5 * d, 2.0 * d, 0.25 * d, S_CLIP * d);
        let pts = lattice_disk([0.5, 0.5], 0.2, d);
        let s = surface_distance(&pts, r, rb, dx, clip).unwrap();
        let grid = GridSpec {
            origin: [0.2, 0.2],
            dx,
            ny: 241,
            nx: 241,
        };
        let field = levelset::zhu_bridson_grid(&pts, Radius::Uniform(r), rb, grid).unwrap();
        let lines = contour::isolines(&field, grid, 0.0).unwrap();
        let centre = pts
            .iter()
            .position(|p| (p[0] - 0.5).abs() < 1e-9 && (p[1] - 0.5).abs() < 1e-9)
            .unwrap();
        assert_eq!(s[centre], -clip, "the centre is deeper than the clip");
        for (p, si) in pts.iter().zip(&s) {
            let brute = lines
                .iter()
                .flat_map(|l| l.windows(2).map(|w| point_segment(*p, w[0], w[1])))
                .fold(f64::INFINITY, f64::min)
                .min(clip);
            assert!((si + brute).abs() < 1e-6 * d, "{si} vs brute force {brute}");
            let depth = 0.2 - ((p[0] - 0.5).powi(2) + (p[1] - 0.5).powi(2)).sqrt();
            let want = -(depth + r).min(clip);
            assert!((si - want).abs() < d, "at depth {depth}: {si} vs {want}");
        }
    }

    #[test]
    fn splat_of_exact_distances_of_a_circle_draws_the_circle() {
        // Points inside a circle of radius ρ carrying −(ρ − |x − c|): the splat's zero
        // isoline is the circle itself (the discs are tangent to it).
        let d = 0.02;
        let (c, rho) = ([0.5, 0.5], 0.2);
        let pts = lattice_disk(c, rho - 0.25 * d, d);
        let v: Vec<f64> = pts
            .iter()
            .map(|p| -(rho - ((p[0] - c[0]).powi(2) + (p[1] - c[1]).powi(2)).sqrt()).min(S_CLIP * d))
            .collect();
        let dx = 0.5 * d;
        let grid = GridSpec {
            origin: [0.0, 0.0],
            dx,
            ny: 101,
            nx: 101,
        };
        let sp = splat_grid(&pts, &v, SplatSettings::for_spacing(d), grid).unwrap();
        let lines = contour::isolines(&sp.field, grid, 0.0).unwrap();
        assert_eq!(lines.len(), 1);
        for q in &lines[0] {
            let r = ((q[0] - c[0]).powi(2) + (q[1] - c[1]).powi(2)).sqrt();
            assert!((r - rho).abs() < 0.1 * d, "isoline point at radius {r}, want {rho}");
        }
        assert!(
            sp.gated < pts.len() / 2,
            "the gate keeps only the band: {} of {}",
            sp.gated,
            pts.len()
        );
    }

    #[test]
    fn splat_equals_the_brute_force_min_where_it_is_exact() {
        let d = 0.02;
        let pts = lattice_disk([0.3, 0.3], 0.1, d);
        let v: Vec<f64> = pts
            .iter()
            .enumerate()
            .map(|(i, _)| -(((i * 7919) % 100) as f64) / 100.0 * 3.0 * d)
            .collect();
        let grid = GridSpec {
            origin: [0.1, 0.1],
            dx: 0.3 * d,
            ny: 70,
            nx: 80,
        };
        let st = SplatSettings::for_spacing(d);
        let sp = splat_grid(&pts, &v, st, grid).unwrap();
        for j in 0..grid.ny {
            for i in 0..grid.nx {
                // The min over the terms each particle is splatted with (module docs), in
                // the splat's own arithmetic (offsets from the grid origin).
                let mut want = st.band;
                for (p, vi) in pts.iter().zip(&v) {
                    let (px, py) = (p[0] - grid.origin[0], p[1] - grid.origin[1]);
                    let (ddx, ddy) = (i as f64 * grid.dx - px, j as f64 * grid.dx - py);
                    let r = (ddx * ddx + ddy * ddy).sqrt();
                    let reach = if *vi >= -st.gate { st.band - vi } else { st.core };
                    if r < reach {
                        want = want.min(r + vi);
                    }
                }
                assert_eq!(sp.field[j * grid.nx + i], want, "node ({j}, {i})");
            }
        }
    }

    #[test]
    fn bad_values_are_refused() {
        let g = GridSpec {
            origin: [0.0, 0.0],
            dx: 0.01,
            ny: 4,
            nx: 4,
        };
        let st = SplatSettings::for_spacing(0.02);
        assert!(splat_grid(&[[0.0, 0.0]], &[f64::NAN], st, g)
            .unwrap_err()
            .to_string()
            .contains("finite"));
        assert!(splat_grid(&[[0.0, 0.0]], &[], st, g).is_err());
        let bad = SplatSettings { gate: 0.0, ..st };
        assert!(splat_grid(&[[0.0, 0.0]], &[0.0], bad, g)
            .unwrap_err()
            .to_string()
            .contains("gate"));
        assert!(surface_distance(&[[0.0, 0.0]], 0.01, -1.0, 0.005, 0.07).is_err());
    }
}
