"""Evaluation metrics of design.md §2: RMSE, isoline distance (symmetric mean and Hausdorff,
in units of d), inside-region IoU and flicker. numpy; the nearest-sample distances in Rust
(`_core.nearest_distances`, a grid search in parallel: the evaluation's hot loop)."""

from __future__ import annotations

import numpy as np


def rmse(phi: np.ndarray, phi_hat: np.ndarray) -> float:
    """sqrt(mean((φ_i − φ̂_i)²)) over the particles of a frame (metres)."""
    d = np.asarray(phi, np.float64) - np.asarray(phi_hat, np.float64)
    return float(np.sqrt(np.mean(d * d))) if d.size else 0.0


def _samples(lines, step: float) -> np.ndarray:
    """Points along polylines, at most `step` apart: each segment `a → b` gives
    `a + (j / k)(b − a)`, `j = 0 … k − 1`, `k = max(1, ⌈|b − a| / step⌉)`, and each line its
    last point (a one-point line gives its point)."""
    lines = [np.asarray(ln, np.float64).reshape(-1, 2) for ln in lines]
    lines = [ln for ln in lines if len(ln)]
    if not lines:
        return np.zeros((0, 2))
    pts = np.concatenate(lines)
    ends = np.cumsum([len(ln) for ln in lines]) - 1
    # Segment starts: every point but each line's last.
    first = np.ones(len(pts), bool)
    first[ends] = False
    start = pts[:-1][first[:-1]]
    seg = pts[1:][first[:-1]] - start
    k = np.maximum(1, np.ceil(np.linalg.norm(seg, axis=1) / step)).astype(np.int64)
    which = np.repeat(np.arange(len(k)), k)
    j = np.arange(len(which)) - np.repeat(np.cumsum(k) - k, k)
    along = start[which] + (j / k[which])[:, None] * seg[which]
    # Each line's samples, then its last point, in line order.
    seg_line = np.searchsorted(ends, np.flatnonzero(first[:-1]))
    sample_line = np.concatenate([seg_line[which], np.arange(len(lines))])
    order = np.argsort(sample_line, kind="stable")
    return np.concatenate([along, pts[ends]])[order]


def isoline_distance(lines_a, lines_b, d: float, step: float | None = None) -> tuple[float, float]:
    """(symmetric mean closest-point distance, symmetric Hausdorff) between two sets of
    polylines, in units of d. Both empty: (0, 0); one empty: (inf, inf)."""
    from ._core import nearest_distances

    step = step or 0.1 * d
    a, b = _samples(lines_a, step), _samples(lines_b, step)
    if len(a) == 0 and len(b) == 0:
        return 0.0, 0.0
    if len(a) == 0 or len(b) == 0:
        return float("inf"), float("inf")
    dab = nearest_distances(a, b, 4 * step)
    dba = nearest_distances(b, a, 4 * step)
    mean = 0.5 * (dab.mean() + dba.mean())
    haus = max(dab.max(), dba.max())
    return float(mean / d), float(haus / d)


def iou(field_a: np.ndarray, field_b: np.ndarray) -> float:
    """IoU of the inside regions (φ < 0) of two grid fields; 1 when both are empty."""
    ia, ib = field_a < 0, field_b < 0
    union = np.logical_or(ia, ib).sum()
    return float(np.logical_and(ia, ib).sum() / union) if union else 1.0


def flicker(learned_fields, truth_fields) -> float:
    """Mean over t of |IoU(t, t+1)_learned − IoU(t, t+1)_truth|."""
    vals = [
        abs(iou(learned_fields[t], learned_fields[t + 1]) - iou(truth_fields[t], truth_fields[t + 1]))
        for t in range(len(learned_fields) - 1)
    ]
    return float(np.mean(vals)) if vals else 0.0
