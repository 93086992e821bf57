"""`isotrack evaluate`: learned (red) against ground-truth (black) isolines on the test
scenes — per-frame RMSE of φ̂, isoline distance (mean and Hausdorff, in d), IoU, flicker,
overlays, an animation per scene and a summary table (paper §5, design.md §2)."""

from __future__ import annotations

import csv
import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from . import frame_features, load_model  # noqa: E402
from .atomic import atomic_path, atomic_write_text  # noqa: E402
from .baselines import CONSTANT, EXACT  # noqa: E402
from .metrics import iou, isoline_distance, rmse  # noqa: E402
from .progress import progress_bar  # noqa: E402
from .simulate import FORMAT_VERSION as RUN_FORMAT_VERSION  # noqa: E402
from .simulate import open_run, simulate_to_h5  # noqa: E402
from .tracker import DX_FACTOR, Tracker, read_frame  # noqa: E402

MODEL_ORDER = ("linear", "one_layer", "proposed", "deep", "lstm")
BASELINES = (CONSTANT, EXACT)
COLORS = {"linear": "#8c564b", "one_layer": "#1f77b4", "proposed": "#d62728", "deep": "#9467bd",
          "lstm": "#2ca02c", CONSTANT: "#7f7f7f", EXACT: "#000000"}


@dataclass
class Predictor:
    """Per-particle predictions for a run: `predict(f, n=None) -> (n, N)` values for its
    first `n` frames (all completed frames when `n` is None): φ̂ in metres for the paper's
    target (`phi_zb`, drawn with the centroid M), s_i / d for `surface_distance` (drawn with
    the splat)."""

    name: str
    predict: Callable
    offset_c: float
    value: float | None = None  # the constant of the `constant` baseline (its target's units)
    target: str = "phi_zb"
    method: str | None = None  # the reconstruction, when not the one its target needs


def drawn_with(p: Predictor, method: str, name: str, offset_c: float) -> Predictor:
    """The same predictions drawn with another reconstruction (e.g. "discs", the splat's plain
    discs) and its own offset, under another name."""
    return Predictor(name, p.predict, offset_c, p.value, p.target, method)


def method_of(target: str) -> str:
    """The reconstruction that draws a target: the splat for the surface distance."""
    return "splat" if target == "surface_distance" else "centroid"


def surface_target(fr) -> np.ndarray:
    """The learned surface's target s_i / d of a frame (design.md §12)."""
    from . import _core

    p = fr.params
    pos = np.asarray(fr.positions, dtype=np.float64)
    return _core.surface_distance(pos, p.radius, p.r_zb, 0.25 * p.d, _core.SURFACE_CLIP * p.d) / p.d


def model_predictor(name: str, path: Path, warmup: int = 3) -> Predictor:
    """A model file as a predictor: native Rust inference for MLPs, PyTorch for the LSTM
    (warmed up with ground truth for `warmup` frames, then fed its own predictions)."""
    from .modelfile import load_model_file

    _, meta = load_model_file(path)
    if meta["arch"] == "lstm":
        from .train import lstm_rollout

        def predict(f, n=None):
            n = _frames(f, n)
            feats = np.stack([_features(f, k, meta["features"]) for k in range(n)])
            return lstm_rollout(path, feats, f["phi"][:n], warmup=warmup).astype(np.float64)

        return Predictor(name, predict, float(meta["offset_c"]))
    m = load_model(path)

    def predict(f, n=None):
        n = _frames(f, n)
        if m.target == "surface_distance":
            # Through the tracker, as the product computes them (deep particles skipped).
            frames = [read_frame(f, k) for k in range(n)]
            tr = Tracker(frames[0].params, m) if frames else None
            return np.stack([tr.frame(fr, phi=False, truth=False).phi_hat for fr in frames])
        X = [_features(f, k, m.features) for k in range(n)]
        return np.stack([m.predict(x) for x in X]).astype(np.float64)

    return Predictor(name, predict, m.offset_c, target=m.target)


def _frames(f, n):
    done = int(f.attrs["frames_completed"])
    return done if n is None else min(int(n), done)


def _features(f, k, names):
    return frame_features(f["positions"][k], f["pressure"][k], f["density"][k],
                          f["neighbors"][k], names)


