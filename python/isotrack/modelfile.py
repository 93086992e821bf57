"""The isotrack model file: safetensors tensors plus JSON metadata.

This module needs only numpy and ``safetensors`` (no PyTorch), so the runtime, the ONNX
exporter and the Rust reader share one format.

Layout
------
Tensors (all float32, little-endian):

* MLP archs (``linear``, ``one_layer``, ``proposed``, ``deep``): ``layers.{k}.weight`` with
  shape ``(layers[k+1], layers[k])`` and ``layers.{k}.bias`` with shape ``(layers[k+1],)``
  for ``k = 0 .. L-1``. LeakyReLU (``negative_slope``) sits between layers, never after the
  last one; ``linear`` is the single layer ``n_features -> 1`` with activation ``"none"``.
* ``lstm``: the PyTorch ``nn.LSTM`` state dict prefixed ``lstm.`` (``lstm.weight_ih_l0``
  ``(4H, n_features + 1)``, ``lstm.weight_hh_l0`` ``(4H, H)``, ``lstm.bias_ih_l0`` ``(4H,)``,
  ``lstm.bias_hh_l0`` ``(4H,)``) plus ``head.weight`` ``(1, H)`` and ``head.bias`` ``(1,)``;
  ``layers`` is ``[n_features + 1, H, 1]``.

Metadata (every value a string; lists and dicts are JSON): ``format="isotrack-model"``,
``version="1"``, ``arch``, ``layers``, ``activation`` (``"leaky_relu"`` or ``"none"``),
``negative_slope``, ``features`` (ordered names from ``x, y, p, rho, N``), ``feature_mean``,
``feature_std``, ``target_mean``, ``target_std``, ``offset_c`` (in the target's ``units``: metres,
or d for the surface distance), ``training``
(JSON summary), ``target`` (``phi_zb``: φ_i in metres, the paper's; ``surface_distance``:
``s_i / d``), ``feature_set`` (``paper`` or ``invariant``), ``units`` (``m`` or ``d``; these
three since version 2, a version-1 file is ``phi_zb``/``paper``/``m``) and, for ``lstm``,
``hidden_size`` and ``window``.

The schema is checked in one place, the Rust core's ``ModelFile::parse``
(``crates/isotrack-core/src/model.rs``), which this module calls (:func:`check_bytes`) on
every file it reads and every file it writes; native inference and the C ABI use it too, so
every reader accepts and refuses the same files (``tests/model_corpus/``, tested from Python
and from Rust).

Inference contract (what Rust, ONNX and :func:`predict_numpy` compute)::

    z    = (features - feature_mean) / feature_std          # (n, k)
    z    = net(z)                                            # (n, 1), standardised phi
    phi  = z * target_std + target_mean                      # (n,), metres
    # offset_c is NOT added here: the reconstruction uses phi + offset_c.

For the LSTM the input at each of the ``window`` steps is the standardised features of
that frame followed by the previous frame's phi standardised with the target statistics.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from .atomic import atomic_write_bytes

FORMAT_TAG = "isotrack-model"
FORMAT_VERSION = 2
FEATURE_NAMES = ("x", "y", "p", "rho", "N")

__all__ = [
    "FEATURE_NAMES",
    "FORMAT_TAG",
    "FORMAT_VERSION",
    "check_bytes",
    "load_model_file",
    "model_bytes",
    "predict_numpy",
    "save_model",
    "set_offset",
]


def json_safe(value: Any) -> Any:
    """``value`` with NaN/inf floats replaced by ``None`` (strict JSON for the Rust reader)."""
    if isinstance(value, Mapping):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    if isinstance(value, (float, np.floating)):
        return float(value) if np.isfinite(value) else None
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.ndarray):
        return json_safe(value.tolist())
    return value


def save_model(path: str | os.PathLike[str], arch: str, tensors: Mapping[str, np.ndarray],
               **meta: Any) -> Path:
    """Write a model file atomically and return its path (arguments as :func:`model_bytes`)."""
    path = Path(path)
    atomic_write_bytes(path, model_bytes(arch, tensors, where=f"save_model({path})", **meta))
    return path


def model_bytes(
    arch: str,
    tensors: Mapping[str, np.ndarray],
    *,
    layers: list[int],
    activation: str,
    negative_slope: float,
    features: list[str],
    feature_mean: Any,
    feature_std: Any,
    target_mean: float,
    target_std: float,
    offset_c: float,
    training: Mapping[str, Any],
    hidden_size: int | None = None,
    window: int | None = None,
    target: str = "phi_zb",
    feature_set: str = "paper",
    units: str = "m",
    where: str = "model_bytes",
) -> bytes:
    """The bytes of a model file (safetensors with the metadata above).

    ``tensors`` maps names to float arrays (cast to contiguous float32); ``feature_mean`` and
    ``feature_std`` have one value per feature (feature units); ``target_mean``,
    ``target_std`` and ``offset_c`` are in the target's units (metres; d for ``surface_distance``). ``hidden_size`` and ``window`` are
    required for ``arch="lstm"``. Raises ``ValueError`` when the pieces do not fit together.
    """
    arrays = {k: np.ascontiguousarray(np.asarray(v, dtype=np.float32)) for k, v in tensors.items()}
    meta: dict[str, Any] = {
        "format": FORMAT_TAG,
        "version": FORMAT_VERSION,
        "arch": arch,
        "layers": [int(v) for v in layers],
        "activation": activation,
        "negative_slope": float(negative_slope),
        "features": list(features),
        "feature_mean": [float(v) for v in np.asarray(feature_mean, dtype=np.float64).ravel()],
        "feature_std": [float(v) for v in np.asarray(feature_std, dtype=np.float64).ravel()],
        "target_mean": float(target_mean),
        "target_std": float(target_std),
        "offset_c": float(offset_c),
        "target": str(target),
        "feature_set": str(feature_set),
        "units": str(units),
        "training": json_safe(dict(training)),
    }
    if arch == "lstm":
        if hidden_size is None or window is None:
            raise ValueError("save_model: arch 'lstm' needs hidden_size and window")
        meta["hidden_size"] = int(hidden_size)
        meta["window"] = int(window)
    strings = {
        k: (v if isinstance(v, str) else json.dumps(v, allow_nan=False)) for k, v in meta.items()
    }
    from safetensors.numpy import save

    raw = save(arrays, metadata=strings)
    check_bytes(raw, where)
    return raw


_JSON_KEYS = ("layers", "features", "feature_mean", "feature_std", "training")
_FLOAT_KEYS = ("negative_slope", "target_mean", "target_std", "offset_c")
_INT_KEYS = ("hidden_size", "window")
def check_bytes(raw: bytes, where: str) -> dict[str, Any]:
    """Validate a model file's bytes with the one schema (the Rust core's
    ``ModelFile::parse``, shared with native inference and the C ABI) and return its metadata
    decoded: lists, floats and ints from their JSON strings, ``version`` an int."""
    from . import _core

    try:
        raw_meta = _core.parse_model_file(raw)
    except ValueError as exc:
        raise ValueError(f"{where}: {str(exc).removeprefix('model: ')}") from None
    meta: dict[str, Any] = dict(raw_meta)
    meta["version"] = int(meta["version"])
    for key in _JSON_KEYS:
        if key in meta:
            meta[key] = json.loads(meta[key])
    for key in _FLOAT_KEYS:
        meta[key] = float(meta[key])
    for key in _INT_KEYS:
        if key in meta:
            meta[key] = int(meta[key])
    meta.setdefault("training", {})
    return meta


def load_model_file(path: str | os.PathLike[str]) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """Read and validate a model file.

    Returns ``(tensors, metadata)``: float32 arrays by name and the parsed metadata (lists,
    floats and ints decoded from their JSON strings; ``version`` an int).
    Raises ``FileNotFoundError`` for a missing file and ``ValueError`` naming the problem
    for truncated or corrupt files, a wrong format tag, a version newer than this code,
    missing tensors, shapes that do not match ``layers`` or bad feature names.
    """
    path = Path(path)
    where = f"model file {path}"
    if not path.exists():
        raise FileNotFoundError(f"{where} does not exist")
    raw = path.read_bytes()
    meta = check_bytes(raw, where)
    from safetensors.numpy import load

    return load(raw), meta


def set_offset(path: str | os.PathLike[str], c: float) -> None:
    """Rewrite ``path`` with ``offset_c = c`` (in the target's units), atomically; everything else kept."""
    tensors, meta = load_model_file(path)
    save_model(
        path,
        meta["arch"],
        tensors,
        layers=meta["layers"],
        activation=meta["activation"],
        negative_slope=meta["negative_slope"],
        features=meta["features"],
        feature_mean=meta["feature_mean"],
        feature_std=meta["feature_std"],
        target_mean=meta["target_mean"],
        target_std=meta["target_std"],
        offset_c=float(c),
        training=meta.get("training", {}),
        hidden_size=meta.get("hidden_size"),
        window=meta.get("window"),
        target=meta.get("target", "phi_zb"),
        feature_set=meta.get("feature_set", "paper"),
        units=meta.get("units", "m"),
    )


def predict_numpy(
    model: str | os.PathLike[str] | tuple[dict[str, np.ndarray], dict[str, Any]],
    X: np.ndarray,
) -> np.ndarray:
    """Reference float32 MLP inference without PyTorch.

    ``model`` is a path or the ``(tensors, metadata)`` pair of :func:`load_model_file`;
    ``X`` is ``(n, k)`` raw features in the model's feature order. Returns ``(n,)`` float32
    predicted phi in metres, without ``offset_c``. MLP archs only.
    """
    tensors, meta = model if isinstance(model, tuple) else load_model_file(model)
    if meta["arch"] == "lstm":
        raise ValueError("predict_numpy handles MLP archs only; use train.lstm_rollout for lstm")
    X = np.asarray(X, dtype=np.float32)
    k = len(meta["features"])
    if X.ndim != 2 or X.shape[1] != k:
        raise ValueError(
            f"expected features of shape (n, {k}) for {meta['features']}, got {X.shape}"
        )
    z = (X - np.asarray(meta["feature_mean"], np.float32)) / np.asarray(
        meta["feature_std"], np.float32
    )
    n_layers = len(meta["layers"]) - 1
    slope = np.float32(meta["negative_slope"])
    for i in range(n_layers):
        z = z @ tensors[f"layers.{i}.weight"].T + tensors[f"layers.{i}.bias"]
        if i < n_layers - 1 and meta["activation"] == "leaky_relu":
            z = np.where(z >= 0, z, z * slope)
    out = z[:, 0] * np.float32(meta["target_std"]) + np.float32(meta["target_mean"])
    return out.astype(np.float32)
