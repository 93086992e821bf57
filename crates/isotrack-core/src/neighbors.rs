//! Uniform cell grid with counting sort: the one neighbor search of isotrack.
//!
//! Points are binned into square cells of side `cell ≥ radius` (metres); a counting sort
//! gives the points of each cell as one contiguous range, so a radius query scans three
//! contiguous ranges (one per cell row). Points outside the gridded box are clamped into
//! the border cells, which keeps every query correct (two points within `cell` of each other
//! always land in the same or adjacent cells after clamping), only slower for far strays.

use rayon::prelude::*;

/// Cell-grid geometry plus the sorted cell ranges.
#[derive(Clone, Debug)]
pub struct CellGrid {
    origin: [f64; 2],
    inv_cell: f64,
    /// Side length of a cell in metres.
    pub cell: f64,
    pub nx: usize,
    pub ny: usize,
    /// `cell_start[c]..cell_start[c + 1]` are the sorted slots of cell `c = cy·nx + cx`.
    pub cell_start: Vec<u32>,
    /// Scratch cursors of the counting sort (kept so a re-sort allocates nothing).
    cursor: Vec<u32>,
}

/// Largest number of cells a grid may have; coarser cells are used beyond it (still exact).
pub const MAX_CELLS: usize = 1 << 22;

impl CellGrid {
    /// A grid covering `[lo, hi]` with cells of at least `min_cell` metres (more when the box
    /// would need more than [`MAX_CELLS`] cells).
    pub fn covering(lo: [f64; 2], hi: [f64; 2], min_cell: f64) -> Self {
        let w = (hi[0] - lo[0]).max(0.0);
        let hgt = (hi[1] - lo[1]).max(0.0);
        let mut cell = min_cell;
        let cells_for = |c: f64| ((w / c).floor() + 1.0) * ((hgt / c).floor() + 1.0);
        if cells_for(cell) > MAX_CELLS as f64 {
            cell = ((w * hgt) / MAX_CELLS as f64).sqrt().max(w / 1024.0).max(hgt / 1024.0);
            while cells_for(cell) > MAX_CELLS as f64 {
                cell *= 1.5;
            }
        }
        let nx = ((w / cell).floor() as usize + 1).max(1);
        let ny = ((hgt / cell).floor() as usize + 1).max(1);
        CellGrid {
            origin: lo,
            inv_cell: 1.0 / cell,
            cell,
            nx,
            ny,
            cell_start: vec![0; nx * ny + 1],
            cursor: Vec::new(),
        }
    }

    /// Cell coordinates of a point, clamped into the grid.
    #[inline(always)]
    pub fn cell_xy(&self, x: f64, y: f64) -> (usize, usize) {
        // Clamped into [0, n − 1] first (`max` maps NaN to 0 too), the truncation is the
        // floor (no `f64::floor`: without SSE4.1 in the baseline target it is a libm call per
        // point) and needs none of the saturation checks of an `as` cast, which were a few
        // per cent of a simulation step (three cells per particle and step).
        let fx = ((x - self.origin[0]) * self.inv_cell)
            .max(0.0)
            .min((self.nx - 1) as f64);
        let fy = ((y - self.origin[1]) * self.inv_cell)
            .max(0.0)
            .min((self.ny - 1) as f64);
        // SAFETY: both are finite and in [0, n − 1], n ≤ `MAX_CELLS` (below 2³²).
        unsafe {
            (
                fx.to_int_unchecked::<u32>() as usize,
                fy.to_int_unchecked::<u32>() as usize,
            )
        }
    }

    /// The gridded box `[lo, hi]` (metres): every binned point lies inside it, except points
    /// clamped into the border cells from outside.
    pub fn extent(&self) -> ([f64; 2], [f64; 2]) {
        let hi = [
            self.origin[0] + self.nx as f64 * self.cell,
            self.origin[1] + self.ny as f64 * self.cell,
        ];
        (self.origin, hi)
    }

    #[inline(always)]
    pub fn cell_of(&self, x: f64, y: f64) -> usize {
        let (cx, cy) = self.cell_xy(x, y);
        cy * self.nx + cx
    }

