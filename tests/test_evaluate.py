"""Evaluation path and the one-command reproduction (issue: learned isoline tracking)."""

from __future__ import annotations

import json

import h5py
import isotrack
import numpy as np
import pytest
from conftest import run_cli
from isotrack.evaluate import Predictor, evaluate_scene, ground_truth_predictor
from isotrack.metrics import iou, isoline_distance


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("eval") / "falling_water.h5"
    assert run_cli("simulate", "falling_water", "--frames", 5, "--out", out,
                   "--quiet").returncode == 0
    return out


def minus_r(f):
    n = int(f.attrs["frames_completed"])
    return np.full(f["phi"][:n].shape, -float(f.attrs["radius"]))


def noise(f):
    n = int(f.attrs["frames_completed"])
    rng = np.random.default_rng(0)
    return f["phi"][:n] + rng.normal(0, 0.3 * float(f.attrs["d"]), f["phi"][:n].shape)


def test_cheating_model_gives_zero_rmse_and_minus_r_gives_zero_isoline_distance(run, tmp_path):
    preds = [ground_truth_predictor("cheat"), ground_truth_predictor("cheat_c", -0.25 * 0.02),
             Predictor("minus_r", minus_r, 0.0),
             Predictor("noise", noise, -0.25 * 0.02)]
    s = evaluate_scene(run, preds, tmp_path, animate=False, progress=False)
    assert s["cheat"]["rmse_mean_d"] == 0.0
    assert s["minus_r"]["mean_dist_mean_d"] == 0.0 and s["minus_r"]["hausdorff_worst_d"] == 0.0
    assert s["minus_r"]["iou_mean"] == 1.0 and s["minus_r"]["flicker"] == 0.0
    # The metrics can fail: noise is clearly worse than the exact values.
    assert s["noise"]["rmse_mean_d"] > 0.2
    # Exact φ_i with the calibrated offset c = −0.25 d follows ZB closely (design.md §6).
    assert s["cheat_c"]["mean_dist_mean_d"] < 0.1
    assert s["noise"]["mean_dist_mean_d"] > 2 * s["cheat_c"]["mean_dist_mean_d"]
    assert s["noise"]["iou_mean"] < s["minus_r"]["iou_mean"]
    assert (tmp_path / "falling_water_metrics.csv").exists()
    assert (tmp_path / "falling_water_rmse.png").exists()


def test_isoline_distance_and_iou_on_known_shapes():
    t = np.linspace(0, 2 * np.pi, 400)
    a = [np.column_stack([np.cos(t), np.sin(t)])]
    b = [np.column_stack([1.1 * np.cos(t), 1.1 * np.sin(t)])]
    mean, haus = isoline_distance(a, b, d=0.1)
    assert abs(mean - 1.0) < 0.01 and abs(haus - 1.0) < 0.01
    assert isoline_distance(a, a, d=0.1) == (0.0, 0.0)
    f = np.array([[-1.0, 1.0], [-1.0, 1.0]])
    assert iou(f, f) == 1.0 and iou(f, -f) == 0.0


def test_isoline_samples_keep_every_vertex_and_the_step_in_line_order():
    from isotrack.metrics import _samples

    lines = [np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]]), np.array([[5.0, 5.0]]),
             np.array([[2.0, 0.0], [2.0, 0.05]])]
    pts = _samples(lines, 0.1)
    # 10 + 10 samples on the L and its end, the lone point, one sample and the end of the stub.
    assert len(pts) == 21 + 1 + 2
    assert np.array_equal(pts[[0, 10, 20, 21, 22, 23]], [[0, 0], [1, 0], [1, 1], [5, 5], [2, 0], [2, 0.05]])
    assert np.all(np.linalg.norm(np.diff(pts[:21], axis=0), axis=1) <= 0.1 + 1e-12)
    assert np.all((pts[:11, 1] == 0) & (pts[10:21, 0] == 1))
    assert _samples([], 0.1).shape == (0, 2)


def test_nearest_distances_equal_a_kd_tree_and_name_bad_input():
    from isotrack._core import nearest_distances
    from scipy.spatial import cKDTree

    rng = np.random.default_rng(3)
    a, b = rng.normal(size=(500, 2)), rng.normal(size=(300, 2)) * 3.0
    a[:5] *= 50.0  # far outside the targets' box
    assert np.array_equal(nearest_distances(a, b, 0.05), cKDTree(b).query(a)[0])
    with pytest.raises(ValueError, match="finite"):
        nearest_distances(np.array([[np.nan, 0.0]]), b, 0.05)
    with pytest.raises(ValueError, match="no points"):
        nearest_distances(a, np.zeros((0, 2)), 0.05)
    with pytest.raises(ValueError, match="cell"):
        nearest_distances(a, b, 0.0)


