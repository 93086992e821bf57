"""`make demo`: simulate every built-in scene, draw a few frames of each (particles by
density, and by φ_i with the ground-truth isoline), then run the quick reproduction and say
where the report is and how to start the viewer."""

from __future__ import annotations

import sys
from pathlib import Path


def register(subparsers) -> None:
    """Add `isotrack demo` to the CLI (cli.py's `_EXTRA`)."""
    from .cliargs import positive_int

    p = subparsers.add_parser("demo", help="simulate and draw every built-in scene, then the "
                                           "quick reproduction (what `make demo` runs)")
    p.add_argument("--out", type=Path, default=Path("demo"))
    p.add_argument("--frames", type=positive_int, default=120)
    p.add_argument("--no-report", action="store_true", help="skip the quick reproduction")
    p.set_defaults(func=run_demo)


def run_demo(args) -> int:
    from .evaluate import ensure_run
    from .render import render_run
    from .scenes import builtin_names

    out = args.out
    for scene in builtin_names():
        run = ensure_run(scene, out / "runs", args.frames, progress=True)
        ks = [0, args.frames // 2, args.frames - 1]
        render_run(run, out / "density", frames=ks, color_by="density", progress=False)
        for p in render_run(run, out / "isolines", frames=ks, progress=False):
            print(f"wrote {p}")
    if not args.no_report:
        from .reproduce import reproduce

        report = reproduce(out / "report", preset="quick")
        print(f"\nreport: {report}  (open {report.with_suffix('.html')} in a browser)")
    print("\nstart the interactive viewer (the built-in learned surface) with:\n"
          "  .venv/bin/isotrack view --scene pool_mouse\n"
          "or with the paper's model of this reproduction:\n  .venv/bin/isotrack view --scene pool_mouse "
          f"--model {out / 'report' / 'models' / 'proposed.safetensors'}")
    return 0


if __name__ == "__main__":
    from .cli import main

    sys.exit(main(["demo", *sys.argv[1:]]))
