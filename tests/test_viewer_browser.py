"""The viewer page in headless Chromium (Playwright): it draws the particles, a mouse drag on
the canvas stirs the fluid on the server, the isoline toggles hide and show each line, and
switching scene restarts the frame counter. Saves tests/artifacts/viewer.png.

The pool here is pool_mouse (paper scale, 1400 particles) without its scripted drags, so
that any motion near the drag comes from the test's mouse.
"""

from __future__ import annotations

import json
import time
import urllib.request
from pathlib import Path

import isotrack
import numpy as np
import pytest
from isotrack.scenes import SCENE_DIR
from isotrack.viewer import server

CHROMIUM = Path("/usr/bin/chromium")
ARGS = ["--headless=new", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
        "--disable-component-update", "--disable-sync", "--no-first-run"]
ARTIFACTS = Path(__file__).parent / "artifacts"

pytestmark = [
    pytest.mark.browser,
    pytest.mark.skipif(not CHROMIUM.exists(), reason="needs Chromium at /usr/bin/chromium"),
]

# Pixel classes on the canvas (RGBA bytes): the ground-truth isoline is pure black, the learned
# one pure red; the colour map and walls contain neither.
COUNT_JS = """() => {
  const c = document.getElementById('view');
  const a = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
  let black = 0, red = 0, other = 0;
  for (let i = 0; i < a.length; i += 4) {
    const r = a[i], g = a[i + 1], b = a[i + 2];
    if (r < 40 && g < 40 && b < 40) black++;
    else if (r > 200 && g < 50 && b < 50) red++;
    else if (r < 250 || g < 250 || b < 250) other++;
  }
  return {black, red, other};
}"""


@pytest.fixture(scope="module")
def live(tmp_path_factory):
    d = tmp_path_factory.mktemp("viewer")
    text = (SCENE_DIR / "pool_mouse.toml").read_text()
    text = text.split("[[drag]]")[0].replace('name = "pool_mouse"', 'name = "pool_still"')
    (d / "pool_still.toml").write_text(text)
    models = d / "models"
    models.mkdir()
    # φ̂ ≡ −r with c = −0.25 d: the learned isoline runs just outside the ground-truth one.
    isotrack.constant_model(-0.01, offset_c=-0.005).save(models / "constant.safetensors")
    app = server.create_app(d / "pool_still.toml", models_dir=models, debug=True)
    with server.BackgroundServer(app) as srv:
        yield srv


@pytest.fixture(scope="module")
def browser():
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=str(CHROMIUM), args=ARGS)
        yield b
        b.close()


@pytest.fixture
def page(browser, live):
    pg = browser.new_page(viewport={"width": 1280, "height": 800})
    errors: list[str] = []
    pg.on("pageerror", lambda e: errors.append(str(e)))
    pg.goto(live.url)
    pg.wait_for_selector("body[data-ready]", timeout=15000)
    yield pg
    pg.close()
    assert not errors, errors


def session_state(live) -> dict:
    with urllib.request.urlopen(f"{live.url}debug/state", timeout=5) as r:
        sessions = json.load(r)["sessions"]
    assert sessions, "no live session"
    return max(sessions, key=lambda s: s["id"])  # the newest page


def stats(page) -> dict:
    return page.evaluate("() => JSON.parse(JSON.stringify(window.isotrackStats))")


def pause(page) -> None:
    page.click("#pause")
    page.wait_for_function("() => window.isotrackStats.drawnPaused === true", timeout=10000)


def test_page_loads_and_draws_particles_where_the_server_has_them(page, live):
    s = stats(page)
    assert s["connected"] and s["n"] == 1400 and s["bytesPerFrame"] > 13 * 1400
    assert page.locator("#scene").input_value() == "pool_still"
    assert page.locator("#model").input_value() == "constant"
    pause(page)
    st = session_state(live)
    pos = np.array(st["positions"])
    pick = pos[np.linspace(0, len(pos) - 1, 40).astype(int)]
    pts = pick.tolist() + [[1.0, 0.8], [0.5, 0.9]]  # two points of empty air at the end
    pixels = page.evaluate("""(pts) => {
      const c = document.getElementById('view'), ctx = c.getContext('2d');
      return pts.map(([x, y]) => {
        const [px, py] = window.isotrackWorldToCanvas(x, y);
        return Array.from(ctx.getImageData(Math.round(px), Math.round(py), 1, 1).data);
      });
    }""", pts)
    drawn = [p[:3] != [255, 255, 255] for p in pixels[:-2]]
    assert sum(drawn) >= 36, f"only {sum(drawn)} of 40 particle centres are coloured"
    assert pixels[-1][:3] == [255, 255, 255] and pixels[-2][:3] == [255, 255, 255]
    counts = page.evaluate(COUNT_JS)
    assert counts["other"] > 20000 and counts["black"] > 500 and counts["red"] > 500


