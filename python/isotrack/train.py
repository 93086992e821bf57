"""Training of the level-set models (Kim et al. 2024, §3.5 and §4), with PyTorch.

:func:`train` fits one arch on a dataset made by :func:`isotrack.dataset.build_dataset` and
writes, for an output path ``<dir>/<stem>.safetensors``:

* ``<stem>.safetensors`` - the model file (:mod:`isotrack.modelfile`), ``offset_c = 0.0``
  (it is fitted later, on training data, by the caller);
* ``<stem>.loss.csv`` - ``epoch, train_loss, val_loss, train_mse_m2, val_mse_m2``;
* ``<stem>.loss.png`` - the loss curves;
* ``<stem>.ckpt`` - a checkpoint written atomically after every epoch (weights, Adam
  state, epoch, history, early-stopping state, RNG states): ``resume=True`` continues a
  run exactly where it stopped, bit for bit on the CPU.

Training runs the stages of :mod:`isotrack.training` in order: data preparation
(:mod:`~isotrack.training.data`: means and standard deviations from the training split,
stored in the model file), then either the closed-form least squares of ``linear``
(:mod:`~isotrack.training.linear`, like the paper's LazyPredict linear regression) or the
PyTorch loop (:mod:`~isotrack.training.loop`: Adam, MSE on the standardised target, early
stopping on the validation loss with ``patience`` epochs, best weights restored, a
checkpoint per epoch, :mod:`~isotrack.training.checkpoint`); then the model file and the
loss files. The offset fit that follows is :func:`isotrack.evaluate.fit_offset`.

Loss units. ``train_loss`` / ``val_loss`` are the MSE of the *standardised* target
(dimensionless, what the optimiser sees); ``*_mse_m2`` are the same errors in metres
squared (``= loss * target_std**2``); ``sqrt`` of the latter is the RMSE in metres of
design.md §2. Which of the two the paper's Table 2 reports is not stated (nor are its units of
length or whether it standardised); its values (1e-5 .. 7e-4) cannot be compared with
ours directly, only the ordering between the ablation runs can.

Defaults (``epochs=200, lr=1e-4, batch_size=4096, patience=20``), measured on the 2-core
CPU of the development container with a 1.45 M-row proxy dataset (1000 frames x 1450
particles, real Zhu-Bridson phi, density and neighbor counts of a moving pool with
droplets; 1.015 M training rows, 248 steps per epoch): one ``proposed`` epoch takes
0.8 s on an idle machine, up to 1.8 s when it is shared, so 200 epochs take 3-6 min.
lr 1e-4 is the paper's value and still improves slowly at epoch 200 (validation loss
0.2508 standardised, RMSE 0.57 mm, most of it the proxy's irreducible error); lr 1e-3
reaches that loss in about 50 epochs and early-stopped at epoch 168 (val 0.2500), so
``--lr 1e-3`` is the quick option. Batch 1024 costs 7 s per epoch (per-step overhead)
and reaches a given loss (0.268 after 5 epochs, 35 s) about twice as late in wall time as
batch 4096 (0.265 after ~17 epochs, ~17 s). Patience 20 ends a plateaued run without
cutting off slow progress. The paper's 100 000-epoch schedule is out of reach on a CPU.
The
``lstm`` (hidden 1000) is about 5000x more work per sample than ``proposed``: on a CPU use
``max_samples`` and/or a smaller ``hidden_size``, or a GPU (``device="auto"`` picks CUDA).
See :data:`DEFAULTS`.
"""

from __future__ import annotations

import csv
import json
import math
import os
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import torch

from . import modelfile
from .dataset import FEATURE_NAMES, PRESETS, dataset_info, feature_columns
from .models import (
    ARCHS,
    DEFAULT_HIDDEN_SIZE,
    DEFAULT_NEGATIVE_SLOPE,
    DEFAULT_WINDOW,
    build,
    layer_sizes,
    model_tensors,
)
from .training.checkpoint import checkpoint_path, sidecar
from .training.data import prepare
from .training.inference import lstm_rollout, predict_torch
from .training.linear import fit_linear
from .training.loop import SCHEDULES, fit_torch, history_row, resolve_device

