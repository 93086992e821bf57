//! The per-frame pipeline, written once (design.md §1): a frame's particles → the ground truth
//! (Zhu–Bridson φ_i, its grid field and isolines, black) and the learned surface (features →
//! φ̂ → reconstruction `M` → isolines, red). A [`Tracker`] is built once from its settings
//! and an optional model; [`Tracker::frame`] builds the neighbor index of the frame's
//! positions once and every stage reuses it. The results are bit-identical to the separate
//! functions of `levelset`, `contour`, `surface` and `model` (same arithmetic in the same
//! order); the splat's isolines are those of [`crate::surface::splat_isolines`] (the band's
//! tiles only), which equal the contour of its whole field wherever the gate holds.
//! Lengths in metres; times in seconds.

use crate::contour::{isolines, Polyline};
use crate::error::{invalid, Result};
use crate::features::{
    check_inputs, colour_gradients, features_with, invariant_features, lattice_count, FeatureParams,
    INVARIANT_FEATURES, WIDE,
};
use crate::surface::{
    set_disc_normals, splat_grid_checked, splat_isolines_checked, splat_normals, SplatSettings, S_CLIP,
};

/// How many neighbours below a full lattice's count a particle may miss and still count
/// as having a full fluid neighbourhood (a particle one spacing below a flat surface misses 3
/// at `h = 2.8 d`).
pub const DEEP_MARGIN: i32 = 2;
/// A particle with a full neighbourhood within `ASK_REACH · d` of one without is still asked
/// to a surface model: a full neighbourhood does not mean deep (such particles lie as little
/// as 0.3 d below the surface in a disordered frame) and their discs fill the scallops
/// between the shallow ones. Measured with the exact target on the five test scenes
/// (d = 0.02 m, every 8th of the first 120 frames): the clip for every full neighbourhood
/// moves the isolines 0.134 d from the truth, for those farther than 1.5 d from a partial
/// one 0.055 (2.5 d: 0.052), the exact target everywhere 0.052.
pub const ASK_REACH: f64 = 1.5;
use crate::levelset::{self, check_positions, GridSpec, Method, Radius};
use crate::model::Model;
use crate::neighbors::PointIndex;
use rayon::prelude::*;
use std::time::Instant;

/// A particle whose density is below `RHO_ASK · ρ0` is asked whatever its count: a void
/// inside the fluid (a cavity a drag or a splash leaves, a few spacings wide) thins the
/// density of the particles around it while their counts stay full (measured: 20–23
/// neighbours at 0.73–0.96 ρ0 around the calm pool's cavities at d = 0.014 m, where 99 % of the
/// deep particles are at ≥ 0.996 ρ0). Left deep, their discs of the clip's radius cover the
/// cavity's isolines. Chosen on the training scenes' frames (every 16th of the first 240,
/// session 18's seed-0 model, isoline distance summed over the three; the rule emulated by
/// zeroing the thin particles' counts): no density rule 0.1030 d, 0.97 0.1029, 0.98 0.1019,
/// 0.99 0.1015 — 0.98 within 0.4 % of 0.99, which asks up to 40 % more particles on dynamic
/// frames for it. The rule is the tracker's only: a surface dataset's rows are picked by the
/// counts (`Thin` absent), as the shipped models were trained — trained on the thin rows too,
/// the three seeds scored worse on all 15 test scenes × spacings (design.md §12).
pub const RHO_ASK: f64 = 0.98;

/// The frame's densities and the rest density, for the thin particles' rule ([`RHO_ASK`]).
#[derive(Clone, Copy, Debug)]
pub struct Thin<'a> {
    pub density: &'a [f32],
    pub rho0: f64,
}

/// Which particles a surface model is asked about (the rest are deep and carry the clip
/// `−S_CLIP`): those with a partial fluid neighbourhood (`N < lattice count − DEEP_MARGIN` at
/// support `h`, `neighbors` the frame's counts; with `thin`, also a density below `RHO_ASK ·
/// ρ0`) and those within `ASK_REACH · d` of one. The tracker's rule has `thin`; a surface
/// dataset's rows (`dataset --preset surface`) are the rule without it.
pub fn asked_particles(pos: &[[f64; 2]], neighbors: &[i32], thin: Option<Thin>, d: f64, h: f64) -> Result<Vec<bool>> {
    check_neighbors(pos.len(), neighbors, thin, d, h)?;
    check_positions(pos)?;
    let partial = partial_particles(neighbors, thin, d, h);
    let reach = ASK_REACH * d;
    let index = PointIndex::around(pos, reach, 1, &partial);
    Ok(asked_near(&index, pos, &partial, reach))
}

/// The particles with a partial fluid neighbourhood: `N < lattice count − DEEP_MARGIN`, or
/// with `thin` a density below `RHO_ASK · ρ0` (a density that is not a number counts as thin,
/// so the features' check names its particle).
fn partial_particles(neighbors: &[i32], thin: Option<Thin>, d: f64, h: f64) -> Vec<u32> {
    let full = lattice_count(d, h) - DEEP_MARGIN;
    let below = thin.map(|t| (t.density, (RHO_ASK * t.rho0) as f32));
    let is_thin = |i: usize| below.is_some_and(|(rho, below)| rho[i].is_nan() || rho[i] < below);
    (0..neighbors.len() as u32)
        .filter(|&i| neighbors[i as usize] < full || is_thin(i as usize))
        .collect()
}

/// The `partial` particles and those within `reach` of one, on an index holding their
/// neighbourhoods (cells of at least `reach / 2`).
fn asked_near(index: &PointIndex, pos: &[[f64; 2]], partial: &[u32], reach: f64) -> Vec<bool> {
    // The searches in parallel, the marks (a set: any order gives the same) after them.
    let found: Vec<Vec<u32>> = partial
        .par_chunks(ASK_CHUNK)
        .map(|cs| {
            let mut found = Vec::with_capacity(8 * cs.len());
            for &c in cs {
                found.push(c);
                index.for_each_in_box(pos[c as usize], reach, |j, _| found.push(j as u32));
            }
            found
        })
        .collect();
    let mut asked = vec![false; pos.len()];
    for j in found.iter().flatten() {
        asked[*j as usize] = true;
    }
    asked
}

