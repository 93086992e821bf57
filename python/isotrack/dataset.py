"""Per-particle training datasets built from simulation HDF5 files (no PyTorch needed).

Input: simulation files (design.md §5) with ``/positions (F, N, 2)``, ``/density (F, N)``,
``/pressure (F, N)``, ``/neighbors (F, N) int32``, ``/phi (F, N)`` and attrs ``scene``,
``frames_completed`` (only the first ``frames_completed`` frames are used) and ``d``.

Output (:func:`build_dataset`), one row per (file, frame, particle), file-major, then
frame-major, then particle::

    /features     (S, 5) float32   columns [x, y, p, rho, N] (m, m, Pa-like, kg/m^2, count)
    /target       (S,)   float32   phi_i (m), the Zhu-Bridson value at the particle
    /scene_index  (S,)   int16     index into attrs["scenes"] / attrs["source_files"]
    /frame        (S,)   int32     frame number within its file
    /particle     (S,)   int32     particle index within its file
    /split        (S,)   uint8     0 = train, 1 = validation
    attrs: feature_names, scenes (one name per source file), source_files, d (per file),
           split, seed, val_fraction, block_frames, n_train, n_val  (lists as JSON)

Splits:

* ``"blocks"`` (default): each file's frames are cut into contiguous blocks of
  ``block_frames`` frames; the blocks of all files are shuffled (seeded) and whole blocks
  go to validation until the validation share of *samples* is as close as possible to
  ``val_fraction`` (for a single file, or equal particle counts, that is the share of
  frames). Neighboring frames are nearly identical, so this keeps validation honest.
* ``"random"``: a seeded per-sample split, exactly ``round(val_fraction * S)`` samples
  in validation: the paper's 70/30 split (its validation frames have near-copies in
  training, so its validation loss is optimistic).
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from .atomic import atomic_path

FEATURE_NAMES: tuple[str, ...] = ("x", "y", "p", "rho", "N")
#: The presets: which features and which target a dataset holds (design.md §12).
#: ``paper``: the paper's five features and φ_i in metres; ``surface``: the invariant
#: neighbourhood features (``isotrack_core::features``) and the signed distance to the
#: Zhu–Bridson isoline in units of d, ``s_i / d`` — the default (the pipeline the product
#: draws); the reproduction of the paper asks for ``paper``.
PRESETS: dict[str, dict[str, Any]] = {
    "surface": {"feature_set": "invariant", "target": "surface_distance", "units": "d"},
    "paper": {"feature_set": "paper", "target": "phi_zb", "units": "m"},
}
DEFAULT_PRESET = "surface"
REQUIRED_DATASETS = ("positions", "density", "pressure", "neighbors", "phi")
REQUIRED_ATTRS = ("scene", "frames_completed")
OUTPUT_DATASETS = ("features", "target", "scene_index", "frame", "particle", "split")

__all__ = [
    "DEFAULT_PRESET",
    "FEATURE_NAMES",
    "PRESETS",
    "build_dataset",
    "feature_names_of",
    "dataset_info",
    "feature_columns",
    "load_split",
    "lstm_sequences",
]


def _attr_str(value: Any) -> str:
    if isinstance(value, bytes):
        return value.decode("utf-8")
    if isinstance(value, np.ndarray) and value.shape == ():
        return _attr_str(value.item())
    return str(value)


def feature_names_of(feature_set: str) -> tuple[str, ...]:
    """The feature names of a feature set (``paper`` or ``invariant``), in column order."""
    if feature_set == "paper":
        return FEATURE_NAMES
    if feature_set == "invariant":
        from . import _core

        return tuple(_core.INVARIANT_FEATURES)
    raise ValueError(f"unknown feature set {feature_set!r}; expected 'paper' or 'invariant'")


def feature_columns(features: Sequence[str] | None, names: Sequence[str] = FEATURE_NAMES) -> list[int]:
    """Column indices of ``features`` among a dataset's ``names``; ``None`` means all."""
    names = tuple(names)
    if features is None:
        return list(range(len(names)))
    if isinstance(features, str):
        features = [features]
    features = list(features)
    unknown = [f for f in features if f not in names]
    if unknown:
        raise ValueError(f"unknown feature name(s) {unknown}; allowed: {list(names)}")
    if not features:
        raise ValueError("at least one feature is needed")
    if len(set(features)) != len(features):
        raise ValueError(f"duplicate feature names in {features}")
    return [names.index(f) for f in features]


