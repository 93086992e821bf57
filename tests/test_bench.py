"""`isotrack bench --quick`: every section present with positive numbers (no timing limits)."""

from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("torch")
pytest.importorskip("onnxruntime")

from isotrack import bench, reference  # noqa: E402


def _positive_numbers(obj, path="res"):
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield from _positive_numbers(v, f"{path}.{k}")
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            yield from _positive_numbers(v, f"{path}[{i}]")
    elif isinstance(obj, float) and ("_s" in path.rsplit(".", 1)[-1] or "per_s" in path):
        yield path, obj


def test_bench_quick_writes_every_section(tmp_path):
    out = tmp_path / "bench.json"
    res = bench.run_bench(sizes=[300, 1500], quick=True, out=out, log=lambda s: None)
    data = json.loads(out.read_text())
    for key in ("machine", "sph", "solver", "zb_particles", "zb_grid", "contour", "inference", "reconstruction",
                "frame", "narrowband", "model_load", "targets"):
        assert data[key], key
    assert data["machine"]["cores_usable"] >= 1
    for r in data["sph"]:  # the spinning team against rayon's workers, side by side
        assert np.isfinite(r["team_vs_rayon"]) and r["team_vs_rayon"] > 0
    for path, v in _positive_numbers(data):
        assert np.isfinite(v) and v > 0, (path, v)
    assert {r["threads"] for r in data["inference"]} == {1, 2}
    assert {r["rows"] for r in data["inference"]} == {300, 1500}
    for r in data["inference"]:
        assert r["max_abs_diff_onnx_m"] < 1e-5 and r["max_abs_diff_torch_m"] < 1e-5
    for r in data["zb_grid"]:
        assert r["speedup"] > 0
    gates = data["narrowband"][-1]["gates"]
    assert set(gates) >= {"learned_phi", "neighbors", "density"}
    assert gates["neighbors"]["hausdorff_d"] <= 0.05
    assert "| Target |" in bench.markdown(res)


def test_solver_section_has_every_solver_with_finite_positive_figures():
    rows = bench.bench_solver([300, 1500], repeats=1, sample_s=0.02)
    assert [(r["solver"], r["n"] > 0) for r in rows] == [
        (s, True) for _ in range(2) for s in ("wcsph", "pbf", "flip")]
    for r in rows:
        for key in ("particle_steps_per_s", "step_s", "steps_per_frame", "sim_s_per_wall_s",
                    "frames_per_s", "mean_dt_s", "team_vs_rayon"):
            assert np.isfinite(r[key]) and r[key] > 0, (r["solver"], key, r[key])
    # PBF's and FLIP's steps come from the fluid's speed, WCSPH's from the sound speed.
    for w, p, f in zip(rows[::3], rows[1::3], rows[2::3], strict=True):
        assert p["steps_per_frame"] < w["steps_per_frame"] and f["steps_per_frame"] < w["steps_per_frame"]
        assert p["iterations_per_step"] >= 2 and "iterations_per_step" not in w
        assert f["iterations_per_step"] >= 0
    res = {"solver": rows}
    assert [t["target"].split(" at ")[0] for t in bench.targets_solver(res)] == [
        "PBF simulation alone >= 60 displayed frames/s",
        "PBF simulation alone >= 30 displayed frames/s",
        "FLIP simulation alone >= 60 displayed frames/s",
        "FLIP simulation alone >= 30 displayed frames/s"]
    assert "| Solver (dam break) |" in "\n".join(bench.markdown_solver(res))


def test_cli_registers_bench(capsys):
    import argparse

    ap = argparse.ArgumentParser()
    bench.register(ap.add_subparsers(dest="command"))
    args = ap.parse_args(["bench", "--quick", "--sizes", "300", "--repeats", "2"])
    assert args.quick and args.sizes == [300] and args.repeats == 2


def test_reference_matches_the_core():
    import isotrack

    rng = np.random.default_rng(1)
    d = 0.01
    pos = rng.uniform(0.1, 0.4, (800, 2))
    origin, dx, shape = (0.0, 0.0), d / 2, (110, 100)
    a = isotrack.zhu_bridson_grid(pos, 0.5 * d, 2 * d, origin, dx, shape)
    b = reference.zhu_bridson_grid(pos, 0.5 * d, 2 * d, origin, dx, shape)
    np.testing.assert_allclose(a, b, rtol=0, atol=1e-12)
    np.testing.assert_allclose(isotrack.zhu_bridson_particles(pos, 0.5 * d, 2 * d),
                               reference.zhu_bridson_particles(pos, 0.5 * d, 2 * d), atol=1e-12)