/// Partial neighbourhoods per parallel chunk of [`asked_near`]'s searches.
const ASK_CHUNK: usize = 512;

/// The particles a surface model is asked about ([`asked_particles`], in particle order) and
/// their [`INVARIANT_FEATURES`] rows, from one neighbour index: the features' (cells of
/// `WIDE · h / 2`), holding only the cells within reach of a partial neighbourhood. An asked
/// particle lies within `ASK_REACH · d` of a partial one, so within `a` cells of its cell, and
/// its features scan 2 cells around its own: the index holds the `2 + a` cells around every
/// partial one, which gives both queries what the whole index would (the same features, bit for
/// bit, as [`invariant_features`] of the whole frame; the same asked set).
pub fn asked_features(
    pos: &[[f64; 2]],
    neighbors: &[i32],
    density: &[f32],
    pressure: &[f32],
    fp: FeatureParams,
) -> Result<(Vec<u32>, Vec<f32>)> {
    asked_features_indexed(pos, neighbors, density, pressure, fp).map(|a| (a.which, a.x))
}

/// The particles a surface model is asked about ([`asked_features`]), their features and
/// colour gradients, and the index they were computed with, which holds every particle within
/// `1.6 h` of an asked one (the features' reach).
struct Asked {
    which: Vec<u32>,
    x: Vec<f32>,
    gradients: Vec<[f32; 2]>,
    index: PointIndex,
}

/// [`asked_features`] with their colour gradients and index.
fn asked_features_indexed(
    pos: &[[f64; 2]],
    neighbors: &[i32],
    density: &[f32],
    pressure: &[f32],
    fp: FeatureParams,
) -> Result<Asked> {
    check_positions(pos)?;
    let thin = Some(Thin { density, rho0: fp.rho0 });
    check_neighbors(pos.len(), neighbors, thin, fp.d, fp.h)?;
    let partial = partial_particles(neighbors, thin, fp.d, fp.h);
    let (wide, reach) = (WIDE * fp.h, ASK_REACH * fp.d);
    let cells = (reach / (0.5 * wide)).ceil() as usize;
    let indices = |asked: Vec<bool>| -> Vec<u32> { (0..pos.len() as u32).filter(|&i| asked[i as usize]).collect() };
    let (index, which) = if cells <= 2 {
        let index = PointIndex::around_cells(pos, wide, 2, 2 + cells, &partial);
        let which = indices(asked_near(&index, pos, &partial, reach));
        (index, which)
    } else {
        // A support so small against d (h < 0.94 d) that the asked reach spans more than two
        // of the features' cells: the asked set and the features from indices of their own.
        let which = indices(asked_particles(pos, neighbors, thin, fp.d, fp.h)?);
        (PointIndex::around(pos, wide, 2, &which), which)
    };
    check_inputs(pos.len(), density, pressure, fp, Some(&which))?;
    let (x, gradients) = features_with(&index, pos, density, pressure, fp, Some(&which));
    Ok(Asked {
        which,
        x,
        gradients,
        index,
    })
}

/// The reach of [`cap_depths`], in units of `d`. Measured with session 15's built-in model (dam break at
/// d = 0.014 and 0.028 m, every 8th of the first 120 frames, isoline distance from the truth):
/// 1.1 d 0.101 / 0.092 d, 1.5 d 0.099 / 0.090, 2 d 0.099 / 0.090 with the deep particles left
/// uncapped; 0.098 / 0.088 at 1.5 d capping them too; no cap 0.105 / 0.100 (design.md §12).
pub const CAP_REACH: f64 = 1.5;

/// Particles per parallel chunk of [`cap_depths`].
const CAP_CHUNK: usize = 512;

/// The predicted surface distances (units of `d`, negative inside) made consistent with the
/// asked particles' own: every particle `i` within `CAP_REACH · d` of an asked particle `j`
/// gets `s_i ← max(s_i, s_j − |x_i − x_j| / d)`, one pass, with the values before it (so any
/// order and thread count give the same bits). A signed distance is 1-Lipschitz, so the exact
/// target passes unchanged; a disc predicted too deep, which would bulge out of the union its
/// neighbours' discs draw, shrinks to what they allow. (The union of discs shows a disc too
/// large and hides one too small, and the model's errors are largest 0.5–2.5 d deep, design.md
/// §12.) Bounds below `floor` are not applied, and asked particles below it bound nobody: with
/// `floor` the splat's gate (`−GATE` less the offset), such a value draws only its core, inside
/// the fluid, whatever it is. `index` holds every particle within `radius` of an asked one when
/// its cells allow such a query; otherwise an index of their own is built.
fn cap_depths(index: &PointIndex, pos: &[[f64; 2]], asked: &[u32], s: &mut [f64], d: f64, floor: f64) {
    let radius = CAP_REACH * d;
    let own;
    let index = if radius <= index.max_radius() {
        index
    } else {
        own = PointIndex::around(pos, radius, 1, asked);
        &own
    };
    let (r2, dd) = (radius * radius, d * d);
    // The values in the index's slot order, so a query reads them where it reads the positions.
    let before: Vec<f64> = index.order.iter().map(|&i| s[i as usize]).collect();
    let bounds: Vec<Vec<(u32, f64)>> = asked
        .par_chunks(CAP_CHUNK)
        .map(|js| {
            let mut out = Vec::with_capacity(4 * js.len());
            for &j in js {
                let (q, sj) = (pos[j as usize], s[j as usize]);
                if sj < floor {
                    continue;
                }
                for (a, b) in index.grid.ranges_box(q[0], q[1], radius).iter_ranges() {
                    for slot in a as usize..b as usize {
                        let (v, p) = (before[slot], index.sorted[slot]);
                        let (dx, dy) = (p[0] - q[0], p[1] - q[1]);
                        let d2 = dx * dx + dy * dy;
                        let t = sj - v;
                        // A superset of the exact test below (`√d2 / d < t`, with a margin for
                        // rounding), one branch per candidate and rarely taken: which
                        // neighbours lie deeper than `sj` is unpredictable.
                        if (d2 < r2) & (t > 0.0) & (t * t * dd * (1.0 + 1e-6) > d2) {
                            let bound = sj - d2.sqrt() / d;
                            if bound > v && bound >= floor {
                                out.push((index.order[slot], bound));
                            }
                        }
                    }
                }
            }
            out
        })
        .collect();
    for &(i, b) in bounds.iter().flatten() {
        let v = &mut s[i as usize];
        *v = v.max(b);
    }
}