DEFAULTS: dict[str, Any] = {
    "epochs": 200,
    "lr": 1e-4,
    "batch_size": 4096,
    "patience": 20,
}
DEFAULTS_NOTE = (
    "batch 4096 / lr 1e-4 (paper) / 200 epochs / patience 20: ~1-2 s per epoch for 1 M "
    "training rows of 'proposed' on a 2-core CPU; lr 1e-3 converges ~5x faster"
)
LOSS_UNITS = (
    "train_loss/val_loss: MSE of the standardised target (dimensionless); "
    "*_mse_m2: MSE in m^2 (= loss * target_std^2). The paper's Table 2 does not say "
    "which (or in which length unit) it reports."
)

__all__ = [
    "DEFAULTS",
    "LOSS_UNITS",
    "ablation",
    "checkpoint_path",
    "lstm_rollout",
    "predict_torch",
    "resolve_device",
    "train",
]

_LOSS_KIND_TITLE = {"lstm": " — teacher-forced loss"}

#: Training defaults per dataset preset: the paper's constant rate and plain MSE; for the
#: learned surface a cosine rate and the surface-weighted loss (`training.loop`, which gives
#: the measurements behind them).
PRESET_TRAINING: dict[str, dict[str, Any]] = {
    "paper": {"schedule": "constant", "surface_weighted": False},
    "surface": {"schedule": "cosine", "surface_weighted": True},
}


def loss_kind(arch: str) -> str:
    """What a model's training and validation losses measure. The LSTM's window carries the
    true previous φ (teacher forcing), so its losses are not comparable one to one with the
    MLPs' (which see one frame's features) nor with its own rollout error."""
    return "teacher-forced" if arch == "lstm" else "per particle"



def _check_settings(arch, features, names, epochs, batch_size, patience, lr, max_samples) -> None:
    if arch not in ARCHS:
        raise ValueError(f"unknown arch {arch!r}; expected one of {sorted(ARCHS)}")
    feature_columns(features, names)  # validates names
    if arch != "linear":
        if epochs < 1:
            raise ValueError(f"epochs must be >= 1, got {epochs}")
        if batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {batch_size}")
        if patience < 1:
            raise ValueError(f"patience must be >= 1, got {patience}")
        if not lr > 0:
            raise ValueError(f"lr must be > 0, got {lr}")
    if max_samples is not None and max_samples < 1:
        raise ValueError(f"max_samples must be >= 1, got {max_samples}")


def _write_loss_files(
    history: list[dict[str, Any]], out_path: Path, title: str, best_epoch: int | None
) -> tuple[Path, Path]:
    csv_path = sidecar(out_path, ".loss.csv")
    png_path = sidecar(out_path, ".loss.png")
    keys = ["epoch", "train_loss", "val_loss", "train_mse_m2", "val_mse_m2"]
    with open(csv_path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(keys)
        for row in history:
            w.writerow([row["epoch"], *(f"{row[k]:.9g}" for k in keys[1:])])
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.0), dpi=110)
    ep = [r["epoch"] for r in history]
    marker = "o" if len(ep) < 3 else None
    ax.plot(ep, [r["train_loss"] for r in history], label="training loss", marker=marker)
    if any(math.isfinite(r["val_loss"]) for r in history):
        ax.plot(ep, [r["val_loss"] for r in history], label="validation loss", marker=marker)
    if best_epoch is not None:
        ax.axvline(best_epoch, color="grey", ls=":", lw=1, label=f"best epoch {best_epoch}")
    vals = [
        r[k]
        for r in history
        for k in ("train_loss", "val_loss")
        if math.isfinite(r[k]) and r[k] > 0
    ]
    if vals:
        ax.set_yscale("log")
    ax.set_xlabel("epoch")
    ax.set_ylabel("MSE (standardised target)")
    ax.set_title(title)
    ax.legend()
    fig.tight_layout()
    fig.savefig(png_path)
    plt.close(fig)
    return csv_path, png_path


