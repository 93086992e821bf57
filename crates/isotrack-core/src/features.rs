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
//! - `top` and `bottom`: how far the fluid reaches outward and inward of the particle along
//!   its outward normal `n̂ = −∇c/|∇c|` (the colour gradient of a kernel of support `1.6 h`),
//!   over the neighbours within `1.6 h`: `max_j (x_j − x_i)·n̂ / d` and `−min_j (x_j − x_i)·n̂ / d` (0 without
//!   neighbours; blending into the farthest neighbour's distance where the gradient is too
//!   weak to give a direction, `|∇c| d³ < 0.02`). A particle about `top` below a flat
//!   surface sees it directly; measured on the learned-surface study's frames (design.md §12),
//!   the two cut the isoline distance of a quick fit by a fifth (0.151 → 0.121 d);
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
use wide::{f32x4, CmpLt};

/// The invariant feature names, in their canonical order.
pub const INVARIANT_FEATURES: [&str; 12] = [
    "n", "n_wide", "wsum", "offset", "lam1", "lam2", "aniso", "grad", "rho", "p", "top", "bottom",
];

/// Below this colour gradient (`|∇c| d³`, wide kernel) `top` and `bottom` blend into the
/// farthest neighbour's distance (see `features_with`).
pub const REACH_GRAD: f64 = 0.02;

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

/// The Wendland C2 kernel of support `h` (2D), its constants computed once: the features'
/// sums run over some 60 neighbours of each particle, and divisions were most of their cost.
#[derive(Clone, Copy)]
struct Wendland {
    inv_h: f64,
    /// `7 / (π h²)`.
    a: f64,
    /// `−20 a / h²`: `W'(r) / r = g (1 − q)³`.
    g: f64,
}

impl Wendland {
    fn new(h: f64) -> Self {
        let a = 7.0 / (PI * h * h);
        Wendland {
            inv_h: 1.0 / h,
            a,
            g: -20.0 * a / (h * h),
        }
    }

    #[inline(always)]
    fn w(&self, r: f64) -> f64 {
        let q = r * self.inv_h;
        if q >= 1.0 {
            return 0.0;
        }
        let t = 1.0 - q;
        self.a * (t * t) * (t * t) * (1.0 + 4.0 * q)
    }

    /// `W'(r) / r` (finite at `r = 0`, where the offsets it multiplies vanish): the plain
    /// sums of the tests.
    #[cfg(test)]
    fn dw_over_r(&self, r: f64) -> f64 {
        let q = r * self.inv_h;
        if q >= 1.0 {
            return 0.0;
        }
        let t = 1.0 - q;
        self.g * t * t * t
    }
}

/// `Σ W` over a full square lattice of spacing `d` around one of its points.
fn lattice_wsum(d: f64, h: f64) -> f64 {
    let n = (h / d).ceil() as i64 + 1;
    let kernel = Wendland::new(h);
    let mut s = 0.0;
    for j in -n..=n {
        for i in -n..=n {
            s += kernel.w(((i * i + j * j) as f64).sqrt() * d);
        }
    }
    s
}

/// The [`INVARIANT_FEATURES`] of every particle, row-major `(n, INVARIANT_FEATURES.len())`
/// float32 in the input order. `density` and `pressure` are the solver's (one per particle).
pub fn invariant_features(
    positions: &[[f64; 2]],
    density: &[f32],
    pressure: &[f32],
    fp: FeatureParams,
) -> Result<Vec<f32>> {
    check_positions(positions)?;
    check_inputs(positions.len(), density, pressure, fp, None)?;
    // Cells of half the radius: fewer candidates per query.
    let index = PointIndex::with_reach(positions, WIDE * fp.h, 2);
    Ok(features_with(&index, positions, density, pressure, fp, None).0)
}

