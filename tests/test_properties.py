"""Property tests (issue 8): invariances of the level set, the contouring, the simulation
and the model, and fuzzing of the viewer's message decoders. Hypothesis with modest example
counts so the whole file stays fast."""

from __future__ import annotations

import json

import isotrack
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from isotrack.modelfile import save_model

FAST = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])

coord = st.floats(-1.0, 1.0, allow_nan=False, allow_infinity=False)


@st.composite
def particle_sets(draw, max_n=40):
    """(N, 2) float64 positions in a 2 m box, N >= 1, with clusters (duplicates allowed)."""
    n = draw(st.integers(1, max_n))
    pts = draw(hnp.arrays(np.float64, (n, 2), elements=coord))
    # A few exact duplicates and near-duplicates: coincident particles must not break it.
    if n > 2 and draw(st.booleans()):
        pts[-1] = pts[0]
        pts[-2] = pts[1] + 1e-12
    return pts


RADIUS = 0.05
R = 0.2
# Irregular numbers so no node sits exactly at distance R of a "simple" particle position
# (φ jumps from R - r to +R there, and rounding would decide which side a node falls on).
GRID = dict(origin=(-1.3137, -1.2911), dx=0.04973, shape=(54, 54))


# --- Zhu–Bridson ---------------------------------------------------------------------------


@FAST
@given(particle_sets(), st.tuples(st.floats(-5, 5), st.floats(-5, 5)))
def test_zb_translation_invariant(pts, t):
    t = np.asarray(t)
    a = isotrack.zhu_bridson_particles(pts, RADIUS, R)
    b = isotrack.zhu_bridson_particles(pts + t, RADIUS, R)
    np.testing.assert_allclose(b, a, atol=1e-9, rtol=0)
    ga = isotrack.zhu_bridson_grid(pts, RADIUS, R, **GRID)
    o = tuple(np.asarray(GRID["origin"]) + t)
    gb = isotrack.zhu_bridson_grid(pts + t, RADIUS, R, o, GRID["dx"], GRID["shape"])
    np.testing.assert_allclose(gb, ga, atol=1e-9, rtol=0)


@FAST
@given(particle_sets(), st.randoms(use_true_random=False), st.booleans())
def test_zb_permutation_invariant(pts, rnd, per_particle_radius):
    n = pts.shape[0]
    perm = np.array(rnd.sample(range(n), n))
    radius = np.linspace(0.02, 0.06, n) if per_particle_radius else RADIUS
    rp = radius[perm] if per_particle_radius else RADIUS
    a = isotrack.zhu_bridson_particles(pts, radius, R)
    b = isotrack.zhu_bridson_particles(pts[perm], rp, R)
    np.testing.assert_allclose(b, a[perm], atol=1e-12, rtol=0)
    ga = isotrack.zhu_bridson_grid(pts, radius, R, **GRID)
    gb = isotrack.zhu_bridson_grid(pts[perm], rp, R, **GRID)
    np.testing.assert_allclose(gb, ga, atol=1e-12, rtol=0)


@FAST
@given(particle_sets(), st.floats(0.01, 100.0))
def test_zb_scales_with_positions_radius_and_R(pts, s):
    a = isotrack.zhu_bridson_particles(pts, RADIUS, R)
    b = isotrack.zhu_bridson_particles(pts * s, RADIUS * s, R * s)
    np.testing.assert_allclose(b, a * s, atol=1e-9 * s, rtol=1e-9)
    ga = isotrack.zhu_bridson_grid(pts, RADIUS, R, **GRID)
    gb = isotrack.zhu_bridson_grid(pts * s, RADIUS * s, R * s,
                                   tuple(np.asarray(GRID["origin"]) * s), GRID["dx"] * s,
                                   GRID["shape"])
    np.testing.assert_allclose(gb, ga * s, atol=1e-9 * s, rtol=1e-9)


