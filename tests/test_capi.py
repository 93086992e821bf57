"""The C API (crates/isotrack-capi, issue 9): build it, compile the C examples against it and
check them against the Python package on a real simulation frame."""

from __future__ import annotations

import dataclasses
import importlib.util
import json
import re
import shutil
import subprocess
from pathlib import Path

import isotrack
import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
CRATE = ROOT / "crates" / "isotrack-capi"
HEADER = CRATE / "include" / "isotrack.h"
EXAMPLES = ROOT / "examples" / "c"
SYSLIBS = ["-lm", "-lpthread", "-ldl"]

pytestmark = pytest.mark.skipif(
    shutil.which("cargo") is None or shutil.which("gcc") is None, reason="needs cargo and gcc"
)


def _make_frame_module():
    spec = importlib.util.spec_from_file_location("make_frame", EXAMPLES / "make_frame.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


make_frame = _make_frame_module()


def _run(cmd, timeout=120, **kw) -> subprocess.CompletedProcess:
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, **kw)


@pytest.fixture(scope="module")
def libdir() -> Path:
    # The test suite's profile (release without LTO, Cargo.toml): `make test` has built the
    # library's dependencies with it already.
    r = _run(["cargo", "build", "--profile", "test-release", "-q", "-p", "isotrack-capi"], timeout=900, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    meta = _run(["cargo", "metadata", "--format-version", "1", "--no-deps"], cwd=ROOT)
    assert meta.returncode == 0, meta.stderr
    d = Path(json.loads(meta.stdout)["target_directory"]) / "test-release"
    assert (d / "libisotrack_capi.a").is_file() and (d / "libisotrack_capi.so").is_file()
    return d


def _compile(src: str, out: Path, libdir: Path, static: bool) -> Path:
    link = (
        [f"-L{libdir}", "-l:libisotrack_capi.a"]
        if static
        else [f"-L{libdir}", "-lisotrack_capi", f"-Wl,-rpath,{libdir}"]
    )
    cmd = [
        "gcc", "-O2", "-std=c11", "-Wall", "-Wextra", "-Werror", f"-I{HEADER.parent}",
        str(EXAMPLES / src), *link, *SYSLIBS, "-o", str(out),
    ]
    r = _run(cmd)
    assert r.returncode == 0, r.stderr
    return out


@pytest.fixture(scope="module")
def programs(libdir, tmp_path_factory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("capi_bin")
    return {
        # The example links the static library, the others the shared one.
        "example": _compile("isotrack_example.c", d / "isotrack_example", libdir, static=True),
        "bad_args": _compile("bad_args.c", d / "bad_args", libdir, static=False),
        "bench": _compile("bench.c", d / "bench", libdir, static=False),
        "tracker": _compile("tracker_example.c", d / "tracker_example", libdir, static=False),
    }


@pytest.fixture(scope="module")
def frame(tmp_path_factory):
    d = tmp_path_factory.mktemp("capi_data")
    fr = make_frame.frame_from_scene("dam_break", frames=12)
    frame_path = make_frame.write_frame(d / "frame.bin", fr)
    model_path = make_frame.write_random_model(d / "model.safetensors", fr["features"], d=fr["d"])
    return fr, frame_path, model_path


def _parse(text: str):
    lines = text.splitlines()
    assert lines[0] == f"version {isotrack.__version__}"
    at = 1
    _, k, offset = lines[at].split()
    at += 1
    head, n = lines[at].split()
    assert head == "predictions"
    n = int(n)
    pred = np.array([float(v) for v in lines[at + 1 : at + 1 + n]], dtype=np.float64)
    at += 1 + n
    head, n_lines, n_points = lines[at].split()
    assert head == "isolines"
    at += 1
    polylines = []
    for li in range(int(n_lines)):
        tag, idx, count = lines[at].split()
        assert (tag, int(idx)) == ("line", li)
        count = int(count)
        pts = [[float(v) for v in ln.split()] for ln in lines[at + 1 : at + 1 + count]]
        polylines.append(np.array(pts, dtype=np.float64).reshape(-1, 2))
        at += 1 + count
    assert lines[at] == "end" and at == len(lines) - 1
    assert sum(len(p) for p in polylines) == int(n_points)
    return int(k), float(offset), pred, polylines


def test_example_matches_python(programs, frame):
    fr, frame_path, model_path = frame
    r = _run([str(programs["example"]), str(model_path), str(frame_path)])
    assert r.returncode == 0, r.stderr
    k, offset, pred, lines = _parse(r.stdout)

    model = isotrack.load_model(model_path)
    assert k == len(model.features) == 5
    assert offset == model.offset_c
    phi = model.predict(fr["features"])
    assert pred.shape == phi.shape
    np.testing.assert_allclose(pred, phi, rtol=0, atol=1e-6)
    # %.9g round-trips float32: the C and Python predictions are the same floats.
    assert np.array_equal(pred.astype(np.float32), phi)

    field = isotrack.reconstruct_grid(
        fr["positions"], phi, fr["radius"], fr["R"], fr["origin"], fr["dx"], fr["shape"],
        offset_c=model.offset_c,
    )
    ref = isotrack.isolines(field, fr["origin"], fr["dx"])
    assert len(ref) > 0
    assert len(lines) == len(ref)
    for got, want in zip(lines, ref, strict=True):
        assert got.shape == want.shape
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-9)


def _parse_tracker(text: str) -> dict:
    lines = text.splitlines()
    assert lines[0] == f"version {isotrack.__version__}" and lines[-1] == "end"
    out, at = {}, 1
    for key in ("phi", "phi_hat"):
        head, n = lines[at].split()
        assert head == key
        out[key] = np.array([float(v) for v in lines[at + 1: at + 1 + int(n)]])
        at += 1 + int(n)
    for key in ("truth", "learned"):
        head, n_lines, _ = lines[at].split()
        assert head == key
        at += 1
        polys = []
        for _ in range(int(n_lines)):
            count = int(lines[at].split()[2])
            polys.append(np.array([[float(v) for v in ln.split()]
                                   for ln in lines[at + 1: at + 1 + count]]).reshape(-1, 2))
            at += 1 + count
        out[key] = polys
    assert lines[at].startswith("times ") and len(lines[at].split()) == 9
    return out


def test_tracker_through_the_c_abi_matches_the_python_tracker(programs, frame):
    fr, frame_path, model_path = frame
    r = _run([str(programs["tracker"]), str(model_path), str(frame_path), repr(fr["radius"])])
    assert r.returncode == 0, r.stderr
    got = _parse_tracker(r.stdout)
    x = fr["features"]
    p = isotrack.Simulation.from_scene("dam_break").params
    R, (ox, oy) = fr["R"], fr["origin"]  # the tracker's grid reaches R beyond the domain
    params = dataclasses.replace(
        p, d=fr["d"], radius=fr["radius"], r_zb=R,
        domain=(ox + R, oy + R, ox + (fr["shape"][1] - 1) * fr["dx"] - R,
                oy + (fr["shape"][0] - 1) * fr["dx"] - R))
    particles = isotrack.tracker.Frame(
        positions=np.ascontiguousarray(x[:, :2]), pressure=x[:, 2], density=x[:, 3],
        neighbors=x[:, 4].astype(np.int32), params=params)
    tr = isotrack.Tracker(params, isotrack.load_model(model_path), dx_factor=fr["dx"] / fr["d"])
    assert tr.grid[2] == tuple(fr["shape"])
    want = tr.frame(particles)
    np.testing.assert_array_equal(got["phi"], want.phi)
    np.testing.assert_array_equal(got["phi_hat"], want.phi_hat)
    for key in ("truth", "learned"):
        assert len(got[key]) == len(getattr(want, key)) > 0
        for a, b in zip(got[key], getattr(want, key), strict=True):
            np.testing.assert_array_equal(a, b)


def test_bad_arguments_return_documented_codes(programs, frame):
    _, _, model_path = frame
    r = _run([str(programs["bad_args"]), str(model_path)])
    assert r.returncode == 0, r.stdout + r.stderr
    assert "FAIL" not in r.stdout
    assert r.stdout.rstrip().endswith("all checks passed")
    assert r.stdout.count("\nok ") >= 50


def test_bench_runs(programs, frame):
    _, frame_path, model_path = frame
    r = _run([str(programs["bench"]), str(model_path), "2", str(frame_path)])
    assert r.returncode == 0, r.stderr
    assert re.search(r"^load n_bytes=\d+ load_buffer_us=[\d.]+$", r.stdout, re.M)
    assert re.search(r"^frame n=\d+ .*learned_total_us=[\d.]+ zb_grid_us=[\d.]+$", r.stdout, re.M)


@pytest.mark.skipif(shutil.which("valgrind") is None, reason="valgrind is not installed")
def test_valgrind_clean(programs, frame):
    _, frame_path, model_path = frame
    vg = [
        "valgrind", "--leak-check=full", "--errors-for-leak-kinds=definite,indirect,possible",
        "--error-exitcode=3", f"--suppressions={EXAMPLES / 'valgrind.supp'}",
    ]
    for cmd in (
        [str(programs["example"]), str(model_path), str(frame_path)],
        [str(programs["bad_args"]), str(model_path)],
        [str(programs["tracker"]), str(model_path), str(frame_path), "0.01"],
    ):
        r = _run(vg + cmd, timeout=300)
        assert r.returncode == 0, r.stderr[-4000:]
        assert "ERROR SUMMARY: 0 errors" in r.stderr
        assert "definitely lost: 0 bytes" in r.stderr or "no leaks are possible" in r.stderr


def test_header_is_generated_and_complete(libdir):
    text = HEADER.read_text()
    assert "generated by cbindgen" in text
    pattern = r'#\[no_mangle\]\s*(?:#\[[^\]]*\]\s*)*pub (?:unsafe )?extern "C" fn (\w+)'
    exported = re.findall(pattern, (CRATE / "src" / "lib.rs").read_text())
    assert len(exported) >= 13
    for name in exported:
        assert re.search(rf"\b{name}\(", text), name
    for code in ("ISOTRACK_OK = 0", "ISOTRACK_ERR_NULL_POINTER", "ISOTRACK_ERR_INVALID_ARGUMENT",
                 "ISOTRACK_ERR_MODEL", "ISOTRACK_ERR_BUFFER_TOO_SMALL", "ISOTRACK_ERR_IO",
                 "ISOTRACK_ERR_PANIC"):
        assert code in text
    assert f"#define ISOTRACK_MAX_GRID_NODES {isotrack.MAX_GRID_NODES}" in text
    # The header is valid C99 (pedantic) and C++.
    for compiler, std in (("gcc", "-std=c99"), ("g++", "-std=c++17")):
        if shutil.which(compiler) is None:
            continue
        lang = "c" if compiler == "gcc" else "c++"
        r = _run([compiler, "-fsyntax-only", std, "-Wall", "-Wextra", "-pedantic", "-Werror",
                  "-x", lang, str(HEADER)])
        assert r.returncode == 0, r.stderr


def test_the_built_in_model_loads_through_the_c_abi(libdir):
    # isotrack_model_load_default: the Python package's DEFAULT_MODEL, compiled in.
    import ctypes

    lib = ctypes.CDLL(str(libdir / "libisotrack_capi.so"))
    lib.isotrack_model_feature_name.restype = ctypes.c_char_p
    lib.isotrack_model_n_features.restype = ctypes.c_size_t
    model = ctypes.c_void_p()
    assert lib.isotrack_model_load_default(ctypes.byref(model)) == 0 and model.value
    try:
        want = isotrack.default_model().features
        assert lib.isotrack_model_n_features(model) == len(want) == 12
        got = [lib.isotrack_model_feature_name(model, ctypes.c_size_t(i)).decode() for i in range(len(want))]
        assert got == want
    finally:
        lib.isotrack_model_free(model)
    assert lib.isotrack_model_load_default(None) == 1  # ISOTRACK_ERR_NULL_POINTER


def test_tracker_for_spacing_takes_surface_models_and_checks_its_lengths(libdir):
    # ctypes on the shared library: the spacing-aware constructor accepts a model of the
    # surface distance (the splat), the plain one refuses it, and bad lengths are named.
    import ctypes

    lib = ctypes.CDLL(str(libdir / "libisotrack_capi.so"))
    lib.isotrack_last_error_message.restype = ctypes.c_char_p
    corpus = Path(__file__).parent / "model_corpus"
    model = ctypes.c_void_p()
    assert lib.isotrack_model_load_file(str(corpus / "good_surface.safetensors").encode(), ctypes.byref(model)) == 0
    f64, sz = ctypes.c_double, ctypes.c_size_t
    grid = (f64(0.01), f64(0.04), f64(0.0), f64(0.0), f64(0.01), sz(50), sz(80))
    phys = (f64(0.02), f64(0.056), f64(1000.0), f64(2000.0))
    tr = ctypes.c_void_p()
    try:
        assert lib.isotrack_tracker_new_for_spacing(*grid, *phys, model, ctypes.byref(tr)) == 0 and tr.value
        lib.isotrack_tracker_free(tr)
        assert lib.isotrack_tracker_new(*grid, model, ctypes.byref(tr)) == 2
        assert b"splat reconstruction" in lib.isotrack_last_error_message()
        bad = (f64(0.0), *phys[1:])
        assert lib.isotrack_tracker_new_for_spacing(*grid, *bad, model, ctypes.byref(tr)) == 2
        assert b"d must be positive" in lib.isotrack_last_error_message()
    finally:
        lib.isotrack_model_free(model)