def test_mouse_drag_across_the_pool_moves_the_particles_near_it(page, live):
    time.sleep(0.5)
    # Control: the same particles over the same wall time without a drag. The control is the
    # pool itself rather than a far region, because a drag toward a wall piles water up there.
    rest = session_state(live)
    time.sleep(1.5)
    before = session_state(live)
    p_rest, p0, v0 = np.array(rest["positions"]), np.array(before["positions"]), np.array(before["velocities"])
    y = 0.16
    near = (np.abs(p0[:, 1] - y) < 0.08) & (p0[:, 0] > 0.4) & (p0[:, 0] < 1.4)
    assert near.sum() > 100
    start = page.evaluate("([x, y]) => window.isotrackWorldToClient(x, y)", [0.3, y])
    end = page.evaluate("([x, y]) => window.isotrackWorldToClient(x, y)", [1.5, y])
    page.mouse.move(*start)
    page.mouse.down()
    for k in range(1, 31):
        page.mouse.move(start[0] + (end[0] - start[0]) * k / 30, start[1])
        page.wait_for_timeout(40)
    page.mouse.up()
    time.sleep(0.3)
    after = session_state(live)
    assert after["frame"] > before["frame"] > rest["frame"] and after["max_active"] > 0
    p1 = np.array(after["positions"])
    assert stats(page)["dragsSent"] >= 10
    speed0 = np.linalg.norm(v0[near], axis=1).mean()
    moved = np.linalg.norm(p1[near] - p0[near], axis=1).mean()
    moved_x = (p1[near, 0] - p0[near, 0]).mean()
    moved_at_rest = np.linalg.norm(p0[near] - p_rest[near], axis=1).mean()
    assert speed0 < 0.2, f"the pool was not settled before the drag ({speed0:.3f} m/s)"
    # measured: near 0.22-0.23 m (x the same), at rest 0.002 m over the same 1.5 s
    assert moved > 0.05 and moved_x > 0.03, f"particles near the drag moved only {moved:.4f} m"
    assert moved > 3 * moved_at_rest, (
        f"the drag moved them {moved:.4f} m, no more than the pool moves at rest ({moved_at_rest:.4f} m)"
    )


def test_toggles_hide_and_show_each_isoline(page, live):
    pause(page)
    both = page.evaluate(COUNT_JS)
    page.uncheck("#show-learned")
    no_learned = page.evaluate(COUNT_JS)
    page.uncheck("#show-truth")
    neither = page.evaluate(COUNT_JS)
    page.check("#show-learned")
    no_truth = page.evaluate(COUNT_JS)
    page.check("#show-truth")
    # Hidden, the server stopped computing the ground truth; shown again, its next frame
    # brings it back.
    deadline = time.monotonic() + 10
    again = page.evaluate(COUNT_JS)
    while again["black"] < 0.98 * both["black"] and time.monotonic() < deadline:
        page.wait_for_timeout(50)
        again = page.evaluate(COUNT_JS)
    assert both["red"] > 500 and both["black"] > 500
    assert no_learned["red"] < 0.02 * both["red"] and no_learned["black"] >= both["black"]
    assert neither["red"] < 0.02 * both["red"] and neither["black"] < 0.02 * both["black"]
    assert no_truth["red"] >= both["red"] and no_truth["black"] < 0.02 * both["black"]
    assert again == both
    assert session_state(live)["truth"] is True


def test_switching_scene_restarts_the_frame_counter(page, live):
    page.wait_for_function("() => window.isotrackStats.frame >= 20", timeout=20000)
    s0 = stats(page)
    page.select_option("#scene", "dam_break")
    # The frame counter as first seen (polled every animation frame) after the switch: the
    # new scene's frames keep coming, so a later read could pass the old count again.
    first = page.wait_for_function(
        f"() => {{ const s = window.isotrackStats; return s.epoch > {s0['epoch']} && "
        "s.scene === 'dam_break' ? {frame: s.frame} : null; }", timeout=15000).json_value()
    s1 = stats(page)
    assert first["frame"] < s0["frame"], "frame counter restarts on a scene switch"
    assert s1["n"] != s0["n"] and session_state(live)["scene"] == "dam_break"
    page.select_option("#color", "phi")
    page.wait_for_function("() => window.isotrackStats.frame >= 12", timeout=20000)
    ARTIFACTS.mkdir(exist_ok=True)
    page.screenshot(path=str(ARTIFACTS / "viewer.png"))
    assert (ARTIFACTS / "viewer.png").stat().st_size > 10000
