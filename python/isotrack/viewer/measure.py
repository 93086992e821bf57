"""Measure the viewer end to end: `python -m isotrack.viewer.measure`.

For each resolution, starts the server on 127.0.0.1 (ephemeral port), opens the page in
headless Chromium (Playwright, /usr/bin/chromium by default) and reads `window.isotrackStats`
over a window of wall-clock time. Prints, per resolution: particles, the FPS the page
sustains (frames drawn per second), frames received per second, bytes per frame on the wire,
the server's mean milliseconds per stage, the page's ms per draw and the draw-only ceiling
(1000 / ms per draw). The model is `isotrack view`'s: the built-in learned surface unless
--model names another ('none': the ground truth alone). Needs the `dev` extra (playwright).
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

import numpy as np

from .server import SOLVER_CHOICES, VIEWER_SOLVER, BackgroundServer, create_app, model_arg, solver_arg

CHROMIUM_ARGS = ["--headless=new", "--no-sandbox", "--disable-gpu",
                 "--disable-background-networking", "--disable-component-update",
                 "--disable-sync", "--no-first-run"]
STAGES = ["simulation", "inference", "reconstruction", "contouring", "ground truth", "encode"]


def measure_one(browser, scene: str, spacing: float | None, model: Path | None, seconds: float,
                warmup: float, solver: str | None = None, truth: bool = True) -> dict:
    app = create_app(scene, model=model, spacing=spacing, solver=solver)
    with BackgroundServer(app) as srv:
        page = browser.new_page(viewport={"width": 1280, "height": 800})
        try:
            page.goto(srv.url)
            page.wait_for_selector("body[data-ready]", timeout=120_000)
            if not truth:  # as a user unticks the box: the server then skips the ground truth
                page.uncheck("#show-truth")
            time.sleep(warmup)
            get = "() => JSON.parse(JSON.stringify(window.isotrackStats))"
            s0, t0 = page.evaluate(get), time.monotonic()
            ms = []
            while time.monotonic() - t0 < seconds:
                time.sleep(0.25)
                s = page.evaluate(get)
                if s["ms"]:
                    ms.append([s["ms"][k] for k in STAGES])
            s1, t1 = page.evaluate(get), time.monotonic()
            draw_ms = page.evaluate("() => window.isotrackBenchDraw(20)")
        finally:
            page.close()
    frames = s1["framesReceived"] - s0["framesReceived"]
    return {
        "scene": scene, "n": s1["n"], "fps": (s1["framesDrawn"] - s0["framesDrawn"]) / (t1 - t0),
        "receive_fps": frames / (t1 - t0),
        "bytes_per_frame": (s1["bytesReceived"] - s0["bytesReceived"]) / max(frames, 1),
        "ms": dict(zip(STAGES, np.mean(ms, axis=0) if ms else [math.nan] * 6, strict=True)),
        "draw_ms": draw_ms,
    }


def register(subparsers) -> None:
    """Add `isotrack view-measure` to the CLI (cli.py's `_EXTRA`)."""
    from isotrack.cliargs import positive_float, spacing_list

    p = subparsers.add_parser("view-measure", description=__doc__,
                              formatter_class=argparse.RawDescriptionHelpFormatter,
                              help="frames per second of the viewer in headless Chromium")
    p.add_argument("--scene", default="pool_mouse")
    p.add_argument("--spacings", type=spacing_list, default=f"default,{0.02 / math.sqrt(7):.6f}",
                   help="comma-separated particle spacings in metres ('default': the scene's)")
    p.add_argument("--model", default="default",
                   help="model file; 'default' (the default): the built-in learned surface, as `isotrack "
                        "view`; 'none': no model")
    p.add_argument("--seconds", type=positive_float, default=8.0,
                   help="measuring window per resolution")
    p.add_argument("--warmup", type=positive_float, default=2.0, help="seconds before measuring")
    p.add_argument("--solver", choices=SOLVER_CHOICES, default=VIEWER_SOLVER,
                   help=f"time integrator (default {VIEWER_SOLVER}, as `isotrack view`; 'scene': "
                        "the scene's own)")
    p.add_argument("--hide-truth", action="store_true",
                   help="untick the page's ground-truth isoline (the server then skips it)")
    p.add_argument("--chromium", default="/usr/bin/chromium")
    p.set_defaults(func=measure)


def measure(args) -> int:
    from playwright.sync_api import sync_playwright

    spacings = args.spacings
    rows = []
    model = model_arg(args.model)
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=args.chromium, args=CHROMIUM_ARGS)
        try:
            for sp in spacings:
                rows.append(measure_one(browser, args.scene, sp, model, args.seconds,
                                        args.warmup, solver_arg(args.solver),
                                        truth=not args.hide_truth))
                r = rows[-1]
                print(f"{r['scene']} N={r['n']}: page {r['fps']:.2f} FPS "
                      f"(received {r['receive_fps']:.2f}/s), {r['bytes_per_frame'] / 1024:.1f} kB"
                      f"/frame, draw {r['draw_ms']:.2f} ms (ceiling {1000 / r['draw_ms']:.0f} FPS)"
                      "; server ms: "
                      + ", ".join(f"{k} {v:.2f}" for k, v in r["ms"].items()), flush=True)
        finally:
            browser.close()
    return 0


if __name__ == "__main__":
    import sys

    from isotrack.cli import main

    sys.exit(main(["view-measure", *sys.argv[1:]]))
