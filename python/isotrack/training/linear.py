"""The closed-form fit of ``linear``: least squares on standardised rows, like the paper's
LazyPredict linear regression (no epochs, no learning rate)."""

from __future__ import annotations

import numpy as np


def fit_linear(Xt: np.ndarray, yt: np.ndarray, Xv: np.ndarray, yv: np.ndarray
               ) -> tuple[dict[str, np.ndarray], float, float]:
    """The model tensors (``layers.0.weight`` (1, k), ``layers.0.bias`` (1,)) and the
    training and validation MSE (standardised; NaN for an empty split)."""
    A = np.column_stack([Xt.astype(np.float64), np.ones(Xt.shape[0])])
    coef, *_ = np.linalg.lstsq(A, yt.astype(np.float64), rcond=None)
    w = coef[:-1].astype(np.float32)[None, :]
    b = np.array([coef[-1]], dtype=np.float32)

    def mse(X: np.ndarray, y: np.ndarray) -> float:
        if X.shape[0] == 0:
            return float("nan")
        r = X.astype(np.float64) @ w[0].astype(np.float64) + float(b[0]) - y
        return float(np.mean(r * r))

    return {"layers.0.weight": w, "layers.0.bias": b}, mse(Xt, yt), mse(Xv, yv)
