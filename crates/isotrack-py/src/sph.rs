//! Bindings of `sph`: a running simulation whose per-particle arrays are numpy views into
//! the simulation's own buffers (particle-id order, refreshed in place after every step).

use crate::guard;
use isotrack_core::sph::Simulation as CoreSim;
use isotrack_core::Scene;
use numpy::ndarray::{ArrayView1, ArrayView2};
use numpy::{IntoPyArray, PyArray1, PyArray2, PyReadonlyArray2};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::PyDict;

#[pyclass(module = "isotrack._core", subclass)]
pub struct Simulation {
    sim: CoreSim,
    scene: Scene,
}

/// A read-only numpy view of `len` elements (`cols` per row) at `ptr`, kept alive by `owner`.
///
/// Safety: `ptr` points into a buffer owned by `owner` whose length never changes.
unsafe fn view2<'py, T: numpy::Element>(
    owner: &Bound<'py, Simulation>,
    ptr: *const T,
    rows: usize,
    cols: usize,
) -> PyResult<Bound<'py, PyAny>> {
    let v = ArrayView2::from_shape_ptr((rows, cols), ptr);
    let a = PyArray2::borrow_from_array(&v, owner.clone().into_any());
    a.call_method1("setflags", (false,))?;
    Ok(a.into_any())
}

unsafe fn view1<'py, T: numpy::Element>(
    owner: &Bound<'py, Simulation>,
    ptr: *const T,
    rows: usize,
) -> PyResult<Bound<'py, PyAny>> {
    let v = ArrayView1::from_shape_ptr(rows, ptr);
    let a = PyArray1::borrow_from_array(&v, owner.clone().into_any());
    a.call_method1("setflags", (false,))?;
    Ok(a.into_any())
}

