"""The parameters of a simulation: one typed, frozen record, one name per quantity.

`Simulation.params` and a stored frame's `Frame.params` are both a :class:`Params`; the
names are the Rust core's (`isotrack_core::scene::Params`), so `r_zb` is `r_zb` in every
layer (design.md writes it R, as the paper does, and the level-set functions take it as `R`).
A run file stores every field as an HDF5 attribute of the same name (:meth:`to_attrs`).
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, fields
from typing import Any


@dataclass(frozen=True)
class Params:
    """Physical and level-set parameters of a simulation (SI units)."""

    d: float
    """Particle spacing (m)."""
    h: float
    """SPH smoothing length, the kernel support (m)."""
    r_zb: float
    """Zhu–Bridson kernel radius R (m)."""
    radius: float
    """Particle radius r of the level set (m)."""
    mass: float
    """Particle mass (kg per metre of depth: the simulation is 2D)."""
    rho0: float
    """Rest density (kg/m², 2D)."""
    k: float
    """Stiffness of the equation of state p = k(ρ − ρ0) (m²/s²)."""
    mu: float
    """Viscosity (Pa·s)."""
    gravity: tuple[float, float]
    """Gravitational acceleration (m/s²)."""
    frame_dt: float
    """Interval between stored (displayed) frames (s)."""
    domain: tuple[float, float, float, float]
    """(x0, y0, x1, y1) of the tank (m)."""
    open: bool
    """Whether the tank's top is open (particles may leave and are deactivated)."""
    drag_speed_cap: float
    """Fastest velocity a mouse drag imposes (m/s)."""
    kernel: str
    """Density and pressure kernels: "wendland" or "muller"."""
    solver: str
    """Time integrator: "wcsph", "pbf" or "flip"."""
    solver_settings: dict[str, float]
    """The solver's fixed settings (CFL; PBF: substeps, iteration bounds, tolerance, ...;
    FLIP: substeps, cell size, FLIP ratio, solver tolerances, density-correction gain)."""

    @classmethod
    def from_core(cls, values: dict[str, Any]) -> Params:
        """From the compiled module's dict (every field, no other key)."""
        names = {f.name for f in fields(cls)}
        if set(values) != names:
            raise ValueError(f"simulation parameters {sorted(values)} do not match the fields {sorted(names)}")
        return cls(**_typed(values))

    @classmethod
    def from_attrs(cls, attrs) -> Params:
        """From a run file's attributes (every field under its own name, format 2)."""
        missing = [f.name for f in fields(cls) if f.name not in attrs]
        if missing:
            version = attrs.get("format_version", "unknown")
            raise ValueError(
                f"the run file (format {version}) lacks the parameters {missing}: it was written by an "
                "older isotrack; simulate it again"
            )
        return cls(**_typed({f.name: attrs[f.name] for f in fields(cls)}))

    def to_attrs(self, attrs) -> None:
        """Store every field as an HDF5 attribute of the same name."""
        for key, value in asdict(self).items():
            if isinstance(value, dict):
                value = json.dumps(value, sort_keys=True)
            attrs[key] = list(value) if isinstance(value, tuple) else value


def _typed(values: dict[str, Any]) -> dict[str, Any]:
    out = {}
    for f in fields(Params):
        v = values[f.name]
        if f.name in ("gravity", "domain"):
            out[f.name] = tuple(float(x) for x in v)
        elif f.name == "open":
            out[f.name] = bool(v)
        elif f.name in ("kernel", "solver"):
            out[f.name] = v.decode() if isinstance(v, bytes) else str(v)
        elif f.name == "solver_settings":
            out[f.name] = dict(json.loads(v) if isinstance(v, (str, bytes)) else v)
        else:
            out[f.name] = float(v)
    return out

