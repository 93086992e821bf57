"""The one command-line interface: `isotrack <command>`. Every command has `--help`;
errors print one line `isotrack: error: ...` and exit non-zero, without a traceback."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


class CliError(Exception):
    """A user-facing error with a one-line message."""


def _positive_int(s: str) -> int:
    try:
        v = int(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {s!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {s!r}")
    return v


def _nonneg_int(s: str) -> int:
    try:
        v = int(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a non-negative integer, got {s!r}") from None
    if v < 0:
        raise argparse.ArgumentTypeError(f"expected a non-negative integer, got {s!r}")
    return v


def _positive_float(s: str) -> float:
    try:
        v = float(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive number, got {s!r}") from None
    if not (v > 0 and v < float("inf")):
        raise argparse.ArgumentTypeError(f"expected a positive number, got {s!r}")
    return v


def _int_list(s: str) -> list[int]:
    try:
        v = [int(x) for x in s.split(",") if x.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers, got {s!r}") from None
    if not v or any(x < 0 for x in v):
        raise argparse.ArgumentTypeError(f"expected comma-separated non-negative integers, got {s!r}")
    return v


def _str_list(s: str) -> list[str]:
    v = [x.strip() for x in s.split(",") if x.strip()]
    if not v:
        raise argparse.ArgumentTypeError("expected a comma-separated list")
    return v


# --- commands ---------------------------------------------------------------------------


def cmd_scenes(args) -> int:
    from . import Simulation
    from .scenes import TEST_SCENES, builtin_names

    for name in builtin_names():
        sim = Simulation.from_scene(name)
        role = "test" if name in TEST_SCENES else "train"
        print(f"{name:18s} {role:5s} {len(sim):6d} particles  d = {sim.params['d']:.4f} m  "
              f"{sim.scene_frames} frames")
    return 0


def cmd_simulate(args) -> int:
    from .simulate import Interrupted, simulate_to_h5

    try:
        out = simulate_to_h5(
            args.scene, args.out, frames=args.frames, spacing=args.spacing, seed=args.seed,
            force=args.force, resume=args.resume, progress=not args.quiet,
        )
    except Interrupted as e:
        print(f"isotrack: {e}", file=sys.stderr)
        return 130
    print(f"wrote {out}")
    return 0


def cmd_render(args) -> int:
    from .render import render_run

    written = render_run(args.run, args.out, frames=args.frames, animate=args.animate,
                         dx_factor=args.dx, progress=not args.quiet)
    for w in written:
        print(f"wrote {w}")
    return 0


def cmd_export_vtk(args) -> int:
    from .vtk import export_vtk

    pvd = export_vtk(args.run, args.out, progress=not args.quiet)
    print(f"wrote {pvd}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    from . import __version__

    ap = argparse.ArgumentParser(
        prog="isotrack",
        description="Real-time isoline tracking for particle-based fluids (SPH + learned level set).",
    )
    ap.add_argument("--version", action="version", version=f"isotrack {__version__}")
    sub = ap.add_subparsers(dest="command", metavar="COMMAND", required=True)

    p = sub.add_parser("scenes", help="list the built-in scenes")
    p.set_defaults(func=cmd_scenes)

    p = sub.add_parser("simulate", help="simulate a scene and write every frame to HDF5")
    p.add_argument("scene", help="built-in scene name or path to a scene TOML file")
    p.add_argument("--frames", type=_positive_int, default=None,
                   help="frames to write, frame 0 being the initial state (default: the scene's)")
    p.add_argument("--out", type=Path, required=True, help="output .h5 file")
    p.add_argument("--spacing", type=_positive_float, default=None,
                   help="particle spacing d in metres (overrides the scene's resolution)")
    p.add_argument("--seed", type=_nonneg_int, default=0, help="random seed (jitter)")
    p.add_argument("--force", action="store_true", help="overwrite an existing output file")
    p.add_argument("--resume", action="store_true", help="continue an interrupted run")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_simulate)

    p = sub.add_parser("render", help="draw frames of a run: particles by φ and the ZB isoline")
    p.add_argument("run", type=Path, help="simulation .h5 file")
    p.add_argument("--frames", type=_int_list, default=None, help="frame indices, e.g. 0,100,200")
    p.add_argument("--out", type=Path, required=True, help="output directory")
    p.add_argument("--animate", action="store_true", help="also write an animated GIF of the run")
    p.add_argument("--dx", type=_positive_float, default=0.25,
                   help="grid spacing for the isoline in units of d (default 0.25)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_render)

    p = sub.add_parser("export-vtk", help="write a run as VTK files plus a .pvd series (ParaView)")
    p.add_argument("run", type=Path, help="simulation .h5 file")
    p.add_argument("--out", type=Path, required=True, help="output directory")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_export_vtk)

    for register in _EXTRA:
        register(sub)
    return ap


#: Commands registered by other modules (`register(subparsers)` functions).
_EXTRA: list = []


def main(argv: list[str] | None = None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("isotrack: interrupted", file=sys.stderr)
        return 130
    except (CliError, ValueError, TypeError, FileNotFoundError, FileExistsError,
            IsADirectoryError, PermissionError, NotADirectoryError, OSError, RuntimeError) as e:
        msg = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        if isinstance(e, PermissionError | FileNotFoundError) and e.filename and str(e.filename) not in msg:
            msg = f"{msg}: {e.filename}"
        print(f"isotrack: error: {msg}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
