//! PyO3 bindings: the Python module `isotrack._core`. Each file wraps the core module of the
//! same name; errors are converted here, in one place, and panics never cross into Python.

use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::prelude::*;

mod levelset;
mod model;
mod sph;
mod tracker;

/// Core errors become `ValueError` (bad input, scenes, model files) or `RuntimeError`.
pub(crate) fn to_py(e: isotrack_core::Error) -> PyErr {
    use isotrack_core::Error::*;
    match e {
        InvalidInput(m) => PyValueError::new_err(m),
        Scene(m) => PyValueError::new_err(format!("scene: {m}")),
        Model(m) => PyValueError::new_err(format!("model: {m}")),
        Simulation(m) => PyRuntimeError::new_err(format!("simulation: {m}")),
    }
}

/// Run `f`, turning a Rust panic into a Python `RuntimeError` (pyo3's own PanicException is a
/// BaseException, which `except Exception` would not catch).
pub(crate) fn guard<T>(f: impl FnOnce() -> isotrack_core::Result<T>) -> PyResult<T> {
    match std::panic::catch_unwind(std::panic::AssertUnwindSafe(f)) {
        Ok(r) => r.map_err(to_py),
        Err(p) => {
            let msg = p
                .downcast_ref::<String>()
                .cloned()
                .or_else(|| p.downcast_ref::<&str>().map(|s| s.to_string()))
                .unwrap_or_else(|| "unknown panic".into());
            Err(PyRuntimeError::new_err(format!(
                "internal error in isotrack core: {msg}"
            )))
        }
    }
}

#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("__version__", isotrack_core::VERSION)?;
    m.add("MAX_GRID_NODES", isotrack_core::levelset::MAX_GRID_NODES)?;
    m.add("MODEL_FORMAT_VERSION", isotrack_core::model::MODEL_FORMAT_VERSION)?;
    m.add(
        "INVARIANT_FEATURES",
        isotrack_core::features::INVARIANT_FEATURES.to_vec(),
    )?;
    m.add("SURFACE_CLIP", isotrack_core::surface::S_CLIP)?;
    m.add("SURFACE_GATE", isotrack_core::surface::GATE)?;
    m.add("DEEP_MARGIN", isotrack_core::tracker::DEEP_MARGIN)?;
    m.add("ASK_REACH", isotrack_core::tracker::ASK_REACH)?;
    m.add_class::<sph::Simulation>()?;
    m.add_class::<model::Model>()?;
    m.add_class::<tracker::Tracker>()?;
    m.add_function(wrap_pyfunction!(levelset::zhu_bridson_particles, m)?)?;
    m.add_function(wrap_pyfunction!(levelset::zhu_bridson_grid, m)?)?;
    m.add_function(wrap_pyfunction!(levelset::reconstruct_grid, m)?)?;
    m.add_function(wrap_pyfunction!(levelset::isolines, m)?)?;
    m.add_function(wrap_pyfunction!(levelset::narrowband_grid, m)?)?;
    m.add_function(wrap_pyfunction!(levelset::narrowband_isolines, m)?)?;
    m.add_function(wrap_pyfunction!(model::parse_model_file, m)?)?;
    m.add_function(wrap_pyfunction!(levelset::surface_distance, m)?)?;
    m.add_function(wrap_pyfunction!(levelset::nearest_distances, m)?)?;
    m.add_function(wrap_pyfunction!(levelset::invariant_features, m)?)?;
    m.add_function(wrap_pyfunction!(levelset::lattice_count, m)?)?;
    m.add_function(wrap_pyfunction!(levelset::asked_particles, m)?)?;
    m.add_function(wrap_pyfunction!(sph::_panic_for_tests, m)?)?;
    Ok(())
}
