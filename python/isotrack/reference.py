"""Independent numpy/scipy reference implementations (the honest vectorised baseline).

What someone without isotrack would write: a ``scipy.spatial.cKDTree`` k-nearest query
bounded by ``R`` (all cores), then the Zhu–Bridson / centroid-form sums as dense numpy
reductions over the (points, k) neighbor table. Used by ``isotrack bench`` for timings
and by the tests as an independent check of the Rust core. Lengths in metres.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

__all__ = ["centroid_field", "grid_nodes", "zhu_bridson_grid", "zhu_bridson_particles"]

#: Query points per chunk (bounds the (chunk, k) temporaries).
CHUNK = 200_000


def grid_nodes(origin, dx: float, shape) -> np.ndarray:
    """(ny·nx, 2) node positions, row-major: node (j, i) at origin + (i·dx, j·dx)."""
    ny, nx = (int(s) for s in shape)
    xs = float(origin[0]) + np.arange(nx) * float(dx)
    ys = float(origin[1]) + np.arange(ny) * float(dx)
    X, Y = np.meshgrid(xs, ys)
    return np.stack([X.ravel(), Y.ravel()], axis=1)


def centroid_field(
    points: np.ndarray, positions: np.ndarray, values: np.ndarray, R: float, tree=None
) -> np.ndarray:
    """φ(q) = |q − x̄(q)| + Σ w_i(q) values_i at each query point (+R with no particle < R)."""
    pos = np.ascontiguousarray(positions, dtype=np.float64)
    q = np.ascontiguousarray(points, dtype=np.float64)
    n = pos.shape[0]
    out = np.full(q.shape[0], float(R))
    if n == 0 or q.shape[0] == 0:
        return out
    tree = cKDTree(pos) if tree is None else tree
    # Padded tables: index n is a dummy particle with zero weight.
    px = np.append(pos[:, 0], 0.0)
    py = np.append(pos[:, 1], 0.0)
    pv = np.append(np.asarray(values, dtype=np.float64), 0.0)
    k = min(32, n)
    for a in range(0, q.shape[0], CHUNK):
        qc = q[a : a + CHUNK]
        while True:
            dist, idx = tree.query(qc, k=k, distance_upper_bound=R, workers=-1)
            dist = dist.reshape(len(qc), -1)
            idx = idx.reshape(len(qc), -1)
            if k >= n or not np.isfinite(dist[:, -1]).any():
                break
            k = min(2 * k, n)
        s2 = np.where(np.isfinite(dist), dist / R, 1.0) ** 2
        w = np.clip(1.0 - s2, 0.0, None) ** 3
        sk = w.sum(axis=1)
        has = sk > 0
        safe = np.where(has, sk, 1.0)
        cx = (w * px[idx]).sum(axis=1) / safe - qc[:, 0]
        cy = (w * py[idx]).sum(axis=1) / safe - qc[:, 1]
        sv = (w * pv[idx]).sum(axis=1) / safe
        out[a : a + CHUNK] = np.where(has, np.hypot(cx, cy) + sv, R)
    return out


def zhu_bridson_particles(positions, radius, R) -> np.ndarray:
    """Zhu–Bridson φ_i at every particle (itself included), (N,) float64."""
    pos = np.asarray(positions, dtype=np.float64)
    v = -np.broadcast_to(np.asarray(radius, dtype=np.float64), (pos.shape[0],))
    return centroid_field(pos, pos, v, R)


def zhu_bridson_grid(positions, radius, R, origin, dx, shape) -> np.ndarray:
    """Zhu–Bridson φ on the node grid, (ny, nx) float64."""
    pos = np.asarray(positions, dtype=np.float64)
    v = -np.broadcast_to(np.asarray(radius, dtype=np.float64), (pos.shape[0],))
    ny, nx = (int(s) for s in shape)
    return centroid_field(grid_nodes(origin, dx, shape), pos, v, R).reshape(ny, nx)
