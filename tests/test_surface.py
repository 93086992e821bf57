"""The learned surface (issue 17): the target s_i / d, the invariant features, the splat
reconstruction, models that record their target and feature set, and the tracker drawing
them — checked on simulated frames."""

from __future__ import annotations

import json

import h5py
import isotrack
import numpy as np
import pytest
from isotrack import _core
from isotrack.metrics import isoline_distance
from isotrack.modelfile import save_model


@pytest.fixture(scope="module")
def frame():
    sim = isotrack.Simulation.from_scene("dam_break")
    sim.step_frame(150)
    return sim


def _target(sim):
    p = sim.params
    pos = sim.positions.astype(np.float64)
    return _core.surface_distance(pos, p.radius, p.r_zb, 0.25 * p.d, _core.SURFACE_CLIP * p.d) / p.d


def _surface_model(path, features=("n", "wsum", "offset", "lam2", "grad"), bias=-1.0, weights=None):
    k = len(features)
    w = np.zeros((1, k)) if weights is None else np.asarray(weights, dtype=np.float64).reshape(1, k)
    save_model(path, "linear", {"layers.0.weight": w, "layers.0.bias": np.zeros(1)},
               layers=[k, 1], activation="none", negative_slope=0.0, features=list(features),
               feature_mean=np.zeros(k), feature_std=np.ones(k), target_mean=bias, target_std=1.0,
               offset_c=0.0, training={}, target="surface_distance", feature_set="invariant", units="d")
    return isotrack.load_model(path)


def test_a_constant_through_the_splat_is_clearly_worse_than_the_exact_target(frame):
    # The premise of the new pipeline: the values carry the surface. Exact s_i through the
    # splat draws the Zhu–Bridson isolines; the best of a sweep of constants does not.
    p = frame.params
    s = _target(frame)
    tr = isotrack.Tracker(p, method="splat")
    truth = tr.frame(frame, phi=False, learned=False).truth
    exact = isoline_distance(tr.frame(frame, phi=False, truth=False, phi_hat=s).learned, truth, p.d)[0]
    consts = [isoline_distance(tr.frame(frame, phi=False, truth=False, phi_hat=np.full(len(s), c)).learned,
                               truth, p.d)[0] for c in np.linspace(-1.5, -0.25, 11)]
    # measured: exact 0.036 d, the best constant 0.106 d (0.08 and 0.50 before the bridges,
    # which fill the scallops a constant's discs left): the bar is 2x.
    assert exact < 0.15, exact
    assert min(consts) > 2 * exact, (min(consts), exact)


def test_track_draws_the_built_in_learned_surface_by_default(frame):
    # The default pipeline: the shipped model is the full study's, byte for byte, and
    # `track` without a model draws it through the splat — near the truth, where a constant
    # through the same pipeline is not.
    from pathlib import Path

    shipped = Path(__file__).resolve().parents[1] / "docs/results/full/surface/models/surface.safetensors"
    assert isotrack.DEFAULT_MODEL.read_bytes() == shipped.read_bytes()
    model = isotrack.default_model()
    assert (model.target, model.feature_set, model.metadata["units"]) == ("surface_distance", "invariant", "d")
    p = frame.params
    lines = isotrack.track(frame)
    explicit = isotrack.track(frame, model)
    assert len(lines) == len(explicit) > 0
    assert all(np.array_equal(a, b) for a, b in zip(lines, explicit, strict=True))
    truth = isotrack.Tracker(p).frame(frame, phi=False, learned=False).truth
    learned = isoline_distance(lines, truth, p.d)[0]
    best = json.loads((shipped.parents[1] / "summary.json").read_text())["baselines"]["constant"]
    const = isotrack.constant_model(best["value_d"], best["offset_c_d"], like=model)
    constant = isoline_distance(isotrack.track(frame, const), truth, p.d)[0]
    # measured: 0.13 d; the study's best constant 0.38 d
    assert learned < 0.2 and constant > 2 * learned, (learned, constant)


