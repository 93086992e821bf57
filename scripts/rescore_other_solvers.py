"""Re-score the large-step solvers' sections of the committed learned-surface study
(`docs/results/full/surface`) on frames of the current solvers, without rerunning the rest of
the study: the committed model files (the seeds whose files are in the repository) and the
stored baselines (the constant's value and both offsets, from `summary.json`), scored on new
runs of the test scenes at the study's spacings (`surface_study.other_solver_rows`, as the
study scores them). The named solvers' rows are replaced, the others' kept. Rewrites
`summary.json` and `summary.md` and the report's section of them (`index.md`, `index.html`),
atomically.

    python scripts/rescore_other_solvers.py [--solvers pbf,flip] [RUNS_DIR]
    # RUNS_DIR: where the runs go (default: a temporary directory)
"""

import argparse
import json
import tempfile
from pathlib import Path

from isotrack import surface_study as ss
from isotrack.atomic import atomic_write_text
from isotrack.evaluate import constant_predictor, exact_surface_predictor, model_predictor
from isotrack.reproduce import PRESETS, refresh_surface_section

SDIR = Path(__file__).resolve().parent.parent / "docs" / "results" / "full" / "surface"


def main(runs: Path, solvers: tuple[str, ...]) -> None:
    P = PRESETS["full"]
    summary = json.loads((SDIR / "summary.json").read_text())
    b = summary["baselines"]
    const = constant_predictor(b["constant"]["value_d"], offset_c=b["constant"]["offset_c_d"],
                               target="surface_distance")
    exact = exact_surface_predictor(offset_c=b["exact"]["offset_c_d"])
    models = {s: SDIR / "models" / (f"{ss.MODEL}.safetensors" if s == 0 else f"seed{s}/{ss.MODEL}.safetensors")
              for s in range(P.seeds)}
    models = {s: p for s, p in models.items() if p.exists()}
    preds = [const, exact] + [model_predictor(f"{ss.MODEL}#{s}", p) for s, p in models.items()]
    new = ss.other_solver_rows(runs, preds, P, solvers=solvers)
    kept = [r for r in summary.get("other_solver_rows") or [] if r["solver"] not in solvers]
    order = {s: i for i, s in enumerate(ss.OTHER_SOLVERS)}
    summary["other_solver_rows"] = sorted(kept + new, key=lambda r: order.get(r["solver"], len(order)))
    atomic_write_text(SDIR / "summary.json", json.dumps(summary, indent=1))
    atomic_write_text(SDIR / "summary.md", ss.summary_markdown(summary))
    refresh_surface_section(SDIR.parent)


def solver_list(text: str) -> tuple[str, ...]:
    names = tuple(s.strip() for s in text.split(",") if s.strip())
    bad = [s for s in names if s not in ss.OTHER_SOLVERS]
    if not names or bad:
        raise argparse.ArgumentTypeError(f"solvers must be among {', '.join(ss.OTHER_SOLVERS)}, got {text!r}")
    return names


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--solvers", type=solver_list, default=ss.OTHER_SOLVERS,
                    help=f"comma-separated (default {','.join(ss.OTHER_SOLVERS)})")
    ap.add_argument("runs", type=Path, nargs="?", default=None)
    args = ap.parse_args()
    if args.runs is not None:
        main(args.runs, args.solvers)
    else:
        with tempfile.TemporaryDirectory() as tmp:
            main(Path(tmp), args.solvers)
