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
//!
//! **Oriented discs** (the default; [`SplatSettings::discs`] keeps them plain): a gated
//! particle whose colour gradient gives a direction (`splat_normals`: the outward normal `n̂_i`
//! of the features' `−Σ_j d² ∇W_ij · d`, Wendland at support `NORMAL_REACH · d`, where it is at
//! least `NORMAL_MIN` long) splats `max(n̂_i·(x − x_i) + v_i, |x − x_i| + v_i − margin)` instead of
//! `|x − x_i| + v_i`: its disc, widened by `margin` and cut by the line tangent to its
//! predicted surface point. A flat surface's outermost discs (radius `d/2` at a lattice's
//! top row) touch only at the surface and leave scallops between them that the union of
//! discs draws as dents; cut discs fill them while staying below the tangent. The term
//! reaches as far as the plain disc's, so it rises to `band − margin` at the rim instead of
//! jumping there.
//!
//! **Bridges** (the default, [`SplatSettings::bridge`]): every pair of shallow particles
//! (values `≥ −depth`) less than `reach` apart also splats, over the nodes whose projection
//! onto the segment between them lies on it (`0 ≤ t ≤ 1`), `|perp| + v_i + t (v_j − v_i)`
//! (`perp` the distance from the segment's line): the trapezoid joining their discs'
//! diameters across the segment, inside the convex hull of the two discs. The Zhu–Bridson
//! surface joins nearby particles by a neck (two particles `L < 2R` apart share their
//! midpoint's centroid: a capsule of radius `r` between them), which the union of discs
//! misses — thin sheets and splashes lose their necks, a flat surface keeps scallops between
//! its outermost discs; bridges fill both, and with exact values stay inside wherever the
//! truth is convex between the two particles (a bridge's ends are its discs' terms, which the
//! oriented discs never exceed). Deeper pairs are not bridged: their discs overlap enough.
//!
//! **Isolines** ([`splat_isolines`]): the same field, evaluated and contoured only on the
//! tiles the gated particles' discs and the bridges reach (the narrow band), so the work
//! grows with the surface rather than the area; what the tracker draws.

use crate::contour::{self, Polyline};
use crate::error::{invalid, Result};
use crate::features::colour_gradients;
use crate::levelset::{self, check_positions, GridSpec, Radius};
use crate::narrowband::{link_pieces, tile_counts, tile_piece, Piece, TileNodes, TILE};
use crate::neighbors::bounds;
use rayon::prelude::*;
use wide::{f32x8, CmpGe, CmpLe, CmpLt};

/// Clip of the target, in units of d: deeper particles carry `−S_CLIP`.
pub const S_CLIP: f64 = 3.5;
/// Particles with `s ≥ −GATE` (units of d) are splatted exactly (the narrow band).
pub const GATE: f64 = 2.0;
/// Deeper particles are splatted within `CORE` (units of d) of themselves. At 1 d, spots
/// inside the fluid farther than 1 d from every particle (rows pulled apart in a splash,
/// the neighbourhoods still full) became small loops of the whole field that the band's
/// tiles never visit (the bunny at d = 0.014 and 0.02 m); at 1.5 d the band equals the whole
/// field on every test scene at the study's spacings, and the isolines are no farther from
/// the truth (0.086 / 0.081 / 0.089 d against 0.087 / 0.088 / 0.092 at d = 0.014 / 0.02 /
/// 0.028 m, every 8th of the first 120 frames).
pub const CORE: f64 = 1.5;
/// The field is clamped at `+BAND` (units of d) outside.
pub const BAND: f64 = 1.0;
/// An oriented disc reaches `MARGIN` (units of d) beyond its radius `−v`, cut by the line
/// tangent to its predicted surface point (module docs). Chosen with `NORMAL_MIN` on the
/// training scenes' frames (design.md §12).
pub const MARGIN: f64 = 0.15;
/// The support of the colour gradient that orients the discs, units of d (the scenes'
/// default SPH support, 2.8 d: about 24 neighbours).
pub const NORMAL_REACH: f64 = 2.8;
/// Below this colour-gradient strength (the `grad` feature, `|Σ_j d² ∇W_ij| d`, Wendland at
/// support `NORMAL_REACH · d`) the disc stays plain: a flat lattice's top row has 0.44, its
/// second 0.06, the rows below 0 (jittered by 0.1 d: 0.41–0.49, and 0.02–0.16 below).
pub const NORMAL_MIN: f64 = 0.25;
/// How far apart (units of d) two particles may lie for a bridge between their discs
/// (module docs), and how deep they may lie (`value ≥ −BRIDGE_DEPTH · d`). Chosen on
/// training frames (design.md §12).
pub const BRIDGE: f64 = 1.75;
pub const BRIDGE_DEPTH: f64 = 1.0;
/// Bridges between particles closer than this (units of d) are skipped: their discs nearly
/// coincide, and the bridge's direction would be rounding.
const BRIDGE_MIN: f64 = 1e-3;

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
    /// The gated particles' discs cut by their tangent lines (`None`: plain discs).
    pub orient: Option<Orient>,
    /// Bridges between shallow particles (`None`: none).
    pub bridge: Option<Bridges>,
}

/// The lengths of the bridges, metres (module docs).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Bridges {
    /// Particles closer than this are bridged...
    pub reach: f64,
    /// ...when both carry a value of at least `−depth`.
    pub depth: f64,
}

/// The lengths of the oriented discs, metres (module docs).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Orient {
    /// How far beyond its radius an oriented disc reaches.
    pub margin: f64,
    /// The colour gradient's support.
    pub reach: f64,
}

impl SplatSettings {
    /// The defaults (`GATE`, `CORE`, `BAND`, oriented discs of `MARGIN` and `NORMAL_REACH`,
    /// bridges of `BRIDGE` and `BRIDGE_DEPTH`)
    /// at particle spacing `d` (metres).
    pub fn for_spacing(d: f64) -> Self {
        SplatSettings {
            unit: d,
            gate: GATE * d,
            core: CORE * d,
            band: BAND * d,
            orient: Some(Orient {
                margin: MARGIN * d,
                reach: NORMAL_REACH * d,
            }),
            bridge: Some(Bridges {
                reach: BRIDGE * d,
                depth: BRIDGE_DEPTH * d,
            }),
        }
    }

    /// [`SplatSettings::for_spacing`] with plain discs and no bridges: the union of discs of
    /// radius `−v_i`.
    pub fn discs(d: f64) -> Self {
        SplatSettings {
            orient: None,
            bridge: None,
            ..Self::for_spacing(d)
        }
    }

    pub fn validate(&self) -> Result<()> {
        let orient = self.orient.map(|o| [("margin", o.margin), ("normal reach", o.reach)]);
        for (name, v) in [
            ("unit", self.unit),
            ("gate", self.gate),
            ("core", self.core),
            ("band", self.band),
        ]
        .into_iter()
        .chain(orient.into_iter().flatten())
        .chain(
            self.bridge
                .into_iter()
                .flat_map(|b| [("bridge reach", b.reach), ("bridge depth", b.depth)]),
        ) {
            if !(v.is_finite() && v > 0.0) {
                return Err(invalid(format!(
                    "splat {name} must be a positive finite length, got {v}"
                )));
            }
        }
        if let Some(o) = self.orient.filter(|o| o.margin > self.band) {
            return Err(invalid(format!(
                "splat margin {} must not exceed the band {} (an oriented disc reaches no farther \
                 than a plain one)",
                o.margin, self.band
            )));
        }
        Ok(())
    }
}

