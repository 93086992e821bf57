"""Narrow-band isolines equal the full-grid ones on frames of every test scene (design.md §7)."""

from __future__ import annotations

import isotrack
import numpy as np
import pytest
from isotrack.bench import dam_break
from isotrack.metrics import isoline_distance
from isotrack.narrowband import narrowband_grid, narrowband_isolines, surface_gate
from isotrack.scenes import TEST_SCENES


def hausdorff(a, b, d):
    """Symmetric Hausdorff distance of two sets of isolines, in units of d."""
    return isoline_distance(a, b, d)[1]


@pytest.mark.parametrize("scene", TEST_SCENES)
def test_narrowband_isolines_equal_full_grid(scene):
    sim = isotrack.Simulation.from_scene(scene)
    p = sim.params
    d, R, r = p.d, p.r_zb, p.radius
    origin, dx, shape = isotrack.Tracker(p).grid
    for frame in (0, 40, 120):
        while sim.frame < frame:
            sim.step_frame()
        pos = np.array(sim.positions, dtype=np.float64)
        full = isotrack.zhu_bridson_grid(pos, r, R, origin, dx, shape)
        lines = isotrack.isolines(full, origin, dx)
        phi = isotrack.zhu_bridson_particles(pos, r, R)
        gates = {
            "phi": surface_gate("phi", phi=phi, neighbors=sim.neighbors, d=d),
            "neighbors": surface_gate("neighbors", neighbors=sim.neighbors),
        }
        for name, near in gates.items():
            f, info = narrowband_grid(pos, near, R, origin, dx, shape, radius=r)
            h = hausdorff(lines, isotrack.isolines(f, origin, dx), d)
            assert h <= 0.05, (scene, frame, name, h)
            assert info["band_nodes"] < info["nodes"]
            tiled, tinfo = narrowband_isolines(pos, near, R, origin, dx, shape, radius=r)
            h = hausdorff(lines, tiled, d)
            assert h <= 0.05, (scene, frame, name, "tiles", h)
            assert tinfo["tiles"] < tinfo["tiles_total"]
        # The learned reconstruction M (values = ground-truth φ, c = −0.25 d) as well.
        c = -0.25 * d
        fm = isotrack.reconstruct_grid(pos, phi, r, R, origin, dx, shape, c)
        nm, _ = narrowband_grid(pos, gates["phi"], R, origin, dx, shape, values=phi, offset_c=c)
        full_m = isotrack.isolines(fm, origin, dx)
        h = hausdorff(full_m, isotrack.isolines(nm, origin, dx), d)
        assert h <= 0.05, (scene, frame, "M", h)
        tm, _ = narrowband_isolines(pos, gates["phi"], R, origin, dx, shape, values=phi, offset_c=c)
        assert hausdorff(full_m, tm, d) <= 0.05, (scene, frame, "M tiles")


def test_tiled_band_work_grows_with_the_surface_not_the_area():
    # On the initial lattice of a dam-break column (N = 20 inside) the neighbor gate marks
    # only the column's rim; grid nodes grow like N, the rim like √N.
    work = []
    for n in (10_000, 160_000):
        sim = dam_break(n)
        p = sim.params
        origin, dx, shape = isotrack.Tracker(p).grid
        pos = np.array(sim.positions, dtype=np.float64)
        near = surface_gate("neighbors", neighbors=sim.neighbors)
        lines, info = narrowband_isolines(pos, near, p.r_zb, origin, dx, shape, radius=p.radius)
        full = isotrack.isolines(isotrack.zhu_bridson_grid(pos, p.radius, p.r_zb, origin, dx,
                                                          shape), origin, dx)
        assert hausdorff(full, lines, p.d) <= 0.05
        work.append((info["nodes"], shape[0] * shape[1], info["indexed"], len(pos)))
    (b0, g0, i0, n0), (b1, g1, i1, n1) = work
    assert g1 / g0 > 12  # 16x the particles: about 16x the grid
    assert b1 / b0 < 0.5 * g1 / g0, work  # the band grows far slower (about 4x)
    assert i1 / n1 < 0.5 * i0 / n0, work  # and so does the share of particles indexed


def test_band_is_a_small_fraction_of_the_grid_at_larger_sizes():
    fracs = []
    for n in (1500, 40_000):
        sim = dam_break(n)
        sim.step_frame(2)
        p = sim.params
        origin, dx, shape = isotrack.Tracker(p).grid
        pos = np.array(sim.positions, dtype=np.float64)
        # The φ gate (ground-truth φ standing in for φ̂). The neighbor-count gate is not
        # used here: on the initial lattice every interior particle has N = 20 < 22.
        phi = isotrack.zhu_bridson_particles(pos, p.radius, p.r_zb)
        near = surface_gate("phi", phi=phi, neighbors=sim.neighbors, d=p.d)
        f, info = narrowband_grid(pos, near, p.r_zb, origin, dx, shape, radius=p.radius)
        full = isotrack.zhu_bridson_grid(pos, p.radius, p.r_zb, origin, dx, shape)
        assert hausdorff(isotrack.isolines(full, origin, dx),
                         isotrack.isolines(f, origin, dx), p.d) <= 0.05
        fracs.append(info["band_nodes"] / info["nodes"])
    # Jittered interior particles whose φ crosses the threshold add scattered band disks, so
    # the fraction does not yet fall like 1/√N here (see the bench's narrow-band section).
    assert max(fracs) < 0.2, fracs


def test_inputs_are_validated():
    pos = np.zeros((3, 2))
    with pytest.raises(ValueError, match="bool"):
        narrowband_grid(pos, np.ones(3), 0.02, (0, 0), 0.01, (5, 5), radius=0.005)
    with pytest.raises(ValueError, match="give values"):
        narrowband_grid(pos, np.ones(3, bool), 0.02, (0, 0), 0.01, (5, 5))
    with pytest.raises(ValueError, match="unknown gate"):
        surface_gate("magic")
