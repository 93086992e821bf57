"""Wire protocol of the viewer: binary frames (server → client) and JSON commands (client → server).

Frames
------
Every simulation frame travels as one binary WebSocket message, little-endian, with every
array 4-byte aligned (so the browser can view it with ``Float32Array`` without copying)::

    offset  type        field
    0       4 bytes     magic  b"ISOT"
    4       u16         version (VERSION)
    6       u16         flags: bit 0 HAS_MODEL (φ̂ and the learned isoline were computed)
                               bit 1 VALUE_IS_PHI_HAT (per-particle value is φ̂, else φ)
                               bit 2 PAUSED
    8       u32         epoch (increments on every reset or scene switch)
    12      u32         frame (simulation frame index, 0 after a reset)
    16      u32         seq (frames sent on this connection, from 0)
    20      u32         reserved (0)
    24      f64         time (simulated seconds)
    32      u32         N (particles)
    36      u32         G  (ground-truth polylines)
    40      u32         GV (ground-truth vertices, all polylines together)
    44      u32         L  (learned polylines)
    48      u32         LV (learned vertices)
    52      6 × f32     milliseconds per stage: simulation, inference, reconstruction,
                        contouring (learned isoline), ground truth (φ_i, ZB grid and its
                        isoline), encoding (of the previous frame) — STAGES lists the names
                        in this order; 0 for a stage that did not run
    76      f32         RMSE of φ̂ against the ground-truth φ_i (metres; NaN without a model)
    80      body:
            f32 [N, 2]  positions (metres)
            f32 [N]     value per particle (φ̂ or φ, metres; see flags)
            u8  [N]     active flags (1 = pushed by the mouse drag in the last step),
                        zero-padded to a multiple of 4 bytes
            u32 [G+1]   ground-truth polyline offsets (vertex index where each starts; last = GV)
            f32 [GV, 2] ground-truth vertices (metres)
            u32 [L+1]   learned polyline offsets
            f32 [LV, 2] learned vertices (metres)

The frame is ``HEADER_SIZE + 13 N + pad + 4 (G + L + 2) + 8 (GV + LV)`` bytes.

Text messages
-------------
Server → client, JSON objects: ``{"type": "hello", ...}`` (scenes, models, state),
``{"type": "scene", ...}`` (epoch, domain, obstacles, parameters after a scene load or
reset), ``{"type": "state", ...}`` (scene, model, color, speed, paused after a command),
``{"type": "error", "message": ...}``.

Client → server, JSON objects of at most MAX_MESSAGE_BYTES bytes, validated by
:func:`parse_command`: ``drag {x, y}`` (metres), ``drag_end``, ``pause``, ``play``, ``step``,
``reset``, ``speed {value}`` (simulated seconds per wall-clock second, SPEED_RANGE),
``scene {name}``, ``model {name}``, ``color {by: "phi_hat" | "phi"}``.
"""

from __future__ import annotations

import json
import math
import struct
from dataclasses import dataclass, field

import numpy as np

MAGIC = b"ISOT"
VERSION = 1
HEADER = struct.Struct("<4sHHIIIIdIIIII6ff")
HEADER_SIZE = HEADER.size  # 80
STAGES = ("simulation", "inference", "reconstruction", "contouring", "ground_truth", "encode")

FLAG_HAS_MODEL = 1
FLAG_VALUE_IS_PHI_HAT = 2
FLAG_PAUSED = 4

MAX_MESSAGE_BYTES = 4096
SPEED_RANGE = (0.05, 4.0)
COLOR_CHOICES = ("phi_hat", "phi")
NO_MODEL = "none"


