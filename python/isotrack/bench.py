# ruff: noqa: B023 -- every closure in a loop here is timed and discarded within its iteration.
"""`isotrack bench`: throughput of every hot path, each beside its baseline, in one process.

Sections (JSON keys): ``machine``; ``sph`` (particle-steps/s of the dam break at ~N
particles); ``zb_particles`` and ``zb_grid`` (isotrack vs the numpy/scipy reference of
``isotrack.reference``, grid dx = d/2); ``inference`` (the proposed 5-64-32-1 model: Rust vs
PyTorch CPU vs ONNX Runtime, 1 and 2 threads — each engine and thread count runs in its own
worker subprocess: rayon's global pool size is fixed per process by ``RAYON_NUM_THREADS``,
and an idle pool of one engine spinning beside another would distort both); ``reconstruction`` (learned M on the grid and
marching squares); ``frame`` (one displayed frame: the simulation steps of one frame plus
the ground-truth vs the learned isolines); ``narrowband`` (full grid vs narrow band gated by
learned φ̂, neighbor count, density: band size, time, isoline Hausdorff distance);
``model_load`` (file → first prediction: proposed native vs LSTM in torch vs ONNX Runtime);
``solver`` (WCSPH and PBF side by side, up to SOLVER_MAX particles: particle-steps/s, steps
per displayed frame, simulated seconds per wall-clock second); ``surface`` (the learned
surface through the tracker, with the shipped model ``isotrack.DEFAULT_MODEL``, against the
Zhu–Bridson full grid and narrow band).

Times are medians over ``--repeats`` samples; a sample repeats a call until it lasts a few
milliseconds. Without ``--model`` a proposed model is fitted for a few seconds on the
``train`` scene (so φ̂ is realistic for gating and learned isolines).
"""

from __future__ import annotations

import contextlib
import functools
import json
import multiprocessing
import os
import platform
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from .atomic import atomic_write_text
from .metrics import isoline_distance
from .tracker import Tracker

DEFAULT_SIZES = (1500, 10_000, 100_000, 1_000_000)
QUICK_SIZES = (300, 1500)
#: The numpy/scipy reference grid is run up to this many particles (1M takes minutes).
REFERENCE_MAX = 200_000


# --- helpers ----------------------------------------------------------------------------


def machine_info() -> dict:
    """CPU model, core counts, SIMD level, library versions."""
    model, flags = platform.processor() or "unknown", set()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name") and model in ("unknown", "", "x86_64"):
                model = line.split(":", 1)[1].strip()
            elif line.startswith("flags"):
                flags = set(line.split(":", 1)[1].split())
    except OSError:
        pass
    simd = [f for f in ("sse4_2", "avx", "avx2", "fma", "avx512f", "avx512vl") if f in flags]
    try:
        usable = len(os.sched_getaffinity(0))
    except AttributeError:
        usable = os.cpu_count() or 1
    info = {
        "cpu": model,
        "cores_logical": os.cpu_count(),
        "cores_usable": usable,
        "simd": simd,
        "simd_level": "avx512" if "avx512f" in flags else "avx2+fma" if "avx2" in flags else "sse",
        "python": platform.python_version(),
        "numpy": np.__version__,
        "platform": platform.platform(),
        "rayon_threads": os.environ.get("RAYON_NUM_THREADS", "all cores"),
    }
    from . import __version__

    info["isotrack"] = __version__
    for mod in ("scipy", "torch", "onnxruntime"):
        try:
            info[mod] = __import__(mod).__version__
        except ImportError:
            info[mod] = None
    return info


def timeit(fn, repeats: int, min_sample: float = 0.004) -> float:
    """Median seconds per call of ``fn()`` over ``repeats`` samples of ≥ ``min_sample`` s."""
    fn()  # warm
    t0 = time.perf_counter()
    fn()
    one = max(time.perf_counter() - t0, 1e-7)
    inner = max(1, int(min_sample / one))
    samples = []
    for _ in range(max(1, repeats)):
        t0 = time.perf_counter()
        for _ in range(inner):
            fn()
        samples.append((time.perf_counter() - t0) / inner)
    return float(np.median(samples))


def timeit_side_by_side(fns: dict, repeats: int, min_sample: float = 0.004) -> dict[str, float]:
    """As :func:`timeit` for several functions, their samples taken in turn (A, B, C, A, B,
    C, ...), so a drift of the machine's speed falls on all of them alike: the medians of
    the ratios between them are what a side-by-side comparison needs."""
    inner = {}
    for name, fn in fns.items():
        fn()  # warm
        t0 = time.perf_counter()
        fn()
        inner[name] = max(1, int(min_sample / max(time.perf_counter() - t0, 1e-7)))
    samples: dict[str, list[float]] = {name: [] for name in fns}
    for _ in range(max(1, repeats)):
        for name, fn in fns.items():
            t0 = time.perf_counter()
            for _ in range(inner[name]):
                fn()
            samples[name].append((time.perf_counter() - t0) / inner[name])
    return {name: float(np.median(v)) for name, v in samples.items()}


def dam_break(n: int, seed: int = 0):
    """A dam-break simulation with about ``n`` particles (by the spacing override)."""
    from . import Simulation

    base = Simulation.from_scene("dam_break")
    d = base.params.d * np.sqrt(len(base) / float(n))
    return Simulation.from_scene("dam_break", spacing=d, seed=seed)


#: Above this many particles the displayed-frame section is skipped (steps per frame grow
#: like 1/d: about 2400 at 1M particles).
FRAME_MAX = 20_000
#: Simulated time of the developed flow every section is measured on: the dam break has hit
#: the far wall and splashes (the initial column would flatter every surface stage).
DEVELOPED_T = 0.5
#: The most particles simulated to DEVELOPED_T directly (~20 s at 12k on two cores); larger
#: frames fill such a developed frame's fluid region at spacing d/k (below).
DEVELOP_MAX = 12_000


