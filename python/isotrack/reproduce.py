"""`isotrack reproduce`: the whole study end to end, into one report.

simulate every scene → dataset → correlation heat map → train linear, one_layer, proposed,
deep, lstm → fit each model's offset c on training frames → feature ablation → evaluation
on the five test scenes → timing table (paper scale, 10k, 100k particles) and model sizes
and load times → `index.md` and `index.html`. Every step writes its outputs atomically and
is skipped when they already exist, so an interrupted run resumes where it stopped.
"""

from __future__ import annotations

import html
import json
import re
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from . import load_model
from .atomic import atomic_write_text
from .scenes import TEST_SCENES
from .tracker import Tracker


@dataclass
class Preset:
    train_frames: int
    test_frames: int
    epochs: int
    ablation_epochs: int
    lstm_hidden: int
    lstm_epochs: int
    max_samples: int | None
    lstm_max_samples: int | None
    timing_sizes: tuple[int, ...]
    lr: float = 1e-4
    # Seeds of the model comparison and the ablation. Seed 0 runs at the budget above;
    # seeds 1.. at the `seed_*` budgets (None: the same as seed 0), stated in the report.
    seeds: int = 3
    seed_epochs: int | None = None
    seed_ablation_epochs: int | None = None
    seed_lstm_epochs: int | None = None
    seed_lstm_max_samples: int | None = None
    # The seed spread's evaluation: every `seed_eval_stride`-th of the first
    # `seed_eval_frames` frames of each test scene, for every seed's models.
    seed_eval_frames: int = 120
    seed_eval_stride: int = 4
    # Training frames the offset fit (models and baselines) scores, and the points of its
    # coarse grid (None: evaluate.OFFSET_GRID / SURFACE_OFFSET_GRID).
    offset_frames: int = 12
    offset_grid: int | None = None


PRESETS = {
    # The full study: the paper's 3900-frame training scene; about 80 minutes on an idle
    # 2-core machine. The LSTM (hidden 1000, ~5000x the proposed model's work per sample)
    # trains on 150k windows for 5 epochs (~6 min; for time: the earlier 20-epoch run took
    # 25 min and was still improving, teacher-forced validation loss 0.18 at epoch 5 and 0.08
    # at 20) and its rollout dominates evaluation.
    # Seeds 1 and 2 at a tenth of the epochs (MLPs 20, ablation 10; the LSTM 1 epoch on 20k
    # windows): about 15 minutes more on two cores.
    "full": Preset(3900, 600, 200, 100, 1000, 5, 1_500_000, 150_000, (1500, 10_000, 100_000),
                   seed_epochs=20, seed_ablation_epochs=10, seed_lstm_epochs=1,
                   seed_lstm_max_samples=20_000),
    # Same pipeline at reduced scale: under 15 minutes.
    "quick": Preset(400, 150, 20, 10, 64, 3, 200_000, 30_000, (1500, 10_000)),
    # For the test suite: seconds.
    "tiny": Preset(16, 6, 2, 1, 8, 1, 5_000, 2_000, (1500,), lr=1e-3, seed_eval_frames=6,
                   seed_eval_stride=2, offset_frames=3, offset_grid=9),
}

ARCHS = ("linear", "one_layer", "proposed", "deep", "lstm")
#: The study reproduces the paper with its Müller kernels (bit-identical to the solver the
#: study was first run on), not the default Wendland kernels that settle at rest.
STUDY_KERNEL = "muller"


#: The paper's Table 2, validation loss per excluded feature (as the issue transcribes it).
PAPER_TABLE2 = {"x": 1.0543e-5, "y": 1.7174e-5, "p": 5.9174e-5, "rho": 7e-4, "N": 1.2354e-5,
                "none": 1.2686e-5}


def _ablation_ranking(csv_path: Path) -> str:
    """Which excluded feature raises the validation loss most, here and in the paper."""
    import csv

    if not csv_path.exists():
        return ""
    with open(csv_path) as fh:
        rows = {r["excluded"]: float(r["val_loss"]) for r in csv.DictReader(fh)}
    if "none" not in rows:
        return ""
    ours = sorted((k for k in rows if k != "none"), key=rows.get, reverse=True)
    paper = sorted((k for k in PAPER_TABLE2 if k != "none"), key=PAPER_TABLE2.get, reverse=True)
    rel = ", ".join(f"{k} {rows[k] / rows['none']:.2f}x" for k in ours)
    return (f"Seed 0, validation loss relative to all features, largest first: {rel}. Order "
            f"of harm in seed 0: {' > '.join(ours)}; in the paper: {' > '.join(paper)}.")


def _done(path: Path) -> bool:
    return path.exists() and path.stat().st_size > 0


