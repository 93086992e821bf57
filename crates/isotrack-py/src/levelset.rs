//! Bindings of `levelset` and `contour`. Inputs arrive validated and contiguous float64 from
//! the Python wrappers (`isotrack/_arrays.py`); the GIL is released during the work.

use crate::guard;
use isotrack_core::levelset::{self as ls, GridSpec, Method, Radius};
use numpy::{IntoPyArray, PyArray1, PyArray2, PyReadonlyArray1, PyReadonlyArray2};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;

fn points(a: &PyReadonlyArray2<f64>) -> PyResult<Vec<[f64; 2]>> {
    let v = a.as_array();
    if v.ncols() != 2 {
        return Err(PyValueError::new_err(format!(
            "positions must have shape (N, 2), got {:?}",
            v.shape()
        )));
    }
    Ok(v.rows().into_iter().map(|r| [r[0], r[1]]).collect())
}

pub(crate) fn grid(origin: (f64, f64), dx: f64, shape: (usize, usize)) -> GridSpec {
    GridSpec {
        origin: [origin.0, origin.1],
        dx,
        ny: shape.0,
        nx: shape.1,
    }
}

/// φ_i at every particle. `radius` is a float or, as `radius_array`, one value per particle.
#[pyfunction]
#[pyo3(signature = (positions, radius, r_big, radius_array=None))]
pub fn zhu_bridson_particles<'py>(
    py: Python<'py>,
    positions: PyReadonlyArray2<'py, f64>,
    radius: f64,
    r_big: f64,
    radius_array: Option<PyReadonlyArray1<'py, f64>>,
) -> PyResult<Bound<'py, PyArray1<f64>>> {
    let pts = points_view(&positions)?;
    let radii: Option<Vec<f64>> = radius_array.map(|a| a.as_array().to_vec());
    let out = py.detach(|| {
        guard(|| {
            let r = match &radii {
                Some(v) => Radius::PerParticle(v),
                None => Radius::Uniform(radius),
            };
            ls::zhu_bridson_particles(&pts, r, r_big)
        })
    })?;
    Ok(out.into_pyarray(py))
}

#[pyfunction]
#[pyo3(signature = (positions, radius, r_big, origin, dx, shape, radius_array=None))]
pub fn zhu_bridson_grid<'py>(
    py: Python<'py>,
    positions: PyReadonlyArray2<'py, f64>,
    radius: f64,
    r_big: f64,
    origin: (f64, f64),
    dx: f64,
    shape: (usize, usize),
    radius_array: Option<PyReadonlyArray1<'py, f64>>,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let pts = points_view(&positions)?;
    let radii: Option<Vec<f64>> = radius_array.map(|a| a.as_array().to_vec());
    let g = grid(origin, dx, shape);
    let out = py.detach(|| {
        guard(|| {
            let r = match &radii {
                Some(v) => Radius::PerParticle(v),
                None => Radius::Uniform(radius),
            };
            ls::zhu_bridson_grid(&pts, r, r_big, g)
        })
    })?;
    Ok(numpy::ndarray::Array2::from_shape_vec(shape, out)
        .expect("shape checked")
        .into_pyarray(py))
}

#[pyfunction]
#[pyo3(signature = (positions, phi, r_big, origin, dx, shape, offset_c, method, tau, d=None))]
pub fn reconstruct_grid<'py>(
    py: Python<'py>,
    positions: PyReadonlyArray2<'py, f64>,
    phi: PyReadonlyArray1<'py, f64>,
    r_big: f64,
    origin: (f64, f64),
    dx: f64,
    shape: (usize, usize),
    offset_c: f64,
    method: &str,
    tau: f64,
    d: Option<f64>,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let pts = points_view(&positions)?;
    let phi = phi.as_array().to_vec();
    let method = method_of(method, tau, d)?;
    let g = grid(origin, dx, shape);
    let out = py.detach(|| guard(|| ls::reconstruct_grid(&pts, &phi, r_big, g, offset_c, method)))?;
    Ok(numpy::ndarray::Array2::from_shape_vec(shape, out)
        .expect("shape checked")
        .into_pyarray(py))
}

/// A reconstruction by name: "centroid", "softmin" (with its τ, m), "splat" (the learned
/// surface's oriented and bridged discs, its lengths from the spacing `d`, m) or "discs" (the
/// splat with plain discs and no bridges).
pub(crate) fn method_of(name: &str, tau: f64, d: Option<f64>) -> PyResult<Method> {
    use isotrack_core::surface::SplatSettings;
    let spacing = || d.ok_or_else(|| PyValueError::new_err(format!("the {name} reconstruction needs the spacing d")));
    match name {
        "centroid" => Ok(Method::Centroid),
        "softmin" => Ok(Method::SoftMin { tau }),
        "splat" => Ok(Method::Splat(SplatSettings::for_spacing(spacing()?))),
        "discs" => Ok(Method::Splat(SplatSettings::discs(spacing()?))),
        other => Err(PyValueError::new_err(format!(
            "unknown reconstruction method {other:?}; expected 'centroid', 'softmin', 'splat' or 'discs'"
        ))),
    }
}