@functools.lru_cache(maxsize=8)
def _developed_state(n: int) -> tuple[np.ndarray, np.ndarray, float, int]:
    """Positions, velocities, spacing and refinement k of a dam break with about ``n``
    particles at t = DEVELOPED_T. Up to DEVELOP_MAX particles it is simulated; beyond, a
    dam break of about n/k² particles is simulated to DEVELOPED_T and its fluid region (the
    inside, φ < 0, of its Zhu–Bridson level set) is filled with a lattice of spacing d/k,
    each new particle taking the velocity of the nearest coarse one: the splash geometry of
    the coarse run, resolved at the fine spacing, without gaps between the coarse particles
    (simulating 0.5 s at 1M particles would take hours: about 70 000 CFL steps)."""
    k = max(1, int(np.ceil(np.sqrt(n / DEVELOP_MAX))))
    sim = dam_break(max(1, round(n / (k * k))))
    frames = int(np.ceil(DEVELOPED_T / sim.params.frame_dt - 1e-9))
    sim.step_frame(frames)
    p = sim.params
    d = p.d
    x = np.array(sim.positions, dtype=np.float64)
    v = np.array(sim.velocities, dtype=np.float64)
    if k > 1:
        from scipy.spatial import cKDTree

        import isotrack

        df = d / k
        x0, y0, x1, y1 = p.domain
        shape = (int((y1 - y0) / df), int((x1 - x0) / df))
        origin = (x0 + 0.5 * df, y0 + 0.5 * df)  # lattice cell centres, as a scene fills
        phi = isotrack.zhu_bridson_grid(x, p.radius, p.r_zb, origin, df, shape)
        j, i = np.nonzero(phi < 0)
        fine = np.column_stack([origin[0] + i * df, origin[1] + j * df])
        v = v[cKDTree(x).query(fine)[1]]
        x = fine
    return x, v, d / k, k


def developed(n: int):
    """A dam-break simulation with about ``n`` particles after DEVELOPED_T of simulated
    time (see `_developed_state`); `.bench_refined` is the refinement k (1: simulated)."""
    from . import Simulation

    x, v, d, k = _developed_state(n)
    sim = Simulation.from_state("dam_break", x, v, spacing=d)
    sim.bench_refined = k
    return sim


def _quick_fit(X: np.ndarray, y: np.ndarray, steps: int, seed: int):
    """A proposed-arch net fitted by Adam for `steps` batches of 1024 on standardised rows;
    returns it with the standardisation (feature mean, std, target mean, std)."""
    import torch

    from .models import build

    X = X.astype(np.float64)
    mean, std = X.mean(0), X.std(0) + 1e-12
    tm, ts = float(y.mean()), float(y.std() + 1e-12)
    torch.manual_seed(seed)
    model = build("proposed", X.shape[1])
    opt = torch.optim.Adam(model.parameters(), lr=3e-3)
    Xt = torch.from_numpy(((X - mean) / std).astype(np.float32))
    yt = torch.from_numpy(((y - tm) / ts).astype(np.float32))[:, None]
    gen = torch.Generator().manual_seed(seed)
    for _ in range(steps):
        idx = torch.randint(0, len(Xt), (1024,), generator=gen)
        opt.zero_grad()
        loss = torch.nn.functional.mse_loss(model(Xt[idx]), yt[idx])
        loss.backward()
        opt.step()
    return model, mean, std, tm, ts


def fit_quick_model(path: Path, steps: int = 1500, frames: int = 60, seed: int = 0) -> Path:
    """Fit the proposed 5-64-32-1 model for a few seconds on the ``train`` scene."""

    from . import Simulation
    from .modelfile import save_model
    from .models import model_tensors

    sim = Simulation.from_scene("train", seed=seed)
    X, y = [], []
    for _ in range(frames):
        X.append(sim.features())
        y.append(sim.phi())
        sim.step_frame()
    model, mean, std, tm, ts = _quick_fit(np.concatenate(X), np.concatenate(y), steps, seed)
    d = sim.params.d
    return save_model(
        path, "proposed", model_tensors(model), layers=[5, 64, 32, 1], activation="leaky_relu",
        negative_slope=0.01, features=["x", "y", "p", "rho", "N"], feature_mean=mean,
        feature_std=std, target_mean=tm, target_std=ts, offset_c=-0.25 * d,
        training={"source": "isotrack bench quick fit", "steps": steps, "frames": frames},
    )


# --- sections ---------------------------------------------------------------------------


#: The environment variable the core reads before each parallel pass of a step: "0" runs the
#: passes on rayon's sleeping workers instead of the spinning team (`team.rs`).
SPIN_ENV = "ISOTRACK_SPIN"


@contextlib.contextmanager
def _spin_env_restored():
    """Restore ``ISOTRACK_SPIN`` as it was on leaving (the sections below switch it)."""
    before = os.environ.get(SPIN_ENV)
    try:
        yield
    finally:
        if before is None:
            os.environ.pop(SPIN_ENV, None)
        else:
            os.environ[SPIN_ENV] = before


