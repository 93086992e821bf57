"""The README's viewer picture: the viewer in headless Chromium with a trained model.

    python scripts/viewer_screenshot.py --model docs/results/full/models/proposed.safetensors \
        --out docs/images/viewer.png

Starts the server on 127.0.0.1 (ephemeral port) with the model and, beside it, the study's
`constant` baseline when it is there (so the picker shows both), waits until `--frames`
frames have been drawn and saves a screenshot.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from isotrack.viewer.measure import CHROMIUM_ARGS
from isotrack.viewer.server import BackgroundServer, create_app


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", type=Path, required=True, help="trained model file")
    ap.add_argument("--scene", default="dam_break")
    ap.add_argument("--frames", type=int, default=45, help="frames drawn before the picture")
    ap.add_argument("--color", default="phi", help="particle colouring (the page's #color)")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--chromium", default="/usr/bin/chromium")
    a = ap.parse_args(argv)
    if not a.model.is_file():
        print(f"viewer_screenshot: model file not found: {a.model}", file=sys.stderr)
        return 2
    from playwright.sync_api import sync_playwright

    app = create_app(a.scene, model=a.model, models_dir=a.model.parent)
    with BackgroundServer(app) as srv, sync_playwright() as p:
        browser = p.chromium.launch(executable_path=a.chromium, args=CHROMIUM_ARGS)
        page = browser.new_page(viewport={"width": 1280, "height": 800})
        page.goto(srv.url)
        page.wait_for_selector("body[data-ready]", timeout=120_000)
        page.select_option("#color", a.color)
        page.wait_for_function(f"() => window.isotrackStats.frame >= {int(a.frames)}",
                               timeout=120_000)
        a.out.parent.mkdir(parents=True, exist_ok=True)
        page.screenshot(path=str(a.out))
        browser.close()
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
