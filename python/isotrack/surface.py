"""Isolines of a frame: ground truth (Zhu–Bridson) and learned (model → M → marching squares).

A frame is anything with `positions` (N, 2), `pressure`, `density`, `neighbors` and a
`params` dict (d, radius, R, domain) — a live `Simulation` or a `Frame` read from a file.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from . import frame_features, isolines, reconstruct_grid, zhu_bridson_grid


@dataclass
class Frame:
    """One stored frame of a run (arrays in particle-id order, SI units)."""

    positions: np.ndarray
    pressure: np.ndarray
    density: np.ndarray
    neighbors: np.ndarray
    params: dict
    time: float = 0.0
    phi: np.ndarray | None = None
    active: np.ndarray | None = None
    extra: dict = field(default_factory=dict)


def read_frame(f, k: int) -> Frame:
    """Frame `k` of an open simulation HDF5 file."""
    n_done = int(f.attrs["frames_completed"])
    if not 0 <= k < n_done:
        raise ValueError(f"frame {k} is out of range: the run has {n_done} completed frames")
    a = f.attrs
    params = {key: float(a[key]) for key in ("d", "h", "R", "radius", "frame_dt")}
    params["domain"] = tuple(float(v) for v in a["domain"])
    return Frame(
        positions=f["positions"][k],
        pressure=f["pressure"][k],
        density=f["density"][k],
        neighbors=f["neighbors"][k],
        params=params,
        time=float(f["time"][k]),
        phi=f["phi"][k] if "phi" in f else None,
        active=f["active"][k] if "active" in f else None,
    )


def domain_grid(domain, dx: float) -> tuple[tuple[float, float], tuple[int, int]]:
    """Origin and (ny, nx) of a node grid of spacing dx covering the domain box."""
    x0, y0, x1, y1 = domain
    nx = int(math.ceil((x1 - x0) / dx - 1e-9)) + 1
    ny = int(math.ceil((y1 - y0) / dx - 1e-9)) + 1
    return (x0, y0), (ny, nx)


def ground_truth_field(frame, dx_factor: float = 0.25) -> tuple[np.ndarray, tuple, float]:
    """Zhu–Bridson field on the domain grid of spacing dx_factor·d: (field, origin, dx)."""
    p = frame.params
    dx = dx_factor * p["d"]
    origin, shape = domain_grid(p["domain"], dx)
    return zhu_bridson_grid(frame.positions, p["radius"], p["R"], origin, dx, shape), origin, dx


def learned_field(frame, phi_hat, offset: float, dx_factor: float = 0.25, method="centroid"):
    """Reconstruction M of per-particle φ̂ (+ offset c) on the domain grid: (field, origin, dx)."""
    p = frame.params
    dx = dx_factor * p["d"]
    origin, shape = domain_grid(p["domain"], dx)
    fld = reconstruct_grid(frame.positions, phi_hat, p["radius"], p["R"], origin, dx, shape,
                           offset=offset, method=method)
    return fld, origin, dx


def ground_truth_isolines(frame, dx_factor: float = 0.25) -> list[np.ndarray]:
    fld, origin, dx = ground_truth_field(frame, dx_factor)
    return isolines(fld, origin, dx)


def track(frame, model, dx_factor: float = 0.25) -> list[np.ndarray]:
    """Learned isolines of a frame: φ̂ = model(x, y, p, ρ, N) → M (centroid, offset c) →
    marching squares. `model` is a loaded `isotrack.Model` (or anything with `.predict(X)`
    and `.offset_c`)."""
    X = frame_features(frame.positions, frame.pressure, frame.density, frame.neighbors,
                       model.features)
    phi_hat = np.asarray(model.predict(X), dtype=np.float64)
    fld, origin, dx = learned_field(frame, phi_hat, model.offset_c, dx_factor)
    return isolines(fld, origin, dx)
