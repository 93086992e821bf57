//! Bindings of `model`: native inference of a model file, no PyTorch.

use crate::guard;
use numpy::{IntoPyArray, PyArray1, PyReadonlyArray2};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::PyDict;

/// A loaded per-particle model (MLP architectures).
#[pyclass(module = "isotrack._core", frozen)]
pub struct Model {
    pub(crate) inner: isotrack_core::Model,
}

#[pymethods]
impl Model {
    /// Load from a model file's bytes.
    #[staticmethod]
    fn from_bytes(py: Python<'_>, data: Vec<u8>) -> PyResult<Model> {
        let inner = py.detach(|| guard(|| isotrack_core::Model::from_bytes(&data)))?;
        Ok(Model { inner })
    }

    /// φ̂ (metres, without the offset c) for raw features `(N, n_features)` float32.
    fn predict<'py>(
        &self,
        py: Python<'py>,
        features: PyReadonlyArray2<'py, f32>,
    ) -> PyResult<Bound<'py, PyArray1<f32>>> {
        let a = features.as_array();
        let k = self.inner.n_features();
        if a.ncols() != k {
            return Err(PyValueError::new_err(format!(
                "features must have {k} columns ({}), got {}",
                self.inner.features.join(", "),
                a.ncols()
            )));
        }
        let n = a.nrows();
        // Borrowed when C-contiguous (the Python wrapper makes it so), else copied.
        let flat: std::borrow::Cow<[f32]> = match a.as_slice() {
            Some(s) => std::borrow::Cow::Borrowed(s),
            None => std::borrow::Cow::Owned(a.iter().copied().collect()),
        };
        let mut out = vec![0.0f32; n];
        py.detach(|| guard(|| self.inner.predict_into(&flat, &mut out)))?;
        Ok(out.into_pyarray(py))
    }

    #[getter]
    fn features(&self) -> Vec<String> {
        self.inner.features.clone()
    }

    #[getter]
    fn arch(&self) -> String {
        self.inner.arch.clone()
    }

    /// `phi_zb` (φ_i, metres) or `surface_distance` (s_i / d).
    #[getter]
    fn target(&self) -> String {
        self.inner.target.clone()
    }

    /// `paper` or `invariant`.
    #[getter]
    fn feature_set(&self) -> String {
        self.inner.feature_set.clone()
    }

    #[getter]
    fn offset_c(&self) -> f64 {
        self.inner.offset_c
    }

    #[getter]
    fn layers(&self) -> Vec<usize> {
        self.inner.mlp.layers.clone()
    }

    #[getter]
    fn n_params(&self) -> usize {
        self.inner.mlp.n_params()
    }

    /// The raw metadata (JSON strings).
    #[getter]
    fn metadata<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let d = PyDict::new(py);
        let mut keys: Vec<_> = self.inner.metadata.keys().collect();
        keys.sort();
        for k in keys {
            d.set_item(k, &self.inner.metadata[k])?;
        }
        Ok(d)
    }
}

/// Validate a model file's bytes against the one schema (`isotrack_core::model::ModelFile`)
/// and return its metadata as stored (strings; lists JSON). Any arch, the LSTM included.
#[pyfunction]
pub fn parse_model_file<'py>(py: Python<'py>, data: &[u8]) -> PyResult<Bound<'py, PyDict>> {
    let f = guard(|| isotrack_core::model::ModelFile::parse(data))?;
    let d = PyDict::new(py);
    for (k, v) in &f.metadata {
        d.set_item(k, v)?;
    }
    Ok(d)
}