def test_tiny_reproduce_produces_every_artifact(tmp_path):
    r = run_cli("reproduce", "--tiny", "--out", tmp_path, "--quiet", "--device", "cpu")
    assert r.returncode == 0, r.stderr
    for rel in ("index.md", "index.html", "timings.json", "features/correlation.png",
                "features/correlation.csv", "ablation/ablation.md", "ablation/ablation_curves.png",
                "evaluation/summary.md", "evaluation/summary.csv"):
        assert (tmp_path / rel).exists(), rel
    for arch in ("linear", "one_layer", "proposed", "deep", "lstm"):
        assert (tmp_path / "models" / f"{arch}.safetensors").exists()
    for s in ("pool_mouse", "dam_break", "falling_water", "bunny", "double_dam_break"):
        d = tmp_path / "evaluation" / s
        assert (d / f"{s}_rmse.png").exists() and (d / f"{s}_proposed.gif").exists()
        assert list(d.glob(f"{s}_proposed_*.png")), s
    assert (tmp_path / "models" / "proposed.safetensors").stat().st_size < 30_000
    # Scenes are never used for both training and testing.
    with h5py.File(tmp_path / "data" / "train.h5") as f:
        assert set(json.loads(f.attrs["scenes"])).isdisjoint(isotrack.scenes.TEST_SCENES)
    md = (tmp_path / "index.md").read_text()
    assert "Discussion" in md and "| proposed |" in md
    # The baselines stand beside the models on every test scene, with the plain verdict.
    import csv

    with open(tmp_path / "evaluation" / "summary.csv") as fh:
        pairs = {(r["scene"], r["model"]) for r in csv.DictReader(fh)}
    for s in isotrack.scenes.TEST_SCENES:
        assert {(s, "constant"), (s, "exact"), (s, "proposed")} <= pairs, s
    assert "| constant |" in md and "| exact |" in md
    assert "beat the constant" in md or "beats the constant" in md
    assert (tmp_path / "models" / "baselines" / "constant.safetensors").exists()
    # Three seeds of every model and of the ablation, with their spread.
    for seed in (1, 2):
        assert (tmp_path / "models" / f"seed{seed}" / "proposed.safetensors").exists()
        assert (tmp_path / "ablation" / f"seed{seed}" / "ablation.csv").exists()
    seeds = json.loads((tmp_path / "evaluation" / "seeds.json").read_text())
    assert {r["seed"] for r in seeds if r["model"] == "proposed"} == {0, 1, 2}
    assert "Spread over seeds" in md and "Order of harm over the seeds" in md
    # The learned-surface study: every test scene at three spacings, the model's three seeds
    # beside the constant and the exact target, all drawn with the splat.
    surf = json.loads((tmp_path / "surface" / "summary.json").read_text())
    got = {(r["spacing"], r["scene"], r["model"]) for r in surf["rows"]}
    for sp in (0.014, 0.02, 0.028):
        for s in isotrack.scenes.TEST_SCENES:
            assert {(sp, s, m) for m in ("constant", "exact", "surface#0", "surface#1", "surface#2")} <= got
    assert len(surf["r2_validation"]) == 3 and all(np.isfinite(surf["r2_validation"]))
    # ... and the same models on the frames of both large-step solvers (FLIP the viewer's) at
    # three spacings, each with its section of the report.
    other = {(r["solver"], r["spacing"], r["scene"], r["model"]) for r in surf["other_solver_rows"]}
    assert {(solver, sp, s, m) for solver in ("pbf", "flip") for sp in (0.014, 0.02, 0.028)
            for s in isotrack.scenes.TEST_SCENES
            for m in ("constant", "exact", "surface#0", "surface#1", "surface#2")} <= other
    for solver in ("PBF", "FLIP"):
        assert f"## On {solver} frames (a large-step solver), d = 0.014, 0.02, 0.028 m" in md
    model = isotrack.load_model(tmp_path / "surface" / "models" / "surface.safetensors")
    assert (model.target, model.feature_set) == ("surface_distance", "invariant")
    # It trains on every training scene of both solvers and on no test scene, and so meets the
    # viewer's PBF frames without a warning.
    with h5py.File(tmp_path / "surface" / "data" / "train.h5") as f:
        assert json.loads(f.attrs["scenes"]) == list(isotrack.scenes.TRAIN_SCENES) * 2
        assert json.loads(f.attrs["solvers"]) == ["wcsph"] * 3 + ["pbf"] * 3
    assert isotrack.tracker.model_solvers(model) == ["pbf", "wcsph"]
    assert "(WCSPH and PBF frames)" in md
    assert "The learned surface" in md
    # A second run resumes: nothing is redone and the report is rewritten.
    r2 = run_cli("reproduce", "--tiny", "--out", tmp_path, "--quiet", "--device", "cpu")
    assert r2.returncode == 0, r2.stderr
    # The study's section of the report rewritten alone (a rescore): the same text from the
    # same summary; a changed summary changes that section and nothing else.
    from isotrack.reproduce import DISCUSSION, SURFACE_HEADING, refresh_surface_section

    before = (tmp_path / "index.md").read_text()
    refresh_surface_section(tmp_path)
    assert (tmp_path / "index.md").read_text() == before
    summary_md = tmp_path / "surface" / "summary.md"
    summary_md.write_text(summary_md.read_text() + "\nrescored on new frames\n")
    refresh_surface_section(tmp_path)
    after = (tmp_path / "index.md").read_text()
    head, tail = before.split(SURFACE_HEADING)[0], before.split(DISCUSSION)[1]
    assert after.startswith(head) and after.endswith(tail) and "rescored on new frames" in after
    assert "rescored on new frames" in (tmp_path / "index.html").read_text()


def test_evaluate_refuses_training_scenes(tmp_path):
    (tmp_path / "m").mkdir()
    r = run_cli("evaluate", "--models", tmp_path / "m", "--scenes", "dam_break", "--out", tmp_path)
    assert r.returncode == 2 and "no .safetensors" in r.stderr
    isotrack.constant_model(-0.01).save(tmp_path / "m" / "c.safetensors")
    r = run_cli("evaluate", "--models", tmp_path / "m", "--scenes", "train", "--out", tmp_path)
    assert r.returncode == 2 and "used for training" in r.stderr and "Traceback" not in r.stderr
