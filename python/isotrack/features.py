"""Feature study of a dataset: correlation heat map (the paper's Fig. 3) and statistics.

No PyTorch needed. :func:`feature_study` writes into ``out_dir``:

* ``correlation.csv``  - Pearson matrix of the dataset's features and its target (header row +
  column): x, y, p, rho, N, phi for the paper preset, the twelve invariant features and s/d
  for the surface preset
* ``correlation.png``  - annotated heat map (matplotlib, Agg backend)
* ``summary.csv`` and ``summary.md`` - count, mean, std, min, p1, p5, p25, p50, p75, p95,
  p99, max per column (units: x, y, phi in m; p as the solver's pressure; rho kg/m^2 in
  2D; N a count)
"""

from __future__ import annotations

import csv
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .dataset import FEATURE_NAMES, _open_dataset

LABELS = {
    "x": "X_position",
    "y": "Y_position",
    "p": "Pressure",
    "rho": "Density",
    "N": "Neighbors",
    "phi": "Level set",
    "s/d": "Surface distance (d)",
}
#: The target's column name, by the dataset's `target_name`.
TARGET_COLUMNS = {"phi_zb": "phi", "surface_distance": "s/d"}
PERCENTILES = (1, 5, 25, 50, 75, 95, 99)

__all__ = ["correlation_matrix", "feature_study", "summary_statistics"]


def correlation_matrix(data: np.ndarray) -> np.ndarray:
    """Pearson correlation of the columns of ``data`` ``(n, c)``; ``(c, c)`` float64.

    A constant column gets NaN correlations (1 on the diagonal).
    """
    data = np.asarray(data, dtype=np.float64)
    centred = data - data.mean(axis=0)
    std = np.sqrt((centred**2).mean(axis=0))
    with np.errstate(invalid="ignore", divide="ignore"):
        z = centred / std
        corr = (z.T @ z) / data.shape[0]
    corr = np.clip(corr, -1.0, 1.0)
    np.fill_diagonal(corr, 1.0)
    return corr


def summary_statistics(data: np.ndarray, names: Sequence[str]) -> list[dict[str, Any]]:
    """Per column of ``data`` ``(n, c)``: count, mean, std, min, percentiles, max."""
    data = np.asarray(data, dtype=np.float64)
    rows = []
    pct = np.percentile(data, PERCENTILES, axis=0)
    for j, name in enumerate(names):
        col = data[:, j]
        row: dict[str, Any] = {
            "column": name,
            "count": int(col.size),
            "mean": float(col.mean()),
            "std": float(col.std()),
            "min": float(col.min()),
        }
        for q, v in zip(PERCENTILES, pct[:, j], strict=True):
            row[f"p{q}"] = float(v)
        row["max"] = float(col.max())
        rows.append(row)
    return rows


def _heatmap(corr: np.ndarray, labels: list[str], path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.0, 6.0), dpi=120)
    shown = np.nan_to_num(corr, nan=0.0)
    im = ax.imshow(shown, cmap="coolwarm", vmin=-1.0, vmax=1.0)
    ax.set_xticks(range(len(labels)), labels, rotation=30, ha="right")
    ax.set_yticks(range(len(labels)), labels)
    for i in range(corr.shape[0]):
        for j in range(corr.shape[1]):
            v = corr[i, j]
            text = "nan" if np.isnan(v) else f"{v:.2g}" if abs(v) < 0.1 else f"{v:.2f}"
            ax.text(
                j,
                i,
                text,
                ha="center",
                va="center",
                fontsize=9,
                color="white" if abs(shown[i, j]) > 0.6 else "black",
            )
    fig.colorbar(im, ax=ax, fraction=0.046, pad=0.04)
    ax.set_title(title)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def feature_study(
    dataset_path: str | os.PathLike[str],
    out_dir: str | os.PathLike[str],
    split: str = "all",
    max_rows: int | None = None,
    seed: int = 0,
) -> dict[str, Any]:
    """Correlation matrix and summary statistics of the dataset's features and target (x, y,
    p, rho, N and phi for the paper preset; the invariant features and s/d for the surface one).

    ``split``: ``"all"``, ``"train"`` or ``"validation"`` rows. ``max_rows`` subsamples
    (seeded) for speed. Returns ``{"columns", "matrix" (c, c) ndarray, "summary" (list of
    dicts), "rows", "files" (name -> path)}``.
    """
    import json

    if split not in ("all", "train", "validation"):
        raise ValueError(f"split must be 'all', 'train' or 'validation', got {split!r}")
    with _open_dataset(dataset_path) as fh:
        X = np.asarray(fh["features"][:], dtype=np.float64)
        y = np.asarray(fh["target"][:], dtype=np.float64)
        s = np.asarray(fh["split"][:])
        names = json.loads(fh.attrs["feature_names"]) if "feature_names" in fh.attrs else list(FEATURE_NAMES)
        target = TARGET_COLUMNS.get(str(fh.attrs.get("target_name", "phi_zb")), "target")
    columns = (*names, target)
    if split != "all":
        keep = s == (1 if split == "validation" else 0)
        X, y = X[keep], y[keep]
    if X.shape[0] == 0:
        raise ValueError(f"dataset {dataset_path} has no rows in split {split!r}")
    if max_rows is not None and X.shape[0] > max_rows:
        idx = np.sort(np.random.default_rng(seed).choice(X.shape[0], max_rows, replace=False))
        X, y = X[idx], y[idx]
    data = np.column_stack([X, y])
    corr = correlation_matrix(data)
    summary = summary_statistics(data, columns)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    files = {
        "correlation_csv": out / "correlation.csv",
        "correlation_png": out / "correlation.png",
        "summary_csv": out / "summary.csv",
        "summary_md": out / "summary.md",
    }
    with open(files["correlation_csv"], "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["", *columns])
        for name, row in zip(columns, corr, strict=True):
            w.writerow([name, *(f"{v:.6f}" for v in row)])
    _heatmap(
        corr,
        [LABELS.get(c, c) for c in columns],
        files["correlation_png"],
        f"Correlation of input features ({data.shape[0]} particles)",
    )
    keys = list(summary[0].keys())
    with open(files["summary_csv"], "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=keys)
        w.writeheader()
        for row in summary:
            w.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in row.items()})
    lines = [
        f"# Feature summary ({data.shape[0]} rows, split: {split})",
        "",
        "| " + " | ".join(keys) + " |",
        "|" + "|".join("---" for _ in keys) + "|",
    ]
    for row in summary:
        lines.append(
            "| "
            + " | ".join(
                f"{row[k]:.4g}" if isinstance(row[k], float) else str(row[k]) for k in keys
            )
            + " |"
        )
    lines += [
        "",
        "## Pearson correlation",
        "",
        "| | " + " | ".join(columns) + " |",
        "|---" * (len(columns) + 1) + "|",
    ]
    for name, r in zip(columns, corr, strict=True):
        lines.append(f"| {name} | " + " | ".join(f"{v:.3f}" for v in r) + " |")
    files["summary_md"].write_text("\n".join(lines) + "\n")
    return {
        "columns": list(columns),
        "matrix": corr,
        "summary": summary,
        "rows": int(data.shape[0]),
        "files": {k: str(v) for k, v in files.items()},
    }
