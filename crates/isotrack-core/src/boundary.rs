//! Static boundary particles after Akinci et al. (2012): walls and obstacles are sampled with
//! particles of "volume" `ψ_b` (kg: rest density times area). They add `Σ_b ψ_b W` to the
//! fluid density and push with `−ψ_b p_i/ρ_i² ∇W`, so the fluid neither leaks (pressure
//! grows as it approaches) nor sticks (pressure is clamped at zero, and no viscosity acts
//! across the boundary: free slip).
//!
//! Akinci's `ψ_b = ρ0 / Σ_b' W(x_b − x_b')` is made for a single sampled layer, where it
//! stands in for the solid behind the surface. isotrack fills the solid to the kernel depth
//! with a lattice of the fluid's spacing instead, so each sample's volume is its lattice cell
//! (`ψ_b = ρ0·d²`) and a fluid particle at a flat wall sees exactly the density of a full
//! lattice. (Akinci's formula on such a thick band doubles the first layer's weight, which
//! over-compresses the fluid at walls; measured in the hydrostatic test.)

use crate::geometry::Polygon;
use crate::neighbors::CellGrid;
use crate::scene::Params;

/// Boundary particles sorted by cell, with their volumes scaled by ρ0 (kg/m²·m² = kg).
pub struct Boundary {
    pub x: Vec<[f32; 2]>,
    /// `ψ_b` in kg (rest density times the particle's area).
    pub psi: Vec<f32>,
    pub grid: CellGrid,
}

/// The wall lattice cell: close to `d × d`, with a whole number of cells across the box.
fn wall_cell(p: &Params) -> (f64, f64) {
    let w = p.domain_max[0] - p.domain_min[0];
    let h = p.domain_max[1] - p.domain_min[1];
    let nx = (w / p.d).round().max(1.0);
    let ny = (h / p.d).round().max(1.0);
    (w / nx, h / ny)
}

/// Lattice samples (spacing `d`) of the band of thickness `depth` just outside the box walls.
fn wall_samples(p: &Params, depth: f64, out: &mut Vec<[f64; 2]>) {
    let d = p.d;
    let layers = (depth / d).ceil() as i64;
    let (lo, hi) = (p.domain_min, p.domain_max);
    let (sx, sy) = wall_cell(p);
    let nx = ((hi[0] - lo[0]) / sx).round() as i64;
    let ny = ((hi[1] - lo[1]) / sy).round() as i64;
    for j in -layers..ny + layers {
        for i in -layers..nx + layers {
            if (0..nx).contains(&i) && (0..ny).contains(&j) {
                continue;
            }
            out.push([lo[0] + (i as f64 + 0.5) * sx, lo[1] + (j as f64 + 0.5) * sy]);
        }
    }
}

/// Lattice samples (spacing `d`, cell centres) inside a solid polygon, within `depth` of its
/// edge (the interior deeper than the kernel support never touches fluid).
fn polygon_samples(poly: &Polygon, p: &Params, depth: f64, out: &mut Vec<[f64; 2]>) {
    let d = p.d;
    let (lo, hi) = poly.bounds();
    let i0 = ((lo[0] - p.domain_min[0]) / d).floor() as i64 - 1;
    let i1 = ((hi[0] - p.domain_min[0]) / d).ceil() as i64 + 1;
    let j0 = ((lo[1] - p.domain_min[1]) / d).floor() as i64 - 1;
    let j1 = ((hi[1] - p.domain_min[1]) / d).ceil() as i64 + 1;
    for j in j0..=j1 {
        for i in i0..=i1 {
            let q = [
                p.domain_min[0] + (i as f64 + 0.5) * d,
                p.domain_min[1] + (j as f64 + 0.5) * d,
            ];
            if poly.contains(q) && poly.closest_boundary_point(q).1 <= depth {
                out.push(q);
            }
        }
    }
}

impl Boundary {
    pub fn new(p: &Params, obstacles: &[Polygon]) -> Self {
        let mut pts = Vec::new();
        let depth = p.h;
        if !p.open {
            wall_samples(p, depth, &mut pts);
        }
        let n_wall = pts.len();
        for o in obstacles {
            polygon_samples(o, p, depth, &mut pts);
        }
        let margin = 2.0 * p.h;
        let mut grid = CellGrid::covering(
            [p.domain_min[0] - margin, p.domain_min[1] - margin],
            [p.domain_max[0] + margin, p.domain_max[1] + margin],
            p.h,
        );
        let keys: Vec<u32> = pts.iter().map(|q| grid.cell_of(q[0], q[1]) as u32).collect();
        let mut order = Vec::new();
        grid.sort(&keys, &mut order);
        let x: Vec<[f32; 2]> = order
            .iter()
            .map(|&i| [pts[i as usize][0] as f32, pts[i as usize][1] as f32])
            .collect();
        // Wall cells are `sx × sy` (the box is split evenly), obstacle cells `d × d`.
        let (sx, sy) = wall_cell(p);
        let psi = order
            .iter()
            .map(|&i| (p.rho0 * if (i as usize) < n_wall { sx * sy } else { p.d * p.d }) as f32)
            .collect();
        Boundary { x, psi, grid }
    }

    pub fn len(&self) -> usize {
        self.x.len()
    }

    pub fn is_empty(&self) -> bool {
        self.x.is_empty()
    }
}
