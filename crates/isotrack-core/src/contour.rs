//! Marching squares: the level-`c` isolines of a node field as polylines in world
//! coordinates (metres).
//!
//! A node is inside when its value is `< level`. Crossings are placed by linear
//! interpolation along cell edges; the two saddle cases are resolved by the cell-centre value
//! (the mean of the four corners). Segments are linked into polylines through the edges they
//! share: closed loops repeat their first point at the end; open curves occur only where an
//! isoline leaves the grid.

use crate::error::{invalid, Result};
use crate::levelset::{any_non_finite, GridSpec};
use rayon::prelude::*;
use rustc_hash::FxHashMap;

/// One polyline: vertices in world coordinates; closed loops end with their first point.
pub type Polyline = Vec<[f64; 2]>;

// Edge codes within a cell: 0 bottom (a–b), 1 right (b–c), 2 top (d–c), 3 left (a–d),
// with corners a = (j, i), b = (j, i+1), c = (j+1, i+1), d = (j+1, i).
const SEGMENTS: [&[(u8, u8)]; 16] = [
    &[],
    &[(3, 0)],
    &[(0, 1)],
    &[(3, 1)],
    &[(1, 2)],
    &[], // saddle a, c
    &[(0, 2)],
    &[(3, 2)],
    &[(2, 3)],
    &[(0, 2)],
    &[], // saddle b, d
    &[(1, 2)],
    &[(1, 3)],
    &[(0, 1)],
    &[(3, 0)],
    &[],
];

/// Global id of a cell edge: horizontal edges first (`ny·(nx−1)`), then vertical ones.
#[inline(always)]
fn edge_id(code: u8, j: usize, i: usize, nx: usize, ny: usize) -> u64 {
    let h = |j: usize, i: usize| (j * (nx - 1) + i) as u64;
    let v = |j: usize, i: usize| (ny * (nx - 1) + j * nx + i) as u64;
    match code {
        0 => h(j, i),
        1 => v(j, i + 1),
        2 => h(j + 1, i),
        _ => v(j, i),
    }
}

fn crossing(field: &[f64], g: &GridSpec, id: u64, level: f64) -> [f64; 2] {
    let nx = g.nx;
    let ((ja, ia), (jb, ib)) = edge_nodes(id, nx, g.ny);
    interpolate(
        field[ja * nx + ia],
        field[jb * nx + ib],
        g.node(ja, ia),
        g.node(jb, ib),
        level,
    )
}

/// The segments (as pairs of edge ids) of one row of cells.
fn row_segments(field: &[f64], nx: usize, ny: usize, j: usize, level: f64, out: &mut Vec<(u64, u64)>) {
    let r0 = &field[j * nx..(j + 1) * nx];
    let r1 = &field[(j + 1) * nx..(j + 2) * nx];
    cell_row_segments(r0, r1, j, 0, nx, ny, level, |a, b| out.push((a, b)));
}

/// The segments of the cells between node rows `j` (values `r0`) and `j + 1` (`r1`), whose
/// first node is at global column `i_base`: `emit(edge, edge)` per segment, with edge ids of
/// the whole `(ny, nx)` grid (so pieces of a grid evaluated tile by tile link up).
#[allow(clippy::too_many_arguments)]
#[inline]
pub(crate) fn cell_row_segments(
    r0: &[f64],
    r1: &[f64],
    j: usize,
    i_base: usize,
    nx: usize,
    ny: usize,
    level: f64,
    mut emit: impl FnMut(u64, u64),
) {
    for l in 0..r0.len().saturating_sub(1) {
        let (a, b, c, d) = (r0[l], r0[l + 1], r1[l + 1], r1[l]);
        let case = (a < level) as usize
            | ((b < level) as usize) << 1
            | ((c < level) as usize) << 2
            | ((d < level) as usize) << 3;
        if case == 0 || case == 15 {
            continue;
        }
        let segs: &[(u8, u8)] = match case {
            5 | 10 => {
                let centre_inside = (a + b + c + d) * 0.25 < level;
                // Inside corners connect through the centre when it is inside too.
                match (case, centre_inside) {
                    (5, true) | (10, false) => &[(0, 1), (2, 3)],
                    _ => &[(3, 0), (1, 2)],
                }
            }
            _ => SEGMENTS[case],
        };
        let i = i_base + l;
        for &(e0, e1) in segs {
            emit(edge_id(e0, j, i, nx, ny), edge_id(e1, j, i, nx, ny));
        }
    }
}

