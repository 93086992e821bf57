//! Binding of `tracker`: the per-frame pipeline, reading a frame's arrays in place.

use crate::guard;
use crate::levelset::{grid, method_of, polylines};
use crate::model::Model;
use isotrack_core::tracker::{FrameParticles, Stages, Tracker as CoreTracker, TrackerSettings, Values};
use numpy::{IntoPyArray, PyReadonlyArray1, PyReadonlyArray2};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::PyDict;

/// The per-frame pipeline: settings and an optional model, fixed at construction.
#[pyclass(module = "isotrack._core", frozen)]
pub struct Tracker {
    inner: CoreTracker,
    shape: (usize, usize),
}

fn slice<'a, T: numpy::Element>(a: &'a PyReadonlyArray1<'_, T>, what: &str) -> PyResult<&'a [T]> {
    a.as_slice()
        .map_err(|_| PyValueError::new_err(format!("{what} must be C-contiguous")))
}

#[pymethods]
impl Tracker {
    #[new]
    #[pyo3(signature = (radius, r_big, origin, dx, shape, method="centroid", tau=0.0, model=None, features=None))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        radius: f64,
        r_big: f64,
        origin: (f64, f64),
        dx: f64,
        shape: (usize, usize),
        method: &str,
        tau: f64,
        model: Option<PyRef<'_, Model>>,
        features: Option<(f64, f64, f64, f64)>,
    ) -> PyResult<Self> {
        let fp = features.map(|(d, h, rho0, k)| isotrack_core::features::FeatureParams { d, h, rho0, k });
        let settings = TrackerSettings {
            radius,
            r_big,
            grid: grid(origin, dx, shape),
            method: method_of(method, tau, fp.map(|f| f.d))?,
            features: fp,
        };
        let inner = guard(|| CoreTracker::new(settings, model.map(|m| m.inner.clone())))?;
        Ok(Tracker { inner, shape })
    }

    /// Run the stages on one frame's arrays (id order): positions (N, 2) float32, pressure,
    /// density float32 and neighbor counts int32. `phi_hat` (float64, with `offset_c` in m)
    /// replaces the model's values. Returns a dict of what was run.
    #[pyo3(signature = (positions, pressure, density, neighbors, phi=true, truth=true,
                        learned=true, fields=false, phi_hat=None, offset_c=0.0))]
    fn frame<'py>(
        &self,
        py: Python<'py>,
        positions: PyReadonlyArray2<'py, f32>,
        pressure: PyReadonlyArray1<'py, f32>,
        density: PyReadonlyArray1<'py, f32>,
        neighbors: PyReadonlyArray1<'py, i32>,
        phi: bool,
        truth: bool,
        learned: bool,
        fields: bool,
        phi_hat: Option<PyReadonlyArray1<'py, f64>>,
        offset_c: f64,
    ) -> PyResult<Bound<'py, PyDict>> {
        if positions.as_array().ncols() != 2 {
            return Err(PyValueError::new_err(format!(
                "positions must have shape (N, 2), got {:?}",
                positions.as_array().shape()
            )));
        }
        let flat = positions
            .as_slice()
            .map_err(|_| PyValueError::new_err("positions must be C-contiguous"))?;
        let (pos, _) = flat.as_chunks::<2>();
        let fp = FrameParticles {
            positions: pos,
            pressure: slice(&pressure, "pressure")?,
            density: slice(&density, "density")?,
            neighbors: slice(&neighbors, "neighbors")?,
        };
        let given = match &phi_hat {
            Some(a) => Some(slice(a, "phi_hat")?),
            None => None,
        };
        let values = match given {
            Some(v) => Values::Given { phi_hat: v, offset_c },
            None => Values::Model,
        };
        let stages = Stages {
            phi,
            truth,
            learned,
            fields,
        };
        let out = py.detach(|| guard(|| self.inner.frame(&fp, stages, values)))?;
        let d = PyDict::new(py);
        let field = |f: Vec<f64>| {
            numpy::ndarray::Array2::from_shape_vec(self.shape, f)
                .expect("grid shape")
                .into_pyarray(py)
        };
        if let Some(v) = out.phi {
            d.set_item("phi", v.into_pyarray(py))?;
        }
        if let Some(v) = out.truth {
            d.set_item("truth", polylines(py, v))?;
        }
        if let Some(v) = out.truth_field {
            d.set_item("truth_field", field(v))?;
        }
        if let Some(v) = out.phi_hat {
            d.set_item("phi_hat", v.into_pyarray(py))?;
        }
        if let Some(v) = out.learned {
            d.set_item("learned", polylines(py, v))?;
        }
        if let Some(v) = out.learned_field {
            d.set_item("learned_field", field(v))?;
        }
        let t = out.times;
        let times = PyDict::new(py);
        for (k, v) in [
            ("index", t.index),
            ("phi", t.phi),
            ("truth_grid", t.truth_grid),
            ("truth_contour", t.truth_contour),
            ("features", t.features),
            ("inference", t.inference),
            ("reconstruct", t.reconstruct),
            ("learned_contour", t.learned_contour),
        ] {
            times.set_item(k, v)?;
        }
        d.set_item("times", times)?;
        Ok(d)
    }

    #[getter]
    fn has_model(&self) -> bool {
        self.inner.model().is_some()
    }
}