def test_a_thin_deep_particle_is_asked_by_the_tracker_and_left_out_of_a_datasets_rows(frame, tmp_path):
    # A particle deep in the dam break whose density drops below RHO_ASK rho0 (a void beside it)
    # is asked whatever its neighbour count: it gets the model's value, not the clip, and so do
    # the particles within 1.5 d of it. The dataset's rule (no densities) leaves it deep.
    from isotrack.tracker import Frame

    m = _surface_model(tmp_path / "s.safetensors")
    p = frame.params
    x = frame.positions.astype(np.float64)
    nb = np.asarray(frame.neighbors, np.int32)
    rho = np.asarray(frame.density, np.float32)
    base = _core.asked_particles(x, nb, p.d, p.h, rho, p.rho0)
    far = np.sqrt(((x[:, None, :] - x[None, base, :]) ** 2).sum(-1)).min(1) / p.d
    k = int(np.argmax(far))
    assert far[k] > 4.0
    thin = rho.copy()
    thin[k] = 0.97 * p.rho0
    asked = _core.asked_particles(x, nb, p.d, p.h, thin, p.rho0)
    near = np.sqrt(((x - x[k]) ** 2).sum(-1)) / p.d < 1.5
    np.testing.assert_array_equal(asked, base | near)
    counts = _core.asked_particles(x, nb, p.d, p.h)
    assert not counts[k] and (base >= counts).all()
    thin[k] = np.float32(0.98 * p.rho0) * np.float32(1.0001)
    np.testing.assert_array_equal(_core.asked_particles(x, nb, p.d, p.h, thin, p.rho0), base)
    thin[k] = 0.97 * p.rho0

    def framed(density):
        return Frame(positions=frame.positions, pressure=frame.pressure, density=density,
                     neighbors=frame.neighbors, params=p)

    tr = isotrack.Tracker(p, m)
    before = tr.frame(framed(rho), phi=False, truth=False).phi_hat
    after = tr.frame(framed(thin), phi=False, truth=False).phi_hat
    assert before[k] == -_core.SURFACE_CLIP and after[k] == pytest.approx(-1.0)
    assert after[near] == pytest.approx(-1.0)
    # Elsewhere only the depth cap's reach (1.5 d) around the newly asked ones moves.
    around = np.sqrt(((x - x[k]) ** 2).sum(-1)) / p.d < 3.0
    np.testing.assert_array_equal(after[~around], before[~around])
    with pytest.raises(ValueError, match="go together"):
        _core.asked_particles(x, nb, p.d, p.h, thin)


def test_target_is_the_depth_below_the_surface_in_units_of_d(frame):
    s = _target(frame)
    assert s.min() == pytest.approx(-_core.SURFACE_CLIP) and s.max() < 0
    y = frame.positions[:, 1]
    top = y > np.quantile(y, 0.98)
    assert np.median(s[top]) > -1.0 and np.median(s[y < 0.05]) < -0.4


def test_invariant_features_do_not_change_when_the_frame_is_moved(frame):
    p = frame.params
    a = isotrack.neighborhood_features(frame.positions, frame.density, frame.pressure, p)
    b = isotrack.neighborhood_features(frame.positions + np.float32(0.37), frame.density, frame.pressure, p)
    np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-4)
    assert a.shape == (len(frame), len(isotrack.INVARIANT_FEATURES))