/// The crossing on a cell edge between node values `va` at `pa` and `vb` at `pb`.
#[inline]
pub(crate) fn interpolate(va: f64, vb: f64, pa: [f64; 2], pb: [f64; 2], level: f64) -> [f64; 2] {
    let t = (level - va) / (vb - va);
    [pa[0] + t * (pb[0] - pa[0]), pa[1] + t * (pb[1] - pa[1])]
}

/// The two nodes `((ja, ia), (jb, ib))` of global edge `id`.
#[inline]
pub(crate) fn edge_nodes(id: u64, nx: usize, ny: usize) -> ((usize, usize), (usize, usize)) {
    let nh = (ny * (nx - 1)) as u64;
    if id < nh {
        let j = (id / (nx as u64 - 1)) as usize;
        let i = (id % (nx as u64 - 1)) as usize;
        ((j, i), (j, i + 1))
    } else {
        let k = id - nh;
        let j = (k / nx as u64) as usize;
        let i = (k % nx as u64) as usize;
        ((j, i), (j + 1, i))
    }
}

/// Isolines of `field` (row-major `(ny, nx)`, node `(j, i)` at `origin + (i·dx, j·dx)`) at
/// `level`.
pub fn isolines(field: &[f64], grid: GridSpec, level: f64) -> Result<Vec<Polyline>> {
    grid.validate()?;
    if field.len() != grid.nx * grid.ny {
        return Err(invalid(format!(
            "field has {} values but the grid shape is ({}, {})",
            field.len(),
            grid.ny,
            grid.nx
        )));
    }
    if !level.is_finite() {
        return Err(invalid("level must be finite"));
    }
    let (nx, ny) = (grid.nx, grid.ny);
    // Non-finite values are looked for row by row in the same parallel pass (a row is in
    // cache right after its cells are scanned); their position only when there is one.
    let has_bad = any_non_finite;
    let bad_error = || {
        let k = field.iter().position(|v| !v.is_finite()).unwrap_or(0);
        let (j, i) = (k / nx, k % nx);
        if field[k].is_nan() {
            invalid(format!("field contains NaN at node ({j}, {i})"))
        } else {
            invalid(format!("field must be finite (it contains inf at node ({j}, {i}))"))
        }
    };
    if nx < 2 || ny < 2 {
        return if has_bad(field) {
            Err(bad_error())
        } else {
            Ok(Vec::new())
        };
    }
    let (segments, bad): (Vec<(u64, u64)>, bool) = (0..ny - 1)
        .into_par_iter()
        .fold(
            || (Vec::new(), false),
            |(mut acc, bad), j| {
                row_segments(field, nx, ny, j, level, &mut acc);
                (acc, bad | has_bad(&field[j * nx..(j + 1) * nx]))
            },
        )
        .reduce(
            || (Vec::new(), false),
            |(mut a, na), (mut b, nb)| {
                a.append(&mut b);
                (a, na | nb)
            },
        );
    if bad || has_bad(&field[(ny - 1) * nx..]) {
        return Err(bad_error());
    }
    Ok(link(&segments, |id| crossing(field, &grid, id, level)))
}

