"""The bad-input table (docs/bad_input.md), row by row.

Every row of the table has an id; `API_CASES` and `CLI_CASES` hold one case per id and a
test checks that the table and the cases list the same ids. Python API rows check the
exception type and message (or, for inputs that must be accepted, the result); CLI rows run
`python -m isotrack.cli ...` in a subprocess and check a non-zero exit, exactly one stderr
line starting `isotrack: error:` and no traceback. The CLI subprocesses run in parallel (a
module fixture), each with a time limit, so a hang fails its row instead of the suite.
"""

from __future__ import annotations

import re
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import h5py
import isotrack
import numpy as np
import pytest
from conftest import TINY_SCENE
from isotrack.modelfile import save_model

ROOT = Path(__file__).resolve().parents[1]
TABLE = ROOT / "docs" / "bad_input.md"

TINY = TINY_SCENE.lstrip()  # conftest's tiny scene; line numbers as in docs/bad_input.md
# Scenes whose lattice work is huge although the fluid itself is small (issue 8 findings).
HUGE_DOMAIN = TINY.replace("max = [1.0, 0.6]", "max = [1000.0, 1000.0]").replace(
    "spacing = 0.04", "spacing = 0.001").replace("max = [0.3, 0.4]", "max = [0.05, 0.05]")
THIN_POLYGON = TINY.replace("max = [1.0, 0.6]", "max = [1000.0, 1000.0]").replace(
    "spacing = 0.04", "spacing = 0.001").replace(
    "rect = { min = [0.0, 0.0], max = [0.3, 0.4] }",
    "polygon = [[0.0, 0.0], [1000.0, 1000.0], [1000.0, 999.999]]")
DOMAIN_1E30 = TINY.replace("max = [1.0, 0.6]", "max = [1e30, 1e30]")

HANG_LIMIT = 30.0  # seconds a rejected scene may take at most (it should take milliseconds)


def _model_tensors(sizes, rng):
    t = {}
    for k in range(len(sizes) - 1):
        t[f"layers.{k}.weight"] = rng.normal(0, 0.3, (sizes[k + 1], sizes[k]))
        t[f"layers.{k}.bias"] = np.zeros(sizes[k + 1])
    return t


def _save(path, arch="proposed", sizes=(5, 64, 32, 1), tensors=None, **kw):
    rng = np.random.default_rng(0)
    args = dict(layers=list(sizes), activation="leaky_relu", negative_slope=0.01,
                features=list(isotrack.FEATURES), feature_mean=[1.0, 0.3, 0.0, 1000.0, 15.0],
                feature_std=[0.5, 0.2, 50.0, 30.0, 5.0], target_mean=-0.009, target_std=0.002,
                offset_c=0.0, training={"test": True})
    args.update(kw)
    tensors = tensors if tensors is not None else _model_tensors(sizes, rng)
    return save_model(path, arch, tensors, **args)


def _replace_same_length(src: Path, dst: Path, old: bytes, new: bytes) -> Path:
    b = src.read_bytes()
    assert len(old) == len(new) and old in b, (old, new)
    dst.write_bytes(b.replace(old, new, 1))
    return dst


