"""A probe, not part of the product: would the distance to the nearest wall help the learned
surface? (design.md §12, its "Measured" paragraph: thin films against walls look like free surfaces.)

    python scripts/probe_wall_distance.py RUNS OTHER [--steps 6000] [--seed 0]

RUNS is a surface study's runs folder (`<out>/surface/runs`: the three training runs and the
`d0.014`, `d0.02`, `d0.028` test runs); OTHER is `scripts/other_domains.py --out`'s folder.
Fits two quick models of the proposed architecture on the training runs' dataset rows (every
6th of the first 600 frames; Adam, cosine schedule, the surface-weighted loss), one on the 12
invariant features and one with the particle's distance to the nearest wall or obstacle edge
(in d, clipped at 4) added, and prints the mean isoline distance (d) of each through the splat
on six runs (every 8th of the first 240 frames; the tracker's asked set, the clip elsewhere, no
depth cap, offset 0.033 d). The two fits share the seed, steps and rows.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch
from isotrack import _core
from isotrack.evaluate import surface_target
from isotrack.metrics import isoline_distance
from isotrack.models import build
from isotrack.simulate import open_run
from isotrack.tracker import Tracker, read_frame


def segments(f) -> np.ndarray:
    """The run's wall and obstacle edges, (S, 2, 2) in metres."""
    a = f.attrs
    x0, y0, x1, y1 = [float(v) for v in a["domain"]]
    segs = []
    if not bool(a["open"]):
        segs += [((x0, y0), (x1, y0)), ((x1, y0), (x1, y1)), ((x1, y1), (x0, y1)), ((x0, y1), (x0, y0))]
    for poly in json.loads(a["obstacles"]):
        segs += [(tuple(poly[i]), tuple(poly[(i + 1) % len(poly)])) for i in range(len(poly))]
    return np.array(segs, dtype=np.float64).reshape(-1, 2, 2)


def wall_dist(pos: np.ndarray, segs: np.ndarray, d: float) -> np.ndarray:
    """Each particle's distance to the nearest edge, in d, clipped at 4."""
    if len(segs) == 0:
        return np.full(len(pos), 4.0)
    a, b, p = segs[:, 0][None], segs[:, 1][None], pos[:, None]
    ab = b - a
    t = np.clip(((p - a) * ab).sum(-1) / (ab * ab).sum(-1), 0, 1)
    q = a + t[..., None] * ab
    return np.minimum(np.sqrt(((p - q) ** 2).sum(-1)).min(1) / d, 4.0)


def frame_arrays(fr):
    p = fr.params
    pos = np.asarray(fr.positions, np.float64)
    rho = np.asarray(fr.density, np.float32)
    feats = _core.invariant_features(pos, rho, np.asarray(fr.pressure, np.float32), p.d, p.h, p.rho0, p.k)
    return p, pos, np.asarray(fr.neighbors, np.int32), rho, feats


def rows(run: Path, stride: int):
    """The dataset's rows (the counts' rule) of every `stride`-th of the first 600 frames."""
    X, W, Y = [], [], []
    with open_run(run) as f:
        segs = segments(f)
        for k in range(0, min(int(f.attrs["frames_completed"]), 600), stride):
            fr = read_frame(f, k)
            p, pos, nb, _, feats = frame_arrays(fr)
            keep = _core.asked_particles(pos, nb, p.d, p.h)
            X.append(feats[keep])
            W.append(wall_dist(pos[keep], segs, p.d))
            Y.append(surface_target(fr)[keep])
    return np.concatenate(X), np.concatenate(W), np.concatenate(Y)


def fit(Xf: np.ndarray, y: np.ndarray, steps: int, seed: int):
    mean, std = Xf.mean(0), Xf.std(0) + 1e-12
    tm, ts = y.mean(), y.std()
    torch.manual_seed(seed)
    m = build("proposed", Xf.shape[1])
    opt = torch.optim.Adam(m.parameters(), lr=1e-3)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, steps)
    Xt = torch.from_numpy(((Xf - mean) / std).astype(np.float32))
    yt = torch.from_numpy(((y - tm) / ts).astype(np.float32))[:, None]
    w = torch.from_numpy((1.0 + 2.0 * (y > -1.5)).astype(np.float32))[:, None]
    g = torch.Generator().manual_seed(seed)
    for _ in range(steps):
        idx = torch.randint(0, len(Xt), (1024,), generator=g)
        opt.zero_grad()
        loss = (w[idx] * (m(Xt[idx]) - yt[idx]) ** 2).mean()
        loss.backward()
        opt.step()
        sched.step()

    def pred(Z):
        with torch.no_grad():
            return m(torch.from_numpy(((Z - mean) / std).astype(np.float32))).numpy()[:, 0] * ts + tm
    return pred


def score(run: Path, pred, wall: bool, offset: float) -> float:
    with open_run(run) as f:
        segs = segments(f)
        p0 = read_frame(f, 0).params
        tr, truth = Tracker(p0, method="splat"), Tracker(p0, method="centroid")
        ds = []
        for k in range(0, min(int(f.attrs["frames_completed"]), 240), 8):
            fr = read_frame(f, k)
            p, pos, nb, rho, feats = frame_arrays(fr)
            asked = _core.asked_particles(pos, nb, p.d, p.h, rho, p.rho0)
            Z = np.column_stack([feats, wall_dist(pos, segs, p.d)]) if wall else feats
            v = np.full(len(pos), -3.5)
            v[asked] = np.maximum(pred(Z[asked]), -3.5)
            lines = tr.frame(fr, phi=False, truth=False, phi_hat=v, offset_c=offset).learned
            ds.append(isoline_distance(lines, truth.frame(fr, phi=False).truth, p.d)[0])
    return float(np.mean(ds))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", type=Path)
    ap.add_argument("other", type=Path)
    ap.add_argument("--steps", type=int, default=6000)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(argv)
    torch.set_num_threads(2)
    data = [rows(a.runs / f"{s}.h5", 6) for s in ("train", "train_columns", "train_drops")]
    X, Wd, Y = (np.concatenate([d[i] for d in data]) for i in range(3))
    models = {"12 features": (fit(X, Y, a.steps, a.seed), False),
              "12 + wall distance": (fit(np.column_stack([X, Wd]), Y, a.steps, a.seed), True)}
    tests = [a.other / "tall_tank_0.028.h5", a.other / "tall_tank_0.02.h5", a.other / "wide_tank_0.028.h5",
             a.runs / "d0.028" / "dam_break.h5", a.runs / "d0.02" / "bunny.h5", a.runs / "d0.014" / "pool_mouse.h5"]
    for name, (pred, wall) in models.items():
        print(name + ": " + ", ".join(f"{r.parent.name}/{r.stem} {score(r, pred, wall, 0.033):.4f}" for r in tests),
              flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