    /// Counting sort of `n` points by their cell `keys[i]`: fills `cell_start` and writes into
    /// `order` the point index of each sorted slot. Stable: within a cell, points keep their
    /// input order.
    pub fn sort(&mut self, keys: &[u32], order: &mut Vec<u32>) {
        let ncell = self.nx * self.ny;
        self.cell_start.clear();
        self.cell_start.resize(ncell + 1, 0);
        for &k in keys {
            self.cell_start[k as usize + 1] += 1;
        }
        for c in 0..ncell {
            self.cell_start[c + 1] += self.cell_start[c];
        }
        order.clear();
        order.resize(keys.len(), 0);
        // Cursor per cell, in a reused scratch copy of the starts.
        self.cursor.clear();
        self.cursor.extend_from_slice(&self.cell_start[..ncell]);
        for (i, &k) in keys.iter().enumerate() {
            let slot = &mut self.cursor[k as usize];
            order[*slot as usize] = i as u32;
            *slot += 1;
        }
    }

    /// The (up to three) contiguous slot ranges holding every point within one cell of the
    /// point `(x, y)`: the 3×3 block of cells around it, row by row.
    #[inline(always)]
    pub fn neighbor_ranges(&self, x: f64, y: f64) -> NeighborRanges {
        self.ranges_within(x, y, 1)
    }

    /// The slot ranges of the `(2·reach + 1)²` cells around the point, row by row (`reach` ≤ 2):
    /// with cells of side `h / reach` they hold every point within `h`.
    #[inline(always)]
    pub fn ranges_within(&self, x: f64, y: f64, reach: usize) -> NeighborRanges {
        debug_assert!(reach <= 2);
        let (cx, cy) = self.cell_xy(x, y);
        let x0 = cx.saturating_sub(reach);
        let x1 = (cx + reach).min(self.nx - 1);
        let y0 = cy.saturating_sub(reach);
        let y1 = (cy + reach).min(self.ny - 1);
        let mut r = NeighborRanges {
            ranges: [(0, 0); 5],
            len: 0,
        };
        for row in y0..=y1 {
            let a = self.cell_start[row * self.nx + x0];
            let b = self.cell_start[row * self.nx + x1 + 1];
            r.ranges[r.len] = (a, b);
            r.len += 1;
        }
        r
    }

    /// The slot ranges of the cells overlapping the square `[x − r, x + r] × [y − r, y + r]`,
    /// row by row: every point within `r` of `(x, y)`, scanning only the cells a disc of
    /// radius `r` can reach (`r` at most two cells). A disc smaller than a cell overlaps about
    /// 2.3 × 2.3 of the 3 × 3 cells around its own.
    #[inline(always)]
    pub fn ranges_box(&self, x: f64, y: f64, r: f64) -> NeighborRanges {
        debug_assert!(r <= 2.0 * self.cell);
        // Widened by a hair so a point on the box's edge, where `x − r` rounded up, stays in.
        let r = r * (1.0 + 1e-9);
        let (x0, y0) = self.cell_xy(x - r, y - r);
        let (x1, y1) = self.cell_xy(x + r, y + r);
        let mut out = NeighborRanges {
            ranges: [(0, 0); 5],
            len: 0,
        };
        for row in y0..=y1.min(y0 + 4) {
            out.ranges[out.len] = (
                self.cell_start[row * self.nx + x0],
                self.cell_start[row * self.nx + x1 + 1],
            );
            out.len += 1;
        }
        out
    }
}

/// Up to five slot ranges `[a, b)` (one per cell row) returned by
/// [`CellGrid::neighbor_ranges`] and [`CellGrid::ranges_within`].
#[derive(Clone, Copy, Debug)]
pub struct NeighborRanges {
    pub ranges: [(u32, u32); 5],
    pub len: usize,
}

impl NeighborRanges {
    #[inline(always)]
    pub fn iter(&self) -> impl Iterator<Item = u32> + '_ {
        self.ranges[..self.len].iter().flat_map(|&(a, b)| a..b)
    }

    /// The ranges `(a, b)` themselves.
    #[inline(always)]
    pub fn iter_ranges(&self) -> impl Iterator<Item = (u32, u32)> + '_ {
        self.ranges[..self.len].iter().copied()
    }
}

/// A static point set sorted into a cell grid, for fixed-radius queries (f64, metres).
#[derive(Clone, Debug)]
pub struct PointIndex {
    pub grid: CellGrid,
    /// Positions in sorted (cell) order.
    pub sorted: Vec<[f64; 2]>,
    /// `order[slot]` = index of the input point stored at `slot`.
    pub order: Vec<u32>,
    /// Cells per query radius: a query scans the `(2·reach + 1)²` cells around its own.
    reach: usize,
}

