"""The isolines of a frame: the one per-frame pipeline (design.md §1), for every caller.

`Tracker` wraps the Rust `tracker`: built once from a frame's parameters (particle radius,
R, the domain grid) and an optional model, its `frame(...)` returns φ_i, the ground-truth
(Zhu–Bridson) isolines, φ̂ and the learned isolines (and, on request, both grid fields),
with the time of each stage. The neighbor index of the frame's positions is built once
and shared by every stage. The viewer, `evaluate`, `reproduce`, `track`, the bench and the
C ABI (`isotrack_tracker_*`) all go through it.

`domain_grid` is the only grid: spacing `DX_FACTOR · d` (the one default) over the
domain box grown by R on every side (isolines along a wall close outside it).

A frame is anything with `positions` (N, 2), `pressure`, `density`, `neighbors` and
`params` (an `isotrack.Params`) — a live `Simulation` or a `Frame` read from a file.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from . import _core
from .params import Params

#: Grid spacing of every field, in units of the particle spacing d: d/2, what the viewer and
#: the evaluation draw on (design.md §6; pass dx_factor=0.25 for the reference grid).
DX_FACTOR = 0.5


def domain_grid(domain, dx: float, margin: float = 0.0) -> tuple[tuple[float, float], tuple[int, int]]:
    """Origin and (ny, nx) of the node grid of spacing dx covering the domain box grown by
    `margin` (m) on every side."""
    x0, y0, x1, y1 = (float(v) for v in domain)
    x0, y0, x1, y1 = x0 - margin, y0 - margin, x1 + margin, y1 + margin
    nx = int(math.ceil((x1 - x0) / dx - 1e-9)) + 1
    ny = int(math.ceil((y1 - y0) / dx - 1e-9)) + 1
    return (x0, y0), (ny, nx)


@dataclass
class Frame:
    """One stored frame of a run (arrays in particle-id order, SI units)."""

    positions: np.ndarray
    pressure: np.ndarray
    density: np.ndarray
    neighbors: np.ndarray
    params: Params
    time: float = 0.0
    phi: np.ndarray | None = None
    active: np.ndarray | None = None
    extra: dict = field(default_factory=dict)


def read_frame(f, k: int) -> Frame:
    """Frame `k` of an open simulation HDF5 file."""
    n_done = int(f.attrs["frames_completed"])
    if not 0 <= k < n_done:
        raise ValueError(f"frame {k} is out of range: the run has {n_done} completed frames")
    a = f.attrs
    params = Params.from_attrs(a)
    return Frame(
        positions=f["positions"][k],
        pressure=f["pressure"][k],
        density=f["density"][k],
        neighbors=f["neighbors"][k],
        params=params,
        time=float(f["time"][k]),
        phi=f["phi"][k] if "phi" in f else None,
        active=f["active"][k] if "active" in f else None,
    )


@dataclass
class TrackedFrame:
    """What `Tracker.frame` ran: isolines are lists of (K, 2) polylines in metres; fields
    are (ny, nx) on `Tracker.grid`; `times` holds seconds per stage. `phi_hat` is what was
    drawn, without the offset: the given values, or the model's (for a surface model, the deep
    particles' clip and the depth cap applied, design.md §12)."""

    phi: np.ndarray | None = None
    truth: list[np.ndarray] | None = None
    phi_hat: np.ndarray | None = None
    learned: list[np.ndarray] | None = None
    truth_field: np.ndarray | None = None
    learned_field: np.ndarray | None = None
    times: dict = field(default_factory=dict)


