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
``feature_std``, ``target_mean``, ``target_std`` (metres), ``offset_c`` (metres), ``training``
(JSON summary) and, for ``lstm``, ``hidden_size`` and ``window``.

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
import struct
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from .atomic import atomic_write_bytes

FORMAT_TAG = "isotrack-model"
FORMAT_VERSION = 1
FEATURE_NAMES = ("x", "y", "p", "rho", "N")
MLP_ARCHS = ("linear", "one_layer", "proposed", "deep")
ALL_ARCHS = (*MLP_ARCHS, "lstm")
ACTIVATIONS = ("leaky_relu", "none")
LSTM_TENSORS = ("lstm.weight_ih_l0", "lstm.weight_hh_l0", "lstm.bias_ih_l0", "lstm.bias_hh_l0")

__all__ = [
    "FEATURE_NAMES",
    "FORMAT_TAG",
    "FORMAT_VERSION",
    "expected_shapes",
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


def expected_shapes(
    arch: str, layers: list[int], hidden_size: int | None = None
) -> dict[str, tuple[int, ...]]:
    """Tensor name -> shape required by ``arch`` with layer sizes ``layers``."""
    if arch == "lstm":
        if len(layers) != 3 or layers[2] != 1:
            raise ValueError(f"lstm model needs layers [n_in, hidden, 1], got {layers}")
        n_in, hid = int(layers[0]), int(layers[1])
        if hidden_size is not None and int(hidden_size) != hid:
            raise ValueError(f"hidden_size {hidden_size} does not match layers {layers}")
        return {
            "lstm.weight_ih_l0": (4 * hid, n_in),
            "lstm.weight_hh_l0": (4 * hid, hid),
            "lstm.bias_ih_l0": (4 * hid,),
            "lstm.bias_hh_l0": (4 * hid,),
            "head.weight": (1, hid),
            "head.bias": (1,),
        }
    if len(layers) < 2:
        raise ValueError(f"layers must list at least input and output sizes, got {layers}")
    shapes: dict[str, tuple[int, ...]] = {}
    for k in range(len(layers) - 1):
        shapes[f"layers.{k}.weight"] = (int(layers[k + 1]), int(layers[k]))
        shapes[f"layers.{k}.bias"] = (int(layers[k + 1]),)
    return shapes


def _check_features(features: list[str], n_expected: int, where: str) -> None:
    unknown = [f for f in features if f not in FEATURE_NAMES]
    if unknown:
        raise ValueError(
            f"{where}: unknown feature name(s) {unknown}; allowed: {list(FEATURE_NAMES)}"
        )
    if len(set(features)) != len(features):
        raise ValueError(f"{where}: duplicate feature names in {features}")
    if len(features) != n_expected:
        raise ValueError(
            f"{where}: {len(features)} features {features} but the network takes "
            f"{n_expected} inputs"
        )


def _validate(tensors: Mapping[str, np.ndarray], meta: dict[str, Any], where: str) -> None:
    """Check metadata and tensors for consistency; raise ``ValueError`` naming the problem."""
    arch = meta["arch"]
    if arch not in ALL_ARCHS:
        raise ValueError(f"{where}: unknown arch {arch!r}; expected one of {list(ALL_ARCHS)}")
    if meta["activation"] not in ACTIVATIONS:
        raise ValueError(
            f"{where}: unknown activation {meta['activation']!r}; expected {list(ACTIVATIONS)}"
        )
    layers = [int(v) for v in meta["layers"]]
    shapes = expected_shapes(arch, layers, meta.get("hidden_size"))
    missing = [name for name in shapes if name not in tensors]
    if missing:
        raise ValueError(f"{where}: missing tensor(s) {missing} for arch {arch!r}")
    extra = sorted(set(tensors) - set(shapes))
    if extra:
        raise ValueError(f"{where}: unexpected tensor(s) {extra} for arch {arch!r}")
    for name, shape in shapes.items():
        got = tuple(np.shape(tensors[name]))
        if got != shape:
            raise ValueError(
                f"{where}: tensor {name!r} has shape {got} but layers {layers} need {shape}"
            )
    n_in = layers[0] - 1 if arch == "lstm" else layers[0]
    features = list(meta["features"])
    _check_features(features, n_in, where)
    for key in ("feature_mean", "feature_std"):
        if len(meta[key]) != len(features):
            raise ValueError(
                f"{where}: {key} has {len(meta[key])} values for {len(features)} features"
            )
    if any(not np.isfinite(s) or s <= 0 for s in meta["feature_std"]):
        raise ValueError(f"{where}: feature_std must be positive, got {meta['feature_std']}")
    if not np.isfinite(meta["target_std"]) or meta["target_std"] <= 0:
        raise ValueError(f"{where}: target_std must be positive, got {meta['target_std']}")
    if arch == "lstm" and ("window" not in meta or int(meta["window"]) < 1):
        raise ValueError(f"{where}: lstm model file needs a positive 'window'")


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
    where: str = "model_bytes",
) -> bytes:
    """The bytes of a model file (safetensors with the metadata above).

    ``tensors`` maps names to float arrays (cast to contiguous float32); ``feature_mean`` and
    ``feature_std`` have one value per feature (feature units); ``target_mean``,
    ``target_std`` and ``offset_c`` are in metres. ``hidden_size`` and ``window`` are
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
        "training": json_safe(dict(training)),
    }
    if arch == "lstm":
        if hidden_size is None or window is None:
            raise ValueError("save_model: arch 'lstm' needs hidden_size and window")
        meta["hidden_size"] = int(hidden_size)
        meta["window"] = int(window)
    _validate(arrays, meta, where)
    strings = {
        k: (v if isinstance(v, str) else json.dumps(v, allow_nan=False)) for k, v in meta.items()
    }
    from safetensors.numpy import save

    return save(arrays, metadata=strings)


def _parse_header(raw: bytes, where: str) -> dict[str, Any]:
    if len(raw) < 8:
        raise ValueError(f"{where}: file is truncated or not a safetensors file ({len(raw)} bytes)")
    (n,) = struct.unpack("<Q", raw[:8])
    if n > len(raw) - 8:
        raise ValueError(
            f"{where}: file is truncated or corrupt (header claims {n} bytes, "
            f"file has {len(raw) - 8} after the length prefix)"
        )
    try:
        header = json.loads(raw[8 : 8 + n].decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"{where}: corrupt safetensors header ({exc})") from None
    is_object = isinstance(header, dict)
    if not is_object:
        raise ValueError(f"{where}: corrupt safetensors header (not a JSON object)")
    data_len = len(raw) - 8 - n
    for name, info in header.items():
        if name == "__metadata__":
            continue
        try:
            _start, end = (int(v) for v in info["data_offsets"])
        except (KeyError, TypeError, ValueError):
            raise ValueError(f"{where}: corrupt entry for tensor {name!r}") from None
        if end > data_len:
            raise ValueError(
                f"{where}: file is truncated (tensor {name!r} ends at byte {end} of the data "
                f"section, which has {data_len} bytes)"
            )
    return header


_JSON_KEYS = ("layers", "features", "feature_mean", "feature_std", "training")
_FLOAT_KEYS = ("negative_slope", "target_mean", "target_std", "offset_c")
_INT_KEYS = ("hidden_size", "window")
_REQUIRED_KEYS = (
    "format",
    "version",
    "arch",
    "layers",
    "activation",
    "negative_slope",
    "features",
    "feature_mean",
    "feature_std",
    "target_mean",
    "target_std",
    "offset_c",
)


def _parse_metadata(raw_meta: Mapping[str, str] | None, where: str) -> dict[str, Any]:
    if not raw_meta:
        raise ValueError(f"{where}: not an isotrack model file (no metadata)")
    fmt = raw_meta.get("format")
    if fmt != FORMAT_TAG:
        raise ValueError(
            f"{where}: not an isotrack model file (format tag {fmt!r}, expected {FORMAT_TAG!r})"
        )
    try:
        version = int(raw_meta.get("version", ""))
    except ValueError:
        bad = raw_meta.get("version")
        raise ValueError(f"{where}: invalid model file version {bad!r}") from None
    if version > FORMAT_VERSION:
        raise ValueError(
            f"{where}: model file version {version} is newer than this isotrack supports "
            f"({FORMAT_VERSION})"
        )
    if version < 1:
        raise ValueError(f"{where}: invalid model file version {version}")
    missing = [k for k in _REQUIRED_KEYS if k not in raw_meta]
    if missing:
        raise ValueError(f"{where}: model file metadata lacks {missing}")
    meta: dict[str, Any] = dict(raw_meta)
    meta["version"] = version
    for key in _JSON_KEYS:
        if key in meta:
            try:
                meta[key] = json.loads(meta[key])
            except json.JSONDecodeError:
                raise ValueError(f"{where}: metadata {key!r} is not valid JSON") from None
    for key in _FLOAT_KEYS:
        try:
            meta[key] = float(meta[key])
        except ValueError:
            raise ValueError(f"{where}: metadata {key!r} is not a number: {meta[key]!r}") from None
    for key in _INT_KEYS:
        if key in meta:
            try:
                meta[key] = int(meta[key])
            except ValueError:
                raise ValueError(f"{where}: metadata {key!r} is not an integer") from None
    layers_ok = isinstance(meta["layers"], list) and all(isinstance(v, int) for v in meta["layers"])
    if not layers_ok:
        raise ValueError(f"{where}: metadata 'layers' must be a list of integers")
    features_ok = isinstance(meta["features"], list) and all(
        isinstance(v, str) for v in meta["features"]
    )
    if not features_ok:
        raise ValueError(f"{where}: metadata 'features' must be a list of names")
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
    header = _parse_header(raw, where)
    meta = _parse_metadata(header.get("__metadata__"), where)
    from safetensors import SafetensorError
    from safetensors.numpy import load

    try:
        tensors = load(raw)
    except (SafetensorError, ValueError, TypeError, OverflowError) as exc:
        raise ValueError(f"{where}: corrupt tensor data ({exc})") from None
    for name, arr in tensors.items():
        if arr.dtype != np.float32:
            raise ValueError(f"{where}: tensor {name!r} is {arr.dtype}, expected float32")
    _validate(tensors, meta, where)
    return tensors, meta


def set_offset(path: str | os.PathLike[str], c: float) -> None:
    """Rewrite ``path`` with ``offset_c = c`` (metres), atomically; everything else kept."""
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
