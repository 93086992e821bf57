"""Soak test (issue 8): every built-in scene at 10x its particle count for many time steps
with a live mouse drag swept back and forth through the fluid at the speed cap.

Checks, per scene: no NaN or inf anywhere, no particle outside the domain, the mean density
error |rho/rho0 - 1| of interior particles (N >= 18 neighbors, a full lattice has 20)
below 5 % at every sample after the warm-up, and resident memory flat (VmRSS growth below
5 % between the end of the warm-up and the end of the run). The warm-up (default 2000
steps, about 0.12 s simulated at 10x) is excluded because a jittered start (the `train`
scene, jitter 0.1 d) rings acoustically: its interior density error peaks near 15 % around
step 900 and falls below 2 % by step 2100, with or without the drag; the table shows that
start-up peak separately. Prints a table; exits non-zero when a check fails.

    .venv/bin/python scripts/soak.py                 # 20 000 steps per scene (minutes each)
    .venv/bin/python scripts/soak.py --steps 2000 --scenes dam_break,bunny

Too slow for `make test`.
"""

from __future__ import annotations

import argparse
import math
import sys
import time

import isotrack
import numpy as np

INTERIOR_NEIGHBORS = 18
DENSITY_LIMIT = 0.05
RSS_LIMIT = 0.05


def rss_kib() -> int:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    raise RuntimeError("no VmRSS in /proc/self/status")


class Sweep:
    """A drag target moving back and forth along x at `speed` m/s, at the height of the
    fluid's lower quarter (updated as the fluid moves), inside the domain."""

    def __init__(self, domain, speed: float, margin: float):
        self.x0, self.y0, self.x1, self.y1 = domain
        self.margin = margin
        self.speed = speed
        self.x = self.x0 + margin
        self.dir = 1.0
        self.y = 0.5 * (self.y0 + self.y1)

    def advance(self, dt: float) -> tuple[float, float]:
        lo, hi = self.x0 + self.margin, self.x1 - self.margin
        self.x += self.dir * self.speed * dt
        if self.x > hi:
            self.x, self.dir = hi - (self.x - hi), -1.0
        elif self.x < lo:
            self.x, self.dir = lo + (lo - self.x), 1.0
        return self.x, self.y

    def follow(self, positions: np.ndarray) -> None:
        q = float(np.quantile(positions[:, 1], 0.25))
        self.y = min(max(q, self.y0 + self.margin), self.y1 - self.margin)


def soak(scene: str, steps: int, factor: float, samples: int, warmup: int, seed: int = 0) -> dict:
    base = isotrack.Simulation.from_scene(scene)
    d0 = base.params.d
    del base
    sim = isotrack.Simulation.from_scene(scene, spacing=d0 / math.sqrt(factor), seed=seed)
    p = sim.params
    n = len(sim)
    x0, y0, x1, y1 = p.domain
    radius = 0.1 * min(x1 - x0, y1 - y0)
    sweep = Sweep(p.domain, p.drag_speed_cap, margin=radius)
    every = max(1, steps // samples)
    warmup = min(warmup, steps // 2)
    rss_warm = None
    worst = {"density_err": 0.0, "startup_err": 0.0, "outside": 0, "nonfinite": 0}
    rss_series = []
    t0 = time.perf_counter()
    fail = []
    for k in range(1, steps + 1):
        sim.set_drag(*sweep.advance(max(sim.last_dt, 0.0) if k > 1 else 0.0))
        sim.step()
        p = sim.params
        if k % every == 0 or k == steps:
            pos = sim.positions
            arrays = (pos, sim.velocities, sim.density, sim.pressure)
            bad = sum(int(np.count_nonzero(~np.isfinite(a))) for a in arrays)
            out = int(np.count_nonzero((pos[:, 0] < x0) | (pos[:, 0] > x1)
                                       | (pos[:, 1] < y0) | (pos[:, 1] > y1)))
            interior = sim.neighbors >= INTERIOR_NEIGHBORS
            rel = np.abs(sim.density[interior] / p.rho0 - 1.0)
            err = float(np.mean(rel)) if rel.size else 0.0
            key = "density_err" if k >= warmup else "startup_err"
            worst[key] = max(worst[key], err)
            worst["outside"] = max(worst["outside"], out)
            worst["nonfinite"] = max(worst["nonfinite"], bad)
            sweep.follow(pos)
            rss = rss_kib()
            rss_series.append(rss)
            if rss_warm is None and k >= warmup:
                rss_warm = rss
            if bad:
                fail.append(f"step {k}: {bad} non-finite values")
                break
    wall = time.perf_counter() - t0
    rss_end = rss_series[-1]
    growth = (rss_end - rss_warm) / rss_warm if rss_warm else 0.0
    if worst["outside"]:
        fail.append(f"{worst['outside']} particles outside the domain")
    if worst["density_err"] >= DENSITY_LIMIT:
        fail.append(f"interior density error {worst['density_err']:.3%}")
    if growth >= RSS_LIMIT:
        fail.append(f"RSS grew {growth:.1%}")
    return {
        "scene": scene, "particles": n, "d": p.d, "steps": k, "sim_time": sim.time,
        "wall_s": wall, "ms_per_step": 1e3 * wall / k, "density_err": worst["density_err"],
        "startup_err": worst["startup_err"], "warmup": warmup,
        "outside": worst["outside"], "nonfinite": worst["nonfinite"],
        "rss_warm_mib": (rss_warm or rss_end) / 1024, "rss_end_mib": rss_end / 1024,
        "rss_max_mib": max(rss_series) / 1024, "rss_growth": growth, "fail": fail,
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--steps", type=int, default=20_000)
    ap.add_argument("--factor", type=float, default=10.0, help="particle-count multiplier")
    ap.add_argument("--samples", type=int, default=40, help="checks per scene")
    ap.add_argument("--warmup", type=int, default=2000,
                    help="steps before the density and memory checks start (at most half)")
    ap.add_argument("--scenes", default=",".join(isotrack.builtin_names()))
    args = ap.parse_args(argv)
    rows = []
    hdr = (f"| {'scene':16s} | particles | d (mm) | steps | sim t (s) | ms/step | "
           "start-up peak |ρ/ρ0−1| | max after warm-up | outside | non-finite | "
           "RSS warm→end (MiB) | RSS growth | result |")
    print(hdr)
    print("|" + "|".join("---" for _ in range(13)) + "|")
    for scene in args.scenes.split(","):
        r = soak(scene, args.steps, args.factor, args.samples, args.warmup)
        rows.append(r)
        print(f"| {r['scene']:16s} | {r['particles']:9d} | {1e3 * r['d']:6.2f} | {r['steps']:5d} | "
              f"{r['sim_time']:9.2f} | {r['ms_per_step']:7.2f} | {r['startup_err']:6.2%} | "
              f"{r['density_err']:6.2%} | "
              f"{r['outside']:7d} | {r['nonfinite']:10d} | "
              f"{r['rss_warm_mib']:7.1f} → {r['rss_end_mib']:7.1f} | {r['rss_growth']:+9.2%} | "
              f"{'ok' if not r['fail'] else 'FAIL: ' + '; '.join(r['fail'])} |", flush=True)
    return 1 if any(r["fail"] for r in rows) else 0


if __name__ == "__main__":
    sys.exit(main())
