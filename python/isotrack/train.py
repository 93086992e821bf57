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

Training: Adam, MSE on standardised features and target (means and standard deviations
from the training split, stored in the model file), early stopping on the validation loss
with ``patience`` epochs, best weights restored. ``linear`` is solved in closed form
(least squares, no epochs), like the paper's LazyPredict linear regression.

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

import copy
import csv
import json
import math
import os
import random
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from . import modelfile
from .atomic import atomic_path, check_interrupt
from .dataset import FEATURE_NAMES, dataset_info, feature_columns, load_split, lstm_sequences
from .models import (
    ARCHS,
    DEFAULT_HIDDEN_SIZE,
    DEFAULT_NEGATIVE_SLOPE,
    DEFAULT_WINDOW,
    build,
    layer_sizes,
    model_from_file,
    model_tensors,
)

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
CHECKPOINT_VERSION = 1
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
    "train",
]


# --------------------------------------------------------------------------------------
# helpers

_LOSS_KIND_TITLE = {"lstm": " — teacher-forced loss"}


def loss_kind(arch: str) -> str:
    """What a model's training and validation losses measure. The LSTM's window carries the
    true previous φ (teacher forcing), so its losses are not comparable one to one with the
    MLPs' (which see one frame's features) nor with its own rollout error."""
    return "teacher-forced" if arch == "lstm" else "per particle"


def resolve_device(device: str) -> torch.device:
    """``"auto"`` -> CUDA when available, else CPU; anything else as torch understands it."""
    if device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    dev = torch.device(device)
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise ValueError("device 'cuda' requested but CUDA is not available")
    return dev


def _sidecar(out_path: Path, suffix: str, directory: Path | None = None) -> Path:
    stem = out_path.name[: -len(out_path.suffix)] if out_path.suffix else out_path.name
    return (directory or out_path.parent) / f"{stem}{suffix}"


def checkpoint_path(out_path: str | os.PathLike[str], checkpoint_dir: str | None = None) -> Path:
    """Where :func:`train` keeps the checkpoint of ``out_path``: ``<stem>.ckpt``."""
    return _sidecar(Path(out_path), ".ckpt", Path(checkpoint_dir) if checkpoint_dir else None)


def _atomic_torch_save(obj: Any, path: Path) -> None:
    with atomic_path(path) as tmp:
        torch.save(obj, tmp)


def _stats(X: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, float, float]:
    """Means and standard deviations (float64); a constant column gets std 1."""
    mean = X.astype(np.float64).mean(axis=0)
    std = X.astype(np.float64).std(axis=0)
    std = np.where(std > 1e-12 * np.maximum(1.0, np.abs(mean)), std, 1.0)
    t_mean = float(y.astype(np.float64).mean())
    t_std = float(y.astype(np.float64).std())
    if not t_std > 1e-12 * max(1.0, abs(t_mean)):
        t_std = 1.0
    return mean, std, t_mean, t_std