def bench_sph(sizes, repeats: int) -> list[dict]:
    """WCSPH steps of the developed dam break, with the solver's spinning team (the default)
    and, side by side in turn, with rayon's sleeping workers (``ISOTRACK_SPIN=0``)."""
    rows = []
    with _spin_env_restored():
        for n in sizes:
            sim = developed(n)
            # Several steps per call below 20k particles: a call from Python hands the work
            # to the thread pool once, and at 1.5k that hand-off was up to half of a lone step.
            k = max(1, 20_000 // len(sim))

            def steps(spin: str, sim=sim, k=k):
                os.environ[SPIN_ENV] = spin
                sim.step(k)

            t = timeit_side_by_side({"team": lambda: steps("1"), "rayon": lambda: steps("0")},
                                    repeats, min_sample=0.02)
            step = t["team"] / k
            rows.append({"n": len(sim), "step_s": step, "steps_per_call": k,
                         "particle_steps_per_s": len(sim) / step, "refined": sim.bench_refined,
                         "rayon_step_s": t["rayon"] / k, "team_vs_rayon": t["rayon"] / t["team"]})
    return rows


#: The solver section runs up to this many particles (WCSPH takes ~700 steps per displayed
#: frame at 100k, so a frame at 1M would take minutes).
SOLVER_MAX = 100_000
#: The solvers of the section, in its row order.
SOLVERS = ("wcsph", "pbf", "flip")
#: Wall time each solver runs per size and repeat, s (at least one call).
SOLVER_SAMPLE_S = 1.0


def bench_solver(sizes, repeats: int, sample_s: float = SOLVER_SAMPLE_S) -> list[dict]:
    """WCSPH, PBF and FLIP on the same developed dam break: each starts from the state of
    `_developed_state`, takes a few steps to leave it (PBF and FLIP start from WCSPH's
    slightly compressed state), then steps for about ``sample_s`` per repeat. A PBF step is a
    substep (one neighbor search and its constraint iterations), a FLIP step one pressure
    projection (its iterations are the conjugate gradients'). WCSPH steps in batches of about
    20 000 particle-steps a call, PBF and FLIP a displayed frame a call (`step_frame`), which
    brings the state up to date once, as the viewer's frame does. Each repeat's sample with the
    spinning team (the default) is followed by one on rayon's sleeping workers
    (``ISOTRACK_SPIN=0``), so ``team_vs_rayon`` compares nearly the same flow side by side."""
    rows = []

    def sample(sim, per_call, spin):
        os.environ[SPIN_ENV] = spin
        s0, t0, i0 = sim.steps, sim.time, sim.solver_iterations
        # WCSPH in batches of steps; a large-step solver a displayed frame a call, as the
        # viewer steps it (FLIP brings its SPH state up to date once a call).
        advance = sim.step if sim.params.solver == "wcsph" else sim.step_frame
        w0 = time.perf_counter()
        while True:
            advance(per_call)
            w = time.perf_counter() - w0
            if w >= sample_s:
                return w, sim.steps - s0, sim.time - t0, sim.solver_iterations - i0

    with _spin_env_restored():
        for n in [n for n in sizes if n <= SOLVER_MAX]:
            for solver in SOLVERS:
                rows.append(_solver_row(solver, n, repeats, sample))
    return rows


def _solver_row(solver: str, n: int, repeats: int, sample) -> dict:
    from . import Simulation

    x, v, d, k = _developed_state(n)
    sim = Simulation.from_state("dam_break", x, v, spacing=d, solver=solver)
    sim.step(3)
    per_call = max(1, 20_000 // len(sim)) if solver == "wcsph" else 1
    walls, sims, steps, iters, ratios = [], [], [], [], []
    for _ in range(repeats):
        w, s, t, i = sample(sim, per_call, "1")
        walls.append(w)
        steps.append(s)
        sims.append(t)
        iters.append(i)
        w0, s0, _, _ = sample(sim, per_call, "0")
        ratios.append((s / w) / (s0 / w0))
    rate = [s / w for s, w in zip(steps, walls, strict=True)]
    j = int(np.argsort(rate)[len(rate) // 2])  # the median sample
    dt = sims[j] / steps[j]
    row = {"solver": solver, "n": len(sim), "refined": k,
           "particle_steps_per_s": len(sim) * rate[j], "step_s": 1.0 / rate[j],
           "mean_dt_s": dt, "steps_per_frame": sim.params.frame_dt / dt,
           "sim_s_per_wall_s": sims[j] / walls[j],
           "frames_per_s": sims[j] / walls[j] / sim.params.frame_dt}
    if solver != "wcsph":
        row["iterations_per_step"] = iters[j] / steps[j]
    row["team_vs_rayon"] = float(np.median(ratios))
    return row


def bench_zb(sizes, repeats: int, ref_max: int) -> tuple[list[dict], list[dict]]:
    import isotrack

    from . import reference as ref

    parts, grids = [], []
    for n in sizes:
        sim = developed(n)
        p = sim.params
        pos = np.array(sim.positions, dtype=np.float64)
        origin, dx, shape = Tracker(p).grid
        r, R = p.radius, p.r_zb
        row_p = {"n": len(pos), "isotrack_s": timeit(
            lambda: isotrack.zhu_bridson_particles(pos, r, R), repeats)}
        row_gs = []
        for factor in (0.5, 0.25):
            origin, dx, shape = Tracker(p, dx_factor=factor).grid
            row_gs.append({"n": len(pos), "nodes": shape[0] * shape[1], "dx_over_d": factor,
                           "isotrack_s": timeit(lambda: isotrack.zhu_bridson_grid(
                               pos, r, R, origin, dx, shape), repeats),
                           "grid": (origin, dx, shape)})
        if len(pos) <= ref_max:
            rr = max(1, min(repeats, 3 if len(pos) > 20_000 else repeats))
            row_p["reference_s"] = timeit(lambda: ref.zhu_bridson_particles(pos, r, R), rr)
            row_p["speedup"] = row_p["reference_s"] / row_p["isotrack_s"]
            for row_g in row_gs:
                origin, dx, shape = row_g["grid"]
                row_g["reference_s"] = timeit(
                    lambda: ref.zhu_bridson_grid(pos, r, R, origin, dx, shape), rr, min_sample=0)
                row_g["speedup"] = row_g["reference_s"] / row_g["isotrack_s"]
        for row_g in row_gs:
            del row_g["grid"]
        parts.append(row_p)
        grids.extend(row_gs)
    return parts, grids


def bench_contour(sizes, repeats: int, tmp: Path) -> list[dict]:
    """Marching squares on the ZB grid (dx = d/2 and d/4): isotrack (all threads and one)
    vs scikit-image's `find_contours` (one thread), the contouring people reach for in
    Python (skipped when absent)."""
    import isotrack

    try:
        from skimage.measure import find_contours
    except ImportError:
        find_contours = None
    rows = []
    for n in sizes:
        sim = developed(n)
        p = sim.params
        for factor in (0.5, 0.25):
            origin, dx, shape = Tracker(p, dx_factor=factor).grid
            if shape[0] * shape[1] > 60_000_000:
                continue
            field = isotrack.zhu_bridson_grid(sim.positions, p.radius, p.r_zb, origin, dx,
                                              shape)
            row = {"n": len(sim), "nodes": field.size, "dx_over_d": factor,
                   "isotrack_s": timeit(lambda: isotrack.isolines(field, origin, dx), repeats),
                   "isotrack_1t_s": _contour_one_thread(field, origin, dx, repeats, tmp)}
            if find_contours is not None:
                # scikit-image contours on one thread: the equal-thread ratio is speedup_1t.
                row["reference_s"] = timeit(lambda: find_contours(field, 0.0),
                                            max(1, min(repeats, 3)))
                row["speedup"] = row["reference_s"] / row["isotrack_s"]
                row["speedup_1t"] = row["reference_s"] / row["isotrack_1t_s"]
            rows.append(row)
    return rows


def _contour_one_thread(field, origin, dx, repeats: int, tmp: Path) -> float:
    """isotrack's marching squares on one thread, timed in a worker process (rayon's pool
    size is fixed per process by RAYON_NUM_THREADS)."""
    path = tmp / "contour_field.npy"
    np.save(path, field)
    spec = {"field": str(path), "origin": list(origin), "dx": dx, "repeats": repeats}
    env = dict(os.environ, RAYON_NUM_THREADS="1")
    r = subprocess.run([sys.executable, "-m", "isotrack.bench", "--contour-worker",
                        json.dumps(spec)], env=env, capture_output=True, text=True, check=False)
    if r.returncode != 0:
        raise RuntimeError(f"contour worker failed: {r.stderr.strip()[-500:]}")
    return float(json.loads(r.stdout.strip().splitlines()[-1])["s"])


def _contour_worker(spec: dict) -> dict:
    import isotrack

    field = np.load(spec["field"])
    origin, dx = tuple(spec["origin"]), float(spec["dx"])
    return {"s": timeit(lambda: isotrack.isolines(field, origin, dx), int(spec["repeats"]))}


ENGINES = ("rust", "torch", "onnxruntime")


def _inference_worker(spec: dict) -> dict:
    """Runs in a subprocess with RAYON_NUM_THREADS = threads, timing one engine only: an idle
    thread pool of another engine in the same process (rayon's, OpenMP's) spins for a while
    after each call and would steal the cores from the engine being timed. Returns the
    timings and, for the accuracy check, the predictions of every batch's first rows."""
    import isotrack

    from .modelfile import load_model_file

    threads, repeats, engine = int(spec["threads"]), int(spec["repeats"]), spec["engine"]
    _, meta = load_model_file(spec["model"])
    if engine == "rust":
        native = isotrack.load_model(spec["model"])

        def predict(X):
            return native.predict(X)
    elif engine == "torch":
        import torch

        from .models import model_from_file

        torch.set_num_threads(threads)
        tmodel, _ = model_from_file(spec["model"])
        mean = torch.tensor(meta["feature_mean"], dtype=torch.float32)
        std = torch.tensor(meta["feature_std"], dtype=torch.float32)
        tmean, tstd = float(meta["target_mean"]), float(meta["target_std"])

        def predict(X):
            with torch.inference_mode():
                return (tmodel((torch.from_numpy(X) - mean) / std) * tstd + tmean).numpy()[:, 0]
    else:
        import onnxruntime as ort

        so = ort.SessionOptions()
        so.intra_op_num_threads = threads
        so.inter_op_num_threads = 1
        so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        sess = ort.InferenceSession(spec["onnx"], so, providers=["CPUExecutionProvider"])

        def predict(X):
            return sess.run(None, {"features": X})[0][:, 0]
    rng = np.random.default_rng(0)
    out = []
    for n in spec["batches"]:
        X = (rng.standard_normal((n, 5)) * np.asarray(meta["feature_std"])
             + np.asarray(meta["feature_mean"])).astype(np.float32)
        head = np.asarray(predict(X))[:1000]
        t = timeit(lambda: predict(X), repeats)
        out.append({"rows": n, "s": t, "head": head.astype(float).tolist()})
    return {"rows": out}


def bench_inference(model: Path, onnx_path: Path, batches, repeats: int, threads=(1, 2)) -> list:
    """Rust vs PyTorch vs ONNX Runtime on the same inputs, each engine in its own worker
    process with the same thread count, run one after another in this command."""
    rows = []
    for t in threads:
        env = dict(os.environ, RAYON_NUM_THREADS=str(t), OMP_NUM_THREADS=str(t),
                   MKL_NUM_THREADS=str(t), OPENBLAS_NUM_THREADS=str(t))
        res = {}
        for engine in ENGINES:
            spec = {"threads": t, "repeats": repeats, "model": str(model),
                    "onnx": str(onnx_path), "batches": list(batches), "engine": engine}
            r = subprocess.run([sys.executable, "-m", "isotrack.bench", "--worker",
                                json.dumps(spec)], env=env, capture_output=True, text=True,
                               check=False)
            if r.returncode != 0:
                raise RuntimeError(f"inference worker ({engine}, {t} threads) failed: "
                                   f"{r.stderr.strip()[-500:]}")
            res[engine] = json.loads(r.stdout.strip().splitlines()[-1])["rows"]
        for k, n in enumerate(batches):
            row = {"rows": n, "threads": t}
            rust = np.asarray(res["rust"][k]["head"])
            row["max_abs_diff_torch_m"] = float(np.abs(rust - res["torch"][k]["head"]).max())
            row["max_abs_diff_onnx_m"] = float(np.abs(rust - res["onnxruntime"][k]["head"]).max())
            for engine in ENGINES:
                row[f"{engine}_s"] = res[engine][k]["s"]
                row[f"{engine}_rows_per_s"] = n / res[engine][k]["s"]
            row["rust_vs_onnx"] = row["onnxruntime_s"] / row["rust_s"]
            row["rust_vs_torch"] = row["torch_s"] / row["rust_s"]
            rows.append(row)
    return rows


def bench_reconstruction_and_frame(model_path: Path, sizes, repeats: int, ref_max: int):
    import isotrack

    from . import reference as ref

    model = isotrack.load_model(model_path)
    recon, frames = [], []
    for n in sizes:
        sim = developed(n)
        p = sim.params
        pos = np.array(sim.positions, dtype=np.float64)
        origin, dx, shape = Tracker(p).grid
        R, c = p.r_zb, model.offset_c
        phi_hat = model.predict(sim).astype(np.float64)
        field = isotrack.reconstruct_grid(pos, phi_hat, p.radius, R, origin, dx, shape, c)
        row = {"n": len(pos), "nodes": shape[0] * shape[1],
               "predict_s": timeit(lambda: model.predict(sim), repeats),
               "reconstruct_s": timeit(lambda: isotrack.reconstruct_grid(
                   pos, phi_hat, p.radius, R, origin, dx, shape, c), repeats),
               "isolines_s": timeit(lambda: isotrack.isolines(field, origin, dx), repeats)}
        if len(pos) <= ref_max:
            row["reference_reconstruct_s"] = timeit(lambda: ref.centroid_field(
                ref.grid_nodes(origin, dx, shape), pos, phi_hat + c, R), 1, min_sample=0)
            row["reconstruct_speedup"] = row["reference_reconstruct_s"] / row["reconstruct_s"]
        recon.append(row)
        if len(pos) > FRAME_MAX:
            continue
        # One displayed frame: the steps of one frame, then the isolines (truth vs learned).
        fr = {"n": len(pos), "steps_per_frame": 0}
        s0 = sim.steps
        sim.step_frame()
        fr["steps_per_frame"] = int(sim.steps - s0)
        fr["sim_frame_s"] = timeit(sim.step_frame, repeats, min_sample=0)

        tr = Tracker(p, model)

        def truth():
            return tr.frame(sim, phi=False, learned=False).truth

        def learned():
            return tr.frame(sim, phi=False, truth=False).learned

        fr["truth_isolines_s"] = timeit(truth, repeats)
        fr["learned_isolines_s"] = timeit(learned, repeats)
        fr["truth_frame_s"] = fr["sim_frame_s"] + fr["truth_isolines_s"]
        fr["learned_frame_s"] = fr["sim_frame_s"] + fr["learned_isolines_s"]
        frames.append(fr)
    return recon, frames


def bench_narrowband(model_path: Path, sizes, repeats: int) -> list[dict]:
    """Full-grid isolines (ZB on the whole grid + marching squares) against narrow-band
    isolines (tiles around the gated particles only), per gate: band size, time with and
    without the gate's own cost, and the Hausdorff distance between the two sets of lines."""
    import isotrack

    from .narrowband import narrowband_isolines, surface_gate

    model = isotrack.load_model(model_path)
    rows = []
    for n in sizes:
        sim = developed(n)
        p = sim.params
        d, R, r = p.d, p.r_zb, p.radius
        pos = np.array(sim.positions, dtype=np.float64)
        origin, dx, shape = Tracker(p).grid

        def full_isolines():
            return isotrack.isolines(isotrack.zhu_bridson_grid(pos, r, R, origin, dx, shape),
                                     origin, dx)

        lines = full_isolines()
        t_full = timeit(full_isolines, repeats)
        N = np.array(sim.neighbors)
        rho = np.array(sim.density, dtype=np.float64)
        gates = {
            "learned_phi": lambda: surface_gate("phi", phi=model.predict(sim), neighbors=N, d=d),
            # A perfect model's gate: the ground-truth φ_i (the quick-fit model predicts metres
            # at the training resolution, so its φ̂ is off scale at other spacings).
            "exact_phi": lambda: surface_gate("phi", phi=isotrack.zhu_bridson_particles(
                pos, r, R), neighbors=N, d=d),
            "neighbors": lambda: surface_gate("neighbors", neighbors=N),
            "density": lambda: surface_gate("density", density=rho, rho0=p.rho0),
            "density_0.99": lambda: surface_gate("density", density=rho, rho0=p.rho0,
                                                 threshold=0.99),
        }
        row = {"n": len(pos), "nodes": shape[0] * shape[1], "full_isolines_s": t_full,
               "gates": {}}
        for name, gate_fn in gates.items():
            near = gate_fn()
            nb_lines, info = narrowband_isolines(pos, near, R, origin, dx, shape, radius=r)
            t_gate = timeit(gate_fn, repeats)
            t_nb = timeit(lambda near=near: narrowband_isolines(
                pos, near, R, origin, dx, shape, radius=r), repeats)
            row["gates"][name] = {
                "gated": info["gated"], "gated_frac": info["gated"] / len(pos),
                "tiles": info["tiles"], "tiles_total": info["tiles_total"],
                "band_nodes": info["nodes"], "band_frac": info["nodes"] / row["nodes"],
                "indexed": info["indexed"], "gate_s": t_gate, "narrowband_s": t_nb,
                "speedup_vs_full": t_full / t_nb,
                "speedup_with_gate": t_full / (t_nb + t_gate),
                "hausdorff_d": isoline_distance(lines, nb_lines, d)[1]}
        rows.append(row)
    return rows


def bench_surface(model_path: Path, sizes, repeats: int) -> list[dict]:
    """The learned surface's isolines of a frame through the tracker (invariant features of
    the particles without a full neighbourhood + inference + the splat and marching squares
    on the band's tiles) against the Zhu–Bridson isolines at the same dx, on the full grid and
    in the narrow band with its neighbour gate; how far the model's isolines lie from the
    truth and from those of the exact target; and whether the band's tiles give the same
    isolines as the whole splat field (the gate's exactness). Every timed pipeline starts
    from the simulation's state (reading its arrays is part of each)."""
    import isotrack

    from . import _core
    from .narrowband import narrowband_isolines, surface_gate

    model = isotrack.load_model(model_path)
    rows = []
    for n in sizes:
        sim = developed(n)
        p = sim.params
        pos = np.array(sim.positions, dtype=np.float64)
        tr = Tracker(p, model)
        origin, dx, shape = tr.grid
        truth = tr.frame(sim, phi=False, learned=False).truth
        out = tr.frame(sim, phi=False, truth=False)
        s = _core.surface_distance(pos, p.radius, p.r_zb, 0.25 * p.d, _core.SURFACE_CLIP * p.d) / p.d
        exact = tr.frame(sim, phi=False, truth=False, phi_hat=s, offset_c=0.0).learned
        stage = {k: [] for k in ("index", "features", "inference", "reconstruct")}

        def learned():
            t = tr.frame(sim, phi=False, truth=False).times
            for k in stage:
                stage[k].append(t[k])

        def zb_narrowband():
            # From the simulation's state, as the learned pipeline (`Tracker.frame(sim)`) is.
            near = surface_gate("neighbors", neighbors=sim.neighbors)
            return narrowband_isolines(np.asarray(sim.positions, dtype=np.float64), near, p.r_zb,
                                       origin, dx, shape, radius=p.radius)

        whole = tr.frame(sim, phi=False, truth=False, fields=True)
        whole_lines = isotrack.isolines(whole.learned_field, origin, dx)
        t = timeit_side_by_side({"learned": learned,
                                 "zb_full": lambda: tr.frame(sim, phi=False, learned=False),
                                 "zb_narrowband": zb_narrowband}, repeats)
        row = {"n": len(pos), "nodes": shape[0] * shape[1],
               "learned_s": t["learned"], "zb_full_s": t["zb_full"], "zb_narrowband_s": t["zb_narrowband"],
               "band_vs_whole_field_hausdorff_d": isoline_distance(out.learned, whole_lines, p.d)[1],
               "deep_frac": 1.0 - float(np.mean(_core.asked_particles(
                   pos, np.asarray(sim.neighbors, dtype=np.int32), p.d, p.h,
                   np.asarray(sim.density, dtype=np.float32), p.rho0))),
               "model_mean_dist_d": isoline_distance(out.learned, truth, p.d)[0],
               "exact_mean_dist_d": isoline_distance(exact, truth, p.d)[0]}
        row.update({f"{k}_s": float(np.median(v)) for k, v in stage.items() if v})
        row["learned_vs_zb_full"] = row["learned_s"] / row["zb_full_s"]
        row["learned_vs_zb_narrowband"] = row["learned_s"] / row["zb_narrowband_s"]
        rows.append(row)
    return rows


def bench_model_load(model_path: Path, onnx_path: Path, tmp: Path, repeats: int) -> dict:
    import onnxruntime as ort
    import torch

    import isotrack

    from .modelfile import save_model
    from .models import build, model_from_file, model_tensors

    torch.set_num_threads(1)
    X = np.zeros((1, 5), np.float32) + 1.0
    lstm = build("lstm", 5, hidden_size=1000)
    lstm_path = save_model(
        tmp / "lstm.safetensors", "lstm", model_tensors(lstm), layers=[6, 1000, 1],
        activation="none", negative_slope=0.01, features=["x", "y", "p", "rho", "N"],
        feature_mean=[0.0] * 5, feature_std=[1.0] * 5, target_mean=0.0, target_std=1.0,
        offset_c=0.0, training={"source": "isotrack bench (untrained, for load time)"},
        hidden_size=1000, window=lstm.window,
    )
    xw = torch.zeros((1, lstm.window, 6))

    def load_native():
        return isotrack.load_model(model_path).predict(X)

    def load_lstm():
        m, _ = model_from_file(lstm_path)
        with torch.inference_mode():
            return m(xw)

    def load_onnx():
        so = ort.SessionOptions()
        so.intra_op_num_threads = 1
        s = ort.InferenceSession(str(onnx_path), so, providers=["CPUExecutionProvider"])
        return s.run(None, {"features": X})

    out = {"file_bytes": {"proposed": model_path.stat().st_size,
                          "lstm": lstm_path.stat().st_size, "onnx": onnx_path.stat().st_size}}
    for name, fn in (("proposed_native", load_native), ("lstm_torch", load_lstm),
                     ("onnxruntime", load_onnx)):
        out[f"{name}_s"] = timeit(fn, repeats, min_sample=0)
    out["lstm_vs_native"] = out["lstm_torch_s"] / out["proposed_native_s"]
    out["onnx_vs_native"] = out["onnxruntime_s"] / out["proposed_native_s"]
    return out


# --- driver -----------------------------------------------------------------------------


def run_bench(sizes=DEFAULT_SIZES, repeats: int = 5, quick: bool = False, model=None,
              out: Path | None = None, ref_max: int = REFERENCE_MAX, log=print) -> dict:
    """Run every section; return (and write to ``out``) the results dict."""
    from .onnx_export import export_onnx

    sizes = list(QUICK_SIZES if quick and sizes is None else sizes or DEFAULT_SIZES)
    repeats = 1 if quick else repeats
    res = {"machine": machine_info(), "sizes": sizes, "repeats": repeats, "quick": quick}
    with tempfile.TemporaryDirectory(prefix="isotrack-bench-") as tmpd:
        tmp = Path(tmpd)
        t0 = time.perf_counter()
        # PyTorch work (the quick fit, the ONNX export) runs in a child process: its OpenMP
        # threads keep spinning after a call and took up to half the cores from the SPH
        # section that follows (1.5k particles: 0.64 ms per step against 0.33 ms, measured).
        with ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn")) as ex:
            if model is None:
                model = ex.submit(fit_quick_model, tmp / "proposed.safetensors",
                                  steps=100 if quick else 1500,
                                  frames=5 if quick else 60).result()
                res["model"] = "quick fit on the train scene"
            else:
                res["model"] = str(model)
            model = Path(model)
            onnx_path = ex.submit(export_onnx, model, tmp / "proposed.onnx").result()
        # The learned surface is timed with the model the product ships (its cost and its
        # distance to the truth are the ones users get; the README's figures are its).
        import isotrack

        surface_model = Path(isotrack.DEFAULT_MODEL)
        res["surface_model"] = "isotrack.DEFAULT_MODEL"
        sections = (
            ("sph", lambda: bench_sph(sizes, repeats)),
            ("solver", lambda: bench_solver(sizes, repeats, 0.1 if quick else SOLVER_SAMPLE_S)),
            ("zb", lambda: bench_zb(sizes, repeats, ref_max)),
            ("contour", lambda: bench_contour(sizes, repeats, tmp)),
            ("inference", lambda: bench_inference(model, onnx_path, sizes, repeats)),
            ("reconstruction", lambda: bench_reconstruction_and_frame(
                model, sizes, repeats, ref_max)),
            ("narrowband", lambda: bench_narrowband(model, sizes, repeats)),
            ("surface", lambda: bench_surface(surface_model, sizes, repeats)),
            ("model_load", lambda: bench_model_load(model, onnx_path, tmp, max(3, repeats))),
        )
        for name, fn in sections:
            log(f"bench: {name} ...")
            r = fn()
            if name == "zb":
                res["zb_particles"], res["zb_grid"] = r
            elif name == "reconstruction":
                res["reconstruction"], res["frame"] = r
            else:
                res[name] = r
        res["elapsed_s"] = time.perf_counter() - t0
    res["targets"] = targets(res)
    if out is not None:
        atomic_write_text(out, json.dumps(res, indent=1, allow_nan=True))
    return res


def _at(rows, n, key="n"):
    """The row whose size is closest to n."""
    return min(rows, key=lambda r: abs(r[key] - n)) if rows else None


def targets(res: dict) -> list[dict]:
    """The issue's targets, each with its measured value and whether it was hit."""
    out = []

    def add(name, value, goal, hit):
        out.append({"target": name, "value": value, "goal": goal, "hit": bool(hit)})

    inf = res["inference"]
    big1 = [r for r in inf if r["threads"] == 1 and r["rows"] >= 10_000]
    if big1:
        v = min(r["rust_vs_onnx"] for r in big1)
        add("Rust MLP >= ONNX Runtime, >= 10k rows, 1 thread (min ratio)", v, ">= 1", v >= 1)
    r15 = [r for r in inf if r["rows"] == 1500]
    if r15:
        v = min(r["rust_vs_torch"] for r in r15)
        add("Rust MLP >= 3x PyTorch at 1.5k rows (min over threads)", v, ">= 3", v >= 3)
    g = _at([r for r in res["zb_grid"] if "speedup" in r and r["dx_over_d"] == 0.5], 100_000)
    if g:
        add(f"ZB grid >= 30x numpy/scipy at {g['n']} particles", g["speedup"], ">= 30",
            g["speedup"] >= 30)
    s = _at(res["sph"], 100_000)
    if s:
        add(f"SPH >= 5M particle-steps/s at {s['n']}", s["particle_steps_per_s"], ">= 5e6",
            s["particle_steps_per_s"] >= 5e6)
    out += targets_solver(res)
    nb = _at(res["narrowband"], 1_000_000)
    if nb:
        v = max(g["speedup_with_gate"] for g in nb["gates"].values() if g["hausdorff_d"] <= 0.05)
        add(f"narrow-band isolines incl. the gate >= 10x full grid at {nb['n']} particles "
            "(best exact gate, developed flow)", v, ">= 10", v >= 10)
    sf = _at(res.get("surface", []), 100_000)
    if sf:
        add(f"learned-surface isolines (features + predict + splat + contour) <= 0.5x ZB full grid at "
            f"{sf['n']} particles", sf["learned_vs_zb_full"], "<= 0.5", sf["learned_vs_zb_full"] <= 0.5)
        add(f"learned-surface isolines <= ZB narrow band incl. its neighbour gate at {sf['n']} particles "
            "(ratio, side by side)", sf["learned_vs_zb_narrowband"], "<= 1", sf["learned_vs_zb_narrowband"] <= 1)
    fr = _at(res["frame"], 1500)
    if fr:
        add(f"learned isolines of one displayed frame (ms), {fr['n']} particles",
            fr["learned_isolines_s"] * 1e3, "< 2 ms", fr["learned_isolines_s"] < 2e-3)
        add(f"one displayed frame incl. its {fr['steps_per_frame']} SPH steps (ms), "
            f"{fr['n']} particles", fr["learned_frame_s"] * 1e3, "< 2 ms",
            fr["learned_frame_s"] < 2e-3)
    return out


def targets_solver(res: dict) -> list[dict]:
    """Issue 16's real-time targets on the solver section: displayed frames per second of each
    large-step solver's simulation alone (the viewer's surface stages come on top) at 1.5k
    and 10k."""
    out = []
    for solver in ("pbf", "flip"):
        for n, fps in ((1500, 60), (10_000, 30)):
            r = _at([r for r in res.get("solver", []) if r["solver"] == solver], n)
            if r:
                v = r["frames_per_s"]
                out.append({"target": f"{solver.upper()} simulation alone >= {fps} displayed "
                            f"frames/s at {r['n']} particles", "value": v, "goal": f">= {fps}",
                            "hit": v >= fps})
    return out


def markdown_solver(res: dict) -> list[str]:
    """The solver section as Markdown table lines."""
    L = ["| Solver (dam break) | solver | N | refined | step | steps per frame | "
         "iterations per step | particle-steps/s | simulated s per wall s | "
         "spinning team / rayon |",
         "|---|---|---|---|---|---|---|---|---|---|"]
    L += [f"| | {r['solver']} | {r['n']} | {r['refined']}×{r['refined']} | "
          f"{_fmt(r['step_s'], 'ms')} | {r['steps_per_frame']:.3g} | "
          f"{_fmt(r.get('iterations_per_step'))} | {r['particle_steps_per_s']:.3g} | "
          f"{r['sim_s_per_wall_s']:.3g} | {_fmt(r.get('team_vs_rayon'))} |"
          for r in res.get("solver", [])]
    return L


def _fmt(x, unit=""):
    if x is None:
        return "—"
    if isinstance(x, float):
        if unit == "ms":
            return f"{x * 1e3:.3g} ms"
        if abs(x) >= 1e5:
            return f"{x:.3g}"
        return f"{x:.3g}"
    return str(x)


def markdown(res: dict) -> str:
    """The results as Markdown tables."""
    m = res["machine"]
    L = [f"**Machine:** {m['cpu']}, {m['cores_usable']} usable cores, SIMD {m['simd_level']} "
         f"({' '.join(m['simd'])}); isotrack {m['isotrack']}, repeats {res['repeats']}.", ""]
    L += [f"Every section runs on a dam break after {DEVELOPED_T} s of simulated time "
          f"(simulated directly up to {DEVELOP_MAX} particles; larger frames fill such a "
          "developed frame's fluid region at spacing d/k, k in the 'refined' column).", ""]
    L += ["| SPH (dam break) | N | refined | step | particle-steps/s | step, rayon's sleeping "
          "workers | speedup of the spinning team |", "|---|---|---|---|---|---|---|"]
    L += [f"| | {r['n']} | {r.get('refined', 1)}×{r.get('refined', 1)} | "
          f"{_fmt(r['step_s'], 'ms')} | {r['particle_steps_per_s']:.3g} | "
          f"{_fmt(r.get('rayon_step_s'), 'ms')} | {_fmt(r.get('team_vs_rayon'))} |"
          for r in res["sph"]]
    L += [""] + markdown_solver(res)
    L += ["", "| ZB φ at particles | N | isotrack | numpy/scipy | speedup |", "|---|---|---|---|---|"]
    L += [f"| | {r['n']} | {_fmt(r['isotrack_s'], 'ms')} | "
          f"{_fmt(r.get('reference_s'), 'ms')} | {_fmt(r.get('speedup'))} |"
          for r in res["zb_particles"]]
    L += ["", "| ZB φ on grid | N | dx | nodes | isotrack | numpy/scipy | speedup |",
          "|---|---|---|---|---|---|---|"]
    L += [f"| | {r['n']} | d/{round(1 / r['dx_over_d'])} | {r['nodes']} | "
          f"{_fmt(r['isotrack_s'], 'ms')} | {_fmt(r.get('reference_s'), 'ms')} | "
          f"{_fmt(r.get('speedup'))} |" for r in res.get("zb_grid", [])]
    L += ["", "| Marching squares | N | dx | nodes | isotrack (all threads) | isotrack (1 thread) "
          "| scikit-image (1 thread) | speedup | speedup, equal threads |",
          "|---|---|---|---|---|---|---|---|---|"]
    L += [f"| | {r['n']} | d/{round(1 / r['dx_over_d'])} | {r['nodes']} | "
          f"{_fmt(r['isotrack_s'], 'ms')} | {_fmt(r.get('isotrack_1t_s'), 'ms')} | "
          f"{_fmt(r.get('reference_s'), 'ms')} | {_fmt(r.get('speedup'))} | "
          f"{_fmt(r.get('speedup_1t'))} |" for r in res.get("contour", [])]
    L += ["", "| Inference (5-64-32-1) | rows | threads | Rust rows/s | PyTorch rows/s | "
          "ORT rows/s | Rust/ORT | Rust/PyTorch |", "|---|---|---|---|---|---|---|---|"]
    L += [f"| | {r['rows']} | {r['threads']} | {r['rust_rows_per_s']:.3g} | "
          f"{r['torch_rows_per_s']:.3g} | {r['onnxruntime_rows_per_s']:.3g} | "
          f"{r['rust_vs_onnx']:.2f} | {r['rust_vs_torch']:.2f} |" for r in res["inference"]]
    L += ["", "| Learned M + marching squares | N | nodes | predict | M (grid) | numpy M | "
          "speedup | isolines |", "|---|---|---|---|---|---|---|---|"]
    L += [f"| | {r['n']} | {r['nodes']} | {_fmt(r['predict_s'], 'ms')} | "
          f"{_fmt(r['reconstruct_s'], 'ms')} | {_fmt(r.get('reference_reconstruct_s'), 'ms')} | "
          f"{_fmt(r.get('reconstruct_speedup'))} | {_fmt(r['isolines_s'], 'ms')} |"
          for r in res["reconstruction"]]
    L += ["", "| One displayed frame | N | steps | sim | truth isolines | learned isolines | "
          "frame (truth) | frame (learned) |", "|---|---|---|---|---|---|---|---|"]
    L += [f"| | {r['n']} | {r['steps_per_frame']} | {_fmt(r['sim_frame_s'], 'ms')} | "
          f"{_fmt(r['truth_isolines_s'], 'ms')} | {_fmt(r['learned_isolines_s'], 'ms')} | "
          f"{_fmt(r['truth_frame_s'], 'ms')} | {_fmt(r['learned_frame_s'], 'ms')} |"
          for r in res["frame"]]
    L += ["", "| Narrow-band isolines (ZB, d/2) | N | gate | gated | tiles | nodes evaluated | "
          "gate | band isolines | full isolines | speedup | with gate | Hausdorff (d) |",
          "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in res["narrowband"]:
        for name, g in r["gates"].items():
            L.append(f"| | {r['n']} | {name} | {g['gated_frac']:.1%} | "
                     f"{g['tiles']} / {g['tiles_total']} | {g['band_nodes']} "
                     f"({g['band_frac']:.1%}) | {_fmt(g['gate_s'], 'ms')} | "
                     f"{_fmt(g['narrowband_s'], 'ms')} | {_fmt(r['full_isolines_s'], 'ms')} | "
                     f"{g['speedup_vs_full']:.1f} | {g['speedup_with_gate']:.1f} | "
                     f"{g['hausdorff_d']:.3g} |")
    if res.get("surface"):
        L += ["", "| Learned surface isolines (tracker, d/2) | N | index | features | predict | "
              "splat + contour (band tiles) | learned total | ZB full isolines | ZB narrow band + gate | "
              "learned / ZB full | learned / ZB band | band vs whole splat field (Hausdorff, d) | "
              "deep (skipped) | distance to truth (d): model, exact s |", "|---" * 14 + "|"]
        L += [f"| | {r['n']} | {_fmt(r.get('index_s'), 'ms')} | {_fmt(r.get('features_s'), 'ms')} | "
              f"{_fmt(r.get('inference_s'), 'ms')} | {_fmt(r.get('reconstruct_s'), 'ms')} | "
              f"{_fmt(r['learned_s'], 'ms')} | {_fmt(r['zb_full_s'], 'ms')} | "
              f"{_fmt(r['zb_narrowband_s'], 'ms')} | {r['learned_vs_zb_full']:.2f} | "
              f"{r['learned_vs_zb_narrowband']:.2f} | {r['band_vs_whole_field_hausdorff_d']:.3g} | "
              f"{r['deep_frac']:.1%} | {r['model_mean_dist_d']:.3f}, {r['exact_mean_dist_d']:.3f} |"
              for r in res["surface"]]
    ml = res["model_load"]
    L += ["", "| Model load → first prediction | proposed (native) | LSTM h=1000 (torch) | "
          "ONNX Runtime |", "|---|---|---|---|",
          f"| time | {_fmt(ml['proposed_native_s'], 'ms')} | {_fmt(ml['lstm_torch_s'], 'ms')} | "
          f"{_fmt(ml['onnxruntime_s'], 'ms')} |",
          f"| file | {ml['file_bytes']['proposed']} B | {ml['file_bytes']['lstm']} B | "
          f"{ml['file_bytes']['onnx']} B |"]
    L += ["", "| Target | measured | goal | |", "|---|---|---|---|"]
    L += [f"| {t['target']} | {t['value']:.3g} | {t['goal']} | {'hit' if t['hit'] else 'MISS'} |"
          for t in res["targets"]]
    return "\n".join(L)


def cmd_bench(args) -> int:
    res = run_bench(sizes=args.sizes, repeats=args.repeats, quick=args.quick, model=args.model,
                    out=args.out, log=lambda s: print(s, file=sys.stderr))
    print(markdown(res))
    if args.out is not None:
        print(f"\nwrote {args.out}")
    return 0


def register(subparsers) -> None:
    """Add `isotrack bench` to the CLI (cli.py's `_EXTRA`)."""
    from .cliargs import int_list, positive_int

    p = subparsers.add_parser("bench", help="benchmark every hot path beside its baseline")
    p.add_argument("--sizes", type=int_list, default=None,
                   help="particle counts / batch sizes (default 1500,10000,100000,1000000; "
                        "--quick: 300,1500)")
    p.add_argument("--out", type=Path, default=None, help="write the results as JSON here")
    p.add_argument("--repeats", type=positive_int, default=5, help="samples per median")
    p.add_argument("--quick", action="store_true", help="tiny sizes, one repeat (for tests)")
    p.add_argument("--model", type=Path, default=None,
                   help="proposed model file (default: a few-second fit on the train scene)")
    p.set_defaults(func=cmd_bench)


def _main(argv: list[str]) -> int:
    if argv[:1] == ["--worker"]:
        print(json.dumps(_inference_worker(json.loads(argv[1]))))
        return 0
    if argv[:1] == ["--contour-worker"]:
        print(json.dumps(_contour_worker(json.loads(argv[1]))))
        return 0
    from .cli import main  # `python -m isotrack.bench ARGS` is `isotrack bench ARGS`

    return main(["bench", *argv])


if __name__ == "__main__":
    sys.exit(_main(sys.argv[1:]))