/// The unit outward normals of the particles `which` whose discs are oriented, written into
/// `normals` (left as they are for the others, `[0, 0]`: a plain disc), from their colour
/// gradients `grads` ([`crate::features::colour_gradients`] at support `orient.reach`):
/// those gated (value `≥ −gate`) whose gradient is at least [`NORMAL_MIN`] long.
pub(crate) fn set_disc_normals(
    normals: &mut [[f32; 2]],
    value: &[f64],
    st: &SplatSettings,
    which: &[u32],
    grads: &[[f32; 2]],
) {
    for (&i, g) in which.iter().zip(grads) {
        let len = (g[0] as f64).hypot(g[1] as f64);
        if value[i as usize] >= -st.gate && len >= NORMAL_MIN {
            normals[i as usize] = [(g[0] as f64 / len) as f32, (g[1] as f64 / len) as f32];
        }
    }
}

/// The normals of the oriented discs ([`set_disc_normals`]) of every gated particle, their colour
/// gradients computed here; empty for plain discs.
pub(crate) fn splat_normals(positions: &[[f64; 2]], value: &[f64], st: &SplatSettings) -> Vec<[f32; 2]> {
    let Some(o) = st.orient else {
        return Vec::new();
    };
    let gated: Vec<u32> = (0..positions.len() as u32)
        .filter(|&i| value[i as usize] >= -st.gate)
        .collect();
    let grads = colour_gradients(positions, &gated, st.unit, o.reach);
    let mut normals = vec![[0.0f32; 2]; positions.len()];
    set_disc_normals(&mut normals, value, st, &gated, &grads);
    normals
}

/// Shallow particles per parallel chunk of [`bridges`]' searches, and bridges per chunk of the
/// isolines' pass over their shapes and tiles.
const BRIDGE_CHUNK: usize = 512;

/// The pairs `(a, b)`, `a < b`, of shallow particles (value `≥ −depth`) at least
/// `BRIDGE_MIN · unit` and less than `reach` apart (none when `st.bridge` is `None`), in the
/// order of `a`, then of `b`'s cell: the bridges of the splat (module docs).
pub(crate) fn bridges(positions: &[[f64; 2]], value: &[f64], st: &SplatSettings) -> Vec<[u32; 2]> {
    let Some(b) = st.bridge else {
        return Vec::new();
    };
    let shallow: Vec<u32> = (0..positions.len() as u32)
        .filter(|&i| value[i as usize] >= -b.depth)
        .collect();
    bridges_of(positions, &shallow, st)
}

/// [`bridges`] of the shallow particles `shallow` (ascending). They are few and spread over
/// the whole domain, so they are found on their own cells (of side `reach`: a pair lies in
/// neighbouring ones) sorted by key and searched by bisection, not on a grid of every cell.
fn bridges_of(positions: &[[f64; 2]], shallow: &[u32], st: &SplatSettings) -> Vec<[u32; 2]> {
    let Some(Bridges { reach, .. }) = st.bridge else {
        return Vec::new();
    };
    if shallow.len() < 2 {
        return Vec::new();
    }
    let at: Vec<[f64; 2]> = shallow.iter().map(|&i| positions[i as usize]).collect();
    let (lo, _) = bounds(&at);
    let inv = 1.0 / reach;
    // Cells from 1, so that a neighbour's row or column is never below 0.
    let cell = |p: [f64; 2]| -> (u64, u64) { (((p[1] - lo[1]) * inv) as u64 + 1, ((p[0] - lo[0]) * inv) as u64 + 1) };
    let mut keyed: Vec<(u64, u32)> = at
        .iter()
        .enumerate()
        .map(|(k, &p)| {
            let (cy, cx) = cell(p);
            ((cy << 32) | cx, k as u32)
        })
        .collect();
    keyed.sort_unstable();
    let keys: Vec<u64> = keyed.iter().map(|&(key, _)| key).collect();
    let (r2, min2) = (reach * reach, (BRIDGE_MIN * st.unit).powi(2));
    let found: Vec<Vec<[u32; 2]>> = (0..at.len())
        .collect::<Vec<_>>()
        .par_chunks(BRIDGE_CHUNK)
        .map(|ks| {
            let mut out = Vec::with_capacity(2 * ks.len());
            for &k in ks {
                let (q, (cy, cx)) = (at[k], cell(at[k]));
                for y in cy - 1..=cy + 1 {
                    let a = keys.partition_point(|&key| key < ((y << 32) | (cx - 1)));
                    let b = keys.partition_point(|&key| key <= ((y << 32) | (cx + 1)));
                    for &(_, m) in &keyed[a..b] {
                        let m = m as usize;
                        let (dx, dy) = (at[m][0] - q[0], at[m][1] - q[1]);
                        let d2 = dx * dx + dy * dy;
                        if m > k && d2 < r2 && d2 >= min2 {
                            out.push([shallow[k], shallow[m]]);
                        }
                    }
                }
            }
            out
        })
        .collect();
    found.concat()
}

/// One bridge's coefficients, in the splat's f32 arithmetic on offsets from the grid origin
/// (module docs): from its first particle at `(px, py)`, along `e` to the second,
/// `t = at·Δx + bt·Δy` and `perp = bp·Δy − ap·Δx`; its term is `|perp| + (t·dv + va)` where
/// `0 ≤ t ≤ 1`, below the clamp only within `rad` of the segment. In f64, for the rows: the
/// segment's ends `a`, `b`, its direction `e` and length `l`, and the strip `0 ≤ t ≤ 1`,
/// `|perp| ≤ rad` on the row `w = y − a_y` as `u = x − a_x` in `[kt·w + t0, kt·w + t1] ∩
/// [kp·w − half, kp·w + half]` (`None`: the row lies wholly inside or outside that slab).
#[derive(Clone, Copy)]
struct BridgeShape {
    a: [f64; 2],
    b: [f64; 2],
    e: [f64; 2],
    l: f64,
    px: f32,
    py: f32,
    at: f32,
    bt: f32,
    ap: f32,
    bp: f32,
    va: f32,
    dv: f32,
    rad: f64,
    slab_t: Option<(f64, f64, f64)>,
    slab_p: Option<(f64, f64)>,
}

/// A bridge's shape and the nodes it reaches.
type PlacedBridge = (BridgeShape, NodeBox);

/// A chunk's bridges and its (tile, bridge) pairs, bridges numbered within the chunk.
type BridgeChunk = (Vec<PlacedBridge>, Vec<(u32, u32)>);