/// Signed distance (m) from each particle to the Zhu–Bridson zero isoline drawn at `dx`,
/// clipped at `±clip` (the learned surface's target, before dividing by d).
#[pyfunction]
pub fn surface_distance<'py>(
    py: Python<'py>,
    positions: PyReadonlyArray2<'py, f64>,
    radius: f64,
    r_big: f64,
    dx: f64,
    clip: f64,
) -> PyResult<Bound<'py, PyArray1<f64>>> {
    let pts = points_view(&positions)?;
    let out = py.detach(|| guard(|| isotrack_core::surface::surface_distance(&pts, radius, r_big, dx, clip)))?;
    Ok(out.into_pyarray(py))
}

/// The invariant features (N, len(INVARIANT_FEATURES)) float32 of a frame (`isotrack_core::features`).
#[pyfunction]
#[allow(clippy::too_many_arguments)]
pub fn invariant_features<'py>(
    py: Python<'py>,
    positions: PyReadonlyArray2<'py, f64>,
    density: PyReadonlyArray1<'py, f32>,
    pressure: PyReadonlyArray1<'py, f32>,
    d: f64,
    h: f64,
    rho0: f64,
    k: f64,
) -> PyResult<Bound<'py, PyArray2<f32>>> {
    let pts = points_view(&positions)?;
    let (rho, p) = (density.as_array().to_vec(), pressure.as_array().to_vec());
    let fp = isotrack_core::features::FeatureParams { d, h, rho0, k };
    let n = pts.len();
    let out = py.detach(|| guard(|| isotrack_core::features::invariant_features(&pts, &rho, &p, fp)))?;
    let w = isotrack_core::features::INVARIANT_FEATURES.len();
    Ok(numpy::ndarray::Array2::from_shape_vec((n, w), out)
        .expect("n x width")
        .into_pyarray(py))
}

/// Isolines of a (ny, nx) field as a list of (K, 2) arrays.
#[pyfunction]
#[pyo3(signature = (field, origin, dx, level=0.0))]
pub fn isolines<'py>(
    py: Python<'py>,
    field: PyReadonlyArray2<'py, f64>,
    origin: (f64, f64),
    dx: f64,
    level: f64,
) -> PyResult<Vec<Bound<'py, PyArray2<f64>>>> {
    let f = field.as_array();
    let (ny, nx) = (f.nrows(), f.ncols());
    // Borrowed when C-contiguous (a copy of a 1M-particle grid cost more than the contouring).
    let data: std::borrow::Cow<[f64]> = match field.as_slice() {
        Ok(s) => std::borrow::Cow::Borrowed(s),
        Err(_) => std::borrow::Cow::Owned(f.iter().copied().collect()),
    };
    let g = grid(origin, dx, (ny, nx));
    let lines = py.detach(|| guard(|| isotrack_core::contour::isolines(&data, g, level)))?;
    Ok(polylines(py, lines))
}

/// Polylines as a list of (K, 2) float64 arrays.
pub(crate) fn polylines(py: Python<'_>, lines: Vec<isotrack_core::contour::Polyline>) -> Vec<Bound<'_, PyArray2<f64>>> {
    lines
        .into_iter()
        .map(|l| {
            let k = l.len();
            let flat: Vec<f64> = l.into_iter().flatten().collect();
            numpy::ndarray::Array2::from_shape_vec((k, 2), flat)
                .expect("k x 2")
                .into_pyarray(py)
        })
        .collect()
}

/// Narrow-band field (design.md §7): exact within `band` of the particles with `near`, `±R`
/// elsewhere. `values` are per-particle (−r for Zhu–Bridson, φ̂ for M), `offset_c` is added.
/// Returns `(field, band_nodes, probes, gated)`.
#[pyfunction]
#[pyo3(signature = (positions, values, near, r_big, band, origin, dx, shape, offset_c=0.0))]
pub fn narrowband_grid<'py>(
    py: Python<'py>,
    positions: PyReadonlyArray2<'py, f64>,
    values: PyReadonlyArray1<'py, f64>,
    near: PyReadonlyArray1<'py, bool>,
    r_big: f64,
    band: f64,
    origin: (f64, f64),
    dx: f64,
    shape: (usize, usize),
    offset_c: f64,
) -> PyResult<(Bound<'py, PyArray2<f64>>, usize, usize, usize)> {
    let pts = points_view(&positions)?;
    let values = values.as_slice()?;
    let near = near.as_slice()?;
    let g = grid(origin, dx, shape);
    let nb = py.detach(|| {
        guard(|| isotrack_core::narrowband::narrowband_grid(&pts, values, near, r_big, band, g, offset_c))
    })?;
    let field = numpy::ndarray::Array2::from_shape_vec(shape, nb.field)
        .expect("shape checked")
        .into_pyarray(py);
    Ok((field, nb.band_nodes, nb.probes, nb.gated))
}

