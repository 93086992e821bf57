"""How far the learned isolines the tracker draws (the splat on the band's tiles) lie from the
contour of the whole splat field, on test scenes at several spacings (design.md §12):

    python scripts/band_exactness.py [MODEL] [--frames 30,90,150]

Prints, per scene and spacing, the largest Hausdorff distance (in d) over the frames; 0 means
the narrow band's gate is exact there.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import isotrack
from isotrack.metrics import isoline_distance
from isotrack.scenes import TEST_SCENES
from isotrack.surface_study import SPACINGS


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("model", nargs="?", type=Path, default=isotrack.DEFAULT_MODEL)
    ap.add_argument("--frames", default="30,90,150", help="frame indices")
    a = ap.parse_args(argv)
    frames = sorted(int(f) for f in a.frames.split(","))
    model = isotrack.load_model(a.model)
    worst = 0.0
    for spacing in SPACINGS:
        for scene in TEST_SCENES:
            sim = isotrack.Simulation.from_scene(scene, spacing=spacing, kernel="wendland")
            tr = isotrack.Tracker(sim.params, model)
            origin, dx, _ = tr.grid
            h, done = 0.0, 0
            for k in frames:
                sim.step_frame(k - done)
                done = k
                out = tr.frame(sim, phi=False, truth=False, fields=True)
                whole = isotrack.isolines(out.learned_field, origin, dx)
                h = max(h, isoline_distance(out.learned, whole, sim.params.d)[1])
            worst = max(worst, h)
            print(f"d = {spacing:g} m  {scene}: band vs whole field, Hausdorff {h:.3g} d over frames {frames}",
                  flush=True)
    print(f"worst {worst:.3g} d")
    return 0


if __name__ == "__main__":
    sys.exit(main())
