//! The evaluation's nearest-point distances (design.md §2, isoline distance): for each sample
//! of one set of isolines, how far the nearest sample of the other lies. The targets are
//! bucketed on a uniform grid of cells about a few sample spacings wide, and each query
//! searches rings of cells outward until no unvisited cell can hold a nearer point.

use crate::error::{invalid, Result};
use crate::neighbors::bounds;
use rayon::prelude::*;

/// For each point of `from`, the Euclidean distance to the nearest point of `to`
/// (`sqrt(dx² + dy²)`, as `scipy.spatial.cKDTree.query` gives it). `cell` (m) sizes the
/// search grid — any positive value gives the same distances; a few times the spacing of
/// the samples is fastest.
pub fn nearest_distances(from: &[[f64; 2]], to: &[[f64; 2]], cell: f64) -> Result<Vec<f64>> {
    if let Some(p) = from.iter().chain(to).find(|p| !(p[0].is_finite() && p[1].is_finite())) {
        return Err(invalid(format!("points must be finite, got {p:?}")));
    }
    if to.is_empty() {
        return Err(invalid("no points to measure the distance to"));
    }
    if !(cell.is_finite() && cell > 0.0) {
        return Err(invalid(format!("cell must be a positive finite length, got {cell}")));
    }
    let (lo, hi) = bounds(to);
    // No more cells than four per target point (a spread-out set gets wider cells).
    let span = (hi[0] - lo[0]).max(hi[1] - lo[1]);
    let cell = cell.max(span / (2.0 * (to.len() as f64).sqrt())).max(f64::MIN_POSITIVE);
    let dims = [0, 1].map(|a| ((hi[a] - lo[a]) / cell) as usize + 1);
    let cell_of = |p: &[f64; 2], a: usize| (((p[a] - lo[a]) / cell).max(0.0) as usize).min(dims[a] - 1);
    // CSR buckets, row-major.
    let mut start = vec![0u32; dims[0] * dims[1] + 1];
    for p in to {
        start[cell_of(p, 1) * dims[0] + cell_of(p, 0) + 1] += 1;
    }
    for c in 0..dims[0] * dims[1] {
        start[c + 1] += start[c];
    }
    let mut fill = start.clone();
    let mut pts = vec![[0.0; 2]; to.len()];
    for p in to {
        let c = cell_of(p, 1) * dims[0] + cell_of(p, 0);
        pts[fill[c] as usize] = *p;
        fill[c] += 1;
    }
    let (nx, ny) = (dims[0] as i64, dims[1] as i64);
    Ok(from
        .par_iter()
        .map(|q| {
            let (ci, cj) = (cell_of(q, 0) as i64, cell_of(q, 1) as i64);
            let scan = |i: i64, j: i64| -> f64 {
                let mut m = f64::INFINITY;
                if (0..nx).contains(&i) && (0..ny).contains(&j) {
                    let c = (j * nx + i) as usize;
                    for p in &pts[start[c] as usize..start[c + 1] as usize] {
                        let (dx, dy) = (p[0] - q[0], p[1] - q[1]);
                        m = m.min(dx * dx + dy * dy);
                    }
                }
                m
            };
            let mut best = f64::INFINITY;
            // Ring r holds the cells r away (Chebyshev) from the query's (clamped) cell;
            // every point beyond it lies more than r cells' widths away.
            let mut r = 0i64;
            loop {
                if r == 0 {
                    best = scan(ci, cj);
                } else {
                    for i in ci - r..=ci + r {
                        best = best.min(scan(i, cj - r)).min(scan(i, cj + r));
                    }
                    for j in cj - r + 1..cj + r {
                        best = best.min(scan(ci - r, j)).min(scan(ci + r, j));
                    }
                }
                let bound = r as f64 * cell;
                if best <= bound * bound || r > nx.max(ny) {
                    break;
                }
                r += 1;
            }
            best.sqrt()
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nearest_distances_equal_the_brute_force_minimum_for_any_cell() {
        let pts = |n: usize, s: f64| -> Vec<[f64; 2]> {
            (0..n)
                .map(|i| [(i as f64 * 0.37 * s).sin() * 3.0, (i as f64 * 0.11 * s).cos() * 2.0])
                .collect()
        };
        let (mut a, b) = (pts(300, 1.0), pts(200, 1.7));
        // Far outside the targets, on each side.
        a.extend([[40.0, 0.0], [-40.0, 3.0], [0.5, 25.0], [1.0, -30.0]]);
        for cell in [1e-3, 0.05, 0.3, 10.0] {
            let got = nearest_distances(&a, &b, cell).unwrap();
            for (q, g) in a.iter().zip(&got) {
                let want = b
                    .iter()
                    .map(|p| ((p[0] - q[0]) * (p[0] - q[0]) + (p[1] - q[1]) * (p[1] - q[1])).sqrt())
                    .fold(f64::INFINITY, f64::min);
                assert_eq!(*g, want, "cell {cell}, query {q:?}");
            }
        }
        // One target point, coincident sets.
        assert_eq!(nearest_distances(&[[3.0, 4.0]], &[[0.0, 0.0]], 1.0).unwrap(), [5.0]);
        assert!(nearest_distances(&b, &b, 0.1).unwrap().iter().all(|&v| v == 0.0));
        assert!(nearest_distances(&a, &[], 0.1).is_err());
        assert!(nearest_distances(&[[f64::NAN, 0.0]], &b, 0.1).is_err());
        assert!(nearest_distances(&a, &b, 0.0).is_err());
        assert!(nearest_distances(&[], &b, 0.1).unwrap().is_empty());
    }
}
