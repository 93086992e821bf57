"""`isotrack export-vtk`: a run as VTK files for ParaView, through meshio.

Per frame: `particles_NNNNN.vtu` (vertex cells; every per-particle array as point data) and
`isolines_NNNNN.vtu` (the ground-truth isolines as line cells); `run.pvd` ties them into a
time series (part 0 particles, part 1 isolines), as SPlisHSPlasH or DualSPHysics output is
opened.
"""

from __future__ import annotations

from pathlib import Path
from xml.sax.saxutils import quoteattr

import meshio
import numpy as np

from .atomic import atomic_write_text
from .progress import progress_bar
from .simulate import open_run
from .tracker import DX_FACTOR, ground_truth_isolines, read_frame

POINT_ARRAYS = ("velocities", "density", "pressure", "neighbors", "phi", "active")


def _xyz(p: np.ndarray) -> np.ndarray:
    return np.column_stack([p[:, 0], p[:, 1], np.zeros(len(p))]).astype(np.float64)


def particles_mesh(f, k: int) -> meshio.Mesh:
    pos = f["positions"][k]
    n = len(pos)
    data = {}
    for name in POINT_ARRAYS:
        if name not in f:
            continue
        a = f[name][k]
        if a.ndim == 2:
            a = np.column_stack([a, np.zeros(n, dtype=a.dtype)])
        data[name] = a.astype(np.float64) if a.dtype.kind == "f" else a.astype(np.int32)
    cells = [("vertex", np.arange(n, dtype=np.int64).reshape(-1, 1))]
    return meshio.Mesh(_xyz(pos), cells, point_data=data)


def isolines_mesh(lines) -> meshio.Mesh:
    pts, segs, off = [], [], 0
    for line in lines:
        pts.append(line)
        idx = np.arange(off, off + len(line))
        segs.append(np.column_stack([idx[:-1], idx[1:]]))
        off += len(line)
    if not pts:
        return meshio.Mesh(np.zeros((0, 3)), [("line", np.zeros((0, 2), dtype=np.int64))])
    return meshio.Mesh(_xyz(np.vstack(pts)), [("line", np.vstack(segs).astype(np.int64))])


def export_vtk(run, out, dx_factor: float = DX_FACTOR, progress: bool = True) -> Path:
    """Write the VTK series of a run into directory `out`; returns the .pvd path."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    entries = []
    with open_run(run) as f:
        n = int(f.attrs["frames_completed"])
        if n == 0:
            raise ValueError(f"{run} holds no completed frame")
        with progress_bar("export-vtk", n, progress) as bar:
            for k in range(n):
                t = float(f["time"][k])
                pname = f"particles_{k:05d}.vtu"
                iname = f"isolines_{k:05d}.vtu"
                meshio.write(out / pname, particles_mesh(f, k))
                meshio.write(out / iname, isolines_mesh(ground_truth_isolines(read_frame(f, k),
                                                                                dx_factor)))
                entries.append((t, pname, iname))
                bar.advance()
    rows = "\n".join(
        f'    <DataSet timestep="{t:.9g}" part="0" file={quoteattr(p)}/>\n'
        f'    <DataSet timestep="{t:.9g}" part="1" file={quoteattr(i)}/>'
        for t, p, i in entries
    )
    return atomic_write_text(
        out / "run.pvd",
        '<?xml version="1.0"?>\n<VTKFile type="Collection" version="0.1">\n  <Collection>\n'
        f"{rows}\n  </Collection>\n</VTKFile>\n")
