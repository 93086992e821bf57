"""isotrack: real-time isoline tracking for particle-based (SPH) fluids.

A 2D SPH simulation (Rust core) produces particles; the Zhu–Bridson level set gives the
ground-truth surface; a tiny network maps each particle's (x, y, p, ρ, N) to its level-set
value, from which the learned isolines are drawn. Units are SI: metres, seconds, kilograms.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from . import _core
from ._arrays import float_array, grid_args, length, positions_array
from .params import Params
from .scenes import builtin_names, scene_text, with_kernel, with_solver

__version__ = _core.__version__
FEATURES = ("x", "y", "p", "rho", "N")
MAX_GRID_NODES = _core.MAX_GRID_NODES

__all__ = [
    "FEATURES",
    "INVARIANT_FEATURES",
    "Model",
    "Params",
    "Simulation",
    "Tracker",
    "builtin_names",
    "constant_model",
    "default_model",
    "isolines",
    "load_model",
    "neighborhood_features",
    "track",
    "reconstruct_grid",
    "zhu_bridson_grid",
    "zhu_bridson_particles",
]


def _radius_args(radius, n: int) -> tuple[float, np.ndarray | None]:
    if np.ndim(radius) == 0:
        return length(radius, "radius", allow_zero=True), None
    r = float_array(radius, "radius", 1)
    if r.shape[0] != n:
        raise ValueError(f"radius has {r.shape[0]} values for {n} particles")
    if (r < 0).any():
        raise ValueError("radius must be non-negative")
    return 0.0, r


def zhu_bridson_particles(positions, radius, R) -> np.ndarray:
    """Zhu–Bridson φ_i = φ(x_i) of every particle, itself included (design.md §2).

    positions: (N, 2) float32/float64, metres; radius: particle radius r in metres (a float
    or (N,)); R: kernel radius in metres. Returns (N,) float64, metres (negative inside).
    """
    pos = positions_array(positions)
    r, ra = _radius_args(radius, pos.shape[0])
    return _core.zhu_bridson_particles(pos, r, length(R, "R"), ra)


def zhu_bridson_grid(positions, radius, R, origin, dx, shape) -> np.ndarray:
    """Zhu–Bridson φ on a node grid: node (j, i) at origin + (i·dx, j·dx), shape (ny, nx).

    Nodes with no particle within R get +R. Returns (ny, nx) float64, metres.
    """
    pos = positions_array(positions)
    r, ra = _radius_args(radius, pos.shape[0])
    o, d, s = grid_args(origin, dx, shape)
    return _core.zhu_bridson_grid(pos, r, length(R, "R"), o, d, s, ra)


def reconstruct_grid(
    positions, phi_particles, radius, R, origin, dx, shape, offset_c=0.0, method="centroid", tau=None,
    d=None,
) -> np.ndarray:
    """Level set on a grid from per-particle values (design.md §6, §12).

    method "centroid": φ(x) = |x − x̄(x)| + Σ w_i(x)(φ̂_i + offset_c) (exactly Zhu–Bridson when
    φ̂ ≡ −radius and offset_c = 0); "softmin": −τ log Σ exp(−(|x − x_i| + φ̂_i + offset_c)/τ),
    τ = radius/2 by default (0.25 d at the default radius); "splat" (the learned surface): the
    union of the particles' discs of radius −(φ̂_i + offset_c)·d, those near the surface cut by
    the tangent line along their colour-gradient normal, and the bridges between neighbouring
    shallow discs (design.md §12), φ̂_i and offset_c in units of the spacing `d` (required);
    "discs": plain discs alone, min(band, min_i (|x − x_i| + (φ̂_i + offset_c)·d)). Other
    lengths in metres.
    """
    pos = positions_array(positions)
    phi = float_array(phi_particles, "phi_particles", 1)
    if phi.shape[0] != pos.shape[0]:
        raise ValueError(f"phi_particles has {phi.shape[0]} values for {pos.shape[0]} particles")
    rad = length(radius, "radius")
    t = 0.5 * rad if tau is None else length(tau, "tau")
    off = float(offset_c)
    if not np.isfinite(off):
        raise ValueError("offset_c must be finite")
    if method not in ("centroid", "softmin", "splat", "discs"):
        raise ValueError(f"method must be 'centroid', 'softmin', 'splat' or 'discs', got {method!r}")
    if method in ("splat", "discs") and d is None:
        raise ValueError(f"the {method} reconstruction needs the particle spacing d (m)")
    spacing = None if d is None else length(d, "d")
    o, g, s = grid_args(origin, dx, shape)
    return _core.reconstruct_grid(pos, phi, length(R, "R"), o, g, s, off, method, t, spacing)


def isolines(field, origin, dx, level=0.0) -> list[np.ndarray]:
    """Marching-squares isolines of a (ny, nx) node field at `level`.

    Returns a list of (K, 2) float64 polylines in world coordinates (metres); closed loops
    repeat their first point at the end.
    """
    f = np.asarray(field)
    if f.dtype.type not in (np.float32, np.float64):
        raise TypeError(f"field must be float32 or float64, got dtype {f.dtype}")
    if f.ndim != 2:
        raise ValueError(f"field must be 2-D (ny, nx), got shape {f.shape}")
    # NaN and inf are rejected in Rust, in the contouring's own parallel pass.
    o, d, _ = grid_args(origin, dx, f.shape if f.size else (1, 1))
    lv = float(level)
    if not np.isfinite(lv):
        raise ValueError("level must be finite")
    return _core.isolines(np.ascontiguousarray(f, dtype=np.float64), o, d, lv)


class Simulation(_core.Simulation):
    """A running 2D SPH simulation (Rust core).

    Per-particle arrays (`positions` (N, 2), `velocities` (N, 2), `density`, `pressure`
    float32, `neighbors` int32, `active` uint8) are read-only numpy views into the simulation,
    in particle-id order, refreshed in place after every step: copy them to keep a frame.
    """

    @classmethod
    def from_scene(cls, scene: str | Path, spacing: float | None = None, seed: int = 0,
                   kernel: str | None = None, solver: str | None = None) -> Simulation:
        """A simulation of a built-in scene name or a TOML path; `spacing` (m) overrides d,
        `kernel` the scene's `[physics] kernel` ("wendland", the default, or "muller") and
        `solver` its `[physics] solver` ("wcsph", the default, "pbf" or "flip")."""
        if spacing is not None:
            spacing = length(spacing, "spacing")
        if int(seed) < 0:
            raise ValueError(f"seed must be non-negative, got {seed}")
        text = with_solver(with_kernel(scene_text(scene), kernel), solver)
        return cls(text, spacing, int(seed))

    @classmethod
    def from_state(cls, scene: str | Path, positions, velocities, spacing: float | None = None,
                   solver: str | None = None) -> Simulation:
        """A simulation of a scene's domain, obstacles and physics whose fluid is the given
        particles ((N, 2) positions in m and velocities in m/s) instead of the scene's
        shapes; `spacing` (m) is their resolution d (default: the scene's), `solver`
        overrides its `[physics] solver`. Time starts at 0."""
        if spacing is not None:
            spacing = length(spacing, "spacing")
        x = positions_array(positions)
        v = float_array(velocities, "velocities", 2, 2)
        if v.shape != x.shape:
            raise ValueError(f"velocities have shape {v.shape} for positions of shape {x.shape}")
        return cls(with_solver(scene_text(scene), solver), spacing, 0, x, v)

    @property
    def params(self) -> Params:
        """The simulation's physical and level-set parameters (SI units)."""
        return Params.from_core(self._params)

    def features(self, names=FEATURES) -> np.ndarray:
        """(N, len(names)) float32 model inputs of the current frame, columns in `names` order."""
        return frame_features(self.positions, self.pressure, self.density, self.neighbors, names)

    def phi(self) -> np.ndarray:
        """Ground-truth Zhu–Bridson φ_i of the current frame, (N,) float64, metres."""
        p = self.params
        return zhu_bridson_particles(self.positions, p.radius, p.r_zb)


def frame_features(positions, pressure, density, neighbors, names=FEATURES) -> np.ndarray:
    """Stack per-particle arrays into (N, k) float32 model inputs in `names` order."""
    cols = {
        "x": lambda: positions[:, 0],
        "y": lambda: positions[:, 1],
        "p": lambda: pressure,
        "rho": lambda: density,
        "N": lambda: neighbors,
    }
    unknown = [n for n in names if n not in cols]
    if unknown:
        raise ValueError(f"unknown feature(s) {unknown}; known: {', '.join(FEATURES)}")
    return np.stack([np.asarray(cols[n](), dtype=np.float32) for n in names], axis=1)


INVARIANT_FEATURES = tuple(_core.INVARIANT_FEATURES)


def neighborhood_features(positions, density, pressure, params: Params, names=INVARIANT_FEATURES) -> np.ndarray:
    """The invariant neighbourhood features (design.md §12) of a frame, (N, len(names))
    float32 in `names` order: neighbour counts, kernel sum, centroid offset, covariance
    eigenvalues and anisotropy, colour gradient (lengths in d), ρ/ρ0 and p/(kρ0), and the
    fluid's reach outward and inward along the normal (`top`, `bottom`, in d)."""
    pos = positions_array(positions)
    unknown = [n for n in names if n not in INVARIANT_FEATURES]
    if unknown:
        raise ValueError(f"unknown feature(s) {unknown}; known: {', '.join(INVARIANT_FEATURES)}")
    rho = float_array(density, "density", 1).astype(np.float32)
    prs = float_array(pressure, "pressure", 1).astype(np.float32)
    allf = _core.invariant_features(pos, np.ascontiguousarray(rho), np.ascontiguousarray(prs),
                                    float(params.d), float(params.h), float(params.rho0), float(params.k))
    return np.ascontiguousarray(allf[:, [INVARIANT_FEATURES.index(n) for n in names]])


class Model:
    """A per-particle level-set model run natively (no PyTorch). Use `load_model(path)`."""

    def __init__(self, core: _core.Model, path: Path | None = None):
        self._core = core
        self.path = path

    @property
    def features(self) -> list[str]:
        return list(self._core.features)

    @property
    def arch(self) -> str:
        return self._core.arch

    @property
    def target(self) -> str:
        """``phi_zb`` (the paper's φ_i, m) or ``surface_distance`` (s_i in units of d)."""
        return self._core.target

    @property
    def feature_set(self) -> str:
        """``paper`` (x, y, p, rho, N) or ``invariant`` (the neighbourhood features)."""
        return self._core.feature_set

    @property
    def offset_c(self) -> float:
        """Calibration offset c (metres) added to φ̂ before the reconstruction."""
        return self._core.offset_c

    @property
    def layers(self) -> list[int]:
        return list(self._core.layers)

    @property
    def metadata(self) -> dict[str, str]:
        return dict(self._core.metadata)

    def predict(self, features) -> np.ndarray:
        """φ̂ in metres (without the offset) for (N, k) features or a `Simulation` frame."""
        if isinstance(features, _core.Simulation) and self.feature_set == "invariant":
            X = neighborhood_features(features.positions, features.density, features.pressure,
                                      features.params, self.features)
        elif isinstance(features, _core.Simulation):
            X = frame_features(
                features.positions, features.pressure, features.density, features.neighbors,
                self.features,
            )
        else:
            X = np.asarray(features)
            if X.dtype.type not in (np.float32, np.float64):
                raise TypeError(f"features must be float32 or float64, got dtype {X.dtype}")
            if X.ndim != 2 or X.shape[1] != len(self.features):
                raise ValueError(
                    f"features must have shape (N, {len(self.features)}) with columns "
                    f"{', '.join(self.features)}; got {X.shape}"
                )
            with np.errstate(over="ignore"):  # beyond float32 becomes inf: rejected in Rust
                X = np.ascontiguousarray(X, dtype=np.float32)
        return self._core.predict(X)

    def __repr__(self) -> str:
        return f"Model(arch={self.arch!r}, layers={self.layers}, features={self.features})"


def load_model(path: str | Path) -> Model:
    """Load a model file (safetensors + metadata) for native inference."""
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"model file not found: {p}")
    return Model(_core.Model.from_bytes(p.read_bytes()), p)


#: The built-in model (design.md §12): the learned surface — twelve invariant features →
#: s_i / d → the splat — the full study's seed-0 model (docs/results/full/surface/models/
#: surface.safetensors, byte for byte; a test keeps the two equal), trained on the training
#: scenes' WCSPH and PBF frames at d = 0.02 m and usable at any spacing.
DEFAULT_MODEL = Path(__file__).parent / "data" / "surface.safetensors"


def default_model() -> Model:
    """The built-in learned-surface model (`DEFAULT_MODEL`): what `track`, `isotrack view`
    and `isotrack_model_load_default` in the C ABI use unless given another."""
    return load_model(DEFAULT_MODEL)


from .baselines import constant_model  # noqa: E402  (built on Model above)
from .tracker import Tracker, track  # noqa: E402  (built on the functions above)