def ground_truth_predictor(name=EXACT, offset_c=0.0) -> Predictor:
    """The true per-particle target φ_i: a perfect model (zero RMSE by construction)."""
    return Predictor(name, lambda f, n=None: f["phi"][: _frames(f, n)].astype(float), offset_c)


def exact_surface_predictor(name=EXACT, offset_c=0.0) -> Predictor:
    """The true s_i / d of every frame: a perfect model of the surface distance."""
    def predict(f, n=None):
        return np.stack([surface_target(read_frame(f, k)) for k in range(_frames(f, n))])

    return Predictor(name, predict, offset_c, target="surface_distance")


def constant_predictor(value: float, offset_c: float = 0.0, name=CONSTANT, target="phi_zb") -> Predictor:
    """One value (metres, or units of d for the surface distance) for every particle of
    every frame."""
    def predict(f, n=None):
        return np.full(f["phi"][: _frames(f, n)].shape, float(value))

    return Predictor(name, predict, offset_c, value=float(value), target=target)


#: The offset search: the bracket (units of d), the coarse grid that finds the basin and the
#: tolerance of the bounded minimisation that refines it (units of d).
OFFSET_BOUNDS_D = (-0.6, 0.2)
OFFSET_GRID = 17
#: The bracket and grid for the surface distance, whose best constant (about −0.8 d) lies far
#: from the mean target (about −2.4 d): the offset carries the constant there.
SURFACE_OFFSET_BOUNDS_D = (-1.0, 3.0)
SURFACE_OFFSET_GRID = 41
OFFSET_XTOL_D = 1e-3


def fit_offset(runs, predict_run: Callable, d: float, max_frames=12, frame_span=600,
               target: str = "phi_zb", grid: int | None = None, method: str | None = None) -> float:
    """The calibration offset c (metres; units of d for the surface distance) minimising the mean symmetric isoline distance to
    ground truth over `max_frames` frames spread over the first `frame_span` frames of the
    training runs (design.md §2; the paper added 0.1). A coarse grid over OFFSET_BOUNDS_D finds
    the basin (the objective is piecewise smooth, not convex), then a bounded scalar
    minimisation refines it to OFFSET_XTOL_D·d. The span bounds the cost of the LSTM, whose
    predictions at frame k need the rollout over every frame before it. `grid`: points of the
    coarse grid (default OFFSET_GRID, SURFACE_OFFSET_GRID for the surface distance); `method`:
    the reconstruction (default: what the target needs)."""
    objective = _offset_objective(runs, predict_run, max_frames, frame_span, method or method_of(target))
    return _minimise_offset(objective, d, target, grid)


def _offset_objective(runs, predict_run, max_frames, frame_span, method) -> Callable[[float], float]:
    cases = []  # (frame, φ̂ of the frame, ground-truth isolines, grid)
    for run in runs:
        with open_run(run) as f:
            n = min(int(f.attrs["frames_completed"]), frame_span)
            phis = predict_run(f, n)
            ks = np.unique(np.linspace(0, n - 1, min(n, max_frames)).round().astype(int))
            tr = None
            for k in ks:
                fr = read_frame(f, int(k))
                tr = tr or Tracker(fr.params, method=method)
                cases.append((tr, fr, phis[k], tr.frame(fr, phi=False).truth))

    def objective(c: float) -> float:
        total = 0.0
        for tr, fr, phi, gl in cases:
            ll = tr.frame(fr, phi=False, truth=False, phi_hat=phi, offset_c=float(c)).learned
            total += min(isoline_distance(ll, gl, fr.params.d)[0], 10.0)
        return total / max(len(cases), 1)

    return objective


def _minimise_offset(objective: Callable[[float], float], d: float, target: str = "phi_zb",
                     points: int | None = None) -> float:
    from scipy.optimize import minimize_scalar

    surface = target == "surface_distance"
    lo, hi = SURFACE_OFFSET_BOUNDS_D if surface else OFFSET_BOUNDS_D
    grid = np.linspace(lo, hi, points or (SURFACE_OFFSET_GRID if surface else OFFSET_GRID))
    # The surface distance and its offset are in units of d (one model, any spacing).
    unit = 1.0 if surface else d
    scores = [objective(c * unit) for c in grid]
    i = int(np.argmin(scores))
    a, b = grid[max(i - 1, 0)], grid[min(i + 1, len(grid) - 1)]
    res = minimize_scalar(lambda c: objective(c * unit), bounds=(a, b), method="bounded",
                          options={"xatol": OFFSET_XTOL_D})
    best = float(res.x) if res.fun <= scores[i] else float(grid[i])
    return best * unit


