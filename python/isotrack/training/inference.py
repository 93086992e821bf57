"""PyTorch inference for the study: φ̂ from raw features (MLPs) and the LSTM's autoregressive
rollout (the product's inference is native: :func:`isotrack.load_model`)."""

from __future__ import annotations

import os

import numpy as np
import torch

from ..models import model_from_file
from .loop import resolve_device


def predict_torch(
    model_path: str | os.PathLike[str],
    X: np.ndarray,
    device: str = "cpu",
    batch_size: int = 65536,
) -> np.ndarray:
    """Predict phi (metres, ``(n,)`` float32, without ``offset_c``) from raw features.

    ``X`` is ``(n, k)`` in the model's feature order (its ``features`` metadata). MLP archs
    only; for ``lstm`` use :func:`lstm_rollout`.
    """
    model, meta = model_from_file(model_path)
    if meta["arch"] == "lstm":
        raise ValueError("predict_torch handles MLP archs; use lstm_rollout for lstm")
    X = np.asarray(X, dtype=np.float32)
    k = len(meta["features"])
    if X.ndim != 2 or X.shape[1] != k:
        raise ValueError(f"expected (n, {k}) features {meta['features']}, got shape {X.shape}")
    dev = resolve_device(device)
    model.to(dev)
    mean = torch.tensor(meta["feature_mean"], dtype=torch.float32, device=dev)
    std = torch.tensor(meta["feature_std"], dtype=torch.float32, device=dev)
    out = np.empty(X.shape[0], np.float32)
    with torch.no_grad():
        for s in range(0, X.shape[0], batch_size):
            z = (torch.from_numpy(X[s : s + batch_size]).to(dev) - mean) / std
            y = model(z).squeeze(-1) * meta["target_std"] + meta["target_mean"]
            out[s : s + batch_size] = y.cpu().numpy()
    return out


def lstm_rollout(
    model_path: str | os.PathLike[str],
    frames_features: np.ndarray,
    phi_true: np.ndarray,
    warmup: int = 3,
    device: str = "cpu",
    batch_size: int = 65536,
) -> np.ndarray:
    """Autoregressive LSTM inference over a run: ``(F, N)`` float32 phi in metres.

    ``frames_features`` ``(F, N, k)`` raw features in the model's order; ``phi_true``
    ``(F, N)``. Only ``phi_true[:warmup]`` is read (the CFDNet-style warm-up computed by
    the classical method); from frame ``warmup`` on, the model's own predictions feed the
    next windows. ``warmup`` must be at least the model's window. Frames ``< warmup`` of
    the result equal the ground truth.
    """
    model, meta = model_from_file(model_path)
    if meta["arch"] != "lstm":
        raise ValueError(f"lstm_rollout needs an lstm model file, got arch {meta['arch']!r}")
    w = int(meta["window"])
    if warmup < w:
        raise ValueError(f"warmup ({warmup}) must be >= the model's window ({w})")
    feats = np.asarray(frames_features, dtype=np.float32)
    k = len(meta["features"])
    if feats.ndim != 3 or feats.shape[2] != k:
        raise ValueError(f"frames_features must be (F, N, {k}), got {feats.shape}")
    F, N = feats.shape[:2]
    phi_true = np.asarray(phi_true)
    if phi_true.shape != (F, N):
        raise ValueError(f"phi_true must be ({F}, {N}), got {phi_true.shape}")
    dev = resolve_device(device)
    model.to(dev)
    fm = np.asarray(meta["feature_mean"], np.float32)
    fs = np.asarray(meta["feature_std"], np.float32)
    tm, ts = np.float32(meta["target_mean"]), np.float32(meta["target_std"])
    zf = (feats - fm) / fs  # (F, N, k)
    pred = np.zeros((F, N), np.float32)
    nw = min(warmup, F)
    pred[:nw] = phi_true[:nw]
    zphi = (pred - tm) / ts
    with torch.no_grad():
        for t in range(warmup, F):
            seq = np.empty((N, w, k + 1), np.float32)
            for j in range(w):
                seq[:, j, :k] = zf[t - w + 1 + j]
                seq[:, j, k] = zphi[t - w + j]
            out = np.empty(N, np.float32)
            for s in range(0, N, batch_size):
                x = torch.from_numpy(seq[s : s + batch_size]).to(dev)
                out[s : s + batch_size] = model(x).squeeze(-1).cpu().numpy()
            zphi[t] = out
            pred[t] = out * ts + tm
    return pred
