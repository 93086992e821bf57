"""PyTorch models of the paper (Kim et al. 2024, §3.4-§4) and their model-file mapping.

All networks work on *standardised* inputs and targets (statistics live in the model file,
see :mod:`isotrack.modelfile`):

=============  ==========================  =======================================
arch           layers (5 features)         notes
=============  ==========================  =======================================
``linear``     5 -> 1                      the paper's LR baseline (closed form fit)
``one_layer``  5 -> 32 -> 1                LeakyReLU, the paper's "1-layer"
``proposed``   5 -> 64 -> 32 -> 1          LeakyReLU, no dropout (the paper's method)
``deep``       5 -> 256 -> 128 -> 64 -> 1  LeakyReLU, an extension (deeper than the paper)
``lstm``       LSTM(6 -> 1000) + Linear    input = features + previous phi, window 3
=============  ==========================  =======================================

The input width follows the chosen features (the ablation drops one). LeakyReLU uses
``negative_slope = 0.01`` by default and sits between layers only, never after the last.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import torch
from torch import nn

DEFAULT_NEGATIVE_SLOPE = 0.01
DEFAULT_HIDDEN_SIZE = 1000
DEFAULT_WINDOW = 3

#: hidden layer widths of the MLP archs; ``lstm`` is special.
HIDDEN: dict[str, tuple[int, ...]] = {
    "linear": (),
    "one_layer": (32,),
    "proposed": (64, 32),
    "deep": (256, 128, 64),
}
ARCHS: frozenset[str] = frozenset({*HIDDEN, "lstm"})

__all__ = [
    "ARCHS",
    "HIDDEN",
    "MLP",
    "Deep",
    "LSTMModel",
    "Linear",
    "OneLayer",
    "Proposed",
    "build",
    "layer_sizes",
    "model_from_file",
    "model_tensors",
]


class MLP(nn.Module):
    """Fully connected net ``sizes[0] -> ... -> sizes[-1]`` with LeakyReLU between layers.

    Parameters are named ``layers.{k}.weight`` ``(out, in)`` and ``layers.{k}.bias`` so the
    state dict maps 1:1 onto the model file. ``forward``: ``(B, sizes[0]) -> (B, 1)``.
    """

    arch = "mlp"

    def __init__(
        self, sizes: list[int] | tuple[int, ...], negative_slope: float = DEFAULT_NEGATIVE_SLOPE
    ):
        super().__init__()
        if len(sizes) < 2:
            raise ValueError(f"an MLP needs at least input and output sizes, got {sizes}")
        self.sizes = [int(s) for s in sizes]
        self.negative_slope = float(negative_slope)
        self.layers = nn.ModuleList(
            nn.Linear(a, b) for a, b in zip(self.sizes[:-1], self.sizes[1:], strict=True)
        )

    @property
    def activation(self) -> str:
        return "leaky_relu" if len(self.layers) > 1 else "none"

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        last = len(self.layers) - 1
        for i, layer in enumerate(self.layers):
            x = layer(x)
            if i < last:
                x = nn.functional.leaky_relu(x, self.negative_slope)
        return x


class Linear(MLP):
    """Linear regression ``n_features -> 1`` (activation ``"none"``)."""

    arch = "linear"

    def __init__(self, n_features: int = 5, negative_slope: float = DEFAULT_NEGATIVE_SLOPE):
        super().__init__([n_features, 1], negative_slope)


class OneLayer(MLP):
    """The paper's learning representation (1-layer): ``n -> 32 -> 1``, LeakyReLU."""

    arch = "one_layer"

    def __init__(self, n_features: int = 5, negative_slope: float = DEFAULT_NEGATIVE_SLOPE):
        super().__init__([n_features, *HIDDEN["one_layer"], 1], negative_slope)


class Proposed(MLP):
    """The paper's proposed model: ``n -> 64 -> 32 -> 1``, LeakyReLU, no dropout."""

    arch = "proposed"

    def __init__(self, n_features: int = 5, negative_slope: float = DEFAULT_NEGATIVE_SLOPE):
        super().__init__([n_features, *HIDDEN["proposed"], 1], negative_slope)


class Deep(MLP):
    """A deeper extension: ``n -> 256 -> 128 -> 64 -> 1``, LeakyReLU."""

    arch = "deep"

    def __init__(self, n_features: int = 5, negative_slope: float = DEFAULT_NEGATIVE_SLOPE):
        super().__init__([n_features, *HIDDEN["deep"], 1], negative_slope)


