"""The learned surface in domains unlike the test scenes' 2 m x 1 m tank (design.md §12):

    python scripts/other_domains.py [MODEL ...] [--scenes A,B] [--spacings D,D] [--solver S]
                                    [--frames 240] [--out DIR]

Four scenes written here, not built in: `wide_tank` (3.6 m x 1.2 m, its origin at (-3, 5): a
low column collapsing into a shallow pool with a step), `tall_tank` (0.8 m x 1.6 m: a high
column falling over a ledge onto the floor), and two thin, splashing flows written for a new
user's check (session 20): `funnel` (water draining through a V-shaped funnel) and `boulder` (a
slab sloshing over a round boulder, origin at (10, -2)). By default the first two at d = 0.014,
0.02 and 0.028 m with the default physics (WCSPH); session 20's check is `--scenes
funnel,boulder --spacings 0.017,0.024 --frames 200`, once with `--solver wcsph`, once with
`--solver pbf` (and, session 24, `--solver flip`). Prints, per scene and spacing, the mean isoline distance (in d) and IoU of the
models (mean and min-max over the MODEL files; default: the built-in model) beside the best
constant and the exact target through the same splat, fitted as the study fits them, over
every 8th frame. Runs are named `<scene>_<d>.h5`, `<scene>_<d>_<solver>.h5` for PBF and FLIP.
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

import isotrack
import isotrack.scenes
import numpy as np
from isotrack.evaluate import constant_predictor, exact_surface_predictor, model_predictor, scene_metrics
from isotrack.simulate import simulate_to_h5

SCENES = {
    "wide_tank": """name = "wide_tank"
description = "A wide, shallow tank far from the origin: a low column collapses into a pool with a step."
spacing = 0.02
frames = 240
[domain]
min = [-3.0, 5.0]
max = [0.6, 6.2]
[[fluid]]
rect = { min = [-3.0, 5.0], max = [-2.4, 5.6] }
[[fluid]]
rect = { min = [-2.4, 5.0], max = [0.6, 5.12] }
[[obstacle]]
polygon = [[-0.6, 5.0], [-0.2, 5.0], [-0.2, 5.25], [-0.6, 5.25]]
""",
    "tall_tank": """name = "tall_tank"
description = "A narrow, tall tank: a high column falls over a ledge."
spacing = 0.02
frames = 240
[domain]
min = [0.0, 0.0]
max = [0.8, 1.6]
[[fluid]]
rect = { min = [0.0, 0.6], max = [0.3, 1.3] }
[[obstacle]]
polygon = [[0.0, 0.0], [0.4, 0.0], [0.4, 0.55], [0.0, 0.55]]
""",
    "funnel": """name = "funnel"
description = "Water drains through a V-shaped funnel onto the floor."
spacing = 0.02
frames = 200
[domain]
min = [0.0, 0.0]
max = [1.2, 1.4]
[[fluid]]
rect = { min = [0.25, 0.95], max = [0.95, 1.3] }
[[obstacle]]
polygon = [[0.0, 0.9], [0.52, 0.55], [0.55, 0.58], [0.0, 0.95]]
[[obstacle]]
polygon = [[1.2, 0.9], [0.68, 0.55], [0.65, 0.58], [1.2, 0.95]]
""",
    "boulder": """name = "boulder"
description = "A slab of water sloshes over a round boulder in a long low tank."
spacing = 0.02
frames = 200
[domain]
min = [10.0, -2.0]
max = [12.5, -1.2]
[[fluid]]
rect = { min = [10.0, -2.0], max = [10.5, -1.45] }
[[fluid]]
circle = { center = [11.6, -1.5], radius = 0.08 }
velocity = [-1.5, 0.0]
[[obstacle]]
polygon = [[11.0, -2.0], [11.1, -1.86], [11.25, -1.82], [11.4, -1.86], [11.5, -2.0]]
""",
}
DEFAULT_SCENES = ("wide_tank", "tall_tank")
SPACINGS = (0.014, 0.02, 0.028)
SUMMARY = Path(__file__).resolve().parents[1] / "docs" / "results" / "full" / "surface" / "summary.json"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("models", nargs="*", type=Path, default=[isotrack.DEFAULT_MODEL])
    ap.add_argument("--scenes", default=",".join(DEFAULT_SCENES), help=f"of {', '.join(SCENES)}")
    ap.add_argument("--spacings", default=",".join(f"{d:g}" for d in SPACINGS))
    ap.add_argument("--solver", choices=isotrack.scenes.SOLVERS, default="wcsph")
    ap.add_argument("--frames", type=int, default=240)
    ap.add_argument("--out", type=Path, default=None, help="where the runs go (default: a temporary folder)")
    a = ap.parse_args(argv)
    scenes = [x.strip() for x in a.scenes.split(",") if x.strip()]
    unknown = [x for x in scenes if x not in SCENES]
    if unknown:
        ap.error(f"unknown scene(s) {', '.join(unknown)}; choose from {', '.join(SCENES)}")
    try:
        spacings = [float(x) for x in a.spacings.split(",")]
    except ValueError:
        ap.error(f"--spacings must be comma-separated numbers, got {a.spacings!r}")
    if not all(0 < d < 1 for d in spacings):
        ap.error(f"--spacings must be positive lengths in metres below 1, got {a.spacings!r}")
    tag = "" if a.solver == "wcsph" else f"_{a.solver}"
    # The baselines as the study fitted them on the training frames.
    base = json.loads(SUMMARY.read_text())["baselines"]
    const = constant_predictor(base["constant"]["value_d"], target="surface_distance")
    const.offset_c = base["constant"]["offset_c_d"]
    exact = exact_surface_predictor()
    exact.offset_c = base["exact"]["offset_c_d"]
    preds = [const, exact] + [model_predictor(f"model#{k}", p) for k, p in enumerate(a.models)]
    with tempfile.TemporaryDirectory() as tmp:
        out = a.out or Path(tmp)
        out.mkdir(parents=True, exist_ok=True)
        for name in scenes:
            toml = out / f"{name}.toml"
            toml.write_text(SCENES[name])
            for sp in spacings:
                run = simulate_to_h5(toml, out / f"{name}_{sp:g}{tag}.h5", frames=a.frames, spacing=sp,
                                     progress=False, resume=True, solver=a.solver)
                r = scene_metrics(run, preds, a.frames, 8)
                dist = [x["mean_dist_mean_d"] for x in r]
                iou = [x["iou_mean"] for x in r]
                m = dist[2:]
                print(f"{name} d = {sp:g} m{tag}: model {np.mean(m):.3f} d [{min(m):.3f}-{max(m):.3f}], "
                      f"constant {dist[0]:.3f} ({dist[0] / np.mean(m):.2f}x), exact {dist[1]:.3f}; "
                      f"IoU model {np.mean(iou[2:]):.4f}, constant {iou[0]:.4f}, exact {iou[1]:.4f}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
