"""The one command-line interface: `isotrack <command>`. Every command has `--help`;
errors print one line `isotrack: error: ...` and exit non-zero, without a traceback."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .cliargs import (  # noqa: E402
    CliError,
    Parser,
    int_list,
    nonneg_int,
    path_list,
    positive_float,
    positive_int,
    str_list,
)
from .dataset import DEFAULT_PRESET, PRESETS  # noqa: E402
from .scenes import SOLVERS
from .tracker import DX_FACTOR


def cmd_scenes(args) -> int:
    from . import Simulation
    from .scenes import TEST_SCENES, builtin_names

    for name in builtin_names():
        sim = Simulation.from_scene(name)
        role = "test" if name in TEST_SCENES else "train"
        print(f"{name:18s} {role:5s} {len(sim):6d} particles  d = {sim.params.d:.4f} m  "
              f"{sim.scene_frames} frames")
    return 0


def cmd_simulate(args) -> int:
    from .simulate import Interrupted, simulate_to_h5

    try:
        out = simulate_to_h5(
            args.scene, args.out, frames=args.frames, spacing=args.spacing, seed=args.seed,
            force=args.force, resume=args.resume, progress=not args.quiet, kernel=args.kernel,
            solver=args.solver,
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


def cmd_dataset(args) -> int:
    from .dataset import build_dataset
    from .evaluate import ensure_run

    runs_dir = args.runs_dir or args.out.parent / "runs"
    sims = [ensure_run(s, runs_dir, args.frames or _scene_frames(s), not args.quiet, args.seed)
            for s in args.scenes]
    info = build_dataset(sims, args.out, split=args.split, val_fraction=args.val_fraction,
                         seed=args.seed, block_frames=args.block_frames, preset=args.preset)
    print(f"wrote {args.out}: {info['samples']} samples ({info['n_train']} train, "
          f"{info['n_val']} validation)")
    return 0


def _scene_frames(scene: str) -> int:
    from . import Simulation

    return Simulation.from_scene(scene).scene_frames


def cmd_features(args) -> int:
    from .features import feature_study

    res = feature_study(args.dataset, args.out, max_rows=args.max_rows)
    for v in res["files"].values():
        print(f"wrote {v}")
    return 0


def cmd_train(args) -> int:
    from . import modelfile
    from .dataset import FEATURE_NAMES, dataset_info, feature_columns

    # The dataset and the feature names first, without PyTorch (whose import takes seconds):
    # a bad input fails at once. `train` checks them again, as it does for any caller.
    info = dataset_info(args.data)
    if args.features is not None:
        feature_columns(list(args.features), info.get("feature_names", list(FEATURE_NAMES)))
    from .evaluate import fit_offset, model_predictor
    from .train import train

    summary = train(args.model, args.data, args.out, epochs=args.epochs, lr=args.lr, schedule=args.schedule,
                    batch_size=args.batch_size, patience=args.patience, features=args.features,
                    device=args.device, seed=args.seed, resume=args.resume,
                    hidden_size=args.hidden_size, max_samples=args.max_samples,
                    progress=not args.quiet)
    if not args.no_offset:
        import json

        import h5py

        with h5py.File(args.data, "r") as f:
            runs = [Path(p) for p in json.loads(f.attrs["source_files"])]
        runs = [r for r in runs if r.is_file()]
        if not runs:
            raise CliError("cannot fit the offset c: the dataset's simulation files are gone "
                           "(rebuild the dataset, or pass --no-offset)")
        with h5py.File(runs[0], "r") as f:
            d = float(f.attrs["d"])
        pred = model_predictor(args.model, args.out)
        c = fit_offset(runs[:1], pred.predict, d, target=pred.target)
        modelfile.set_offset(args.out, c)
        c_d = c if pred.target == "surface_distance" else c / d  # the surface's offset is in d
        print(f"offset c = {c_d:+.3f} d (fitted on training frames)")
    print(f"wrote {args.out} ({args.out.stat().st_size} bytes); "
          f"val loss ({summary['loss_kind']}) {summary.get('val_loss', float('nan')):.4g}")
    return 0


def cmd_ablation(args) -> int:
    from .train import ablation

    res = ablation(args.data, args.out, epochs=args.epochs, lr=args.lr, device=args.device,
                   max_samples=args.max_samples, progress=not args.quiet, resume=args.resume)
    for v in res["files"].values():
        print(f"wrote {v}")
    return 0


def cmd_export(args) -> int:
    if args.format != "onnx":
        raise CliError(f"unknown export format {args.format!r}; supported: onnx")
    from .onnx_export import export_onnx

    out = args.out or args.model.with_suffix(".onnx")
    export_onnx(args.model, out, opset=args.opset)
    print(f"wrote {out}")
    return 0


def cmd_evaluate(args) -> int:
    from .evaluate import evaluate

    rows = evaluate(args.models, args.scenes, args.out, runs_dir=args.runs_dir,
                    frames=args.frames, progress=not args.quiet, train_runs=args.train_runs,
                    baselines=not args.no_baselines)
    from .evaluate import summary_markdown

    print(summary_markdown(rows))
    print(f"wrote {args.out / 'summary.md'}")
    return 0


def cmd_reproduce(args) -> int:
    from .reproduce import reproduce

    preset = "tiny" if args.tiny else "quick" if args.quick else "full"
    report = reproduce(args.out, preset=preset, progress=not args.quiet, device=args.device)
    print(f"report: {report} (and {report.with_suffix('.html')})")
    return 0


def build_parser() -> argparse.ArgumentParser:
    from . import __version__

    ap = Parser(
        prog="isotrack",
        description="Real-time isoline tracking for particle-based fluids (SPH + learned level set).",
    )
    ap.add_argument("--version", action="version", version=f"isotrack {__version__}")
    sub = ap.add_subparsers(dest="command", metavar="COMMAND", required=True)

    p = sub.add_parser("scenes", help="list the built-in scenes")
    p.set_defaults(func=cmd_scenes)

    p = sub.add_parser("simulate", help="simulate a scene and write every frame to HDF5")
    p.add_argument("scene", help="built-in scene name or path to a scene TOML file")
    p.add_argument("--frames", type=positive_int, default=None,
                   help="frames to write, frame 0 being the initial state (default: the scene's)")
    p.add_argument("--out", type=Path, required=True, help="output .h5 file")
    p.add_argument("--spacing", type=positive_float, default=None,
                   help="particle spacing d in metres (overrides the scene's resolution)")
    p.add_argument("--kernel", choices=["wendland", "muller"], default=None,
                   help="override the scene's [physics] kernel (default: the scene's, wendland)")
    p.add_argument("--solver", choices=list(SOLVERS), default=None,
                   help="override the scene's [physics] solver (default: the scene's, wcsph; "
                        "pbf and flip take a few steps per frame, for real time)")
    p.add_argument("--seed", type=nonneg_int, default=0, help="random seed (jitter)")
    p.add_argument("--force", action="store_true", help="overwrite an existing output file")
    p.add_argument("--resume", action="store_true", help="continue an interrupted run")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_simulate)

    p = sub.add_parser("render", help="draw frames of a run: particles by φ and the ZB isoline")
    p.add_argument("run", type=Path, help="simulation .h5 file")
    p.add_argument("--frames", type=int_list, default=None, help="frame indices, e.g. 0,100,200")
    p.add_argument("--out", type=Path, required=True, help="output directory")
    p.add_argument("--animate", action="store_true", help="also write an animated GIF of the run")
    p.add_argument("--dx", type=positive_float, default=DX_FACTOR,
                   help=f"grid spacing for the isoline in units of d (default {DX_FACTOR}; "
                        "0.25 is the reference grid)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_render)

    p = sub.add_parser("export-vtk", help="write a run as VTK files plus a .pvd series (ParaView)")
    p.add_argument("run", type=Path, help="simulation .h5 file")
    p.add_argument("--out", type=Path, required=True, help="output directory")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_export_vtk)

    p = sub.add_parser("dataset", help="build the per-particle dataset (paper: x, y, p, rho, N -> phi; "
                                          "surface: invariant features -> s/d)")
    p.add_argument("--scenes", type=str_list, default=["train"], help="training scenes")
    p.add_argument("--out", type=Path, required=True, help="output dataset .h5")
    p.add_argument("--frames", type=positive_int, default=None, help="frames per scene")
    p.add_argument("--split", choices=["blocks", "random"], default="blocks",
                   help="validation split: contiguous frame blocks (default) or per sample")
    p.add_argument("--val-fraction", type=float, default=0.3)
    p.add_argument("--block-frames", type=positive_int, default=50)
    p.add_argument("--preset", choices=sorted(PRESETS), default=DEFAULT_PRESET,
                   help="features and target: 'paper' (x, y, p, rho, N -> phi_i, m) or 'surface' "
                        "(invariant neighbourhood features -> signed distance to the surface, d; the "
                        f"default: {DEFAULT_PRESET})")
    p.add_argument("--seed", type=nonneg_int, default=0)
    p.add_argument("--runs-dir", type=Path, default=None,
                   help="where the simulation files go (default: OUT's folder/runs)")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=cmd_dataset)

    p = sub.add_parser("features", help="feature correlation heat map and statistics")
    p.add_argument("dataset", type=Path)
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--max-rows", type=positive_int, default=2_000_000)
    p.set_defaults(func=cmd_features)

    p = sub.add_parser("train", help="train a model and write its model file")
    p.add_argument("--model", choices=["linear", "one_layer", "proposed", "deep", "lstm"],
                   default="proposed")
    p.add_argument("--data", type=Path, required=True, help="dataset .h5")
    p.add_argument("--out", type=Path, required=True, help="model .safetensors")
    p.add_argument("--epochs", type=positive_int, default=200)
    p.add_argument("--lr", type=positive_float, default=1e-4)
    p.add_argument("--batch-size", type=positive_int, default=4096)
    p.add_argument("--patience", type=positive_int, default=20)
    p.add_argument("--features", type=str_list, default=None, help="e.g. x,y,p,rho,N")
    p.add_argument("--device", default="auto", help="auto (CUDA when available), cpu, cuda")
    p.add_argument("--seed", type=nonneg_int, default=0)
    p.add_argument("--hidden-size", type=positive_int, default=1000, help="LSTM hidden size")
    p.add_argument("--max-samples", type=positive_int, default=None)
    p.add_argument("--resume", action="store_true", help="continue from the checkpoint")
    p.add_argument("--schedule", choices=["constant", "cosine"], default=None,
                   help="learning rate over the epochs (default by the dataset's preset: constant "
                        "for paper, cosine for surface)")
    p.add_argument("--no-offset", action="store_true", help="skip fitting the offset c")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=cmd_train)

    p = sub.add_parser("ablation", help="retrain the proposed model without each feature")
    p.add_argument("--data", type=Path, required=True)
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--epochs", type=positive_int, default=200)
    p.add_argument("--lr", type=positive_float, default=1e-4)
    p.add_argument("--max-samples", type=positive_int, default=None)
    p.add_argument("--device", default="auto")
    p.add_argument("--resume", action="store_true")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=cmd_ablation)

    p = sub.add_parser("export", help="export a model for middleware (ONNX)")
    p.add_argument("model", type=Path, help="model .safetensors")
    p.add_argument("--format", default="onnx")
    p.add_argument("--out", type=Path, default=None)
    p.add_argument("--opset", type=positive_int, default=15)
    p.set_defaults(func=cmd_export)

    p = sub.add_parser("evaluate", help="learned vs ground-truth isolines on test scenes")
    p.add_argument("--models", type=Path, required=True, help="directory of model files")
    p.add_argument("--scenes", type=str_list,
                   default=["pool_mouse", "dam_break", "falling_water", "bunny",
                            "double_dam_break"])
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--frames", type=positive_int, default=600)
    p.add_argument("--runs-dir", type=Path, default=None)
    p.add_argument("--train-runs", type=path_list, default=None,
                   help="training simulation files to fit the constant and exact baselines on "
                        "(default: those of the models' dataset)")
    p.add_argument("--no-baselines", action="store_true",
                   help="leave out the constant and exact baseline rows")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=cmd_evaluate)

    p = sub.add_parser("reproduce", help="the whole study end to end into a report")
    p.add_argument("--out", type=Path, required=True)
    g = p.add_mutually_exclusive_group()
    g.add_argument("--quick", action="store_true", help="reduced scale (under 15 minutes)")
    g.add_argument("--tiny", action="store_true", help="a few frames and epochs (tests)")
    p.add_argument("--device", default="auto")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=cmd_reproduce)

    for register in _EXTRA:
        register(sub)
    return ap


#: Commands registered by other modules (`register(subparsers)` functions).
from .bench import register as _register_bench  # noqa: E402
from .demo import register as _register_demo  # noqa: E402
from .viewer.measure import register as _register_measure  # noqa: E402
from .viewer.server import register as _register_view  # noqa: E402

_EXTRA: list = [_register_view, _register_measure, _register_bench, _register_demo]


def main(argv: list[str] | None = None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    from .atomic import stop_on_signals

    try:
        with stop_on_signals():  # SIGTERM unwinds like Ctrl-C: temporary files are removed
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
