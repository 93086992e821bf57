"""Re-score the PBF section of the committed learned-surface study (`docs/results/full/surface`)
on frames of the current PBF solver, without rerunning the rest of the study: the committed
model files (the seeds whose files are in the repository) and the stored baselines (the
constant's value and both offsets, from `summary.json`), scored on new PBF runs of the test
scenes at the study's spacings (`surface_study.other_solver_rows`, as the study scores them). Rewrites `summary.json`
and `summary.md` (atomically).

    python scripts/rescore_pbf.py [RUNS_DIR]     # RUNS_DIR: where the PBF runs go (a temp dir)
"""

import json
import sys
import tempfile
from pathlib import Path

from isotrack import surface_study as ss
from isotrack.atomic import atomic_write_text
from isotrack.evaluate import constant_predictor, exact_surface_predictor, model_predictor
from isotrack.reproduce import PRESETS

SDIR = Path(__file__).resolve().parent.parent / "docs" / "results" / "full" / "surface"


def main(runs: Path) -> None:
    P = PRESETS["full"]
    summary = json.loads((SDIR / "summary.json").read_text())
    b = summary["baselines"]
    const = constant_predictor(b["constant"]["value_d"], offset_c=b["constant"]["offset_c_d"],
                               target="surface_distance")
    exact = exact_surface_predictor(offset_c=b["exact"]["offset_c_d"])
    models = {s: SDIR / "models" / (f"{ss.MODEL}.safetensors" if s == 0 else f"seed{s}/{ss.MODEL}.safetensors")
              for s in range(P.seeds)}
    models = {s: p for s, p in models.items() if p.exists()}
    preds = [const, exact] + [model_predictor(f"{ss.MODEL}#{s}" if len(models) > 1 else ss.MODEL, p)
                              for s, p in models.items()]
    summary["other_solver_rows"] = ss.other_solver_rows(runs, preds, P)
    atomic_write_text(SDIR / "summary.json", json.dumps(summary, indent=1))
    atomic_write_text(SDIR / "summary.md", ss.summary_markdown(summary))


if __name__ == "__main__":
    if len(sys.argv) > 1:
        main(Path(sys.argv[1]))
    else:
        with tempfile.TemporaryDirectory() as tmp:
            main(Path(tmp))
