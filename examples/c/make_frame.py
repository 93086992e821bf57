"""Write inputs for the C examples: a frame file and (optionally) a random-weight model.

    python examples/c/make_frame.py --scene dam_break --frames 20 --out frame.bin \
        [--spacing D] [--dx-factor 0.5] [--model model.safetensors]

Frame file layout (little-endian, packed), as read by ``isotrack_example.c`` and
``bench.c``::

    uint32  n
    float32 features[n][5]      x, y, p, rho, N
    float64 positions[n][2]     metres
    float64 R, origin_x, origin_y, dx
    uint32  ny, nx

The grid covers the scene's domain with spacing ``dx_factor * d`` (``d/2``, the real-time
setting of design.md §6, by default). The model has the ``proposed`` 5-64-32-1 shape with
random weights (it is a format and plumbing fixture, not a trained model).
"""

from __future__ import annotations

import argparse
import json
import math
import struct
from pathlib import Path

import numpy as np

FEATURES = ("x", "y", "p", "rho", "N")


def frame_from_scene(scene: str = "dam_break", frames: int = 20, spacing: float | None = None,
                     dx_factor: float = 0.5) -> dict:
    """Simulate `frames` frames of `scene` and return the last frame and its grid."""
    import isotrack

    sim = isotrack.Simulation.from_scene(scene, spacing=spacing)
    for _ in range(frames):
        sim.step_frame()
    p = sim.params
    (x0, y0), dx, shape = isotrack.Tracker(p, dx_factor=dx_factor).grid  # the one grid
    return {
        "features": np.ascontiguousarray(sim.features(FEATURES), dtype=np.float32),
        "positions": np.ascontiguousarray(sim.positions, dtype=np.float64),
        "R": float(p.r_zb),
        "radius": float(p.radius),
        "d": float(p.d),
        "origin": (float(x0), float(y0)),
        "dx": float(dx),
        "shape": shape,
    }


def write_frame(path: str | Path, frame: dict) -> Path:
    """Write `frame` (as returned by :func:`frame_from_scene`) in the layout above."""
    feats = np.ascontiguousarray(frame["features"], dtype="<f4")
    pos = np.ascontiguousarray(frame["positions"], dtype="<f8")
    n = feats.shape[0]
    if feats.shape != (n, 5) or pos.shape != (n, 2):
        raise ValueError(f"features {feats.shape} and positions {pos.shape} do not fit")
    ny, nx = frame["shape"]
    ox, oy = frame["origin"]
    path = Path(path)
    with path.open("wb") as f:
        f.write(struct.pack("<I", n))
        f.write(feats.tobytes())
        f.write(pos.tobytes())
        f.write(struct.pack("<4d2I", frame["R"], ox, oy, frame["dx"], ny, nx))
    return path


def write_random_model(path: str | Path, features: np.ndarray, d: float = 0.02, seed: int = 0,
                       layers: tuple[int, ...] = (5, 64, 32, 1)) -> Path:
    """A model file in the isotrack format with random weights, standardised on `features`."""
    from safetensors.numpy import save

    rng = np.random.default_rng(seed)
    tensors = {}
    for k in range(len(layers) - 1):
        n_in, n_out = layers[k], layers[k + 1]
        w = rng.normal(0.0, 1.0 / math.sqrt(n_in), size=(n_out, n_in))
        tensors[f"layers.{k}.weight"] = w.astype(np.float32)
        tensors[f"layers.{k}.bias"] = rng.normal(0.0, 0.1, size=n_out).astype(np.float32)
    x = np.asarray(features, dtype=np.float64)
    std = np.where(x.std(axis=0) > 0, x.std(axis=0), 1.0)
    meta = {
        "format": "isotrack-model",
        "version": "1",
        "arch": "proposed",
        "layers": json.dumps(list(layers)),
        "activation": "leaky_relu",
        "negative_slope": "0.01",
        "features": json.dumps(list(FEATURES)),
        "feature_mean": json.dumps([float(v) for v in x.mean(axis=0)]),
        "feature_std": json.dumps([float(v) for v in std]),
        "target_mean": json.dumps(-0.4 * d),
        "target_std": json.dumps(0.1 * d),
        "offset_c": json.dumps(-0.25 * d),
        "training": json.dumps({"note": "random weights (C API fixture)"}),
    }
    path = Path(path)
    path.write_bytes(save(tensors, metadata=meta))
    return path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scene", default="dam_break")
    ap.add_argument("--frames", type=int, default=20)
    ap.add_argument("--spacing", type=float, default=None, help="particle spacing d (m)")
    ap.add_argument("--dx-factor", type=float, default=0.5, help="grid dx in units of d")
    ap.add_argument("--out", required=True, help="frame file to write")
    ap.add_argument("--model", default=None, help="also write a random-weight model file")
    a = ap.parse_args()
    fr = frame_from_scene(a.scene, a.frames, a.spacing, a.dx_factor)
    write_frame(a.out, fr)
    print(f"{a.out}: {fr['features'].shape[0]} particles, grid {fr['shape']}, dx {fr['dx']:.4g} m")
    if a.model:
        write_random_model(a.model, fr["features"], d=fr["d"])
        print(f"{a.model}: random-weight model")


if __name__ == "__main__":
    main()
