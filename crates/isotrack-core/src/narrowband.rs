//! Narrow-band level set (DESIGN §7): the centroid-form field (Zhu–Bridson when the
//! per-particle values are `−r`, the learned reconstruction `M` when they are `φ̂ + c`) is
//! evaluated only at the grid nodes within `band` metres of particles that a per-particle
//! gate marks as near the surface; every other node only gets its sign: `−R` inside the
//! fluid, `+R` outside.
//!
//! Band nodes are evaluated by the same row evaluator as the full grid, so their values are
//! bit-identical to it. Each row is a sequence of band intervals and gaps; a gap holds no
//! zero crossing when the band is wide enough (any two adjacent nodes of different sign
//! would lie within `dx` of the isoline), so its sign is read from one exact evaluation at
//! its first node (a "probe"). The isolines then equal the full-grid ones whenever every
//! point of the isoline lies within `band − dx` of a gated particle. The work grows with
//! the gated particles and the rows (∝ √N in 2D), not with the area; what remains
//! proportional to the area is writing the dense output, and to N the index and the gate.

use crate::error::{invalid, Result};
use crate::levelset::{centroid_row_span, check_positions, GridSpec, RowScratch};
use crate::neighbors::PointIndex;
use rayon::prelude::*;

/// A narrow-band field plus what it cost.
#[derive(Clone, Debug)]
pub struct NarrowBand {
    /// Row-major `(ny, nx)` field: exact in the band, `±R` elsewhere.
    pub field: Vec<f64>,
    /// Nodes evaluated exactly (the band).
    pub band_nodes: usize,
    /// Gap probes (one exact evaluation per run of non-band nodes).
    pub probes: usize,
    /// Particles the gate marked as near the surface.
    pub gated: usize,
}