def fit_baselines(runs, d: float, max_frames=12, frame_span=600, target: str = "phi_zb",
                  grid: int | None = None) -> list[Predictor]:
    """The `constant` and `exact` baselines of a target fitted on training runs as the
    models are: the constant's value is the mean target over the fitting frames (the
    least-squares constant) and each baseline's offset c is fitted by `fit_offset`. With
    every reconstruction only value + c matters, so the pair is the best constant."""
    vals = []
    for run in runs:
        with open_run(run) as f:
            n = min(int(f.attrs["frames_completed"]), frame_span)
            ks = np.unique(np.linspace(0, n - 1, min(n, max_frames)).round().astype(int))
            if target == "surface_distance":
                vals.append(np.concatenate([surface_target(read_frame(f, int(k))) for k in ks]))
            else:
                vals.append(np.concatenate([f["phi"][int(k)] for k in ks]))
    value = float(np.mean(np.concatenate(vals)))
    const = constant_predictor(value, target=target)
    const.offset_c = fit_offset(runs, const.predict, d, max_frames, frame_span, target, grid)
    exact = exact_surface_predictor() if target == "surface_distance" else ground_truth_predictor()
    exact.offset_c = fit_offset(runs, exact.predict, d, max_frames, frame_span, target, grid)
    return [const, exact]


def run_kernel(f) -> str:
    """The kernel a run file was simulated with (files written before the kernel was
    recorded came from the solver that is now `kernel = "muller"`)."""
    k = f.attrs.get("kernel", "muller")
    return k.decode() if isinstance(k, bytes) else str(k)


def ensure_run(scene: str, runs_dir: Path, frames: int, progress: bool, seed: int = 0,
               kernel: str | None = None, spacing: float | None = None, solver: str | None = None) -> Path:
    """The simulation file of a scene, simulated (or resumed) when missing or incomplete;
    re-simulated when it was made with another kernel than `kernel` or another solver than
    `solver` (when given) or by an isotrack with another run-file format."""
    runs_dir.mkdir(parents=True, exist_ok=True)
    path = runs_dir / f"{Path(scene).stem}.h5"
    if path.exists():
        force = False
        try:
            with open_run(path) as f:
                made_by = f.attrs.get("solver", "wcsph")
                made_by = made_by.decode() if isinstance(made_by, bytes) else str(made_by)
                force = (kernel is not None and run_kernel(f) != kernel) or (
                    solver is not None and made_by != solver) or int(
                    f.attrs.get("format_version", 0)) != RUN_FORMAT_VERSION
                if not force and int(f.attrs["frames_completed"]) >= frames and int(
                        f.attrs["frames"]) == frames:
                    return path
        except ValueError:
            pass
        simulate_to_h5(scene, path, frames=frames, seed=seed, resume=not force, force=force,
                       progress=progress, kernel=kernel, spacing=spacing, solver=solver)
        return path
    return simulate_to_h5(scene, path, frames=frames, seed=seed, progress=progress, kernel=kernel,
                          spacing=spacing, solver=solver)


