"""`[physics] solver`: WCSPH by default, position-based fluids or FLIP on request (real
time)."""

from __future__ import annotations

import json

import h5py
import isotrack
import numpy as np
import pytest
from isotrack.cli import main
from isotrack.scenes import scene_text, with_solver
from isotrack.simulate import simulate_to_h5


def test_default_is_wcsph_and_pbf_is_selectable_and_takes_few_steps_per_frame():
    w = isotrack.Simulation.from_scene("dam_break")
    p = isotrack.Simulation.from_scene("dam_break", solver="pbf")
    assert w.params.solver == "wcsph" and p.params.solver == "pbf"
    w.step_frame(3)
    p.step_frame(3)
    # The step of WCSPH is set by the sound speed, PBF's by the fluid's speed.
    assert p.steps < w.steps / 10
    assert p.solver_iterations >= 2 * p.steps
    assert w.solver_iterations == 0
    assert np.isfinite(p.pressure).all() and (p.pressure >= 0).all()
    assert not np.array_equal(w.positions, p.positions)


def test_flip_is_selectable_takes_few_steps_per_frame_and_writes_its_pressure():
    w = isotrack.Simulation.from_scene("dam_break")
    f = isotrack.Simulation.from_scene("dam_break", solver="flip")
    assert f.params.solver == "flip"
    w.step_frame(3)
    f.step_frame(3)
    # One pressure projection a step, the step from the fluid's speed (and the frame).
    assert f.steps <= 3 * 2 < w.steps / 10
    assert f.solver_iterations > 0
    assert np.isfinite(f.pressure).all() and (f.pressure >= 0).all() and f.pressure.max() > 0
    # The state's density and neighbor counts are the SPH ones, as under the other solvers.
    assert np.isfinite(f.density).all() and np.median(f.neighbors) > 10
    # A step call brings the state up to date at its end, however many steps it takes.
    a = isotrack.Simulation.from_scene("dam_break", solver="flip")
    b = isotrack.Simulation.from_scene("dam_break", solver="flip")
    a.step(4)
    for _ in range(4):
        b.step(1)
    assert np.array_equal(a.positions, b.positions) and np.array_equal(a.density, b.density)


def test_with_solver_sets_the_key_once_and_bad_values_are_errors():
    plain = scene_text("dam_break")
    out = with_solver(plain, "pbf")
    assert out.count("[physics]") == 1 and out.rstrip().endswith('solver = "pbf"')
    assert with_solver(with_solver(out, "wcsph"), "pbf").count("solver") == 1
    assert with_solver(plain, None) == plain
    with pytest.raises(ValueError, match="unknown solver 'dfsph'"):
        with_solver(plain, "dfsph")
    # The core names the allowed values for a scene file that asks for another solver.
    bad = plain.replace("[domain]", '[physics]\nsolver = "sph"\n[domain]')
    with pytest.raises(ValueError, match='"wcsph", "pbf", "flip"'):
        isotrack.Simulation(bad, None, 0)
    with pytest.raises(ValueError, match="wendland"):
        isotrack.Simulation.from_scene("dam_break", solver="pbf", kernel="muller")


