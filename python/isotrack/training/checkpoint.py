"""The checkpoint of a training run: written atomically after every epoch (weights, Adam
state, epoch, history, early-stopping state, RNG states) so that a resumed run continues
exactly where it stopped, bit for bit on the CPU."""

from __future__ import annotations

import os
import random
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ..atomic import atomic_path

CHECKPOINT_VERSION = 1


def sidecar(out_path: Path, suffix: str, directory: Path | None = None) -> Path:
    """``<stem><suffix>`` beside ``out_path`` (or in ``directory``)."""
    stem = out_path.name[: -len(out_path.suffix)] if out_path.suffix else out_path.name
    return (directory or out_path.parent) / f"{stem}{suffix}"


def checkpoint_path(out_path: str | os.PathLike[str], checkpoint_dir: str | None = None) -> Path:
    """Where :func:`isotrack.train.train` keeps the checkpoint of ``out_path``: ``<stem>.ckpt``."""
    return sidecar(Path(out_path), ".ckpt", Path(checkpoint_dir) if checkpoint_dir else None)


def rng_state(gen: torch.Generator, device: torch.device) -> dict[str, Any]:
    state = {
        "generator": gen.get_state(),
        "torch": torch.get_rng_state(),
        "numpy": np.random.get_state(),
        "python": random.getstate(),
    }
    if device.type == "cuda":
        state["cuda"] = torch.cuda.get_rng_state(device)
    return state


def set_rng_state(state: dict[str, Any], gen: torch.Generator, device: torch.device) -> None:
    gen.set_state(state["generator"])
    torch.set_rng_state(state["torch"])
    np.random.set_state(state["numpy"])
    random.setstate(state["python"])
    if device.type == "cuda" and "cuda" in state:
        torch.cuda.set_rng_state(state["cuda"], device)


def save_checkpoint(path: Path, state: dict[str, Any]) -> None:
    """Write ``state`` (plus the version) atomically: a kill leaves the previous epoch's."""
    with atomic_path(path) as tmp:
        torch.save({"version": CHECKPOINT_VERSION, **state}, tmp)


def load_checkpoint(path: Path, config: dict[str, Any], device: torch.device) -> dict[str, Any]:
    """A checkpoint made with exactly ``config``; anything else is a ValueError naming the
    settings that differ."""
    ck = torch.load(path, map_location=device, weights_only=False)
    if ck.get("version") != CHECKPOINT_VERSION:
        raise ValueError(f"checkpoint {path} has unsupported version {ck.get('version')}")
    diff = {key: (ck["config"].get(key), val) for key, val in config.items() if ck["config"].get(key) != val}
    if diff:
        raise ValueError(
            f"checkpoint {path} was made with different settings "
            f"(checkpoint vs now: {diff}); delete it or drop resume"
        )
    return ck