@FAST
@given(particle_sets(), st.floats(0.0, 0.1), st.floats(0.01, 0.5))
def test_zb_particle_values_are_bounded(pts, r, big_r):
    """φ_i = |x_i − x̄| − r̄ with x_i within R of x̄: −r ≤ φ_i < R − r."""
    phi = isotrack.zhu_bridson_particles(pts, r, big_r)
    assert np.isfinite(phi).all()
    assert (phi >= -r - 1e-12).all() and (phi < big_r - r + 1e-12).all()


@settings(max_examples=20, deadline=None)
@given(hnp.arrays(np.float64, (6, 2), elements=st.floats(-1e30, 1e30)))
def test_zb_huge_coordinates_stay_finite(pts):
    phi = isotrack.zhu_bridson_particles(pts, RADIUS, R)
    assert np.isfinite(phi).all()
    g = isotrack.zhu_bridson_grid(pts, RADIUS, R, **GRID)
    assert np.isfinite(g).all()


# --- marching squares ----------------------------------------------------------------------


@st.composite
def positive_border_fields(draw):
    ny, nx = draw(st.integers(2, 24)), draw(st.integers(2, 24))
    vals = st.one_of(st.floats(-1, 1, allow_nan=False), st.sampled_from([0.0, -0.0, 1e-300]))
    f = draw(hnp.arrays(np.float64, (ny, nx), elements=vals))
    border = draw(st.floats(1e-9, 10))
    f[0, :] = f[-1, :] = f[:, 0] = f[:, -1] = border
    return f


@settings(max_examples=150, deadline=None)
@given(positive_border_fields(), st.floats(-10, 10), st.floats(1e-3, 10), st.booleans())
def test_isolines_of_positive_border_fields_are_closed_loops(field, ox, dx, f32):
    f = field.astype(np.float32) if f32 else field
    lines = isotrack.isolines(f, (ox, -ox), dx)
    ny, nx = f.shape
    for line in lines:
        assert line.ndim == 2 and line.shape[1] == 2 and line.shape[0] >= 3
        assert np.isfinite(line).all()
        np.testing.assert_array_equal(line[0], line[-1])  # closed
        x_max = ox + (nx - 1) * dx * (1 + 1e-12)
        assert (line[:, 0] >= ox - 1e-9 * dx).all() and (line[:, 0] <= x_max).all()
    if (f < 0).any():
        assert lines  # a negative node inside a positive border is enclosed by a loop


@settings(max_examples=60, deadline=None)
@given(hnp.arrays(np.float64, hnp.array_shapes(min_dims=2, max_dims=2, min_side=1, max_side=12),
                  elements=st.floats(-1e308, 1e308)))
def test_isolines_of_any_finite_field_are_finite(field):
    for line in isotrack.isolines(field, (0.0, 0.0), 0.1):
        assert np.isfinite(line).all()


# --- the simulation ------------------------------------------------------------------------

BLOCKS = [
    'rect = { min = [0.04, 0.04], max = [0.36, 0.44] }\nvelocity = [0.5, 0.0]',
    'rect = { min = [0.6, 0.04], max = [0.84, 0.28] }\nvelocity = [-0.3, 0.2]',
    'circle = { center = [0.5, 0.7], radius = 0.1 }',
]


def _scene(order) -> str:
    head = ('name = "perm"\nspacing = 0.04\nframes = 4\n[domain]\nmin = [0.0, 0.0]\n'
            'max = [1.0, 1.0]\n')
    return head + "".join(f"[[fluid]]\n{BLOCKS[i]}\n" for i in order)


def _sorted_rows(a: np.ndarray) -> np.ndarray:
    a = np.asarray(a, dtype=np.float64)
    return a[np.lexsort(a.T[::-1])]