def _read_sim(path: Path) -> dict[str, Any]:
    """Open a simulation file and check its layout; return its shapes and attrs."""
    if not path.exists():
        raise FileNotFoundError(f"simulation file {path} does not exist")
    try:
        fh = h5py.File(path, "r")
    except OSError as exc:
        raise ValueError(f"simulation file {path} is not a readable HDF5 file ({exc})") from None
    with fh:
        missing = [k for k in REQUIRED_DATASETS if k not in fh]
        if missing:
            names = ["/" + m for m in missing]
            raise ValueError(f"simulation file {path} lacks dataset(s) {names}")
        missing_attrs = [k for k in REQUIRED_ATTRS if k not in fh.attrs]
        if missing_attrs:
            raise ValueError(f"simulation file {path} lacks attribute(s) {missing_attrs}")
        pos_shape = fh["positions"].shape
        if len(pos_shape) != 3 or pos_shape[2] != 2:
            raise ValueError(f"{path}: /positions must be (F, N, 2), got {pos_shape}")
        F, N = int(pos_shape[0]), int(pos_shape[1])
        for name in ("density", "pressure", "neighbors", "phi"):
            if fh[name].shape[:2] != (F, N) or fh[name].ndim != 2:
                raise ValueError(
                    f"{path}: /{name} has shape {fh[name].shape}, expected ({F}, {N}) "
                    "to match /positions"
                )
        fc = int(np.asarray(fh.attrs["frames_completed"]).item())
        if fc <= 0:
            raise ValueError(f"simulation file {path} has zero completed frames")
        if fc > F:
            raise ValueError(f"{path}: frames_completed={fc} exceeds the {F} stored frames")
        if N == 0:
            raise ValueError(f"simulation file {path} has zero particles")
        a = fh.attrs
        d = float(np.asarray(a["d"]).item()) if "d" in a else None
        kernel = _attr_str(a["kernel"]) if "kernel" in a else "muller"
        solver = _attr_str(a["solver"]) if "solver" in a else "wcsph"
        phys = {key: float(np.asarray(a[key]).item()) for key in ("h", "rho0", "k", "radius", "r_zb") if key in a}
        return {"scene": _attr_str(a["scene"]), "frames": fc, "n": N, "d": d,
                "kernel": kernel, "solver": solver, **phys}


def _surface_keep(path: Path, info: dict[str, Any]) -> np.ndarray:
    """(F, N) bool: the particles a surface model is trained on (``_core.asked_particles``
    without the densities: a partial fluid neighbourhood, or a full one within ``ASK_REACH`` d
    of a partial one). The tracker also asks the thin particles (``RHO_ASK``) and those near
    them; trained on those too, the study's models scored worse (design.md §12)."""
    from . import _core

    if info.get("d") is None or info.get("h") is None:
        raise ValueError(f"simulation file {path} lacks attribute(s) d/h (the surface preset needs them)")
    with h5py.File(path, "r") as src:
        F = info["frames"]
        return np.stack([
            _core.asked_particles(np.asarray(src["positions"][k], dtype=np.float64),
                                  np.ascontiguousarray(src["neighbors"][k], dtype=np.int32),
                                  info["d"], info["h"])
            for k in range(F)
        ]) if F else np.zeros((0, info["n"]), bool)


