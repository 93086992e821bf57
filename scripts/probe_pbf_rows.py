"""A probe, not part of the product: would the learned surface gain from training rows of
position-based-fluid frames (the viewer's solver) beside the WCSPH ones it is trained on?
(design.md §12, its "Measured" paragraph.)

    python scripts/probe_pbf_rows.py RUNS [--steps 6000] [--seeds 0,1] [--other DIR]

RUNS is a surface study's runs folder (`<out>/surface/runs`: the three training runs, the
`d0.02` and `pbf` test runs). The three training scenes are simulated here with PBF (600
frames, d = 0.02 m, into RUNS/pbf_train). Per seed, three quick fits of the proposed net as
`scripts/probe_wall_distance.py` fits them (the same rows' rule, loss, schedule and steps):
one on the WCSPH rows (every 6th of the first 600 frames of each training run), one on those
and the PBF runs' rows alike, and as a control for the count of rows one on the WCSPH rows of
every 3rd frame (about as many as the two solvers' together); each scored through the splat on
the five PBF test runs and three WCSPH runs at d = 0.02 m (every 8th of the first 240 frames),
and on every `*_pbf.h5` in `--other` when given. Prints the mean isoline distance (d) per run.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from isotrack.simulate import simulate_to_h5  # noqa: E402
from probe_wall_distance import fit, rows, score  # noqa: E402  (the shared quick fit)

TRAIN = ("train", "train_columns", "train_drops")
TESTS = ("dam_break", "double_dam_break", "falling_water", "bunny", "pool_mouse")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", type=Path)
    ap.add_argument("--steps", type=int, default=6000)
    ap.add_argument("--seeds", default="0,1")
    ap.add_argument("--other", type=Path, default=None)
    a = ap.parse_args(argv)
    torch.set_num_threads(2)
    (a.runs / "pbf_train").mkdir(exist_ok=True)
    pbf_runs = [simulate_to_h5(s, a.runs / "pbf_train" / f"{s}.h5", frames=600, progress=False, resume=True,
                               solver="pbf") for s in TRAIN]
    wc = [rows(a.runs / f"{s}.h5", 6) for s in TRAIN]
    wc3 = [rows(a.runs / f"{s}.h5", 3) for s in TRAIN]
    pb = [rows(r, 6) for r in pbf_runs]
    Xw, Yw = np.concatenate([r[0] for r in wc]), np.concatenate([r[2] for r in wc])
    Xp, Yp = np.concatenate([r[0] for r in pb]), np.concatenate([r[2] for r in pb])
    X3, Y3 = np.concatenate([r[0] for r in wc3]), np.concatenate([r[2] for r in wc3])
    print(f"rows: WCSPH {len(Yw)} (every 3rd frame {len(Y3)}), PBF {len(Yp)}", flush=True)
    groups = {"PBF test runs": [a.runs / "pbf" / f"{s}.h5" for s in TESTS],
              "WCSPH d = 0.02": [a.runs / "d0.02" / f"{s}.h5" for s in ("dam_break", "bunny", "pool_mouse")]}
    if a.other is not None:
        groups["other PBF runs"] = sorted(a.other.glob("*_pbf.h5"))
    fits = {"WCSPH rows": (Xw, Yw), "WCSPH rows of every 3rd frame": (X3, Y3),
            "WCSPH + PBF rows": (np.concatenate([Xw, Xp]), np.concatenate([Yw, Yp]))}
    for seed in [int(s) for s in a.seeds.split(",")]:
        for name, (X, Y) in fits.items():
            pred = fit(X, Y, a.steps, seed)
            parts = []
            for g, runs in groups.items():
                s = [score(r, pred, False, 0.033) for r in runs]
                parts.append(f"{g} {np.mean(s):.4f} (" + ", ".join(f"{r.stem} {v:.4f}" for r, v in zip(runs, s, strict=True)) + ")")
            print(f"seed {seed}, {name}: " + "; ".join(parts), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