/// The narrow-band field of particles carrying `value[i] + offset` (metres; `−r_i` and 0
/// for Zhu–Bridson), evaluated within `band` metres of the particles with `near[i]`.
pub fn narrowband_grid(
    positions: &[[f64; 2]],
    value: &[f64],
    near: &[bool],
    r_big: f64,
    band: f64,
    grid: GridSpec,
    offset: f64,
) -> Result<NarrowBand> {
    check_positions(positions)?;
    grid.validate()?;
    let n = positions.len();
    if !(r_big.is_finite() && r_big > 0.0) {
        return Err(invalid(format!("R must be a positive finite length, got {r_big}")));
    }
    if !(band.is_finite() && band >= 0.0) {
        return Err(invalid(format!(
            "band must be a non-negative finite length, got {band}"
        )));
    }
    if value.len() != n || near.len() != n {
        return Err(invalid(format!(
            "values ({}) and gate ({}) must have one entry per particle ({n})",
            value.len(),
            near.len()
        )));
    }
    if let Some(i) = value.iter().position(|v| !v.is_finite()) {
        return Err(invalid(format!("values must be finite; particle {i} is {}", value[i])));
    }
    if !offset.is_finite() {
        return Err(invalid("offset must be finite"));
    }
    let index = PointIndex::new(positions, r_big);
    let sorted_value: Vec<f64> = index.order.iter().map(|&i| value[i as usize] + offset).collect();
    let (nx, ny, dx) = (grid.nx, grid.ny, grid.dx);

    // Band intervals per row, bucketed by a counting sort over rows (two passes).
    let gated: Vec<[f64; 2]> = positions
        .iter()
        .zip(near)
        .filter(|(_, &g)| g)
        .map(|(p, _)| *p)
        .collect();
    let rows_of = |p: &[f64; 2]| -> Option<(usize, usize)> {
        let ja = ((p[1] - band - grid.origin[1]) / dx).ceil().max(0.0);
        let jb = ((p[1] + band - grid.origin[1]) / dx).floor().min(ny as f64 - 1.0);
        (ja <= jb).then_some((ja as usize, jb as usize))
    };
    let span_of = |p: &[f64; 2], j: usize| -> Option<(u32, u32)> {
        let dy = grid.origin[1] + j as f64 * dx - p[1];
        let w2 = band * band - dy * dy;
        if w2 < 0.0 {
            return None;
        }
        let w = w2.sqrt();
        let ia = ((p[0] - w - grid.origin[0]) / dx).ceil().max(0.0);
        let ib = ((p[0] + w - grid.origin[0]) / dx).floor().min(nx as f64 - 1.0);
        (ia <= ib).then_some((ia as u32, ib as u32 + 1))
    };
    let mut row_start = vec![0u32; ny + 1];
    for p in &gated {
        if let Some((ja, jb)) = rows_of(p) {
            for j in ja..=jb {
                if span_of(p, j).is_some() {
                    row_start[j + 1] += 1;
                }
            }
        }
    }
    for j in 0..ny {
        row_start[j + 1] += row_start[j];
    }
    let mut spans = vec![(0u32, 0u32); row_start[ny] as usize];
    let mut cursor = row_start.clone();
    for p in &gated {
        if let Some((ja, jb)) = rows_of(p) {
            for j in ja..=jb {
                if let Some(s) = span_of(p, j) {
                    spans[cursor[j] as usize] = s;
                    cursor[j] += 1;
                }
            }
        }
    }

    let mut field = vec![0.0f64; nx * ny];
    let mut row_spans: Vec<&mut [(u32, u32)]> = Vec::with_capacity(ny);
    let mut rest = &mut spans[..];
    for j in 0..ny {
        let (a, b) = rest.split_at_mut((row_start[j + 1] - row_start[j]) as usize);
        row_spans.push(a);
        rest = b;
    }
    let (band_nodes, probes) = field
        .par_chunks_mut(nx)
        .zip(row_spans.into_par_iter())
        .enumerate()
        .map_init(RowScratch::default, |scratch, (j, (row, spans))| {
            spans.sort_unstable();
            let (mut evaluated, mut probes) = (0usize, 0usize);
            let mut fill_gap = |row: &mut [f64], g0: usize, g1: usize, scratch: &mut RowScratch| {
                if g0 >= g1 {
                    return;
                }
                let mut v = [0.0];
                centroid_row_span(&index, &sorted_value, &grid, j, g0, g0 + 1, r_big, scratch, &mut v);
                probes += 1;
                let s = if v[0] < 0.0 { -r_big } else { r_big };
                row[g0..g1].iter_mut().for_each(|x| *x = s);
            };
            let mut next = 0usize; // first node not yet written
            let mut k = 0;
            while k < spans.len() {
                let (a, mut b) = (spans[k].0 as usize, spans[k].1 as usize);
                k += 1;
                while k < spans.len() && spans[k].0 as usize <= b {
                    b = b.max(spans[k].1 as usize);
                    k += 1;
                }
                let a = a.max(next);
                if a >= b {
                    continue;
                }
                fill_gap(row, next, a, scratch);
                centroid_row_span(&index, &sorted_value, &grid, j, a, b, r_big, scratch, &mut row[a..b]);
                evaluated += b - a;
                next = b;
            }
            fill_gap(row, next, nx, scratch);
            (evaluated, probes)
        })
        .reduce(|| (0, 0), |x, y| (x.0 + y.0, x.1 + y.1));
    Ok(NarrowBand {
        field,
        band_nodes,
        probes,
        gated: gated.len(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::levelset::{zhu_bridson_grid, zhu_bridson_particles, Radius};
    use rand::{Rng, SeedableRng};

    /// A jittered block with a hole, a droplet and a thin sheet.
    fn particles(d: f64) -> Vec<[f64; 2]> {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let mut v = Vec::new();
        for j in 0..40 {
            for i in 0..60 {
                let (x, y) = (0.1 + i as f64 * d, 0.1 + j as f64 * d);
                if ((x - 0.4f64).powi(2) + (y - 0.3f64).powi(2)).sqrt() < 0.08 {
                    continue;
                }
                v.push([x + rng.random_range(-0.1..0.1) * d, y + rng.random_range(-0.1..0.1) * d]);
            }
        }
        v.push([0.9, 0.8]);
        for i in 0..30 {
            v.push([0.1 + i as f64 * d, 0.7]);
        }
        v
    }

    #[test]
    fn band_around_surface_particles_reproduces_the_full_grid_signs_and_values() {
        let d = 0.01;
        let p = particles(d);
        let (r, r_big) = (0.5 * d, 2.0 * d);
        let g = GridSpec {
            origin: [0.0, 0.0],
            dx: d / 2.0,
            ny: 200,
            nx: 220,
        };
        let full = zhu_bridson_grid(&p, Radius::Uniform(r), r_big, g).unwrap();
        let phi = zhu_bridson_particles(&p, Radius::Uniform(r), r_big).unwrap();
        // Gate: the particle's own φ (surface layers are above −0.4 d) or few neighbours.
        let index = PointIndex::new(&p, 1.2 * d);
        let near: Vec<bool> = p
            .iter()
            .zip(&phi)
            .map(|(q, &f)| {
                let mut nb = 0;
                index.for_each_within(*q, 1.2 * d, |_, _| nb += 1);
                f > -0.42 * d || nb < 5
            })
            .collect();
        let value = vec![-r; p.len()];
        let nb = narrowband_grid(&p, &value, &near, r_big, r_big + g.dx, g, 0.0).unwrap();
        assert!(nb.band_nodes < full.len() / 3, "{} of {}", nb.band_nodes, full.len());
        for (k, (&a, &b)) in nb.field.iter().zip(&full).enumerate() {
            assert_eq!(a < 0.0, b < 0.0, "sign at node {k}: {a} vs {b}");
            if a.abs() != r_big {
                assert_eq!(a.to_bits(), b.to_bits(), "band value at node {k}");
            }
        }
        // Every sign change of the full grid has both its nodes in the band (exact values).
        for j in 0..g.ny {
            for i in 0..g.nx - 1 {
                let (a, b) = (full[j * g.nx + i], full[j * g.nx + i + 1]);
                if (a < 0.0) != (b < 0.0) {
                    assert_eq!(nb.field[j * g.nx + i], a);
                    assert_eq!(nb.field[j * g.nx + i + 1], b);
                }
            }
        }
    }

    #[test]
    fn empty_gate_gives_one_probe_per_row_and_bad_inputs_are_rejected() {
        let d = 0.01;
        let p = particles(d);
        let g = GridSpec {
            origin: [0.0, 0.0],
            dx: d,
            ny: 100,
            nx: 110,
        };
        let nb = narrowband_grid(&p, &vec![-0.005; p.len()], &vec![false; p.len()], 0.02, 0.03, g, 0.0).unwrap();
        assert_eq!(nb.band_nodes, 0);
        // One probe per row (rows start outside the fluid here), no exact values.
        assert_eq!(nb.probes, g.ny);
        assert!(nb.field.iter().all(|v| v.abs() == 0.02));
        assert!(narrowband_grid(&p, &[0.0], &[true], 0.02, 0.03, g, 0.0).is_err());
        assert!(narrowband_grid(&p, &vec![0.0; p.len()], &vec![true; p.len()], 0.02, -1.0, g, 0.0).is_err());
    }
}