def scene_metrics(run: Path, predictors: list[Predictor], frames: int, stride: int,
                  dx_factor=DX_FACTOR) -> list[dict]:
    """Mean metrics of each predictor over every `stride`-th of the first `frames` frames of
    a run, without pictures (the seed spread's evaluation). One row per predictor."""
    out = []
    with open_run(run) as f:
        scene = str(f.attrs["scene"])
        n = min(int(f.attrs["frames_completed"]), int(frames))
        d = float(f.attrs["d"])
        ks = range(0, n, max(1, int(stride)))
        cases = []
        trackers: dict[str, Tracker] = {}
        for k in ks:
            fr = read_frame(f, k)
            if not trackers:
                trackers = {m: Tracker(fr.params, dx_factor=dx_factor, method=m)
                            for m in ("centroid", "splat", "discs")}
            t = trackers["centroid"].frame(fr, phi=False, fields=True)
            cases.append((k, fr, t.truth_field, t.truth))
        surface_truth: dict[int, np.ndarray] = {}
        # Predictors drawing the same predictions another way (`drawn_with`) share them.
        predicted: dict[Callable, np.ndarray] = {}
        for p in predictors:
            if p.predict not in predicted:
                predicted[p.predict] = p.predict(f, n)
            phis = predicted[p.predict]
            tr = trackers[p.method or method_of(p.target)]
            dist, ious, errs = [], [], []
            for k, fr, gt, gl in cases:
                lt = tr.frame(fr, phi=False, truth=False, fields=True, phi_hat=phis[k],
                              offset_c=p.offset_c)
                dist.append(isoline_distance(lt.learned, gl, d)[0])
                ious.append(iou(lt.learned_field, gt))
                if p.target == "surface_distance":  # s_i is in units of d already
                    if k not in surface_truth:
                        surface_truth[k] = surface_target(fr)
                    errs.append(rmse(surface_truth[k], phis[k]))
                else:
                    errs.append(rmse(fr.phi, phis[k]) / d)
            out.append({"scene": scene, "model": p.name, "frames_evaluated": len(cases),
                        "mean_dist_mean_d": float(np.mean(dist)), "iou_mean": float(np.mean(ious)),
                        "rmse_mean_d": float(np.mean(errs))})
    return out


