"""The learning commands end to end through the CLI, at a tiny scale."""

from __future__ import annotations

import json

import isotrack
import numpy as np
from conftest import run_cli


def test_dataset_features_train_export_from_the_command_line(tmp_path, tiny_scene):
    data = tmp_path / "data" / "train.h5"
    r = run_cli("dataset", "--scenes", tiny_scene, "--frames", 6, "--out", data, "--preset", "paper", "--quiet")
    assert r.returncode == 0, r.stderr
    assert "samples" in r.stdout
    r = run_cli("features", data, "--out", tmp_path / "feat")
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "feat" / "correlation.png").exists()
    model = tmp_path / "models" / "proposed.safetensors"
    r = run_cli("train", "--model", "proposed", "--data", data, "--out", model, "--epochs", 2,
                "--device", "cpu", "--quiet")
    assert r.returncode == 0, r.stderr
    assert "offset c" in r.stdout
    m = isotrack.load_model(model)
    assert m.layers == [5, 64, 32, 1] and model.stat().st_size < 30_000
    sim = isotrack.Simulation.from_scene(tiny_scene)
    phi_hat = m.predict(sim)
    assert phi_hat.shape == (len(sim),) and np.isfinite(phi_hat).all()
    assert len(isotrack.track(sim, m)) >= 1
    r = run_cli("export", model, "--format", "onnx", "--out", tmp_path / "p.onnx")
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "p.onnx").stat().st_size > 0
    r = run_cli("export", model, "--format", "tflite")
    assert r.returncode != 0 and "unknown export format" in r.stderr


def test_train_rejects_bad_options(tmp_path):
    r = run_cli("train", "--data", tmp_path / "none.h5", "--out", tmp_path / "m.safetensors",
                "--epochs", 0)
    assert r.returncode != 0 and "positive integer" in r.stderr
    r = run_cli("train", "--data", tmp_path / "none.h5", "--out", tmp_path / "m.safetensors")
    assert r.returncode != 0 and "Traceback" not in r.stderr


def test_the_surface_preset_from_dataset_to_evaluation(tmp_path, tiny_scene):
    # The learned surface end to end through the CLI: the dataset of invariant features and
    # s_i / d (the default preset), a model that records them, its offset fitted with the splat, and an evaluation
    # that scores it and its own baselines through the splat.
    data = tmp_path / "data" / "train.h5"
    r = run_cli("dataset", "--scenes", tiny_scene, "--frames", 6, "--out", data, "--quiet")  # the default
    assert r.returncode == 0, r.stderr
    model = tmp_path / "models" / "surface.safetensors"
    r = run_cli("train", "--model", "proposed", "--data", data, "--out", model, "--epochs", 2,
                "--device", "cpu", "--quiet")
    assert r.returncode == 0, r.stderr
    m = isotrack.load_model(model)
    assert (m.target, m.feature_set, m.layers[0]) == ("surface_distance", "invariant", len(isotrack.INVARIANT_FEATURES))
    training = json.loads(m.metadata["training"])
    assert (training["schedule"], training["surface_weighted"]) == ("cosine", True)
    assert abs(m.offset_c) <= 3.0  # units of d, within the search bracket
    r = run_cli("evaluate", "--models", tmp_path / "models", "--scenes", "dam_break", "--frames", 3,
                "--out", tmp_path / "eval", "--quiet")
    assert r.returncode == 0, r.stderr
    import csv

    with open(tmp_path / "eval" / "summary.csv") as fh:
        rows = {r["model"]: r for r in csv.DictReader(fh)}
    assert {"surface", "constant", "exact"} <= set(rows)
    assert float(rows["exact"]["mean_dist_mean_d"]) < float(rows["constant"]["mean_dist_mean_d"])
    assert float(rows["exact"]["rmse_mean_d"]) == 0.0
