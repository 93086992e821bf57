"""`Simulation.from_state`: a scene's domain and physics with given fluid particles."""

from __future__ import annotations

import isotrack
import numpy as np
import pytest
from isotrack import bench

OBSTACLE_SCENE = """
name = "box"
spacing = 0.02
[domain]
min = [0.0, 0.0]
max = [1.0, 1.0]
[[fluid]]
rect = { min = [0.0, 0.0], max = [0.3, 0.3] }
[[obstacle]]
rect = { min = [0.5, 0.0], max = [0.7, 0.2] }
"""


def test_from_state_of_a_fresh_scene_steps_exactly_like_the_scene():
    a = isotrack.Simulation.from_scene("dam_break")
    b = isotrack.Simulation.from_state("dam_break", a.positions, a.velocities)
    assert len(b) == len(a) and b.params == a.params
    a.step_frame(5)
    b.step_frame(5)
    np.testing.assert_array_equal(a.positions, b.positions)
    np.testing.assert_array_equal(a.density, b.density)


@pytest.mark.parametrize("pos, err, msg", [
    ([[0.1, 0.1], [1.5, 0.1]], ValueError, "particle 1 .* outside the domain"),
    ([[0.1, 0.1], [0.6, 0.1]], ValueError, "particle 1 .* inside an obstacle"),
    ([[0.1, 0.1], [np.nan, 0.1]], ValueError, "finite"),
    ([[0.1, 0.1, 0.0]], ValueError, r"\(N, 2\)"),
])
def test_from_state_names_a_bad_particle(tmp_path, pos, err, msg):
    scene = tmp_path / "box.toml"
    scene.write_text(OBSTACLE_SCENE)
    pos = np.asarray(pos, np.float64)
    with pytest.raises(err, match=msg):
        isotrack.Simulation.from_state(scene, pos, np.zeros_like(pos))


def test_from_state_needs_one_velocity_per_position():
    with pytest.raises(ValueError, match="velocities have shape"):
        isotrack.Simulation.from_state("dam_break", np.full((3, 2), 0.1), np.zeros((2, 2)))


def test_bench_frames_are_a_developed_flow_refined_beyond_the_simulated_size(monkeypatch):
    monkeypatch.setattr(bench, "DEVELOP_MAX", 400)
    bench._developed_state.cache_clear()
    try:
        coarse = bench.developed(400)
        fine = bench.developed(1600)
    finally:
        bench._developed_state.cache_clear()
    assert coarse.bench_refined == 1 and fine.bench_refined == 2
    # The coarse fluid region filled at half the spacing: about four times the particles.
    assert 3.0 * len(coarse) < len(fine) < 5.0 * len(coarse)
    assert fine.params.d == pytest.approx(coarse.params.d / 2)
    # No gaps inside the fluid: nearly every fine particle has a full neighborhood (the
    # coarse particles' own k×k blocks would leave seams of missing neighbors).
    interior = np.median(fine.neighbors)
    assert interior >= 18, interior
    # After 0.5 s the surge has crossed the 2 m tank: the initial 0.6 m column would not.
    x0, _, x1, _ = coarse.params.domain
    assert coarse.positions[:, 0].max() > x0 + 0.9 * (x1 - x0)
    # The refined frame keeps the coarse one's shape: its centroid and its extent.
    np.testing.assert_allclose(fine.positions.mean(0), coarse.positions.mean(0), atol=0.02)
    fine.step(3)  # and it runs
    assert np.isfinite(fine.positions).all()
