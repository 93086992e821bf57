"""Pictures and ParaView export of a run."""

from __future__ import annotations

import xml.etree.ElementTree as ET

import meshio
import numpy as np
import pytest
from conftest import run_cli
from PIL import Image


@pytest.fixture(scope="module")
def run_file(tmp_path_factory):
    out = tmp_path_factory.mktemp("run") / "db.h5"
    r = run_cli("simulate", "dam_break", "--frames", 6, "--out", out, "--quiet")
    assert r.returncode == 0, r.stderr
    return out


def test_render_writes_pngs_with_the_black_isoline_and_a_gif(run_file, tmp_path):
    r = run_cli("render", run_file, "--frames", "0,5", "--out", tmp_path, "--animate", "--quiet")
    assert r.returncode == 0, r.stderr
    pngs = sorted(tmp_path.glob("*.png"))
    assert [p.name for p in pngs] == ["dam_break_00000.png", "dam_break_00005.png"]
    with Image.open(pngs[0]) as im:
        img = np.asarray(im.convert("RGB")).astype(int)
    black = (img.sum(axis=2) < 60).sum()
    assert black > 500, "the ground-truth isoline should be drawn in black"
    with Image.open(tmp_path / "dam_break.gif") as gif:
        assert gif.n_frames == 6


def test_render_rejects_out_of_range_frames(run_file, tmp_path):
    r = run_cli("render", run_file, "--frames", "99", "--out", tmp_path, "--quiet")
    assert r.returncode != 0 and "out of range" in r.stderr and "Traceback" not in r.stderr


def test_render_rejects_a_file_that_is_not_a_run(tmp_path):
    bad = tmp_path / "bad.h5"
    bad.write_bytes(b"not hdf5 at all")
    r = run_cli("render", bad, "--out", tmp_path, "--quiet")
    assert r.returncode != 0 and "not a readable HDF5" in r.stderr


def test_export_vtk_writes_particles_isolines_and_a_series(run_file, tmp_path):
    r = run_cli("export-vtk", run_file, "--out", tmp_path, "--quiet")
    assert r.returncode == 0, r.stderr
    pvd = ET.parse(tmp_path / "run.pvd").getroot()
    sets = pvd.findall(".//DataSet")
    assert len(sets) == 12
    m = meshio.read(tmp_path / "particles_00003.vtu")
    assert m.points.shape[1] == 3 and len(m.points) > 1000
    for name in ("velocities", "density", "pressure", "neighbors", "phi"):
        assert name in m.point_data
    lines = meshio.read(tmp_path / "isolines_00003.vtu")
    assert lines.cells[0].type == "line" and len(lines.cells[0].data) > 50
