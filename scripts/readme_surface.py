"""Write the README's learned-surface section from a surface study's summary.json.

    python scripts/readme_surface.py docs/results/full/surface README.md "COMMAND"

COMMAND is the command line quoted in the section (the one that produced the summary). Every
figure in the section comes from the summary; none is typed in.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
from isotrack.surface_study import trained_on
from isotrack.viewer.server import VIEWER_SOLVER

HEADING = "## The learned surface (the default pipeline)"


def section(src: Path, cmd: str) -> str:
    s = json.loads((src / "summary.json").read_text())
    rows = s["rows"]
    t = s.get("training", {})
    feats = t.get("features", [])

    def mean(model, metric, sp):
        return np.mean([r[metric] for r in rows if r["spacing"] == sp and r["model"] == model])

    def per_seed(metric, sp):
        by: dict[str, list[float]] = {}
        for r in rows:
            if r["spacing"] == sp and r["model"].startswith("surface#"):
                by.setdefault(r["model"], []).append(r[metric])
        return [float(np.mean(v)) for v in by.values()]

    def spread(metric, sp):
        m = per_seed(metric, sp)
        return f"{np.mean(m):.3f} [{min(m):.3f}–{max(m):.3f}]"

    seeds = len({r["model"] for r in rows if r["model"].startswith("surface#")})
    L = [HEADING, "",
         f"`{cmd}` — the new pipeline: {len(feats)} translation- and scale-invariant neighbourhood "
         f"features → a {len(feats)}-64-32-1 network ({t.get('epochs')} epochs, lr {t.get('lr')} "
         f"{t.get('schedule')}, loss weighted toward the surface) → each particle's signed distance "
         "to the surface s_i / d → the splat (a union of discs, the outermost cut at their tangents, neighbouring shallow ones bridged) → "
         "isolines; trained on "
         + ", ".join(f"`{x}`" for x in dict.fromkeys(t.get("dataset_scenes") or ["train"])) + " at "
         f"d = 0.02 m ({trained_on(t)} frames), scored on every test scene at {len(s['spacings'])} spacings "
         "(WCSPH) beside the best constant and the "
         f"exact target through the same splat ({seeds} seeds, mean [min–max]; every "
         f"{s['frames']['scored_every']}th of the first {s['frames']['scored_of_first']} frames). "
         "This is the surface step of `isotrack reproduce`, run on its own; it runs the default "
         "physics (Wendland kernels). Details: [design.md §12](docs/design.md), the tables per scene in "
         f"[{src.as_posix()}/summary.md]({src.as_posix()}/summary.md).", "",
         "| d (m) | isoline distance (d): model | constant | exact | IoU: model | constant | exact |",
         "|---|---|---|---|---|---|---|"]
    for sp in s["spacings"]:
        L.append(f"| {sp:g} | {spread('mean_dist_mean_d', sp)} | {mean('constant', 'mean_dist_mean_d', sp):.3f} | "
                 f"{mean('exact', 'mean_dist_mean_d', sp):.3f} | {spread('iou_mean', sp)} | "
                 f"{mean('constant', 'iou_mean', sp):.4f} | {mean('exact', 'iou_mean', sp):.4f} |")
    r2 = s["r2_validation"]
    sps = s["spacings"]
    dm = np.mean([np.mean(per_seed("mean_dist_mean_d", sp)) for sp in sps])
    dc = np.mean([mean("constant", "mean_dist_mean_d", sp) for sp in sps])
    de = np.mean([mean("exact", "mean_dist_mean_d", sp) for sp in sps])
    verdict = (f"**Learning beats the constant here: the model's isolines are {dm:.3f} d from the truth on "
               f"average over the {len(sps)} spacings, {dc / dm:.1f}x closer than the best constant ({dc:.3f} d)"
               if dm < dc else
               f"**Learning does not beat the constant: the model's isolines are {dm:.3f} d from the truth, "
               f"the best constant's {dc:.3f} d")
    # The accuracy targets, each checked on every test scene at every spacing (the
    # seeds' mean of each).
    cases = sorted({(r["spacing"], r["scene"]) for r in rows})

    def case(model, metric, sp, sc):
        return float(np.mean([r[metric] for r in rows if (r["spacing"], r["scene"]) == (sp, sc)
                              and (r["model"] == model or model == "surface" and r["model"].startswith("surface#"))]))

    def worst(metric, pick):
        v = {c: case("surface", metric, *c) for c in cases}
        c = pick(v, key=v.get)
        return v[c], f"{c[1]} at {c[0]:g} m"

    (worst_d, at_d), (worst_iou, at_iou) = worst("mean_dist_mean_d", max), worst("iou_mean", min)
    gains = {c: case("constant", "mean_dist_mean_d", *c) / case("surface", "mean_dist_mean_d", *c) for c in cases}
    at_gain = min(gains, key=gains.get)
    worst_gain = gains[at_gain]
    n_ok_d = sum(case("surface", "mean_dist_mean_d", *c) <= 0.10 for c in cases)
    n_ok_iou = sum(case("surface", "iou_mean", *c) >= 0.98 for c in cases)
    checks = [(f"isoline distance ≤ 0.10 d on every scene at every spacing ({n_ok_d} of {len(cases)}; worst "
               f"{worst_d:.3f} d, {at_d})", worst_d <= 0.10),
              (f"IoU ≥ 0.98 on every scene at every spacing ({n_ok_iou} of {len(cases)}; worst {worst_iou:.3f}, "
               f"{at_iou})", worst_iou >= 0.98),
              (f"≥ 2x closer than the best constant on every scene (worst {worst_gain:.1f}x, {at_gain[1]} at "
               f"{at_gain[0]:g} m)", worst_gain >= 2),
              (f"validation R² ≥ 0.9 ({min(r2):.3f})", min(r2) >= 0.9)]
    met = [c for c, ok in checks if ok]
    missed = [c for c, ok in checks if not ok]
    L += ["", f"Validation R² of s_i / d (the dataset's rows: the particles with a partial "
          f"neighbourhood and those near them, design.md §12): {np.mean(r2):.3f} [{min(r2):.3f}–{max(r2):.3f}]. " + verdict
          + f"; the exact target through the same splat gives {de:.3f} d, so the model is "
          f"{dm / de:.1f}x short of what the pipeline allows.** Accuracy targets of the issue met: "
          + ("; ".join(met) or "none") + ". Missed: " + ("; ".join(missed) or "none") + ".", ""]
    every = s.get("other_solver_rows") or []
    for solver_key in dict.fromkeys(r["solver"] for r in every):
        other = [r for r in every if r["solver"] == solver_key]
        solver = solver_key.upper()
        sps_o = sorted({r["spacing"] for r in other})

        def on(model, metric, sp, rs=other):
            return float(np.mean([r[metric] for r in rs if r["spacing"] == sp
                                  and (r["model"] == model or model == "surface" and r["model"].startswith("surface#"))]))

        def each(model, metric, fmt=".3f", on=on, sps_o=sps_o):
            return " / ".join(f"{on(model, metric, sp):{fmt}}" for sp in sps_o)
        o_cases = sorted({(r["spacing"], r["scene"]) for r in other})
        o_gain = min(on("constant", "mean_dist_mean_d", sp, [r for r in other if r["scene"] == sc])
                     / on("surface", "mean_dist_mean_d", sp, [r for r in other if r["scene"] == sc])
                     for sp, sc in o_cases)
        wc = " / ".join(f"{np.mean(per_seed('mean_dist_mean_d', sp)):.3f}" for sp in sps_o)
        trained = solver_key in (t.get("dataset_solvers") or ["wcsph"])
        role = "the viewer's solver" if solver_key == VIEWER_SOLVER else "a large-step solver"
        L += [f"On {solver} frames ({role}; the model was {'' if trained else 'not '}trained on its frames), "
              + ("the same model" if len({r["model"] for r in other if r["model"].startswith("surface#")}) > 1
                 else "the built-in model (seed 0 alone)")
              + " at d = " + " / ".join(f"{sp:g}" for sp in sps_o)
              + f" m: isolines {each('surface', 'mean_dist_mean_d')} d from "
              f"the truth (WCSPH frames {wc}; "
              f"the constant {each('constant', 'mean_dist_mean_d')}, the exact target {each('exact', 'mean_dist_mean_d')}), "
              f"IoU {each('surface', 'iou_mean')}; at least {o_gain:.1f}x closer than the constant on every scene.", ""]
    return "\n".join(L) + "\n"


def main(argv: list[str]) -> int:
    src, readme, cmd = Path(argv[0]), Path(argv[1]), argv[2]
    block = section(src, cmd)
    text = readme.read_text()
    start = text.find(HEADING)
    if start >= 0:
        end = text.find("\n## ", start + 5)
        text = text[:start] + block + text[end + 1:]
    else:
        i = text.find("## Interactive viewer")
        text = text[:i] + block + "\n" + text[i:]
    readme.write_text(text)
    print(block)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
