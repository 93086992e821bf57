"""Zhu–Bridson level set, marching squares and the reconstruction M against analytic shapes
and an independent brute-force numpy implementation (issue: ground-truth surface)."""

from __future__ import annotations

import isotrack
import numpy as np
import pytest


def zb_brute(x, pts, radius, R):
    """Brute-force Zhu–Bridson φ at query points x (M, 2), straight from design.md §2."""
    out = np.empty(len(x))
    for m, q in enumerate(x):
        d = np.linalg.norm(pts - q, axis=1)
        s = d / R
        k = np.where(s < 1, (1 - s**2) ** 3, 0.0)
        if k.sum() == 0:
            out[m] = R
            continue
        w = k / k.sum()
        xbar = (w[:, None] * pts).sum(0)
        out[m] = np.linalg.norm(q - xbar) - (w * radius).sum()
    return out


def lattice(n, d, origin=(0.0, 0.0)):
    i, j = np.meshgrid(np.arange(n), np.arange(n))
    return np.column_stack([origin[0] + i.ravel() * d, origin[1] + j.ravel() * d])


D = 0.02
R = 2 * D
RAD = 0.5 * D


def particle_sets():
    rng = np.random.default_rng(0)
    block = lattice(12, D)
    jitter = block + rng.uniform(-0.2, 0.2, block.shape) * D
    rand = rng.uniform(0, 0.3, (300, 2))
    cluster = np.array([[0.5, 0.5], [0.5 + 0.9 * D, 0.5], [0.5, 0.5 + D]])
    return {"lattice": block, "jittered": jitter, "random": rand, "cluster": cluster}


@pytest.mark.parametrize("name", ["lattice", "jittered", "random", "cluster"])
def test_matches_brute_force_at_particles_and_on_a_grid(name):
    pts = particle_sets()[name]
    phi = isotrack.zhu_bridson_particles(pts, RAD, R)
    np.testing.assert_allclose(phi, zb_brute(pts, pts, RAD, R), atol=1e-9 * D, rtol=0)
    lo = pts.min(0) - 3 * D
    shape = (23, 31)
    dx = (pts.max(0) - lo + 3 * D).max() / 30
    g = isotrack.zhu_bridson_grid(pts, RAD, R, lo, dx, shape)
    j, i = np.mgrid[0:shape[0], 0:shape[1]]
    nodes = np.column_stack([lo[0] + i.ravel() * dx, lo[1] + j.ravel() * dx])
    np.testing.assert_allclose(g.ravel(), zb_brute(nodes, pts, RAD, R), atol=1e-9 * D, rtol=0)


def test_isolated_particle_is_exactly_minus_r_and_interior_lattice_too():
    pts = np.vstack([lattice(11, D), [[5.0, 5.0]]])
    phi = isotrack.zhu_bridson_particles(pts, RAD, R)
    assert phi[-1] == -RAD
    assert abs(phi[5 * 11 + 5] + RAD) < 1e-15


def test_single_particle_gives_a_circle_of_radius_r():
    dx = D / 8
    origin = (-2 * D, -2 * D)
    shape = (33, 33)
    f = isotrack.zhu_bridson_grid(np.zeros((1, 2)), RAD, R, origin, dx, shape)
    lines = isotrack.isolines(f, origin, dx)
    assert len(lines) == 1
    loop = lines[0]
    assert np.array_equal(loop[0], loop[-1])
    r = np.linalg.norm(loop, axis=1)
    # The field |x| − r is exact; linear interpolation of it along an edge of length dx
    # places crossings within dx²/(8r) (curvature bound) of the circle.
    assert np.abs(r - RAD).max() < dx**2 / (8 * RAD) + 1e-12
    area = 0.5 * abs(np.sum(loop[:-1, 0] * loop[1:, 1] - loop[1:, 0] * loop[:-1, 1]))
    assert abs(area - np.pi * RAD**2) / (np.pi * RAD**2) < 0.02


def test_translation_and_permutation_invariance():
    pts = particle_sets()["jittered"]
    phi = isotrack.zhu_bridson_particles(pts, RAD, R)
    perm = np.random.default_rng(1).permutation(len(pts))
    np.testing.assert_allclose(isotrack.zhu_bridson_particles(pts[perm], RAD, R), phi[perm],
                               atol=1e-12)
    shift = np.array([3.25, -1.5])
    np.testing.assert_allclose(isotrack.zhu_bridson_particles(pts + shift, RAD, R), phi,
                               atol=1e-12)


def test_float32_and_per_particle_radius_are_accepted():
    pts = particle_sets()["random"]
    a = isotrack.zhu_bridson_particles(pts.astype(np.float32), RAD, R)
    b = isotrack.zhu_bridson_particles(pts.astype(np.float32).astype(np.float64), RAD, R)
    assert np.array_equal(a, b)
    c = isotrack.zhu_bridson_particles(pts, np.full(len(pts), RAD), R)
    np.testing.assert_allclose(c, isotrack.zhu_bridson_particles(pts, RAD, R), atol=1e-15)


def test_centroid_reconstruction_with_minus_r_equals_zhu_bridson():
    pts = particle_sets()["jittered"]
    origin, dx, shape = (-0.05, -0.05), D / 4, (60, 70)
    zb = isotrack.zhu_bridson_grid(pts, RAD, R, origin, dx, shape)
    m = isotrack.reconstruct_grid(pts, np.full(len(pts), -RAD), RAD, R, origin, dx, shape)
    assert np.abs(m - zb).max() <= 1e-12
    soft = isotrack.reconstruct_grid(pts, np.full(len(pts), -RAD), RAD, R, origin, dx, shape,
                                     offset_c=-0.175 * D, method="softmin")
    inside_zb, inside_soft = zb < 0, soft < 0
    iou = (inside_zb & inside_soft).sum() / (inside_zb | inside_soft).sum()
    assert iou > 0.9


