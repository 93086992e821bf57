"""Shared fixtures: tiny scenes and runs made in the tests (nothing downloaded)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

TINY_SCENE = """
name = "tiny"
spacing = 0.04
frames = 8
[domain]
min = [0.0, 0.0]
max = [1.0, 0.6]
[[fluid]]
rect = { min = [0.0, 0.0], max = [0.3, 0.4] }
"""


@pytest.fixture
def tiny_scene(tmp_path) -> Path:
    p = tmp_path / "tiny.toml"
    p.write_text(TINY_SCENE)
    return p


def run_cli(*args, env=None, timeout=600):
    """Run the `isotrack` CLI in a subprocess; returns CompletedProcess (text)."""
    return subprocess.run([sys.executable, "-m", "isotrack.cli", *map(str, args)],
                          capture_output=True, text=True, env=env, timeout=timeout)
