"""Argument types and the parser class of the one CLI (`isotrack <command>`), in a module of
their own so every command module registers its subcommand without importing `cli`."""

from __future__ import annotations

import argparse
from pathlib import Path


class CliError(Exception):
    """A user-facing error with a one-line message."""


class Parser(argparse.ArgumentParser):
    """argparse with the CLI's error format: one line `isotrack: error: ...`, exit 2 (the
    usage text stays available through --help)."""

    def error(self, message: str):
        sub = self.prog.removeprefix("isotrack").strip()
        where = f"{sub}: " if sub else ""
        hint = f" (see isotrack {sub + ' ' if sub else ''}--help)"
        self.exit(2, f"isotrack: error: {where}{message}{hint}\n")


def int_at_least(lo: int, what: str):
    """An argparse type: an integer >= lo, with the CLI's one-line error."""

    def parse(s: str) -> int:
        try:
            v = int(s)
        except ValueError:
            v = lo - 1
        if v < lo:
            raise argparse.ArgumentTypeError(f"expected a {what} integer, got {s!r}")
        return v

    return parse


positive_int = int_at_least(1, "positive")
nonneg_int = int_at_least(0, "non-negative")


def positive_float(s: str) -> float:
    try:
        v = float(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive number, got {s!r}") from None
    if not (v > 0 and v < float("inf")):
        raise argparse.ArgumentTypeError(f"expected a positive number, got {s!r}")
    return v


def int_list(s: str) -> list[int]:
    try:
        v = [int(x) for x in s.split(",") if x.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers, got {s!r}") from None
    if not v or any(x < 0 for x in v):
        raise argparse.ArgumentTypeError(f"expected comma-separated non-negative integers, got {s!r}")
    return v


def path_list(s: str) -> list[Path]:
    paths = [Path(p) for p in str_list(s)]
    missing = [str(p) for p in paths if not p.is_file()]
    if missing:
        raise argparse.ArgumentTypeError(f"file(s) not found: {', '.join(missing)}")
    return paths


def str_list(s: str) -> list[str]:
    v = [x.strip() for x in s.split(",") if x.strip()]
    if not v:
        raise argparse.ArgumentTypeError("expected a comma-separated list")
    return v


# --- commands ---------------------------------------------------------------------------


def spacing_list(s: str) -> list[float | None]:
    """Comma-separated particle spacings in metres; `default` stands for the scene's own."""
    out: list[float | None] = []
    for item in s.split(","):
        item = item.strip()
        if item == "default":
            out.append(None)
            continue
        try:
            out.append(positive_float(item))
        except argparse.ArgumentTypeError:
            raise argparse.ArgumentTypeError(
                f"expected comma-separated positive spacings (m) or 'default', got {s!r}") from None
    return out
