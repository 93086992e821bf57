"""`isotrack render`: pictures of a run — particles coloured by φ_i with a colour bar, the
ground-truth isoline in black, walls and obstacles, scene name and time in the title."""

from __future__ import annotations

import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Polygon as MplPolygon  # noqa: E402
from matplotlib.patches import Rectangle  # noqa: E402

from .atomic import atomic_path  # noqa: E402
from .progress import progress_bar  # noqa: E402
from .simulate import open_run  # noqa: E402
from .tracker import DX_FACTOR, ground_truth_isolines, read_frame  # noqa: E402


def _atomic_save(fig, path: Path, **kw) -> None:
    with atomic_path(path, keep_suffix=True) as tmp:
        fig.savefig(tmp, **kw)


def draw_scene(ax, domain, obstacles) -> None:
    """Walls (the domain box) and obstacles."""
    x0, y0, x1, y1 = domain
    ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, fill=False, lw=2.5, ec="#444"))
    for o in obstacles:
        ax.add_patch(MplPolygon(np.asarray(o), closed=True, fc="#999", ec="#444", lw=1))
    ax.set_xlim(x0 - 0.02 * (x1 - x0), x1 + 0.02 * (x1 - x0))
    ax.set_ylim(y0 - 0.02 * (y1 - y0), y1 + 0.02 * (y1 - y0))
    ax.set_aspect("equal")


def draw_lines(ax, lines, color, lw=1.2, label=None, gid=None):
    for k, line in enumerate(lines):
        ax.plot(line[:, 0], line[:, 1], color=color, lw=lw, label=label if k == 0 else None,
                gid=gid)


LEARNED_COLOR = "#e0301e"


def frame_title(frame, scene: str, title_extra: str = "") -> str:
    return f"{scene} — t = {frame.time:.2f} s{title_extra}"


def set_learned(ax, lines, title: str) -> None:
    """Swap the learned (red) isolines and the title of a `frame_figure`: the figure of one
    frame drawn for model after model, without building it again (its ticks and layout were
    most of a figure's cost). The picture equals a new `frame_figure` of the same lines."""
    for line in [ln for ln in ax.lines if ln.get_gid() == "learned"]:
        line.remove()
    draw_lines(ax, lines, LEARNED_COLOR, label="learned", gid="learned")
    ax.set_title(title)
    ax.legend(loc="upper right", fontsize=8)


def frame_figure(frame, scene: str, obstacles, color_by="phi", lines_black=None, lines_red=None,
                 title_extra: str = "", layout: dict | None = None):
    """A figure of one frame; returns (fig, ax).

    `layout` (the `layout_of` an earlier figure of the same scene and kind) places the axes
    without `tight_layout`, which was most of the cost of a figure (~0.15 s of ~0.2 s): a
    series of frames of one scene measures it once."""
    p = frame.params
    x0, y0, x1, y1 = p.domain
    fig, ax = plt.subplots(figsize=(9, 9 * (y1 - y0) / (x1 - x0) + 0.8), dpi=110)
    draw_scene(ax, p.domain, obstacles)
    pos = frame.positions
    size = max(2.0, (72 * 9 * p.d / (x1 - x0)) ** 2 * 0.6)
    if color_by == "phi" and frame.phi is not None:
        vals = frame.phi / p.d
        sc = ax.scatter(pos[:, 0], pos[:, 1], c=vals, s=size, cmap="viridis", vmin=-0.5,
                        vmax=0.0, linewidths=0)
        cb = fig.colorbar(sc, ax=ax, fraction=0.025, pad=0.01)
        cb.set_label("φ_i / d")
    elif color_by == "density":
        sc = ax.scatter(pos[:, 0], pos[:, 1], c=frame.density, s=size, cmap="coolwarm",
                        linewidths=0)
        cb = fig.colorbar(sc, ax=ax, fraction=0.025, pad=0.01)
        cb.set_label("ρ (kg/m²)")
    else:
        ax.scatter(pos[:, 0], pos[:, 1], c="#b0b0b0", s=size, linewidths=0)
        if frame.active is not None and frame.active.any():
            a = frame.active.astype(bool)
            ax.scatter(pos[a, 0], pos[a, 1], c="#e0301e", s=size * 1.3, linewidths=0,
                       label="dragged")
    if lines_black is not None:
        draw_lines(ax, lines_black, "black", label="ground truth (Zhu–Bridson)")
    if lines_red is not None:
        draw_lines(ax, lines_red, LEARNED_COLOR, label="learned", gid="learned")
    ax.set_title(frame_title(frame, scene, title_extra))
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    if lines_black is not None or lines_red is not None:
        ax.legend(loc="upper right", fontsize=8)
    if layout is None:
        fig.tight_layout()
    else:
        fig.subplots_adjust(**layout)
    return fig, ax


