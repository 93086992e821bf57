"""`isotrack simulate`: run a scene and write every frame to HDF5 (design.md §5).

The file is written in place, frame by frame: after each frame its datasets are filled, the
`frames_completed` attribute is advanced and the file is flushed. Ctrl-C or SIGTERM stops
at a frame boundary and leaves a readable file; `resume=True` continues such a file and
produces exactly the frames an uninterrupted run would (the state is float32, stored whole).
"""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np

from . import Simulation, __version__, zhu_bridson_particles
from .atomic import check_interrupt, stop_on_signals
from .params import Params
from .progress import progress_bar

FORMAT_VERSION = 2


class Interrupted(Exception):
    """Raised when a run was stopped by SIGINT/SIGTERM after saving what it had."""


def _check_writable(out: Path, force: bool, resume: bool) -> None:
    if out.exists() and not (force or resume):
        raise FileExistsError(f"{out} exists; pass --force to overwrite or --resume to continue it")
    if out.exists() and out.is_dir():
        raise IsADirectoryError(f"{out} is a directory")
    parent = out.parent if str(out.parent) else Path(".")
    if not parent.is_dir():
        raise FileNotFoundError(f"output directory {parent} does not exist")


def read_frames_completed(f: h5py.File) -> int:
    return int(f.attrs.get("frames_completed", 0))


def simulate_to_h5(
    scene: str | Path,
    out: str | Path,
    frames: int | None = None,
    spacing: float | None = None,
    seed: int = 0,
    force: bool = False,
    resume: bool = False,
    progress: bool = True,
    kernel: str | None = None,
    solver: str | None = None,
) -> Path:
    """Simulate `scene` for `frames` frames (frame 0 is the initial state) into `out`;
    `kernel` overrides the scene's `[physics] kernel`, `solver` its `[physics] solver`.

    Returns the output path. Raises `Interrupted` after a clean stop on SIGINT/SIGTERM.
    """
    out = Path(out)
    _check_writable(out, force, resume)
    sim = Simulation.from_scene(scene, spacing=spacing, seed=seed, kernel=kernel, solver=solver)
    F = int(frames if frames is not None else sim.scene_frames)
    if F < 1:
        raise ValueError(f"frames must be at least 1, got {F}")
    p = sim.params
    start = 0
    if resume and out.exists():
        try:
            f = h5py.File(out, "r+")
        except OSError as e:
            raise ValueError(
                f"cannot resume {out}: not a readable HDF5 file ({e}); delete it or pass --force"
            ) from None
        try:
            _check_resumable(f, sim, F, seed)
        except Exception:
            f.close()
            raise
        start = read_frames_completed(f)
        if start > 0:
            k = start - 1
            sim.set_state(f["positions"][k], f["velocities"][k], float(f["time"][k]), k)
    else:
        tmp = out.with_name(out.name + ".tmp")
        f = h5py.File(tmp, "w")
        _create_layout(f, sim, F, seed)
        f.close()
        tmp.replace(out)  # the empty layout appears atomically
        f = h5py.File(out, "r+")
    try:
        with stop_on_signals(), progress_bar(f"simulate {sim.scene_name}", F, progress) as bar:
            bar.advance(start)
            for k in range(start, F):
                check_interrupt()
                if k > 0:
                    sim.step_frame()
                _write_frame(f, k, sim, p)
                f.flush()  # the frame's data reaches the file before the count that covers it
                f.attrs["frames_completed"] = k + 1
                f.flush()
                bar.advance(1)
    except KeyboardInterrupt:
        done = read_frames_completed(f)
        f.close()
        raise Interrupted(
            f"stopped after {done} of {F} frames; {out} holds them (resume with --resume)"
        ) from None
    f.close()
    return out


def _early() -> h5py.h5p.PropDCID:
    """Allocate every chunk when the dataset is created: writing a frame then changes no
    HDF5 metadata (chunk index, end of file), so a SIGKILL between or during writes cannot
    leave an index that points past the end of the file (seen ~1 in 80 kills before)."""
    dcpl = h5py.h5p.create(h5py.h5p.DATASET_CREATE)
    dcpl.set_alloc_time(h5py.h5d.ALLOC_TIME_EARLY)
    return dcpl


def _create_layout(f: h5py.File, sim: Simulation, F: int, seed: int) -> None:
    n = len(sim)
    p = sim.params
    ch = (1, n)
    f.create_dataset("positions", (F, n, 2), dtype="f4", chunks=(1, n, 2), dcpl=_early())
    f.create_dataset("velocities", (F, n, 2), dtype="f4", chunks=(1, n, 2), dcpl=_early())
    for name in ("density", "pressure", "phi"):
        f.create_dataset(name, (F, n), dtype="f4", chunks=ch, dcpl=_early())
    f.create_dataset("neighbors", (F, n), dtype="i4", chunks=ch, dcpl=_early())
    f.create_dataset("active", (F, n), dtype="u1", chunks=ch, dcpl=_early())
    f.create_dataset("time", (F,), dtype="f8", dcpl=_early())
    f.create_dataset("boundary", data=sim.boundary_positions)
    a = f.attrs
    a["scene"] = sim.scene_name
    a["scene_toml"] = sim.scene_toml
    a["seed"] = seed
    p.to_attrs(a)
    a["dt"] = 0.0  # mean time step, filled in as frames complete
    a["obstacles"] = json.dumps([o.tolist() for o in sim.obstacles])
    a["frames"] = F
    a["frames_completed"] = 0
    a["isotrack_version"] = __version__
    a["format_version"] = FORMAT_VERSION


def _write_frame(f: h5py.File, k: int, sim: Simulation, p: Params) -> None:
    f["positions"][k] = sim.positions
    f["velocities"][k] = sim.velocities
    f["density"][k] = sim.density
    f["pressure"][k] = sim.pressure
    f["neighbors"][k] = sim.neighbors
    f["active"][k] = sim.active
    f["phi"][k] = zhu_bridson_particles(sim.positions, p.radius, p.r_zb).astype(np.float32)
    f["time"][k] = sim.time
    if sim.time > 0:
        f.attrs["dt"] = sim.time / max(sim.steps, 1)


def _check_resumable(f: h5py.File, sim: Simulation, F: int, seed: int) -> None:
    a = f.attrs
    if int(a.get("format_version", 0)) != FORMAT_VERSION:
        raise ValueError(f"cannot resume: the file has run-file format {a.get('format_version')}, "
                         f"this isotrack writes {FORMAT_VERSION}")
    if a.get("scene_toml") != sim.scene_toml or int(a.get("seed", -1)) != seed:
        raise ValueError("cannot resume: the file was written from another scene or seed")
    if f["positions"].shape != (int(a["frames"]), len(sim), 2) or not np.isclose(a["d"], sim.params.d):
        raise ValueError("cannot resume: the particle count or spacing differs")
    if int(a["frames"]) != F:
        raise ValueError(f"cannot resume: the file was created for {int(a['frames'])} frames, not {F}")


def open_run(path: str | Path) -> h5py.File:
    """Open a simulation file for reading, with a clear error for anything that is not one."""
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"simulation file not found: {p}")
    try:
        f = h5py.File(p, "r")
    except OSError as e:
        raise ValueError(f"{p} is not a readable HDF5 file ({e})") from None
    missing = [k for k in ("positions", "density", "pressure", "neighbors", "time") if k not in f]
    if missing or "frames_completed" not in f.attrs:
        f.close()
        raise ValueError(f"{p} is not an isotrack simulation file (missing {missing or 'attributes'})")
    return f