def train(
    arch: str,
    data_path: str | os.PathLike[str],
    out_path: str | os.PathLike[str],
    epochs: int = DEFAULTS["epochs"],
    lr: float = DEFAULTS["lr"],
    batch_size: int = DEFAULTS["batch_size"],
    patience: int = DEFAULTS["patience"],
    features: Sequence[str] | None = None,
    device: str = "auto",
    seed: int = 0,
    resume: bool = False,
    checkpoint_dir: str | os.PathLike[str] | None = None,
    progress: bool = True,
    hidden_size: int = DEFAULT_HIDDEN_SIZE,
    max_samples: int | None = None,
    negative_slope: float = DEFAULT_NEGATIVE_SLOPE,
    window: int = DEFAULT_WINDOW,
    on_epoch: Callable[[dict[str, Any]], None] | None = None,
    schedule: str | None = None,
    surface_weighted: bool | None = None,
) -> dict[str, Any]:
    """Train ``arch`` on the dataset ``data_path`` and write the model file ``out_path``.

    ``features``: ordered subset of ``x, y, p, rho, N`` (default all). ``max_samples``
    caps the training rows (seeded subsample; validation is capped in proportion).
    ``epochs`` is the total number of epochs, also when resuming. ``on_epoch`` is called
    with each history row (for tests and custom logging). ``schedule`` ("constant" or
    "cosine") and ``surface_weighted`` (the loss weighted toward the surface,
    `training.loop.surface_weights`) default by the dataset's preset (:data:`PRESET_TRAINING`:
    the paper's constant rate and plain MSE; for the learned surface, cosine and weighted).
    Returns a summary dict (also stored as the model file's ``training`` metadata, less the
    file paths).
    """
    data_path = Path(data_path)
    info = dataset_info(data_path)
    names = info.get("feature_names", list(FEATURE_NAMES))
    features = list(names) if features is None else list(features)
    _check_settings(arch, features, names, epochs, batch_size, patience, lr, max_samples)
    preset = info.get("preset", "paper")
    spec = PRESETS[preset]
    schedule = PRESET_TRAINING[preset]["schedule"] if schedule is None else schedule
    if surface_weighted is None:
        surface_weighted = PRESET_TRAINING[preset]["surface_weighted"]
    if schedule not in SCHEDULES:
        raise ValueError(f"unknown schedule {schedule!r}; expected one of {', '.join(SCHEDULES)}")
    if surface_weighted and spec["target"] != "surface_distance":
        raise ValueError("surface_weighted needs a surface dataset (target s_i / d); this one's is "
                         f"{spec['target']}")
    out_path = Path(out_path)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    data = prepare(arch, data_path, features, window, max_samples, seed)
    stats, k = data.stats, len(features)
    summary: dict[str, Any] = {
        "arch": arch,
        "features": features,
        "dataset": str(data_path),
        "dataset_scenes": info.get("scenes"),
        "dataset_split": info.get("split"),
        "dataset_kernels": info.get("kernels"),
        "dataset_solvers": info.get("solvers"),
        "dataset_preset": info.get("preset", "paper"),
        "n_train": int(data.Zt.shape[0]),
        "n_val": int(data.Zv.shape[0]),
        "seed": int(seed),
        "loss_units": LOSS_UNITS,
        "loss_kind": loss_kind(arch),
        "target_std_m": stats.target_std,
        "torch_version": torch.__version__,
        "defaults": dict(DEFAULTS),
        "defaults_note": DEFAULTS_NOTE,
    }
    ckpt_path = checkpoint_path(out_path, str(checkpoint_dir) if checkpoint_dir else None)

    if arch == "linear":
        tensors, tr, va = fit_linear(data.Zt, data.zt, data.Zv, data.zv)
        history = [history_row(0, tr, va, stats.target_std)]
        best_epoch: int | None = 0
        summary.update({"method": "closed-form least squares (numpy lstsq)", "epochs_run": 0,
                        "best_epoch": 0, "stopped_early": False, "device": "cpu"})
        sizes = layer_sizes("linear", k)
        resumed = False
    else:
        config = {
            "arch": arch, "features": features, "lr": float(lr), "batch_size": int(batch_size),
            "seed": int(seed), "hidden_size": int(hidden_size), "window": int(window),
            "negative_slope": float(negative_slope), "max_samples": max_samples,
            "schedule": schedule, "surface_weighted": bool(surface_weighted),
            "n_train": int(data.Zt.shape[0]), "n_val": int(data.Zv.shape[0]),
            "dataset_samples": int(info["samples"]),
        }
        torch.manual_seed(seed)
        if arch == "lstm":
            model = build(arch, k, hidden_size=hidden_size, window=window)
        else:
            model = build(arch, k, negative_slope=negative_slope)
        sizes = list(model.sizes)
        res = fit_torch(model, data, config=config, epochs=epochs, lr=lr, batch_size=batch_size,
                        patience=patience, device=device, seed=seed, resume=resume, ckpt_path=ckpt_path,
                        progress=progress, label=arch, eval_chunk=8192 if arch == "lstm" else 65536,
                        on_epoch=on_epoch, schedule=schedule, surface_weighted=bool(surface_weighted))
        history, best_epoch, resumed = res.history, res.best_epoch, res.resumed
        tensors = model_tensors(res.model)
        summary.update(
            {
                "method": "Adam on MSE (standardised"
                + (", weighted toward the surface" if surface_weighted else "")
                + f"), {schedule} learning rate, early stopping on validation loss",
                "schedule": schedule,
                "surface_weighted": bool(surface_weighted),
                "epochs": int(epochs),
                "lr": float(lr),
                "batch_size": int(batch_size),
                "patience": int(patience),
                "epochs_run": len(history),
                "best_epoch": best_epoch,
                "stopped_early": bool(res.stopped),
                "device": str(res.device),
                "checkpoint": str(ckpt_path),
            }
        )
        if arch == "lstm":
            summary.update({"hidden_size": int(hidden_size), "window": int(window)})

    best = next((r for r in history if r["epoch"] == best_epoch), history[-1]) if history else None
    if best is not None:
        summary.update(
            {
                "train_loss": best["train_loss"],
                "val_loss": best["val_loss"],
                "train_mse_m2": best["train_mse_m2"],
                "val_mse_m2": best["val_mse_m2"],
                "train_rmse_m": math.sqrt(best["train_mse_m2"]),
                "val_rmse_m": math.sqrt(best["val_mse_m2"])
                if math.isfinite(best["val_mse_m2"])
                else float("nan"),
            }
        )
    summary["resumed"] = resumed
    summary["duration_s"] = round(time.perf_counter() - t_start, 3)
    stored = {k2: v for k2, v in summary.items() if k2 not in ("checkpoint",)}
    modelfile.save_model(
        out_path,
        arch,
        tensors,
        layers=sizes,
        activation="none" if arch in ("linear", "lstm") else "leaky_relu",
        negative_slope=negative_slope,
        features=features,
        feature_mean=stats.feature_mean,
        feature_std=stats.feature_std,
        target_mean=stats.target_mean,
        target_std=stats.target_std,
        offset_c=0.0,
        training=json.loads(json.dumps(stored, default=str)),
        hidden_size=hidden_size if arch == "lstm" else None,
        window=window if arch == "lstm" else None,
        target=spec["target"],
        feature_set=spec["feature_set"],
        units=spec["units"],
    )
    csv_path, png_path = _write_loss_files(
        history, out_path, f"{arch} ({', '.join(features)}){_LOSS_KIND_TITLE.get(arch, '')}",
        best_epoch,
    )
    summary.update(
        {
            "model_path": str(out_path),
            "loss_csv": str(csv_path),
            "loss_png": str(png_path),
            "history": history,
            "model_bytes": out_path.stat().st_size,
        }
    )
    return summary