def layout_of(fig) -> dict:
    """The subplot parameters of a laid-out figure, for `frame_figure(layout=...)`."""
    sp = fig.subplotpars
    return {k: getattr(sp, k) for k in ("left", "right", "bottom", "top", "wspace", "hspace")}


def render_run(run, out, frames=None, animate=False, dx_factor=DX_FACTOR, progress=True,
               color_by="phi", max_gif_frames=120) -> list[Path]:
    """Write a PNG per requested frame (and optionally an animated GIF) into `out`."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    with open_run(run) as f:
        n = int(f.attrs["frames_completed"])
        if n == 0:
            raise ValueError(f"{run} holds no completed frame")
        scene = str(f.attrs["scene"])
        obstacles = json.loads(f.attrs.get("obstacles", "[]"))
        ks = frames if frames is not None else sorted({0, n // 2, n - 1})
        bad = [k for k in ks if not 0 <= k < n]
        if bad:
            raise ValueError(f"frame(s) {bad} out of range: the run has {n} completed frames")
        layout = None
        with progress_bar(f"render {scene}", len(ks), progress) as bar:
            for k in ks:
                fr = read_frame(f, k)
                lines = ground_truth_isolines(fr, dx_factor)
                fig, _ = frame_figure(fr, scene, obstacles, color_by=color_by, lines_black=lines,
                                      layout=layout)
                layout = layout or layout_of(fig)
                path = out / f"{scene}_{k:05d}.png"
                _atomic_save(fig, path)
                plt.close(fig)
                written.append(path)
                bar.advance()
        if animate:
            written.append(animate_run(f, out / f"{scene}.gif", obstacles, dx_factor,
                                       max_gif_frames, progress))
    return written


def animate_run(f, path: Path, obstacles, dx_factor=DX_FACTOR, max_frames=120, progress=True,
                overlay=None) -> Path:
    """An animated GIF of a run (at most `max_frames` frames, evenly spaced).

    `overlay(frame_index, frame) -> (black_lines, red_lines)` replaces the ground-truth-only
    drawing (used by the evaluation for learned-vs-truth animations)."""
    from PIL import Image

    n = int(f.attrs["frames_completed"])
    scene = str(f.attrs["scene"])
    ks = np.unique(np.linspace(0, n - 1, min(n, max_frames)).round().astype(int))
    images = []
    layout = None
    with progress_bar(f"animate {scene}", len(ks), progress) as bar:
        for k in ks:
            fr = read_frame(f, int(k))
            if overlay is None:
                black, red, color_by = ground_truth_isolines(fr, dx_factor), None, "phi"
            else:
                (black, red), color_by = overlay(int(k), fr), "plain"
            fig, _ = frame_figure(fr, scene, obstacles, color_by=color_by, lines_black=black,
                                  lines_red=red, layout=layout)
            layout = layout or layout_of(fig)
            fig.canvas.draw()
            images.append(Image.fromarray(np.asarray(fig.canvas.buffer_rgba())[..., :3]))
            plt.close(fig)
            bar.advance()
    with atomic_path(path, keep_suffix=True) as tmp:
        images[0].save(tmp, save_all=True, append_images=images[1:], duration=50, loop=0,
                       optimize=True)
    return path