class Tracker:
    """The per-frame pipeline for frames with `params` (a `Simulation`'s or a `Frame`'s):
    grid spacing `dx_factor · d` over the domain; `model` (an `isotrack.Model`) gives φ̂;
    `method` is the reconstruction: "centroid" (M, the paper's), "softmin" (with `tau`, m),
    "splat" (the learned surface's union of oriented discs and the bridges between them, values
    in units of d) or "discs" (plain discs alone). Default: what the model's target needs ("splat" for a model
    of the surface distance, else "centroid")."""

    def __init__(self, params: Params, model=None, dx_factor: float = DX_FACTOR,
                 method: str | None = None, tau: float | None = None):
        from ._arrays import length

        self.params = params
        self.model = model
        f = float(dx_factor)
        if not (math.isfinite(f) and f > 0):
            raise ValueError(f"dx_factor must be a positive finite number (the grid spacing in units of d), "
                             f"got {dx_factor!r}")
        self.dx = f * float(params.d)
        # The grid reaches R beyond the walls: the ZB surface of fluid resting on a wall lies
        # about r outside it, and a grid that stopped at the wall cut it into fragments along
        # the boundary row, whose sign flips with rounding (measured: the learned surface's
        # isolines 0.61 d from the truth on such a grid, 0.31 d on this one).
        self.origin, self.shape = domain_grid(params.domain, self.dx, length(float(params.r_zb), "R"))
        radius = float(params.radius)
        t = 0.5 * radius if tau is None else length(tau, "tau")
        core_model = getattr(model, "_core", None) if model is not None else None
        if model is not None and core_model is None:
            raise TypeError(f"model must be an isotrack.Model, got {type(model).__name__}")
        if model is not None:
            _warn_other_solver(model, params)
        if method is None:
            method = "splat" if model is not None and model.target == "surface_distance" else "centroid"
        self.method = method
        features = (float(params.d), float(params.h), float(params.rho0), float(params.k))
        self._core = _core.Tracker(radius, float(params.r_zb), self.origin, self.dx, self.shape,
                                   method, t, core_model, features)

    @property
    def grid(self) -> tuple[tuple[float, float], float, tuple[int, int]]:
        """(origin, dx, (ny, nx)) of every field and isoline of this tracker."""
        return self.origin, self.dx, self.shape

    def frame(self, frame, *, phi: bool = True, truth: bool = True, learned: bool | None = None,
              fields: bool = False, phi_hat=None, offset_c: float | None = None) -> TrackedFrame:
        """Run the stages on `frame` (a `Simulation` is read in place). The learned stages
        run when there is a model or `phi_hat` (per-particle values replacing the model's) and
        `offset_c` (default the model's, or 0), both in the reconstruction's unit: metres for
        centroid and softmin, units of d for splat and discs."""
        if learned is None:
            learned = self.model is not None or phi_hat is not None
        given = None
        if phi_hat is not None:
            from ._arrays import float_array

            given = float_array(phi_hat, "phi_hat", 1)
            if len(given) != len(frame.positions):
                raise ValueError(f"phi_hat has {len(given)} values for "
                                 f"{len(frame.positions)} particles")
        off = float(offset_c) if offset_c is not None else (
            float(self.model.offset_c) if self.model is not None and given is not None else 0.0)
        if not math.isfinite(off):
            raise ValueError("offset_c must be finite")
        out = self._core.frame(
            _f32_points(frame.positions), np.ascontiguousarray(frame.pressure, np.float32),
            np.ascontiguousarray(frame.density, np.float32),
            np.ascontiguousarray(frame.neighbors, np.int32),
            phi, truth, learned, fields, given, off)
        return TrackedFrame(**out)


class SolverMismatchWarning(UserWarning):
    """A model used on frames of another solver than the one it was trained on."""


def model_solvers(model) -> list[str]:
    """The solvers of the frames a model was trained on (its training summary's
    `dataset_solvers`; models from before solvers were recorded: WCSPH, the only one then)."""
    import json

    try:
        training = json.loads(model.metadata.get("training", "{}"))
    except ValueError:
        training = {}
    solvers = training.get("dataset_solvers") if isinstance(training, dict) else None
    return sorted(set(solvers)) if solvers else ["wcsph"]


def _warn_other_solver(model, params: Params) -> None:
    """Warn (not refuse: the features keep their meaning, the values shift) when a model meets
    frames of a solver it was not trained on: PBF's pressure is the constraint's, not k(ρ − ρ0)."""
    import warnings

    if getattr(model, "name", None) == "constant":
        return  # a baseline predicts the same whatever the solver
    solvers = model_solvers(model)
    if params.solver not in solvers:
        warnings.warn(f"the model was trained on frames of the {', '.join(solvers)} solver; these frames come "
                      f"from {params.solver} (its pressure and density differ): expect other errors",
                      SolverMismatchWarning, stacklevel=3)


def _f32_points(positions) -> np.ndarray:
    a = np.asarray(positions)
    if a.dtype.type not in (np.float32, np.float64):
        raise TypeError(f"positions must be float32 or float64, got dtype {a.dtype}")
    if a.ndim != 2 or a.shape[1] != 2:
        raise ValueError(f"positions must have shape (N, 2), got {a.shape}")
    return np.ascontiguousarray(a, np.float32)


def ground_truth_isolines(frame, dx_factor: float = DX_FACTOR) -> list[np.ndarray]:
    """The Zhu–Bridson isolines of a frame."""
    return Tracker(frame.params, dx_factor=dx_factor).frame(frame, phi=False).truth


def track(frame, model=None, dx_factor: float = DX_FACTOR) -> list[np.ndarray]:
    """Learned isolines of a frame: the model's per-particle values → its reconstruction →
    marching squares. `model` is an `isotrack.Model` (a trained file, or
    `isotrack.constant_model`); by default the built-in learned surface
    (`isotrack.default_model()`: invariant features → s_i / d → the splat)."""
    if model is None:
        from . import default_model

        model = default_model()
    return Tracker(frame.params, model, dx_factor).frame(frame, phi=False, truth=False).learned