@settings(max_examples=5, deadline=None)
@given(st.permutations(range(len(BLOCKS))))
def test_simulation_invariant_under_particle_order(tmp_path_factory, order):
    d = tmp_path_factory.mktemp("perm")
    (d / "a.toml").write_text(_scene(range(len(BLOCKS))))
    (d / "b.toml").write_text(_scene(order))
    sims = [isotrack.Simulation.from_scene(d / f"{k}.toml") for k in "ab"]
    assert len(sims[0]) == len(sims[1])
    for _ in range(3):
        for s in sims:
            s.step_frame()
    a, b = (np.hstack([s.positions, s.velocities]) for s in sims)
    sa, sb = _sorted_rows(a), _sorted_rows(b)
    np.testing.assert_allclose(sb[:, :2], sa[:, :2], atol=1e-5)
    np.testing.assert_allclose(sb[:, 2:], sa[:, 2:], atol=1e-3)
    for name in ("density", "pressure"):
        x, y = (np.sort(getattr(s, name)) for s in sims)
        np.testing.assert_allclose(y, x, rtol=1e-4, atol=1e-2)


# --- the model -----------------------------------------------------------------------------


@pytest.fixture(scope="module")
def random_model(tmp_path_factory):
    rng = np.random.default_rng(7)
    sizes = [5, 64, 32, 1]
    tensors = {}
    for k in range(3):
        tensors[f"layers.{k}.weight"] = rng.normal(0, 0.5, (sizes[k + 1], sizes[k]))
        tensors[f"layers.{k}.bias"] = rng.normal(0, 0.1, sizes[k + 1])
    path = tmp_path_factory.mktemp("model") / "random.safetensors"
    save_model(path, "proposed", tensors, layers=sizes, activation="leaky_relu",
               negative_slope=0.01, features=list(isotrack.FEATURES),
               feature_mean=[1.0, 0.5, 100.0, 1000.0, 15.0],
               feature_std=[0.5, 0.3, 80.0, 30.0, 5.0],
               target_mean=-0.008, target_std=0.003, offset_c=-0.005, training={"test": True})
    return isotrack.load_model(path)


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 3000), st.lists(st.integers(0, 3000), max_size=6), st.integers(0, 2**32 - 1))
def test_model_prediction_invariant_under_batch_splitting(random_model, n, cuts, seed):
    rng = np.random.default_rng(seed)
    X = (rng.normal(size=(n, 5)) * [0.5, 0.3, 80.0, 30.0, 5.0] + [1, 0.5, 100, 1000, 15])
    X = X.astype(np.float32)
    whole = random_model.predict(X)
    assert whole.shape == (n,) and whole.dtype == np.float32
    edges = sorted({0, n, *(min(c, n) for c in cuts)})
    parts = [random_model.predict(X[a:b]) for a, b in zip(edges[:-1], edges[1:], strict=True)]
    joined = np.concatenate(parts) if parts else np.zeros(0, np.float32)
    np.testing.assert_array_equal(joined, whole)
    # Row order does not matter either: each row is predicted on its own.
    perm = rng.permutation(n)
    np.testing.assert_array_equal(random_model.predict(X[perm]), whole[perm])


# --- the viewer's message decoders ---------------------------------------------------------

try:
    from isotrack.viewer import protocol
except ImportError:  # the viewer is optional here: skip its decoders, not the whole file
    protocol = None
needs_protocol = pytest.mark.skipif(protocol is None, reason="isotrack.viewer.protocol missing")
SCENES = ("dam_break", "pool_mouse")
MODELS = ("none", "proposed")

json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=20),
    lambda kids: (st.lists(kids, max_size=4)
                  | st.dictionaries(st.text(max_size=8), kids, max_size=4)),
    max_leaves=12,
)


@st.composite
def command_like(draw):
    """JSON objects that look like commands: a known type and plausible, wrong or extra fields."""
    kind = draw(st.sampled_from([*protocol.COMMANDS, "", "Drag", "x" * 50]))  # noqa
    msg = {"type": kind}
    for name in protocol.COMMANDS.get(kind, {}):
        if draw(st.integers(0, 9)) > 0:  # sometimes a field is missing
            msg[name] = draw(st.one_of(json_values, st.sampled_from([*SCENES, *MODELS, "phi"]),
                                       st.floats(-1e400, 1e400)))
    if draw(st.booleans()):
        msg.update(draw(st.dictionaries(st.text(max_size=6), json_values, max_size=2)))
    return json.dumps(msg, allow_nan=True)