/// The shape of the bridge between particles `i` and `j` (offsets from `origin`).
#[inline]
fn bridge_shape(
    positions: &[[f64; 2]],
    value: &[f64],
    st: &SplatSettings,
    origin: [f64; 2],
    [i, j]: [u32; 2],
) -> BridgeShape {
    let (p, q) = (positions[i as usize], positions[j as usize]);
    let (vi, vj) = (value[i as usize], value[j as usize]);
    let a = [p[0] - origin[0], p[1] - origin[1]];
    let b = [q[0] - origin[0], q[1] - origin[1]];
    let (ex, ey) = ((q[0] - p[0]) as f32, (q[1] - p[1]) as f32);
    let inv_l2 = 1.0 / (ex * ex + ey * ey);
    let inv_l = inv_l2.sqrt();
    let e = [q[0] - p[0], q[1] - p[1]];
    let l2 = e[0] * e[0] + e[1] * e[1];
    let (l, rad) = (l2.sqrt(), st.band - vi.min(vj));
    BridgeShape {
        a,
        b,
        e,
        l,
        px: a[0] as f32,
        py: a[1] as f32,
        at: ex * inv_l2,
        bt: ey * inv_l2,
        ap: ey * inv_l,
        bp: ex * inv_l,
        va: vi as f32,
        dv: (vj - vi) as f32,
        rad,
        slab_t: (e[0] != 0.0).then(|| (-e[1] / e[0], (l2 / e[0]).min(0.0), (l2 / e[0]).max(0.0))),
        slab_p: (e[1] != 0.0).then(|| (e[0] / e[1], (rad * l / e[1]).abs())),
    }
}

impl BridgeShape {
    /// The `u = x − a_x` (metres) of the strip `0 ≤ t ≤ 1`, `|perp| ≤ rad` on the row at
    /// `w = y − a_y`, as an interval (empty when its ends cross).
    #[inline(always)]
    fn row_span(&self, w: f64) -> (f64, f64) {
        let (inf, e) = (f64::INFINITY, self.e);
        let (lo_t, hi_t) = match self.slab_t {
            Some((k, t0, t1)) => (k * w + t0, k * w + t1),
            // A vertical segment: the row's t is the same at every u.
            None if (0.0..=e[1] * e[1]).contains(&(e[1] * w)) => (-inf, inf),
            None => (inf, -inf),
        };
        let (lo_p, hi_p) = match self.slab_p {
            Some((k, half)) => (k * w - half, k * w + half),
            // A horizontal segment: the row's perp is the same at every u.
            None if (e[0] * w / self.l).abs() <= self.rad => (-inf, inf),
            None => (inf, -inf),
        };
        (lo_t.max(lo_p), hi_t.min(hi_p))
    }
}

/// Whether the bridge's strip (`0 ≤ t ≤ 1`, `|perp| ≤ rad`), widened by `margin`, meets the
/// rectangle `[x0, x1] × [y0, y1]` (offsets from the grid origin), by separating axes: the
/// rectangle's own are the bridge's box (its caller's), the strip's are tested here.
fn bridge_meets(b: &BridgeShape, [x0, x1, y0, y1]: [f64; 4], margin: f64) -> bool {
    let (e, l) = (b.e, b.l);
    let (mut t, mut p) = ([f64::INFINITY, f64::NEG_INFINITY], [f64::INFINITY, f64::NEG_INFINITY]);
    for (x, y) in [(x0, y0), (x1, y0), (x0, y1), (x1, y1)] {
        let (cx, cy) = (x - b.a[0], y - b.a[1]);
        let (along, across) = ((e[0] * cx + e[1] * cy) / l, (e[0] * cy - e[1] * cx) / l);
        t = [t[0].min(along), t[1].max(along)];
        p = [p[0].min(across), p[1].max(across)];
    }
    t[1] >= -margin && t[0] <= l + margin && p[1] >= -b.rad - margin && p[0] <= b.rad + margin
}

