"""Trivial baselines that every evaluation shows beside the trained models.

- `constant`: one value for every particle. It is a real model file (a `linear` net with
  zero weights whose output is the value), so it goes wherever a trained model goes: the
  native runtime, `track`, `evaluate`, `reproduce`, the viewer's model picker, the C ABI.
- `exact`: the true per-particle target (what a perfect model would predict), pushed
  through the same reconstruction and contouring.

If a metric cannot tell a trained model from `constant`, it measures the pipeline, not the
learning; if `exact` is no better than `constant`, the target cannot carry the surface.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from . import FEATURES, Model, _core
from .atomic import atomic_write_bytes
from .modelfile import model_bytes

#: The names the baseline rows carry in every table.
CONSTANT, EXACT = "constant", "exact"


class ConstantModel(Model):
    """A model that predicts `value` (metres) for every particle; see `constant_model`."""

    def __init__(self, data: bytes, value: float, name: str = CONSTANT):
        super().__init__(_core.Model.from_bytes(data), None)
        self._bytes = data
        self.value = value
        self.name = name

    def save(self, path: str | Path) -> Path:
        """Write the model file (readable by `load_model`, the viewer and the C ABI)."""
        return atomic_write_bytes(path, self._bytes)

    def __repr__(self) -> str:
        return f"ConstantModel(value={self.value!r}, offset_c={self.offset_c!r}, features={self.features})"


def constant_model(value: float, offset_c: float = 0.0, like: Model | None = None) -> ConstantModel:
    """A model that predicts one constant `value` for every particle, in the output units of
    `like` (metres for the paper's φ_i, units of d for the surface distance), with `like`'s
    feature list and target (default: the paper's five features and φ_i) and calibration
    offset `offset_c` (metres)."""
    v, c = float(value), float(offset_c)
    if not np.isfinite(v):
        raise ValueError(f"value must be finite, got {value!r}")
    if not np.isfinite(c):
        raise ValueError(f"offset_c must be finite, got {offset_c!r}")
    if like is not None and not isinstance(like, Model):
        raise TypeError(f"like must be an isotrack.Model, got {type(like).__name__}")
    features = list(like.features) if like is not None else list(FEATURES)
    k = len(features)
    data = model_bytes(
        "linear",
        {"layers.0.weight": np.zeros((1, k), np.float32), "layers.0.bias": np.zeros(1, np.float32)},
        layers=[k, 1], activation="none", negative_slope=0.0, features=features,
        feature_mean=np.zeros(k), feature_std=np.ones(k), target_mean=v, target_std=1.0,
        offset_c=c, training={"baseline": CONSTANT, "value": v},
        target=like.target if like is not None else "phi_zb",
        feature_set=like.feature_set if like is not None else "paper",
        units="d" if like is not None and like.target == "surface_distance" else "m",
        where="constant_model",
    )
    return ConstantModel(data, v)