class LSTMModel(nn.Module):
    """The paper's LSTM: one LSTM layer over ``window`` frames plus a linear head.

    ``forward``: ``(B, window, n_features + 1) -> (B, 1)``; step ``j`` holds the standardised
    features of frame ``t - window + 1 + j`` and the standardised phi of frame
    ``t - window + j``; the output is the standardised phi of frame ``t``, read from the
    last step's hidden state.
    """

    arch = "lstm"

    def __init__(
        self,
        n_features: int = 5,
        hidden_size: int = DEFAULT_HIDDEN_SIZE,
        window: int = DEFAULT_WINDOW,
    ):
        super().__init__()
        self.n_features = int(n_features)
        self.hidden_size = int(hidden_size)
        self.window = int(window)
        self.lstm = nn.LSTM(self.n_features + 1, self.hidden_size, batch_first=True)
        self.head = nn.Linear(self.hidden_size, 1)

    @property
    def sizes(self) -> list[int]:
        return [self.n_features + 1, self.hidden_size, 1]

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out, _ = self.lstm(x)
        return self.head(out[:, -1, :])


_CLASSES: dict[str, type[MLP]] = {
    "linear": Linear,
    "one_layer": OneLayer,
    "proposed": Proposed,
    "deep": Deep,
}


def layer_sizes(arch: str, n_features: int, hidden_size: int = DEFAULT_HIDDEN_SIZE) -> list[int]:
    """The model-file ``layers`` list of ``arch`` for ``n_features`` inputs."""
    if arch == "lstm":
        return [n_features + 1, hidden_size, 1]
    if arch not in HIDDEN:
        raise ValueError(f"unknown arch {arch!r}; expected one of {sorted(ARCHS)}")
    return [n_features, *HIDDEN[arch], 1]


def build(arch: str, n_features: int = 5, **kw: Any) -> nn.Module:
    """Build an untrained model.

    ``kw``: ``negative_slope`` for the MLPs; ``hidden_size`` and ``window`` for ``lstm``.
    """
    if n_features < 1:
        raise ValueError(f"n_features must be >= 1, got {n_features}")
    if arch == "lstm":
        unknown = set(kw) - {"hidden_size", "window"}
        if unknown:
            raise ValueError(f"unknown option(s) for lstm: {sorted(unknown)}")
        return LSTMModel(n_features, **kw)
    if arch not in _CLASSES:
        raise ValueError(f"unknown arch {arch!r}; expected one of {sorted(ARCHS)}")
    unknown = set(kw) - {"negative_slope"}
    if unknown:
        raise ValueError(f"unknown option(s) for {arch}: {sorted(unknown)}")
    return _CLASSES[arch](n_features, **kw)


def model_tensors(model: nn.Module) -> dict[str, np.ndarray]:
    """The model's parameters as contiguous float32 numpy arrays, named as in the file."""
    return {
        k: np.ascontiguousarray(v.detach().to("cpu", torch.float32).numpy())
        for k, v in model.state_dict().items()
    }


def model_from_tensors(tensors: Mapping[str, np.ndarray], meta: Mapping[str, Any]) -> nn.Module:
    """Rebuild the torch module described by model-file ``(tensors, meta)``."""
    arch = meta["arch"]
    n_features = len(meta["features"])
    if arch == "lstm":
        model: nn.Module = LSTMModel(
            n_features, hidden_size=int(meta["hidden_size"]), window=int(meta["window"])
        )
    else:
        if list(meta["layers"]) != layer_sizes(arch, n_features):
            # Non-standard sizes are still loadable as a generic MLP.
            model = MLP(list(meta["layers"]), float(meta["negative_slope"]))
        else:
            model = build(arch, n_features, negative_slope=float(meta["negative_slope"]))
    state = {k: torch.from_numpy(np.array(v, dtype=np.float32)) for k, v in tensors.items()}
    model.load_state_dict(state, strict=True)
    model.eval()
    return model


def model_from_file(path: Any) -> tuple[nn.Module, dict[str, Any]]:
    """Load a model file into its torch module (eval mode, CPU) and return ``(model, meta)``."""
    from .modelfile import load_model_file

    tensors, meta = load_model_file(path)
    return model_from_tensors(tensors, meta), meta
