"""`isotrack.Tracker`: the one per-frame pipeline equals the separate functions, bit for bit."""

from __future__ import annotations

import dataclasses

import isotrack
import numpy as np
import pytest
from isotrack.tracker import DX_FACTOR, domain_grid, read_frame
from test_viewer_protocol import save_random_model


@pytest.fixture(scope="module")
def sim():
    s = isotrack.Simulation.from_scene("dam_break")
    s.step_frame(30)
    return s


def _same_lines(a, b):
    assert len(a) == len(b)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)


def test_every_stage_equals_the_separate_functions(sim, tmp_path):
    model = isotrack.load_model(save_random_model(tmp_path / "m.safetensors"))
    tr = isotrack.Tracker(sim.params, model)
    out = tr.frame(sim, fields=True)
    p = sim.params
    origin, dx, shape = tr.grid
    assert dx == DX_FACTOR * p.d and (origin, shape) == domain_grid(p.domain, dx, p.r_zb)
    np.testing.assert_array_equal(out.phi, isotrack.zhu_bridson_particles(sim.positions,
                                                                          p.radius, p.r_zb))
    gt = isotrack.zhu_bridson_grid(sim.positions, p.radius, p.r_zb, origin, dx, shape)
    np.testing.assert_array_equal(out.truth_field, gt)
    _same_lines(out.truth, isotrack.isolines(gt, origin, dx))
    phi_hat = model.predict(sim)
    np.testing.assert_array_equal(out.phi_hat, phi_hat.astype(np.float64))
    lf = isotrack.reconstruct_grid(sim.positions, phi_hat, p.radius, p.r_zb, origin, dx,
                                   shape, offset_c=model.offset_c)
    np.testing.assert_array_equal(out.learned_field, lf)
    _same_lines(out.learned, isotrack.isolines(lf, origin, dx))
    assert set(out.times) >= {"index", "phi", "truth_grid", "inference", "reconstruct"}
    assert all(v >= 0 for v in out.times.values())


def test_given_values_and_a_frame_read_from_a_file(sim, tmp_path):
    from isotrack.simulate import open_run, simulate_to_h5

    run = simulate_to_h5("falling_water", tmp_path / "fw.h5", frames=3, progress=False)
    with open_run(run) as f:
        fr = read_frame(f, 2)
    tr = isotrack.Tracker(fr.params)
    vals = fr.phi.astype(np.float64)
    out = tr.frame(fr, phi=False, truth=False, fields=True, phi_hat=vals, offset_c=-0.005)
    p = fr.params
    origin, dx, shape = tr.grid
    want = isotrack.reconstruct_grid(fr.positions, vals, p.radius, p.r_zb, origin, dx, shape,
                                     offset_c=-0.005)
    np.testing.assert_array_equal(out.learned_field, want)
    assert out.truth is None and out.phi is None
    # −r through the centroid reconstruction is the ground truth itself.
    minus_r = np.full(len(fr.positions), -p.radius)
    both = tr.frame(fr, phi=False, phi_hat=minus_r, offset_c=0.0)
    _same_lines(both.learned, both.truth)


def test_track_and_ground_truth_isolines_go_through_the_tracker(sim):
    c = isotrack.constant_model(-sim.params.radius)
    _same_lines(isotrack.track(sim, c), isotrack.Tracker(sim.params, c).frame(sim).learned)


def test_bad_input_is_named(sim):
    tr = isotrack.Tracker(sim.params)
    with pytest.raises(ValueError, match="need a model"):
        tr.frame(sim, learned=True)
    with pytest.raises(ValueError, match="phi_hat has"):
        tr.frame(sim, phi_hat=np.zeros(3))
    with pytest.raises(ValueError, match="offset_c must be finite"):
        tr.frame(sim, phi_hat=np.zeros(len(sim)), offset_c=float("nan"))
    with pytest.raises(TypeError, match="isotrack.Model"):
        isotrack.Tracker(sim.params, model="proposed.safetensors")
    with pytest.raises(ValueError, match="dx_factor"):
        isotrack.Tracker(sim.params, dx_factor=0.0)
    bad = dataclasses.replace(sim.params, r_zb=-1.0)
    with pytest.raises(ValueError, match="R must be"):
        isotrack.Tracker(bad)
