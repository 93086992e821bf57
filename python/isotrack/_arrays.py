"""Validation of arrays passed to the native core: one place, clear messages.

Non-contiguous arrays are accepted (copied); other dtypes than float32/float64 are not, so a
mistaken integer or object array fails loudly instead of being silently converted.
"""

from __future__ import annotations

import numpy as np

from ._core import MAX_GRID_NODES

FLOAT_DTYPES = (np.float32, np.float64)


def float_array(a, name: str, ndim: int, cols: int | None = None) -> np.ndarray:
    """Return `a` as a C-contiguous float64 array after checking dtype, shape and finiteness."""
    arr = np.asarray(a)
    if arr.dtype.type not in FLOAT_DTYPES:
        raise TypeError(f"{name} must be float32 or float64, got dtype {arr.dtype}")
    if arr.ndim != ndim or (cols is not None and arr.shape[-1] != cols):
        want = "(N, 2)" if cols == 2 else f"{ndim}-D"
        if ndim == 2 and cols == 2 and arr.ndim == 2 and arr.shape[0] == 0:
            raise ValueError(f"{name} must have shape (N, 2), got {arr.shape}")
        raise ValueError(f"{name} must have shape {want}, got {arr.shape}")
    if not np.isfinite(arr).all():
        bad = np.argwhere(~np.isfinite(arr))[0]
        raise ValueError(f"{name} must be finite; element {tuple(int(i) for i in bad)} is {arr[tuple(bad)]}")
    return np.ascontiguousarray(arr, dtype=np.float64)


def positions_array(positions) -> np.ndarray:
    arr = np.asarray(positions)
    if arr.ndim == 2 and arr.shape == (0, 2):
        return np.zeros((0, 2), dtype=np.float64)
    return float_array(arr, "positions", 2, 2)


def length(value, name: str, allow_zero: bool = False) -> float:
    """A positive (or non-negative) finite length in metres."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise TypeError(f"{name} must be a number (metres), got {value!r}") from None
    if not np.isfinite(v) or v < 0 or (v == 0 and not allow_zero):
        rule = "non-negative" if allow_zero else "positive"
        raise ValueError(f"{name} must be a {rule} finite length in metres, got {value!r}")
    return v


def grid_args(origin, dx, shape) -> tuple[tuple[float, float], float, tuple[int, int]]:
    o = np.asarray(origin, dtype=float)
    if o.shape != (2,) or not np.isfinite(o).all():
        raise ValueError(f"origin must be two finite numbers (x, y), got {origin!r}")
    d = length(dx, "dx")
    try:
        ny, nx = (int(s) for s in shape)
    except (TypeError, ValueError):
        raise ValueError(f"shape must be (ny, nx), got {shape!r}") from None
    if ny <= 0 or nx <= 0:
        raise ValueError(f"shape must be positive (ny, nx), got {shape!r}")
    if ny * nx > MAX_GRID_NODES:
        raise ValueError(
            f"grid of {ny} x {nx} nodes exceeds the memory guard of {MAX_GRID_NODES} nodes"
        )
    return (float(o[0]), float(o[1])), d, (ny, nx)
