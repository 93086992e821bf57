"""`[physics] kernel`: Wendland by default, the paper's Müller kernels on request (the study)."""

from __future__ import annotations

import h5py
import isotrack
import numpy as np
import pytest
from isotrack.evaluate import ensure_run
from isotrack.scenes import scene_text, with_kernel


def test_default_is_wendland_and_muller_is_selectable():
    assert isotrack.Simulation.from_scene("dam_break").params.kernel == "wendland"
    m = isotrack.Simulation.from_scene("dam_break", kernel="muller")
    assert m.params.kernel == "muller"
    w = isotrack.Simulation.from_scene("dam_break")
    m.step_frame(3)
    w.step_frame(3)
    assert not np.array_equal(m.positions, w.positions)


def test_with_kernel_sets_the_key_once_whether_or_not_the_scene_has_physics():
    with_physics = "[physics]\nkernel = \"wendland\"\nviscosity = 2.0\n[domain]\nmin = [0, 0]\n"
    out = with_kernel(with_physics, "muller")
    assert out.count("kernel") == 1 and 'kernel = "muller"' in out and "viscosity = 2.0" in out
    plain = scene_text("dam_break")
    assert "[physics]" not in plain
    out = with_kernel(plain, "muller")
    assert out.count("[physics]") == 1 and out.rstrip().endswith('kernel = "muller"')
    assert with_kernel(plain, None) == plain
    with pytest.raises(ValueError, match="unknown kernel 'sph'"):
        with_kernel(plain, "sph")


def test_run_files_record_their_kernel_and_a_study_run_of_another_kernel_is_redone(tmp_path):
    path = ensure_run("falling_water", tmp_path, 2, progress=False)
    with h5py.File(path) as f:
        assert f.attrs["kernel"] == "wendland"
    ensure_run("falling_water", tmp_path, 2, progress=False, kernel="muller")
    with h5py.File(path) as f:
        assert f.attrs["kernel"] == "muller" and int(f.attrs["frames_completed"]) == 2
        pos = f["positions"][1]
    ref = isotrack.Simulation.from_scene("falling_water", kernel="muller")
    ref.step_frame()
    np.testing.assert_array_equal(pos, ref.positions)
