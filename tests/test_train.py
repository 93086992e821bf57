"""Tests of isotrack.train (tiny datasets written here; CPU only)."""

from __future__ import annotations

import csv
import json
from collections.abc import Callable
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch
from isotrack.modelfile import load_model_file
from isotrack.train import ablation, checkpoint_path, lstm_rollout, predict_torch, train

FEATS = ["x", "y", "p", "rho", "N"]


def read_csv(path: str | Path) -> list[dict[str, str]]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def make_dataset(
    tmp_path: Path,
    n: int = 2000,
    target: Callable[[np.ndarray], np.ndarray] | None = None,
    seed: int = 0,
    val_fraction: float = 0.3,
    name: str = "ds.h5",
) -> Path:
    """A dataset file in the build_dataset layout with features on physical-ish scales."""
    rng = np.random.default_rng(seed)
    X = np.column_stack(
        [
            rng.uniform(0.0, 1.0, n),
            rng.uniform(0.0, 0.5, n),
            rng.uniform(0.0, 2e4, n),
            rng.uniform(600.0, 1100.0, n),
            rng.integers(0, 21, n).astype(np.float64),
        ]
    ).astype(np.float32)
    y = target(X.astype(np.float64)) if target else -0.004 + 0.001 * np.sin(3 * X[:, 0])
    path = tmp_path / name
    frames = n // 10
    with h5py.File(path, "w") as fh:
        fh["features"] = X
        fh["target"] = np.asarray(y, np.float32)
        fh["scene_index"] = np.zeros(n, np.int16)
        fh["frame"] = np.repeat(np.arange(frames, dtype=np.int32), 10)
        fh["particle"] = np.tile(np.arange(10, dtype=np.int32), frames)
        fh["split"] = (rng.random(n) < val_fraction).astype(np.uint8)
        fh.attrs["feature_names"] = json.dumps(FEATS)
        fh.attrs["scenes"] = json.dumps(["tiny"])
        fh.attrs["split"] = "random"
    return path


def make_seq_dataset(tmp_path: Path, frames: int = 30, n: int = 20) -> tuple[Path, dict]:
    """Frame-structured data where phi(t) follows from phi(t-1) and the features."""
    rng = np.random.default_rng(5)
    feats = rng.normal(size=(frames, n, 5)).astype(np.float32)
    phi = np.empty((frames, n), np.float32)
    phi[0] = rng.normal(size=n) * 1e-3
    for t in range(1, frames):
        phi[t] = 0.8 * phi[t - 1] + 1e-4 * feats[t, :, 3]
    path = tmp_path / "seq.h5"
    with h5py.File(path, "w") as fh:
        fh["features"] = feats.reshape(-1, 5)
        fh["target"] = phi.reshape(-1)
        fh["scene_index"] = np.zeros(frames * n, np.int16)
        fh["frame"] = np.repeat(np.arange(frames, dtype=np.int32), n)
        fh["particle"] = np.tile(np.arange(n, dtype=np.int32), frames)
        fh["split"] = np.repeat((np.arange(frames) >= frames * 0.7).astype(np.uint8), n)
        fh.attrs["feature_names"] = json.dumps(FEATS)
        fh.attrs["scenes"] = json.dumps(["seq"])
        fh.attrs["split"] = "blocks"
    return path, {"features": feats, "phi": phi}


def test_linear_recovers_coefficients(tmp_path: Path) -> None:
    coef = np.array([0.002, -0.004, 1e-8, 3e-6, -1e-4])
    data = make_dataset(tmp_path, n=500, target=lambda X: X @ coef - 0.003)
    out = tmp_path / "lin.safetensors"
    s = train("linear", data, out, progress=False)
    assert s["epochs_run"] == 0 and s["val_loss"] < 1e-10
    tensors, meta = load_model_file(out)
    w = tensors["layers.0.weight"][0].astype(np.float64)
    raw = w * meta["target_std"] / np.asarray(meta["feature_std"])
    np.testing.assert_allclose(raw, coef, rtol=1e-4)
    assert meta["activation"] == "none" and meta["offset_c"] == 0.0
    X = np.random.default_rng(1).uniform(0, 1, (10, 5)).astype(np.float32) * [1, 0.5, 2e4, 1e3, 20]
    np.testing.assert_allclose(predict_torch(out, X), X @ coef - 0.003, rtol=1e-4, atol=1e-8)
    rows = read_csv(s["loss_csv"])
    assert len(rows) == 1 and set(rows[0]) == {
        "epoch",
        "train_loss",
        "val_loss",
        "train_mse_m2",
        "val_mse_m2",
    }