/// The colour gradients of the particles `which` (the second output of [`features_with`]:
/// `−Σ_j d² ∇W_ij · d` at support `h`, pointing out of the fluid, its length the `grad`
/// feature), from an index around them with the features' cells: the same sums, bit for bit,
/// as the features of a frame give those particles.
pub(crate) fn colour_gradients(positions: &[[f64; 2]], which: &[u32], d: f64, h: f64) -> Vec<[f32; 2]> {
    let index = PointIndex::around(positions, WIDE * h, 2, which);
    // Only the gradients are kept: the density and pressure columns are not read for them.
    let zeros = vec![0f32; positions.len()];
    let fp = FeatureParams {
        d,
        h,
        rho0: 1.0,
        k: 1.0,
    };
    features_with(&index, positions, &zeros, &zeros, fp, Some(which)).1
}

/// The checks of the features' inputs but the positions' (checked once by the caller): one
/// density and pressure per particle, finite for the particles `which` (all when `None`;
/// indices in range).
pub(crate) fn check_inputs(
    n: usize,
    density: &[f32],
    pressure: &[f32],
    fp: FeatureParams,
    which: Option<&[u32]>,
) -> Result<()> {
    fp.validate()?;
    if density.len() != n || pressure.len() != n {
        return Err(invalid(format!(
            "density ({}) and pressure ({}) need one value per particle ({n})",
            density.len(),
            pressure.len()
        )));
    }
    // Only the particles whose features are computed have their density and pressure read.
    let bad = |i: usize| !(density[i].is_finite() && pressure[i].is_finite());
    let first_bad = match which {
        Some(w) => w.iter().map(|&i| i as usize).find(|&i| bad(i)),
        None => (0..n).find(|&i| bad(i)),
    };
    if let Some(i) = first_bad {
        return Err(invalid(format!(
            "density and pressure must be finite (particle {i}: {}, {})",
            density[i], pressure[i]
        )));
    }
    Ok(())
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

/// Candidates per step of a particle's sums.
const LANES: usize = 4;

/// `LANES` candidates of one particle's scan: offsets `x_j − x_i` (f32, metres) and `d²`;
/// lanes past the scan's end or holding the particle itself are set beyond every support.
#[derive(Clone, Copy)]
struct Lanes {
    ox: f32x4,
    oy: f32x4,
    d2: f32x4,
}

/// The offsets `p − q` of up to four cell-ordered points, rounded to f32, `away` for the
/// point `i` itself and for the lanes past the points: a row's last, partial block of the
/// scan (and every block off x86-64).
#[inline(always)]
fn offsets_scalar(pts: &[[f64; 2]], ids: &[u32], q: [f64; 2], i: u32, away: f32) -> (f32x4, f32x4) {
    let (mut ox, mut oy) = ([away; LANES], [away; LANES]);
    for (l, (p, &id)) in pts.iter().zip(ids).take(LANES).enumerate() {
        if id != i {
            ox[l] = (p[0] - q[0]) as f32;
            oy[l] = (p[1] - q[1]) as f32;
        }
    }
    (f32x4::from(ox), f32x4::from(oy))
}

/// The offsets `p − q` of four cell-ordered points, rounded to f32, `away` for the point `i`
/// itself: the scan's lanes, bit for bit those of [`offsets_scalar`].
#[inline(always)]
fn offsets(pts: &[[f64; 2]], ids: &[u32], q: [f64; 2], i: u32, away: f32) -> (f32x4, f32x4) {
    assert!(pts.len() == LANES && ids.len() == LANES);
    #[cfg(target_arch = "x86_64")]
    {
        use std::arch::x86_64::*;
        // SSE2 is part of x86-64. The subtractions are the scalar ones, and a conversion rounds
        // to nearest as `as f32` does, so the lanes are the scalar path's bit for bit.
        // SAFETY: both slices hold four entries (asserted); `f32x4` is a `Pod` 16-byte vector,
        // the layout of `__m128`.
        unsafe {
            let p = pts.as_ptr() as *const f64;
            let (a, b) = (_mm_loadu_pd(p), _mm_loadu_pd(p.add(2)));
            let (c, d) = (_mm_loadu_pd(p.add(4)), _mm_loadu_pd(p.add(6)));
            let (qx, qy) = (_mm_set1_pd(q[0]), _mm_set1_pd(q[1]));
            let x = _mm_movelh_ps(
                _mm_cvtpd_ps(_mm_sub_pd(_mm_unpacklo_pd(a, b), qx)),
                _mm_cvtpd_ps(_mm_sub_pd(_mm_unpacklo_pd(c, d), qx)),
            );
            let y = _mm_movelh_ps(
                _mm_cvtpd_ps(_mm_sub_pd(_mm_unpackhi_pd(a, b), qy)),
                _mm_cvtpd_ps(_mm_sub_pd(_mm_unpackhi_pd(c, d), qy)),
            );
            let me = _mm_castsi128_ps(_mm_cmpeq_epi32(
                _mm_loadu_si128(ids.as_ptr() as *const __m128i),
                _mm_set1_epi32(i as i32),
            ));
            let far = _mm_and_ps(me, _mm_set1_ps(away));
            let x = _mm_or_ps(far, _mm_andnot_ps(me, x));
            let y = _mm_or_ps(far, _mm_andnot_ps(me, y));
            (
                std::mem::transmute::<__m128, f32x4>(x),
                std::mem::transmute::<__m128, f32x4>(y),
            )
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    offsets_scalar(pts, ids, q, i, away)
}

/// The largest lane.
fn hmax(v: f32x4) -> f32 {
    v.to_array().into_iter().fold(f32::NEG_INFINITY, f32::max)
}

/// As [`invariant_features`] with an index built for radius `≥ WIDE · h`, for every particle
/// or only those in `which`; with each row's colour gradient `−Σ_j d² ∇W_ij · d` as a vector
/// (the `grad` feature is its length; it points out of the fluid): the oriented splat's
/// normals (`surface::disc_normals`).
///
/// The sums run `LANES` candidates at a time (`f32x4`, one lane per candidate of the index's
/// cell-ordered scan, the lanes' partial sums added in one fixed order), masked instead of
/// branching on which candidates are neighbours: the same values for any thread count and on
/// every CPU (IEEE arithmetic, no fused multiply-add). Offsets are taken in f64 and rounded
/// once to f32, so their precision does not depend on the domain's size; the features are
/// f32 anyway. Against a plain f64 sum over the neighbours they differ by rounding only
/// (`tests::lane_sums_equal_a_plain_f64_sum`). Four lanes, not eight: the sixteen sums fit
/// the SSE registers (eight lanes, two registers each, spilled; measured slower).
pub(crate) fn features_with(
    index: &PointIndex,
    positions: &[[f64; 2]],
    density: &[f32],
    pressure: &[f32],
    fp: FeatureParams,
    which: Option<&[u32]>,
) -> (Vec<f32>, Vec<[f32; 2]>) {
    let width = INVARIANT_FEATURES.len();
    let FeatureParams { d, h, rho0, k } = fp;
    let norm = 1.0 / lattice_wsum(d, h);
    let wide = WIDE * h;
    let (kernel, kernel_wide) = (Wendland::new(h), Wendland::new(wide));
    let scan = index.cells_for(wide);
    // f32 constants of the two kernels (`W = a t⁴ (1 + 4q)`, `W'/r = g t³`, `t = 1 − q`).
    let (inv_h, a, g) = (kernel.inv_h as f32, kernel.a as f32, kernel.g as f32);
    let (inv_wide, g_wide) = (kernel_wide.inv_h as f32, kernel_wide.g as f32);
    let (h32, wide2) = (h as f32, (wide * wide) as f32);
    // Beyond every support: the offset of a lane that holds no neighbour.
    let away = (4.0 * wide) as f32;
    let rows = which.map_or(positions.len(), <[u32]>::len);
    let mut out = vec![0f32; rows * width];
    let mut gradients = vec![[0f32; 2]; rows];
    let (zero, one) = (f32x4::ZERO, f32x4::ONE);
    // Per thread: the scan's lanes, kept for the projections onto the normal (known only once
    // the colour gradient is summed).
    out.par_chunks_mut(width)
        .zip(gradients.par_iter_mut())
        .enumerate()
        .for_each_init(Vec::new, |lanes: &mut Vec<Lanes>, (r, (row, gradient))| {
            let i = which.map_or(r, |w| w[r] as usize);
            lanes.clear();
            let q = positions[i];
            for (s0, s1) in index.grid.ranges_within(q[0], q[1], scan).iter_ranges() {
                let (s0, s1) = (s0 as usize, s1 as usize);
                for c in (s0..s1).step_by(LANES) {
                    let (ox, oy) = if c + LANES <= s1 {
                        offsets(
                            &index.sorted[c..c + LANES],
                            &index.order[c..c + LANES],
                            q,
                            i as u32,
                            away,
                        )
                    } else {
                        offsets_scalar(&index.sorted[c..s1], &index.order[c..s1], q, i as u32, away)
                    };
                    let d2 = ox * ox + oy * oy;
                    // A block with no candidate within the wide support adds only zeros (±0 to
                    // sums that start at +0, 0 to maxima of values ≥ 0): skipped, the same bits.
                    // About half the scan's box lies outside that disc.
                    if d2.cmp_lt(f32x4::splat(wide2)).move_mask() != 0 {
                        lanes.push(Lanes { ox, oy, d2 });
                    }
                }
            }
            let [mut cnt_wide, mut nx, mut ny, mut far2] = [zero; 4];
            let [mut cnt, mut w_nb, mut cx, mut cy, mut cxx, mut cxy, mut cyy, mut gx, mut gy] = [zero; 9];
            for l in lanes.iter() {
                let in_wide = l.d2.cmp_lt(f32x4::splat(wide2));
                let r = l.d2.sqrt();
                let t = one - r * f32x4::splat(inv_wide);
                let gw = in_wide.blend(f32x4::splat(g_wide) * t * t * t, zero);
                cnt_wide += in_wide.blend(one, zero);
                nx += gw * l.ox;
                ny += gw * l.oy;
                far2 = far2.max(in_wide.blend(l.d2, zero));
                let in_h = r.cmp_lt(f32x4::splat(h32));
                if in_h.move_mask() == 0 {
                    continue; // the kernel's sums would add only ±0, as above
                }
                let q = r * f32x4::splat(inv_h);
                let t = one - q;
                let t2 = t * t;
                let w = in_h.blend(f32x4::splat(a) * (t2 * t2) * (one + f32x4::splat(4.0) * q), zero);
                let gk = in_h.blend(f32x4::splat(g) * t2 * t, zero);
                cnt += in_h.blend(one, zero);
                w_nb += w;
                cx += w * l.ox;
                cy += w * l.oy;
                cxx += w * l.ox * l.ox;
                cxy += w * l.ox * l.oy;
                cyy += w * l.oy * l.oy;
                gx += gk * l.ox;
                gy += gk * l.oy;
            }
            let sum = |v: f32x4| v.reduce_add() as f64;
            let (w_nb, cx, cy) = (sum(w_nb), sum(cx), sum(cy));
            let wsum = kernel.w(0.0) + w_nb;
            let (offset, lam1, lam2) = if w_nb > 0.0 {
                let (mx, my) = (cx / w_nb, cy / w_nb);
                let (a, b, c) = (sum(cxx) / w_nb, sum(cxy) / w_nb, sum(cyy) / w_nb);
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
            let (gx, gy) = (sum(gx), sum(gy));
            let grad = (gx * gx + gy * gy).sqrt() * d * d * d;
            *gradient = [(gx * d * d * d) as f32, (gy * d * d * d) as f32];
            // Σ W'(r)(x_j − x_i)/r is −∇c: it points out of the fluid. Where it is weak its
            // direction is noise (rounding, in a symmetric neighbourhood), so the reaches blend
            // into the direction-free farthest neighbour's distance below |∇c| d³ = REACH_GRAD
            // (measured on a dam-break frame at d = 0.02: median 0.29 at the surface, 0.07 at
            // 1.5–2.5 d deep, 0.011 at 2.5–3.4 d, 0.003 deeper).
            let (nx, ny) = (sum(nx), sum(ny));
            let gn = (nx * nx + ny * ny).sqrt();
            let far = (hmax(far2) as f64).sqrt();
            let (mut top, mut bottom) = (0.0f64, 0.0f64);
            if gn > 0.0 {
                let (ux, uy) = (f32x4::splat((nx / gn) as f32), f32x4::splat((ny / gn) as f32));
                let (mut up, mut down) = (zero, zero);
                for l in lanes.iter() {
                    let in_wide = l.d2.cmp_lt(f32x4::splat(wide2));
                    let t = l.ox * ux + l.oy * uy;
                    up = up.max(in_wide.blend(t, zero));
                    down = down.max(in_wide.blend(-t, zero));
                }
                (top, bottom) = (hmax(up) as f64, hmax(down) as f64);
            }
            let alpha = (gn * d * d * d / REACH_GRAD).min(1.0);
            let (top, bottom) = (far + alpha * (top - far), far + alpha * (bottom - far));
            let vals = [
                sum(cnt),
                sum(cnt_wide),
                wsum * norm,
                offset,
                lam1,
                lam2,
                aniso,
                grad,
                density[i] as f64 / rho0,
                pressure[i] as f64 / (k * rho0),
                top / d,
                bottom / d,
            ];
            for (o, v) in row.iter_mut().zip(vals) {
                *o = v as f32;
            }
        });
    (out, gradients)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    #[test]
    fn a_full_blocks_offsets_are_the_scalar_ones_bit_for_bit() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(7);
        for trial in 0..2000 {
            let pts: Vec<[f64; 2]> = (0..LANES)
                .map(|_| [rng.random_range(-3.0..3.0), rng.random_range(-1e3..1e3)])
                .collect();
            let ids: Vec<u32> = (0..LANES as u32).map(|l| l + 10 * (trial % 3)).collect();
            let q = [rng.random_range(-3.0..3.0), rng.random_range(-1e3..1e3)];
            let i = 10 * (trial % 3) + (trial % 5); // a lane's own id, or (4) none
            let (ax, ay) = offsets(&pts, &ids, q, i, 9.5);
            let (bx, by) = offsets_scalar(&pts, &ids, q, i, 9.5);
            let bits = |v: f32x4| v.to_array().map(f32::to_bits);
            assert_eq!((bits(ax), bits(ay)), (bits(bx), bits(by)), "trial {trial}");
        }
        // A partial block: the lanes past the points hold `away`.
        let (x, _) = offsets_scalar(&[[1.0, 2.0]], &[3], [0.5, 0.0], 0, 9.5);
        assert_eq!(x.to_array(), [0.5, 9.5, 9.5, 9.5]);
    }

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
        let w = INVARIANT_FEATURES.len();
        let row = |i: usize, j: usize| &f[(j * 30 + i) * w..(j * 30 + i + 1) * w];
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
        // The top row sees no fluid outward of it and 1.6 h of it inward; a particle three
        // rows down sees the surface three spacings up.
        // (1.6 h = 4.48 d: four rows.)
        assert!(top[10].abs() < 1e-4 && (top[11] - 4.0).abs() < 1e-4, "{top:?}");
        let below = row(15, 28);
        assert!(
            (below[10] - 1.0).abs() < 1e-4 && (below[11] - 4.0).abs() < 1e-4,
            "{below:?}"
        );
        // Deeper, the reach outward grows (and blends into the bulk's as the gradient fades).
        let tops: Vec<f32> = (22..30).rev().map(|j| row(15, j)[10]).collect();
        assert!(
            tops.windows(2).all(|w| w[0] <= w[1] + 1e-5) && tops[3] > tops[2] + 1.0,
            "{tops:?}"
        );
        // In the bulk the normal is undefined: both reaches are the farthest neighbour's
        // distance, √(4² + 2²) d.
        assert!(
            (bulk[10] - 20f32.sqrt()).abs() < 1e-4 && bulk[10] == bulk[11],
            "{bulk:?}"
        );
    }

    /// The features by their definitions (module docs): f64 sums over every other particle.
    fn plain_features(pts: &[[f64; 2]], fp: FeatureParams) -> Vec<[f64; 12]> {
        let FeatureParams { d, h, .. } = fp;
        let wide = WIDE * h;
        let (kernel, kernel_wide) = (Wendland::new(h), Wendland::new(wide));
        let norm = 1.0 / lattice_wsum(d, h);
        (0..pts.len())
            .map(|i| {
                let q = pts[i];
                let nb: Vec<[f64; 2]> = (0..pts.len())
                    .filter(|&j| j != i)
                    .map(|j| [pts[j][0] - q[0], pts[j][1] - q[1]])
                    .filter(|o| o[0] * o[0] + o[1] * o[1] < wide * wide)
                    .collect();
                let r = |o: &[f64; 2]| (o[0] * o[0] + o[1] * o[1]).sqrt();
                let close: Vec<&[f64; 2]> = nb.iter().filter(|o| r(o) < h).collect();
                let sum = |f: &dyn Fn(&[f64; 2]) -> f64| close.iter().map(|o| f(o)).sum::<f64>();
                let w_nb = sum(&|o| kernel.w(r(o)));
                let (mx, my) = (
                    sum(&|o| kernel.w(r(o)) * o[0]) / w_nb,
                    sum(&|o| kernel.w(r(o)) * o[1]) / w_nb,
                );
                let a = sum(&|o| kernel.w(r(o)) * o[0] * o[0]) / w_nb;
                let b = sum(&|o| kernel.w(r(o)) * o[0] * o[1]) / w_nb;
                let c = sum(&|o| kernel.w(r(o)) * o[1] * o[1]) / w_nb;
                let (tr, disc) = (0.5 * (a + c), (0.25 * (a - c) * (a - c) + b * b).sqrt());
                let (lam1, lam2) = ((tr + disc) / (d * d), (tr - disc).max(0.0) / (d * d));
                let (gx, gy) = (
                    sum(&|o| kernel.dw_over_r(r(o)) * o[0]),
                    sum(&|o| kernel.dw_over_r(r(o)) * o[1]),
                );
                let nx: f64 = nb.iter().map(|o| kernel_wide.dw_over_r(r(o)) * o[0]).sum();
                let ny: f64 = nb.iter().map(|o| kernel_wide.dw_over_r(r(o)) * o[1]).sum();
                let gn = (nx * nx + ny * ny).sqrt();
                let far = nb.iter().map(r).fold(0.0, f64::max);
                let proj: Vec<f64> = nb.iter().map(|o| (o[0] * nx + o[1] * ny) / gn).collect();
                let top = proj.iter().fold(0.0f64, |m, &t| m.max(t));
                let bottom = proj.iter().fold(0.0f64, |m, &t| m.max(-t));
                let alpha = (gn * d * d * d / REACH_GRAD).min(1.0);
                [
                    close.len() as f64,
                    nb.len() as f64,
                    (kernel.w(0.0) + w_nb) * norm,
                    (mx * mx + my * my).sqrt() / d,
                    lam1,
                    lam2,
                    lam2 / lam1,
                    (gx * gx + gy * gy).sqrt() * d * d * d,
                    1.0,
                    0.0,
                    (far + alpha * (top - far)) / d,
                    (far + alpha * (bottom - far)) / d,
                ]
            })
            .collect()
    }

    #[test]
    fn lane_sums_equal_a_plain_f64_sum() {
        // A disordered pool with a free surface, far from the origin (the offsets' rounding
        // must not grow with it), and a droplet.
        let d = 0.01;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let mut pts: Vec<[f64; 2]> = lattice(24, 12, d, [40.0, -7.0])
            .into_iter()
            .map(|p| {
                [
                    p[0] + rng.random_range(-0.2..0.2) * d,
                    p[1] + rng.random_range(-0.2..0.2) * d,
                ]
            })
            .collect();
        pts.extend([[40.1, -6.8], [40.1 + 0.9 * d, -6.8]]);
        let fp = FeatureParams {
            d,
            h: 2.8 * d,
            rho0: 1000.0,
            k: 2000.0,
        };
        let n = pts.len();
        let got = invariant_features(&pts, &vec![1000.0; n], &vec![0.0; n], fp).unwrap();
        let w = INVARIANT_FEATURES.len();
        for (i, want) in plain_features(&pts, fp).iter().enumerate() {
            for (k, (&g, &e)) in got[i * w..(i + 1) * w].iter().zip(want).enumerate() {
                assert!(
                    (g as f64 - e).abs() <= 1e-4 * e.abs().max(1.0),
                    "particle {i} {}: {g} against {e}",
                    INVARIANT_FEATURES[k]
                );
            }
        }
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
    fn the_lattice_count_is_twenty_at_the_default_support() {
        assert_eq!(lattice_count(0.02, 2.8 * 0.02), 20);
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
