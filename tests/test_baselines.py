"""The trivial baselines beside every model: `constant` and `exact` (issue: baselines)."""

from __future__ import annotations

import csv

import isotrack
import numpy as np
import pytest
from conftest import run_cli
from isotrack.baselines import ConstantModel
from isotrack.evaluate import _minimise_offset, constant_predictor, evaluate_scene, fit_baselines
from isotrack.metrics import isoline_distance
from isotrack.tracker import ground_truth_isolines, track


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    d = tmp_path_factory.mktemp("runs")
    out = {}
    for scene in ("dam_break", "falling_water"):
        out[scene] = d / f"{scene}.h5"
        r = run_cli("simulate", scene, "--frames", 4, "--out", out[scene], "--quiet")
        assert r.returncode == 0, r.stderr
    return out


def test_constant_model_predicts_its_value_everywhere_and_round_trips_through_a_file(tmp_path):
    sim = isotrack.Simulation.from_scene("dam_break")
    like = isotrack.constant_model(0.0)
    m = isotrack.constant_model(-0.0042, offset_c=-0.001, like=like)
    assert isinstance(m, isotrack.Model) and m.features == like.features
    assert m.offset_c == pytest.approx(-0.001)
    np.testing.assert_allclose(m.predict(sim), -0.0042, rtol=1e-6)
    loaded = isotrack.load_model(m.save(tmp_path / "c.safetensors"))
    np.testing.assert_array_equal(loaded.predict(sim), m.predict(sim))
    assert loaded.offset_c == m.offset_c


def test_constant_model_takes_the_feature_list_of_like(tmp_path):
    from isotrack.modelfile import save_model

    path = save_model(tmp_path / "m.safetensors", "linear",
                      {"layers.0.weight": np.ones((1, 2)), "layers.0.bias": np.zeros(1)},
                      layers=[2, 1], activation="none", negative_slope=0.0, features=["rho", "N"],
                      feature_mean=[1000.0, 15.0], feature_std=[10.0, 3.0], target_mean=-0.01,
                      target_std=0.002, offset_c=0.0, training={})
    m = isotrack.constant_model(-0.005, like=isotrack.load_model(path))
    assert m.features == ["rho", "N"]
    assert m.predict(np.zeros((3, 2), np.float32)).tolist() == pytest.approx([-0.005] * 3)


@pytest.mark.parametrize("args, err", [((float("nan"),), ValueError), ((0.0, float("inf")), ValueError)])
def test_constant_model_rejects_non_finite_values(args, err):
    with pytest.raises(err, match="finite"):
        isotrack.constant_model(*args)


def test_constant_model_rejects_a_like_that_is_not_a_model():
    with pytest.raises(TypeError, match="isotrack.Model"):
        isotrack.constant_model(0.0, like="proposed.safetensors")


def test_minus_r_constant_through_the_centroid_pipeline_is_exactly_zhu_bridson():
    # Why the baseline is needed: the centroid reconstruction recomputes the ZB geometry, so
    # this constant reproduces the ground truth exactly without learning anything.
    sim = isotrack.Simulation.from_scene("dam_break")
    sim.step_frame(3)
    r = sim.params.radius
    lines = track(sim, isotrack.constant_model(-r), dx_factor=0.5)
    truth = ground_truth_isolines(sim, dx_factor=0.5)
    mean, haus = isoline_distance(lines, truth, sim.params.d)
    assert mean < 1e-4 and haus < 1e-3  # the model's float32 output rounds −r
    # ... and a constant far from −r does not: the metric can fail.
    far = track(sim, isotrack.constant_model(-r + 0.8 * sim.params.d), dx_factor=0.5)
    assert isoline_distance(far, truth, sim.params.d)[0] > 0.5


def test_offset_search_is_continuous_to_a_thousandth_of_d():
    d = 0.02
    for c0 in (-0.2371, 0.0123, -0.5555):  # none on the coarse grid
        c = _minimise_offset(lambda c, c0=c0: abs(c / d - c0) + 0.3 * (c / d - c0) ** 2, d)
        assert abs(c / d - c0) < 1e-3


def test_fitted_baselines_constant_is_best_and_exact_has_zero_rmse(runs, tmp_path):
    d = 0.02
    const, exact = fit_baselines([runs["dam_break"]], d, max_frames=3)
    assert const.name == "constant" and exact.name == "exact"
    assert -0.5 * d < const.value < 0  # the mean φ_i lies between −r and 0
    # Only value + c enters the reconstruction; fitted, it reproduces ZB to 0.01 d or better.
    assert abs(const.value + const.offset_c + 0.5 * d) < 0.02 * d
    s = evaluate_scene(runs["falling_water"], [const, exact,
                                               constant_predictor(const.value, 0.0, "raw")],
                       tmp_path, animate=False, progress=False)
    assert s["exact"]["rmse_mean_d"] == 0.0
    assert s["constant"]["mean_dist_mean_d"] < 0.02
    assert s["raw"]["mean_dist_mean_d"] > 3 * s["constant"]["mean_dist_mean_d"]


def test_evaluate_cli_writes_the_baseline_rows_and_refuses_a_models_training_scene(runs, tmp_path):
    models = tmp_path / "models"
    models.mkdir()
    isotrack.constant_model(-0.008).save(models / "flat.safetensors")
    out = tmp_path / "eval"
    r = run_cli("evaluate", "--models", models, "--scenes", "falling_water", "--out", out,
                "--frames", 3, "--runs-dir", tmp_path / "r", "--quiet")
    # A file with no recorded dataset cannot supply training runs for the baselines.
    assert r.returncode == 2 and "--train-runs" in r.stderr and "Traceback" not in r.stderr
    r = run_cli("evaluate", "--models", models, "--scenes", "falling_water", "--out", out,
                "--frames", 3, "--runs-dir", tmp_path / "r", "--quiet",
                "--train-runs", runs["dam_break"])
    assert r.returncode == 0, r.stderr
    with open(out / "summary.csv") as fh:
        names = [row["model"] for row in csv.DictReader(fh)]
    assert names == ["flat", "constant", "exact"]
    r = run_cli("evaluate", "--models", models, "--scenes", "falling_water", "--out", out,
                "--train-runs", tmp_path / "missing.h5")
    assert r.returncode == 2 and "not found" in r.stderr
    # The guard reads each model's recorded training scenes, not only the name "train".
    from isotrack.modelfile import load_model_file, save_model

    t, meta = load_model_file(models / "flat.safetensors")
    keep = {k: meta[k] for k in ("layers", "activation", "negative_slope", "features",
                                 "feature_mean", "feature_std", "target_mean", "target_std",
                                 "offset_c")}
    save_model(models / "flat.safetensors", "linear", t, **keep,
               training={"dataset_scenes": ["falling_water"]})
    r = run_cli("evaluate", "--models", models, "--scenes", "falling_water", "--out", out,
                "--no-baselines")
    assert r.returncode == 2 and "used to train model 'flat'" in r.stderr


def test_viewer_offers_the_study_baselines_and_in_memory_constant_models(tmp_path):
    from isotrack.viewer.server import Catalog

    (tmp_path / "baselines").mkdir()
    isotrack.constant_model(-0.01).save(tmp_path / "baselines" / "constant.safetensors")
    isotrack.constant_model(-0.009).save(tmp_path / "other.safetensors")
    cat = Catalog("pool_mouse", isotrack.constant_model(-0.007), tmp_path, None)
    assert {"constant", "other"} <= set(cat.models)
    assert isinstance(cat.models[cat.start_model], ConstantModel)
    assert cat.models[cat.start_model].value == -0.007