def reproduce(out, preset: str = "full", progress: bool = True, device: str = "auto") -> Path:
    """Run the study with a preset ("full", "quick", "tiny"); returns the report path."""
    from . import modelfile
    from .dataset import build_dataset, dataset_info
    from .evaluate import (
        ensure_run,
        evaluate_scene,
        model_predictor,
        scene_metrics,
        write_summary,
    )
    from .features import feature_study
    from .train import ablation, train

    if preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r}; choose from {', '.join(PRESETS)}")
    P = PRESETS[preset]
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    runs, models_dir = out / "runs", out / "models"
    models_dir.mkdir(exist_ok=True)
    log = {"preset": preset, "settings": asdict(P), "steps": {}}

    def step(name):
        log["steps"][name] = time.time()
        if progress:
            print(f"== {name}")

    step("simulate")
    train_run = ensure_run("train", runs, P.train_frames, progress, kernel=STUDY_KERNEL)
    test_runs = {s: ensure_run(s, runs, P.test_frames, progress, kernel=STUDY_KERNEL)
                 for s in TEST_SCENES}

    step("dataset")
    data = out / "data" / "train.h5"
    data.parent.mkdir(exist_ok=True)
    if not _done(data):
        build_dataset([train_run], data, split="blocks", seed=0, preset="paper",
                      block_frames=max(2, min(50, P.train_frames // 10)))
    info = dataset_info(data)

    step("features")
    feat_dir = out / "features"
    if not _done(feat_dir / "correlation.csv"):
        feature_study(data, feat_dir, max_rows=2_000_000)

    d = float(_attr(train_run, "d"))
    summaries: dict[str, dict] = {}  # seed 0, for the model table
    seed_summaries: dict[str, list[dict]] = {}  # every seed
    seed_models: dict[int, dict[str, Path]] = {}
    abl_dir = out / "ablation"

    def train_seed(seed: int) -> None:
        b = budget(P, seed)
        mdir = models_dir if seed == 0 else models_dir / f"seed{seed}"
        mdir.mkdir(exist_ok=True)
        seed_models[seed] = {}
        for arch in ARCHS:
            path = mdir / f"{arch}.safetensors"
            if not _done(path):
                lstm = arch == "lstm"
                train(arch, data, path, epochs=b["lstm_epochs"] if lstm else b["epochs"],
                      lr=P.lr, device=device, progress=progress, resume=True, seed=seed,
                      hidden_size=P.lstm_hidden,
                      max_samples=b["lstm_max_samples"] if lstm else P.max_samples)
            ensure_offset(path, [train_run], d, P.offset_frames, P.offset_grid)
            seed_models[seed][arch] = path
            _, meta = modelfile.load_model_file(path)
            row = {"seed": seed, "offset_c_d": meta["offset_c"] / d,
                   "training": meta.get("training", {}), "bytes": path.stat().st_size}
            if seed == 0:
                summaries[arch] = row
            seed_summaries.setdefault(arch, []).append(row)

    def ablate_seed(seed: int) -> None:
        adir = abl_dir if seed == 0 else abl_dir / f"seed{seed}"
        if not _done(adir / "ablation.md"):
            ablation(data, adir, epochs=budget(P, seed)["ablation_epochs"], lr=P.lr,
                     device=device, progress=progress, max_samples=P.max_samples, resume=True,
                     seed=seed)

    # Seed 0 first, through to a complete report; the other seeds after it, so that an
    # interrupted study still has its main result.
    step("train")
    train_seed(0)
    base_preds = ensure_baselines(models_dir / "baselines", [train_run], d, P.offset_frames,
                                  P.offset_grid)

    step("ablation")
    ablate_seed(0)

    step("evaluate")
    eval_dir = out / "evaluation"
    scenes_in_data = set(info.get("scenes", []))
    clash = scenes_in_data & set(TEST_SCENES)
    if clash:
        raise RuntimeError(f"test scenes {sorted(clash)} appear in the training dataset")
    if not _done(eval_dir / "summary.md"):
        preds = [model_predictor(a, seed_models[0][a]) for a in ARCHS] + base_preds
        rows = []
        for s, run in test_runs.items():
            rows.extend(evaluate_scene(run, preds, eval_dir / s, progress=progress).values())
        eval_dir.mkdir(exist_ok=True)
        write_summary(eval_dir, rows)
        atomic_write_text(eval_dir / "summary.json", json.dumps(rows, indent=1))

    step("timings")
    timing_path = out / "timings.json"
    if not _done(timing_path):
        t = timings(models_dir, P.timing_sizes)
        atomic_write_text(timing_path, json.dumps(t, indent=1))
    write_report(out, summaries, info, seed_summaries)

    step("seeds")
    for seed in range(1, P.seeds):
        train_seed(seed)
        ablate_seed(seed)
    seeds_path = eval_dir / "seeds.json"
    if not _done(seeds_path):
        seed_rows = []
        for seed, paths in seed_models.items():
            preds = [model_predictor(a, p) for a, p in paths.items()]
            if seed == 0:
                preds += base_preds  # deterministic: one row each, on the same frames
            for s, run in test_runs.items():
                if progress:
                    print(f"   seed {seed}: {s}")
                for r in scene_metrics(run, preds, P.seed_eval_frames, P.seed_eval_stride):
                    seed_rows.append({"seed": seed, **r})
        atomic_write_text(seeds_path, json.dumps(seed_rows, indent=1))

    step("surface")
    from .surface_study import surface_study

    if not _done(out / "surface" / "summary.json"):
        surface_study(out, P, progress, device)

    step("report")
    log["finished"] = time.time()
    # Keep earlier (interrupted or resumed) runs: the step that did the work is in one of them.
    log_path = out / "reproduce_log.json"
    runs_log = []
    if log_path.exists():
        try:
            prev = json.loads(log_path.read_text())
            runs_log = prev.get("runs", [prev] if "steps" in prev else [])
        except (json.JSONDecodeError, AttributeError):
            runs_log = []
    runs_log.append(log)
    atomic_write_text(log_path, json.dumps({"runs": runs_log}, indent=1, default=str))
    return write_report(out, summaries, info, seed_summaries)


def budget(P: Preset, seed: int) -> dict:
    """Training budget of a seed: seed 0 at the preset's, later seeds at its `seed_*` one."""
    later = seed > 0
    pick = lambda extra, base: extra if later and extra is not None else base  # noqa: E731
    return {"epochs": pick(P.seed_epochs, P.epochs),
            "ablation_epochs": pick(P.seed_ablation_epochs, P.ablation_epochs),
            "lstm_epochs": pick(P.seed_lstm_epochs, P.lstm_epochs),
            "lstm_max_samples": pick(P.seed_lstm_max_samples, P.lstm_max_samples)}


def ensure_offset(path: Path, train_runs, d: float, max_frames: int, grid: int | None = None) -> float:
    """Fit a model file's offset c on the training runs unless a fit is recorded beside it
    (`offsets.json` in its folder), then store it in the file; returns c (metres)."""
    from . import modelfile
    from .evaluate import OFFSET_XTOL_D, fit_offset, model_predictor

    rec_path = path.parent / "offsets.json"
    rec = json.loads(rec_path.read_text()) if rec_path.exists() else {}
    if path.stem not in rec:
        c = fit_offset(train_runs, model_predictor(path.stem, path).predict, d, max_frames, grid=grid)
        modelfile.set_offset(path, c)
        rec[path.stem] = {"offset_c_m": c, "offset_c_d": c / d, "xatol_d": OFFSET_XTOL_D,
                          "frames": max_frames}
        atomic_write_text(rec_path, json.dumps(rec, indent=1))
    return float(rec[path.stem]["offset_c_m"])


def ensure_baselines(bdir: Path, train_runs, d: float, max_frames: int, grid: int | None = None):
    """The `constant` and `exact` predictors, fitted once on the training runs and recorded
    in `bdir/baselines.json`; the constant is also written as a model file
    (`bdir/constant.safetensors`) for the viewer, `track` and the C ABI."""
    from .baselines import constant_model
    from .evaluate import constant_predictor, fit_baselines, ground_truth_predictor

    bdir.mkdir(parents=True, exist_ok=True)
    rec_path = bdir / "baselines.json"
    if not rec_path.exists():
        const, exact = fit_baselines(train_runs, d, max_frames, grid=grid)
        rec = {"constant": {"value_m": const.value, "offset_c_m": const.offset_c,
                            "value_d": const.value / d, "offset_c_d": const.offset_c / d},
               "exact": {"offset_c_m": exact.offset_c, "offset_c_d": exact.offset_c / d},
               "frames": max_frames}
        constant_model(const.value, const.offset_c).save(bdir / "constant.safetensors")
        atomic_write_text(rec_path, json.dumps(rec, indent=1))
    rec = json.loads(rec_path.read_text())
    return [constant_predictor(rec["constant"]["value_m"], rec["constant"]["offset_c_m"]),
            ground_truth_predictor(offset_c=rec["exact"]["offset_c_m"])]


def step_durations(log_path: Path) -> dict:
    """Seconds per step, the longest over the logged runs (a resumed run skips done steps)."""
    if not log_path.exists():
        return {}
    try:
        runs_log = json.loads(log_path.read_text()).get("runs", [])
    except (json.JSONDecodeError, AttributeError):
        return {}
    out: dict[str, float] = {}
    for run in runs_log:
        steps = list(run.get("steps", {}).items())
        ends = [t for _, t in steps[1:]] + [run.get("finished", steps[-1][1] if steps else 0)]
        for (name, t0), t1 in zip(steps, ends, strict=True):
            out[name] = max(out.get(name, 0.0), float(t1) - float(t0))
    return out


def _attr(run: Path, key: str):
    import h5py

    with h5py.File(run, "r") as f:
        return f.attrs[key]


def timings(models_dir: Path, sizes) -> dict:
    """Per-frame cost of each stage at each size (the dam break after 0.5 s, `bench.developed`),
    and model file sizes and load-to-first-prediction times."""
    from .bench import developed, timeit

    model = load_model(models_dir / "proposed.safetensors")
    rows = []
    for n in sizes:
        sim = developed(n)  # the dam break after 0.5 s, as in `isotrack bench`
        tr = Tracker(sim.params, model)
        # The tracker's own stage times, median over three frames of the same state.
        times = [tr.frame(sim).times for _ in range(3)]

        def ms(*keys, times=times):
            return 1e3 * float(np.median([sum(t[k] for k in keys) for t in times]))

        rows.append({
            "particles": len(sim),
            "grid_nodes": tr.shape[0] * tr.shape[1],
            "sim_frame_ms": 1e3 * timeit(lambda: sim.step_frame(), 2, min_sample=0),
            "index_ms": ms("index"),
            "zb_particles_ms": ms("phi"),
            "inference_ms": ms("features", "inference"),
            "zb_grid_ms": ms("truth_grid"),
            "reconstruct_ms": ms("reconstruct"),
            "contour_ms": ms("truth_contour"),
        })
    X = sim.features(model.features)
    loads = {}
    for arch in ("proposed", "lstm"):
        path = models_dir / f"{arch}.safetensors"
        if arch == "proposed":
            def load(path=path, X=X):
                load_model(path).predict(X[:1])
        else:
            def load(path=path):
                import torch

                from .models import model_from_file

                m, _ = model_from_file(path)
                with torch.inference_mode():
                    m(torch.zeros(1, 3, m.input_size if hasattr(m, "input_size") else 6))
        try:
            loads[arch] = {"bytes": path.stat().st_size, "load_ms": 1e3 * timeit(load, 5, min_sample=0)}
        except Exception as e:  # the LSTM forward signature may differ; record, don't hide
            loads[arch] = {"bytes": path.stat().st_size, "error": str(e)}
    return {"per_frame": rows, "model_load": loads}


def _table(rows: list[dict], cols: list[tuple[str, str]], fmt=".2f") -> str:
    head = "| " + " | ".join(c[1] for c in cols) + " |\n|" + "---|" * len(cols) + "\n"
    body = ""
    for r in rows:
        cells = []
        for key, _ in cols:
            v = r.get(key, "")
            cells.append(f"{v:{fmt}}" if isinstance(v, float) else str(v))
        body += "| " + " | ".join(cells) + " |\n"
    return head + body


def _spread(vals) -> tuple[float, float, float]:
    v = np.asarray(list(vals), dtype=float)
    return float(v.mean()), float(v.min()), float(v.max())


def _fmt_spread(vals, fmt=".3f") -> str:
    m, lo, hi = _spread(vals)
    return f"{m:{fmt}}" if len(list(vals)) < 2 else f"{m:{fmt}} [{lo:{fmt}}–{hi:{fmt}}]"


def separated(a, b) -> bool:
    """Whether two sets of per-seed values do not overlap (only then are they ranked)."""
    return max(a) < min(b) or max(b) < min(a)


def ranked(values: dict[str, list[float]], reverse=False) -> str:
    """`a > b ≈ c`: names ordered by mean, `≈` where neighbors' seed spreads overlap."""
    names = sorted(values, key=lambda k: np.mean(values[k]), reverse=reverse)
    outs = names[:1]
    for prev, cur in zip(names, names[1:], strict=False):
        outs += [(">" if reverse else "<") if separated(values[prev], values[cur]) else "≈", cur]
    return " ".join(outs)


def overall_rows(rows: list[dict]) -> list[dict]:
    """Mean over the test scenes of each model's and baseline's summary row."""
    keys = ["rmse_mean_d", "mean_dist_mean_d", "mean_dist_worst_d", "hausdorff_mean_d",
            "iou_mean", "flicker", "rmse_first_half_d", "rmse_second_half_d"]
    models = list(dict.fromkeys(r["model"] for r in rows))
    out = []
    for m in models:
        rs = [r for r in rows if r["model"] == m]
        o = {"model": m, "scenes": len(rs)}
        for k in keys:
            o[k] = float(np.max([r[k] for r in rs])) if k == "mean_dist_worst_d" else float(
                np.mean([r[k] for r in rs]))
        first = np.mean([r["rmse_first_half_d"] for r in rs])
        o["rmse_growth"] = float(np.mean([r["rmse_second_half_d"] for r in rs]) / first) if first else float("nan")
        out.append(o)
    return out


def overall_markdown(rows: list[dict]) -> str:
    return _table(overall_rows(rows), [
        ("model", "model"), ("rmse_mean_d", "RMSE of φ̂ (d)"),
        ("mean_dist_mean_d", "isoline distance mean (d)"),
        ("mean_dist_worst_d", "isoline distance worst (d)"),
        ("hausdorff_mean_d", "Hausdorff mean (d)"), ("iou_mean", "IoU mean"),
        ("flicker", "flicker"), ("rmse_growth", "RMSE 2nd/1st half")], ".4f")


def verdict(rows: list[dict]) -> str:
    """One plain sentence: does learning beat the constant baseline, and by how much."""
    from .baselines import CONSTANT, EXACT

    ov = {r["model"]: r for r in overall_rows(rows)}
    if CONSTANT not in ov:
        return ""
    trained = {m: r for m, r in ov.items() if m not in (CONSTANT, EXACT)}
    if not trained:
        return ""
    best = min(trained, key=lambda m: trained[m]["mean_dist_mean_d"])
    c, b = ov[CONSTANT]["mean_dist_mean_d"], trained[best]["mean_dist_mean_d"]
    beats = [m for m, r in trained.items() if r["mean_dist_mean_d"] < c]
    if beats:
        head = (f"Learning beats the constant: the best trained model ({best}) draws isolines "
                f"{b:.3f} d from the truth on average against the constant's {c:.3f} d "
                f"({c / b:.1f}x closer); {len(beats)} of {len(trained)} trained models beat it")
    else:
        head = (f"Learning does not beat the constant: the constant's isolines are {c:.3f} d "
                f"from the truth on average, the best trained model's ({best}) {b:.3f} d "
                f"({b / c:.1f}x farther) — through this pipeline the surface comes from the "
                "positions, not from the model")
    if EXACT in ov:
        head += f"; the exact target gives {ov[EXACT]['mean_dist_mean_d']:.3f} d"
    return head + "."


def seed_markdown(seed_rows: list[dict], P: dict | None = None) -> tuple[str, dict]:
    """Per model: the spread over seeds of the scene-mean isoline distance, IoU and RMSE on
    the seed-evaluation frames; returns (markdown, {model: [per-seed distance]})."""
    per: dict[str, dict[str, dict[int, list[float]]]] = {}
    for r in seed_rows:
        m = per.setdefault(r["model"], {"dist": {}, "iou": {}, "rmse": {}})
        m["dist"].setdefault(r["seed"], []).append(r["mean_dist_mean_d"])
        m["iou"].setdefault(r["seed"], []).append(r["iou_mean"])
        m["rmse"].setdefault(r["seed"], []).append(r["rmse_mean_d"])
    dists, lines = {}, []
    for model, m in per.items():
        dv = [float(np.mean(v)) for v in m["dist"].values()]
        dists[model] = dv
        lines.append({"model": model, "seeds": len(dv), "dist": _fmt_spread(dv),
                      "iou": _fmt_spread([float(np.mean(v)) for v in m["iou"].values()], ".4f"),
                      "rmse": _fmt_spread([float(np.mean(v)) for v in m["rmse"].values()], ".4f")})
    md = _table(lines, [("model", "model"), ("seeds", "seeds"),
                        ("dist", "isoline distance (d), mean [min–max]"),
                        ("iou", "IoU"), ("rmse", "RMSE of φ̂ (d)")])
    return md, dists


def ablation_spread(abl_dir: Path) -> tuple[str, dict]:
    """Validation loss per excluded feature over the ablation seeds (seed 0 in `abl_dir`,
    seed k in `abl_dir/seed{k}`), relative to all features of the same seed."""
    import csv

    paths = [abl_dir / "ablation.csv"] + sorted(abl_dir.glob("seed*/ablation.csv"))
    rel: dict[str, list[float]] = {}
    loss: dict[str, list[float]] = {}
    for pth in paths:
        if not pth.exists():
            continue
        with open(pth) as fh:
            rows = {r["excluded"]: float(r["val_loss"]) for r in csv.DictReader(fh)}
        for k, v in rows.items():
            loss.setdefault(k, []).append(v)
            if k != "none" and "none" in rows:
                rel.setdefault(k, []).append(v / rows["none"])
    table = _table([{"excluded": k, "seeds": len(v), "loss": _fmt_spread(v, ".4f"),
                     "rel": _fmt_spread(rel[k], ".3f") if k in rel else "1"}
                    for k, v in loss.items()],
                   [("excluded", "excluded"), ("seeds", "seeds"),
                    ("loss", "val loss (std.), mean [min–max]"),
                    ("rel", "relative to all features")])
    return table, rel


def write_report(out: Path, summaries: dict, info: dict, seed_summaries: dict | None = None) -> Path:
    """index.md and index.html with every figure and table beside the claim it tests."""
    ev = out / "evaluation"
    rows = json.loads((ev / "summary.json").read_text()) if (ev / "summary.json").exists() else []
    seed_rows = json.loads((ev / "seeds.json").read_text()) if (ev / "seeds.json").exists() else []
    t = json.loads((out / "timings.json").read_text())
    log_path = out / "reproduce_log.json"
    settings = {}
    if log_path.exists():
        runs_log = json.loads(log_path.read_text()).get("runs", [])
        settings = runs_log[-1].get("settings", {}) if runs_log else {}
    by = {(r["scene"], r["model"]): r for r in rows}
    prop = [r for r in rows if r["model"] == "proposed"]
    md = ["# isotrack reproduction report", "",
          f"Preset and settings: see `reproduce_log.json`. Dataset: {info.get('samples')} samples "
          f"from scenes {info.get('scenes')} (train {info.get('n_train')}, validation "
          f"{info.get('n_val')}).", ""]
    durations = step_durations(log_path)
    if durations:
        md += ["Wall time of each step (s; of the run that did the work, when resumed): "
               + ", ".join(f"{k} {v:.0f}" for k, v in durations.items())
               + f"; total {sum(durations.values()):.0f}.", ""]
    md += ["## Feature correlation (paper Fig. 3)", "",
           "Claim: density and neighbor count correlate strongly with the level set; x least.",
           "", "![correlation](features/correlation.png)", ""]
    if (out / "features" / "correlation.csv").exists():
        md += ["```", (out / "features" / "correlation.csv").read_text().strip(), "```", ""]

    def tr(v, key, default=float("nan")):
        t = v["training"]
        return t.get(key, default) if isinstance(t, dict) else default

    md += ["## Models (paper §4)", "",
           _table([{"model": k, "bytes": v["bytes"], "offset_c_d": v["offset_c_d"],
                    "samples": tr(v, "n_train", ""), "train_loss": tr(v, "train_loss"),
                    "val_loss": tr(v, "val_loss"),
                    "val_rmse_mm": 1e3 * tr(v, "val_rmse_m"),
                    "epochs": tr(v, "epochs_run", ""), "best": tr(v, "best_epoch", ""),
                    "wall_s": tr(v, "duration_s"),
                    "kind": "teacher-forced" if k == "lstm" else "per particle"}
                   for k, v in summaries.items()],
                  [("model", "model"), ("bytes", "file bytes"), ("samples", "training rows"),
                   ("kind", "losses"),
                   ("train_loss", "train loss (std.)"), ("val_loss", "val loss (std.)"),
                   ("val_rmse_mm", "val RMSE (mm)"), ("epochs", "epochs run"),
                   ("best", "best epoch"), ("wall_s", "wall time (s)"),
                   ("offset_c_d", "offset c (d)")], ".4g"),
           "Seed 0. The LSTM's losses are teacher-forced (the true previous φ in its input "
           "window); the MLPs' are not comparable to them one to one. Offsets c are fitted by "
           "a coarse grid and a bounded scalar minimisation to 0.001 d.", "",
           "Claim: the proposed model file is under 30 kB.", ""]
    if seed_summaries and any(len(v) > 1 for v in seed_summaries.values()):
        md += ["Validation loss over seeds (mean [min–max]"
               + (f"; seeds ≥ 1 at {settings.get('seed_epochs')} epochs, LSTM "
                  f"{settings.get('seed_lstm_epochs')} epochs on "
                  f"{settings.get('seed_lstm_max_samples')} windows"
                  if settings.get("seed_epochs") else "") + "):", "",
               _table([{"model": k, "seeds": len(v),
                        "val": _fmt_spread([tr(r, "val_loss") for r in v], ".4f"),
                        "c": _fmt_spread([r["offset_c_d"] for r in v], ".3f")}
                       for k, v in seed_summaries.items()],
                      [("model", "model"), ("seeds", "seeds"),
                       ("val", "val loss (std.; LSTM teacher-forced)"),
                       ("c", "offset c (d)")]), ""]
    for a in summaries:
        if (out / "models" / f"{a}.loss.png").exists():
            md += [f"![{a} loss](models/{a}.loss.png)", ""]
    bl = out / "models" / "baselines" / "baselines.json"
    if bl.exists():
        b = json.loads(bl.read_text())
        md += ["## Baselines", "",
               f"- `constant`: every particle gets {b['constant']['value_d']:+.3f} d (the mean "
               f"target of the fitting frames) with offset c = {b['constant']['offset_c_d']:+.3f} d "
               "(fitted as the models' c; only value + c matters to the reconstruction, so this "
               "is the best constant). Model file: `models/baselines/constant.safetensors`.",
               f"- `exact`: the true per-particle target φ_i (a perfect model), offset c = "
               f"{b['exact']['offset_c_d']:+.3f} d.", ""]
    md += ["## Feature ablation (paper Table 2, Fig. 5)", "",
           "Claim: removing density raises the loss most; removing x changes it least.", ""]
    if (out / "ablation" / "ablation.md").exists():
        table, rel = ablation_spread(out / "ablation")
        md += [(out / "ablation" / "ablation.md").read_text(), "",
               "The paper's Table 2 (validation loss; OCR uncertain for some exponents, units "
               "unstated): " + ", ".join(f"{k} {v:.4g}" for k, v in PAPER_TABLE2.items())
               + ". " + _ablation_ranking(out / "ablation" / "ablation.csv"), "",
               "Over the seeds"
               + (f" (seeds ≥ 1 at {settings.get('seed_ablation_epochs')} epochs)"
                  if settings.get("seed_ablation_epochs") else "") + ":", "", table, "",
               "Order of harm over the seeds (`>` only where the spreads separate): "
               + ranked(rel, reverse=True) + ".", "",
               "![ablation](ablation/ablation_curves.png)", ""]
    md += ["## Evaluation on the five test scenes (paper §5, Fig. 7–18)", "",
           "Claims: the proposed model tracks the surface in every scene with no accumulating "
           "error; linear regression and the LSTM diverge; the one-layer model is noisier.", ""]
    if rows:
        md += ["Mean over the test scenes (seed 0; baselines `constant` and `exact` beside the "
               "models):", "", overall_markdown(rows), "", verdict(rows), ""]
    if (ev / "summary.md").exists():
        md += ["Per scene:", "", (ev / "summary.md").read_text(), ""]
    dists = {}
    if seed_rows:
        smd, dists = seed_markdown(seed_rows)
        md += ["### Spread over seeds", "",
               f"Every k-th (k = {settings.get('seed_eval_stride', '?')}) of the first "
               f"{settings.get('seed_eval_frames', '?')} frames of each test scene, mean over "
               "the scenes, for each seed's models (baselines are deterministic: one row).", "",
               smd, "", "Ranking by isoline distance (`<` only where the seed spreads "
               "separate): " + ranked(dists) + ".", ""]
    for s in TEST_SCENES:
        md += [f"### {s}", "", f"![{s} rmse](evaluation/{s}/{s}_rmse.png)", ""]
        over = sorted((ev / s).glob(f"{s}_proposed_*.png"))
        if over:
            md += [f"![{s} overlay]({over[-1].relative_to(out)})", ""]
    md += ["## Timings per frame (ms)", "",
           "Claim: inferring φ̂ removes the per-particle level-set pass and scales better.", "",
           _table(t["per_frame"], [("particles", "particles"), ("grid_nodes", "grid nodes"),
                                   ("sim_frame_ms", "simulation"),
                                   ("index_ms", "neighbor index (shared)"),
                                   ("zb_particles_ms", "ZB φ at particles"),
                                   ("inference_ms", "model inference"),
                                   ("zb_grid_ms", "ZB on grid"),
                                   ("reconstruct_ms", "learned reconstruction"),
                                   ("contour_ms", "marching squares")]),
           "", "Model load (file to first prediction):", "",
           _table([{"model": k, **v} for k, v in t["model_load"].items()],
                  [("model", "model"), ("bytes", "bytes"), ("load_ms", "load ms")]), ""]
    md += _surface_section(out)
    md += [DISCUSSION, "", _discussion(by, prop, summaries, t, rows, dists), ""]
    text = "\n".join(md)
    atomic_write_text(out / "index.md", text)
    atomic_write_text(out / "index.html", markdown_to_html(text))
    return out / "index.md"


SURFACE_HEADING = "## The learned surface (the default pipeline of the viewer, `track` and the C ABI; design.md §12)"
DISCUSSION = "## Discussion"


def _surface_section(out: Path) -> list[str]:
    """The report's lines of the learned-surface study (none before the study ran)."""
    surface = out / "surface" / "summary.md"
    if not surface.exists():
        return []
    body = surface.read_text().split("\n", 1)[1]  # its own title becomes a section
    return [SURFACE_HEADING, "",
            "Claim (issue 17): from invariant neighbourhood features a network predicts each "
            "particle's distance to the surface, and the union of discs it implies (the outermost cut at "
            "their tangents, neighbouring shallow ones bridged) draws the "
            "surface — closer than the best constant, at any spacing.", body.strip(), ""]


def refresh_surface_section(out: Path) -> Path:
    """Rewrite the learned-surface section of an existing report (`index.md`, `index.html`)
    from `surface/summary.md`, the rest of the report unchanged: for a study step rescored on
    its own (`scripts/rescore_other_solvers.py`)."""
    path = Path(out) / "index.md"
    text = path.read_text()
    start, end = text.find(SURFACE_HEADING), text.find("\n" + DISCUSSION + "\n")
    if start < 0 or end < start:
        raise ValueError(f"{path} has no learned-surface section followed by {DISCUSSION!r}")
    text = text[:start] + "\n".join(_surface_section(Path(out))) + text[end:]
    atomic_write_text(path, text)
    atomic_write_text(Path(out) / "index.html", markdown_to_html(text))
    return path


def _discussion(by, prop, summaries, t, rows=(), dists=None) -> str:
    from .baselines import CONSTANT

    lines = []
    v = verdict(list(rows))
    if v:
        lines.append(f"- {v}")
    const = [r for r in by.values() if r["model"] == CONSTANT]
    if prop:
        worst = max(prop, key=lambda r: r["mean_dist_mean_d"])
        lines.append(f"- Proposed model: mean isoline distance {np.mean([r['mean_dist_mean_d'] for r in prop]):.3f} d "
                     f"over the five scenes (worst scene {worst['scene']}, {worst['mean_dist_mean_d']:.3f} d), "
                     f"mean IoU {np.mean([r['iou_mean'] for r in prop]):.4f}"
                     + (f"; the constant: {np.mean([r['mean_dist_mean_d'] for r in const]):.3f} d, "
                        f"IoU {np.mean([r['iou_mean'] for r in const]):.4f}" if const else "")
                     + ".")
        grow = [r for r in prop if r["rmse_second_half_d"] > 1.5 * r["rmse_first_half_d"]]
        lines.append("- Error accumulation (proposed): " + (
            "the RMSE of the second half of the frames exceeds 1.5x the first half in "
            + ", ".join(r["scene"] for r in grow) if grow else
            "none — the second-half RMSE stays within 1.5x of the first half in every scene")
            + ".")
    lstm = [r for r in by.values() if r["model"] == "lstm"]
    if lstm:
        g = np.mean([r["rmse_second_half_d"] / max(r["rmse_first_half_d"], 1e-12) for r in lstm])
        lines.append(f"- LSTM: second-half / first-half RMSE ratio {g:.2f} on average "
                     f"({'grows, as the paper reports' if g > 1.2 else 'does not grow here, unlike the paper'}).")
    for other in ("linear", "one_layer", "deep"):
        rs = [r for r in by.values() if r["model"] == other]
        if rs and prop:
            a = np.mean([r["mean_dist_mean_d"] for r in rs])
            b = np.mean([r["mean_dist_mean_d"] for r in prop])
            if dists and other in dists and "proposed" in dists and len(dists[other]) > 1:
                verdict_s = (("the proposed model is better" if b < a else "the proposed model is worse")
                             if separated(dists[other], dists["proposed"])
                             else "not ranked: the seed spreads overlap")
            else:
                verdict_s = "the proposed model is " + ("better" if a > b else "not better") + " (one seed)"
            lines.append(f"- {other}: mean isoline distance {a:.3f} d — {verdict_s}.")
    if "proposed" in summaries:
        b = summaries["proposed"]["bytes"]
        lines.append(f"- Model size: {b} bytes ({'under' if b < 30_000 else 'over'} the paper's 30 kB).")
    pf = t.get("per_frame", [])
    if pf:
        r = pf[-1]
        lines.append(f"- At {r['particles']} particles, ZB at particles costs {r['zb_particles_ms']:.2f} ms "
                     f"and model inference {r['inference_ms']:.2f} ms; the learned reconstruction "
                     f"({r['reconstruct_ms']:.2f} ms) costs about what ZB on the grid does "
                     f"({r['zb_grid_ms']:.2f} ms) — as docs/design.md §6 predicts, the saving is the "
                     "per-particle pass, not the grid pass.")
    return "\n".join(lines)


def markdown_to_html(text: str) -> str:
    """A small converter for the report's own Markdown (headings, tables, images, lists,
    code blocks, paragraphs)."""
    out, in_table, in_code = [], False, False
    for line in text.splitlines():
        if line.startswith("```"):
            out.append("</pre>" if in_code else "<pre>")
            in_code = not in_code
            continue
        if in_code:
            out.append(html.escape(line))
            continue
        if line.startswith("|"):
            cells = [c.strip() for c in line.strip().strip("|").split("|")]
            if all(re.fullmatch(r"-+", c) for c in cells):
                continue
            if not in_table:
                out.append("<table>")
                in_table = True
                out.append("<tr>" + "".join(f"<th>{html.escape(c)}</th>" for c in cells) + "</tr>")
            else:
                out.append("<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in cells) + "</tr>")
            continue
        if in_table:
            out.append("</table>")
            in_table = False
        m = re.fullmatch(r"!\[(.*)\]\((.*)\)", line.strip())
        if m:
            out.append(f'<p><img alt="{html.escape(m[1])}" src="{html.escape(m[2])}" '
                       'style="max-width:100%"></p>')
        elif line.startswith("#"):
            level = len(line) - len(line.lstrip("#"))
            out.append(f"<h{level}>{html.escape(line[level:].strip())}</h{level}>")
        elif line.startswith("- "):
            out.append(f"<li>{html.escape(line[2:])}</li>")
        elif line.strip():
            out.append(f"<p>{html.escape(line)}</p>")
    if in_table:
        out.append("</table>")
    return ("<!doctype html><html><head><meta charset='utf-8'><title>isotrack report</title>"
            "<style>body{font-family:sans-serif;max-width:1100px;margin:auto}table{border-collapse:"
            "collapse}td,th{border:1px solid #ccc;padding:2px 6px}</style></head><body>\n"
            + "\n".join(out) + "\n</body></html>\n")
