"""Evaluation metrics of design.md §2: RMSE, isoline distance (symmetric mean and Hausdorff,
in units of d), inside-region IoU and flicker. numpy + scipy (cKDTree)."""

from __future__ import annotations

import numpy as np


def rmse(phi: np.ndarray, phi_hat: np.ndarray) -> float:
    """sqrt(mean((φ_i − φ̂_i)²)) over the particles of a frame (metres)."""
    d = np.asarray(phi, np.float64) - np.asarray(phi_hat, np.float64)
    return float(np.sqrt(np.mean(d * d))) if d.size else 0.0


def _samples(lines, step: float) -> np.ndarray:
    """Points along polylines, at most `step` apart."""
    pts = []
    for ln in lines:
        ln = np.asarray(ln, np.float64)
        if len(ln) == 1:
            pts.append(ln)
            continue
        seg = np.diff(ln, axis=0)
        lens = np.linalg.norm(seg, axis=1)
        for a, s, L in zip(ln[:-1], seg, lens, strict=True):
            k = max(1, int(np.ceil(L / step)))
            t = np.arange(k)[:, None] / k
            pts.append(a + t * s)
        pts.append(ln[-1:])
    return np.vstack(pts) if pts else np.zeros((0, 2))


def isoline_distance(lines_a, lines_b, d: float, step: float | None = None) -> tuple[float, float]:
    """(symmetric mean closest-point distance, symmetric Hausdorff) between two sets of
    polylines, in units of d. Both empty: (0, 0); one empty: (inf, inf)."""
    from scipy.spatial import cKDTree

    step = step or 0.1 * d
    a, b = _samples(lines_a, step), _samples(lines_b, step)
    if len(a) == 0 and len(b) == 0:
        return 0.0, 0.0
    if len(a) == 0 or len(b) == 0:
        return float("inf"), float("inf")
    dab = cKDTree(b).query(a)[0]
    dba = cKDTree(a).query(b)[0]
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