/// Points per parallel chunk of [`PointIndex::around`]'s scan.
const SCAN_CHUNK: usize = 1 << 14;

impl PointIndex {
    /// Index `points` for queries of radius at most `radius` (metres, > 0).
    pub fn new(points: &[[f64; 2]], radius: f64) -> Self {
        Self::with_reach(points, radius, 1)
    }

    /// As [`PointIndex::new`] with cells of `radius / reach` (`reach` 1 or 2): a query scans
    /// 5×5 cells of half the size at `reach = 2`, about 30 % fewer candidates.
    pub fn with_reach(points: &[[f64; 2]], radius: f64, reach: usize) -> Self {
        assert!((1..=2).contains(&reach), "reach {reach} is not 1 or 2");
        let (lo, hi) = bounds(points);
        let grid = CellGrid::covering(lo, hi, radius / reach as f64);
        let keys: Vec<u32> = points.iter().map(|p| grid.cell_of(p[0], p[1]) as u32).collect();
        Self::sorted(grid, points, None, &keys, reach)
    }

    /// The points `ids` (every point when `None`) with cell keys `keys`, sorted into `grid`.
    fn sorted(mut grid: CellGrid, points: &[[f64; 2]], ids: Option<&[u32]>, keys: &[u32], reach: usize) -> Self {
        let mut slots = Vec::new();
        grid.sort(keys, &mut slots);
        let order: Vec<u32> = match ids {
            Some(ids) => slots.iter().map(|&s| ids[s as usize]).collect(),
            None => slots,
        };
        let sorted = order.iter().map(|&i| points[i as usize]).collect();
        PointIndex {
            grid,
            sorted,
            order,
            reach,
        }
    }

    /// As [`PointIndex::with_reach`], but holding only the points a query of radius
    /// `radius` around one of the points `centres` can find: those in the cells a query from
    /// a centre's cell scans. The cells are those of the whole set's index, and points keep
    /// their order within a cell, so such a query visits the same points in the same order as
    /// on the whole index (bit-identical sums) while only the neighbourhoods of the centres
    /// are sorted.
    pub fn around(points: &[[f64; 2]], radius: f64, reach: usize, centres: &[u32]) -> Self {
        Self::around_cells(points, radius, reach, reach, centres)
    }

    /// As [`PointIndex::around`], holding the cells within `margin ≥ reach` cells of a
    /// centre's: queries from any point in the cells within `margin − reach` of a centre's find
    /// what they would on the whole index.
    pub fn around_cells(points: &[[f64; 2]], radius: f64, reach: usize, margin: usize, centres: &[u32]) -> Self {
        assert!((1..=2).contains(&reach), "reach {reach} is not 1 or 2");
        assert!(margin >= reach, "margin {margin} is below reach {reach}");
        let (lo, hi) = bounds(points);
        let grid = CellGrid::covering(lo, hi, radius / reach as f64);
        let (nx, ny) = (grid.nx, grid.ny);
        let mut near = vec![false; nx * ny];
        for &c in centres {
            let p = points[c as usize];
            let (cx, cy) = grid.cell_xy(p[0], p[1]);
            for y in cy.saturating_sub(margin)..=(cy + margin).min(ny - 1) {
                near[y * nx + cx.saturating_sub(margin)..=y * nx + (cx + margin).min(nx - 1)]
                    .iter_mut()
                    .for_each(|m| *m = true);
            }
        }
        // Chunk by chunk in parallel, compacted without branches (which points are near is
        // unpredictable).
        let chunks: Vec<(Vec<u32>, Vec<u32>)> = points
            .par_chunks(SCAN_CHUNK)
            .enumerate()
            .map(|(c, ps)| {
                let (mut picked, mut keys) = (vec![0u32; ps.len()], vec![0u32; ps.len()]);
                let mut m = 0;
                for (i, p) in ps.iter().enumerate() {
                    let k = grid.cell_of(p[0], p[1]);
                    picked[m] = (c * SCAN_CHUNK + i) as u32;
                    keys[m] = k as u32;
                    m += near[k] as usize;
                }
                picked.truncate(m);
                keys.truncate(m);
                (picked, keys)
            })
            .collect();
        let picked: Vec<u32> = chunks.iter().flat_map(|c| c.0.iter().copied()).collect();
        let keys: Vec<u32> = chunks.iter().flat_map(|c| c.1.iter().copied()).collect();
        Self::sorted(grid, points, Some(&picked), &keys, reach)
    }