def _subsample(
    X: np.ndarray, y: np.ndarray, limit: int | None, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    if limit is None or X.shape[0] <= limit:
        return X, y
    idx = np.sort(rng.choice(X.shape[0], size=limit, replace=False))
    return X[idx], y[idx]


def _write_loss_files(
    history: list[dict[str, Any]], out_path: Path, title: str, best_epoch: int | None
) -> tuple[Path, Path]:
    csv_path = _sidecar(out_path, ".loss.csv")
    png_path = _sidecar(out_path, ".loss.png")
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


class _Progress:
    """A rich progress bar with live losses, or nothing when disabled."""

    def __init__(self, enabled: bool, label: str, total: int, done: int):
        self.enabled = enabled
        if not enabled:
            return
        from rich.console import Console
        from rich.progress import (
            BarColumn,
            MofNCompleteColumn,
            Progress,
            TextColumn,
            TimeElapsedColumn,
            TimeRemainingColumn,
        )

        self.progress = Progress(
            TextColumn("[bold]{task.description}"),
            BarColumn(),
            MofNCompleteColumn(),
            TextColumn("{task.fields[info]}"),
            TimeElapsedColumn(),
            TimeRemainingColumn(),
            console=Console(stderr=True),
            transient=False,
        )
        self.progress.start()
        self.epochs = self.progress.add_task(label, total=total, completed=done, info="")
        self.batches = self.progress.add_task("  batches", total=1, info="", visible=False)

    def start_epoch(self, n_batches: int) -> None:
        if self.enabled:
            self.progress.reset(self.batches, total=n_batches, visible=True, info="")

    def batch(self, loss: float) -> None:
        if self.enabled:
            self.progress.update(self.batches, advance=1, info=f"loss {loss:.3e}")

    def end_epoch(self, epoch: int, train: float, val: float, best: float) -> None:
        if self.enabled:
            self.progress.update(
                self.epochs,
                completed=epoch,
                info=f"train {train:.3e}  val {val:.3e}  best {best:.3e}",
            )

    def close(self) -> None:
        if self.enabled:
            self.progress.update(self.batches, visible=False)
            self.progress.stop()


# --------------------------------------------------------------------------------------
# training


def _load_data(
    arch: str, data_path: Path, features: list[str], window: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    if arch == "lstm":
        return lstm_sequences(data_path, features, window=window)
    return load_split(data_path, features)


def _standardise(
    arch: str, X: np.ndarray, y: np.ndarray, stats: tuple[np.ndarray, np.ndarray, float, float]
) -> tuple[np.ndarray, np.ndarray]:
    mean, std, t_mean, t_std = stats
    if arch == "lstm":
        k = mean.size
        Z = np.empty_like(X, dtype=np.float32)
        Z[..., :k] = (X[..., :k] - mean.astype(np.float32)) / std.astype(np.float32)
        Z[..., k] = (X[..., k] - np.float32(t_mean)) / np.float32(t_std)
    else:
        Z = ((X - mean.astype(np.float32)) / std.astype(np.float32)).astype(np.float32)
    return Z, ((y - np.float32(t_mean)) / np.float32(t_std)).astype(np.float32)


def _fit_linear(
    Xt: np.ndarray, yt: np.ndarray, Xv: np.ndarray, yv: np.ndarray
) -> tuple[dict[str, np.ndarray], float, float]:
    """Least squares on standardised data: returns tensors and train/val MSE."""
    A = np.column_stack([Xt.astype(np.float64), np.ones(Xt.shape[0])])
    coef, *_ = np.linalg.lstsq(A, yt.astype(np.float64), rcond=None)
    w = coef[:-1].astype(np.float32)[None, :]
    b = np.array([coef[-1]], dtype=np.float32)

    def mse(X: np.ndarray, y: np.ndarray) -> float:
        if X.shape[0] == 0:
            return float("nan")
        r = X.astype(np.float64) @ w[0].astype(np.float64) + float(b[0]) - y
        return float(np.mean(r * r))

    return {"layers.0.weight": w, "layers.0.bias": b}, mse(Xt, yt), mse(Xv, yv)


@torch.no_grad()
def _eval_loss(model: nn.Module, X: torch.Tensor, y: torch.Tensor, chunk: int) -> float:
    if X.shape[0] == 0:
        return float("nan")
    model.eval()
    total = 0.0
    for s in range(0, X.shape[0], chunk):
        pred = model(X[s : s + chunk]).squeeze(-1)
        total += float(torch.sum((pred - y[s : s + chunk]) ** 2))
    return total / X.shape[0]


def _rng_state(gen: torch.Generator, device: torch.device) -> dict[str, Any]:
    state = {
        "generator": gen.get_state(),
        "torch": torch.get_rng_state(),
        "numpy": np.random.get_state(),
        "python": random.getstate(),
    }
    if device.type == "cuda":
        state["cuda"] = torch.cuda.get_rng_state(device)
    return state


def _set_rng_state(state: dict[str, Any], gen: torch.Generator, device: torch.device) -> None:
    gen.set_state(state["generator"])
    torch.set_rng_state(state["torch"])
    np.random.set_state(state["numpy"])
    random.setstate(state["python"])
    if device.type == "cuda" and "cuda" in state:
        torch.cuda.set_rng_state(state["cuda"], device)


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
) -> dict[str, Any]:
    """Train ``arch`` on the dataset ``data_path`` and write the model file ``out_path``.

    ``features``: ordered subset of ``x, y, p, rho, N`` (default all). ``max_samples``
    caps the training rows (seeded subsample; validation is capped in proportion).
    ``epochs`` is the total number of epochs, also when resuming. ``on_epoch`` is called
    with each history row (for tests and custom logging). Returns a summary dict (also
    stored as the model file's ``training`` metadata, less the file paths).
    """
    if arch not in ARCHS:
        raise ValueError(f"unknown arch {arch!r}; expected one of {sorted(ARCHS)}")
    features = list(FEATURE_NAMES) if features is None else list(features)
    feature_columns(features)  # validates names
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
    data_path = Path(data_path)
    out_path = Path(out_path)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    info = dataset_info(data_path)

    Xt, yt, Xv, yv = _load_data(arch, data_path, features, window)
    if Xt.shape[0] == 0:
        raise ValueError(f"dataset {data_path} has no training rows")
    rng = np.random.default_rng(seed)
    n_train_all, n_val_all = Xt.shape[0], Xv.shape[0]
    Xt, yt = _subsample(Xt, yt, max_samples, rng)
    if max_samples is not None and n_train_all > max_samples:
        Xv, yv = _subsample(Xv, yv, math.ceil(max_samples * n_val_all / n_train_all), rng)
    k = len(features)
    stats = _stats(Xt[:, -1, :k] if arch == "lstm" else Xt, yt)
    f_mean, f_std, t_mean, t_std = stats
    Zt, zt = _standardise(arch, Xt, yt, stats)
    Zv, zv = _standardise(arch, Xv, yv, stats)
    del Xt, Xv

    summary: dict[str, Any] = {
        "arch": arch,
        "features": features,
        "dataset": str(data_path),
        "dataset_scenes": info.get("scenes"),
        "dataset_split": info.get("split"),
        "dataset_kernels": info.get("kernels"),
        "n_train": int(Zt.shape[0]),
        "n_val": int(Zv.shape[0]),
        "seed": int(seed),
        "loss_units": LOSS_UNITS,
        "loss_kind": loss_kind(arch),
        "target_std_m": t_std,
        "torch_version": torch.__version__,
        "defaults": dict(DEFAULTS),
        "defaults_note": DEFAULTS_NOTE,
    }
    ckpt_path = checkpoint_path(out_path, str(checkpoint_dir) if checkpoint_dir else None)

    if arch == "linear":
        tensors, tr, va = _fit_linear(Zt, zt, Zv, zv)
        history = [
            {
                "epoch": 0,
                "train_loss": tr,
                "val_loss": va,
                "train_mse_m2": tr * t_std**2,
                "val_mse_m2": va * t_std**2,
            }
        ]
        best_epoch: int | None = 0
        summary.update(
            {
                "method": "closed-form least squares (numpy lstsq)",
                "epochs_run": 0,
                "best_epoch": 0,
                "stopped_early": False,
                "device": "cpu",
            }
        )
        sizes = layer_sizes("linear", k)
        resumed = False
    else:
        dev = resolve_device(device)
        cfg = {
            "arch": arch,
            "features": features,
            "lr": float(lr),
            "batch_size": int(batch_size),
            "seed": int(seed),
            "hidden_size": int(hidden_size),
            "window": int(window),
            "negative_slope": float(negative_slope),
            "max_samples": max_samples,
            "n_train": int(Zt.shape[0]),
            "n_val": int(Zv.shape[0]),
            "dataset_samples": int(info["samples"]),
        }
        torch.manual_seed(seed)
        if arch == "lstm":
            model = build(arch, k, hidden_size=hidden_size, window=window)
        else:
            model = build(arch, k, negative_slope=negative_slope)
        sizes = list(model.sizes)
        model.to(dev)
        opt = torch.optim.Adam(model.parameters(), lr=lr)
        gen = torch.Generator(device="cpu")
        gen.manual_seed(seed)
        history = []
        best_val = math.inf
        best_state: dict[str, torch.Tensor] | None = None
        best_epoch = None
        bad_epochs = 0
        stopped = False
        start_epoch = 0
        resumed = False
        if resume and ckpt_path.exists():
            ck = torch.load(ckpt_path, map_location=dev, weights_only=False)
            if ck.get("version") != CHECKPOINT_VERSION:
                raise ValueError(
                    f"checkpoint {ckpt_path} has unsupported version {ck.get('version')}"
                )
            diff = {
                key: (ck["config"].get(key), val)
                for key, val in cfg.items()
                if ck["config"].get(key) != val
            }
            if diff:
                raise ValueError(
                    f"checkpoint {ckpt_path} was made with different settings "
                    f"(checkpoint vs now: {diff}); delete it or drop resume"
                )
            model.load_state_dict(ck["model"])
            opt.load_state_dict(ck["optimizer"])
            history = ck["history"]
            best_val = ck["best_val"]
            best_state = ck["best_state"]
            best_epoch = ck["best_epoch"]
            bad_epochs = ck["bad_epochs"]
            stopped = ck["stopped"]
            start_epoch = ck["epoch"]
            _set_rng_state(ck["rng"], gen, dev)
            resumed = True

        Xt_d = torch.from_numpy(Zt).to(dev)
        yt_d = torch.from_numpy(zt).to(dev)
        Xv_d = torch.from_numpy(Zv).to(dev)
        yv_d = torch.from_numpy(zv).to(dev)
        n = Xt_d.shape[0]
        n_batches = math.ceil(n / batch_size)
        chunk = 8192 if arch == "lstm" else 65536
        loss_fn = nn.MSELoss()
        bar = _Progress(progress, f"{arch}", epochs, min(start_epoch, epochs))
        try:
            for epoch in range(start_epoch + 1, epochs + 1):
                check_interrupt()
                if stopped:
                    break
                model.train()
                perm = torch.randperm(n, generator=gen).to(dev)
                bar.start_epoch(n_batches)
                total = 0.0
                for b in range(n_batches):
                    idx = perm[b * batch_size : (b + 1) * batch_size]
                    opt.zero_grad(set_to_none=True)
                    loss = loss_fn(model(Xt_d[idx]).squeeze(-1), yt_d[idx])
                    loss.backward()
                    opt.step()
                    lv = float(loss.detach())
                    if not math.isfinite(lv):
                        raise RuntimeError(
                            f"training diverged at epoch {epoch} (loss {lv}); lower the lr"
                        )
                    total += lv * idx.shape[0]
                    bar.batch(lv)
                tr = total / n
                va = _eval_loss(model, Xv_d, yv_d, chunk)
                monitored = va if math.isfinite(va) else tr
                row = {
                    "epoch": epoch,
                    "train_loss": tr,
                    "val_loss": va,
                    "train_mse_m2": tr * t_std**2,
                    "val_mse_m2": va * t_std**2,
                }
                history.append(row)
                if monitored < best_val:
                    best_val = monitored
                    best_epoch = epoch
                    best_state = copy.deepcopy(model.state_dict())
                    bad_epochs = 0
                else:
                    bad_epochs += 1
                    if bad_epochs >= patience:
                        stopped = True
                _atomic_torch_save(
                    {
                        "version": CHECKPOINT_VERSION,
                        "config": cfg,
                        "epoch": epoch,
                        "model": model.state_dict(),
                        "optimizer": opt.state_dict(),
                        "history": history,
                        "best_val": best_val,
                        "best_state": best_state,
                        "best_epoch": best_epoch,
                        "bad_epochs": bad_epochs,
                        "stopped": stopped,
                        "rng": _rng_state(gen, dev),
                    },
                    ckpt_path,
                )
                bar.end_epoch(epoch, tr, va, best_val)
                if on_epoch is not None:
                    on_epoch(row)
        finally:
            bar.close()
        if best_state is not None:
            model.load_state_dict(best_state)
        tensors = model_tensors(model)
        summary.update(
            {
                "method": "Adam on MSE (standardised), early stopping on validation loss",
                "epochs": int(epochs),
                "lr": float(lr),
                "batch_size": int(batch_size),
                "patience": int(patience),
                "epochs_run": len(history),
                "best_epoch": best_epoch,
                "stopped_early": bool(stopped),
                "device": str(dev),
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
        feature_mean=f_mean,
        feature_std=f_std,
        target_mean=t_mean,
        target_std=t_std,
        offset_c=0.0,
        training=json.loads(json.dumps(stored, default=str)),
        hidden_size=hidden_size if arch == "lstm" else None,
        window=window if arch == "lstm" else None,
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
# inference helpers


def predict_torch(
    model_path: str | os.PathLike[str],
    X: np.ndarray,
    device: str = "cpu",
    batch_size: int = 65536,
) -> np.ndarray:
    """Predict phi (metres, ``(n,)`` float32, without ``offset_c``) from raw features.

    ``X`` is ``(n, k)`` in the model's feature order (its ``features`` metadata). MLP archs
    only; for ``lstm`` use :func:`lstm_rollout`.
    """
    model, meta = model_from_file(model_path)
    if meta["arch"] == "lstm":
        raise ValueError("predict_torch handles MLP archs; use lstm_rollout for lstm")
    X = np.asarray(X, dtype=np.float32)
    k = len(meta["features"])
    if X.ndim != 2 or X.shape[1] != k:
        raise ValueError(f"expected (n, {k}) features {meta['features']}, got shape {X.shape}")
    dev = resolve_device(device)
    model.to(dev)
    mean = torch.tensor(meta["feature_mean"], dtype=torch.float32, device=dev)
    std = torch.tensor(meta["feature_std"], dtype=torch.float32, device=dev)
    out = np.empty(X.shape[0], np.float32)
    with torch.no_grad():
        for s in range(0, X.shape[0], batch_size):
            z = (torch.from_numpy(X[s : s + batch_size]).to(dev) - mean) / std
            y = model(z).squeeze(-1) * meta["target_std"] + meta["target_mean"]
            out[s : s + batch_size] = y.cpu().numpy()
    return out


def lstm_rollout(
    model_path: str | os.PathLike[str],
    frames_features: np.ndarray,
    phi_true: np.ndarray,
    warmup: int = 3,
    device: str = "cpu",
    batch_size: int = 65536,
) -> np.ndarray:
    """Autoregressive LSTM inference over a run: ``(F, N)`` float32 phi in metres.

    ``frames_features`` ``(F, N, k)`` raw features in the model's order; ``phi_true``
    ``(F, N)``. Only ``phi_true[:warmup]`` is read (the CFDNet-style warm-up computed by
    the classical method); from frame ``warmup`` on, the model's own predictions feed the
    next windows. ``warmup`` must be at least the model's window. Frames ``< warmup`` of
    the result equal the ground truth.
    """
    model, meta = model_from_file(model_path)
    if meta["arch"] != "lstm":
        raise ValueError(f"lstm_rollout needs an lstm model file, got arch {meta['arch']!r}")
    w = int(meta["window"])
    if warmup < w:
        raise ValueError(f"warmup ({warmup}) must be >= the model's window ({w})")
    feats = np.asarray(frames_features, dtype=np.float32)
    k = len(meta["features"])
    if feats.ndim != 3 or feats.shape[2] != k:
        raise ValueError(f"frames_features must be (F, N, {k}), got {feats.shape}")
    F, N = feats.shape[:2]
    phi_true = np.asarray(phi_true)
    if phi_true.shape != (F, N):
        raise ValueError(f"phi_true must be ({F}, {N}), got {phi_true.shape}")
    dev = resolve_device(device)
    model.to(dev)
    fm = np.asarray(meta["feature_mean"], np.float32)
    fs = np.asarray(meta["feature_std"], np.float32)
    tm, ts = np.float32(meta["target_mean"]), np.float32(meta["target_std"])
    zf = (feats - fm) / fs  # (F, N, k)
    pred = np.zeros((F, N), np.float32)
    nw = min(warmup, F)
    pred[:nw] = phi_true[:nw]
    zphi = (pred - tm) / ts
    with torch.no_grad():
        for t in range(warmup, F):
            seq = np.empty((N, w, k + 1), np.float32)
            for j in range(w):
                seq[:, j, :k] = zf[t - w + 1 + j]
                seq[:, j, k] = zphi[t - w + j]
            out = np.empty(N, np.float32)
            for s in range(0, N, batch_size):
                x = torch.from_numpy(seq[s : s + batch_size]).to(dev)
                out[s : s + batch_size] = model(x).squeeze(-1).cpu().numpy()
            zphi[t] = out
            pred[t] = out * ts + tm
    return pred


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
    runs: list[tuple[str, list[str]]] = [
        (f, [g for g in FEATURE_NAMES if g != f]) for f in FEATURE_NAMES
    ]
    runs.append(("none", list(FEATURE_NAMES)))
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
