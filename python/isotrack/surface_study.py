"""The learned-surface study (design.md §12): the new pipeline — invariant features →
``s_i / d`` → the splat → isolines — trained on the training scenes at one spacing and scored
on every test scene at five spacings (0.5x to 1.5x the training one), beside its baselines through the same pipeline:

* ``constant``: the best constant ``s`` (mean target, offset fitted as the model's);
* ``exact``: the true ``s_i / d`` (what a perfect model would give);
* the model over seeds (mean and min–max).

It runs the default physics (Wendland kernels), not the paper study's Müller solver. The
models train on frames of WCSPH (the default physics) and position-based fluids, and are
scored on WCSPH runs at five spacings and on runs of both large-step solvers (PBF and FLIP,
the viewer's) at three. Writes ``<out>/surface/``: ``summary.json``, ``summary.md`` and the model
files.
"""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np

from .atomic import atomic_write_text
from .baselines import CONSTANT, EXACT
from .scenes import TEST_SCENES, TRAIN_SCENES, scene_text
from .tracker import SolverMismatchWarning

#: The spacings every test scene is scored at (m): 0.5x, 0.7x, 1x, 1.4x and 1.5x the training
#: spacing (the issue's "0.5x–1.5x": its ends, and three inside).
SPACINGS = (0.01, 0.014, 0.02, 0.028, 0.03)
MODEL = "surface"
#: The prefix of the rows drawn with the splat's plain discs (method "discs") instead of its
#: oriented and bridged ones: the same predictions, what those buy (design.md §12).
DISCS = "discs:"
#: The solvers whose runs of the training scenes the models train on (design.md §12, session
#: 21: PBF rows beside the WCSPH ones brought every PBF test run 4–12 % closer, WCSPH's within
#: 0.001 d).
TRAIN_SOLVERS = ("wcsph", "pbf")
#: The large-step solvers scored beside WCSPH (FLIP: the viewer's since session 24), and their
#: spacings: 0.7x, 1x and 1.4x the training one.
OTHER_SOLVERS, OTHER_SPACINGS = ("pbf", "flip"), (0.014, 0.02, 0.028)
#: The surface model trains at lr 1e-3 with the surface preset's schedule and loss
#: (`train.PRESET_TRAINING`) for a third of the preset's MLP epochs: on the full study's data
#: 40 such epochs (0.119 d) beat 200 at the paper's constant 1e-4 (0.122 d).
LR = 1e-3


def train_frames(scene: str, P) -> int:
    """Frames simulated of a training scene: the preset's for the paper's `train`, at most the
    scene's own for the others."""
    import tomllib

    if scene == "train":
        return P.train_frames
    return min(P.train_frames, int(tomllib.loads(scene_text(scene))["frames"]))


