"""Tests of isotrack.models and the model file format (isotrack.modelfile)."""

from __future__ import annotations

import json
import struct
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch
from isotrack import modelfile
from isotrack.modelfile import load_model_file, predict_numpy, save_model, set_offset
from isotrack.models import ARCHS, LSTMModel, build, layer_sizes, model_from_file, model_tensors

FEATS = ["x", "y", "p", "rho", "N"]


def save(
    model: torch.nn.Module, path: Path, arch: str, features: list[str] = FEATS, **over
) -> Path:
    k = len(features)
    kw = {
        "layers": list(model.sizes),
        "activation": "none" if arch in ("linear", "lstm") else "leaky_relu",
        "negative_slope": 0.01,
        "features": features,
        "feature_mean": np.arange(k) * 0.1,
        "feature_std": np.ones(k) * 2.0,
        "target_mean": -0.004,
        "target_std": 0.001,
        "offset_c": 0.0,
        "training": {"note": "test"},
    }
    if arch == "lstm":
        kw.update(hidden_size=model.hidden_size, window=model.window)
    kw.update(over)
    return save_model(path, arch, model_tensors(model), **kw)


def test_registry_and_sizes() -> None:
    assert {"linear", "one_layer", "proposed", "deep", "lstm"} == set(ARCHS)
    counts = {
        "linear": 6,
        "one_layer": 5 * 32 + 32 + 32 + 1,
        "proposed": 5 * 64 + 64 + 64 * 32 + 32 + 32 + 1,
        "deep": 5 * 256 + 256 + 256 * 128 + 128 + 128 * 64 + 64 + 64 + 1,
    }
    for arch, n in counts.items():
        m = build(arch, 5)
        assert sum(p.numel() for p in m.parameters()) == n
        assert m(torch.zeros(7, 5)).shape == (7, 1)
        assert list(m.sizes) == layer_sizes(arch, 5)
    assert layer_sizes("proposed", 4) == [4, 64, 32, 1]
    assert build("proposed", 4)(torch.zeros(3, 4)).shape == (3, 1)
    lstm = build("lstm", 5, hidden_size=16)
    assert isinstance(lstm, LSTMModel) and lstm.window == 3
    assert lstm(torch.zeros(2, 3, 6)).shape == (2, 1)
    assert build("lstm", 5).hidden_size == 1000
    assert build("proposed", 5).negative_slope == 0.01
    with pytest.raises(ValueError, match="unknown arch"):
        build("cnn", 5)
    with pytest.raises(ValueError, match="unknown option"):
        build("proposed", 5, dropout=0.1)


def test_leaky_relu_between_layers_only() -> None:
    torch.manual_seed(0)
    m = build("proposed", 5, negative_slope=0.2)
    x = torch.randn(50, 5)
    w = [(layer.weight.detach(), layer.bias.detach()) for layer in m.layers]
    h = x
    for i, (W, b) in enumerate(w):
        h = h @ W.T + b
        if i < len(w) - 1:
            h = torch.where(h >= 0, h, 0.2 * h)
    torch.testing.assert_close(m(x), h)
    out = m(x)
    assert (out < 0).any() and (out > 0).any()  # no activation squashes the output


def test_round_trip(tmp_path: Path) -> None:
    torch.manual_seed(1)
    for arch in ("linear", "one_layer", "proposed", "deep"):
        m = build(arch, 5)
        path = save(m, tmp_path / f"{arch}.safetensors", arch)
        tensors, meta = load_model_file(path)
        assert meta["format"] == "isotrack-model" and meta["version"] == 2
        assert (meta["target"], meta["feature_set"], meta["units"]) == ("phi_zb", "paper", "m")
        assert meta["arch"] == arch and meta["layers"] == layer_sizes(arch, 5)
        assert meta["features"] == FEATS and meta["training"] == {"note": "test"}
        assert meta["offset_c"] == 0.0 and meta["target_std"] == 0.001
        assert meta["activation"] == ("none" if arch == "linear" else "leaky_relu")
        for k, v in model_tensors(m).items():
            np.testing.assert_array_equal(tensors[k], v)
        m2, _ = model_from_file(path)
        x = np.random.default_rng(0).normal(size=(20, 5)).astype(np.float32)
        z = (x - np.asarray(meta["feature_mean"], np.float32)) / 2.0
        with torch.no_grad():
            ref = m(torch.from_numpy(z)).numpy()[:, 0] * 0.001 - 0.004
            np.testing.assert_array_equal(
                m2(torch.from_numpy(z)).numpy()[:, 0] * 0.001 - 0.004, ref
            )
        np.testing.assert_allclose(predict_numpy(path, x), ref, rtol=1e-5, atol=1e-9)
    lstm = build("lstm", 5, hidden_size=8)
    path = save(lstm, tmp_path / "lstm.safetensors", "lstm")
    tensors, meta = load_model_file(path)
    assert meta["hidden_size"] == 8 and meta["window"] == 3 and meta["layers"] == [6, 8, 1]
    assert set(tensors) == {
        "lstm.weight_ih_l0",
        "lstm.weight_hh_l0",
        "lstm.bias_ih_l0",
        "lstm.bias_hh_l0",
        "head.weight",
        "head.bias",
    }
    m2, _ = model_from_file(path)
    x = torch.randn(4, 3, 6)
    with torch.no_grad():
        torch.testing.assert_close(m2(x), lstm(x))