def evaluate_scene(run: Path, predictors: list[Predictor], out: Path, overlay_frames=None,
                   dx_factor=DX_FACTOR, animate=True, progress=True) -> dict:
    """All metrics and pictures of one scene; returns {model: summary row}."""
    from .render import animate_run, frame_figure, frame_title, layout_of, set_learned

    out.mkdir(parents=True, exist_ok=True)
    rows: dict[str, list[dict]] = {p.name: [] for p in predictors}
    with open_run(run) as f:
        scene = str(f.attrs["scene"])
        n = int(f.attrs["frames_completed"])
        d = float(f.attrs["d"])
        obstacles = json.loads(f.attrs.get("obstacles", "[]"))
        phis = {p.name: p.predict(f) for p in predictors}
        prev_truth, prev_learned = None, {}
        fl = {p.name: [] for p in predictors}
        trs = ({m: Tracker(read_frame(f, 0).params, dx_factor=dx_factor, method=m) for m in ("centroid", "splat")}
               if n else {})
        tr = trs.get("centroid")

        def truth(fr):
            t = tr.frame(fr, phi=False, fields=True)
            return t.truth_field, t.truth

        def learned(fr, p, k):
            t = trs[method_of(p.target)].frame(fr, phi=False, truth=False, fields=True,
                                               phi_hat=phis[p.name][k], offset_c=p.offset_c)
            return t.learned_field, t.learned

        def error_d(fr, p, k):
            """RMSE of the predictions against their own target, in units of d."""
            if p.target == "surface_distance":
                return rmse(surface_target(fr), phis[p.name][k])
            return rmse(fr.phi, phis[p.name][k]) / d

        with progress_bar(f"evaluate {scene}", n, progress) as bar:
            for k in range(n):
                fr = read_frame(f, k)
                gt, gl = truth(fr)
                for p in predictors:
                    lf, ll = learned(fr, p, k)
                    mean_d, haus = isoline_distance(ll, gl, d)
                    err = error_d(fr, p, k)
                    rows[p.name].append({
                        "frame": k, "time": fr.time, "rmse": err * d,
                        "rmse_d": err, "mean_dist_d": mean_d,
                        "hausdorff_d": haus, "iou": iou(lf, gt),
                    })
                    if prev_truth is not None:
                        fl[p.name].append(abs(iou(prev_learned[p.name], lf) - iou(prev_truth, gt)))
                    prev_learned[p.name] = lf
                prev_truth = gt
                bar.advance()
        _write_rows(out / f"{scene}_metrics.csv", rows)
        _rmse_plot(out / f"{scene}_rmse.png", scene, rows)
        ks = overlay_frames if overlay_frames is not None else sorted({n // 4, n // 2, n - 1})
        layout = None
        for k in [k for k in ks if 0 <= k < n]:
            fr = read_frame(f, k)
            _, gl = truth(fr)
            fig = None
            for p in predictors:
                red = learned(fr, p, k)[1]
                extra = f" — {p.name} (red) vs ground truth (black)"
                if fig is None:
                    fig, ax = frame_figure(fr, scene, obstacles, color_by="plain", lines_black=gl,
                                           lines_red=red, title_extra=extra, layout=layout)
                    layout = layout or layout_of(fig)
                else:
                    set_learned(ax, red, frame_title(fr, scene, extra))
                fig.savefig(out / f"{scene}_{p.name}_{k:05d}.png")
            if fig is not None:
                plt.close(fig)
        if animate and predictors:
            main = next((p for p in predictors if p.name == "proposed"), predictors[0])

            def overlay(k, fr):
                return truth(fr)[1], learned(fr, main, k)[1]

            animate_run(f, out / f"{scene}_{main.name}.gif", obstacles, dx_factor, 60, progress,
                        overlay=overlay)
    summary = {}
    for p in predictors:
        r = rows[p.name]
        summary[p.name] = {
            "scene": scene, "model": p.name, "frames": n,
            "rmse_mean_d": float(np.mean([x["rmse_d"] for x in r])),
            "rmse_worst_d": float(np.max([x["rmse_d"] for x in r])),
            "mean_dist_mean_d": float(np.mean([x["mean_dist_d"] for x in r])),
            "mean_dist_worst_d": float(np.max([x["mean_dist_d"] for x in r])),
            "hausdorff_mean_d": float(np.mean([x["hausdorff_d"] for x in r])),
            "hausdorff_worst_d": float(np.max([x["hausdorff_d"] for x in r])),
            "iou_mean": float(np.mean([x["iou"] for x in r])),
            "iou_worst": float(np.min([x["iou"] for x in r])),
            "flicker": float(np.mean(fl[p.name])) if fl[p.name] else 0.0,
            "rmse_first_half_d": float(np.mean([x["rmse_d"] for x in r[: max(1, n // 2)]])),
            "rmse_second_half_d": float(np.mean([x["rmse_d"] for x in r[n // 2:]] or [0.0])),
        }
    return summary


def _write_rows(path: Path, rows: dict) -> None:
    with atomic_path(path) as tmp, open(tmp, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["model", "frame", "time", "rmse_m", "rmse_d", "mean_dist_d", "hausdorff_d",
                    "iou"])
        for name, rs in rows.items():
            for r in rs:
                w.writerow([name, r["frame"], f"{r['time']:.6f}", f"{r['rmse']:.6e}",
                            f"{r['rmse_d']:.6f}", f"{r['mean_dist_d']:.6f}",
                            f"{r['hausdorff_d']:.6f}", f"{r['iou']:.6f}"])


def _rmse_plot(path: Path, scene: str, rows: dict) -> None:
    fig, ax = plt.subplots(figsize=(8, 3.5), dpi=110)
    for name, rs in rows.items():
        if not any(r["rmse_d"] > 0 for r in rs):  # `exact`: zero by construction, not drawable
            continue
        ax.plot([r["frame"] for r in rs], [r["rmse_d"] for r in rs], label=name,
                color=COLORS.get(name), lw=1.2)
    ax.set_xlabel("frame")
    ax.set_ylabel("RMSE of φ̂ (units of d)")
    ax.set_title(f"{scene}: per-frame RMSE (cf. paper Fig. 7, 18)")
    ax.set_yscale("log")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


SUMMARY_COLS = ["scene", "model", "frames", "rmse_mean_d", "mean_dist_mean_d",
                "mean_dist_worst_d", "hausdorff_mean_d", "hausdorff_worst_d", "iou_mean",
                "iou_worst", "flicker", "rmse_first_half_d", "rmse_second_half_d"]


def write_summary(out: Path, summaries: list[dict]) -> tuple[Path, Path]:
    csv_path, md_path = out / "summary.csv", out / "summary.md"
    with atomic_path(csv_path) as tmp, open(tmp, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=SUMMARY_COLS, extrasaction="ignore")
        w.writeheader()
        for s in summaries:
            w.writerow(s)
    atomic_write_text(md_path, summary_markdown(summaries))
    return csv_path, md_path


def summary_markdown(summaries: list[dict]) -> str:
    head = ("| scene | model | RMSE (d) | isoline dist mean / worst (d) | Hausdorff mean / worst (d)"
            " | IoU mean / worst | flicker |\n|---|---|---|---|---|---|---|\n")
    body = "".join(
        f"| {s['scene']} | {s['model']} | {s['rmse_mean_d']:.4f} | {s['mean_dist_mean_d']:.3f} / "
        f"{s['mean_dist_worst_d']:.3f} | {s['hausdorff_mean_d']:.2f} / {s['hausdorff_worst_d']:.2f}"
        f" | {s['iou_mean']:.4f} / {s['iou_worst']:.4f} | {s['flicker']:.4f} |\n"
        for s in summaries
    )
    return head + body


def find_models(models_dir: Path) -> dict[str, Path]:
    """Model files in a directory, keyed by their stem (linear, one_layer, proposed...)."""
    if not models_dir.is_dir():
        raise FileNotFoundError(f"models directory not found: {models_dir}")
    found = {p.stem: p for p in sorted(models_dir.glob("*.safetensors"))}
    if not found:
        raise ValueError(f"no .safetensors model files in {models_dir}")
    order = [m for m in MODEL_ORDER if m in found] + [m for m in found if m not in MODEL_ORDER]
    return {m: found[m] for m in order}


def training_scenes(path: Path) -> list[str]:
    """The scenes a model file says it was trained on (its dataset's scenes)."""
    from .modelfile import load_model_file

    _, meta = load_model_file(path)
    tr = meta.get("training", {})
    scenes = tr.get("dataset_scenes") if isinstance(tr, dict) else None
    return [str(s) for s in scenes] if isinstance(scenes, list) else []


def training_runs(path: Path) -> list[Path]:
    """The simulation files of the dataset a model file was trained on, those still there."""
    import h5py

    from .modelfile import load_model_file

    _, meta = load_model_file(path)
    tr = meta.get("training", {})
    data = Path(tr.get("dataset", "")) if isinstance(tr, dict) and tr.get("dataset") else None
    if data is None or not data.is_file():
        return []
    with h5py.File(data, "r") as f:
        runs = [Path(p) for p in json.loads(f.attrs.get("source_files", "[]"))]
    return [r for r in runs if r.is_file()]


def evaluate(models_dir, scenes, out, runs_dir=None, frames=600, progress=True,
             overlay_frames=None, animate=True, train_runs=None, baselines=True) -> list[dict]:
    """Evaluate every model in `models_dir` on `scenes`, beside the `constant` and `exact`
    baselines (fitted on `train_runs`, by default the simulation files of the first model's
    dataset); writes per-scene files and the summary into `out`. Refuses scenes that any
    model records among its training scenes."""
    out = Path(out)
    clash = sorted({Path(s).stem for s in scenes} & {"train"})
    if clash:
        raise ValueError(f"scene(s) {clash} were used for training and cannot be test scenes")
    models = find_models(Path(models_dir))
    for name, path in models.items():
        clash = sorted({Path(s).stem for s in scenes} & {Path(s).stem for s in
                                                          training_scenes(path)})
        if clash:
            raise ValueError(f"scene(s) {clash} were used to train model {name!r} and cannot be "
                             "test scenes")
    preds = [model_predictor(name, path) for name, path in models.items()]
    if baselines:
        runs = [Path(r) for r in train_runs] if train_runs else training_runs(next(iter(models.values())))
        if not runs:
            raise ValueError("cannot fit the constant and exact baselines: the training runs of "
                             "the models' dataset are gone (pass --train-runs, or --no-baselines)")
        with open_run(runs[0]) as f:
            d = float(f.attrs["d"])
        targets = sorted({p.target for p in preds})
        for target in targets:  # the baselines of each target the models predict
            base = fit_baselines(runs, d, target=target)
            if len(targets) > 1:
                for b in base:
                    b.name = f"{b.name}_{target}"
            preds += base
    out.mkdir(parents=True, exist_ok=True)
    runs_dir = Path(runs_dir) if runs_dir else out / "runs"
    summaries = []
    for scene in scenes:
        run = ensure_run(scene, runs_dir, frames, progress)
        summaries.extend(evaluate_scene(run, preds, out / Path(scene).stem,
                                        overlay_frames=overlay_frames, animate=animate,
                                        progress=progress).values())
    write_summary(out, summaries)
    return summaries