def _surface_rows(src: h5py.File, info: dict[str, Any], path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Per frame, the invariant features ``(F, N, 10)`` and the target ``s_i / d`` ``(F, N)``."""
    from . import _core

    need = [key for key in ("d", "h", "rho0", "k", "radius", "r_zb") if info.get(key) is None]
    if need:
        raise ValueError(f"simulation file {path} lacks attribute(s) {need} (the surface preset needs them)")
    F, N, d = info["frames"], info["n"], info["d"]
    feats = np.empty((F, N, len(_core.INVARIANT_FEATURES)), np.float32)
    target = np.empty((F, N), np.float32)
    for k in range(F):
        pos = np.asarray(src["positions"][k], dtype=np.float64)
        rho = np.ascontiguousarray(src["density"][k], dtype=np.float32)
        prs = np.ascontiguousarray(src["pressure"][k], dtype=np.float32)
        feats[k] = _core.invariant_features(pos, rho, prs, d, info["h"], info["rho0"], info["k"])
        s = _core.surface_distance(pos, info["radius"], info["r_zb"], 0.25 * d, _core.SURFACE_CLIP * d)
        target[k] = s / d
    return feats, target


def _split_blocks(
    infos: list[dict[str, Any]], val_fraction: float, rng: np.random.Generator, block_frames: int
) -> list[np.ndarray]:
    """Per file, a (frames,) bool array: True where the frame is in validation."""
    blocks: list[tuple[int, int, int]] = []  # (file, first frame, n frames)
    for fi, info in enumerate(infos):
        for start in range(0, info["frames"], block_frames):
            blocks.append((fi, start, min(block_frames, info["frames"] - start)))
    order = rng.permutation(len(blocks))
    weights = np.array([blocks[i][2] * infos[blocks[i][0]]["n"] for i in order], dtype=np.float64)
    total = weights.sum()
    cum = np.concatenate([[0.0], np.cumsum(weights)])
    k = int(np.argmin(np.abs(cum - val_fraction * total)))
    masks = [np.zeros(info["frames"], dtype=bool) for info in infos]
    for i in order[:k]:
        fi, start, n = blocks[i]
        masks[fi][start : start + n] = True
    return masks


def build_dataset(
    sim_files: Sequence[str | os.PathLike[str]],
    out: str | os.PathLike[str],
    split: str = "blocks",
    val_fraction: float = 0.3,
    seed: int = 0,
    block_frames: int = 50,
    preset: str = DEFAULT_PRESET,
) -> dict[str, Any]:
    """Build the per-particle dataset from simulation files and write it atomically.

    ``preset`` picks the features and target (:data:`PRESETS`): ``paper`` (default) or
    ``surface``.

    Returns a summary dict (``path``, ``samples``, ``n_train``, ``n_val``, ``scenes``,
    ``frames`` per file, ``split``). Raises ``ValueError`` for missing datasets or
    attributes, zero frames, non-finite values or bad arguments.
    """
    if preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r}; expected one of {sorted(PRESETS)}")
    spec = PRESETS[preset]
    names = feature_names_of(spec["feature_set"])
    if split not in ("blocks", "random"):
        raise ValueError(f"split must be 'blocks' or 'random', got {split!r}")
    if not 0.0 <= val_fraction < 1.0:
        raise ValueError(f"val_fraction must be in [0, 1), got {val_fraction}")
    if block_frames < 1:
        raise ValueError(f"block_frames must be >= 1, got {block_frames}")
    paths = [Path(p) for p in sim_files]
    if not paths:
        raise ValueError("build_dataset needs at least one simulation file")
    infos = [_read_sim(p) for p in paths]
    if len(infos) > np.iinfo(np.int16).max:
        raise ValueError("too many simulation files for an int16 scene_index")
    # The surface preset keeps only the particles of partial neighbourhoods and those near them
    # (`_core.asked_particles` by the counts; the tracker gives the others the clip, but
    # for the thin ones, `_surface_keep`).
    keeps = [_surface_keep(p, info) if preset == "surface" else None for p, info in zip(paths, infos, strict=True)]
    sizes = [info["frames"] * info["n"] if k is None else int(k.sum()) for info, k in zip(infos, keeps, strict=True)]
    S = int(sum(sizes))
    rng = np.random.default_rng(seed)
    frame_masks = (
        _split_blocks(infos, val_fraction, rng, block_frames) if split == "blocks" else None
    )
    out = Path(out)
    with atomic_path(out) as tmp, h5py.File(tmp, "w") as dst:
        chunk = (min(S, 65536),)
        K = len(names)
        d_feat = dst.create_dataset("features", (S, K), np.float32, chunks=(chunk[0], K))
        d_tgt = dst.create_dataset("target", (S,), np.float32, chunks=chunk)
        d_scene = dst.create_dataset("scene_index", (S,), np.int16, chunks=chunk)
        d_frame = dst.create_dataset("frame", (S,), np.int32, chunks=chunk)
        d_part = dst.create_dataset("particle", (S,), np.int32, chunks=chunk)
        d_split = dst.create_dataset("split", (S,), np.uint8, chunks=chunk)
        row = 0
        for fi, (path, info) in enumerate(zip(paths, infos, strict=True)):
            F, N = info["frames"], info["n"]
            with h5py.File(path, "r") as src:
                if preset == "paper":
                    pos = np.asarray(src["positions"][:F], dtype=np.float32)
                    cols = [
                        pos[..., 0],
                        pos[..., 1],
                        np.asarray(src["pressure"][:F], dtype=np.float32),
                        np.asarray(src["density"][:F], dtype=np.float32),
                        np.asarray(src["neighbors"][:F]).astype(np.float32),
                    ]
                    phi = np.asarray(src["phi"][:F], dtype=np.float32)
                    feats = np.stack([c.reshape(-1) for c in cols], axis=1)
                else:
                    f3, phi = _surface_rows(src, info, path)
                    feats = f3.reshape(-1, K)
            for c, name in enumerate(names):
                bad = int(np.count_nonzero(~np.isfinite(feats[:, c])))
                if bad:
                    raise ValueError(f"{path}: feature {name!r} has {bad} non-finite values")
            bad = int(np.count_nonzero(~np.isfinite(phi)))
            if bad:
                raise ValueError(f"{path}: the target has {bad} non-finite values")
            keep = np.ones(F * N, bool) if keeps[fi] is None else keeps[fi].reshape(-1)
            m = int(keep.sum())
            sl = slice(row, row + m)
            d_feat[sl] = feats[keep]
            d_tgt[sl] = phi.reshape(-1)[keep]
            d_scene[sl] = fi
            d_frame[sl] = np.repeat(np.arange(F, dtype=np.int32), N)[keep]
            d_part[sl] = np.tile(np.arange(N, dtype=np.int32), F)[keep]
            if frame_masks is not None:
                d_split[sl] = np.repeat(frame_masks[fi], N).astype(np.uint8)[keep]
            row += m
        if frame_masks is None:
            n_val = round(val_fraction * S)
            s = np.zeros(S, dtype=np.uint8)
            s[rng.permutation(S)[:n_val]] = 1
            d_split[:] = s
        else:
            n_val = int(np.count_nonzero(d_split[:]))
        attrs = dst.attrs
        attrs["feature_names"] = json.dumps(list(names))
        attrs["preset"] = preset
        attrs["feature_set"] = spec["feature_set"]
        attrs["target_name"] = spec["target"]
        attrs["target_units"] = spec["units"]
        attrs["solvers"] = json.dumps([info["solver"] for info in infos])
        attrs["scenes"] = json.dumps([info["scene"] for info in infos])
        attrs["source_files"] = json.dumps([str(p) for p in paths])
        attrs["frames"] = json.dumps([info["frames"] for info in infos])
        attrs["particles"] = json.dumps([info["n"] for info in infos])
        attrs["d"] = json.dumps([info["d"] for info in infos])
        # The solver's kernel per source file (files from before it was recorded: muller).
        attrs["kernels"] = json.dumps([info["kernel"] for info in infos])
        attrs["split"] = split
        attrs["seed"] = int(seed)
        attrs["val_fraction"] = float(val_fraction)
        attrs["block_frames"] = int(block_frames)
        attrs["n_train"] = S - n_val
        attrs["n_val"] = n_val
    return {
        "path": str(out),
        "samples": S,
        "n_train": S - n_val,
        "n_val": n_val,
        "scenes": [info["scene"] for info in infos],
        "frames": [info["frames"] for info in infos],
        "split": split,
        "preset": preset,
    }


def _open_dataset(path: str | os.PathLike[str]) -> h5py.File:
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"dataset {path} does not exist")
    try:
        fh = h5py.File(path, "r")
    except OSError as exc:
        raise ValueError(f"dataset {path} is not a readable HDF5 file ({exc})") from None
    missing = [k for k in OUTPUT_DATASETS if k not in fh]
    if missing:
        fh.close()
        raise ValueError(f"dataset {path} lacks dataset(s) {['/' + m for m in missing]}")
    if "feature_names" not in fh.attrs:
        fh.close()
        raise ValueError(f"dataset {path} lacks attribute 'feature_names'")
    names = json.loads(_attr_str(fh.attrs["feature_names"]))
    want = feature_names_of(_attr_str(fh.attrs.get("feature_set", "paper")))
    # Columns are read by the dataset's own names, so one written before a feature was added
    # to its set (the invariant set's `top`, `bottom`) stays readable; any other list is not.
    if not (names and [n for n in want if n in names] == list(names)):
        fh.close()
        raise ValueError(f"dataset {path}: feature_names {names} are not an ordered subset of {list(want)}")
    if fh["features"].shape[0] == 0:
        fh.close()
        raise ValueError(f"dataset {path} has zero samples")
    return fh


def dataset_info(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Attributes of a dataset file, JSON lists decoded, plus ``samples``."""
    with _open_dataset(path) as fh:
        info: dict[str, Any] = {}
        for k, v in fh.attrs.items():
            s = _attr_str(v) if isinstance(v, (str, bytes)) else v
            if isinstance(s, str) and s[:1] in "[{":
                s = json.loads(s)
            elif isinstance(s, np.generic):
                s = s.item()
            info[k] = s
        info["samples"] = int(fh["features"].shape[0])
        return info


def load_split(
    path: str | os.PathLike[str], features: Sequence[str] | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Load ``(X_train (n_t, k), y_train (n_t,), X_val (n_v, k), y_val (n_v,))``, float32.

    ``features`` picks and orders the columns (default all five, ``x, y, p, rho, N``).
    """
    with _open_dataset(path) as fh:
        cols = feature_columns(features, json.loads(_attr_str(fh.attrs["feature_names"])))
        X = np.asarray(fh["features"][:], dtype=np.float32)[:, cols]
        y = np.asarray(fh["target"][:], dtype=np.float32)
        val = np.asarray(fh["split"][:]) == 1
    return X[~val], y[~val], X[val], y[val]


def lstm_sequences(
    path: str | os.PathLike[str], features: Sequence[str] | None = None, window: int = 3
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Sliding windows for the LSTM: ``(X_train, y_train, X_val, y_val)``, raw float32.

    For every source file, particle ``i`` and frame ``t >= window``, the sample is
    ``X[j] = [features(t - window + 1 + j), phi(t - window + j)]`` for ``j = 0 .. window-1``
    (shape ``(window, k + 1)``, phi last) with target ``phi(t)``; it goes to the split of the
    row ``(t, i)``. ``X_*`` have shape ``(M, window, k + 1)``; ``y_*`` ``(M,)``.
    """
    if window < 1:
        raise ValueError(f"window must be >= 1, got {window}")
    with _open_dataset(path) as fh:
        cols = feature_columns(features, json.loads(_attr_str(fh.attrs["feature_names"])))
        X = np.asarray(fh["features"][:], dtype=np.float32)[:, cols]
        y = np.asarray(fh["target"][:], dtype=np.float32)
        scene = np.asarray(fh["scene_index"][:])
        frame = np.asarray(fh["frame"][:])
        part = np.asarray(fh["particle"][:])
        split = np.asarray(fh["split"][:])
    k = len(cols)
    xs_t, ys_t, xs_v, ys_v = [], [], [], []
    for s in np.unique(scene):
        rows = np.flatnonzero(scene == s)
        F = int(frame[rows].max()) + 1
        N = int(part[rows].max()) + 1
        if F * N != rows.size:
            raise ValueError(f"{path}: scene index {s} does not hold every (frame, particle) once")
        feat = np.empty((F, N, k), np.float32)
        phi = np.empty((F, N), np.float32)
        spl = np.empty((F, N), np.uint8)
        feat[frame[rows], part[rows]] = X[rows]
        phi[frame[rows], part[rows]] = y[rows]
        spl[frame[rows], part[rows]] = split[rows]
        if F <= window:
            continue
        T = F - window  # targets t = window .. F-1
        seq = np.empty((T, N, window, k + 1), np.float32)
        for j in range(window):
            seq[:, :, j, :k] = feat[1 + j : 1 + j + T]
            seq[:, :, j, k] = phi[j : j + T]
        target = phi[window:]
        is_val = spl[window:] == 1
        seq = seq.reshape(T * N, window, k + 1)
        target = target.reshape(-1)
        is_val = is_val.reshape(-1)
        xs_t.append(seq[~is_val])
        ys_t.append(target[~is_val])
        xs_v.append(seq[is_val])
        ys_v.append(target[is_val])
    if not xs_t:
        raise ValueError(f"{path}: no file has more than window={window} frames")
    return (
        np.concatenate(xs_t),
        np.concatenate(ys_t),
        np.concatenate(xs_v),
        np.concatenate(ys_v),
    )
