"""Re-score the PBF section of the committed learned-surface study (`docs/results/full/surface`)
on frames of the current PBF solver, without rerunning the rest of the study: the committed
model files (the seeds whose files are in the repository) and the stored baselines (the
constant's value and both offsets, from `summary.json`), scored on new PBF runs of the test
scenes at the study's spacing, exactly as `surface_study` scores them. Rewrites `summary.json`
and `summary.md` (atomically).

    python scripts/rescore_pbf.py [RUNS_DIR]     # RUNS_DIR: where the PBF runs go (a temp dir)
"""

import json
import sys
import tempfile
import warnings
from pathlib import Path

from isotrack import surface_study as ss
from isotrack.atomic import atomic_write_text
from isotrack.evaluate import constant_predictor, ensure_run, exact_surface_predictor, model_predictor, scene_metrics
from isotrack.reproduce import PRESETS
from isotrack.scenes import TEST_SCENES
from isotrack.tracker import SolverMismatchWarning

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
    rows = []
    for scene in TEST_SCENES:
        run = ensure_run(scene, runs, P.test_frames, False, kernel="wendland", spacing=ss.OTHER_SPACING,
                         solver=ss.OTHER_SOLVER)
        preds = [const, exact] + [model_predictor(f"{ss.MODEL}#{s}" if len(models) > 1 else ss.MODEL, p)
                                  for s, p in models.items()]
        with warnings.catch_warnings():  # trained on WCSPH frames, scored on these on purpose
            warnings.simplefilter("ignore", SolverMismatchWarning)
            for r in scene_metrics(run, preds, P.seed_eval_frames, P.seed_eval_stride):
                rows.append({"spacing": ss.OTHER_SPACING, "solver": ss.OTHER_SOLVER, **r})
        print(f"scored {scene} on {ss.OTHER_SOLVER} frames", flush=True)
    summary["other_solver_rows"] = rows
    atomic_write_text(SDIR / "summary.json", json.dumps(summary, indent=1))
    atomic_write_text(SDIR / "summary.md", ss.summary_markdown(summary))


if __name__ == "__main__":
    if len(sys.argv) > 1:
        main(Path(sys.argv[1]))
    else:
        with tempfile.TemporaryDirectory() as tmp:
            main(Path(tmp))