/// One neighbour count per particle, and a spacing and support that are positive lengths.
fn check_neighbors(n: usize, neighbors: &[i32], thin: Option<Thin>, d: f64, h: f64) -> Result<()> {
    if neighbors.len() != n {
        return Err(invalid(format!(
            "{} neighbour counts for {n} particles",
            neighbors.len()
        )));
    }
    if let Some(Thin { density, rho0 }) = thin {
        if density.len() != n {
            return Err(invalid(format!(
                "density ({}) needs one value per particle ({n})",
                density.len()
            )));
        }
        if !(rho0.is_finite() && rho0 > 0.0) {
            return Err(invalid(format!("rho0 must be positive and finite, got {rho0}")));
        }
    }
    if !(d.is_finite() && d > 0.0 && h.is_finite() && h > 0.0) {
        return Err(invalid(format!(
            "d and h must be positive finite lengths, got {d} and {h}"
        )));
    }
    Ok(())
}

/// What a tracker needs to know once: the particle radius `r` and Zhu–Bridson radius `R`
/// (m), the node grid of every field and the reconstruction of the learned values.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TrackerSettings {
    pub radius: f64,
    pub r_big: f64,
    pub grid: GridSpec,
    /// The reconstruction of the learned values: `Centroid`/`SoftMin` for models of φ_i,
    /// `Splat` for models of the surface distance (the model decides; a mismatch is refused).
    pub method: Method,
    /// What the invariant features need (spacing, support, rest density, stiffness); only
    /// models with `feature_set = "invariant"` use it.
    pub features: Option<FeatureParams>,
}

/// One frame's particles in id order: positions (m), pressure (Pa), density (kg/m², 2D) and
/// neighbor counts — what a simulation holds and a run file stores.
#[derive(Clone, Copy, Debug)]
pub struct FrameParticles<'a> {
    pub positions: &'a [[f32; 2]],
    pub pressure: &'a [f32],
    pub density: &'a [f32],
    pub neighbors: &'a [i32],
}

/// Where the learned values come from: the tracker's model, or values given by the caller
/// (an LSTM rollout, a baseline) with their offset c, both in the reconstruction's value
/// unit (metres for centroid and softmin, d for the splat).
#[derive(Clone, Copy, Debug)]
pub enum Values<'a> {
    Model,
    Given { phi_hat: &'a [f64], offset_c: f64 },
}

/// Which stages to run and what to keep.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Stages {
    /// φ_i at every particle.
    pub phi: bool,
    /// The ground-truth grid field and its isolines.
    pub truth: bool,
    /// φ̂, the learned field and its isolines (needs a model or given values).
    pub learned: bool,
    /// Return the grid fields too (otherwise only the isolines).
    pub fields: bool,
}

/// Wall time of each stage of one frame, s (zero for stages not run).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct StageTimes {
    /// Positions to f64 and the neighbor index (shared by every stage below but the splat,
    /// which needs none: not built when only the splat's stages run).
    pub index: f64,
    pub phi: f64,
    pub truth_grid: f64,
    pub truth_contour: f64,
    pub features: f64,
    pub inference: f64,
    /// The reconstruction; for the splat, its isolines too (one tiled pass), and the whole
    /// field when asked for.
    pub reconstruct: f64,
    /// Marching squares on the learned field (zero for the splat: part of `reconstruct`).
    pub learned_contour: f64,
}

/// The results of one frame; `None` for stages not run.
#[derive(Clone, Debug, Default)]
pub struct TrackedFrame {
    pub phi: Option<Vec<f64>>,
    pub truth_field: Option<Vec<f64>>,
    pub truth: Option<Vec<Polyline>>,
    /// φ̂ without the offset_c: the given values, or the model's f32 output widened (for a
    /// surface model, the deep particles' clip and [`cap_depths`] applied).
    pub phi_hat: Option<Vec<f64>>,
    pub learned_field: Option<Vec<f64>>,
    pub learned: Option<Vec<Polyline>>,
    pub times: StageTimes,
}

/// The per-frame pipeline with its settings and optional model.
#[derive(Clone, Debug)]
pub struct Tracker {
    settings: TrackerSettings,
    model: Option<Model>,
}

/// The model's input columns, row-major `(n, k)`, by feature name (design.md §2, `x, y, p,
/// rho, N`), exactly as `isotrack.frame_features` stacks them.
pub fn frame_features(p: &FrameParticles, names: &[String]) -> Result<Vec<f32>> {
    let n = p.positions.len();
    let k = names.len();
    let mut out = vec![0.0f32; n * k];
    for (c, name) in names.iter().enumerate() {
        let col: Box<dyn Fn(usize) -> f32> = match name.as_str() {
            "x" => Box::new(|i| p.positions[i][0]),
            "y" => Box::new(|i| p.positions[i][1]),
            "p" => Box::new(|i| p.pressure[i]),
            "rho" => Box::new(|i| p.density[i]),
            "N" => Box::new(|i| p.neighbors[i] as f32),
            other => return Err(invalid(format!("unknown feature {other:?}; known: x, y, p, rho, N"))),
        };
        for i in 0..n {
            out[i * k + c] = col(i);
        }
    }
    Ok(out)
}

