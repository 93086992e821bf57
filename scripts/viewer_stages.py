"""The viewer's surface stages per frame: the six separate calls it used to make against one
`Tracker.frame`, alternated in one process on developed dam-break frames (median of 30).

    python scripts/viewer_stages.py docs/results/full/models/proposed.safetensors
"""

from __future__ import annotations

import sys
import time

import isotrack
import numpy as np
from isotrack import bench


def main(model_path: str) -> None:
    model = isotrack.load_model(model_path)
    for n in (1500, 10_000):
        sim = bench.developed(n)
        p = sim.params
        tr = isotrack.Tracker(sim.params, model)
        origin, dx, shape = tr.grid

        def separate(sim=sim, p=p, origin=origin, dx=dx, shape=shape):
            pos = sim.positions
            phi = isotrack.zhu_bridson_particles(pos, p.radius, p.r_zb)
            truth = isotrack.isolines(
                isotrack.zhu_bridson_grid(pos, p.radius, p.r_zb, origin, dx, shape), origin, dx)
            field = isotrack.reconstruct_grid(pos, model.predict(sim), p.radius, p.r_zb, origin, dx,
                                              shape, offset_c=model.offset_c)
            return phi, truth, isotrack.isolines(field, origin, dx)

        def tracked(sim=sim, tr=tr):
            out = tr.frame(sim)
            return out.phi, out.truth, out.learned

        a, b = separate(), tracked()
        assert np.array_equal(a[0], b[0]) and len(a[1]) == len(b[1]) and len(a[2]) == len(b[2])
        times: dict[str, list[float]] = {"separate": [], "tracker": []}
        for _ in range(30):
            for name, fn in (("separate", separate), ("tracker", tracked)):
                t0 = time.perf_counter()
                fn()
                times[name].append(time.perf_counter() - t0)
        s, t = (1e3 * float(np.median(times[k])) for k in ("separate", "tracker"))
        print(f"{len(sim)} particles: separate calls {s:.3f} ms, Tracker.frame {t:.3f} ms ({s / t:.2f}x)")


if __name__ == "__main__":
    main(sys.argv[1])