    /// Calls `f(input_index, squared_distance)` for every point with `|p − q| < radius`.
    #[inline]
    pub fn for_each_within(&self, q: [f64; 2], radius: f64, f: impl FnMut(usize, f64)) {
        self.for_each_in_cells(q, radius, self.reach, f)
    }

    /// The largest query radius the index's cells allow (metres).
    pub fn max_radius(&self) -> f64 {
        self.reach as f64 * self.grid.cell
    }

    /// The cells a query of `radius` needs to scan around its own (`radius ≤ cells · cell`):
    /// fewer than the index's reach for a query smaller than the index's radius.
    pub fn cells_for(&self, radius: f64) -> usize {
        (1..=self.reach)
            .find(|&k| radius <= k as f64 * self.grid.cell)
            .unwrap_or_else(|| panic!("radius {radius} is beyond this index's cells"))
    }

    /// As [`PointIndex::for_each_within`] (the same points, in the order of their slots),
    /// scanning only the cells the query's disc overlaps ([`CellGrid::ranges_box`]).
    #[inline]
    pub fn for_each_in_box(&self, q: [f64; 2], radius: f64, f: impl FnMut(usize, f64)) {
        assert!(
            radius <= self.max_radius(),
            "radius {radius} is beyond this index's cells"
        );
        self.scan(self.grid.ranges_box(q[0], q[1], radius), q, radius, f)
    }

    /// As [`PointIndex::for_each_within`], scanning `cells` cells around the query's (at
    /// least [`PointIndex::cells_for`] the radius).
    #[inline]
    pub fn for_each_in_cells(&self, q: [f64; 2], radius: f64, cells: usize, f: impl FnMut(usize, f64)) {
        debug_assert!(cells <= self.reach && radius <= cells as f64 * self.grid.cell);
        self.scan(self.grid.ranges_within(q[0], q[1], cells), q, radius, f)
    }

    /// `f(input_index, squared_distance)` for the points of `ranges` within `radius` of `q`.
    #[inline(always)]
    fn scan(&self, ranges: NeighborRanges, q: [f64; 2], radius: f64, mut f: impl FnMut(usize, f64)) {
        let r2 = radius * radius;
        for s in ranges.iter() {
            let p = self.sorted[s as usize];
            let dx = p[0] - q[0];
            let dy = p[1] - q[1];
            let d2 = dx * dx + dy * dy;
            if d2 < r2 {
                f(self.order[s as usize] as usize, d2);
            }
        }
    }
}

