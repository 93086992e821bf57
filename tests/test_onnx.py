"""Tests of isotrack.onnx_export against PyTorch and the numpy reference."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
import pytest
import torch
from isotrack.modelfile import predict_numpy, save_model
from isotrack.models import build, model_tensors
from isotrack.onnx_export import export_onnx
from isotrack.train import predict_torch

FEATS = ["x", "y", "p", "rho", "N"]
MEAN = np.array([0.5, 0.25, 1e4, 900.0, 12.0])
STD = np.array([0.3, 0.15, 5e3, 150.0, 5.0])


def model_file(tmp_path: Path, arch: str, features: list[str] = FEATS, seed: int = 0) -> Path:
    torch.manual_seed(seed)
    m = build(arch, len(features), negative_slope=0.05)
    with torch.no_grad():  # make the weights larger than the init so LeakyReLU matters
        for p in m.parameters():
            p.mul_(1.5)
    idx = [FEATS.index(f) for f in features]
    return save_model(
        tmp_path / f"{arch}.safetensors",
        arch,
        model_tensors(m),
        layers=list(m.sizes),
        activation="none" if arch == "linear" else "leaky_relu",
        negative_slope=0.05,
        features=features,
        feature_mean=MEAN[idx],
        feature_std=STD[idx],
        target_mean=-0.004,
        target_std=0.0012,
        offset_c=-0.0025,
        training={},
    )


def raw_features(n: int, features: list[str] = FEATS) -> np.ndarray:
    rng = np.random.default_rng(1)
    idx = [FEATS.index(f) for f in features]
    return (MEAN[idx] + STD[idx] * rng.normal(size=(n, len(idx)))).astype(np.float32)


@pytest.mark.parametrize("arch", ["linear", "one_layer", "proposed", "deep"])
def test_onnx_matches_torch(tmp_path: Path, arch: str) -> None:
    src = model_file(tmp_path, arch)
    out = export_onnx(src, tmp_path / f"{arch}.onnx")
    model = onnx.load(out)
    onnx.checker.check_model(model, full_check=True)
    assert [i.name for i in model.graph.input] == ["features"]
    assert [o.name for o in model.graph.output] == ["phi"]
    assert model.opset_import[0].version == 15
    props = {p.key: p.value for p in model.metadata_props}
    assert float(props["offset_c"]) == -0.0025 and props["arch"] == arch
    ops = [n.op_type for n in model.graph.node]
    n_layers = {"linear": 1, "one_layer": 2, "proposed": 3, "deep": 4}[arch]
    assert ops.count("Gemm") == n_layers and ops.count("LeakyRelu") == n_layers - 1
    X = raw_features(1000)
    sess = ort.InferenceSession(str(out), providers=["CPUExecutionProvider"])
    got = sess.run(["phi"], {"features": X})[0]
    assert got.shape == (1000, 1) and got.dtype == np.float32
    ref = predict_torch(src, X)
    assert np.ptp(ref) > 1e-4  # a non-trivial function of the inputs
    np.testing.assert_allclose(got[:, 0], ref, rtol=0, atol=1e-5)
    # and in standardised units (phi is ~1e-3 m, so the line above alone is weak)
    np.testing.assert_allclose(got[:, 0] / 0.0012, ref / 0.0012, rtol=0, atol=1e-5)
    np.testing.assert_allclose(predict_numpy(src, X), ref, rtol=0, atol=1e-5 * 0.0012)
    # batch dimension is dynamic
    assert sess.run(["phi"], {"features": X[:1]})[0].shape == (1, 1)


def test_onnx_feature_subset(tmp_path: Path) -> None:
    feats = ["x", "p", "rho", "N"]
    src = model_file(tmp_path, "proposed", feats)
    out = export_onnx(src, tmp_path / "sub.onnx", opset=17)
    sess = ort.InferenceSession(str(out), providers=["CPUExecutionProvider"])
    assert sess.get_inputs()[0].shape == ["batch", 4]
    X = raw_features(50, feats)
    np.testing.assert_allclose(
        sess.run(["phi"], {"features": X})[0][:, 0],
        predict_torch(src, X),
        rtol=0,
        atol=1e-5 * 0.0012,
    )


def test_onnx_rejects_lstm(tmp_path: Path) -> None:
    m = build("lstm", 5, hidden_size=4)
    src = save_model(
        tmp_path / "lstm.safetensors",
        "lstm",
        model_tensors(m),
        layers=[6, 4, 1],
        activation="none",
        negative_slope=0.01,
        features=FEATS,
        feature_mean=MEAN,
        feature_std=STD,
        target_mean=0.0,
        target_std=1.0,
        offset_c=0.0,
        training={},
        hidden_size=4,
        window=3,
    )
    with pytest.raises(ValueError, match="not lstm"):
        export_onnx(src, tmp_path / "lstm.onnx")
    assert not (tmp_path / "lstm.onnx").exists()