def sample(f, origin, dx, shape):
    j, i = np.mgrid[0:shape[0], 0:shape[1]]
    return f(origin[0] + i * dx, origin[1] + j * dx)


def test_marching_squares_on_a_circle_two_touching_discs_and_a_saddle():
    origin, dx, shape = (-1.0, -1.0), 0.05, (41, 41)
    circle = sample(lambda x, y: np.hypot(x, y) - 0.5, origin, dx, shape)
    lines = isotrack.isolines(circle, origin, dx)
    assert len(lines) == 1 and np.array_equal(lines[0][0], lines[0][-1])
    discs = sample(lambda x, y: np.minimum(np.hypot(x - 0.4, y), np.hypot(x + 0.4, y)) - 0.3,
                   origin, dx, shape)
    assert len(isotrack.isolines(discs, origin, dx)) == 2
    merged = sample(lambda x, y: np.minimum(np.hypot(x - 0.4, y), np.hypot(x + 0.4, y)) - 0.45,
                    origin, dx, shape)
    assert len(isotrack.isolines(merged, origin, dx)) == 1
    saddle = sample(lambda x, y: x * y, (-1.0, -1.0), 0.1, (21, 21))
    assert len(isotrack.isolines(saddle, (-1.0, -1.0), 0.1, level=0.05)) == 2


def test_marching_squares_vertices_are_the_edge_crossings():
    origin, dx, shape = (0.0, 0.0), 0.1, (12, 15)
    f = sample(lambda x, y: np.hypot(x - 0.7, y - 0.55) - 0.4, origin, dx, shape)
    for line in isotrack.isolines(f, origin, dx):
        for p in line:
            u = (p - origin) / dx
            on_vertical = abs(u[0] - round(u[0])) < 1e-9
            if on_vertical:
                i, j0 = int(round(u[0])), int(np.floor(u[1]))
                a, b = f[j0, i], f[j0 + 1, i]
                t_expect = (0 - a) / (b - a)
                assert abs((u[1] - j0) - t_expect) < 1e-6
            else:
                j, i0 = int(round(u[1])), int(np.floor(u[0]))
                a, b = f[j, i0], f[j, i0 + 1]
                assert abs((u[0] - i0) - (0 - a) / (b - a)) < 1e-6


def test_open_curves_only_where_the_field_leaves_the_grid():
    origin, dx, shape = (0.0, 0.0), 0.1, (10, 10)
    f = sample(lambda x, y: y - 0.45, origin, dx, shape)
    lines = isotrack.isolines(f, origin, dx)
    assert len(lines) == 1 and not np.array_equal(lines[0][0], lines[0][-1])
    assert {round(lines[0][0][0], 9), round(lines[0][-1][0], 9)} == {0.0, 0.9}


def test_empty_particle_set_is_outside_everywhere():
    g = isotrack.zhu_bridson_grid(np.zeros((0, 2)), RAD, R, (0, 0), 0.1, (3, 4))
    assert (g == R).all()
    assert isotrack.zhu_bridson_particles(np.zeros((0, 2)), RAD, R).shape == (0,)


@pytest.mark.parametrize(
    "call, exc, msg",
    [
        (lambda: isotrack.zhu_bridson_particles([[0.0, np.nan]], RAD, R), ValueError, "finite"),
        (lambda: isotrack.zhu_bridson_particles([[0.0, np.inf]], RAD, R), ValueError, "finite"),
        (lambda: isotrack.zhu_bridson_particles(np.zeros((3, 3)), RAD, R), ValueError, "(N, 2)"),
        (lambda: isotrack.zhu_bridson_particles(np.zeros((3, 2), int), RAD, R), TypeError, "dtype"),
        (lambda: isotrack.zhu_bridson_particles(np.zeros((3, 2)), RAD, 0.0), ValueError, "R"),
        (lambda: isotrack.zhu_bridson_particles(np.zeros((3, 2)), RAD, -1.0), ValueError, "R"),
        (lambda: isotrack.zhu_bridson_particles(np.zeros((3, 2)), -RAD, R), ValueError, "radius"),
        (lambda: isotrack.zhu_bridson_grid(np.zeros((3, 2)), RAD, R, (0, 0), 0.0, (3, 3)),
         ValueError, "dx"),
        (lambda: isotrack.zhu_bridson_grid(np.zeros((3, 2)), RAD, R, (0, 0), 0.1, (100000, 100000)),
         ValueError, "memory guard"),
        (lambda: isotrack.isolines(np.full((3, 3), np.nan), (0, 0), 0.1), ValueError, "NaN"),
        (lambda: isotrack.reconstruct_grid(np.zeros((3, 2)), np.zeros(2), RAD, R, (0, 0), 0.1,
                                           (3, 3)), ValueError, "phi_particles"),
        (lambda: isotrack.reconstruct_grid(np.zeros((3, 2)), np.zeros(3), RAD, R, (0, 0), 0.1,
                                           (3, 3), method="blobby"), ValueError, "method"),
    ],
)
def test_bad_input_raises_a_clear_error(call, exc, msg):
    with pytest.raises(exc, match=msg.replace("(", r"\(").replace(")", r"\)")):
        call()


def test_non_contiguous_positions_are_accepted():
    pts = np.asfortranarray(particle_sets()["random"])
    strided = np.column_stack([pts[:, 0], np.zeros(len(pts)), pts[:, 1]])[:, ::2]
    a = isotrack.zhu_bridson_particles(strided, RAD, R)
    assert np.array_equal(a, isotrack.zhu_bridson_particles(np.ascontiguousarray(strided), RAD, R))
