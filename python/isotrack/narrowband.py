"""Narrow-band isolines (design.md §7): evaluate the level set only near the surface.

A per-particle gate marks the particles near the surface; the level set (Zhu–Bridson, or the
learned reconstruction M) is evaluated exactly at the grid nodes within ``band`` of them,
bit-identical to the full grid there, and every other node gets only its sign (``-R`` inside
the fluid, ``+R`` outside; one exact probe per run of such nodes along a row). The isolines
equal the full-grid ones when every isoline point lies within ``band - dx`` of a gated
particle. Lengths in metres.

Gates (``surface_gate``): ``"phi"`` — the (learned) per-particle value above a threshold, OR
few neighbors (a droplet has phi = -r like an interior particle, so phi alone cannot see it);
``"neighbors"`` — neighbor count N more than ``N_MARGIN`` below the median count (the
interior's, whatever the resolution or packing: 20 on the initial lattice, 23 once settled); ``"density"`` — rho below a fraction
of rho0. Defaults were measured on the five test scenes (see ``isotrack bench``).
"""

from __future__ import annotations

import numpy as np

from . import _core
from ._arrays import float_array, grid_args, length, positions_array

__all__ = ["GATES", "default_band", "narrowband_grid", "narrowband_isolines", "surface_gate"]

GATES = ("phi", "neighbors", "density")

#: Default thresholds: phi > PHI_T·d (or N < PHI_N_MIN), N < median(N) − N_MARGIN,
#: rho < RHO_T·rho0. N_MARGIN: on frames 0, 40, 120 and 300 of every test scene the isolines
#: stay exact up to a margin of 6 and first break at 7 (`isotrack bench` repeats the check);
#: 3 keeps a factor of two.
PHI_T = -0.41
PHI_N_MIN = 8
N_MARGIN = 3
RHO_T = 1.01


def default_band(R: float, dx: float) -> float:
    """Band half-width (metres): R + 2 dx."""
    return float(R) + 2.0 * float(dx)


def surface_gate(
    kind: str,
    *,
    phi=None,
    neighbors=None,
    density=None,
    d: float | None = None,
    rho0: float = 1000.0,
    threshold: float | None = None,
) -> np.ndarray:
    """A boolean (N,) mask of the particles treated as near the surface.

    ``"phi"``: ``phi > threshold·d`` (default ``PHI_T``; ``phi`` in metres, e.g. the learned
    φ̂ plus nothing) or, when ``neighbors`` is given, ``N < PHI_N_MIN``; ``"neighbors"``:
    ``N < threshold`` (default: the median N minus ``N_MARGIN``); ``"density"``:
    ``rho < threshold·rho0`` (default ``RHO_T``).
    """
    if kind == "phi":
        if phi is None or d is None:
            raise ValueError("the 'phi' gate needs phi and d")
        t = PHI_T if threshold is None else float(threshold)
        gate = np.asarray(phi, dtype=np.float64) > t * float(d)
        if neighbors is not None:
            gate |= np.asarray(neighbors) < PHI_N_MIN
        return gate
    if kind == "neighbors":
        if neighbors is None:
            raise ValueError("the 'neighbors' gate needs neighbors")
        nb = np.asarray(neighbors)
        if threshold is not None:
            return nb < float(threshold)
        if nb.size == 0:
            return np.zeros(0, bool)
        if nb.min() < 0:
            raise ValueError("neighbor counts must be non-negative")
        # Median of small integers by counting (O(N), no sort).
        counts = np.cumsum(np.bincount(nb.astype(np.int64, copy=False)))
        median = int(np.searchsorted(counts, (nb.size + 1) // 2))
        return nb < median - N_MARGIN
    if kind == "density":
        if density is None:
            raise ValueError("the 'density' gate needs density")
        t = RHO_T if threshold is None else float(threshold)
        return np.asarray(density, dtype=np.float64) < t * float(rho0)
    raise ValueError(f"unknown gate {kind!r}; expected one of {', '.join(GATES)}")


def _prepare(positions, near, R, origin, dx, shape, values, radius, offset_c, band):
    pos = positions_array(positions)
    n = pos.shape[0]
    gate = np.asarray(near)
    if gate.dtype != np.bool_ or gate.shape != (n,):
        raise ValueError(f"near must be a bool array of shape ({n},), got {gate.dtype} {gate.shape}")
    if values is None:
        if radius is None:
            raise ValueError("give values (learned φ̂) or radius (Zhu–Bridson)")
        v = np.full(n, -length(radius, "radius", allow_zero=True))
    else:
        v = float_array(values, "values", 1)
        if v.shape[0] != n:
            raise ValueError(f"values has {v.shape[0]} entries for {n} particles")
    o, d, s = grid_args(origin, dx, shape)
    Rv = length(R, "R")
    b = default_band(Rv, d) if band is None else length(band, "band", allow_zero=True)
    off = float(offset_c)
    if not np.isfinite(off):
        raise ValueError("offset_c must be finite")
    return pos, np.ascontiguousarray(v), np.ascontiguousarray(gate), Rv, b, o, d, s, off


def narrowband_isolines(
    positions,
    near,
    R,
    origin,
    dx,
    shape,
    *,
    values=None,
    radius=None,
    offset_c: float = 0.0,
    band: float | None = None,
    level: float = 0.0,
) -> tuple[list[np.ndarray], dict]:
    """Narrow-band isolines: the level-``level`` isolines of the same field as
    :func:`narrowband_grid`, computed only on the tiles of ``TILE x TILE`` cells that meet the
    band, so the cost grows with the surface rather than the area (no dense field is made).
    Returns ``(lines, info)``: a list of (K, 2) polylines as :func:`isotrack.isolines` gives
    them, and ``{"tiles", "tiles_total", "nodes", "gated", "indexed", "band"}``.
    """
    pos, v, gate, Rv, b, o, d, s, off = _prepare(positions, near, R, origin, dx, shape, values,
                                                 radius, offset_c, band)
    lv = float(level)
    if not np.isfinite(lv):
        raise ValueError("level must be finite")
    lines, tiles, total, nodes, gated, indexed = _core.narrowband_isolines(
        pos, v, gate, Rv, b, o, d, s, off, lv)
    return lines, {"tiles": int(tiles), "tiles_total": int(total), "nodes": int(nodes),
                   "gated": int(gated), "indexed": int(indexed), "band": b}


def narrowband_grid(
    positions,
    near,
    R,
    origin,
    dx,
    shape,
    *,
    values=None,
    radius=None,
    offset_c: float = 0.0,
    band: float | None = None,
) -> tuple[np.ndarray, dict]:
    """Narrow-band level set on the node grid ``(origin, dx, shape)``.

    ``near``: (N,) bool gate; ``values``: per-particle values φ̂ (metres) for the learned
    reconstruction M (plus ``offset_c``, the model's c), or ``None`` with ``radius`` for
    Zhu–Bridson. ``band`` defaults to :func:`default_band`. Returns ``(field, info)`` with
    field (ny, nx) float64 and info ``{"band_nodes", "probes", "gated", "nodes", "band"}``.
    """
    pos, v, gate, Rv, b, o, d, s, off = _prepare(positions, near, R, origin, dx, shape, values,
                                                 radius, offset_c, band)
    field, band_nodes, probes, gated = _core.narrowband_grid(pos, v, gate, Rv, b, o, d, s, off)
    info = {
        "band_nodes": int(band_nodes),
        "probes": int(probes),
        "gated": int(gated),
        "nodes": int(s[0] * s[1]),
        "band": b,
    }
    return field, info
