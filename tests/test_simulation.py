"""The simulator through the Python API and the `simulate` CLI (issue: foundation)."""

from __future__ import annotations

import dataclasses
import os
import signal
import subprocess
import sys
import time

import h5py
import isotrack
import numpy as np
import pytest
from conftest import run_cli


def test_arrays_are_views_updated_in_place_without_copies():
    sim = isotrack.Simulation.from_scene("dam_break")
    pos = sim.positions
    assert pos.shape == (len(sim), 2) and pos.dtype == np.float32
    assert not pos.flags.owndata and not pos.flags.writeable
    before = pos.copy()
    sim.step_frame()
    assert not np.array_equal(before, pos), "the view must follow the simulation"
    assert np.shares_memory(sim.positions, pos)
    for name, dt in (("density", np.float32), ("pressure", np.float32), ("neighbors", np.int32)):
        assert getattr(sim, name).dtype == dt and getattr(sim, name).shape == (len(sim),)


def test_step_n_equals_n_single_steps():
    a = isotrack.Simulation.from_scene("dam_break")
    b = isotrack.Simulation.from_scene("dam_break")
    a.step(7)
    for _ in range(7):
        b.step()
    assert a.steps == b.steps == 7
    assert np.array_equal(a.positions, b.positions)
    assert np.array_equal(a.velocities, b.velocities)
    a.step(0)
    assert a.steps == 7


def test_interior_particles_have_the_papers_15_to_20_neighbors():
    sim = isotrack.Simulation.from_scene("dam_break")
    n = sim.neighbors
    assert 15 <= np.median(n) <= 20


def test_live_drag_pushes_particles_near_it():
    sim = isotrack.Simulation.from_scene("pool_mouse")
    sim.step_frame(5)
    x0 = sim.positions.copy()
    for k in range(10):
        sim.set_drag(0.6 + 0.05 * k, 0.2, radius=0.12)
        sim.step_frame()
    moved = np.linalg.norm(sim.positions - x0, axis=1)
    near = np.abs(x0[:, 0] - 0.85) < 0.3
    far = x0[:, 0] > 1.7
    assert moved[near].mean() > 3 * moved[far].mean()
    assert sim.active.any()


def test_drag_speed_is_capped_so_a_fast_drag_cannot_blow_up():
    sim = isotrack.Simulation.from_scene("pool_mouse")
    cap = sim.params.drag_speed_cap
    for k in range(20):
        sim.set_drag(0.1 if k % 2 else 1.9, 0.15, radius=0.15)  # ~100 m/s requested
        sim.step_frame()
    speed = np.linalg.norm(sim.velocities, axis=1)
    assert np.isfinite(speed).all() and speed.max() < 3 * cap


def _datasets(path):
    with h5py.File(path) as f:
        return {k: f[k][()] for k in f}, dict(f.attrs)


def test_same_seed_gives_identical_files(tmp_path):
    a, b = tmp_path / "a.h5", tmp_path / "b.h5"
    for p in (a, b):
        assert run_cli("simulate", "falling_water", "--frames", 6, "--out", p, "--quiet").returncode == 0
    da, aa = _datasets(a)
    db, ab = _datasets(b)
    assert da.keys() == db.keys()
    for k in da:
        assert np.array_equal(da[k], db[k]), k
    assert aa["frames_completed"] == 6 and aa["scene"] == "falling_water"


def test_thread_count_does_not_change_results(tmp_path):
    # 0.014 m gives about 3 100 particles: above SERIAL_MAX, so two threads really split
    # the passes (a small scene runs on one thread whatever the pool).
    outs = []
    for threads in ("1", "2"):
        env = dict(os.environ, RAYON_NUM_THREADS=threads)
        out = tmp_path / f"t{threads}.h5"
        r = run_cli("simulate", "dam_break", "--frames", 4, "--spacing", 0.014, "--out", out,
                    "--quiet", env=env)
        assert r.returncode == 0, r.stderr
        outs.append(_datasets(out)[0])
    assert outs[0]["positions"].shape[1] > 2048
    for k in outs[0]:
        np.testing.assert_array_equal(outs[0][k], outs[1][k], err_msg=k)