def epochs_of(P) -> int:
    """Epochs of every seed's surface model at the budget of preset ``P``."""
    return max(1, P.epochs // 3)


def _r2(model_path: Path, data: Path) -> float:
    """R² of the model's ``s_i / d`` on the dataset's validation rows."""
    from . import load_model
    from .dataset import load_split

    m = load_model(model_path)
    _, _, Xv, yv = load_split(data, m.features)
    if len(yv) == 0:
        return float("nan")
    pred = m.predict(Xv).astype(np.float64)
    y = yv.astype(np.float64)
    return float(1.0 - np.sum((pred - y) ** 2) / np.sum((y - y.mean()) ** 2))


def surface_study(out: Path, P, progress: bool = True, device: str = "auto") -> dict:
    """Run the study at the budget of a reproduce preset ``P``; returns the summary."""
    from .dataset import build_dataset
    from .evaluate import (
        drawn_with,
        ensure_run,
        fit_baselines,
        fit_offset,
        model_predictor,
        scene_metrics,
    )
    from .modelfile import set_offset
    from .train import train

    sdir = Path(out) / "surface"
    runs = sdir / "runs"
    sdir.mkdir(parents=True, exist_ok=True)
    train_runs = [ensure_run(s, training_dir(runs, solver), train_frames(s, P), progress, kernel="wendland",
                             solver=solver) for solver in TRAIN_SOLVERS for s in TRAIN_SCENES]
    data = sdir / "data" / "train.h5"
    data.parent.mkdir(exist_ok=True)
    if not (data.exists() and data.stat().st_size):
        build_dataset(train_runs, data, split="blocks", seed=0, preset="surface",
                      block_frames=max(2, min(50, P.train_frames // 10)))
    from .simulate import open_run

    with open_run(train_runs[0]) as f:
        d = float(f.attrs["d"])
    models = {}
    for seed in range(P.seeds):
        path = sdir / "models" / (f"{MODEL}.safetensors" if seed == 0 else f"seed{seed}/{MODEL}.safetensors")
        path.parent.mkdir(parents=True, exist_ok=True)
        if not (path.exists() and path.stat().st_size):
            # Every seed at the same budget (the spread is then the seeds', not the budgets'):
            # the whole cosine schedule (no early stop: the validation blocks hold a few hard
            # frames, the training scenes' starts, whose loss swings from epoch to epoch) and the
            # preset's rows per solver.
            epochs = epochs_of(P)
            cap = None if P.max_samples is None else P.max_samples * len(TRAIN_SOLVERS)
            train("proposed", data, path, epochs=epochs, lr=LR, device=device, progress=progress,
                  resume=True, seed=seed, patience=epochs, max_samples=cap)
        # The offset belongs to the pipeline as much as to the model (the tracker's depth cap
        # moved it), so it is fitted on every run, a trained model's included.
        pred = model_predictor(MODEL, path)
        set_offset(path, fit_offset(train_runs, pred.predict, d, P.offset_frames, target=pred.target,
                                    grid=P.offset_grid))
        models[seed] = path
    const, exact = fit_baselines(train_runs, d, P.offset_frames, target="surface_distance", grid=P.offset_grid)

    seed_preds = [model_predictor(f"{MODEL}#{s}", p) for s, p in models.items()]

    # The plain-disc rows: the same predictions (computed once per scene, `scene_metrics`)
    # with the offsets fitted for plain discs.
    def plain(p):
        c = fit_offset(train_runs, p.predict, d, P.offset_frames, target=p.target, grid=P.offset_grid,
                       method="discs")
        return drawn_with(p, "discs", DISCS + p.name, c)
    plains = [plain(p) for p in [exact] + seed_preds]
    rows = []
    for spacing in SPACINGS:
        for scene in TEST_SCENES:
            run = ensure_run(scene, runs / f"d{spacing:g}", P.test_frames, progress, kernel="wendland",
                             spacing=spacing)
            preds = [const, exact] + seed_preds + plains
            for r in scene_metrics(run, preds, P.seed_eval_frames, P.seed_eval_stride):
                rows.append({"spacing": spacing, **r})
            if progress:
                print(f"   surface: {scene} at d = {spacing:g} m")
    other_rows = other_solver_rows(runs, [const, exact] + seed_preds, P, progress)
    summary = {
        "spacings": list(SPACINGS), "rows": rows, "other_solver_rows": other_rows,
        "r2_validation": [_r2(p, data) for p in models.values()],
        "baselines": {CONSTANT: {"value_d": const.value, "offset_c_d": const.offset_c},
                      EXACT: {"offset_c_d": exact.offset_c}},
        "offset_c_d": [_offset(p) for p in models.values()],
        "offset_c_d_plain_discs": {p.name: p.offset_c for p in plains},
        "frames": {"train": P.train_frames, "test": P.test_frames, "scored_every": P.seed_eval_stride,
                   "scored_of_first": P.seed_eval_frames},
        "training": _training(models[0]),
    }
    atomic_write_text(sdir / "summary.json", json.dumps(summary, indent=1))
    atomic_write_text(sdir / "summary.md", summary_markdown(summary))
    return summary


def training_dir(runs: Path, solver: str) -> Path:
    """Where the training scenes' runs of `solver` are: WCSPH's in `runs` itself (as before
    the models trained on PBF frames too), another solver's in `runs/<solver>_train`."""
    return runs if solver == "wcsph" else runs / f"{solver}_train"


def other_solver_rows(runs: Path, preds, P, progress: bool = True,
                      solvers: tuple[str, ...] = OTHER_SOLVERS) -> list[dict]:
    """`preds` scored on each large-step solver's runs of every test scene at `OTHER_SPACINGS`
    (simulated into `runs/<solver>/d<spacing>` when missing), as the WCSPH runs are scored."""
    from .evaluate import ensure_run, scene_metrics

    rows = []
    for solver in solvers:
        for spacing in OTHER_SPACINGS:
            for scene in TEST_SCENES:
                run = ensure_run(scene, runs / solver / f"d{spacing:g}", P.test_frames, progress,
                                 kernel="wendland", spacing=spacing, solver=solver)
                # A model not trained on this solver's frames is scored here on purpose.
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore", SolverMismatchWarning)
                    for r in scene_metrics(run, preds, P.seed_eval_frames, P.seed_eval_stride):
                        rows.append({"spacing": spacing, "solver": solver, **r})
                if progress:
                    print(f"   surface: {scene} on {solver} frames at d = {spacing:g} m")
    return rows


def _training(path: Path) -> dict:
    """What the summary states of how the model was trained: from its own file."""
    from . import load_model

    m = load_model(path)
    t = json.loads(m.metadata.get("training", "{}"))
    return {"features": list(m.features),
            **{k: t.get(k) for k in ("epochs", "lr", "schedule", "surface_weighted", "dataset_scenes",
                                 "dataset_solvers")}}


def _offset(path: Path) -> float:
    from . import load_model

    return float(load_model(path).offset_c)


def _spread(values) -> str:
    v = np.asarray(values, dtype=float)
    if len(v) == 1:
        return f"{v[0]:.3f}"
    return f"{v.mean():.3f} [{v.min():.3f}–{v.max():.3f}]"


def summary_markdown(s: dict) -> str:
    """The study's tables: per spacing, each scene's mean isoline distance (d) and IoU."""
    rows = s["rows"]
    seeds = sorted({r["model"] for r in rows if r["model"].startswith(MODEL)})
    t = s.get("training", {})
    feats = t.get("features", [])
    L = ["# The learned surface (invariant features → s_i / d → splat)", "",
         f"Model `{MODEL}` (the proposed arch, {len(feats)}-64-32-1, on the invariant features "
         f"{', '.join(feats)}; {t.get('epochs')} epochs, lr {t.get('lr')} {t.get('schedule')}, "
         f"{'surface-weighted' if t.get('surface_weighted') else 'plain'} loss) trained on "
         f"{', '.join(f'`{x}`' for x in dict.fromkeys(t.get('dataset_scenes') or ['train']))} at d = 0.02 m "
         f"({trained_on(t)} frames), {len(seeds)} seeds (mean [min–max]); scored on every "
         f"{s['frames']['scored_every']}th of the first {s['frames']['scored_of_first']} frames of each test "
         "scene, beside the best constant and the exact target through the same splat.",
         "", f"Validation R² of s_i / d: {_spread(s['r2_validation'])}.", ""]
    # The plain-disc columns when the study drew them (summaries before session 17 did not).
    discs = any(r["model"].startswith(DISCS) for r in rows)
    if discs:
        L += ["The last two columns draw the same values with the splat's plain discs (method "
              "`discs`) instead of its oriented and bridged ones, each with its offset fitted for plain "
              "discs on the training frames (design.md §12).", ""]
    cols = [MODEL, CONSTANT, EXACT] + ([f"{MODEL}, plain discs", f"{EXACT}, plain discs"] if discs else [])
    for metric, label in (("mean_dist_mean_d", "mean isoline distance (d)"), ("iou_mean", "IoU")):
        L += [f"## {label}", "", "| d (m) | scene | " + " | ".join(cols) + " |",
              "|---|---|" + "---|" * len(cols)]
        for sp in s["spacings"]:
            scenes = sorted({r["scene"] for r in rows if r["spacing"] == sp})
            for scene in scenes + ["**mean**"]:
                here = [r for r in rows if r["spacing"] == sp and (scene == "**mean**" or r["scene"] == scene)]

                def mean(pick, here=here, metric=metric) -> float:
                    return float(np.mean([r[metric] for r in here if pick(r["model"])]))
                if scene == "**mean**":
                    cells = [f"{mean(lambda m: m.startswith(MODEL)):.3f}"]
                else:
                    cells = [_spread([r[metric] for r in here if r["model"].startswith(MODEL)])]
                cells += [f"{mean(lambda m: m == CONSTANT):.3f}", f"{mean(lambda m: m == EXACT):.3f}"]
                if discs:
                    disc_rows = [r[metric] for r in here if r["model"].startswith(DISCS + MODEL)]
                    cells += [f"{np.mean(disc_rows):.3f}" if scene == "**mean**" else _spread(disc_rows),
                              f"{mean(lambda m: m == DISCS + EXACT):.3f}"]
                L.append(f"| {sp:g} | {scene} | " + " | ".join(cells) + " |")
        L.append("")
    every = s.get("other_solver_rows") or []
    for solver_key in dict.fromkeys(r["solver"] for r in every):
        other = [r for r in every if r["solver"] == solver_key]
        solver = solver_key.upper()
        sps = sorted({r["spacing"] for r in other})
        here_seeds = sorted({r["model"] for r in other if r["model"].startswith(MODEL)})
        which = ("The same models" if len(here_seeds) >= len(seeds) else
                 f"Of the same models {', '.join(f'`{m}`' for m in here_seeds)} alone (the seeds whose files are "
                 "committed, scored by `scripts/rescore_other_solvers.py`)")
        L += [f"## On {solver} frames (a large-step solver), d = {', '.join(f'{sp:g}' for sp in sps)} m", "",
              f"{which}, trained on {trained_on(t)} frames, and the baselines on {solver} runs of the "
              "test scenes, beside their WCSPH scores at the same spacing.", "",
              "| d (m) | scene | isoline distance (d): model | WCSPH | constant | exact | IoU: model | WCSPH |",
              "|---|---|---|---|---|---|---|---|"]

        def mod(rs, m):
            return [r[m] for r in rs if r["model"].startswith(MODEL)]

        for sp in sps:
            for scene in sorted({r["scene"] for r in other if r["spacing"] == sp}) + ["**mean**"]:
                def pick(rs, sp=sp, scene=scene):
                    return [r for r in rs if r["spacing"] == sp and scene in ("**mean**", r["scene"])]
                here, wc = pick(other), pick(rows)
                fmt = ((lambda v: f"{np.mean(v):.3f}") if scene == "**mean**" else _spread)
                cells = [fmt(mod(here, "mean_dist_mean_d")), fmt(mod(wc, "mean_dist_mean_d"))]
                cells += [f"{np.mean([r['mean_dist_mean_d'] for r in here if r['model'] == b]):.3f}"
                          for b in (CONSTANT, EXACT)]
                cells += [fmt(mod(here, "iou_mean")), fmt(mod(wc, "iou_mean"))]
                L.append(f"| {sp:g} | {scene} | " + " | ".join(cells) + " |")
        L.append("")
    return "\n".join(L) + "\n"


def trained_on(t: dict) -> str:
    """The solvers of a model's training frames, from its training summary (models from
    before solvers were recorded: WCSPH)."""
    return " and ".join(x.upper() for x in dict.fromkeys(t.get("dataset_solvers") or ["wcsph"]))