#[pymethods]
impl Simulation {
    /// Build from a scene's TOML text; `spacing` (m) overrides its resolution. With
    /// `positions` and `velocities` ((N, 2) float64) the fluid is those particles instead of
    /// the scene's shapes.
    #[new]
    #[pyo3(signature = (toml_text, spacing=None, seed=0, positions=None, velocities=None))]
    fn new(
        py: Python<'_>,
        toml_text: &str,
        spacing: Option<f64>,
        seed: u64,
        positions: Option<PyReadonlyArray2<'_, f64>>,
        velocities: Option<PyReadonlyArray2<'_, f64>>,
    ) -> PyResult<Self> {
        let text = toml_text.to_string();
        let rows = |a: &PyReadonlyArray2<'_, f64>, what: &str| -> PyResult<Vec<[f64; 2]>> {
            let v = a.as_array();
            if v.ncols() != 2 {
                return Err(PyValueError::new_err(format!("{what} must have shape (N, 2)")));
            }
            Ok(v.rows().into_iter().map(|r| [r[0], r[1]]).collect())
        };
        let state = match (positions, velocities) {
            (Some(x), Some(v)) => Some((rows(&x, "positions")?, rows(&v, "velocities")?)),
            (None, None) => None,
            _ => return Err(PyValueError::new_err("give both positions and velocities, or neither")),
        };
        py.detach(|| {
            guard(|| {
                let scene = Scene::parse(&text, spacing)?;
                let sim = match &state {
                    Some((x, v)) => CoreSim::with_particles(&scene, x, v)?,
                    None => CoreSim::new(&scene, seed)?,
                };
                Ok(Simulation { sim, scene })
            })
        })
    }

    /// Advance by `n` frames (each `frame_dt` of simulated time).
    #[pyo3(signature = (n=1))]
    fn step_frame(&mut self, py: Python<'_>, n: u64) -> PyResult<()> {
        let sim = &mut self.sim;
        py.detach(|| {
            guard(|| {
                for _ in 0..n {
                    sim.step_frame()?;
                }
                sim.check_finite()
            })
        })
    }

    /// `n` CFL-limited time steps (each never past the next frame boundary).
    #[pyo3(signature = (n=1))]
    fn step(&mut self, py: Python<'_>, n: u64) -> PyResult<()> {
        let sim = &mut self.sim;
        py.detach(|| guard(|| sim.step_many(n).and_then(|_| sim.check_finite())))
    }

    /// Move the live mouse drag to `(x, y)` (m); it sweeps there during the next frame.
    /// `radius` defaults to 6 d.
    #[pyo3(signature = (x, y, radius=None))]
    fn set_drag(&mut self, x: f64, y: f64, radius: Option<f64>) -> PyResult<()> {
        let r = radius.unwrap_or(6.0 * self.sim.params.d);
        guard(|| self.sim.set_drag([x, y], r))
    }

    fn clear_drag(&mut self) {
        self.sim.clear_drag();
    }

    /// The drag acting now, as `(x, y, radius)`, or None.
    #[getter]
    fn drag(&self) -> Option<(f64, f64, f64)> {
        self.sim.drag_at(self.sim.time).map(|d| (d.pos[0], d.pos[1], d.radius))
    }

    /// Replace positions and velocities ((N, 2) float32, id order), time (s) and frame index.
    fn set_state(
        &mut self,
        positions: PyReadonlyArray2<'_, f32>,
        velocities: PyReadonlyArray2<'_, f32>,
        time: f64,
        frame: u64,
    ) -> PyResult<()> {
        let conv = |a: &PyReadonlyArray2<'_, f32>, what: &str| -> PyResult<Vec<[f32; 2]>> {
            let v = a.as_array();
            if v.ncols() != 2 {
                return Err(PyValueError::new_err(format!("{what} must have shape (N, 2)")));
            }
            Ok(v.rows().into_iter().map(|r| [r[0], r[1]]).collect())
        };
        let x = conv(&positions, "positions")?;
        let v = conv(&velocities, "velocities")?;
        guard(|| self.sim.set_state(&x, &v, time, frame))
    }

    /// Positions, (N, 2) float32, metres (a read-only view, updated in place).
    #[getter]
    fn positions<'py>(slf: &Bound<'py, Self>) -> PyResult<Bound<'py, PyAny>> {
        let (ptr, n) = {
            let s = slf.borrow();
            (s.sim.x_by_id.as_ptr() as *const f32, s.sim.len())
        };
        unsafe { view2(slf, ptr, n, 2) }
    }

    /// Velocities, (N, 2) float32, m/s.
    #[getter]
    fn velocities<'py>(slf: &Bound<'py, Self>) -> PyResult<Bound<'py, PyAny>> {
        let (ptr, n) = {
            let s = slf.borrow();
            (s.sim.v_by_id.as_ptr() as *const f32, s.sim.len())
        };
        unsafe { view2(slf, ptr, n, 2) }
    }

    /// Density ρ, (N,) float32, kg/m² (2D).
    #[getter]
    fn density<'py>(slf: &Bound<'py, Self>) -> PyResult<Bound<'py, PyAny>> {
        let (ptr, n) = {
            let s = slf.borrow();
            (s.sim.rho_by_id.as_ptr(), s.sim.len())
        };
        unsafe { view1(slf, ptr, n) }
    }

    /// Pressure p = max(0, k(ρ − ρ0)), (N,) float32, Pa (N/m in 2D).
    #[getter]
    fn pressure<'py>(slf: &Bound<'py, Self>) -> PyResult<Bound<'py, PyAny>> {
        let (ptr, n) = {
            let s = slf.borrow();
            (s.sim.p_by_id.as_ptr(), s.sim.len())
        };
        unsafe { view1(slf, ptr, n) }
    }

    /// Neighbor count N (other fluid particles within h), (N,) int32.
    #[getter]
    fn neighbors<'py>(slf: &Bound<'py, Self>) -> PyResult<Bound<'py, PyAny>> {
        let (ptr, n) = {
            let s = slf.borrow();
            (s.sim.n_by_id.as_ptr(), s.sim.len())
        };
        unsafe { view1(slf, ptr, n) }
    }

    /// 1 for particles pushed by the mouse drag in the last step, (N,) uint8.
    #[getter]
    fn active<'py>(slf: &Bound<'py, Self>) -> PyResult<Bound<'py, PyAny>> {
        let (ptr, n) = {
            let s = slf.borrow();
            (s.sim.active_by_id.as_ptr(), s.sim.len())
        };
        unsafe { view1(slf, ptr, n) }
    }

    /// Boundary particle positions (walls and obstacles), (M, 2) float32 copy.
    #[getter]
    fn boundary_positions<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f32>> {
        let b = self.sim.boundary_positions();
        let flat: Vec<f32> = b.iter().flatten().copied().collect();
        numpy::ndarray::Array2::from_shape_vec((b.len(), 2), flat)
            .unwrap()
            .into_pyarray(py)
    }

    /// Obstacle polygons, each (K, 2) float64.
    #[getter]
    fn obstacles<'py>(&self, py: Python<'py>) -> Vec<Bound<'py, PyArray2<f64>>> {
        self.sim
            .obstacles
            .iter()
            .map(|o| {
                let flat: Vec<f64> = o.vertices.iter().flatten().copied().collect();
                numpy::ndarray::Array2::from_shape_vec((o.vertices.len(), 2), flat)
                    .unwrap()
                    .into_pyarray(py)
            })
            .collect()
    }

    fn __len__(&self) -> usize {
        self.sim.len()
    }

    #[getter]
    fn n_particles(&self) -> usize {
        self.sim.len()
    }

    /// Simulated time, s.
    #[getter]
    fn time(&self) -> f64 {
        self.sim.time
    }

    #[getter]
    fn frame(&self) -> u64 {
        self.sim.frame
    }

    #[getter]
    fn steps(&self) -> u64 {
        self.sim.steps
    }

    #[getter]
    fn scene_name(&self) -> String {
        self.scene.file.name.clone()
    }

    #[getter]
    fn scene_toml(&self) -> String {
        self.scene.toml.clone()
    }

    /// The scene's default frame count.
    #[getter]
    fn scene_frames(&self) -> u64 {
        self.scene.file.frames
    }

    /// Physical and level-set parameters (SI units) as a dict keyed by the field names of
    /// `isotrack_core::scene::Params`; `isotrack.Simulation.params` makes it an `isotrack.Params`.
    #[getter(_params)]
    fn params<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let p = &self.sim.params;
        let d = PyDict::new(py);
        d.set_item("d", p.d)?;
        d.set_item("h", p.h)?;
        d.set_item("r_zb", p.r_zb)?;
        d.set_item("radius", p.radius)?;
        d.set_item("mass", p.mass)?;
        d.set_item("rho0", p.rho0)?;
        d.set_item("k", p.k)?;
        d.set_item("mu", p.mu)?;
        d.set_item("gravity", (p.gravity[0], p.gravity[1]))?;
        d.set_item("frame_dt", p.frame_dt)?;
        d.set_item(
            "domain",
            (p.domain_min[0], p.domain_min[1], p.domain_max[0], p.domain_max[1]),
        )?;
        d.set_item("open", p.open)?;
        d.set_item("drag_speed_cap", p.drag_speed_cap)?;
        d.set_item("kernel", p.kernel.name())?;
        d.set_item("solver", p.solver.name())?;
        // The solver's fixed settings (run files record them) and its iteration count.
        let st = PyDict::new(py);
        match p.solver {
            isotrack_core::Solver::Wcsph => {
                st.set_item("cfl", isotrack_core::sph::CFL)?;
            }
            isotrack_core::Solver::Pbf => {
                let s = isotrack_core::pbf::SETTINGS;
                st.set_item("cfl", s.cfl)?;
                st.set_item("min_substeps", s.min_substeps)?;
                st.set_item("min_iterations", s.min_iterations)?;
                st.set_item("max_iterations", s.max_iterations)?;
                st.set_item("tolerance", s.tolerance)?;
                st.set_item("relaxation", s.relaxation)?;
                st.set_item("xsph", s.xsph)?;
                st.set_item("chebyshev_rho", s.chebyshev_rho)?;
                st.set_item("chebyshev_delay", s.chebyshev_delay)?;
                st.set_item("step_scale", s.step_scale)?;
            }
            isotrack_core::Solver::Flip => {
                let s = isotrack_core::flip::SETTINGS;
                st.set_item("cfl", s.cfl)?;
                st.set_item("min_substeps", s.min_substeps)?;
                st.set_item("cell_factor", s.cell_factor)?;
                st.set_item("flip_ratio", s.flip_ratio)?;
                st.set_item("tolerance", s.tolerance)?;
                st.set_item("max_iterations", s.max_iterations)?;
                st.set_item("density_gain", s.density_gain)?;
                st.set_item("density_tolerance", s.density_tolerance)?;
                st.set_item("separation", s.separation)?;
                st.set_item("separation_radius", s.separation_radius)?;
                st.set_item("wall_margin", s.wall_margin)?;
            }
        }
        d.set_item("solver_settings", st)?;
        Ok(d)
    }

    /// Solver iterations taken so far: PBF's density-constraint iterations, FLIP's
    /// pressure conjugate-gradient iterations (0 under WCSPH).
    #[getter]
    fn solver_iterations(&self) -> u64 {
        self.sim.pbf_total_iterations() + self.sim.flip_total_iterations()
    }

    /// The last time step taken (s); 0 before the first step.
    #[getter]
    fn last_dt(&self) -> f64 {
        self.sim.last_dt
    }
}

/// Panics inside the core on purpose, to test that a panic becomes a RuntimeError.
#[pyfunction]
pub fn _panic_for_tests() -> PyResult<()> {
    guard(|| -> isotrack_core::Result<()> { panic!("deliberate test panic") })
}
