"""Measure a candidate reconstruction against the shipped splat (design.md §12), in numpy:
each gated particle draws its disc of radius `−s_i + M` (units of d) cut by the line tangent
to its predicted surface point along its outward normal (the normalised colour gradient
`Σ_j (1 − r/h)² (x_i − x_j)/r` within `h`; where it is weaker than 0.5 the plain disc), instead
of the disc of radius `−s_i`, so the discs' scallops fill while their tops stay on the surface.
Deep particles keep their core. Prints the mean isoline distance (d) and IoU against the
Zhu–Bridson truth of the exact target and of the shipped model (its tracker values, the depth
cap included), each drawn both ways, on every `--stride`-th of the first 120 frames of a run:

    python scripts/probe_oriented_splat.py RUN.h5 [RUN.h5 ...] [--margin 0.2] [--stride 8]

A run is a file of `isotrack simulate` (e.g. a surface study's `surface/runs/d0.028/dam_break.h5`).
The plain-disc rows reproduce the tracker's figures (a check of this script); it is a slow
per-particle loop, for measuring, not for drawing.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import isotrack
import numpy as np
from isotrack import _core
from isotrack.evaluate import exact_surface_predictor, model_predictor
from isotrack.metrics import iou, isoline_distance
from isotrack.simulate import open_run
from isotrack.surface_study import MODEL
from isotrack.tracker import Tracker, read_frame
from scipy.spatial import cKDTree

GATE = _core.SURFACE_GATE
CORE, BAND = 1.5, 1.0  # the splat's core and clamp (surface.rs CORE, BAND; units of d)


def outward_normals(x: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    """Unit colour-gradient normals and whether each is strong enough to use."""
    pairs = cKDTree(x).query_pairs(h, output_type="ndarray")
    g = np.zeros_like(x)
    if len(pairs):
        r = x[pairs[:, 0]] - x[pairs[:, 1]]
        dist = np.linalg.norm(r, axis=1)
        w = ((1 - dist / h) ** 2)[:, None] * r / np.maximum(dist, 1e-12)[:, None]
        np.add.at(g, pairs[:, 0], w)
        np.add.at(g, pairs[:, 1], -w)
    gn = np.linalg.norm(g, axis=1)
    return g / np.maximum(gn, 1e-12)[:, None], gn > 0.5


def field(x, s, d, h, origin, dx, shape, margin: float | None) -> np.ndarray:
    """The union of the particles' shapes on the grid, metres; `margin` None: plain discs."""
    ny, nx = shape
    phi = np.full(shape, BAND * d)
    n, ok = outward_normals(x, h)
    for i in range(len(x)):
        si = s[i]
        gated = si >= -GATE
        patch = margin is not None and gated and ok[i]
        reach = ((-si + margin) if patch else (BAND - si if gated else CORE)) * d
        j0 = int(max(0, np.ceil((x[i, 1] - reach - origin[1]) / dx)))
        j1 = int(min(ny - 1, np.floor((x[i, 1] + reach - origin[1]) / dx)))
        i0 = int(max(0, np.ceil((x[i, 0] - reach - origin[0]) / dx)))
        i1 = int(min(nx - 1, np.floor((x[i, 0] + reach - origin[0]) / dx)))
        if j1 < j0 or i1 < i0:
            continue
        gx, gy = np.meshgrid(origin[0] + dx * np.arange(i0, i1 + 1), origin[1] + dx * np.arange(j0, j1 + 1))
        rx, ry = gx - x[i, 0], gy - x[i, 1]
        dist = np.sqrt(rx * rx + ry * ry)
        t = dist + si * d
        if patch:
            t = np.maximum(rx * n[i, 0] + ry * n[i, 1] + si * d, dist - (-si + margin) * d)
        t = np.where(dist <= reach, t, np.inf)
        sub = phi[j0:j1 + 1, i0:i1 + 1]
        np.minimum(sub, t, out=sub)
    return phi


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", type=Path)
    ap.add_argument("--margin", type=float, default=0.2, help="M, units of d")
    ap.add_argument("--stride", type=int, default=8)
    a = ap.parse_args(argv)
    model = model_predictor(MODEL, Path(isotrack.DEFAULT_MODEL))
    exact = exact_surface_predictor()
    for run in a.runs:
        with open_run(run) as f:
            n = min(120, int(f.attrs["frames_completed"]))
            values = {"exact": (exact.predict(f, n), 0.0), "model": (model.predict(f, n), model.offset_c)}
            tc = Tracker(read_frame(f, 0).params, method="centroid")
            origin, dx, shape = tc.grid
            scores: dict[tuple[str, str], list[tuple[float, float]]] = {}
            for k in range(0, n, a.stride):
                fr = read_frame(f, k)
                p = fr.params
                x = np.asarray(fr.positions, dtype=np.float64)
                truth = tc.frame(fr, phi=False, fields=True)
                for name, (s, c) in values.items():
                    for shape_name, margin in (("disc", None), ("oriented", a.margin)):
                        ph = field(x, s[k] + c, p.d, p.h, origin, dx, shape, margin)
                        lines = isotrack.isolines(ph, origin, dx)
                        scores.setdefault((name, shape_name), []).append(
                            (isoline_distance(lines, truth.truth, p.d)[0], iou(ph, truth.truth_field)))
        for (name, shape_name), v in scores.items():
            v = np.asarray(v)
            print(f"{run}: {name:5s} {shape_name:8s} distance {v[:, 0].mean():.4f} d  IoU {v[:, 1].mean():.4f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
