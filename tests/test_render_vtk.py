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


def _pixels(fig) -> np.ndarray:
    fig.canvas.draw()
    return np.asarray(fig.canvas.buffer_rgba()).copy()


def test_a_reused_layout_and_swapped_learned_lines_draw_what_a_new_figure_draws(run_file):
    import json

    import matplotlib.pyplot as plt
    from isotrack.render import frame_figure, frame_title, ground_truth_isolines, layout_of, set_learned
    from isotrack.simulate import open_run
    from isotrack.tracker import read_frame

    with open_run(run_file) as f:
        obstacles = json.loads(f.attrs.get("obstacles", "[]"))
        a, b = read_frame(f, 1), read_frame(f, 5)
    first, _ = frame_figure(a, "dam_break", obstacles, lines_black=ground_truth_isolines(a))
    layout = layout_of(first)
    plt.close(first)
    # A later frame (with its colour bar) placed by the first one's layout, as by tight_layout.
    black = ground_truth_isolines(b)
    fresh, _ = frame_figure(b, "dam_break", obstacles, lines_black=black)
    reused, _ = frame_figure(b, "dam_break", obstacles, lines_black=black, layout=layout)
    assert (_pixels(fresh) == _pixels(reused)).all()
    # One model's red lines swapped for another's: the picture of a new figure of those lines.
    red1 = [line + 0.01 for line in black]
    red2 = [line[: max(2, len(line) // 2)] - 0.02 for line in black]
    want, _ = frame_figure(b, "dam_break", obstacles, color_by="plain", lines_black=black,
                           lines_red=red2, title_extra=" — two")
    got, ax = frame_figure(b, "dam_break", obstacles, color_by="plain", lines_black=black,
                           lines_red=red1, title_extra=" — one", layout=layout_of(want))
    before = _pixels(got)
    set_learned(ax, red2, frame_title(b, "dam_break", " — two"))
    after = _pixels(got)
    assert (after == _pixels(want)).all() and not (after == before).all()
    for fig in (fresh, reused, want, got):
        plt.close(fig)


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