/// The nodes a bridge reaches: the box of its strip (the segment widened by `rad` across it,
/// so by `rad · |e_x| / l` in y and `rad · |e_y| / l` in x), a node wider on each side.
fn bridge_box(b: &BridgeShape, grid: &GridSpec) -> Option<NodeBox> {
    let (hx, hy) = (
        b.rad * b.e[1].abs() / b.l + grid.dx,
        b.rad * b.e[0].abs() / b.l + grid.dx,
    );
    let rows = node_span(b.a[1].min(b.b[1]) - hy, b.a[1].max(b.b[1]) + hy, grid.dx, grid.ny)?;
    let cols = node_span(b.a[0].min(b.b[0]) - hx, b.a[0].max(b.b[0]) + hx, grid.dx, grid.nx)?;
    Some((rows, cols))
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

/// The checks of every splat entry point.
fn check_splat(positions: &[[f64; 2]], value: &[f64], settings: SplatSettings, grid: GridSpec) -> Result<()> {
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
    Ok(())
}

/// How far from itself a particle of value `v` is splatted (module docs): an oriented disc
/// as far as a plain one, so that its term reaches `band − margin` at the rim instead of
/// jumping from 0 to the clamp there (measured: a flat lattice surface drawn 0.09 d off by
/// the jump when the shape ended at `margin − v`).
#[inline(always)]
fn reach(st: &SplatSettings, v: f64) -> f64 {
    if v >= -st.gate {
        st.band - v
    } else {
        st.core
    }
}

/// One particle's shape: how far from itself it is splatted ([`reach`]), its outward normal
/// (`[0, 0]` for a plain disc) and how far beyond `−v` it reaches along it (0 for a plain
/// disc).
#[derive(Clone, Copy)]
struct Shape {
    rad: f64,
    normal: [f32; 2],
    margin: f32,
}

/// The shape of a particle of value `v` with normal `normal` (from [`splat_normals`]).
#[inline(always)]
fn shape(st: &SplatSettings, v: f64, normal: [f32; 2]) -> Shape {
    let (normal, margin) = match st.orient {
        Some(o) if v >= -st.gate && normal != [0.0, 0.0] => (normal, o.margin as f32),
        _ => ([0.0, 0.0], 0.0),
    };
    Shape {
        rad: reach(st, v),
        normal,
        margin,
    }
}

/// The normal of particle `i` (`[0, 0]` when `normals` is empty: plain discs).
#[inline(always)]
fn normal_of(normals: &[[f32; 2]], i: usize) -> [f32; 2] {
    normals.get(i).copied().unwrap_or([0.0, 0.0])
}

/// The node indices `⌈lo/dx⌉ ..= ⌊hi/dx⌋` within `0 ..= n − 1` (`None` when empty), for
/// `lo`, `hi` offsets from the grid origin. Truncations, not `f64::ceil`/`floor` (a libm
/// call each on baseline x86-64), on values clamped at 0, where they agree.
#[inline(always)]
fn node_span(lo: f64, hi: f64, dx: f64, n: usize) -> Option<(usize, usize)> {
    let b = hi / dx;
    if b < 0.0 {
        return None;
    }
    let b = (b as usize).min(n - 1);
    let a = (lo / dx).max(0.0);
    let mut ai = a as usize;
    if (ai as f64) < a {
        ai += 1;
    }
    (ai <= b).then_some((ai, b))
}

/// Inclusive node spans: `(rows, columns)`.
type NodeBox = ((usize, usize), (usize, usize));

/// The nodes a particle at `(px, py)` (offsets from the grid origin) reaches within `rad`.
#[inline(always)]
fn node_box(px: f64, py: f64, rad: f64, grid: &GridSpec) -> Option<NodeBox> {
    let rows = node_span(py - rad, py + rad, grid.dx, grid.ny)?;
    let cols = node_span(px - rad, px + rad, grid.dx, grid.nx)?;
    Some((rows, cols))
}

/// A window of the grid's nodes held row-major in a buffer: node `(j0, i0)` first, `width`
/// nodes per row plus `LANES − 1` of padding (see [`Window::stride`]), rows `j0 ..= j1`.
struct Window {
    buf: Vec<f32>,
    j0: usize,
    j1: usize,
    i0: usize,
    width: usize,
}

/// Nodes per step of a particle's splat.
const LANES: usize = 8;

/// The `LANES` buffer entries of a row from `at` (the padding keeps them within the row).
#[inline(always)]
fn lane_group(row: &mut [f32], at: usize) -> &mut [f32; LANES] {
    (&mut row[at..at + LANES]).try_into().expect("LANES nodes")
}

impl Window {
    /// The nodes `(j0 ..= j1, i0 .. i0 + width)`, every one at `band`.
    fn new(j0: usize, j1: usize, i0: usize, width: usize, band: f64) -> Self {
        Window {
            buf: vec![band as f32; (j1 - j0 + 1) * Self::stride(width)],
            j0,
            j1,
            i0,
            width,
        }
    }

    /// Buffer entries per row of `width` nodes: a particle's columns are swept in whole groups
    /// of `LANES` from its first, so a group may run past the row's last node.
    fn stride(width: usize) -> usize {
        width + LANES - 1
    }

    /// The window's nodes, row-major, in f64: `band` itself where no splat lowered a node
    /// (the buffer holds it rounded to f32), at most `band` elsewhere.
    fn write_to(&self, out: &mut [f64], band: f64) {
        let band32 = band as f32;
        let rows = self.buf.chunks_exact(Self::stride(self.width));
        for (o, r) in out.chunks_exact_mut(self.width).zip(rows) {
            for (o, &x) in o.iter_mut().zip(&r[..self.width]) {
                *o = if x >= band32 { band } else { (x as f64).min(band) };
            }
        }
    }

    /// `node = min(node, max(n̂·(node − p) + v, |node − p| + v − m))` on the window's nodes of
    /// the box within `rad` of the particle at `(px, py)` (offsets from the grid origin): one
    /// particle's splat. A plain disc has `n̂ = 0`, `m = 0`: `max(v, |node − p| + v)` is
    /// `|node − p| + v` exactly (rounding is monotone), the disc's own term.
    ///
    /// In f32, eight nodes at a time, without branches (whether a node is in the disc, and
    /// whether the particle lowers it, are coin flips at the disc's rim); a lane past the box
    /// changes nothing. Every node of the grid gets the same arithmetic in any window (node
    /// coordinates from their indices, IEEE square roots), so the tiles' field is the whole
    /// field's. f32 because the values matter to the isolines at the grid's scale only: their
    /// rounding is below 10⁻⁶ of the distance from the grid's origin, and a group of nodes costs
    /// one square root of eight lanes where f64 took two of four.
    #[inline]
    fn splat(&mut self, px: f64, py: f64, v: f64, sh: Shape, dx: f64, ((ja, jb), (ia, ib)): NodeBox) {
        let (ja, jb) = (ja.max(self.j0), jb.min(self.j1));
        let (ia, ib) = (ia.max(self.i0), ib.min(self.i0 + self.width - 1));
        if ja > jb || ia > ib {
            return;
        }
        let stride = Self::stride(self.width);
        let (px, py, v, dx) = (px as f32, py as f32, v as f32, dx as f32);
        let (vr2, vdx, vpx) = (
            f32x8::splat((sh.rad * sh.rad) as f32),
            f32x8::splat(dx),
            f32x8::splat(px),
        );
        let (vm, vnx) = (f32x8::splat(v - sh.margin), f32x8::splat(sh.normal[0]));
        let last = f32x8::splat(ib as f32);
        let lanes = f32x8::from([0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0]);
        for j in ja..=jb {
            let ddy = j as f32 * dx - py;
            let vddy2 = f32x8::splat(ddy * ddy);
            let vny = f32x8::splat(sh.normal[1] * ddy + v);
            let row = &mut self.buf[(j - self.j0) * stride..];
            for ii in (ia..=ib).step_by(LANES) {
                let c = lane_group(row, ii - self.i0);
                let col = f32x8::splat(ii as f32) + lanes;
                let ddx = col * vdx - vpx;
                let d2 = ddx * ddx + vddy2;
                let t = (d2.sqrt() + vm).max(vnx * ddx + vny);
                let old = f32x8::from(*c);
                let lower = col.cmp_le(last) & d2.cmp_lt(vr2) & t.cmp_lt(old);
                *c = lower.blend(t, old).to_array();
            }
        }
    }

    /// `node = min(node, |perp| + (t·dv + va))` on the window's nodes of the box `bx` whose
    /// projection onto the bridge's segment lies on it (`0 ≤ t ≤ 1`): one bridge's splat.
    /// Each row is swept only over the columns where the segment's strip of half-width `rad`
    /// can lie (found in f64, a node wider on each side: a superset of where the term, in f32,
    /// can lower a node); the test is branch-free as for the discs, and every node gets the
    /// same arithmetic in any window.
    #[inline]
    fn bridge(&mut self, b: &BridgeShape, dx: f64, ((ja, jb), (ia, ib)): NodeBox) {
        let (ja, jb) = (ja.max(self.j0), jb.min(self.j1));
        let (ia, ib) = (ia.max(self.i0), ib.min(self.i0 + self.width - 1));
        if ja > jb || ia > ib {
            return;
        }
        let stride = Self::stride(self.width);
        let (dxf, inv_dx) = (dx as f32, 1.0 / dx);
        let (vdx, vpx) = (f32x8::splat(dxf), f32x8::splat(b.px));
        let (vat, vap, vdv, vva) = (
            f32x8::splat(b.at),
            f32x8::splat(b.ap),
            f32x8::splat(b.dv),
            f32x8::splat(b.va),
        );
        let (zero, one) = (f32x8::splat(0.0), f32x8::splat(1.0));
        let last = f32x8::splat(ib as f32);
        let lanes = f32x8::from([0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0]);
        for j in ja..=jb {
            let (lo, hi) = b.row_span(j as f64 * dx - b.a[1]);
            // The row's columns, a node wider on each side: truncations of values clamped at
            // the box's first column (floors there; a floor only widens the low end).
            let c0 = ((b.a[0] + lo) * inv_dx - 1.0).max(ia as f64);
            let c1 = ((b.a[0] + hi) * inv_dx + 1.0).min(ib as f64);
            if c0 > c1 {
                continue;
            }
            let (c0, c1) = (c0 as usize, c1 as usize);
            let ddy = j as f32 * dxf - b.py;
            let (vtr, vpr) = (f32x8::splat(b.bt * ddy), f32x8::splat(b.bp * ddy));
            let row = &mut self.buf[(j - self.j0) * stride..];
            for ii in (c0..=c1).step_by(LANES) {
                let c = lane_group(row, ii - self.i0);
                let col = f32x8::splat(ii as f32) + lanes;
                let ddx = col * vdx - vpx;
                let t = vat * ddx + vtr;
                let term = (vpr - vap * ddx).abs() + (t * vdv + vva);
                let old = f32x8::from(*c);
                let lower = col.cmp_le(last) & t.cmp_ge(zero) & t.cmp_le(one) & term.cmp_lt(old);
                *c = lower.blend(term, old).to_array();
            }
        }
    }
}

/// `φ(x) = min(band, min_i (|x − x_i| + value_i))` on `grid` (values in metres, the
/// particles' `s_i` plus any offset), splatted as the module docs say.
pub fn splat_grid(positions: &[[f64; 2]], value: &[f64], settings: SplatSettings, grid: GridSpec) -> Result<Splat> {
    check_splat(positions, value, settings, grid)?;
    let normals = splat_normals(positions, value, &settings);
    Ok(splat_grid_checked(positions, value, &normals, settings, grid))
}

/// [`splat_grid`] on inputs already checked, with the normals of [`splat_normals`].
pub(crate) fn splat_grid_checked(
    positions: &[[f64; 2]],
    value: &[f64],
    normals: &[[f32; 2]],
    settings: SplatSettings,
    grid: GridSpec,
) -> Splat {
    let (nx, ny, dx) = (grid.nx, grid.ny, grid.dx);
    let shapes: Vec<Shape> = (0..positions.len())
        .into_par_iter()
        .map(|i| shape(&settings, value[i], normal_of(normals, i)))
        .collect();
    let boxes: Vec<Option<NodeBox>> = positions
        .par_iter()
        .zip(shapes.par_iter())
        .map(|(p, sh)| node_box(p[0] - grid.origin[0], p[1] - grid.origin[1], sh.rad, &grid))
        .collect();
    // Particles bucketed by the strips their splat rows touch (CSR, in particle order).
    let n_strips = ny.div_ceil(STRIP);
    let mut count = vec![0u32; n_strips + 1];
    for ((j0, j1), _) in boxes.iter().flatten() {
        for s in j0 / STRIP..=j1 / STRIP {
            count[s + 1] += 1;
        }
    }
    for s in 0..n_strips {
        count[s + 1] += count[s];
    }
    let mut fill = count.clone();
    let mut members = vec![0u32; count[n_strips] as usize];
    for (i, b) in boxes.iter().enumerate() {
        if let Some(((j0, j1), _)) = b {
            for s in j0 / STRIP..=j1 / STRIP {
                members[fill[s] as usize] = i as u32;
                fill[s] += 1;
            }
        }
    }
    let bridges: Vec<PlacedBridge> = bridges(positions, value, &settings)
        .par_iter()
        .filter_map(|&ij| {
            let b = bridge_shape(positions, value, &settings, grid.origin, ij);
            bridge_box(&b, &grid).map(|bx| (b, bx))
        })
        .collect();
    let mut spans: Vec<Vec<u32>> = vec![Vec::new(); n_strips];
    for (k, (_, ((j0, j1), _))) in bridges.iter().enumerate() {
        for s in j0 / STRIP..=j1 / STRIP {
            spans[s].push(k as u32);
        }
    }
    let mut field = vec![settings.band; nx * ny];
    field.par_chunks_mut(STRIP * nx).enumerate().for_each(|(s, rows)| {
        let j0 = s * STRIP;
        let mut w = Window::new(j0, j0 + rows.len() / nx - 1, 0, nx, settings.band);
        for &k in &spans[s] {
            let (b, bx) = &bridges[k as usize];
            w.bridge(b, dx, *bx);
        }
        for &i in &members[count[s] as usize..count[s + 1] as usize] {
            let (p, v) = (positions[i as usize], value[i as usize]);
            let b = boxes[i as usize].expect("bucketed particles have a box");
            w.splat(
                p[0] - grid.origin[0],
                p[1] - grid.origin[1],
                v,
                shapes[i as usize],
                dx,
                b,
            );
        }
        w.write_to(rows, settings.band);
    });
    let gated = value.iter().filter(|v| **v >= -settings.gate).count();
    Splat { field, gated }
}

/// `(bucket, item)` pairs, chunk by chunk, bucketed by a stable counting sort: the start of
/// each of `n` buckets (and the end) and their items in order.
fn bucket(pairs: &[Vec<(u32, u32)>], n: usize) -> (Vec<u32>, Vec<u32>) {
    let mut start = vec![0u32; n + 1];
    for &(t, _) in pairs.iter().flatten() {
        start[t as usize + 1] += 1;
    }
    for t in 0..n {
        start[t + 1] += start[t];
    }
    let mut members = vec![0u32; start[n] as usize];
    let mut cursor = start.clone();
    for &(t, i) in pairs.iter().flatten() {
        members[cursor[t as usize] as usize] = i;
        cursor[t as usize] += 1;
    }
    (start, members)
}

/// The splat's isolines plus what they cost.
#[derive(Clone, Debug)]
pub struct SplatIsolines {
    /// The level-`level` isolines of the splat field.
    pub lines: Vec<Polyline>,
    /// Tiles evaluated (of `TILE × TILE` cells each) and in all.
    pub tiles: usize,
    pub tiles_total: usize,
    /// Particles splatted exactly (value `≥ −gate`), and particle splats onto tiles in all.
    pub gated: usize,
    pub splats: usize,
}

/// Particles per parallel chunk of the tile bucketing.
const PICK_CHUNK: usize = 1 << 14;

/// The isolines at `level` of [`splat_grid`]'s field, computed only on the tiles of
/// `TILE × TILE` cells that the discs of the gated particles (value `≥ −gate`) and the bridges
/// reach: each such tile's nodes get the exact splat of every particle and bridge reaching them (equal to
/// [`splat_grid`]'s), marching squares runs on its cells, and the pieces are linked through
/// the edges the tiles share. Elsewhere the field holds the clamp `+band` or a deep
/// particle's core (`≤ core − gate < 0`); a tile with no gated disc holds no zero crossing
/// as long as every deep particle's core lies inside the band of the gated ones — true of
/// the exact target, whose deep particles are more than `gate` below the surface, and
/// measured for the models (`isotrack bench`). The work grows with the surface, not the area.
pub fn splat_isolines(
    positions: &[[f64; 2]],
    value: &[f64],
    settings: SplatSettings,
    grid: GridSpec,
    level: f64,
) -> Result<SplatIsolines> {
    check_splat(positions, value, settings, grid)?;
    if !level.is_finite() {
        return Err(invalid("level must be finite"));
    }
    let normals = splat_normals(positions, value, &settings);
    Ok(splat_isolines_checked(
        positions, value, &normals, settings, grid, level,
    ))
}

/// [`splat_isolines`] on inputs already checked (the tracker's), with the normals of
/// [`splat_normals`].
pub(crate) fn splat_isolines_checked(
    positions: &[[f64; 2]],
    value: &[f64],
    normals: &[[f32; 2]],
    settings: SplatSettings,
    grid: GridSpec,
    level: f64,
) -> SplatIsolines {
    let (nx, ny, dx) = (grid.nx, grid.ny, grid.dx);
    if nx < 2 || ny < 2 {
        return SplatIsolines {
            lines: Vec::new(),
            tiles: 0,
            tiles_total: 0,
            gated: value.iter().filter(|v| **v >= -settings.gate).count(),
            splats: 0,
        };
    }
    let (ntx, nty) = tile_counts(nx, ny);
    // The tiles holding a box of nodes: node k lies in the tiles of cells k − 1 and k.
    let tiles_of = |((j0, j1), (i0, i1)): NodeBox| {
        (
            (j0.saturating_sub(1) / TILE, (j1 / TILE).min(nty - 1)),
            (i0.saturating_sub(1) / TILE, (i1 / TILE).min(ntx - 1)),
        )
    };
    let offset = |p: &[f64; 2]| (p[0] - grid.origin[0], p[1] - grid.origin[1]);
    // The gate's particles and the tiles their discs reach, chunk by chunk in parallel.
    // The gate's particles and the tiles their discs reach, and the shallow particles the
    // bridges join, chunk by chunk in parallel.
    let depth = settings.bridge.map_or(f64::NEG_INFINITY, |b| b.depth);
    let reached: Vec<(usize, Vec<u32>, Vec<u32>)> = positions
        .par_chunks(PICK_CHUNK)
        .zip(value.par_chunks(PICK_CHUNK))
        .enumerate()
        .map(|(c, (ps, vs))| {
            let (mut count, mut tiles, mut shallow) = (0, Vec::new(), Vec::new());
            for (k, (p, &v)) in ps.iter().zip(vs).enumerate() {
                if v >= -settings.gate {
                    count += 1;
                    let (px, py) = offset(p);
                    if let Some(b) = node_box(px, py, reach(&settings, v), &grid) {
                        let ((ta, tb), (sa, sb)) = tiles_of(b);
                        tiles.extend((ta..=tb).flat_map(|tj| (sa..=sb).map(move |ti| (tj * ntx + ti) as u32)));
                    }
                }
                if v >= -depth {
                    shallow.push((c * PICK_CHUNK + k) as u32);
                }
            }
            (count, tiles, shallow)
        })
        .collect();
    let gated = reached.iter().map(|r| r.0).sum();
    let shallow: Vec<u32> = reached.iter().flat_map(|r| r.2.iter().copied()).collect();
    let mut marked = vec![false; ntx * nty];
    for &t in reached.iter().flat_map(|r| &r.1) {
        marked[t as usize] = true;
    }
    // The bridges, their shapes and the tiles each one's strip meets (its box is loose across
    // a diagonal; a node wider, so rounding cannot cut off a tile it lowers) as (tile,
    // bridge), chunk by chunk in one parallel pass, then bucketed by tile as the particles
    // are below.
    let found: Vec<BridgeChunk> = bridges_of(positions, &shallow, &settings)
        .par_chunks(BRIDGE_CHUNK)
        .map(|ijs| {
            let (mut shapes, mut pairs) = (Vec::with_capacity(ijs.len()), Vec::new());
            for &ij in ijs {
                let b = bridge_shape(positions, value, &settings, grid.origin, ij);
                let Some(bx) = bridge_box(&b, &grid) else {
                    continue;
                };
                let k = shapes.len() as u32;
                let ((ta, tb), (sa, sb)) = tiles_of(bx);
                for tj in ta..=tb {
                    for ti in sa..=sb {
                        let tn = TileNodes::of(tj, ti, nx, ny);
                        let rect = [
                            tn.i0 as f64 * dx,
                            tn.i1 as f64 * dx,
                            tn.j0 as f64 * dx,
                            tn.j1 as f64 * dx,
                        ];
                        if bridge_meets(&b, rect, dx) {
                            pairs.push(((tj * ntx + ti) as u32, k));
                        }
                    }
                }
                shapes.push((b, bx));
            }
            (shapes, pairs)
        })
        .collect();
    // Each chunk's bridges numbered from the count before it.
    let mut bridges: Vec<PlacedBridge> = Vec::new();
    let mut bridge_pairs: Vec<Vec<(u32, u32)>> = Vec::with_capacity(found.len());
    for (shapes, pairs) in found {
        let base = bridges.len() as u32;
        bridge_pairs.push(pairs.into_iter().map(|(t, k)| (t, base + k)).collect());
        bridges.extend(shapes);
    }
    for &(t, _) in bridge_pairs.iter().flatten() {
        marked[t as usize] = true;
    }
    let (bridge_start, bridge_members) = bucket(&bridge_pairs, ntx * nty);
    // Deep particles reach `core` around themselves: those whose own tile lies more than
    // `core + dx` (in whole tiles; a node on a tile's edge is in both tiles) from every marked
    // tile are skipped on one lookup.
    let tile_w = TILE as f64 * dx;
    let k = ((settings.core + dx) / tile_w).ceil() as usize;
    let mut near = vec![false; ntx * nty];
    for tj in 0..nty {
        for ti in 0..ntx {
            if marked[tj * ntx + ti] {
                for a in tj.saturating_sub(k)..=(tj + k).min(nty - 1) {
                    near[a * ntx + ti.saturating_sub(k)..=a * ntx + (ti + k).min(ntx - 1)]
                        .iter_mut()
                        .for_each(|m| *m = true);
                }
            }
        }
    }
    let inv_tile_w = 1.0 / tile_w;
    // A particle outside the grid by more than `core` reaches no node; nearer, the clamped
    // border tile's neighbourhood holds every tile it can reach.
    let deep_skipped = |px: f64, py: f64| -> bool {
        // (`as i32`: one instruction, where a saturating `as usize` is a dozen.)
        let (ux, uy) = ((px * inv_tile_w).max(0.0), (py * inv_tile_w).max(0.0));
        let (tx, ty) = ((ux as i32 as usize).min(ntx - 1), (uy as i32 as usize).min(nty - 1));
        !near[ty * ntx + tx]
    };
    // The tiles holding the nodes a particle reaches within `rad` along one axis, a superset
    // without divisions: the node span from products with 1/dx, one node wider on the side
    // a product's rounding could cut (the splat below takes the exact box; a tile holding
    // none of it gets nothing from the particle).
    let inv_dx = 1.0 / dx;
    let tile_span = |p: f64, rad: f64, n: usize, nt: usize| -> Option<(usize, usize)> {
        let (lo, hi) = ((p - rad) * inv_dx, (p + rad) * inv_dx);
        if hi < -1.0 || lo > n as f64 {
            return None;
        }
        // (`as i32` on values clamped at 0: the floor, one instruction.)
        let (a, b) = (
            lo.max(0.0) as i32 as usize,
            (hi.max(0.0) as i32 as usize + 1).min(n - 1),
        );
        Some((a.saturating_sub(1) / TILE, (b / TILE).min(nt - 1)))
    };
    // (tile, particle) for every particle reaching a marked tile, chunk by chunk in particle
    // order, then bucketed by tile (a stable counting sort).
    let pairs: Vec<Vec<(u32, u32)>> = positions
        .par_chunks(PICK_CHUNK)
        .zip(value.par_chunks(PICK_CHUNK))
        .enumerate()
        .map(|(c, (ps, vs))| {
            let mut mine = Vec::new();
            for (k, (p, &v)) in ps.iter().zip(vs).enumerate() {
                let (px, py) = offset(p);
                if v < -settings.gate && deep_skipped(px, py) {
                    continue;
                }
                let rad = reach(&settings, v);
                let (Some((ta, tb)), Some((sa, sb))) = (tile_span(py, rad, ny, nty), tile_span(px, rad, nx, ntx))
                else {
                    continue;
                };
                for tj in ta..=tb {
                    for ti in sa..=sb {
                        if marked[tj * ntx + ti] {
                            mine.push(((tj * ntx + ti) as u32, (c * PICK_CHUNK + k) as u32));
                        }
                    }
                }
            }
            mine
        })
        .collect();
    let (start, members) = bucket(&pairs, ntx * nty);
    let splats = members.len();
    let tiles: Vec<usize> = (0..ntx * nty).filter(|&t| marked[t]).collect();
    let pieces: Vec<Piece> = tiles
        .par_iter()
        .map(|&t| {
            let tn = TileNodes::of(t / ntx, t % ntx, nx, ny);
            let mut w = Window::new(tn.j0, tn.j1, tn.i0, tn.width(), settings.band);
            for &k in &bridge_members[bridge_start[t] as usize..bridge_start[t + 1] as usize] {
                let (b, bx) = &bridges[k as usize];
                w.bridge(b, dx, *bx);
            }
            for &i in &members[start[t] as usize..start[t + 1] as usize] {
                let (p, v) = (positions[i as usize], value[i as usize]);
                let (px, py) = offset(&p);
                let sh = shape(&settings, v, normal_of(normals, i as usize));
                if let Some(b) = node_box(px, py, sh.rad, &grid) {
                    w.splat(px, py, v, sh, dx, b);
                }
            }
            let mut vals = vec![0.0; tn.len()];
            w.write_to(&mut vals, settings.band);
            tile_piece(&vals, tn, &grid, level)
        })
        .collect();
    SplatIsolines {
        lines: link_pieces(pieces),
        tiles: tiles.len(),
        tiles_total: ntx * nty,
        gated,
        splats,
    }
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
        // In a scrambled order, so that a pair's first particle lies on either side of its
        // second.
        let mut pts = lattice_disk([0.3, 0.3], 0.1, d);
        pts.sort_by_key(|p| ((p[0] / d).round() as i64 * 7919 + (p[1] / d).round() as i64 * 104_729) % 1009);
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
        for st in [SplatSettings::for_spacing(d), SplatSettings::discs(d)] {
            let sp = splat_grid(&pts, &v, st, grid).unwrap();
            let normals = splat_normals(&pts, &v, &st);
            let oriented = normals.iter().filter(|n| **n != [0.0, 0.0]).count();
            if st.orient.is_some() {
                // The gated particles of the disk's rim.
                assert!(oriented > 10 && oriented < pts.len() / 2, "{oriented} oriented");
            } else {
                assert!(normals.is_empty());
            }
            let br = bridges(&pts, &v, &st);
            if let Some(b) = st.bridge {
                assert!(br.len() > 20, "{} bridges", br.len());
                // Every pair of shallow particles closer than the reach, once.
                let mut want = Vec::new();
                for i in 0..pts.len() {
                    for j in i + 1..pts.len() {
                        let d2 = (pts[i][0] - pts[j][0]).powi(2) + (pts[i][1] - pts[j][1]).powi(2);
                        if v[i] >= -b.depth && v[j] >= -b.depth && d2 < b.reach * b.reach {
                            want.push([i as u32, j as u32]);
                        }
                    }
                }
                let mut got = br.clone();
                got.sort_unstable();
                assert_eq!(got, want);
            } else {
                assert!(br.is_empty());
            }
            for j in 0..grid.ny {
                for i in 0..grid.nx {
                    // The min over the terms each particle is splatted with (module docs), in
                    // the splat's own arithmetic (offsets from the grid origin).
                    let mut want = st.band as f32;
                    let dx = grid.dx as f32;
                    for (k, (p, vi)) in pts.iter().zip(&v).enumerate() {
                        let (px, py) = ((p[0] - grid.origin[0]) as f32, (p[1] - grid.origin[1]) as f32);
                        let (ddx, ddy) = (i as f32 * dx - px, j as f32 * dx - py);
                        let d2 = ddx * ddx + ddy * ddy;
                        let n = normals.get(k).copied().unwrap_or([0.0, 0.0]);
                        let reach = if *vi >= -st.gate { st.band - vi } else { st.core };
                        let m = match st.orient {
                            Some(o) if *vi >= -st.gate && n != [0.0, 0.0] => o.margin as f32,
                            _ => 0.0,
                        };
                        if d2 < (reach * reach) as f32 {
                            let v32 = *vi as f32;
                            let t = (d2.sqrt() + (v32 - m)).max(n[0] * ddx + (n[1] * ddy + v32));
                            want = want.min(t);
                        }
                    }
                    for &[a, b] in &br {
                        let (pa, pb) = (pts[a as usize], pts[b as usize]);
                        let (px, py) = ((pa[0] - grid.origin[0]) as f32, (pa[1] - grid.origin[1]) as f32);
                        let (ex, ey) = ((pb[0] - pa[0]) as f32, (pb[1] - pa[1]) as f32);
                        let il2 = 1.0 / (ex * ex + ey * ey);
                        let il = il2.sqrt();
                        let (va, dv) = (v[a as usize] as f32, (v[b as usize] - v[a as usize]) as f32);
                        let (ddx, ddy) = (i as f32 * dx - px, j as f32 * dx - py);
                        let t = ex * il2 * ddx + ey * il2 * ddy;
                        let term = (ex * il * ddy - ey * il * ddx).abs() + (t * dv + va);
                        if (0.0..=1.0).contains(&t) {
                            want = want.min(term);
                        }
                    }
                    let want = if want >= st.band as f32 {
                        st.band
                    } else {
                        (want as f64).min(st.band)
                    };
                    assert_eq!(sp.field[j * grid.nx + i], want, "node ({j}, {i})");
                }
            }
            // Nodes no particle reaches are outside at exactly the clamp.
            assert!(sp.field.contains(&st.band) && sp.field.iter().all(|&v| v <= st.band));
        }
    }

    #[test]
    fn normals_of_a_lattice_block_point_out_of_its_faces() {
        // A block of 30 × 10 lattice points: the middle of its top row points up, of its
        // bottom row down, of its side columns sideways; its interior is too balanced to
        // orient (and every particle is gated here).
        let d = 0.02;
        let pts: Vec<[f64; 2]> = (0..10)
            .flat_map(|j| (0..30).map(move |i| [i as f64 * d, j as f64 * d]))
            .collect();
        let v = vec![-0.5 * d; pts.len()];
        let n = splat_normals(&pts, &v, &SplatSettings::for_spacing(d));
        let near = |i: usize, j: usize, want: [f32; 2]| {
            let got = n[j * 30 + i];
            assert!(
                (got[0] - want[0]).abs() < 1e-6 && (got[1] - want[1]).abs() < 1e-6,
                "({i}, {j}): {got:?}, want {want:?}"
            );
        };
        for i in 5..25 {
            near(i, 9, [0.0, 1.0]);
            near(i, 0, [0.0, -1.0]);
        }
        for j in 4..6 {
            near(0, j, [-1.0, 0.0]);
            near(29, j, [1.0, 0.0]);
        }
        for j in 3..7 {
            for i in 3..27 {
                assert_eq!(n[j * 30 + i], [0.0, 0.0], "interior ({i}, {j})");
            }
        }
        // Deep particles are never oriented.
        let deep = vec![-2.5 * d; pts.len()];
        assert!(splat_normals(&pts, &deep, &SplatSettings::for_spacing(d))
            .iter()
            .all(|n| *n == [0.0, 0.0]));
    }

    #[test]
    fn oriented_discs_of_exact_distances_fill_the_scallops_under_a_flat_surface() {
        // A lattice block whose particles carry their exact distance to the line half a
        // spacing above the top row. Neither shape crosses the line; plain discs leave
        // scallops under it between the top row's discs (radius d/2, touching only at the
        // line), which the oriented top row (cut at the line) partly fills.
        let d = 0.02;
        let top = 0.1 + 9.5 * d;
        let pts: Vec<[f64; 2]> = (0..10)
            .flat_map(|j| (0..30).map(move |i| [0.1 + i as f64 * d, 0.1 + j as f64 * d]))
            .collect();
        let v: Vec<f64> = pts.iter().map(|p| (p[1] - top).max(-S_CLIP * d)).collect();
        // A fine grid over 20 columns in the middle, from a spacing below the line to half one
        // above it, its nodes midway between lines of 0.01 d: the nodes inside above the line,
        // and the area outside below it (d² per column).
        let dx = 0.01 * d;
        let grid = GridSpec {
            origin: [0.1 + 5.0 * d, top - d + 0.5 * dx],
            dx,
            ny: 150,
            nx: 2000,
        };
        let gaps = |st: SplatSettings| -> (usize, f64) {
            let field = splat_grid(&pts, &v, st, grid).unwrap().field;
            let (mut above, mut missing) = (0, 0);
            for (j, row) in field.chunks(grid.nx).enumerate() {
                let y = grid.origin[1] + j as f64 * dx;
                for f in row {
                    above += (*f < 0.0 && y > top) as usize;
                    missing += (*f >= 0.0 && y < top) as usize;
                }
            }
            (above, missing as f64 * dx * dx / (d * d) / 20.0)
        };
        let oriented = gaps(SplatSettings {
            bridge: None,
            ..SplatSettings::for_spacing(d)
        });
        let (bridged, plain) = (gaps(SplatSettings::for_spacing(d)), gaps(SplatSettings::discs(d)));
        assert_eq!((oriented.0, bridged.0, plain.0), (0, 0, 0), "inside above the line");
        // Bridged (the default): the top row's neighbours d apart bridge their discs of radius
        // d/2 up to the line itself, so nothing is left below it.
        assert_eq!(bridged.1, 0.0, "bridged discs leave {} d² per column", bridged.1);
        // Plain: per column, the gap between the line and the second row's discs of radius
        // 1.5 d (flatter than the top row's of radius d/2): ∫ (1.5 − √(2.25 − x²)) dx over
        // |x| < ½, 0.0283 d².
        assert!(
            (plain.1 - 0.0283).abs() < 0.002,
            "plain discs leave {} d² per column",
            plain.1
        );
        // Oriented: the top row's shapes reach MARGIN beyond d/2 under the line, flat on it,
        // so the gap left is only where they and the second row's discs both fall short:
        // 0.0067 d² at MARGIN = 0.15 d (by quadrature of the same union).
        assert!(
            (oriented.1 - 0.0067).abs() < 0.0015,
            "oriented {} d² per column",
            oriented.1
        );
    }

    #[test]
    fn a_bridge_joins_two_shallow_discs_closer_than_its_reach() {
        // Two particles 1.4 d apart carrying −d/2 (discs of radius d/2): a bridge joins them
        // (the field at their midpoint is −d/2, the bridge's half-width); 1.9 d apart (beyond
        // BRIDGE) nothing does (the discs' +0.45 d there); plain discs never join. Across
        // the bridge, 1.05 d from the midpoint: carrying −0.9 d the bridge's 0.15 d, carrying
        // −1.1 d (deeper than BRIDGE_DEPTH) the discs' √(0.7² + 1.05²) − 1.1 = 0.162 d.
        let d = 0.02;
        let dx = 0.05 * d;
        let grid = GridSpec {
            origin: [0.0, 0.0],
            dx,
            ny: 61,
            nx: 61,
        };
        let at = |gap: f64, v: f64, rows_up: usize, st: SplatSettings| {
            // The midpoint on the node (20, 30).
            let pts = [
                [30.0 * dx - 0.5 * gap * d, 20.0 * dx],
                [30.0 * dx + 0.5 * gap * d, 20.0 * dx],
            ];
            splat_grid(&pts, &[v * d; 2], st, grid).unwrap().field[(20 + rows_up) * 61 + 30] / d
        };
        let near = |a: f64, b: f64| (a - b).abs() < 1e-5;
        let (bridged, plain) = (SplatSettings::for_spacing(d), SplatSettings::discs(d));
        assert!(near(at(1.4, -0.5, 0, bridged), -0.5));
        assert!(near(at(1.4, -0.5, 0, plain), 0.2));
        assert!(near(at(1.9, -0.5, 0, bridged), 0.45));
        assert!(near(at(1.4, -0.9, 21, bridged), 0.15));
        let discs = (0.7f64.powi(2) + 1.05f64.powi(2)).sqrt() - 1.1;
        assert!(near(at(1.4, -1.1, 21, bridged), discs));
    }

    /// The isolines' vertices as bit patterns, sorted (two contours of one field link the
    /// same crossings, in an order that depends on where they start).
    fn vertex_bits(lines: &[Polyline]) -> Vec<[u64; 2]> {
        let mut v: Vec<[u64; 2]> = lines
            .iter()
            .flatten()
            .map(|p| [p[0].to_bits(), p[1].to_bits()])
            .collect();
        v.sort_unstable();
        v.dedup();
        v
    }

    #[test]
    fn tiled_isolines_are_the_contour_of_the_whole_field() {
        // Two disks' distances with a deterministic error of up to ±0.15 d, at several grid
        // spacings: the band's tiles alone give exactly the whole field's isolines.
        let d = 0.02;
        let mut pts = lattice_disk([0.5, 0.5], 0.2, d);
        pts.extend(lattice_disk([1.0, 0.35], 0.06, d));
        let v: Vec<f64> = pts
            .iter()
            .enumerate()
            .map(|(i, p)| {
                let depth = [([0.5, 0.5], 0.2 + 0.5 * d), ([1.0, 0.35], 0.06 + 0.5 * d)]
                    .iter()
                    .map(|(c, r): &([f64; 2], f64)| r - ((p[0] - c[0]).powi(2) + (p[1] - c[1]).powi(2)).sqrt())
                    .fold(f64::NEG_INFINITY, f64::max);
                let noise = (((i * 7919) % 31) as f64 / 15.0 - 1.0) * 0.15 * d;
                (-depth + noise).max(-S_CLIP * d)
            })
            .collect();
        for dx in [0.25 * d, 0.5 * d, 0.8 * d] {
            let grid = GridSpec {
                origin: [0.2, 0.1],
                dx,
                nx: (1.0 / dx) as usize,
                ny: (0.7 / dx) as usize,
            };
            let st = SplatSettings::for_spacing(d);
            let full = splat_grid(&pts, &v, st, grid).unwrap();
            let want = contour::isolines(&full.field, grid, 0.0).unwrap();
            let got = splat_isolines(&pts, &v, st, grid, 0.0).unwrap();
            assert_eq!(want.len(), 2, "two loops at dx = {dx}");
            assert_eq!(got.lines.len(), want.len());
            assert_eq!(vertex_bits(&got.lines), vertex_bits(&want), "dx = {dx}");
            // (At the coarser spacings a tile is as wide as the big disk's radius.)
            let part = if dx < 0.3 * d {
                got.tiles_total / 2
            } else {
                got.tiles_total
            };
            assert!(got.tiles < part, "{} of {} tiles", got.tiles, got.tiles_total);
            assert_eq!(got.gated, full.gated);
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
        assert!(splat_isolines(&[[0.0, 0.0]], &[f64::INFINITY], st, g, 0.0).is_err());
        assert!(splat_isolines(&[[0.0, 0.0]], &[0.0], st, g, f64::NAN)
            .unwrap_err()
            .to_string()
            .contains("level"));
    }
}