/// Links undirected segments sharing edge ids into polylines (open chains first, then loops),
/// in a deterministic order.
pub(crate) fn link(segments: &[(u64, u64)], point: impl Fn(u64) -> [f64; 2]) -> Vec<Polyline> {
    // Each edge is shared by at most two segments (the two cells beside it). Edge ids are
    // trusted integers: a fast non-cryptographic hash (std's SipHash was most of the linking).
    let mut incident: FxHashMap<u64, [u32; 2]> = FxHashMap::default();
    incident.reserve(segments.len() * 2);
    for (s, &(a, b)) in segments.iter().enumerate() {
        for e in [a, b] {
            let slot = incident.entry(e).or_insert([u32::MAX; 2]);
            if slot[0] == u32::MAX {
                slot[0] = s as u32;
            } else {
                slot[1] = s as u32;
            }
        }
    }
    let mut used = vec![false; segments.len()];
    let mut lines = Vec::new();
    let walk = |start_seg: usize, start_edge: u64, used: &mut Vec<bool>| -> (Polyline, bool) {
        let mut line = vec![point(start_edge)];
        let mut seg = start_seg;
        let mut edge = start_edge;
        loop {
            used[seg] = true;
            let (a, b) = segments[seg];
            let next_edge = if a == edge { b } else { a };
            line.push(point(next_edge));
            let inc = incident[&next_edge];
            let next_seg = if inc[0] as usize == seg { inc[1] } else { inc[0] };
            if next_seg == u32::MAX {
                return (line, false);
            }
            if used[next_seg as usize] {
                return (line, true);
            }
            seg = next_seg as usize;
            edge = next_edge;
        }
    };
    // Open chains start at an edge with a single segment (on the grid border).
    for (s, &(a, b)) in segments.iter().enumerate() {
        if used[s] {
            continue;
        }
        for e in [a, b] {
            if incident[&e][1] == u32::MAX && !used[s] {
                let (line, _) = walk(s, e, &mut used);
                lines.push(line);
            }
        }
    }
    for (s, &(a, _)) in segments.iter().enumerate() {
        if !used[s] {
            let (mut line, closed) = walk(s, a, &mut used);
            debug_assert!(closed);
            // The walk ends on the start edge again, so the first point is already repeated;
            // make the closure exact.
            let first = line[0];
            *line.last_mut().unwrap() = first;
            lines.push(line);
        }
    }
    lines
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(g: GridSpec, f: impl Fn(f64, f64) -> f64) -> Vec<f64> {
        let mut v = Vec::with_capacity(g.nx * g.ny);
        for j in 0..g.ny {
            for i in 0..g.nx {
                let p = g.node(j, i);
                v.push(f(p[0], p[1]));
            }
        }
        v
    }

    #[test]
    fn non_finite_values_are_rejected_with_their_node() {
        let g = GridSpec {
            origin: [0.0, 0.0],
            dx: 0.1,
            ny: 7,
            nx: 5,
        };
        // Inner rows, the last row (scanned apart from the cell rows) and a one-row grid.
        for (k, v, shape) in [
            (2 * 5 + 3, f64::NAN, (7, 5)),
            (6 * 5 + 1, f64::INFINITY, (7, 5)),
            (3, f64::NEG_INFINITY, (1, 5)),
        ] {
            let g = GridSpec {
                ny: shape.0,
                nx: shape.1,
                ..g
            };
            let mut f = vec![-1.0; g.nx * g.ny];
            f[k] = v;
            let msg = isolines(&f, g, 0.0).unwrap_err().to_string();
            let want = if v.is_nan() { "NaN" } else { "inf" };
            assert!(msg.contains(want), "{msg}");
            assert!(msg.contains(&format!("({}, {})", k / g.nx, k % g.nx)), "{msg}");
        }
    }

    #[test]
    fn circle_gives_one_closed_loop_near_the_circle() {
        let g = GridSpec {
            origin: [-1.0, -1.0],
            dx: 0.05,
            ny: 41,
            nx: 41,
        };
        let f = sample(g, |x, y| (x * x + y * y).sqrt() - 0.5);
        let lines = isolines(&f, g, 0.0).unwrap();
        assert_eq!(lines.len(), 1);
        let l = &lines[0];
        assert_eq!(l.first(), l.last());
        for p in l {
            assert!(((p[0] * p[0] + p[1] * p[1]).sqrt() - 0.5).abs() < 0.05 * 0.05);
        }
    }

    #[test]
    fn linear_field_vertices_are_exact_crossings() {
        let g = GridSpec {
            origin: [0.0, 0.0],
            dx: 0.1,
            ny: 6,
            nx: 7,
        };
        let f = sample(g, |x, y| 0.3 * x + y - 0.27);
        let lines = isolines(&f, g, 0.0).unwrap();
        assert_eq!(lines.len(), 1);
        assert_ne!(lines[0].first(), lines[0].last());
        for p in &lines[0] {
            assert!((0.3 * p[0] + p[1] - 0.27).abs() < 1e-6 * g.dx);
        }
    }

    #[test]
    fn saddle_is_resolved_by_the_cell_centre() {
        let g = GridSpec {
            origin: [0.0, 0.0],
            dx: 1.0,
            ny: 2,
            nx: 2,
        };
        // a and c inside (−1), b and d outside (+1): centre 0 is outside (not < 0) → the inside
        // corners are cut off separately: two open segments.
        let lines = isolines(&[-1.0, 1.0, 1.0, -1.0], g, 0.0).unwrap();
        assert_eq!(lines.len(), 2);
        // Centre inside (mean −0.25): segments separate b and d instead.
        let lines2 = isolines(&[-1.0, 0.5, 0.5, -1.0], g, 0.0).unwrap();
        assert_eq!(lines2.len(), 2);
        let near_b = lines2.iter().any(|l| l.iter().all(|p| p[0] > 0.5 && p[1] < 0.5));
        assert!(near_b, "{lines2:?}");
    }
}