def test_hdf5_layout_matches_the_contract(tmp_path):
    out = tmp_path / "run.h5"
    assert run_cli("simulate", "bunny", "--frames", 3, "--out", out, "--quiet").returncode == 0
    with h5py.File(out) as f:
        n = f["positions"].shape[1]
        assert f["positions"].shape == (3, n, 2) and f["positions"].dtype == np.float32
        assert f["velocities"].shape == (3, n, 2)
        for k in ("density", "pressure", "phi"):
            assert f[k].shape == (3, n) and f[k].dtype == np.float32
        assert f["neighbors"].dtype == np.int32 and f["time"].dtype == np.float64
        for key in ("scene", "scene_toml", "seed", "dt", "frames_completed", "isotrack_version",
                    "format_version", *(fl.name for fl in dataclasses.fields(isotrack.Params))):
            assert key in f.attrs, key
        assert isotrack.tracker.read_frame(f, 0).params == isotrack.Simulation.from_scene("bunny").params
        assert np.allclose(f["time"][:], np.arange(3) * f.attrs["frame_dt"])
        assert (f["phi"][:] < 0).all()


def test_existing_output_is_not_overwritten_without_force(tmp_path):
    out = tmp_path / "run.h5"
    out.write_text("precious")
    r = run_cli("simulate", "dam_break", "--frames", 2, "--out", out, "--quiet")
    assert r.returncode != 0 and "--force" in r.stderr and out.read_text() == "precious"
    assert run_cli("simulate", "dam_break", "--frames", 2, "--out", out, "--quiet",
                   "--force").returncode == 0


def test_sigterm_leaves_a_readable_file_and_resume_matches_an_uninterrupted_run(tmp_path):
    full, part = tmp_path / "full.h5", tmp_path / "part.h5"
    assert run_cli("simulate", "dam_break", "--frames", 120, "--out", full, "--quiet").returncode == 0
    proc = subprocess.Popen([sys.executable, "-m", "isotrack.cli", "simulate", "dam_break",
                             "--frames", "120", "--out", str(part), "--quiet"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 120
    while time.time() < deadline:
        time.sleep(0.2)
        try:
            with h5py.File(part, "r", locking=False) as f:
                if f.attrs["frames_completed"] >= 5:
                    break
        except (OSError, KeyError):
            pass
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "Traceback" not in err
    with h5py.File(part) as f:
        done = int(f.attrs["frames_completed"])
        assert 5 <= done < 120
        f["positions"][done - 1]  # readable
    r = run_cli("simulate", "dam_break", "--frames", 120, "--out", part, "--quiet", "--resume")
    assert r.returncode == 0, r.stderr
    a, b = _datasets(full)[0], _datasets(part)[0]
    for k in a:
        assert np.array_equal(a[k], b[k]), f"{k} differs after resume"


@pytest.mark.parametrize(
    "toml_edit, args, message",
    [
        ("name = [", [], "scene"),
        ("spacingg = 1\n", [], "spacingg"),
        ("", ["--spacing", "0"], "positive"),
        ("", ["--spacing", "-0.1"], "positive"),
        ("", ["--frames", "0"], "positive integer"),
        ("[[fluid]]\nrect = { min = [0.9, 0.0], max = [1.5, 0.3] }\n", [], "outside the domain"),
    ],
)
def test_bad_input_gives_one_clear_line_and_non_zero_exit(tmp_path, tiny_scene, toml_edit,
                                                          args, message):
    text = tiny_scene.read_text()
    if toml_edit.startswith("name = ["):
        text = toml_edit
    elif toml_edit.startswith("spacingg"):
        text = toml_edit + text
    else:
        text += toml_edit
    scene = tmp_path / "bad.toml"
    scene.write_text(text)
    r = run_cli("simulate", scene, "--out", tmp_path / "o.h5", "--quiet", *args)
    assert r.returncode != 0
    assert message in r.stderr, r.stderr
    assert "Traceback" not in r.stderr


def test_unwritable_output_path_is_a_clear_error(tiny_scene, tmp_path):
    r = run_cli("simulate", tiny_scene, "--out", tmp_path / "no" / "such" / "dir" / "o.h5")
    assert r.returncode != 0 and "does not exist" in r.stderr and "Traceback" not in r.stderr


def test_scenes_lists_all_builtin_scenes_at_paper_scale():
    r = run_cli("scenes")
    assert r.returncode == 0
    for name in ("train", "pool_mouse", "dam_break", "falling_water", "bunny", "double_dam_break"):
        line = next(ln for ln in r.stdout.splitlines() if ln.startswith(name))
        n = int(line.split()[2])
        assert 1300 <= n <= 1600, line


def test_spacing_override_scales_the_particle_count():
    a = isotrack.Simulation.from_scene("dam_break")
    b = isotrack.Simulation.from_scene("dam_break", spacing=0.01)
    assert 3.8 < len(b) / len(a) < 4.2


def test_a_rust_panic_becomes_a_python_runtime_error():
    with pytest.raises(RuntimeError, match="internal error"):
        isotrack._core._panic_for_tests()
