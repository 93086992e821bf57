"""Built-in scenes (TOML files shipped with the package) and scene lookup."""

from __future__ import annotations

from pathlib import Path

SCENE_DIR = Path(__file__).parent
#: Scenes used to evaluate models; never used for training.
TEST_SCENES = ("pool_mouse", "dam_break", "falling_water", "bunny", "double_dam_break")
#: `train` is the paper's; the learned surface (design.md §12) also trains on `train_columns`
#: and `train_drops`, which start from unjittered lattices as the test scenes do.
TRAIN_SCENES = ("train", "train_columns", "train_drops")


#: The kernels of `[physics] kernel` (crates/isotrack-core/src/scene.rs): "wendland", the
#: default, settles at rest; "muller" is the paper's, kept bit-identical for the study.
KERNELS = ("wendland", "muller")
#: The solvers of `[physics] solver`: "wcsph", the default (weakly compressible SPH), "pbf"
#: (position-based fluids, a few substeps per displayed frame; needs "wendland") and "flip"
#: (FLIP: one grid pressure projection a step, a few steps per displayed frame).
SOLVERS = ("wcsph", "pbf", "flip")


def with_kernel(text: str, kernel: str | None) -> str:
    """The scene text with `[physics] kernel` set to `kernel` (None: unchanged)."""
    return _with_physics(text, "kernel", kernel, KERNELS)


def with_solver(text: str, solver: str | None) -> str:
    """The scene text with `[physics] solver` set to `solver` (None: unchanged)."""
    return _with_physics(text, "solver", solver, SOLVERS)


def _with_physics(text: str, key: str, value: str | None, allowed: tuple[str, ...]) -> str:
    """The scene text with the string `[physics] key` set to `value` (None: unchanged)."""
    if value is None:
        return text
    if value not in allowed:
        raise ValueError(f"unknown {key} {value!r}; choose from {', '.join(allowed)}")
    lines = text.splitlines()
    for i, line in enumerate(lines):
        if line.split("#")[0].strip() == "[physics]":
            j = i + 1
            while j < len(lines) and not lines[j].lstrip().startswith("["):
                if lines[j].split("=")[0].strip() == key:
                    del lines[j]
                    continue
                j += 1
            lines.insert(i + 1, f'{key} = "{value}"')
            return "\n".join(lines) + "\n"
    return text.rstrip("\n") + f'\n\n[physics]\n{key} = "{value}"\n'


def builtin_names() -> list[str]:
    """Names of the built-in scenes, sorted."""
    return sorted(p.stem for p in SCENE_DIR.glob("*.toml"))


def scene_text(scene: str | Path) -> str:
    """TOML text of a built-in scene name or a path to a TOML file."""
    s = str(scene)
    if s in builtin_names():
        return (SCENE_DIR / f"{s}.toml").read_text()
    p = Path(s)
    if p.suffix == ".toml" or p.exists():
        if not p.is_file():
            raise FileNotFoundError(f"scene file not found: {p}")
        return p.read_text()
    raise ValueError(f"unknown scene {s!r}; built-in scenes: {', '.join(builtin_names())}")