def test_mlp_learns_smooth_target(tmp_path: Path) -> None:
    data = make_dataset(tmp_path, n=1500)
    out = tmp_path / "p.safetensors"
    s = train(
        "proposed",
        data,
        out,
        epochs=20,
        lr=3e-3,
        batch_size=32,
        patience=40,
        progress=False,
        device="cpu",
    )
    assert s["history"][0]["val_loss"] > 0.05
    assert s["val_loss"] < 0.01, s["val_loss"]  # standardised MSE
    _, meta = load_model_file(out)
    assert s["val_mse_m2"] == pytest.approx(s["val_loss"] * meta["target_std"] ** 2)
    # the saved weights are the best ones and predict_torch un-standardises correctly
    with h5py.File(data, "r") as fh:
        X, y, sp = fh["features"][:], fh["target"][:], fh["split"][:]
    pred = predict_torch(out, X[sp == 1])
    mse = float(np.mean((pred.astype(np.float64) - y[sp == 1]) ** 2))
    assert mse == pytest.approx(s["val_mse_m2"], rel=1e-3)
    assert Path(s["loss_png"]).stat().st_size > 0
    rows = read_csv(s["loss_csv"])
    assert len(rows) == s["epochs_run"] == 20


def test_early_stopping_restores_best(tmp_path: Path) -> None:
    rng = np.random.default_rng(9)
    data = make_dataset(tmp_path, n=600, target=lambda X: rng.normal(size=X.shape[0]) * 1e-3)
    s = train(
        "one_layer",
        data,
        tmp_path / "m.safetensors",
        epochs=200,
        lr=1e-2,
        batch_size=32,
        patience=3,
        progress=False,
        device="cpu",
    )
    assert s["stopped_early"] and s["epochs_run"] < 200
    vals = [r["val_loss"] for r in s["history"]]
    assert s["best_epoch"] == int(np.argmin(vals)) + 1
    assert s["epochs_run"] == s["best_epoch"] + 3
    with h5py.File(data, "r") as fh:
        X, y, sp = fh["features"][:], fh["target"][:], fh["split"][:]
    pred = predict_torch(tmp_path / "m.safetensors", X[sp == 1])
    mse = float(np.mean((pred.astype(np.float64) - y[sp == 1]) ** 2))
    assert mse == pytest.approx(min(vals) * s["target_std_m"] ** 2, rel=1e-3)


class Interrupt(Exception):
    pass


def test_resume_is_exact(tmp_path: Path) -> None:
    data = make_dataset(tmp_path, n=800)
    kw = {
        "epochs": 6,
        "lr": 1e-3,
        "batch_size": 64,
        "patience": 50,
        "progress": False,
        "device": "cpu",
        "seed": 3,
    }
    full = train("proposed", data, tmp_path / "full.safetensors", **kw)

    def stop_at_3(row: dict) -> None:
        if row["epoch"] == 3:
            raise Interrupt

    with pytest.raises(Interrupt):
        train("proposed", data, tmp_path / "part.safetensors", on_epoch=stop_at_3, **kw)
    assert not (tmp_path / "part.safetensors").exists()
    ck = checkpoint_path(tmp_path / "part.safetensors")
    assert ck.exists() and ck.name == "part.ckpt"
    torch.manual_seed(12345)  # disturb the global RNG: the checkpoint must restore it
    np.random.seed(1)
    resumed = train("proposed", data, tmp_path / "part.safetensors", resume=True, **kw)
    assert resumed["resumed"] and resumed["epochs_run"] == 6
    assert [r["val_loss"] for r in resumed["history"]] == [r["val_loss"] for r in full["history"]]
    a, _ = load_model_file(tmp_path / "full.safetensors")
    b, _ = load_model_file(tmp_path / "part.safetensors")
    for k in a:
        np.testing.assert_array_equal(a[k], b[k])
    with pytest.raises(ValueError, match=r"different settings.*lr"):
        train("proposed", data, tmp_path / "part.safetensors", resume=True, **{**kw, "lr": 2e-3})


def test_lstm_train_and_rollout(tmp_path: Path) -> None:
    data, src = make_seq_dataset(tmp_path)
    out = tmp_path / "lstm.safetensors"
    s = train(
        "lstm",
        data,
        out,
        epochs=2,
        lr=1e-2,
        batch_size=64,
        patience=5,
        hidden_size=8,
        progress=False,
        device="cpu",
    )
    assert s["n_train"] + s["n_val"] == (30 - 3) * 20
    _, meta = load_model_file(out)
    assert meta["arch"] == "lstm" and meta["hidden_size"] == 8 and meta["window"] == 3
    feats, phi = src["features"], src["phi"]
    pred = lstm_rollout(out, feats, phi, warmup=3)
    assert pred.shape == phi.shape
    np.testing.assert_array_equal(pred[:3], phi[:3])
    assert not np.allclose(pred[3:], phi[3:])
    noisy = phi.copy()
    noisy[3:] += np.random.default_rng(0).normal(size=noisy[3:].shape)
    np.testing.assert_array_equal(lstm_rollout(out, feats, noisy, warmup=3), pred)
    warm = phi.copy()
    warm[2] += 0.01  # warm-up truth does feed the predictions
    assert not np.array_equal(lstm_rollout(out, feats, warm, warmup=3)[3:], pred[3:])
    longer = lstm_rollout(out, feats, phi, warmup=5)
    np.testing.assert_array_equal(longer[:5], phi[:5])
    with pytest.raises(ValueError, match="warmup"):
        lstm_rollout(out, feats, phi, warmup=2)
    with pytest.raises(ValueError, match="lstm_rollout"):
        predict_torch(out, feats[0])