/// A C-contiguous (N, 2) array as points without a copy (a copy otherwise).
fn points_view<'a>(a: &'a PyReadonlyArray2<f64>) -> PyResult<std::borrow::Cow<'a, [[f64; 2]]>> {
    if a.as_array().ncols() != 2 {
        return Err(PyValueError::new_err(format!(
            "positions must have shape (N, 2), got {:?}",
            a.as_array().shape()
        )));
    }
    match a.as_slice() {
        Ok(flat) => {
            // SAFETY: `[f64; 2]` has the size and alignment of two `f64`s, and `flat` holds
            // an even number of them (two columns), so this reinterprets the same memory.
            let pts = unsafe { std::slice::from_raw_parts(flat.as_ptr() as *const [f64; 2], flat.len() / 2) };
            Ok(std::borrow::Cow::Borrowed(pts))
        }
        Err(_) => Ok(std::borrow::Cow::Owned(points(a)?)),
    }
}

/// Narrow-band isolines (design.md §7) computed tile by tile around the particles with `near`:
/// returns `(lines, tiles, tiles_total, nodes, gated, indexed)`.
#[pyfunction]
#[pyo3(signature = (positions, values, near, r_big, band, origin, dx, shape, offset_c=0.0, level=0.0))]
#[allow(clippy::too_many_arguments, clippy::type_complexity)]
pub fn narrowband_isolines<'py>(
    py: Python<'py>,
    positions: PyReadonlyArray2<'py, f64>,
    values: PyReadonlyArray1<'py, f64>,
    near: PyReadonlyArray1<'py, bool>,
    r_big: f64,
    band: f64,
    origin: (f64, f64),
    dx: f64,
    shape: (usize, usize),
    offset_c: f64,
    level: f64,
) -> PyResult<(Vec<Bound<'py, PyArray2<f64>>>, usize, usize, usize, usize, usize)> {
    let pts = points_view(&positions)?;
    let values = values.as_slice()?;
    let near = near.as_slice()?;
    let g = grid(origin, dx, shape);
    let nb = py.detach(|| {
        guard(|| isotrack_core::narrowband::narrowband_isolines(&pts, values, near, r_big, band, g, offset_c, level))
    })?;
    let lines = polylines(py, nb.lines);
    Ok((lines, nb.tiles, nb.tiles_total, nb.nodes, nb.gated, nb.indexed))
}

/// Which particles a surface model is asked about (bool per particle; the rest are deep):
/// `isotrack_core::tracker::asked_particles` of positions and the frame's neighbour counts,
/// with the thin particles' rule when `density` and `rho0` are given (the tracker's rule;
/// without them, a surface dataset's rows).
#[pyfunction]
#[pyo3(signature = (positions, neighbors, d, h, density=None, rho0=None))]
pub fn asked_particles<'py>(
    py: Python<'py>,
    positions: PyReadonlyArray2<'py, f64>,
    neighbors: PyReadonlyArray1<'py, i32>,
    d: f64,
    h: f64,
    density: Option<PyReadonlyArray1<'py, f32>>,
    rho0: Option<f64>,
) -> PyResult<Bound<'py, PyArray1<bool>>> {
    let pts = points_view(&positions)?;
    let nb = neighbors.as_array().to_vec();
    let rho = match (density, rho0) {
        (Some(r), Some(r0)) => Some((r.as_array().to_vec(), r0)),
        (None, None) => None,
        _ => {
            return Err(PyValueError::new_err(
                "density and rho0 go together (the thin particles' rule)",
            ))
        }
    };
    let out = py.detach(|| {
        guard(|| {
            let thin = rho
                .as_ref()
                .map(|(density, rho0)| isotrack_core::tracker::Thin { density, rho0: *rho0 });
            isotrack_core::tracker::asked_particles(&pts, &nb, thin, d, h)
        })
    })?;
    Ok(out.into_pyarray(py))
}

/// The fluid neighbour count of a particle deep in a full square lattice (spacing `d`,
/// support `h`, m); `N ≥ lattice_count − DEEP_MARGIN` is a full neighbourhood (`asked_particles`).
#[pyfunction]
pub fn lattice_count(d: f64, h: f64) -> i32 {
    isotrack_core::features::lattice_count(d, h)
}

/// For each point of `a`, the distance (m) to the nearest point of `b`, searched on a grid of
/// `cell` (`isotrack_core::metrics`).
#[pyfunction]
pub fn nearest_distances<'py>(
    py: Python<'py>,
    a: PyReadonlyArray2<'py, f64>,
    b: PyReadonlyArray2<'py, f64>,
    cell: f64,
) -> PyResult<Bound<'py, PyArray1<f64>>> {
    let (a, b) = (points_view(&a)?, points_view(&b)?);
    let out = py.detach(|| guard(|| isotrack_core::metrics::nearest_distances(&a, &b, cell)))?;
    Ok(out.into_pyarray(py))
}