impl Tracker {
    /// A tracker for frames drawn on `settings.grid`, with an optional model.
    pub fn new(settings: TrackerSettings, model: Option<Model>) -> Result<Self> {
        levelset::check_radius_r(&Radius::Uniform(settings.radius), 0, settings.r_big)?;
        settings.grid.validate()?;
        levelset::check_reconstruction(&[], 0, settings.r_big, 0.0, settings.method)?;
        if let Some(m) = &model {
            let splat = matches!(settings.method, Method::Splat(_));
            match (m.target.as_str(), splat) {
                ("surface_distance", false) => {
                    return Err(invalid(
                        "a model of the surface distance (target \"surface_distance\") draws with the splat \
                         reconstruction, not centroid or softmin",
                    ))
                }
                ("phi_zb", true) => {
                    return Err(invalid(
                        "a model of the paper's φ_i (target \"phi_zb\") draws with the centroid or softmin \
                         reconstruction, not splat",
                    ))
                }
                _ => {}
            }
            if m.feature_set == "invariant" && settings.features.is_none() {
                return Err(invalid(
                    "a model of the invariant features needs the tracker's feature parameters",
                ));
            }
        }
        Ok(Tracker { settings, model })
    }

    /// The model's inputs for a frame, row-major `(n, k)` in its feature order, and the
    /// particles they are of: for a model of the surface distance, those it is asked about
    /// ([`asked_features`], with the features' index); for other models every particle
    /// (`None`).
    fn model_inputs(&self, m: &Model, p: &FrameParticles, pos: &[[f64; 2]]) -> Result<(Option<Asked>, Vec<f32>)> {
        if m.feature_set != "invariant" {
            return Ok((None, frame_features(p, &m.features)?));
        }
        let fp = self.settings.features.expect("checked in new");
        let (which, all) = if m.target == "surface_distance" {
            let mut a = asked_features_indexed(pos, p.neighbors, p.density, p.pressure, fp)?;
            let x = std::mem::take(&mut a.x);
            (Some(a), x)
        } else {
            (None, invariant_features(pos, p.density, p.pressure, fp)?)
        };
        let w = INVARIANT_FEATURES.len();
        let cols: Vec<usize> = m
            .features
            .iter()
            .map(|f| INVARIANT_FEATURES.iter().position(|g| g == f).expect("checked on load"))
            .collect();
        if cols.iter().copied().eq(0..w) {
            return Ok((which, all)); // the canonical order (the built-in model's)
        }
        let mut x = vec![0f32; all.len() / w * cols.len()];
        for (row, src) in x.chunks_mut(cols.len()).zip(all.chunks(w)) {
            for (o, &c) in row.iter_mut().zip(&cols) {
                *o = src[c];
            }
        }
        Ok((which, x))
    }

    /// The oriented discs' normals: from the colour gradients the features computed when the
    /// splat's gradient is theirs (the same spacing and support), those of gated particles the
    /// model was not asked about (lifted by the depth cap) computed here, bit for bit what
    /// [`crate::surface::splat_grid`] computes for every gated particle.
    fn splat_normals(
        &self,
        pos: &[[f64; 2]],
        value: &[f64],
        st: SplatSettings,
        asked: Option<&Asked>,
    ) -> Vec<[f32; 2]> {
        let same = |a: f64, b: f64| (a - b).abs() <= 1e-12 * a.abs();
        let (Some(a), Some(o), Some(fp)) = (asked, st.orient, self.settings.features) else {
            return splat_normals(pos, value, &st);
        };
        if !(same(st.unit, fp.d) && same(o.reach, fp.h)) {
            return splat_normals(pos, value, &st);
        }
        let mut normals = vec![[0.0f32; 2]; pos.len()];
        set_disc_normals(&mut normals, value, &st, &a.which, &a.gradients);
        let mut was_asked = vec![false; pos.len()];
        for &i in &a.which {
            was_asked[i as usize] = true;
        }
        let rest: Vec<u32> = (0..pos.len() as u32)
            .filter(|&i| !was_asked[i as usize] && value[i as usize] >= -st.gate)
            .collect();
        if !rest.is_empty() {
            let grads = colour_gradients(pos, &rest, fp.d, fp.h);
            set_disc_normals(&mut normals, value, &st, &rest, &grads);
        }
        normals
    }

    pub fn settings(&self) -> &TrackerSettings {
        &self.settings
    }

    pub fn model(&self) -> Option<&Model> {
        self.model.as_ref()
    }