def test_feature_subset_and_errors(tmp_path: Path) -> None:
    data = make_dataset(tmp_path, n=300)
    s = train(
        "one_layer",
        data,
        tmp_path / "m.safetensors",
        epochs=1,
        batch_size=64,
        features=["y", "rho", "N"],
        progress=False,
        device="cpu",
    )
    _, meta = load_model_file(tmp_path / "m.safetensors")
    assert meta["features"] == ["y", "rho", "N"] and meta["layers"] == [3, 32, 1]
    assert s["features"] == ["y", "rho", "N"]
    with pytest.raises(ValueError, match="unknown feature"):
        train("one_layer", data, tmp_path / "x.safetensors", features=["x", "vel"], progress=False)
    with pytest.raises(ValueError, match="unknown arch"):
        train("cnn", data, tmp_path / "x.safetensors", progress=False)
    with pytest.raises(ValueError, match=r"expected \(n, 3\)"):
        predict_torch(tmp_path / "m.safetensors", np.zeros((2, 5), np.float32))


def test_max_samples(tmp_path: Path) -> None:
    data = make_dataset(tmp_path, n=1000)
    s = train(
        "one_layer",
        data,
        tmp_path / "m.safetensors",
        epochs=1,
        batch_size=64,
        max_samples=100,
        progress=False,
        device="cpu",
    )
    assert s["n_train"] == 100 and 0 < s["n_val"] <= 50


def test_ablation(tmp_path: Path) -> None:
    data = make_dataset(tmp_path, n=300)
    res = ablation(
        data, tmp_path / "abl", epochs=2, batch_size=64, lr=1e-3, progress=False, device="cpu"
    )
    rows = res["rows"]
    assert [r["excluded"] for r in rows] == ["x", "y", "p", "rho", "N", "none"]
    for r in rows:
        n_feats = len(r["features"].split())
        assert n_feats == (5 if r["excluded"] == "none" else 4)
        assert r["excluded"] not in r["features"].split()
        _, meta = load_model_file(r["model"])
        assert meta["layers"][0] == n_feats
    table = read_csv(res["files"]["csv"])
    assert len(table) == 6
    md = Path(res["files"]["md"]).read_text()
    assert "| Training loss |" in md and "| Validation loss |" in md
    assert Path(res["files"]["png"]).stat().st_size > 0


def test_no_validation_rows_and_progress_bar(tmp_path: Path) -> None:
    """Without validation rows early stopping watches the training loss; metadata is strict
    JSON (NaN becomes null) and the rich progress bar runs."""
    data = make_dataset(tmp_path, n=200, val_fraction=0.0)
    out = tmp_path / "m.safetensors"
    s = train("one_layer", data, out, epochs=2, batch_size=64, progress=True, device="cpu")
    assert s["n_val"] == 0 and s["best_epoch"] in (1, 2)
    raw = out.read_bytes()
    header = json.loads(raw[8 : 8 + int.from_bytes(raw[:8], "little")])
    training = json.loads(header["__metadata__"]["training"], parse_constant=_reject)
    assert training["val_loss"] is None and training["train_loss"] > 0


def _reject(name: str) -> None:
    raise AssertionError(f"non-standard JSON constant {name}")


def test_schedules_and_the_surface_weighting(tmp_path: Path) -> None:
    from isotrack.training.loop import COSINE_FLOOR, lr_at, surface_weights

    # The cosine rate starts at lr, falls monotonically and never below the floor; the
    # constant one stays.
    rates = [lr_at("cosine", 1e-3, e, 40) for e in range(1, 41)]
    assert rates[0] == pytest.approx(1e-3) and all(a >= b for a, b in zip(rates, rates[1:], strict=False))
    assert min(rates) == pytest.approx(1e-3 * COSINE_FLOOR) and rates[20] < 0.6e-3
    assert {lr_at("constant", 1e-3, e, 40) for e in (1, 20, 40)} == {1e-3}
    # Rows at the surface weigh most, deep ones about 1.
    w = surface_weights(torch.tensor([0.0, -0.5, -3.5]))
    assert w[0] > w[1] > w[2] and float(w[2]) == pytest.approx(1.0, abs=0.01)
    # A paper dataset trains at the constant rate, unweighted; weighting it is refused.
    data = make_dataset(tmp_path, n=300)
    seen = []
    s = train("one_layer", data, tmp_path / "m.safetensors", epochs=2, batch_size=64, progress=False,
              device="cpu", on_epoch=seen.append)
    assert (s["schedule"], s["surface_weighted"]) == ("constant", False)
    with pytest.raises(ValueError, match="surface dataset"):
        train("one_layer", data, tmp_path / "x.safetensors", epochs=1, progress=False, surface_weighted=True)
    with pytest.raises(ValueError, match="unknown schedule"):
        train("one_layer", data, tmp_path / "x.safetensors", epochs=1, progress=False, schedule="step")
    c = train("one_layer", data, tmp_path / "c.safetensors", epochs=2, batch_size=64, progress=False,
              device="cpu", schedule="cosine")
    assert c["schedule"] == "cosine" and c["val_loss"] != s["val_loss"]