@pytest.fixture(scope="module")
def d(tmp_path_factory) -> Path:
    """A folder of good and bad inputs shared by every row."""
    from isotrack.dataset import build_dataset
    from isotrack.simulate import simulate_to_h5

    d = tmp_path_factory.mktemp("bad")
    (d / "tiny.toml").write_text(TINY)
    (d / "badkey.toml").write_text(TINY.replace("rect = ", "rectangle = "))
    (d / "syntax.toml").write_text(TINY.replace("[domain]", "[domain"))
    (d / "huge_domain.toml").write_text(HUGE_DOMAIN)
    (d / "thin_polygon.toml").write_text(THIN_POLYGON)
    (d / "domain_1e30.toml").write_text(DOMAIN_1E30)
    run = simulate_to_h5(d / "tiny.toml", d / "run.h5", frames=3, progress=False)
    raw = run.read_bytes()
    (d / "trunc.h5").write_bytes(raw[: len(raw) // 3])
    (d / "garbage.h5").write_bytes(np.random.default_rng(0).bytes(20_000))
    (d / "empty.h5").write_bytes(b"")
    with h5py.File(d / "nodata.h5", "w") as f:
        f["something"] = 1
    # Passes the "is a simulation file" check, but the arrays do not fit together.
    with h5py.File(run, "r") as src, h5py.File(d / "mismatch.h5", "w") as f:
        for k in src:
            f[k] = src[k][()]
        for k, v in src.attrs.items():
            f.attrs[k] = v
        del f["density"]
        f["density"] = np.ones((3, 7), np.float32)
    with h5py.File(run, "r") as src, h5py.File(d / "nanrun.h5", "w") as f:
        for k in src:
            f[k] = src[k][()]
        for k, v in src.attrs.items():
            f.attrs[k] = v
        p = f["pressure"][()]
        p[1, 3] = np.nan
        del f["pressure"]
        f["pressure"] = p
    for sub, src in (("badruns", "garbage.h5"), ("truncruns", "trunc.h5"),
                     ("mmruns", "mismatch.h5"), ("nanruns", "nanrun.h5"), ("goodruns", "run.h5")):
        (d / sub).mkdir()
        (d / sub / "tiny.h5").write_bytes((d / src).read_bytes())
    build_dataset([run], d / "data.h5", block_frames=1, preset="paper")
    # model files
    good = _save(d / "good.safetensors")
    raw = good.read_bytes()
    (d / "mtrunc.safetensors").write_bytes(raw[: len(raw) // 2])
    (d / "mtrunc8.safetensors").write_bytes(raw[:6])
    (d / "mempty.safetensors").write_bytes(b"")
    (d / "mgarbage.safetensors").write_bytes(np.random.default_rng(1).bytes(4000))
    _replace_same_length(good, d / "future.safetensors", b'"version":"2"', b'"version":"7"')
    _replace_same_length(good, d / "wrongfeat.safetensors", b'\\"rho\\"', b'\\"rh0\\"')
    _replace_same_length(good, d / "dupfeat.safetensors", b'\\"N\\"]', b'\\"x\\"]')
    _replace_same_length(good, d / "wrongformat.safetensors", b"isotrack-model", b"isotrack-mode1")
    _replace_same_length(good, d / "badshape.safetensors", b'"shape":[64,5]', b'"shape":[5,64]')
    lstm_shapes = {"lstm.weight_ih_l0": (16, 6), "lstm.weight_hh_l0": (16, 4), "lstm.bias_ih_l0": (16,),
                   "lstm.bias_hh_l0": (16,), "head.weight": (1, 4), "head.bias": (1,)}
    _save(d / "lstm.safetensors", arch="lstm", sizes=(6, 4, 1), activation="none",
          tensors={k: np.zeros(s) for k, s in lstm_shapes.items()}, hidden_size=4, window=3)
    for sub, src in (("goodmodels", "good.safetensors"), ("badmodels", "mtrunc.safetensors")):
        (d / sub).mkdir()
        (d / sub / "proposed.safetensors").write_bytes((d / src).read_bytes())
    (d / "nomodels").mkdir()
    (d / "sub").mkdir()
    return d


# --- Python API rows -----------------------------------------------------------------------

P = np.random.default_rng(3).random((60, 2)) * 0.5
FEAT = np.random.default_rng(4).random((40, 5)).astype(np.float32) * [1, 1, 100, 1000, 20]
zp, zg, iso = isotrack.zhu_bridson_particles, isotrack.zhu_bridson_grid, isotrack.isolines
G = ((0.0, 0.0), 0.02, (30, 30))
FIELD = np.random.default_rng(5).standard_normal((20, 30))


def _same(a, b):
    if isinstance(a, list):
        assert len(a) == len(b)
        for x, y in zip(a, b, strict=True):
            np.testing.assert_array_equal(x, y)
    else:
        np.testing.assert_array_equal(a, b)
    return True


def _finite(out):
    arrs = out if isinstance(out, list) else [out]
    return all(np.isfinite(a).all() for a in arrs)


def _model(d, name="good"):
    return isotrack.load_model(d / f"{name}.safetensors")


def _scene_in_subprocess(path: Path) -> tuple[int, str]:
    """Build a simulation of `path` in a child process (killed after HANG_LIMIT seconds)."""
    code = ("import isotrack, sys\ntry:\n    isotrack.Simulation.from_scene(sys.argv[1])\n"
            "except ValueError as e:\n    print(f'ValueError: {e}', file=sys.stderr)\n"
            "    sys.exit(3)\n")
    try:
        r = subprocess.run([sys.executable, "-c", code, str(path)], capture_output=True,
                           text=True, timeout=HANG_LIMIT)
    except subprocess.TimeoutExpired:
        pytest.fail(f"building {path.name} hung (killed after {HANG_LIMIT} s)")
    return r.returncode, r.stderr


def _rejected_quickly(path: Path, pattern: str) -> bool:
    rc, err = _scene_in_subprocess(path)
    assert rc == 3 and re.search(pattern, err), (rc, err[-500:])
    return True


def _sim():
    return isotrack.Simulation.from_scene("dam_break", spacing=0.05)


def _dataset(d, name):
    from isotrack.dataset import build_dataset

    return build_dataset([d / name], d / "sub" / f"ds_{name}", block_frames=1, preset="paper")


def _train(d, data="data.h5", **kw):
    from isotrack.train import train

    args = dict(epochs=1, device="cpu", progress=False)
    args.update(kw)
    return train("one_layer", d / data, d / "sub" / "t.safetensors", **args)


# id -> (call(d), expected). expected: (ExceptionType, regex) or a predicate on the result.
API_CASES = {
    # positions
    "zb-nan-positions": (lambda d: zp(np.array([[np.nan, 0.0]]), 0.01, 0.04),
                         (ValueError, r"positions must be finite; element \(0, 0\) is nan")),
    "zb-inf-positions": (lambda d: zp(np.array([[0.0, np.inf]]), 0.01, 0.04),
                         (ValueError, r"positions must be finite")),
    "zb-empty-positions": (lambda d: zp(np.zeros((0, 2)), 0.01, 0.04),
                           lambda out: out.shape == (0,)),
    "grid-empty-positions": (lambda d: zg(np.zeros((0, 2)), 0.01, 0.04, *G),
                             lambda out: (out == 0.04).all()),
    "zb-empty-1d": (lambda d: zp(np.zeros(0), 0.01, 0.04),
                    (ValueError, r"positions must have shape \(N, 2\), got \(0,\)")),
    "zb-wrong-shape": (lambda d: zp(np.zeros((4, 3)), 0.01, 0.04),
                       (ValueError, r"positions must have shape \(N, 2\), got \(4, 3\)")),
    "zb-3d-array": (lambda d: zp(np.zeros((2, 2, 2)), 0.01, 0.04),
                    (ValueError, r"positions must have shape \(N, 2\)")),
    "zb-int-dtype": (lambda d: zp(np.zeros((4, 2), int), 0.01, 0.04),
                     (TypeError, r"positions must be float32 or float64, got dtype int64")),
    "zb-object-dtype": (lambda d: zp(np.zeros((4, 2), object), 0.01, 0.04),
                        (TypeError, r"float32 or float64, got dtype object")),
    "zb-non-contiguous": (lambda d: (zp(np.asfortranarray(P), 0.01, 0.04),
                                     zp(np.repeat(P, 2, axis=0)[::2], 0.01, 0.04)),
                          lambda out: _same(out[0], zp(P, 0.01, 0.04)) and _same(out[1], out[0])),
    "zb-float32": (lambda d: zp(P.astype(np.float32), 0.01, 0.04),
                   lambda out: _same(out, zp(P.astype(np.float32).astype(np.float64), 0.01, 0.04))),
    "zb-huge-coordinates": (lambda d: (zp(np.array([[1e30, 1e30], [0, 0], [1e30, 0.0]]), 0.01,
                                          0.04),
                                       zg(np.array([[1e30, -1e30], [0.0, 0.0]]), 0.01, 0.04, *G)),
                            lambda out: _finite(list(out))),
    # lengths
    "zb-R-zero": (lambda d: zp(P, 0.01, 0.0), (ValueError, r"R must be a positive finite length")),
    "zb-R-negative": (lambda d: zp(P, 0.01, -1), (ValueError, r"R must be a positive finite")),
    "zb-R-nan": (lambda d: zp(P, 0.01, np.nan), (ValueError, r"R must be a positive finite")),
    "zb-R-inf": (lambda d: zp(P, 0.01, np.inf), (ValueError, r"R must be a positive finite")),
    "zb-radius-negative": (lambda d: zp(P, -0.01, 0.04),
                           (ValueError, r"radius must be a non-negative finite length")),
    "zb-radius-array-length": (lambda d: zp(P, np.ones(3), 0.04),
                               (ValueError, r"radius has 3 values for 60 particles")),
    "zb-radius-array-nan": (lambda d: zp(P, np.full(60, np.nan), 0.04),
                            (ValueError, r"radius must be finite")),
    "zb-radius-not-a-number": (lambda d: zp(P, "big", 0.04),
                               (TypeError, r"radius must be a number \(metres\)")),
    "grid-dx-zero": (lambda d: zg(P, 0.01, 0.04, (0, 0), 0.0, (5, 5)),
                     (ValueError, r"dx must be a positive finite length")),
    "grid-dx-negative": (lambda d: zg(P, 0.01, 0.04, (0, 0), -0.1, (5, 5)),
                         (ValueError, r"dx must be a positive finite length")),
    "grid-shape-zero": (lambda d: zg(P, 0.01, 0.04, (0, 0), 0.1, (0, 5)),
                        (ValueError, r"shape must be positive")),
    "grid-shape-negative": (lambda d: zg(P, 0.01, 0.04, (0, 0), 0.1, (5, -5)),
                            (ValueError, r"shape must be positive")),
    "grid-origin-nan": (lambda d: zg(P, 0.01, 0.04, (np.nan, 0), 0.1, (5, 5)),
                        (ValueError, r"origin must be two finite numbers")),
    "grid-beyond-memory-guard": (lambda d: zg(P, 0.01, 0.04, (0, 0), 0.01, (100_000, 100_000)),
                                 (ValueError, r"exceeds the memory guard of 100000000 nodes")),
    "grid-shape-overflow": (lambda d: zg(P, 0.01, 0.04, (0, 0), 0.01, (2**40, 2**40)),
                            (ValueError, r"memory guard")),
    "grid-shape-beyond-int64": (lambda d: zg(P, 0.01, 0.04, (0, 0), 0.01, (2**64, 2)),
                                (ValueError, r"memory guard")),
    "reconstruct-phi-nan": (lambda d: isotrack.reconstruct_grid(P, np.full(60, np.nan), 0.01,
                                                                0.04, *G),
                            (ValueError, r"phi_particles must be finite")),
    "reconstruct-phi-length": (lambda d: isotrack.reconstruct_grid(P, np.zeros(5), 0.01, 0.04, *G),
                               (ValueError, r"phi_particles has 5 values for 60 particles")),
    # isolines
    "iso-nan-field": (lambda d: iso(np.full((3, 3), np.nan), (0, 0), 0.1),
                      (ValueError, r"field contains NaN")),
    "iso-inf-field": (lambda d: iso(np.array([[np.inf, -1.0], [1.0, -np.inf]]), (0, 0), 0.1),
                      (ValueError, r"field must be finite")),
    "iso-huge-values": (lambda d: iso(FIELD * 1e300, (1e30, -1e30), 1e20), _finite),
    "iso-1d-field": (lambda d: iso(np.zeros(5), (0, 0), 0.1),
                     (ValueError, r"field must be 2-D \(ny, nx\), got shape \(5,\)")),
    "iso-empty-field": (lambda d: iso(np.zeros((0, 4)), (0, 0), 0.1),
                        (ValueError, r"grid shape must be positive")),
    "iso-int-field": (lambda d: iso(np.zeros((3, 3), int), (0, 0), 0.1),
                      (TypeError, r"field must be float32 or float64")),
    "iso-non-contiguous": (lambda d: iso(np.asfortranarray(FIELD), (0, 0), 0.1),
                           lambda out: _same(out, iso(FIELD, (0, 0), 0.1))),
    "iso-level-nan": (lambda d: iso(FIELD, (0, 0), 0.1, level=np.nan),
                      (ValueError, r"level must be finite")),
    "iso-dx-zero": (lambda d: iso(FIELD, (0, 0), 0.0), (ValueError, r"dx must be a positive")),
    # model inference
    "predict-nan-features": (lambda d: _model(d).predict(np.full((3, 5), np.nan, np.float32)),
                             (ValueError, r"features must be finite; row 0 has NaN")),
    "predict-inf-features": (lambda d: _model(d).predict(np.full((3, 5), np.inf)),
                             (ValueError, r"features must be finite")),
    "predict-beyond-float32": (lambda d: _model(d).predict(np.full((3, 5), 1e300)),
                               (ValueError, r"features must be finite")),
    "predict-huge-features": (lambda d: _model(d).predict(np.full((3, 5), 1e30, np.float32)),
                              lambda out: out.shape == (3,)),
    "predict-empty": (lambda d: _model(d).predict(np.zeros((0, 5), np.float32)),
                      lambda out: out.shape == (0,)),
    "predict-wrong-columns": (lambda d: _model(d).predict(np.zeros((3, 4), np.float32)),
                              (ValueError, r"features must have shape \(N, 5\) with columns "
                                           r"x, y, p, rho, N; got \(3, 4\)")),
    "predict-1d": (lambda d: _model(d).predict(np.zeros(5, np.float32)),
                   (ValueError, r"features must have shape \(N, 5\)")),
    "predict-int-dtype": (lambda d: _model(d).predict(np.zeros((3, 5), int)),
                          (TypeError, r"features must be float32 or float64")),
    "predict-non-contiguous": (lambda d: (_model(d).predict(np.asfortranarray(FEAT)),
                                          _model(d).predict(FEAT.astype(np.float64)[:, :])),
                               lambda out: _same(out[0], out[1])),
    # model files
    # the tracker, baselines, simulations from a state, run-file parameters
    "tracker-dx-zero": (lambda d: isotrack.Tracker(_sim().params, dx_factor=0.0),
                        (ValueError, r"dx_factor must be a positive finite number \(the grid spacing in units of d\), got 0\.0")),
    "tracker-model-path": (lambda d: isotrack.Tracker(_sim().params, model=str(d / "good.safetensors")),
                           (TypeError, r"model must be an isotrack\.Model, got str")),
    "tracker-nan-phi-hat": (lambda d: isotrack.Tracker(_sim().params).frame(_sim(), phi_hat=np.full(len(_sim()), np.nan)),
                            (ValueError, r"phi_hat must be finite; element \(0,\) is nan")),
    "constant-nan": (lambda d: isotrack.constant_model(float("nan")),
                     (ValueError, r"value must be finite, got nan")),
    "constant-like-path": (lambda d: isotrack.constant_model(0.0, like="m.safetensors"),
                           (TypeError, r"like must be an isotrack\.Model, got str")),
    "from-state-shape-mismatch": (lambda d: isotrack.Simulation.from_state("dam_break", np.full((3, 2), 0.1),
                                                                           np.zeros((2, 2))),
                                  (ValueError, r"velocities have shape \(2, 2\) for positions of shape \(3, 2\)")),
    "from-state-outside": (lambda d: isotrack.Simulation.from_state("dam_break", np.array([[-5.0, 0.1]]),
                                                                    np.zeros((1, 2))),
                           (ValueError, r"particle 0 at \(-5, 0\.1\) is outside the domain")),
    "params-old-run-file": (lambda d: isotrack.Params.from_attrs({"d": 0.02, "format_version": 1}),
                            (ValueError, r"the run file \(format 1\) lacks the parameters .*simulate it again")),
    "model-missing": (lambda d: isotrack.load_model(d / "nope.safetensors"),
                      (FileNotFoundError, r"model file not found")),
    "model-directory": (lambda d: isotrack.load_model(d), (FileNotFoundError, r"not found")),
    "model-empty-file": (lambda d: _model(d, "mempty"),
                         (ValueError, r"model: file is truncated or not a safetensors file \(0 bytes\)")),
    "model-truncated-header": (lambda d: _model(d, "mtrunc8"),
                               (ValueError, r"file is truncated or not a safetensors file \(6 bytes\)")),
    "model-truncated": (lambda d: _model(d, "mtrunc"),
                        (ValueError, r"file is truncated \(tensor `layers\.\d+\.weight` ends at byte \d+")),
    "model-garbage": (lambda d: _model(d, "mgarbage"),
                      (ValueError, r"file is truncated or corrupt \(header claims \d+ bytes")),
    "model-future-version": (lambda d: _model(d, "future"),
                             (ValueError, r"model file version 7 is newer than this isotrack "
                                          r"supports \(2\)")),
    "model-wrong-feature": (lambda d: _model(d, "wrongfeat"),
                            (ValueError, r"unknown feature name `rh0`")),
    "model-duplicate-feature": (lambda d: _model(d, "dupfeat"),
                                (ValueError, r"duplicate feature")),
    "model-wrong-format-tag": (lambda d: _model(d, "wrongformat"),
                               (ValueError, r"format tag .*isotrack-mode1")),
    "model-wrong-tensor-shape": (lambda d: _model(d, "badshape"),
                                 (ValueError, r"tensor `layers.0.weight` has shape \[5, 64\]")),
    "model-lstm-native": (lambda d: _model(d, "lstm"),
                          (ValueError, r"LSTM model runs in PyTorch only")),
    "modelfile-truncated": (lambda d: __import__("isotrack.modelfile").modelfile.load_model_file(
        d / "mtrunc.safetensors"), (ValueError, r"truncated")),
    # scenes and simulations
    "scene-unknown-name": (lambda d: isotrack.Simulation.from_scene("dam_brake"),
                           (ValueError, r"unknown scene 'dam_brake'; built-in scenes: bunny")),
    "scene-missing-file": (lambda d: isotrack.Simulation.from_scene(d / "nope.toml"),
                           (FileNotFoundError, r"scene file not found")),
    "scene-unknown-key": (lambda d: isotrack.Simulation.from_scene(d / "badkey.toml"),
                          (ValueError, r"scene: line 8: unknown field `rectangle`")),
    "scene-syntax-error": (lambda d: isotrack.Simulation.from_scene(d / "syntax.toml"),
                           (ValueError, r"scene: line \d+")),
    "scene-spacing-zero": (lambda d: isotrack.Simulation.from_scene("dam_break", spacing=0),
                           (ValueError, r"spacing must be a positive finite length")),
    "scene-spacing-negative": (lambda d: isotrack.Simulation.from_scene("dam_break", spacing=-1),
                               (ValueError, r"spacing must be a positive")),
    "scene-spacing-nan": (lambda d: isotrack.Simulation.from_scene("dam_break", spacing=np.nan),
                          (ValueError, r"spacing must be a positive")),
    "scene-particle-guard": (lambda d: isotrack.Simulation.from_scene("dam_break", spacing=1e-5),
                             (ValueError, r"more than the limit of 20000000")),
    "scene-huge-domain": (lambda d: _rejected_quickly(d / "huge_domain.toml", r"ValueError: scene"),
                          lambda out: out),
    "scene-thin-polygon": (lambda d: _rejected_quickly(d / "thin_polygon.toml",
                                                       r"ValueError: scene"), lambda out: out),
    "scene-domain-1e30": (lambda d: _rejected_quickly(d / "domain_1e30.toml", r"ValueError: scene"),
                          lambda out: out),
    "scene-seed-negative": (lambda d: isotrack.Simulation.from_scene("dam_break", seed=-1),
                            (ValueError, r"seed must be non-negative")),
    "drag-nan": (lambda d: _sim().set_drag(np.nan, 0.3), (ValueError, r"drag position must be "
                                                                       r"finite")),
    "drag-radius-zero": (lambda d: _sim().set_drag(0.3, 0.3, 0.0),
                         (ValueError, r"drag radius must be positive")),
    "drag-huge-position": (lambda d: (lambda s: (s.set_drag(1e30, -1e30), s.step_frame(),
                                                 s.positions.copy())[-1])(_sim()), _finite),
    "state-nan": (lambda d: (lambda s: s.set_state(np.full((len(s), 2), np.nan, np.float32),
                                                   np.zeros((len(s), 2), np.float32), 0.0, 0))(
        _sim()), (ValueError, r"state must be finite")),
    "state-wrong-count": (lambda d: _sim().set_state(np.zeros((3, 2), np.float32),
                                                     np.zeros((3, 2), np.float32), 0.0, 0),
                          (ValueError, r"state has 3 positions and 3 velocities for \d+ "
                                       r"particles")),
    "simulate-frames-zero": (lambda d: __import__("isotrack.simulate").simulate.simulate_to_h5(
        d / "tiny.toml", d / "sub" / "f0.h5", frames=0, progress=False),
        (ValueError, r"frames must be at least 1")),
    # simulation / dataset files
    "dataset-corrupt-run": (lambda d: _dataset(d, "garbage.h5"),
                            (ValueError, r"is not a readable HDF5 file")),
    "dataset-truncated-run": (lambda d: _dataset(d, "trunc.h5"),
                              (ValueError, r"is not a readable HDF5 file .*truncated")),
    "dataset-empty-file": (lambda d: _dataset(d, "empty.h5"),
                           (ValueError, r"is not a readable HDF5 file")),
    "dataset-missing-datasets": (lambda d: _dataset(d, "nodata.h5"),
                                 (ValueError, r"lacks dataset\(s\) \['/positions'")),
    "dataset-mismatched-shapes": (lambda d: _dataset(d, "mismatch.h5"),
                                  (ValueError, r"/density has shape \(3, 7\), "
                                               r"expected \(3, \d+\)")),
    "dataset-nan-values": (lambda d: _dataset(d, "nanrun.h5"),
                           (ValueError, r"feature 'p' has 1 non-finite values")),
    "dataset-val-fraction": (lambda d: __import__("isotrack.dataset").dataset.build_dataset(
        [d / "run.h5"], d / "sub" / "vf.h5", val_fraction=1.0, preset="paper"),
        (ValueError, r"val_fraction must be in \[0, 1\)")),
    "train-epochs-zero": (lambda d: _train(d, epochs=0), (ValueError, r"epochs must be >= 1")),
    "train-not-a-dataset": (lambda d: _train(d, data="run.h5"),
                            (ValueError, r"lacks dataset\(s\) \['/features'")),
    "train-unknown-feature": (lambda d: _train(d, features=["x", "q"]),
                              (ValueError, r"unknown feature name\(s\) \['q'\]")),
    "render-frame-out-of-range": (lambda d: __import__("isotrack.render").render.render_run(
        d / "run.h5", d / "sub" / "r", frames=[999], progress=False),
        (ValueError, r"frame\(s\) \[999\] out of range: the run has 3 completed frames")),
    "render-not-a-run": (lambda d: __import__("isotrack.render").render.render_run(
        d / "nodata.h5", d / "sub" / "r", progress=False),
        (ValueError, r"is not an isotrack simulation file")),
}


@pytest.mark.parametrize("case", sorted(API_CASES))
def test_api_row(d, case):
    call, expected = API_CASES[case]
    t0 = time.monotonic()
    if isinstance(expected, tuple):
        with pytest.raises(expected[0]) as info:
            call(d)
        assert type(info.value) is expected[0] or expected[0] is OSError, type(info.value)
        msg = str(info.value)
        assert re.search(expected[1], msg), msg
        assert "\n" not in msg.strip(), msg
    else:
        assert expected(call(d))
    assert time.monotonic() - t0 < HANG_LIMIT + 5


# --- CLI rows ------------------------------------------------------------------------------

# id -> (arguments with {d} for the fixture folder, stderr regex after "isotrack: error: ")
CLI_CASES = {
    "cli-no-command": ("", r"the following arguments are required: COMMAND"),
    "cli-demo-frames-zero": ("demo --frames 0 --out {d}/sub/demo",
                             r"--frames: expected a positive integer, got '0'"),
    "cli-view-measure-bad-spacing": ("view-measure --spacings 0.01,abc",
                                     r"--spacings: expected comma-separated positive spacings"),
    "cli-view-measure-seconds-zero": ("view-measure --seconds 0",
                                      r"--seconds: expected a positive number, got '0'"),
    "cli-unknown-command": ("frobnicate", r"invalid choice: 'frobnicate'"),
    "cli-simulate-frames-zero": ("simulate {d}/tiny.toml --frames 0 --out {d}/sub/x.h5",
                                 r"--frames: expected a positive integer, got '0'"),
    "cli-simulate-spacing-negative": ("simulate {d}/tiny.toml --spacing -1 --out {d}/sub/x.h5",
                                      r"--spacing: expected a positive number, got '-1'"),
    "cli-simulate-spacing-zero": ("simulate {d}/tiny.toml --spacing 0 --out {d}/sub/x.h5",
                                  r"--spacing: expected a positive number, got '0'"),
    "cli-simulate-spacing-nan": ("simulate {d}/tiny.toml --spacing nan --out {d}/sub/x.h5",
                                 r"--spacing: expected a positive number, got 'nan'"),
    "cli-simulate-spacing-tiny": ("simulate {d}/tiny.toml --spacing 1e-7 --out {d}/sub/x.h5",
                                  r"more than the limit of 20000000"),
    "cli-simulate-seed-negative": ("simulate {d}/tiny.toml --seed -3 --out {d}/sub/x.h5",
                                   r"--seed: expected a non-negative integer"),
    "cli-simulate-unknown-scene": ("simulate dam_brake --out {d}/sub/x.h5",
                                   r"unknown scene 'dam_brake'"),
    "cli-simulate-unknown-key": ("simulate {d}/badkey.toml --out {d}/sub/x.h5",
                                 r"unknown field `rectangle`"),
    "cli-simulate-syntax-error": ("simulate {d}/syntax.toml --out {d}/sub/x.h5",
                                  r"scene: line \d+"),
    "cli-simulate-missing-scene-file": ("simulate {d}/nope.toml --out {d}/sub/x.h5",
                                        r"scene file not found"),
    "cli-simulate-huge-domain": ("simulate {d}/huge_domain.toml --frames 2 --out {d}/sub/h.h5",
                                 r"scene: "),
    "cli-simulate-domain-1e30": ("simulate {d}/domain_1e30.toml --frames 2 --out {d}/sub/h2.h5",
                                 r"scene: "),
    "cli-simulate-exists": ("simulate {d}/tiny.toml --frames 3 --out {d}/run.h5",
                            r"exists; pass --force to overwrite or --resume"),
    "cli-simulate-no-out-dir": ("simulate {d}/tiny.toml --out {d}/nodir/x.h5",
                                r"output directory .*nodir does not exist"),
    "cli-simulate-resume-corrupt": ("simulate {d}/tiny.toml --frames 3 --resume --out "
                                    "{d}/badruns/tiny.h5", r"tiny.h5"),
    "cli-simulate-resume-other-frames": ("simulate {d}/tiny.toml --frames 5 --resume --out "
                                         "{d}/goodruns/tiny.h5",
                                         r"cannot resume: the file was created for 3 frames"),
    "cli-render-frames-999": ("render {d}/run.h5 --frames 999 --out {d}/sub/r",
                              r"frame\(s\) \[999\] out of range: the run has 3 completed frames"),
    "cli-render-frames-garbage": ("render {d}/run.h5 --frames a,b --out {d}/sub/r",
                                  r"--frames: expected comma-separated integers"),
    "cli-render-dx-zero": ("render {d}/run.h5 --dx 0 --out {d}/sub/r",
                           r"--dx: expected a positive number"),
    "cli-render-dx-beyond-guard": ("render {d}/run.h5 --dx 1e-5 --out {d}/sub/r",
                                   r"exceeds the memory guard"),
    "cli-render-corrupt": ("render {d}/garbage.h5 --out {d}/sub/r",
                           r"garbage.h5 is not a readable HDF5 file"),
    "cli-render-truncated": ("render {d}/trunc.h5 --out {d}/sub/r",
                             r"trunc.h5 is not a readable HDF5 file .*truncated"),
    "cli-render-empty-file": ("render {d}/empty.h5 --out {d}/sub/r",
                              r"empty.h5 is not a readable HDF5 file"),
    "cli-render-not-a-run": ("render {d}/nodata.h5 --out {d}/sub/r",
                             r"nodata.h5 is not an isotrack simulation file"),
    "cli-render-missing": ("render {d}/nope.h5 --out {d}/sub/r", r"simulation file not found"),
    "cli-export-vtk-corrupt": ("export-vtk {d}/garbage.h5 --out {d}/sub/v",
                               r"garbage.h5 is not a readable HDF5 file"),
    "cli-export-vtk-truncated": ("export-vtk {d}/trunc.h5 --out {d}/sub/v",
                                 r"trunc.h5 is not a readable HDF5 file"),
    "cli-export-vtk-not-a-run": ("export-vtk {d}/nodata.h5 --out {d}/sub/v",
                                 r"is not an isotrack simulation file"),
    "cli-dataset-frames-zero": ("dataset --scenes {d}/tiny.toml --frames 0 --out {d}/sub/d.h5",
                                r"--frames: expected a positive integer, got '0'"),
    "cli-dataset-corrupt-run": ("dataset --scenes {d}/tiny.toml --frames 3 --runs-dir "
                                "{d}/badruns --out {d}/sub/d.h5", r"tiny.h5"),
    "cli-dataset-truncated-run": ("dataset --scenes {d}/tiny.toml --frames 3 --runs-dir "
                                  "{d}/truncruns --out {d}/sub/d.h5", r"tiny.h5"),
    "cli-dataset-mismatched-run": ("dataset --scenes {d}/tiny.toml --frames 3 --runs-dir "
                                   "{d}/mmruns --out {d}/sub/d.h5",
                                   r"/density has shape \(3, 7\)"),
    # the default (surface) preset's features refuse the NaN, the paper preset's rows too
    "cli-dataset-nan-run": ("dataset --scenes {d}/tiny.toml --frames 3 --runs-dir "
                            "{d}/nanruns --out {d}/sub/d.h5", r"pressure must be finite \(particle 3: .*NaN\)"),
    "cli-dataset-nan-run-paper": ("dataset --scenes {d}/tiny.toml --frames 3 --runs-dir "
                                  "{d}/nanruns --preset paper --out {d}/sub/d.h5", r"non-finite values"),
    "cli-dataset-val-fraction": ("dataset --scenes {d}/tiny.toml --frames 3 --runs-dir "
                                 "{d}/goodruns --val-fraction 1.5 --out {d}/sub/d.h5",
                                 r"val_fraction must be in \[0, 1\)"),
    "cli-train-epochs-zero": ("train --data {d}/data.h5 --out {d}/sub/m.safetensors --epochs 0",
                              r"--epochs: expected a positive integer, got '0'"),
    "cli-train-lr-negative": ("train --data {d}/data.h5 --out {d}/sub/m.safetensors --lr -1",
                              r"--lr: expected a positive number"),
    "cli-train-corrupt-data": ("train --data {d}/garbage.h5 --out {d}/sub/m.safetensors",
                               r"garbage.h5 is not a readable HDF5 file"),
    "cli-train-not-a-dataset": ("train --data {d}/run.h5 --out {d}/sub/m.safetensors",
                                r"lacks dataset\(s\) \['/features'"),
    "cli-train-missing-data": ("train --data {d}/nope.h5 --out {d}/sub/m.safetensors",
                               r"nope.h5 does not exist"),
    "cli-train-unknown-feature": ("train --data {d}/data.h5 --out {d}/sub/m.safetensors "
                                  "--features x,q --epochs 1", r"unknown feature name\(s\)"),
    "cli-export-corrupt-model": ("export {d}/mgarbage.safetensors --out {d}/sub/m.onnx",
                                 r"mgarbage.safetensors"),
    "cli-export-truncated-model": ("export {d}/mtrunc.safetensors --out {d}/sub/m.onnx",
                                   r"truncated"),
    "cli-export-future-model": ("export {d}/future.safetensors --out {d}/sub/m.onnx",
                                r"version 7 is newer than this isotrack supports"),
    "cli-export-wrong-feature": ("export {d}/wrongfeat.safetensors --out {d}/sub/m.onnx",
                                 r"unknown feature name `rh0`"),
    "cli-export-missing-model": ("export {d}/nope.safetensors --out {d}/sub/m.onnx",
                                 r"does not exist"),
    "cli-export-unknown-format": ("export {d}/good.safetensors --format tflite",
                                  r"unknown export format 'tflite'"),
    "cli-evaluate-frames-zero": ("evaluate --models {d}/goodmodels --out {d}/sub/e --frames 0",
                                 r"--frames: expected a positive integer"),
    "cli-evaluate-no-models": ("evaluate --models {d}/nomodels --out {d}/sub/e",
                               r"no .safetensors model files"),
    "cli-evaluate-missing-models": ("evaluate --models {d}/nope --out {d}/sub/e",
                                    r"models directory not found"),
    "cli-evaluate-corrupt-model": ("evaluate --models {d}/badmodels --out {d}/sub/e",
                                   r"proposed.safetensors"),
    "cli-evaluate-train-scene": ("evaluate --models {d}/goodmodels --scenes train --out "
                                 "{d}/sub/e", r"used for training and cannot be test scenes"),
    "cli-evaluate-corrupt-run": ("evaluate --models {d}/goodmodels --scenes {d}/tiny.toml "
                                 "--frames 3 --runs-dir {d}/badruns --out {d}/sub/e "
                                 "--no-baselines", r"tiny.h5"),
}

CLI_TIMEOUT = 60.0


@pytest.fixture(scope="module")
def cli_results(d):
    """Run every CLI row at once (4 at a time); {id: (rc, stderr) or 'timeout'}."""

    def one(case):
        args = CLI_CASES[case][0].format(d=d).split()
        try:
            r = subprocess.run([sys.executable, "-m", "isotrack.cli", *args], capture_output=True,
                               text=True, timeout=CLI_TIMEOUT, cwd=d)
        except subprocess.TimeoutExpired:
            return case, "timeout"
        return case, (r.returncode, r.stderr)

    with ThreadPoolExecutor(4) as pool:
        return dict(pool.map(one, sorted(CLI_CASES)))


@pytest.mark.parametrize("case", sorted(CLI_CASES))
def test_cli_row(cli_results, case):
    res = cli_results[case]
    assert res != "timeout", f"{CLI_CASES[case][0]} hung (killed after {CLI_TIMEOUT} s)"
    rc, err = res
    assert rc != 0
    assert "Traceback" not in err, err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, err
    assert lines[0].startswith("isotrack: error: "), lines[0]
    assert re.search(CLI_CASES[case][1], lines[0]), lines[0]


# --- the table ------------------------------------------------------------------------------


def _table_ids() -> list[str]:
    ids = []
    for line in TABLE.read_text().splitlines():
        m = re.match(r"\|\s*`([A-Za-z0-9-]+)`\s*\|", line)
        if m:
            ids.append(m.group(1))
    return ids


def test_table_lists_every_case_once():
    ids = _table_ids()
    assert len(ids) == len(set(ids)), sorted({i for i in ids if ids.count(i) > 1})
    want = set(API_CASES) | set(CLI_CASES)
    assert set(ids) == want, (sorted(want - set(ids)), sorted(set(ids) - want))