# --------------------------------------------------------------------------------------
# ablation (the paper's Table 2 and Fig. 5)


def ablation(
    data_path: str | os.PathLike[str],
    out_dir: str | os.PathLike[str],
    epochs: int = DEFAULTS["epochs"],
    lr: float = DEFAULTS["lr"],
    batch_size: int = DEFAULTS["batch_size"],
    patience: int = DEFAULTS["patience"],
    device: str = "auto",
    seed: int = 0,
    progress: bool = True,
    max_samples: int | None = None,
    resume: bool = False,
    arch: str = "proposed",
) -> dict[str, Any]:
    """Retrain ``arch`` without each of x, y, p, rho, N and with all features.

    Writes into ``out_dir``: ``ablation_no_<f>.safetensors`` / ``ablation_all.safetensors``
    (with their loss CSV/PNG), ``ablation.csv`` (excluded, features, epochs_run,
    best_epoch, train_loss, val_loss, train_mse_m2, val_mse_m2), ``ablation.md`` (a table
    laid out like the paper's Table 2) and ``ablation_curves.png`` (training and
    validation loss per epoch, like Fig. 5). Returns ``{"rows", "files"}``.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    names = dataset_info(data_path).get("feature_names", list(FEATURE_NAMES))
    runs: list[tuple[str, list[str]]] = [(f, [g for g in names if g != f]) for f in names]
    runs.append(("none", list(names)))
    rows = []
    histories = {}
    for excluded, feats in runs:
        name = "ablation_all" if excluded == "none" else f"ablation_no_{excluded}"
        s = train(
            arch,
            data_path,
            out / f"{name}.safetensors",
            epochs=epochs,
            lr=lr,
            batch_size=batch_size,
            patience=patience,
            features=feats,
            device=device,
            seed=seed,
            resume=resume,
            progress=progress,
            max_samples=max_samples,
        )
        histories[excluded] = s["history"]
        rows.append(
            {
                "excluded": excluded,
                "features": " ".join(feats),
                "epochs_run": s["epochs_run"],
                "best_epoch": s["best_epoch"],
                "train_loss": s["train_loss"],
                "val_loss": s["val_loss"],
                "train_mse_m2": s["train_mse_m2"],
                "val_mse_m2": s["val_mse_m2"],
                "model": s["model_path"],
            }
        )
    files = {
        "csv": out / "ablation.csv",
        "md": out / "ablation.md",
        "png": out / "ablation_curves.png",
    }
    keys = list(rows[0].keys())
    with open(files["csv"], "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=keys)
        w.writeheader()
        for r in rows:
            w.writerow({k: (f"{v:.9g}" if isinstance(v, float) else v) for k, v in r.items()})
    head = [r["excluded"] if r["excluded"] != "none" else "None" for r in rows]
    lines = [
        f"# Feature ablation ({arch}, best epoch by validation loss)",
        "",
        "Excluded feature per column; losses are the MSE of the standardised target (first",
        "two rows) and in m² (last two). " + LOSS_UNITS,
        "",
        "| | " + " | ".join(head) + " |",
        "|---" * (len(head) + 1) + "|",
    ]
    for label, key in (
        ("Training loss", "train_loss"),
        ("Validation loss", "val_loss"),
        ("Training MSE (m²)", "train_mse_m2"),
        ("Validation MSE (m²)", "val_mse_m2"),
    ):
        lines.append(f"| {label} | " + " | ".join(f"{r[key]:.4e}" for r in rows) + " |")
    lines.append("| Epochs run | " + " | ".join(str(r["epochs_run"]) for r in rows) + " |")
    files["md"].write_text("\n".join(lines) + "\n")

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), dpi=110)
    for excluded, hist in histories.items():
        label = "None" if excluded == "none" else excluded
        ep = [r["epoch"] for r in hist]
        axes[0].plot(ep, [r["train_loss"] for r in hist], label=label)
        axes[1].plot(ep, [r["val_loss"] for r in hist], label=label)
    for ax, title in zip(axes, ("(a) Training loss", "(b) Validation loss"), strict=True):
        ax.set_yscale("log")
        ax.set_xlabel("Epoch")
        ax.set_ylabel("MSE (standardised target)")
        ax.set_title(title)
        ax.legend(title="excluded")
    fig.tight_layout()
    fig.savefig(files["png"])
    plt.close(fig)
    return {"rows": rows, "files": {k: str(v) for k, v in files.items()}}