def _parse(text):
    try:
        out = protocol.parse_command(text, SCENES, MODELS)
    except protocol.CommandError as e:
        assert str(e) and "\n" not in str(e)
        return None
    assert out["type"] in protocol.COMMANDS
    assert set(out) == {"type", *protocol.COMMANDS[out["type"]]}
    return out


@needs_protocol
@settings(max_examples=300, deadline=None)
@given(st.one_of(st.text(max_size=200), command_like(), st.binary(max_size=64),
                 st.text(alphabet="[{\"", min_size=1000, max_size=5000)))
def test_viewer_command_parser_never_raises_anything_else(text):
    out = _parse(text)
    if out is not None:
        for k, v in out.items():
            if isinstance(v, float):
                assert np.isfinite(v), (k, v)


@needs_protocol
def test_viewer_command_parser_deep_nesting_and_size_limit():
    assert _parse("[" * 100_000) is None
    assert _parse('{"type": "drag", "x": ' + "[" * 2000 + "1" + "]" * 2000 + ', "y": 0}') is None
    assert _parse('{"type": "drag", "x": 1e999, "y": 0}') is None
    assert _parse('{"type": "drag", "x": NaN, "y": 0}') is None
    assert _parse('{"type": "drag", "x": ' + "9" * 5000 + ', "y": 0}') is None
    assert _parse('{"type": "drag", "x": 0.5, "y": 0.25}') == {"type": "drag", "x": 0.5, "y": 0.25}


@st.composite
def frames(draw):
    n = draw(st.integers(0, 20))
    f32 = st.floats(width=32, allow_nan=False)
    lines = st.lists(hnp.arrays(np.float32, st.tuples(st.integers(0, 6), st.just(2)), elements=f32),
                     max_size=4)
    return protocol.Frame(
        positions=draw(hnp.arrays(np.float32, (n, 2), elements=f32)),
        values=draw(hnp.arrays(np.float32, (n,), elements=f32)),
        active=draw(hnp.arrays(np.uint8, (n,))),
        truth_lines=draw(lines), learned_lines=draw(lines),
        epoch=draw(st.integers(0, 2**32 - 1)), frame=draw(st.integers(0, 2**32 - 1)),
        seq=draw(st.integers(0, 2**32 - 1)), time=draw(st.floats(0, 1e6)),
        flags=draw(st.integers(0, 7)),
    )


def _decode(data: bytes):
    try:
        return protocol.decode_frame(data)
    except ValueError:
        return None


@needs_protocol
@settings(max_examples=100, deadline=None)
@given(frames(), st.lists(st.tuples(st.integers(0, 10**6), st.integers(0, 255)), max_size=4),
       st.integers(0, 10**6))
def test_viewer_frame_round_trip_and_mutations(fr, flips, cut):
    data = protocol.encode_frame(fr)
    back = protocol.decode_frame(data)
    np.testing.assert_array_equal(back.positions, fr.positions)
    np.testing.assert_array_equal(back.values, fr.values)
    assert len(back.truth_lines) == len(fr.truth_lines)
    for a, b in zip(back.truth_lines, fr.truth_lines, strict=True):
        np.testing.assert_array_equal(a, b)
    buf = bytearray(data)
    for i, v in flips:
        buf[i % len(buf)] ^= v
    _decode(bytes(buf))
    _decode(bytes(buf[: cut % (len(buf) + 1)]))


@needs_protocol
@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=300))
def test_viewer_frame_decoder_on_arbitrary_bytes(data):
    _decode(protocol.MAGIC + (1).to_bytes(2, "little") + data)
    _decode(data)