/// Axis-aligned bounds of a point set (`[0,0]`,`[0,0]` when empty).
pub fn bounds(points: &[[f64; 2]]) -> ([f64; 2], [f64; 2]) {
    if points.is_empty() {
        return ([0.0, 0.0], [0.0, 0.0]);
    }
    let mut lo = [f64::INFINITY; 2];
    let mut hi = [f64::NEG_INFINITY; 2];
    for p in points {
        for a in 0..2 {
            lo[a] = lo[a].min(p[a]);
            hi[a] = hi[a].max(p[a]);
        }
    }
    (lo, hi)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    fn brute(points: &[[f64; 2]], q: [f64; 2], r: f64) -> Vec<usize> {
        let mut v: Vec<usize> = (0..points.len())
            .filter(|&i| {
                let dx = points[i][0] - q[0];
                let dy = points[i][1] - q[1];
                dx * dx + dy * dy < r * r
            })
            .collect();
        v.sort();
        v
    }

    /// `n` points uniform in the 2 × 1 box.
    fn random_points(n: usize, seed: u64) -> Vec<[f64; 2]> {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        (0..n)
            .map(|_| [rng.random_range(0.0..2.0), rng.random_range(0.0..1.0)])
            .collect()
    }

    #[test]
    fn a_box_query_finds_every_point_of_its_disc_and_scans_fewer_cells() {
        let pts = random_points(3000, 12);
        for (radius, reach, r) in [
            (0.05, 2, 0.03),
            (0.05, 2, 0.05),
            (0.05, 1, 0.05),
            (0.05, 1, 0.013),
            (0.05, 2, 0.013),
        ] {
            let idx = PointIndex::with_reach(&pts, radius, reach);
            let (mut scanned, mut full) = (0, 0);
            // Queries at the points (some on cell edges by construction below) and off the grid.
            let mut qs: Vec<[f64; 2]> = pts.iter().step_by(7).copied().collect();
            qs.extend([[-0.5, 0.3], [2.4, 1.2], [idx.grid.origin[0] + 3.0 * idx.grid.cell, 0.5]]);
            for q in qs {
                let mut got = Vec::new();
                idx.for_each_in_box(q, r, |i, _| got.push(i));
                got.sort();
                assert_eq!(got, brute(&pts, q, r), "q {q:?}, r {r}");
                scanned += idx.grid.ranges_box(q[0], q[1], r).iter().count();
                full += idx.grid.ranges_within(q[0], q[1], idx.cells_for(r)).iter().count();
            }
            assert!(scanned <= full, "{scanned} > {full}");
            if r < idx.grid.cell {
                assert!((scanned as f64) < 0.8 * full as f64, "{scanned} of {full} at r {r}");
            }
        }
    }

    #[test]
    fn an_index_around_centres_finds_their_neighbours_in_the_same_order() {
        let pts = random_points(3000, 11);
        let r = 0.05;
        let centres: Vec<u32> = (0..3000).step_by(97).collect();
        let (all, some) = (
            PointIndex::with_reach(&pts, r, 2),
            PointIndex::around(&pts, r, 2, &centres),
        );
        assert!(
            some.sorted.len() < pts.len() / 2,
            "only the neighbourhoods: {}",
            some.sorted.len()
        );
        for &c in &centres {
            let q = pts[c as usize];
            let (mut a, mut b) = (Vec::new(), Vec::new());
            all.for_each_within(q, r, |i, d2| a.push((i, d2)));
            some.for_each_within(q, r, |i, d2| b.push((i, d2)));
            assert_eq!(a, b);
            assert_eq!(a.iter().map(|x| x.0).collect::<Vec<_>>().len(), brute(&pts, q, r).len());
        }
    }

    #[test]
    fn neighbor_search_equals_brute_force_on_random_points() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let pts: Vec<[f64; 2]> = (0..2000)
            .map(|_| [rng.random_range(-1.0..2.0), rng.random_range(0.0..1.0)])
            .collect();
        let r = 0.07;
        let idx = PointIndex::new(&pts, r);
        for q in pts.iter().take(300).chain([[-5.0, 3.0], [0.5, -0.03]].iter()) {
            let mut got = Vec::new();
            idx.for_each_within(*q, r, |i, _| got.push(i));
            got.sort();
            assert_eq!(got, brute(&pts, *q, r));
        }
    }

    #[test]
    fn neighbor_search_handles_pairs_at_and_around_the_radius() {
        let h = 0.1f64;
        // Pairs at 0.9999 h (inside), h (outside: the kernels vanish at r = h), 1.0001 h.
        for (dist, expect) in [(0.9999 * h, Some(true)), (h, None), (1.0001 * h, Some(false))] {
            for angle in [0.0f64, 0.3, 1.0, 2.5] {
                let a = [0.3, 0.4];
                let b = [a[0] + dist * angle.cos(), a[1] + dist * angle.sin()];
                let pts = vec![a, b];
                let idx = PointIndex::new(&pts, h);
                let mut got = Vec::new();
                idx.for_each_within(a, h, |i, _| got.push(i));
                got.sort();
                assert_eq!(got, brute(&pts, a, h), "dist {dist} angle {angle}");
                if let Some(inside) = expect {
                    assert_eq!(got.contains(&1), inside);
                }
            }
        }
    }

    #[test]
    fn huge_extent_uses_coarser_cells_and_stays_exact() {
        let pts = vec![[0.0, 0.0], [1e9, 1e9], [0.05, 0.0], [1e9 + 0.05, 1e9]];
        let idx = PointIndex::new(&pts, 0.1);
        assert!(idx.grid.nx * idx.grid.ny <= MAX_CELLS);
        let mut got = Vec::new();
        idx.for_each_within([0.0, 0.0], 0.1, |i, _| got.push(i));
        got.sort();
        assert_eq!(got, vec![0, 2]);
    }
}
