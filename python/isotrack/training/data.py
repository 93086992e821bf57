"""Data preparation: a dataset's training and validation rows, subsampled and standardised.

Means and standard deviations come from the training split (float64) and are stored in the
model file; a constant column gets std 1 so it standardises to 0 rather than NaN.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..dataset import load_split, lstm_sequences


@dataclass
class Stats:
    """Standardisation of the features (per column) and of the target (metres)."""

    feature_mean: np.ndarray
    feature_std: np.ndarray
    target_mean: float
    target_std: float


@dataclass
class Prepared:
    """Standardised rows: ``Zt``/``Zv`` features ((n, k), or (n, window, k+1) for the LSTM),
    ``zt``/``zv`` targets (n,), all float32; ``stats`` to undo it."""

    Zt: np.ndarray
    zt: np.ndarray
    Zv: np.ndarray
    zv: np.ndarray
    stats: Stats


def fit_stats(X: np.ndarray, y: np.ndarray) -> Stats:
    """Means and standard deviations (float64); a constant column gets std 1."""
    mean = X.astype(np.float64).mean(axis=0)
    std = X.astype(np.float64).std(axis=0)
    std = np.where(std > 1e-12 * np.maximum(1.0, np.abs(mean)), std, 1.0)
    t_mean = float(y.astype(np.float64).mean())
    t_std = float(y.astype(np.float64).std())
    if not t_std > 1e-12 * max(1.0, abs(t_mean)):
        t_std = 1.0
    return Stats(mean, std, t_mean, t_std)


def subsample(X: np.ndarray, y: np.ndarray, limit: int | None, rng: np.random.Generator
              ) -> tuple[np.ndarray, np.ndarray]:
    """At most ``limit`` rows, drawn without replacement and kept in their order."""
    if limit is None or X.shape[0] <= limit:
        return X, y
    idx = np.sort(rng.choice(X.shape[0], size=limit, replace=False))
    return X[idx], y[idx]


def standardise(arch: str, X: np.ndarray, y: np.ndarray, s: Stats) -> tuple[np.ndarray, np.ndarray]:
    """Standardised copies; the LSTM's last input channel is the previous target."""
    mean, std = s.feature_mean.astype(np.float32), s.feature_std.astype(np.float32)
    if arch == "lstm":
        k = mean.size
        Z = np.empty_like(X, dtype=np.float32)
        Z[..., :k] = (X[..., :k] - mean) / std
        Z[..., k] = (X[..., k] - np.float32(s.target_mean)) / np.float32(s.target_std)
    else:
        Z = ((X - mean) / std).astype(np.float32)
    return Z, ((y - np.float32(s.target_mean)) / np.float32(s.target_std)).astype(np.float32)


def prepare(arch: str, data_path: Path, features: list[str], window: int, max_samples: int | None,
            seed: int) -> Prepared:
    """Load the split (LSTM: windows of consecutive frames), cap the training rows at
    ``max_samples`` (validation in proportion, same seeded draw) and standardise."""
    if arch == "lstm":
        Xt, yt, Xv, yv = lstm_sequences(data_path, features, window=window)
    else:
        Xt, yt, Xv, yv = load_split(data_path, features)
    if Xt.shape[0] == 0:
        raise ValueError(f"dataset {data_path} has no training rows")
    rng = np.random.default_rng(seed)
    n_train_all, n_val_all = Xt.shape[0], Xv.shape[0]
    Xt, yt = subsample(Xt, yt, max_samples, rng)
    if max_samples is not None and n_train_all > max_samples:
        Xv, yv = subsample(Xv, yv, math.ceil(max_samples * n_val_all / n_train_all), rng)
    k = len(features)
    stats = fit_stats(Xt[:, -1, :k] if arch == "lstm" else Xt, yt)
    Zt, zt = standardise(arch, Xt, yt, stats)
    Zv, zv = standardise(arch, Xv, yv, stats)
    return Prepared(Zt, zt, Zv, zv, stats)