    /// Run `stages` on one frame. The learned stages use `values` (the model by default).
    pub fn frame(&self, p: &FrameParticles, stages: Stages, values: Values) -> Result<TrackedFrame> {
        let n = p.positions.len();
        if p.pressure.len() != n || p.density.len() != n || p.neighbors.len() != n {
            return Err(invalid(format!(
                "a frame needs one pressure, density and neighbor count per particle: {} \
                 positions, {} pressures, {} densities, {} neighbor counts",
                n,
                p.pressure.len(),
                p.density.len(),
                p.neighbors.len()
            )));
        }
        let s = &self.settings;
        let mut out = TrackedFrame::default();
        let t = Instant::now();
        let pos: Vec<[f64; 2]> = p.positions.par_iter().map(|q| [q[0] as f64, q[1] as f64]).collect();
        check_positions(&pos)?;
        // The splat needs no index (it buckets the particles by tile itself).
        let splat = match s.method {
            Method::Splat(st) => Some(st),
            _ => None,
        };
        let index =
            (stages.phi || stages.truth || (stages.learned && splat.is_none())).then(|| PointIndex::new(&pos, s.r_big));
        out.times.index = t.elapsed().as_secs_f64();
        let radius = Radius::Uniform(s.radius);
        if let Some(index) = index.as_ref().filter(|_| stages.phi || stages.truth) {
            let neg_r = levelset::neg_radius_sorted(index, radius);
            if stages.phi {
                let t = Instant::now();
                out.phi = Some(levelset::particles_indexed(index, &pos, &neg_r, s.r_big));
                out.times.phi = t.elapsed().as_secs_f64();
            }
            if stages.truth {
                let t = Instant::now();
                let field = levelset::grid_indexed(index, &neg_r, s.r_big, s.grid, Method::Centroid);
                out.times.truth_grid = t.elapsed().as_secs_f64();
                let t = Instant::now();
                out.truth = Some(isolines(&field, s.grid, 0.0)?);
                out.times.truth_contour = t.elapsed().as_secs_f64();
                out.truth_field = stages.fields.then_some(field);
            }
        }
        if stages.learned {
            let (phi_hat, offset_c, asked) = match values {
                Values::Given { phi_hat, offset_c } => (phi_hat.to_vec(), offset_c, None),
                Values::Model => {
                    let m = self.model.as_ref().ok_or_else(|| {
                        invalid("the learned stages need a model (the tracker has none) or given values")
                    })?;
                    let t = Instant::now();
                    // A surface model of the invariant features skips the deep particles (a
                    // full fluid neighbourhood and none but full ones within `ASK_REACH`):
                    // they lie deeper than the splat's gate, so they carry the clip without
                    // features or inference.
                    let (which, x) = self.model_inputs(m, p, &pos)?;
                    out.times.features = t.elapsed().as_secs_f64();
                    let t = Instant::now();
                    let mut y = vec![0.0f32; which.as_ref().map_or(n, |a| a.which.len())];
                    m.predict_into(&x, &mut y)?;
                    let phi_hat = match &which {
                        Some(a) => {
                            let mut all = vec![-S_CLIP; n];
                            for (&i, v) in a.which.iter().zip(&y) {
                                all[i as usize] = *v as f64;
                            }
                            let floor = splat.map_or(f64::NEG_INFINITY, |st| -st.gate / st.unit - m.offset_c);
                            let d = s.features.expect("a surface model's features, checked in new").d;
                            cap_depths(&a.index, &pos, &a.which, &mut all, d, floor);
                            all
                        }
                        None => y.iter().map(|&v| v as f64).collect(),
                    };
                    out.times.inference = t.elapsed().as_secs_f64();
                    (phi_hat, m.offset_c, which)
                }
            };
            levelset::check_reconstruction(&phi_hat, n, s.r_big, offset_c, s.method)?;
            let t = Instant::now();
            let u = s.method.value_unit();
            if let Some(st) = splat {
                // The isolines from the band's tiles alone (reconstruction and contour in one
                // pass, timed as the reconstruction); the whole field only when asked for.
                let value: Vec<f64> = phi_hat.iter().map(|v| (v + offset_c) * u).collect();
                let normals = self.splat_normals(&pos, &value, st, asked.as_ref());
                out.learned = Some(splat_isolines_checked(&pos, &value, &normals, st, s.grid, 0.0).lines);
                if stages.fields {
                    out.learned_field = Some(splat_grid_checked(&pos, &value, &normals, st, s.grid).field);
                }
                out.times.reconstruct = t.elapsed().as_secs_f64();
            } else {
                let index = index.as_ref().expect("built for every other reconstruction");
                let value: Vec<f64> = index
                    .order
                    .iter()
                    .map(|&i| (phi_hat[i as usize] + offset_c) * u)
                    .collect();
                let field = levelset::grid_indexed(index, &value, s.r_big, s.grid, s.method);
                out.times.reconstruct = t.elapsed().as_secs_f64();
                let t = Instant::now();
                out.learned = Some(isolines(&field, s.grid, 0.0)?);
                out.times.learned_contour = t.elapsed().as_secs_f64();
                out.learned_field = stages.fields.then_some(field);
            }
            out.phi_hat = Some(phi_hat);
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::levelset::{reconstruct_grid, zhu_bridson_grid, zhu_bridson_particles};
    use crate::surface::splat_grid;

    /// A pool and a drop, with made-up pressure, density and neighbor counts.
    struct Sample {
        x: Vec<[f32; 2]>,
        p: Vec<f32>,
        rho: Vec<f32>,
        nb: Vec<i32>,
    }

    impl Sample {
        fn particles(&self) -> FrameParticles<'_> {
            FrameParticles {
                positions: &self.x,
                pressure: &self.p,
                density: &self.rho,
                neighbors: &self.nb,
            }
        }
    }

    fn drop_and_pool() -> Sample {
        let d = 0.02f32;
        let mut x = Vec::new();
        for j in 0..8 {
            for i in 0..30 {
                x.push([0.01 + i as f32 * d + 0.003 * ((i * j) % 3) as f32, 0.01 + j as f32 * d]);
            }
        }
        for j in 0..4 {
            for i in 0..4 {
                x.push([0.3 + i as f32 * d, 0.4 + j as f32 * d]);
            }
        }
        let n = x.len();
        let p = (0..n).map(|i| (i % 7) as f32 * 10.0).collect();
        let rho = (0..n).map(|i| 990.0 + (i % 5) as f32).collect();
        let nb = (0..n).map(|i| (i % 19) as i32).collect();
        Sample { x, p, rho, nb }
    }

    fn settings() -> TrackerSettings {
        TrackerSettings {
            radius: 0.01,
            r_big: 0.04,
            grid: GridSpec {
                origin: [0.0, 0.0],
                dx: 0.01,
                ny: 61,
                nx: 81,
            },
            method: Method::Centroid,
            features: None,
        }
    }

    #[test]
    fn truth_stages_equal_the_separate_functions_bit_for_bit() {
        let sample = drop_and_pool();
        let x = &sample.x;
        let fp = sample.particles();
        let s = settings();
        let tr = Tracker::new(s, None).unwrap();
        let all = Stages {
            phi: true,
            truth: true,
            learned: false,
            fields: true,
        };
        let f = tr.frame(&fp, all, Values::Model).unwrap();
        let pos: Vec<[f64; 2]> = x.iter().map(|q| [q[0] as f64, q[1] as f64]).collect();
        let r = Radius::Uniform(s.radius);
        assert_eq!(f.phi.unwrap(), zhu_bridson_particles(&pos, r, s.r_big).unwrap());
        let field = zhu_bridson_grid(&pos, r, s.r_big, s.grid).unwrap();
        assert_eq!(f.truth.unwrap(), isolines(&field, s.grid, 0.0).unwrap());
        assert_eq!(f.truth_field.unwrap(), field);
        assert!(f.learned.is_none() && f.phi_hat.is_none());
    }

    #[test]
    fn given_values_equal_reconstruct_grid_and_minus_r_is_the_truth() {
        let sample = drop_and_pool();
        let x = &sample.x;
        let fp = sample.particles();
        let s = settings();
        let tr = Tracker::new(s, None).unwrap();
        let pos: Vec<[f64; 2]> = x.iter().map(|q| [q[0] as f64, q[1] as f64]).collect();
        let vals: Vec<f64> = (0..x.len()).map(|i| -0.004 - 0.0001 * (i % 11) as f64).collect();
        let st = Stages {
            phi: false,
            truth: true,
            learned: true,
            fields: true,
        };
        let f = tr
            .frame(
                &fp,
                st,
                Values::Given {
                    phi_hat: &vals,
                    offset_c: -0.002,
                },
            )
            .unwrap();
        let want = reconstruct_grid(&pos, &vals, s.r_big, s.grid, -0.002, Method::Centroid).unwrap();
        assert_eq!(f.learned_field.unwrap(), want);
        assert_eq!(f.learned.unwrap(), isolines(&want, s.grid, 0.0).unwrap());
        let minus_r = vec![-s.radius; x.len()];
        let g = tr
            .frame(
                &fp,
                st,
                Values::Given {
                    phi_hat: &minus_r,
                    offset_c: 0.0,
                },
            )
            .unwrap();
        assert_eq!(g.learned, g.truth);
    }

    #[test]
    fn splat_values_give_the_contour_of_splat_grid_with_or_without_the_field() {
        let sample = drop_and_pool();
        let fp = sample.particles();
        let d = 0.02;
        let s = TrackerSettings {
            method: Method::Splat(SplatSettings::for_spacing(d)),
            ..settings()
        };
        let tr = Tracker::new(s, None).unwrap();
        let pos: Vec<[f64; 2]> = sample.x.iter().map(|q| [q[0] as f64, q[1] as f64]).collect();
        // Values in d: the pool's top two rows and side columns, and the drop, shallow; the
        // rest deep.
        let vals: Vec<f64> = (0..pos.len())
            .map(|i| {
                if i >= 180 || i % 30 == 0 || i % 30 == 29 {
                    -0.5
                } else {
                    -3.0
                }
            })
            .collect();
        let metres: Vec<f64> = vals.iter().map(|v| (v + 0.1) * d).collect();
        let want_field = splat_grid(&pos, &metres, SplatSettings::for_spacing(d), s.grid)
            .unwrap()
            .field;
        let want = isolines(&want_field, s.grid, 0.0).unwrap();
        assert!(!want.is_empty());
        // The vertices as a set: a closed loop repeats its first vertex, and where a contour
        // starts a loop depends on the order it meets the crossings.
        let bits = |l: &[Polyline]| {
            let mut v: Vec<[u64; 2]> = l.iter().flatten().map(|p| [p[0].to_bits(), p[1].to_bits()]).collect();
            v.sort_unstable();
            v.dedup();
            v
        };
        for fields in [false, true] {
            let st = Stages {
                phi: false,
                truth: false,
                learned: true,
                fields,
            };
            let given = Values::Given {
                phi_hat: &vals,
                offset_c: 0.1,
            };
            let f = tr.frame(&fp, st, given).unwrap();
            let lines = f.learned.unwrap();
            assert_eq!(lines.len(), want.len());
            assert_eq!(bits(&lines), bits(&want));
            assert_eq!(f.learned_field, fields.then(|| want_field.clone()));
            assert_eq!(f.times.learned_contour, 0.0, "the splat contours its tiles itself");
        }
    }

    #[test]
    fn features_are_stacked_by_name_and_unknown_names_refused() {
        let sample = drop_and_pool();
        let (x, rho, nb) = (&sample.x, &sample.rho, &sample.nb);
        let fp = sample.particles();
        let names: Vec<String> = ["N", "x", "rho"].iter().map(|s| s.to_string()).collect();
        let f = frame_features(&fp, &names).unwrap();
        assert_eq!(&f[3..6], &[nb[1] as f32, x[1][0], rho[1]]);
        let bad = frame_features(&fp, &["z".to_string()]).unwrap_err().to_string();
        assert!(bad.contains("unknown feature \"z\""), "{bad}");
    }

    #[test]
    fn bad_frames_and_settings_are_named() {
        let sample = drop_and_pool();
        let tr = Tracker::new(settings(), None).unwrap();
        let short = FrameParticles {
            pressure: &sample.p[1..],
            ..sample.particles()
        };
        let st = Stages {
            phi: true,
            truth: true,
            learned: false,
            fields: false,
        };
        assert!(tr
            .frame(&short, st, Values::Model)
            .unwrap_err()
            .to_string()
            .contains("pressures"));
        let mut xn = sample.x.clone();
        xn[3][1] = f32::NAN;
        let fp = FrameParticles {
            positions: &xn,
            ..sample.particles()
        };
        assert!(tr
            .frame(&fp, st, Values::Model)
            .unwrap_err()
            .to_string()
            .contains("particle 3"));
        let fp = sample.particles();
        let learned = Stages {
            phi: false,
            truth: false,
            learned: true,
            fields: false,
        };
        assert!(tr
            .frame(&fp, learned, Values::Model)
            .unwrap_err()
            .to_string()
            .contains("need a model"));
        let mut s = settings();
        s.r_big = 0.0;
        assert!(Tracker::new(s, None).is_err());
        let mut s = settings();
        s.grid.nx = 0;
        assert!(Tracker::new(s, None).is_err());
    }

    #[test]
    fn full_neighbourhoods_next_to_partial_ones_are_asked_and_the_rest_are_deep() {
        // A pool of 40 x 20 on a square lattice: the true neighbour counts at h = 2.8 d, so
        // the rows within 2 d of the walls and surface have partial neighbourhoods.
        let d = 0.02;
        let h = 2.8 * d;
        let (nx, ny) = (40usize, 20usize);
        let pos: Vec<[f64; 2]> = (0..nx * ny)
            .map(|k| [(k % nx) as f64 * d, (k / nx) as f64 * d])
            .collect();
        let idx = PointIndex::new(&pos, h);
        let nb: Vec<i32> = pos
            .iter()
            .map(|&q| {
                let mut c = -1; // itself
                idx.for_each_within(q, h, |_, _| c += 1);
                c
            })
            .collect();
        let rho0 = 1000.0;
        let mut rho = vec![rho0 as f32; pos.len()];
        let asked = asked_particles(&pos, &nb, Some(Thin { density: &rho, rho0 }), d, h).unwrap();
        let full = lattice_count(d, h) - DEEP_MARGIN;
        for (k, q) in pos.iter().enumerate() {
            // Distance in spacings to the nearest particle with a partial neighbourhood.
            let near = (0..pos.len())
                .filter(|&j| nb[j] < full)
                .map(|j| ((pos[j][0] - q[0]).powi(2) + (pos[j][1] - q[1]).powi(2)).sqrt() / d)
                .fold(f64::INFINITY, f64::min);
            assert_eq!(
                asked[k],
                near < ASK_REACH,
                "particle {k} at {q:?}: {near} d from a partial one"
            );
        }
        // Partial: the two rows and columns at each wall and the surface; asked besides: the
        // ring one spacing inside them; deep: the rest.
        let deep = asked.iter().filter(|&&a| !a).count();
        assert_eq!(deep, (nx - 6) * (ny - 6));
        // A deep particle thinned below RHO_ASK (a void beside it) is partial whatever its
        // count: it and the particles within ASK_REACH of it are asked; at RHO_ASK it is not.
        // A density that is not a number counts as thin.
        let mid = (ny / 2) * nx + nx / 2;
        assert!(!asked[mid] && nb[mid] >= full);
        rho[mid] = (RHO_ASK * rho0) as f32;
        assert_eq!(
            asked_particles(&pos, &nb, Some(Thin { density: &rho, rho0 }), d, h).unwrap(),
            asked
        );
        rho[mid] = 0.97 * rho0 as f32;
        let thin = asked_particles(&pos, &nb, Some(Thin { density: &rho, rho0 }), d, h).unwrap();
        for (k, q) in pos.iter().enumerate() {
            let r = ((q[0] - pos[mid][0]).powi(2) + (q[1] - pos[mid][1]).powi(2)).sqrt() / d;
            assert_eq!(
                thin[k],
                asked[k] || r < ASK_REACH,
                "particle {k}, {r} d from the thin one"
            );
        }
        assert_eq!(
            thin.iter().filter(|&&a| a).count(),
            asked.iter().filter(|&&a| a).count() + 9
        );
        // Without the densities (a dataset's rows) the counts alone decide.
        assert_eq!(asked_particles(&pos, &nb, None, d, h).unwrap(), asked);
        rho[mid] = f32::NAN;
        assert_eq!(
            asked_particles(&pos, &nb, Some(Thin { density: &rho, rho0 }), d, h).unwrap(),
            thin
        );
        rho[mid] = rho0 as f32;
        assert!(asked_particles(&pos, &nb[1..], None, d, h)
            .unwrap_err()
            .to_string()
            .contains("neighbour counts"));
        assert!(asked_particles(
            &pos,
            &nb,
            Some(Thin {
                density: &rho[1..],
                rho0
            }),
            d,
            h
        )
        .unwrap_err()
        .to_string()
        .contains("one value per particle"));
        assert!(asked_particles(
            &pos,
            &nb,
            Some(Thin {
                density: &rho,
                rho0: 0.0
            }),
            d,
            h
        )
        .unwrap_err()
        .to_string()
        .contains("rho0"));
        let mut bad = pos.clone();
        bad[5][0] = f64::NAN;
        assert!(asked_particles(&bad, &nb, None, d, h)
            .unwrap_err()
            .to_string()
            .contains("particle 5"));
    }

    /// A jittered pool with a splash above it and the true neighbour counts at `h`.
    fn splash(d: f64, h: f64, seed: u64) -> (Vec<[f64; 2]>, Vec<i32>) {
        let mut state = seed;
        let mut jitter = move || {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((state >> 11) as f64 / (1u64 << 53) as f64 - 0.5) * 0.3 * d
        };
        let mut pos = Vec::new();
        for j in 0..18 {
            for i in 0..50 {
                pos.push([i as f64 * d + jitter(), j as f64 * d + jitter()]);
            }
        }
        for k in 0..40 {
            let a = k as f64 * 0.7;
            pos.push([0.5 + (4.0 + a.sin()) * d * a.cos(), 0.6 + (4.0 + a.sin()) * d * a.sin()]);
        }
        let idx = PointIndex::new(&pos, h);
        let nb = pos
            .iter()
            .map(|&q| {
                let mut c = -1;
                idx.for_each_within(q, h, |_, _| c += 1);
                c
            })
            .collect();
        (pos, nb)
    }

    #[test]
    fn asked_features_are_the_asked_rows_of_the_whole_frames_features_bit_for_bit() {
        let d = 0.02;
        for (h, seed) in [(2.8 * d, 1), (2.8 * d, 2), (2.0 * d, 3), (4.0 * d, 4)] {
            let (pos, nb) = splash(d, h, seed);
            let n = pos.len();
            let rho: Vec<f32> = (0..n).map(|i| 990.0 + (i % 7) as f32).collect();
            let p: Vec<f32> = (0..n).map(|i| (i % 5) as f32 * 3.0).collect();
            let fp = FeatureParams {
                d,
                h,
                rho0: 1000.0,
                k: 2000.0,
            };
            let asked = asked_particles(
                &pos,
                &nb,
                Some(Thin {
                    density: &rho,
                    rho0: fp.rho0,
                }),
                d,
                h,
            )
            .unwrap();
            let (which, x) = asked_features(&pos, &nb, &rho, &p, fp).unwrap();
            let expected: Vec<u32> = (0..n as u32).filter(|&i| asked[i as usize]).collect();
            assert_eq!(which, expected, "h = {h}");
            assert!(
                which.len() > 50 && which.len() < n,
                "{} of {n} asked at h = {h}",
                which.len()
            );
            let all = invariant_features(&pos, &rho, &p, fp).unwrap();
            let w = INVARIANT_FEATURES.len();
            for (r, &i) in which.iter().enumerate() {
                let i = i as usize;
                assert_eq!(x[r * w..(r + 1) * w], all[i * w..(i + 1) * w], "particle {i}, h = {h}");
            }
            // Only the asked particles' pressure is read: a NaN deep down is no error; a
            // density that is not a number makes its particle asked, and named.
            let deep = (0..n).find(|&i| !asked[i]).unwrap();
            let mut bad = p.clone();
            bad[deep] = f32::NAN;
            assert!(asked_features(&pos, &nb, &rho, &bad, fp).is_ok());
            bad[which[0] as usize] = f32::NAN;
            let e = asked_features(&pos, &nb, &rho, &bad, fp).unwrap_err().to_string();
            assert!(e.contains(&format!("particle {}", which[0])), "{e}");
            let mut bad = rho.clone();
            bad[deep] = f32::NAN;
            let e = asked_features(&pos, &nb, &bad, &p, fp).unwrap_err().to_string();
            assert!(e.contains(&format!("particle {deep}")), "{e}");
        }
    }

    /// `cap_depths` by brute force: every pair, the values before the pass.
    fn cap_by_pairs(pos: &[[f64; 2]], asked: &[u32], s: &[f64], d: f64, floor: f64) -> Vec<f64> {
        let mut out = s.to_vec();
        for &j in asked {
            let q = pos[j as usize];
            for (i, p) in pos.iter().enumerate() {
                let d2 = (p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2);
                let b = s[j as usize] - d2.sqrt() / d;
                if d2 < (CAP_REACH * d).powi(2) && b >= floor {
                    out[i] = out[i].max(b);
                }
            }
        }
        out
    }

    #[test]
    fn the_depth_cap_keeps_a_signed_distance_and_shrinks_a_disc_too_deep() {
        let d = 0.02;
        for (h, seed) in [(2.8 * d, 6), (0.9 * d, 7)] {
            // h = 0.9 d: the features' cells are too small for the cap's reach (its own index).
            let (pos, nb) = splash(d, 2.8 * d, seed);
            let n = pos.len();
            let fp = FeatureParams {
                d,
                h,
                rho0: 1000.0,
                k: 2000.0,
            };
            let nb = if h < d { vec![-3; n] } else { nb };
            let Asked { index, which, .. } =
                asked_features_indexed(&pos, &nb, &vec![1000.0; n], &vec![0.0; n], fp).unwrap();
            assert!(which.len() > 50, "{} asked", which.len());
            // The exact target (a signed distance, clipped) passes unchanged.
            let exact: Vec<f64> = crate::surface::surface_distance(&pos, 0.5 * d, 2.0 * d, 0.25 * d, S_CLIP * d)
                .unwrap()
                .iter()
                .map(|v| v / d)
                .collect();
            let mut capped = exact.clone();
            cap_depths(&index, &pos, &which, &mut capped, d, f64::NEG_INFINITY);
            let moved = exact.iter().zip(&capped).map(|(a, b)| b - a).fold(0.0, f64::max);
            assert!(moved < 1e-9, "the exact target moved by {moved} d at h = {h}");
            // One asked particle predicted 2 d too deep is pulled back to within its
            // neighbours' bound; the others move as the pairwise rule says, bit for bit.
            let mut noisy = exact.clone();
            let k = which[which.len() / 2] as usize;
            noisy[k] -= 2.0;
            for (i, v) in noisy.iter_mut().enumerate() {
                *v += 0.05 * ((i * 7919 % 13) as f64 / 13.0 - 0.5);
            }
            let expected = cap_by_pairs(&pos, &which, &noisy, d, f64::NEG_INFINITY);
            let mut got = noisy.clone();
            cap_depths(&index, &pos, &which, &mut got, d, f64::NEG_INFINITY);
            assert_eq!(got, expected, "h = {h}");
            // With a floor: no bound below it is applied.
            let floored = cap_by_pairs(&pos, &which, &noisy, d, -2.0);
            assert_ne!(floored, expected, "h = {h}");
            let mut got_floored = noisy.clone();
            cap_depths(&index, &pos, &which, &mut got_floored, d, -2.0);
            assert_eq!(got_floored, floored, "h = {h}");
            assert!(got[k] > noisy[k] + 1.0, "{} → {}", noisy[k], got[k]);
            assert!(got.iter().zip(&noisy).any(|(a, b)| a != b && (a - b).abs() < 0.1));
        }
    }

    #[test]
    fn asked_features_at_a_support_below_the_spacing_and_without_a_surface() {
        // h = 0.9 d: the asked reach spans three of the features' cells (the separate indices);
        // every count below the (zero) lattice count is partial.
        let d = 0.02;
        let fp = FeatureParams {
            d,
            h: 0.9 * d,
            rho0: 1000.0,
            k: 2000.0,
        };
        let (pos, _) = splash(d, 2.8 * d, 5);
        let n = pos.len();
        let (rho, p) = (vec![1000.0f32; n], vec![0.0f32; n]);
        let (which, x) = asked_features(&pos, &vec![-3; n], &rho, &p, fp).unwrap();
        assert_eq!(which, (0..n as u32).collect::<Vec<_>>());
        assert_eq!(x, invariant_features(&pos, &rho, &p, fp).unwrap());
        // No partial neighbourhood: nobody is asked.
        let (which, x) = asked_features(&pos, &vec![50; n], &rho, &p, fp).unwrap();
        assert!(which.is_empty() && x.is_empty());
        assert!(asked_features(&pos, &vec![50; n - 1], &rho, &p, fp)
            .unwrap_err()
            .to_string()
            .contains("neighbour counts"));
        assert!(asked_features(&pos, &vec![50; n], &rho[1..], &p, fp)
            .unwrap_err()
            .to_string()
            .contains("one value per particle"));
    }
}