def test_a_surface_model_draws_with_the_splat_and_a_paper_model_is_refused_there(frame, tmp_path):
    m = _surface_model(tmp_path / "s.safetensors")
    assert (m.target, m.feature_set) == ("surface_distance", "invariant")
    tr = isotrack.Tracker(frame.params, m)
    assert tr.method == "splat"
    out = tr.frame(frame, phi=False, truth=False)
    # Particles with a full fluid neighbourhood (20 at h = 2.8 d, less a margin of 2; a density
    # of at least 0.98 rho0) and none but full ones within 1.5 d skip the features and the model: they carry the clip. The
    # others get the model's -1, and the depth cap (a signed distance is 1-Lipschitz) lifts a
    # deep particle within 1.5 d of an asked one to -1 - r / d where that is above the splat's
    # gate (-2 d; a deeper value draws only its core).
    full = np.asarray(frame.neighbors) >= 18
    x = frame.positions.astype(np.float64)
    deep = ~_core.asked_particles(x, np.asarray(frame.neighbors, np.int32), frame.params.d, frame.params.h,
                                  np.asarray(frame.density, np.float32), frame.params.rho0)
    assert 0 < deep.sum() < full.sum() and not (deep & ~full).any()
    r = np.sqrt(((x[deep, None, :] - x[None, ~deep, :]) ** 2).sum(-1)).min(1) / frame.params.d
    lifted = np.where(-1.0 - r >= -2.0, -1.0 - r, -_core.SURFACE_CLIP)
    assert (r <= 1.0).any() and (r > 1.0).any()
    expected = np.full(len(x), -1.0)
    expected[deep] = lifted
    np.testing.assert_allclose(out.phi_hat, expected, rtol=0, atol=1e-12)
    # The same values given draw the same isolines bit for bit: the oriented discs' normals come
    # from the features' colour gradients for the asked particles, and are computed for the
    # lifted deep ones, as the splat computes them for every gated particle.
    same = tr.frame(frame, phi=False, truth=False, phi_hat=out.phi_hat, offset_c=0.0).learned
    assert len(out.learned) == len(same) > 0
    def vertices(lines):
        return np.unique(np.concatenate(lines), axis=0)
    np.testing.assert_array_equal(vertices(out.learned), vertices(same))
    plain = isotrack.Tracker(frame.params, m, method="discs").frame(frame, phi=False, truth=False).learned
    assert vertices(plain).shape != vertices(same).shape or (vertices(plain) != vertices(same)).any()
    with pytest.raises(ValueError, match="splat reconstruction, not centroid"):
        isotrack.Tracker(frame.params, m, method="centroid")
    paper = isotrack.constant_model(-0.01)
    with pytest.raises(ValueError, match="centroid or softmin"):
        isotrack.Tracker(frame.params, paper, method="splat")
    const = isotrack.constant_model(-0.8, like=m)
    assert const.target == "surface_distance" and isotrack.Tracker(frame.params, const).method == "splat"


def test_the_tracker_feeds_a_model_its_own_features_in_its_own_order(frame, tmp_path):
    # A model of a subset of the invariant features, out of their canonical order: the
    # tracker's values at the asked particles are the model applied to those columns.
    names = ("top", "n", "grad")
    w = np.array([0.25, -0.01, 0.5])
    m = _surface_model(tmp_path / "o.safetensors", features=names, weights=w)
    p = frame.params
    out = isotrack.Tracker(p, m).frame(frame, phi=False, truth=False)
    X = isotrack.neighborhood_features(frame.positions, frame.density, frame.pressure, p)
    cols = [list(isotrack.INVARIANT_FEATURES).index(n) for n in names]
    asked = _core.asked_particles(frame.positions.astype(np.float64), np.asarray(frame.neighbors, np.int32),
                                  p.d, p.h, np.asarray(frame.density, np.float32), p.rho0)
    want = -1.0 + X[asked][:, cols].astype(np.float64) @ w
    np.testing.assert_allclose(out.phi_hat[asked], want, rtol=1e-5, atol=1e-5)
    assert np.ptp(want) > 0.5  # the columns differ: a wrong order would show


def test_surface_dataset_holds_invariant_features_and_the_distance_target(tmp_path):
    from isotrack.dataset import build_dataset, load_split
    from isotrack.simulate import simulate_to_h5

    run = simulate_to_h5("dam_break", tmp_path / "r.h5", frames=4, progress=False)
    info = build_dataset([run], tmp_path / "s.h5", block_frames=1)  # the default preset
    assert info["preset"] == "surface"
    # The feature study reads the dataset's own columns: the invariant features and s/d,
    # which falls (deeper) as the neighbour count rises.
    from isotrack.features import feature_study

    study = feature_study(tmp_path / "s.h5", tmp_path / "study")
    cols = study["columns"]
    assert cols == [*isotrack.INVARIANT_FEATURES, "s/d"] and study["matrix"].shape == (13, 13)
    assert study["matrix"][cols.index("n"), cols.index("s/d")] < -0.5
    with h5py.File(tmp_path / "s.h5") as f:
        assert json.loads(f.attrs["feature_names"]) == list(isotrack.INVARIANT_FEATURES)
        assert f.attrs["target_name"] == "surface_distance" and f.attrs["target_units"] == "d"
    Xt, yt, Xv, yv = load_split(tmp_path / "s.h5", ["n", "grad"])
    assert Xt.shape[1] == 2 and (yt >= -_core.SURFACE_CLIP - 1e-5).all() and (yt < 0).all()
    with pytest.raises(ValueError, match="unknown feature name"):
        load_split(tmp_path / "s.h5", ["x"])
    # A dataset written before `top` and `bottom` joined the set (its first ten columns) is
    # still read by its own names; a list out of the set's order is refused.
    first = list(isotrack.INVARIANT_FEATURES[:10])
    for name, names in (("old.h5", first), ("bad.h5", first[::-1])):
        with h5py.File(tmp_path / "s.h5") as f, h5py.File(tmp_path / name, "w") as g:
            for k in f:
                f.copy(f[k], g, k)
            for k, v in f.attrs.items():
                g.attrs[k] = v
            del g["features"]
            g["features"] = f["features"][:, :10]
            g.attrs["feature_names"] = json.dumps(names)
    Xo, yo, _, _ = load_split(tmp_path / "old.h5", ["n", "grad"])
    np.testing.assert_array_equal(Xo, Xt)
    np.testing.assert_array_equal(yo, yt)
    with pytest.raises(ValueError, match="not an ordered subset"):
        load_split(tmp_path / "bad.h5")