def test_set_offset(tmp_path: Path) -> None:
    path = save(build("one_layer", 5), tmp_path / "m.safetensors", "one_layer")
    before, meta0 = load_model_file(path)
    set_offset(path, -0.0025)
    after, meta = load_model_file(path)
    assert meta["offset_c"] == -0.0025
    assert {k: v for k, v in meta.items() if k != "offset_c"} == {
        k: v for k, v in meta0.items() if k != "offset_c"
    }
    for k in before:
        np.testing.assert_array_equal(before[k], after[k])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.safetensors"]


def _rewrite_meta(path: Path, **changes: str) -> None:
    raw = path.read_bytes()
    (n,) = struct.unpack("<Q", raw[:8])
    header = json.loads(raw[8 : 8 + n])
    header["__metadata__"].update(changes)
    new = json.dumps(header).encode()
    new += b" " * ((8 - len(new) % 8) % 8)
    path.write_bytes(struct.pack("<Q", len(new)) + new + raw[8 + n :])


def test_bad_files(tmp_path: Path) -> None:
    good = save(build("proposed", 5), tmp_path / "good.safetensors", "proposed")
    raw = good.read_bytes()
    with pytest.raises(FileNotFoundError):
        load_model_file(tmp_path / "missing.safetensors")
    bad = tmp_path / "bad.safetensors"
    bad.write_bytes(raw[: len(raw) // 2])
    with pytest.raises(ValueError, match="truncated"):
        load_model_file(bad)
    bad.write_bytes(raw[:5])
    with pytest.raises(ValueError, match="truncated"):
        load_model_file(bad)
    bad.write_bytes(b"\x10\x00\x00\x00\x00\x00\x00\x00this is not json")
    with pytest.raises(ValueError, match="corrupt"):
        load_model_file(bad)
    bad.write_bytes(raw)
    _rewrite_meta(bad, version="7")
    with pytest.raises(
        ValueError,
        match=r"model file version 7 is newer than this isotrack "
        r"supports \(2\)",
    ):
        load_model_file(bad)
    bad.write_bytes(raw)
    _rewrite_meta(bad, format="something-else")
    with pytest.raises(ValueError, match="format tag"):
        load_model_file(bad)
    bad.write_bytes(raw)
    _rewrite_meta(bad, features=json.dumps(["x", "y", "p", "rho", "speed"]))
    with pytest.raises(ValueError, match=r"unknown feature name.*speed"):
        load_model_file(bad)
    bad.write_bytes(raw)
    _rewrite_meta(bad, features=json.dumps(["x", "y", "p", "rho"]))
    with pytest.raises(ValueError, match="4 features"):
        load_model_file(bad)
    bad.write_bytes(raw)
    _rewrite_meta(bad, layers=json.dumps([5, 64, 16, 1]))
    with pytest.raises(ValueError, match="shape"):
        load_model_file(bad)


def test_save_rejects_inconsistent(tmp_path: Path) -> None:
    m = build("proposed", 5)
    tensors = model_tensors(m)
    base = {
        "layers": [5, 64, 32, 1],
        "activation": "leaky_relu",
        "negative_slope": 0.01,
        "features": FEATS,
        "feature_mean": np.zeros(5),
        "feature_std": np.ones(5),
        "target_mean": 0.0,
        "target_std": 1.0,
        "offset_c": 0.0,
        "training": {},
    }
    p = tmp_path / "m.safetensors"
    with pytest.raises(ValueError, match=r"missing tensor.*layers\.2\.bias"):
        save_model(
            p, "proposed", {k: v for k, v in tensors.items() if k != "layers.2.bias"}, **base
        )
    with pytest.raises(ValueError, match="shape"):
        save_model(p, "proposed", tensors, **{**base, "layers": [5, 64, 33, 1]})
    with pytest.raises(ValueError, match="unknown feature"):
        save_model(p, "proposed", tensors, **{**base, "features": ["x", "y", "p", "rho", "v"]})
    with pytest.raises(ValueError, match="feature_std"):
        save_model(p, "proposed", tensors, **{**base, "feature_std": np.ones(4)})
    with pytest.raises(ValueError, match="hidden_size and window"):
        lstm = build("lstm", 5, hidden_size=4)
        save_model(p, "lstm", model_tensors(lstm), **{**base, "layers": [6, 4, 1]})
    assert not p.exists()
    assert modelfile.FEATURE_NAMES == ("x", "y", "p", "rho", "N")


def test_proposed_file_size_below_30kb(tmp_path: Path) -> None:
    """The paper's claim (< 30 kB) with a realistic training summary in the metadata."""
    from isotrack.train import train

    data = tmp_path / "ds.h5"
    rng = np.random.default_rng(0)
    X = rng.normal(size=(400, 5)).astype(np.float32)
    with h5py.File(data, "w") as fh:
        fh["features"] = X
        fh["target"] = (0.001 * X[:, 3]).astype(np.float32)
        fh["scene_index"] = np.zeros(400, np.int16)
        fh["frame"] = np.repeat(np.arange(40, dtype=np.int32), 10)
        fh["particle"] = np.tile(np.arange(10, dtype=np.int32), 40)
        fh["split"] = (np.arange(400) >= 280).astype(np.uint8)
        fh.attrs["feature_names"] = json.dumps(FEATS)
        fh.attrs["scenes"] = json.dumps(["tiny"])
        fh.attrs["split"] = "blocks"
    s = train(
        "proposed",
        data,
        tmp_path / "p.safetensors",
        epochs=1,
        batch_size=64,
        patience=5,
        progress=False,
        device="cpu",
    )
    size = (tmp_path / "p.safetensors").stat().st_size
    assert size == s["model_bytes"]
    assert size < 30_000, size
    assert size > 2497 * 4  # all weights are really in there