def test_run_files_record_the_solver_and_its_settings(tmp_path):
    path = simulate_to_h5("falling_water", tmp_path / "p.h5", frames=3, progress=False, solver="pbf")
    with h5py.File(path) as f:
        assert f.attrs["solver"] == "pbf"
        st = json.loads(f.attrs["solver_settings"])
        assert st["max_iterations"] >= st["min_iterations"] >= 1 and 0 < st["tolerance"] < 0.1
        assert 0 <= st["chebyshev_rho"] < 1 and 0 < st["step_scale"] <= 1 and st["chebyshev_delay"] >= 1
        # Same layout as a WCSPH run.
        assert f["pressure"].shape == f["density"].shape == (3, f["positions"].shape[1])
        pos = f["positions"][2]
    ref = isotrack.Simulation.from_scene("falling_water", solver="pbf")
    ref.step_frame(2)
    np.testing.assert_array_equal(pos, ref.positions)
    assert main(["simulate", "falling_water", "--frames", "2", "--out", str(tmp_path / "c.h5"),
                 "--solver", "pbf", "--quiet"]) == 0
    with h5py.File(tmp_path / "c.h5") as f:
        assert f.attrs["solver"] == "pbf" and "cfl" in json.loads(f.attrs["solver_settings"])
    fl = simulate_to_h5("falling_water", tmp_path / "f.h5", frames=2, progress=False, solver="flip")
    with h5py.File(fl) as f:
        assert f.attrs["solver"] == "flip"
        st = json.loads(f.attrs["solver_settings"])
        assert {"cfl", "min_substeps", "cell_factor", "flip_ratio", "tolerance", "max_iterations",
                "density_gain", "density_tolerance", "separation", "separation_radius",
                "wall_margin"} <= set(st)
        assert f["pressure"].shape == f["density"].shape == (2, f["positions"].shape[1])
    w = simulate_to_h5("falling_water", tmp_path / "w.h5", frames=2, progress=False)
    with h5py.File(w) as f:
        assert f.attrs["solver"] == "wcsph"


def test_a_model_warns_on_frames_of_a_solver_it_was_not_trained_on(tmp_path):
    import warnings

    from isotrack.tracker import SolverMismatchWarning, model_solvers
    from test_viewer_protocol import save_random_model

    model = isotrack.load_model(save_random_model(tmp_path / "m.safetensors"))
    assert model_solvers(model) == ["wcsph"]  # recorded before solvers were: WCSPH
    pbf = isotrack.Simulation.from_scene("dam_break", spacing=0.05, solver="pbf")
    with pytest.warns(SolverMismatchWarning, match="trained on frames of the wcsph solver"):
        isotrack.Tracker(pbf.params, model)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        isotrack.Tracker(isotrack.Simulation.from_scene("dam_break", spacing=0.05).params, model)
        isotrack.Tracker(pbf.params, isotrack.constant_model(-0.01))


@pytest.mark.parametrize("solver", ["wcsph", "pbf", "flip"])
def test_the_spinning_team_and_rayons_workers_step_bit_for_bit_alike(solver, monkeypatch):
    # ISOTRACK_SPIN=0 runs the step's passes on rayon instead of the spinning team
    # (`team.rs`); the pieces differ, the results must not. 1.4k particles: six chunks, so
    # both share the passes between threads.
    states = []
    for spin in ("1", "0"):
        monkeypatch.setenv("ISOTRACK_SPIN", spin)
        sim = isotrack.Simulation.from_scene("dam_break", solver=solver)
        sim.set_drag(0.3, 0.2, 0.1)
        sim.step_frame(4)
        states.append([np.array(a) for a in (sim.positions, sim.velocities, sim.density,
                                             sim.pressure, sim.neighbors)])
    assert len(states[0][0]) > 1024
    for a, b in zip(*states, strict=True):
        assert a.tobytes() == b.tobytes()


def test_simulations_stepped_from_several_threads_at_once_match_their_lone_runs():
    # The viewer steps one simulation per client, each in its own thread: the passes of one
    # take the spinning team while the others' run on rayon (`team.rs`), and each result
    # must be the one it gets alone.
    import threading

    def run(solver):
        sim = isotrack.Simulation.from_scene("dam_break", solver=solver)
        sim.step_frame(3)
        return np.array(sim.positions).tobytes()

    solvers = ["pbf", "wcsph", "flip", "pbf"]
    alone = [run(s) for s in solvers]
    together = [None] * len(solvers)

    def worker(k):
        together[k] = run(solvers[k])

    threads = [threading.Thread(target=worker, args=(k,)) for k in range(len(solvers))]
    for t in threads:
        t.start()
    for t in threads:
        t.join(120)
    assert together == alone