@dataclass
class Frame:
    """One decoded (or to-be-encoded) frame; arrays in metres, see the module docstring."""

    positions: np.ndarray  # (N, 2) float32
    values: np.ndarray  # (N,) float32
    active: np.ndarray  # (N,) uint8
    truth_lines: list[np.ndarray] = field(default_factory=list)  # (K, 2) each
    learned_lines: list[np.ndarray] = field(default_factory=list)
    epoch: int = 0
    frame: int = 0
    seq: int = 0
    time: float = 0.0
    flags: int = 0
    ms: tuple[float, ...] = (0.0,) * len(STAGES)
    rmse: float = math.nan


def _lines_arrays(lines: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    offsets = np.zeros(len(lines) + 1, dtype="<u4")
    if lines:
        offsets[1:] = np.cumsum([len(a) for a in lines])
        verts = np.concatenate([np.asarray(a, dtype="<f4").reshape(-1, 2) for a in lines])
    else:
        verts = np.zeros((0, 2), dtype="<f4")
    return offsets, verts


def encode_frame(f: Frame) -> bytes:
    """The binary message of `f` (layout in the module docstring)."""
    pos = np.ascontiguousarray(f.positions, dtype="<f4").reshape(-1, 2)
    n = pos.shape[0]
    val = np.ascontiguousarray(f.values, dtype="<f4").reshape(-1)
    act = np.ascontiguousarray(f.active, dtype=np.uint8).reshape(-1)
    if val.shape[0] != n or act.shape[0] != n:
        raise ValueError(f"values ({val.shape[0]}) and active ({act.shape[0]}) need {n} entries")
    go, gv = _lines_arrays(f.truth_lines)
    lo, lv = _lines_arrays(f.learned_lines)
    ms = tuple(float(m) for m in f.ms)
    if len(ms) != len(STAGES):
        raise ValueError(f"ms needs {len(STAGES)} stage times, got {len(ms)}")
    head = HEADER.pack(
        MAGIC, VERSION, f.flags & 0xFFFF, f.epoch & 0xFFFFFFFF, f.frame & 0xFFFFFFFF,
        f.seq & 0xFFFFFFFF, 0, float(f.time), n, len(f.truth_lines), gv.shape[0],
        len(f.learned_lines), lv.shape[0], *ms, float(f.rmse),
    )
    pad = b"\0" * (-n % 4)
    return b"".join(
        (head, pos.tobytes(), val.tobytes(), act.tobytes(), pad,
         go.tobytes(), gv.tobytes(), lo.tobytes(), lv.tobytes())
    )


def decode_frame(data: bytes) -> Frame:
    """Parse a binary frame; raises ValueError for a wrong magic, version or length."""
    if len(data) < HEADER_SIZE:
        raise ValueError(f"frame too short ({len(data)} bytes)")
    (magic, version, flags, epoch, frame, seq, _res, time, n, g, gv, nl, lv, *rest) = (
        HEADER.unpack_from(data, 0)
    )
    if magic != MAGIC:
        raise ValueError(f"bad magic {magic!r}")
    if version != VERSION:
        raise ValueError(f"unsupported frame version {version}")
    ms, rmse = tuple(rest[:-1]), rest[-1]
    expected = HEADER_SIZE + 13 * n + (-n % 4) + 4 * (g + nl + 2) + 8 * (gv + lv)
    if len(data) != expected:
        raise ValueError(f"frame has {len(data)} bytes, header implies {expected}")
    buf = memoryview(data)
    off = HEADER_SIZE

    def take(dtype: str, count: int) -> np.ndarray:
        nonlocal off
        a = np.frombuffer(buf, dtype=dtype, count=count, offset=off)
        off += a.nbytes
        return a

    pos = take("<f4", 2 * n).reshape(n, 2)
    val = take("<f4", n)
    act = take("u1", n)
    off += -n % 4

    def lines(count: int, nverts: int) -> list[np.ndarray]:
        offs = take("<u4", count + 1)
        verts = take("<f4", 2 * nverts).reshape(nverts, 2)
        if offs[-1] != nverts or (np.diff(offs.astype(np.int64)) < 0).any():
            raise ValueError("inconsistent polyline offsets")
        return [verts[offs[i] : offs[i + 1]] for i in range(count)]

    truth = lines(g, gv)
    learned = lines(nl, lv)
    return Frame(pos, val, act, truth, learned, epoch, frame, seq, time, flags, ms, rmse)


# --- client → server commands ------------------------------------------------------------


class CommandError(ValueError):
    """A client message that is not a valid command; the message goes back to the client."""


#: type → {field: kind}; kind "num" (finite int/float, not bool), "str" or "bool".
#: `layers`: whether the page shows the ground-truth isoline (hidden, the server skips it).
COMMANDS: dict[str, dict[str, str]] = {
    "drag": {"x": "num", "y": "num"},
    "drag_end": {},
    "pause": {},
    "play": {},
    "step": {},
    "reset": {},
    "speed": {"value": "num"},
    "scene": {"name": "str"},
    "model": {"name": "str"},
    "color": {"by": "str"},
    "layers": {"truth": "bool"},
}


def _reject_constant(name: str):
    raise CommandError(f"non-finite number {name} is not allowed")


def parse_command(
    text: str | bytes, scenes: list[str] | tuple[str, ...], models: list[str] | tuple[str, ...]
) -> dict:
    """Validate one client message and return it as a dict with typed fields.

    `scenes` and `models` are the names the server offers (models include NO_MODEL);
    nothing else is accepted for `scene` / `model`. Raises CommandError with a short reason.
    """
    if isinstance(text, bytes | bytearray):
        raise CommandError("binary messages are not accepted; send JSON text")
    if len(text.encode("utf-8", "surrogatepass")) > MAX_MESSAGE_BYTES:
        raise CommandError(f"message larger than {MAX_MESSAGE_BYTES} bytes")
    try:
        msg = json.loads(text, parse_constant=_reject_constant)
    except CommandError:
        raise
    except (json.JSONDecodeError, RecursionError, UnicodeError):
        raise CommandError("message is not valid JSON") from None
    if not isinstance(msg, dict):
        raise CommandError("message must be a JSON object")
    kind = msg.get("type")
    if not isinstance(kind, str) or kind not in COMMANDS:
        shown = kind if isinstance(kind, str) and len(kind) <= 40 else "?"
        raise CommandError(f"unknown message type {shown!r}; known: {', '.join(COMMANDS)}")
    spec = COMMANDS[kind]
    extra = sorted(k for k in msg if k != "type" and k not in spec)
    if extra:
        raise CommandError(f"{kind}: unexpected field(s) {', '.join(map(repr, extra[:5]))}")
    out: dict = {"type": kind}
    for name, want in spec.items():
        if name not in msg:
            raise CommandError(f"{kind}: missing field {name!r}")
        v = msg[name]
        if want == "num":
            if isinstance(v, bool) or not isinstance(v, int | float):
                raise CommandError(f"{kind}: field {name!r} must be a number")
            try:
                v = float(v)
            except OverflowError:
                v = math.inf
            if not math.isfinite(v):
                raise CommandError(f"{kind}: field {name!r} must be finite")
        elif want == "bool":
            if not isinstance(v, bool):
                raise CommandError(f"{kind}: field {name!r} must be true or false")
        elif not isinstance(v, str):
            raise CommandError(f"{kind}: field {name!r} must be a string")
        out[name] = v
    if kind == "speed" and not SPEED_RANGE[0] <= out["value"] <= SPEED_RANGE[1]:
        raise CommandError(f"speed: value must be in [{SPEED_RANGE[0]}, {SPEED_RANGE[1]}]")
    if kind == "scene" and out["name"] not in scenes:
        raise CommandError("scene: unknown scene name")
    if kind == "model" and out["name"] not in models:
        raise CommandError("model: unknown model name")
    if kind == "color" and out["by"] not in COLOR_CHOICES:
        raise CommandError(f"color: 'by' must be one of {', '.join(COLOR_CHOICES)}")
    return out
