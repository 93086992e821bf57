//! Narrow-band level set (design.md §7): the centroid-form field (Zhu–Bridson when the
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

use crate::contour::{cell_row_segments, edge_nodes, interpolate, link, Polyline};
use crate::error::{invalid, Result};
use crate::levelset::{any_non_finite, centroid_row_span, check_positions, first_non_finite, GridSpec, RowScratch};
use crate::neighbors::PointIndex;
use rayon::prelude::*;
use rustc_hash::FxHashMap;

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

/// The narrow-band field of particles carrying `value[i] + offset_c` (metres; `−r_i` and 0
/// for Zhu–Bridson), evaluated within `band` metres of the particles with `near[i]`.
pub fn narrowband_grid(
    positions: &[[f64; 2]],
    value: &[f64],
    near: &[bool],
    r_big: f64,
    band: f64,
    grid: GridSpec,
    offset_c: f64,
) -> Result<NarrowBand> {
    check_positions(positions)?;
    check_inputs(positions.len(), value, near, r_big, band, &grid, offset_c)?;
    let index = PointIndex::new(positions, r_big);
    let sorted_value: Vec<f64> = index.order.iter().map(|&i| value[i as usize] + offset_c).collect();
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

/// The inputs other than the positions (whose finiteness each caller checks where it reads
/// them): `n` particles.
fn check_inputs(
    n: usize,
    value: &[f64],
    near: &[bool],
    r_big: f64,
    band: f64,
    grid: &GridSpec,
    offset_c: f64,
) -> Result<()> {
    grid.validate()?;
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
    if let Some(i) = first_non_finite(value) {
        return Err(invalid(format!("values must be finite; particle {i} is {}", value[i])));
    }
    if !offset_c.is_finite() {
        return Err(invalid("offset_c must be finite"));
    }
    Ok(())
}

/// Narrow-band isolines plus what they cost.
#[derive(Clone, Debug)]
pub struct BandIsolines {
    /// The level-`level` isolines, as [`crate::contour::isolines`] gives them on the full grid.
    pub lines: Vec<Polyline>,
    /// Tiles evaluated (of `TILE × TILE` cells each) and in all.
    pub tiles: usize,
    pub tiles_total: usize,
    /// Nodes evaluated exactly.
    pub nodes: usize,
    /// Particles the gate marked, and particles indexed (those that can reach a band tile).
    pub gated: usize,
    pub indexed: usize,
}

/// Cells per side of a narrow-band tile.
pub const TILE: usize = 16;

/// The isolines of the centroid-form field (as [`narrowband_grid`]) computed only in the
/// tiles of `TILE × TILE` cells that meet the band around the gated particles: the field is
/// evaluated exactly on those tiles (equal to the full grid up to the rounding of
/// a different summation order: only the particles near band tiles are indexed), marching squares runs
/// on their cells, and the pieces are linked through the edges the tiles share. A tile the
/// band misses holds no sign change when the gate is right (any sign change has both nodes
/// within `band` of a gated particle), so it is never touched: the work grows with the
/// surface. What still grows with `N` is one pass over the gate and the positions to find
/// the particles that can reach a band tile; only those are indexed.
#[allow(clippy::too_many_arguments)]
pub fn narrowband_isolines(
    positions: &[[f64; 2]],
    value: &[f64],
    near: &[bool],
    r_big: f64,
    band: f64,
    grid: GridSpec,
    offset_c: f64,
    level: f64,
) -> Result<BandIsolines> {
    // Positions are checked for finiteness in the picking pass below, which reads them anyway.
    check_inputs(positions.len(), value, near, r_big, band, &grid, offset_c)?;
    if !level.is_finite() {
        return Err(invalid("level must be finite"));
    }
    let (nx, ny, dx) = (grid.nx, grid.ny, grid.dx);
    let (ntx, nty) = tile_counts(nx.max(2), ny.max(2));
    let empty = |gated| BandIsolines {
        lines: Vec::new(),
        tiles: 0,
        tiles_total: ntx * nty,
        nodes: 0,
        gated,
        indexed: 0,
    };
    if nx < 2 || ny < 2 {
        return Ok(empty(near.iter().filter(|&&g| g).count()));
    }
    let tile_w = TILE as f64 * dx;
    // Tiles whose cells meet the box of a gated particle's band disc.
    let mut marked = vec![false; ntx * nty];
    let mut gated = 0usize;
    let cell_range = |lo: f64, hi: f64, o: f64, ncell: usize| -> Option<(usize, usize)> {
        // Cells [a, b] holding nodes in [lo, hi]: node k is in cells k−1 and k.
        let a = ((lo - o) / dx).ceil() - 1.0;
        let b = ((hi - o) / dx).floor();
        let (a, b) = (a.max(0.0), b.min(ncell as f64 - 1.0));
        (a <= b).then_some((a as usize, b as usize))
    };
    for (p, _) in positions.iter().zip(near).filter(|(_, &g)| g) {
        gated += 1;
        let (Some((ca, cb)), Some((ra, rb))) = (
            cell_range(p[0] - band, p[0] + band, grid.origin[0], nx - 1),
            cell_range(p[1] - band, p[1] + band, grid.origin[1], ny - 1),
        ) else {
            continue;
        };
        for tj in ra / TILE..=rb / TILE {
            for ti in ca / TILE..=cb / TILE {
                marked[tj * ntx + ti] = true;
            }
        }
    }
    let tiles: Vec<(usize, usize)> = (0..nty)
        .flat_map(|tj| (0..ntx).map(move |ti| (tj, ti)))
        .filter(|&(tj, ti)| marked[tj * ntx + ti])
        .collect();
    if tiles.is_empty() {
        return Ok(empty(gated));
    }
    // The particles within R of a marked tile: those in a tile within k tiles of one.
    let k = (r_big / tile_w).ceil() as isize;
    let mut reach = vec![false; ntx * nty];
    for &(tj, ti) in &tiles {
        let (tj, ti) = (tj as isize, ti as isize);
        for a in (tj - k).max(0)..=(tj + k).min(nty as isize - 1) {
            for b in (ti - k).max(0)..=(ti + k).min(ntx as isize - 1) {
                reach[a as usize * ntx + b as usize] = true;
            }
        }
    }
    let inv_tile_w = 1.0 / tile_w;
    // Tile coordinates shifted by k + 1, so the floor is a truncation (`f64::floor` is a libm
    // call on baseline x86-64): tile tx = ⌊ux⌋ − (k + 1) lies in [−k, ntx − 1 + k] exactly when
    // ux ∈ [1, ntx + 2k + 1).
    let shift = (k + 1) as f64;
    let (ux_max, uy_max) = ((ntx as isize + 2 * k + 1) as f64, (nty as isize + 2 * k + 1) as f64);
    let picks = |p: &[f64; 2]| -> bool {
        let ux = (p[0] - grid.origin[0]) * inv_tile_w + shift;
        let uy = (p[1] - grid.origin[1]) * inv_tile_w + shift;
        // Beyond k tiles outside the grid no node is within R; nearer, the clamped border
        // tile's reach covers everything the particle can touch.
        if !(ux >= 1.0 && uy >= 1.0 && ux < ux_max && uy < uy_max) {
            return false;
        }
        let tx = (ux as usize).saturating_sub(k as usize + 1).min(ntx - 1);
        let ty = (uy as usize).saturating_sub(k as usize + 1).min(nty - 1);
        reach[ty * ntx + tx]
    };
    // Chunks of particles, each into its own list, checking the positions' finiteness on the
    // way (one read of the positions instead of two).
    const PICK_CHUNK: usize = 1 << 14;
    let picked: Vec<(Vec<u32>, bool)> = positions
        .par_chunks(PICK_CHUNK)
        .enumerate()
        .map(|(c, ps)| {
            let base = (c * PICK_CHUNK) as u32;
            let mut mine = Vec::new();
            let mut bad = false;
            for (k, p) in (0u32..).zip(ps) {
                bad |= any_non_finite(p);
                if picks(p) {
                    mine.push(base + k);
                }
            }
            (mine, bad)
        })
        .collect();
    if picked.iter().any(|(_, bad)| *bad) {
        check_positions(positions)?;
    }
    let picked: Vec<u32> = picked.into_iter().flat_map(|(v, _)| v).collect();
    let pts: Vec<[f64; 2]> = picked.iter().map(|&i| positions[i as usize]).collect();
    let index = PointIndex::new(&pts, r_big);
    let sorted_value: Vec<f64> = index
        .order
        .iter()
        .map(|&s| value[picked[s as usize] as usize] + offset_c)
        .collect();

    // Each tile: exact nodes, then marching squares on its cells with whole-grid edge ids.
    let pieces: Vec<(Piece, usize)> = tiles
        .par_iter()
        .map_init(RowScratch::default, |scratch, &(tj, ti)| {
            let t = TileNodes::of(tj, ti, nx, ny);
            let mut vals = vec![0.0f64; t.len()];
            for (r, row) in vals.chunks_mut(t.width()).enumerate() {
                centroid_row_span(
                    &index,
                    &sorted_value,
                    &grid,
                    t.j0 + r,
                    t.i0,
                    t.i1 + 1,
                    r_big,
                    scratch,
                    row,
                );
            }
            let n = vals.len();
            (tile_piece(&vals, t, &grid, level), n)
        })
        .collect();
    let nodes = pieces.iter().map(|(_, n)| n).sum();
    Ok(BandIsolines {
        lines: link_pieces(pieces.into_iter().map(|(p, _)| p)),
        tiles: tiles.len(),
        tiles_total: ntx * nty,
        nodes,
        gated,
        indexed: pts.len(),
    })
}

/// The nodes of tile `(tj, ti)` (of `TILE × TILE` cells): rows `j0..=j1`, columns `i0..=i1`.
#[derive(Clone, Copy, Debug)]
pub(crate) struct TileNodes {
    pub j0: usize,
    pub i0: usize,
    pub j1: usize,
    pub i1: usize,
}

impl TileNodes {
    pub(crate) fn of(tj: usize, ti: usize, nx: usize, ny: usize) -> Self {
        let (j0, i0) = (tj * TILE, ti * TILE);
        TileNodes {
            j0,
            i0,
            j1: (j0 + TILE).min(ny - 1),
            i1: (i0 + TILE).min(nx - 1),
        }
    }

    pub(crate) fn width(&self) -> usize {
        self.i1 - self.i0 + 1
    }

    pub(crate) fn len(&self) -> usize {
        (self.j1 - self.j0 + 1) * self.width()
    }
}

/// Tiles per row and per column of a grid of `(ny, nx)` nodes (at least 2 each).
pub(crate) fn tile_counts(nx: usize, ny: usize) -> (usize, usize) {
    ((nx - 1).div_ceil(TILE), (ny - 1).div_ceil(TILE))
}

/// A tile's share of the isolines: its segments (whole-grid edge ids) and their crossings.
pub(crate) type Piece = (Vec<(u64, u64)>, Vec<(u64, [f64; 2])>);

/// Marching squares on the cells of one tile whose node values `vals` (row-major, the
/// tile's width) are given.
pub(crate) fn tile_piece(vals: &[f64], t: TileNodes, grid: &GridSpec, level: f64) -> Piece {
    let (nx, ny, w) = (grid.nx, grid.ny, t.width());
    let mut segs = Vec::new();
    for r in 0..t.j1 - t.j0 {
        let (r0, r1) = (&vals[r * w..(r + 1) * w], &vals[(r + 1) * w..(r + 2) * w]);
        cell_row_segments(r0, r1, t.j0 + r, t.i0, nx, ny, level, |a, b| segs.push((a, b)));
    }
    let node = |j: usize, i: usize| vals[(j - t.j0) * w + (i - t.i0)];
    let mut points = Vec::with_capacity(2 * segs.len());
    for &(a, b) in &segs {
        for e in [a, b] {
            let ((ja, ia), (jb, ib)) = edge_nodes(e, nx, ny);
            points.push((
                e,
                interpolate(node(ja, ia), node(jb, ib), grid.node(ja, ia), grid.node(jb, ib), level),
            ));
        }
    }
    (segs, points)
}

/// The polylines of tiles' pieces, linked through the edges neighbouring tiles share.
pub(crate) fn link_pieces(pieces: impl IntoIterator<Item = Piece>) -> Vec<Polyline> {
    let pieces: Vec<Piece> = pieces.into_iter().collect();
    let total: usize = pieces.iter().map(|p| p.0.len()).sum();
    let mut segments = Vec::with_capacity(total);
    let mut at: FxHashMap<u64, [f64; 2]> = FxHashMap::default();
    at.reserve(2 * total);
    for (segs, points) in pieces {
        segments.extend(segs);
        at.extend(points);
    }
    link(&segments, |e| at[&e])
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

    /// The particles, `(r, R)`, a d/2 grid and the gate: the particle's own φ (surface layers
    /// are above −0.4 d) or few neighbors.
    fn gated_scene() -> (Vec<[f64; 2]>, f64, f64, GridSpec, Vec<bool>) {
        let d = 0.01;
        let p = particles(d);
        let (r, r_big) = (0.5 * d, 2.0 * d);
        let g = GridSpec {
            origin: [0.0, 0.0],
            dx: d / 2.0,
            ny: 200,
            nx: 220,
        };
        let phi = zhu_bridson_particles(&p, Radius::Uniform(r), r_big).unwrap();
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
        (p, r, r_big, g, near)
    }

    #[test]
    fn band_around_surface_particles_reproduces_the_full_grid_signs_and_values() {
        let (p, r, r_big, g, near) = gated_scene();
        let full = zhu_bridson_grid(&p, Radius::Uniform(r), r_big, g).unwrap();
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

    #[test]
    fn tiled_band_isolines_equal_the_full_grid_isolines() {
        use crate::contour::isolines;
        let (p, r, r_big, g, near) = gated_scene();
        let full = isolines(&zhu_bridson_grid(&p, Radius::Uniform(r), r_big, g).unwrap(), g, 0.0).unwrap();
        let nb = narrowband_isolines(&p, &vec![-r; p.len()], &near, r_big, r_big + g.dx, g, 0.0, 0.0).unwrap();
        assert!(nb.tiles < nb.tiles_total, "{} of {} tiles", nb.tiles, nb.tiles_total);
        let count = |ls: &[Polyline]| ls.iter().map(|l| l.len()).sum::<usize>();
        assert_eq!(nb.lines.len(), full.len());
        assert_eq!(count(&nb.lines), count(&full));
        // The same vertices (to rounding; loops may start elsewhere, and repeat their start).
        let mut a: Vec<[f64; 2]> = nb.lines.iter().flatten().copied().collect();
        let mut b: Vec<[f64; 2]> = full.iter().flatten().copied().collect();
        let key = |q: &[f64; 2]| ((q[0] * 1e7).round() as i64, (q[1] * 1e7).round() as i64);
        a.sort_by_key(key);
        b.sort_by_key(key);
        a.dedup_by_key(|q| key(q));
        b.dedup_by_key(|q| key(q));
        assert_eq!(a.len(), b.len());
        for (u, v) in a.iter().zip(&b) {
            assert!(
                (u[0] - v[0]).abs() < 1e-9 && (u[1] - v[1]).abs() < 1e-9,
                "{u:?} vs {v:?}"
            );
        }
        // Nothing gated: nothing evaluated, no lines.
        let none =
            narrowband_isolines(&p, &vec![-r; p.len()], &vec![false; p.len()], r_big, 0.03, g, 0.0, 0.0).unwrap();
        assert_eq!((none.tiles, none.nodes, none.lines.len()), (0, 0, 0));
        // Non-finite positions are found in the picking pass, gated or not, and named.
        for (k, gate) in [(3usize, true), (p.len() - 2, false)] {
            let mut q = p.clone();
            q[k][1] = f64::NAN;
            let mut near = near.clone();
            near[k] = gate;
            let err = narrowband_isolines(&q, &vec![-r; q.len()], &near, r_big, 0.03, g, 0.0, 0.0).unwrap_err();
            assert!(err.to_string().contains(&format!("particle {k}")), "{err}");
        }
    }
}