def test_surface_baselines_are_fitted_in_units_of_d(tmp_path):
    # The best constant sits near -0.4 d whatever the spacing (-0.8 d before the bridges,
    # which fill between smaller discs): value and offset are in units of d (in metres the sum
    # would be ~-0.01), so the same pair serves a run at another spacing.
    from isotrack.evaluate import fit_baselines
    from isotrack.simulate import simulate_to_h5

    run = simulate_to_h5("dam_break", tmp_path / "r.h5", frames=3, progress=False)
    const, exact = fit_baselines([run], 0.02, max_frames=3, target="surface_distance")
    assert const.target == exact.target == "surface_distance"
    assert -1.3 < const.value + const.offset_c < -0.2, (const.value, const.offset_c)
    assert abs(exact.offset_c) < 0.3, exact.offset_c


def test_the_readme_section_states_the_summary_it_is_given(tmp_path):
    # scripts/readme_surface.py writes the README's figures from a study summary: each one
    # must come from the file (a change in the summary changes the text).
    import importlib.util
    from pathlib import Path

    spec = importlib.util.spec_from_file_location(
        "readme_surface", Path(__file__).parents[1] / "scripts" / "readme_surface.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    rows = []
    for sp in (0.014, 0.02):
        for scene, k in (("a", 1.0), ("b", 2.0)):
            rows += [{"spacing": sp, "scene": scene, "model": "constant", "mean_dist_mean_d": 0.4 * k, "iou_mean": 0.95},
                     {"spacing": sp, "scene": scene, "model": "exact", "mean_dist_mean_d": 0.05 * k, "iou_mean": 0.99},
                     {"spacing": sp, "scene": scene, "model": "surface#0", "mean_dist_mean_d": 0.1 * k, "iou_mean": 0.97},
                     {"spacing": sp, "scene": scene, "model": "surface#1", "mean_dist_mean_d": 0.2 * k, "iou_mean": 0.96}]
    summary = {"spacings": [0.014, 0.02], "rows": rows, "r2_validation": [0.9, 0.95],
               "frames": {"scored_every": 4, "scored_of_first": 120},
               "training": {"features": ["n", "top"], "epochs": 7, "lr": 0.001, "schedule": "cosine"}}
    (tmp_path / "summary.json").write_text(json.dumps(summary))
    text = mod.section(tmp_path, "CMD")
    # seeds 0.15 and 0.30 → mean 0.225 [0.150–0.300]; constant 0.6, exact 0.075.
    assert "| 0.014 | 0.225 [0.150–0.300] | 0.600 | 0.075 |" in text
    assert "2-64-32-1" in text and "7 epochs" in text and "2.7x closer than the best constant" in text
    assert "0.925 [0.900–0.950]" in text and "3.0x short" in text
    # The targets on every scene at every spacing: worst scene b (0.30 d), IoU 0.965, 2.7x, R² 0.900.
    assert "Missed: isoline distance ≤ 0.10 d on every scene at every spacing (0 of 4; worst 0.300 d, b at " \
           "0.014 m); IoU ≥ 0.98 on every scene at every spacing (0 of 4; worst 0.965, a at 0.014 m)." in text
    assert ("met: ≥ 2x closer than the best constant on every scene (worst 2.7x, a at 0.014 m); "
            "validation R² ≥ 0.9 (0.900)") in text
    rows[2]["mean_dist_mean_d"] = rows[3]["mean_dist_mean_d"] = 0.09  # scene a at 0.014 m within 0.10 d
    (tmp_path / "summary.json").write_text(json.dumps(summary))
    assert "(1 of 4; worst 0.300 d, b at 0.014 m)" in mod.section(tmp_path, "CMD")
    # A sentence per large-step solver, from its own rows: PBF's two seeds (trained on its
    # frames), FLIP's seed 0 alone (the viewer's solver, not in the training frames).
    summary["training"]["dataset_solvers"] = ["wcsph", "pbf"]
    other = []
    for solver, seeds, k in (("pbf", ("surface#0", "surface#1"), 1.0), ("flip", ("surface#0",), 3.0)):
        for scene in ("a", "b"):
            other += [{"solver": solver, "spacing": 0.02, "scene": scene, "model": "constant",
                       "mean_dist_mean_d": 0.6, "iou_mean": 0.9},
                      {"solver": solver, "spacing": 0.02, "scene": scene, "model": "exact",
                       "mean_dist_mean_d": 0.05, "iou_mean": 0.99}]
            other += [{"solver": solver, "spacing": 0.02, "scene": scene, "model": m,
                       "mean_dist_mean_d": 0.1 * k, "iou_mean": 0.97} for m in seeds]
    summary["other_solver_rows"] = other
    (tmp_path / "summary.json").write_text(json.dumps(summary))
    text = mod.section(tmp_path, "CMD")
    assert ("On PBF frames (a large-step solver; the model was trained on its frames), the same model at "
            "d = 0.02 m: isolines 0.100 d") in text
    assert ("On FLIP frames (the viewer's solver; the model was not trained on its frames), the built-in "
            "model (seed 0 alone) at d = 0.02 m: isolines 0.300 d") in text
    assert "at least 2.0x closer than the constant" in text and "at least 6.0x closer" in text


def test_the_band_draws_the_whole_fields_isolines_where_a_splash_pulls_rows_apart():
    # Frame 30 of the bunny at d = 0.02 m: in the splash at the right wall rows of particles
    # pull apart while every neighbourhood stays full, leaving nodes more than 1 d from every
    # particle. The deep particles' cores (1.5 d) must cover them, or the whole field gets
    # loops there that the band's tiles never visit (2.9 d from the band's lines at 1 d).
    sim = isotrack.Simulation.from_scene("bunny", kernel="wendland")
    sim.step_frame(30)
    tr = isotrack.Tracker(sim.params, isotrack.default_model())
    out = tr.frame(sim, phi=False, truth=False, fields=True)
    origin, dx, _ = tr.grid
    whole = isotrack.isolines(out.learned_field, origin, dx)
    assert len(out.learned) == len(whole) > 0
    assert isoline_distance(out.learned, whole, sim.params.d)[1] == 0.0


def test_at_another_support_the_product_draws_what_the_splat_draws(tmp_path):
    # At h = 3.2 d the features' colour gradient is not the splat's (2.8 d): the tracker
    # computes the oriented discs' normals as the splat does, so a model's isolines still equal
    # those of its values given to the same tracker, bit for bit.
    from isotrack.scenes import scene_text

    sim = isotrack.Simulation(scene_text("dam_break") + "\n[physics]\nh_factor = 3.2\n", None, 0)
    sim.step_frame(60)
    assert abs(sim.params.h - 3.2 * sim.params.d) < 1e-12
    m = _surface_model(tmp_path / "s.safetensors", bias=-0.8)
    tr = isotrack.Tracker(sim.params, m)
    out = tr.frame(sim, phi=False, truth=False)
    given = tr.frame(sim, phi=False, truth=False, phi_hat=out.phi_hat, offset_c=0.0).learned
    assert len(out.learned) > 0
    np.testing.assert_array_equal(np.unique(np.concatenate(out.learned), axis=0),
                                  np.unique(np.concatenate(given), axis=0))
