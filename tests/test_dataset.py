"""Tests of isotrack.dataset and isotrack.features (tiny HDF5 files made here)."""

from __future__ import annotations

import json
from functools import partial
from pathlib import Path

import h5py
import numpy as np
import pytest
from isotrack.dataset import build_dataset as _build_dataset
from isotrack.dataset import dataset_info, load_split, lstm_sequences
from isotrack.features import feature_study

# These tests check the paper preset's rows (x, y, p, rho, N -> phi) on synthetic run files.
build_dataset = partial(_build_dataset, preset="paper")


def write_sim(
    path: Path,
    frames: int,
    n: int,
    *,
    scene: str = "tiny",
    seed: int = 0,
    frames_completed: int | None = None,
    drop: str | None = None,
    drop_attr: str | None = None,
) -> dict[str, np.ndarray]:
    """A fake simulation file; values encode (frame, particle) so rows can be checked."""
    rng = np.random.default_rng(seed)
    f = np.arange(frames, dtype=np.float32)[:, None]
    i = np.arange(n, dtype=np.float32)[None, :]
    data = {
        "positions": np.stack([f + 0 * i, i + 0 * f], axis=-1).astype(np.float32) * 0.01,
        "density": (1000.0 + f * 0.5 + i).astype(np.float32),
        "pressure": rng.normal(size=(frames, n)).astype(np.float32),
        "neighbors": (np.arange(frames * n).reshape(frames, n) % 21).astype(np.int32),
        "phi": (-0.005 + 1e-5 * (f * 100 + i)).astype(np.float32),
        "velocities": np.zeros((frames, n, 2), np.float32),
        "time": np.arange(frames, dtype=np.float64) * 0.02,
    }
    with h5py.File(path, "w") as fh:
        for k, v in data.items():
            if k != drop:
                fh[k] = v
        attrs = {
            "scene": scene,
            "d": 0.01,
            "frames_completed": frames if frames_completed is None else frames_completed,
        }
        for k, v in attrs.items():
            if k != drop_attr:
                fh.attrs[k] = v
    return data


def test_rows_match_source(tmp_path: Path) -> None:
    src = write_sim(tmp_path / "a.h5", 12, 4, frames_completed=10)
    out = tmp_path / "ds.h5"
    summary = build_dataset([tmp_path / "a.h5"], out, block_frames=5)
    assert summary["samples"] == 40  # only the completed frames
    with h5py.File(out, "r") as fh:
        X = fh["features"][:]
        assert X.dtype == np.float32 and X.shape == (40, 5)
        assert fh["target"].dtype == np.float32
        assert fh["scene_index"].dtype == np.int16
        assert fh["frame"].dtype == np.int32 and fh["particle"].dtype == np.int32
        assert fh["split"].dtype == np.uint8
        frame, part = fh["frame"][:], fh["particle"][:]
        np.testing.assert_array_equal(X[:, 0], src["positions"][frame, part, 0])
        np.testing.assert_array_equal(X[:, 1], src["positions"][frame, part, 1])
        np.testing.assert_array_equal(X[:, 2], src["pressure"][frame, part])
        np.testing.assert_array_equal(X[:, 3], src["density"][frame, part])
        np.testing.assert_array_equal(X[:, 4], src["neighbors"][frame, part])
        np.testing.assert_array_equal(fh["target"][:], src["phi"][frame, part])
        assert frame.max() == 9
        assert json.loads(fh.attrs["feature_names"]) == ["x", "y", "p", "rho", "N"]
        assert json.loads(fh.attrs["scenes"]) == ["tiny"]
        assert fh.attrs["split"] == "blocks"
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".tmp")]


def test_block_split_keeps_blocks_and_fraction(tmp_path: Path) -> None:
    write_sim(tmp_path / "a.h5", 1000, 3)
    out = tmp_path / "ds.h5"
    build_dataset(
        [tmp_path / "a.h5"], out, split="blocks", val_fraction=0.3, seed=1, block_frames=50
    )
    with h5py.File(out, "r") as fh:
        frame, split = fh["frame"][:], fh["split"][:]
    per_frame = np.zeros(1000, np.int64)
    for f in range(1000):
        vals = np.unique(split[frame == f])
        assert vals.size == 1  # all particles of a frame share its split
        per_frame[f] = vals[0]
    blocks = per_frame.reshape(20, 50)
    assert np.all(blocks.min(axis=1) == blocks.max(axis=1))  # whole blocks
    assert per_frame.mean() == pytest.approx(0.3, abs=0.026)
    assert 0 < blocks[:, 0].sum() < 20
    # seeded determinism
    build_dataset([tmp_path / "a.h5"], tmp_path / "ds2.h5", seed=1)
    build_dataset([tmp_path / "a.h5"], tmp_path / "ds3.h5", seed=2)
    with h5py.File(tmp_path / "ds2.h5", "r") as a, h5py.File(tmp_path / "ds3.h5", "r") as b:
        np.testing.assert_array_equal(a["split"][:], split)
        assert not np.array_equal(b["split"][:], split)


def test_random_split(tmp_path: Path) -> None:
    write_sim(tmp_path / "a.h5", 100, 10)
    build_dataset([tmp_path / "a.h5"], tmp_path / "r1.h5", split="random", seed=3)
    build_dataset([tmp_path / "a.h5"], tmp_path / "r2.h5", split="random", seed=3)
    with h5py.File(tmp_path / "r1.h5", "r") as a, h5py.File(tmp_path / "r2.h5", "r") as b:
        s = a["split"][:]
        np.testing.assert_array_equal(s, b["split"][:])
        assert s.sum() == 300
        # per-sample: some frames are mixed
        frame = a["frame"][:]
        assert any(np.unique(s[frame == f]).size == 2 for f in range(100))
    assert dataset_info(tmp_path / "r1.h5")["split"] == "random"


def test_several_files(tmp_path: Path) -> None:
    write_sim(tmp_path / "a.h5", 60, 3, scene="dam_break")
    write_sim(tmp_path / "b.h5", 40, 5, scene="bunny")
    out = tmp_path / "ds.h5"
    s = build_dataset([tmp_path / "a.h5", tmp_path / "b.h5"], out, block_frames=10)
    assert s["samples"] == 60 * 3 + 40 * 5
    info = dataset_info(out)
    assert info["scenes"] == ["dam_break", "bunny"]
    assert len(info["source_files"]) == 2
    with h5py.File(out, "r") as fh:
        sc = fh["scene_index"][:]
    assert (sc == 0).sum() == 180 and (sc == 1).sum() == 200
    Xt, _, Xv, _ = load_split(out)
    assert Xt.shape[0] + Xv.shape[0] == 380
    assert Xv.shape[0] / 380 == pytest.approx(0.3, abs=0.1)


def test_load_split_feature_order(tmp_path: Path) -> None:
    src = write_sim(tmp_path / "a.h5", 10, 2)
    build_dataset([tmp_path / "a.h5"], tmp_path / "ds.h5", val_fraction=0.0)
    Xt, yt, Xv, _ = load_split(tmp_path / "ds.h5", ["rho", "x"])
    assert Xt.shape == (20, 2) and Xv.shape == (0, 2)
    np.testing.assert_array_equal(Xt[:, 0], src["density"].reshape(-1))
    np.testing.assert_array_equal(Xt[:, 1], src["positions"][..., 0].reshape(-1))
    np.testing.assert_array_equal(yt, src["phi"].reshape(-1))
    with pytest.raises(ValueError, match=r"unknown feature name.*'z'"):
        load_split(tmp_path / "ds.h5", ["x", "z"])


@pytest.mark.parametrize(
    ("kwargs", "pattern"),
    [
        ({"drop": "phi"}, "lacks dataset.*phi"),
        ({"drop": "neighbors"}, "lacks dataset.*neighbors"),
        ({"drop_attr": "frames_completed"}, "lacks attribute.*frames_completed"),
        ({"drop_attr": "scene"}, "lacks attribute.*scene"),
        ({"frames_completed": 0}, "zero completed frames"),
    ],
)
def test_bad_sim_files(tmp_path: Path, kwargs: dict, pattern: str) -> None:
    write_sim(tmp_path / "a.h5", 5, 2, **kwargs)
    with pytest.raises(ValueError, match=pattern):
        build_dataset([tmp_path / "a.h5"], tmp_path / "ds.h5")
    assert not (tmp_path / "ds.h5").exists()


def test_bad_dataset_files(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError):
        load_split(tmp_path / "nope.h5")
    with h5py.File(tmp_path / "bad.h5", "w") as fh:
        fh["features"] = np.zeros((3, 5), np.float32)
    with pytest.raises(ValueError, match=r"lacks dataset.*target"):
        load_split(tmp_path / "bad.h5")
    with pytest.raises(ValueError, match="split must be"):
        build_dataset([tmp_path / "bad.h5"], tmp_path / "x.h5", split="bogus")


def test_lstm_sequences_windows(tmp_path: Path) -> None:
    # hand-made: 6 frames, 2 particles; x = frame, y = particle (x 0.01), phi encodes both
    src = write_sim(tmp_path / "a.h5", 6, 2)
    out = tmp_path / "ds.h5"
    build_dataset([tmp_path / "a.h5"], out, block_frames=1, val_fraction=0.5, seed=4)
    Xt, yt, Xv, yv = lstm_sequences(out, ["x", "rho"], window=3)
    assert Xt.shape[1:] == (3, 3) and Xv.shape[1:] == (3, 3)
    assert Xt.shape[0] + Xv.shape[0] == (6 - 3) * 2
    with h5py.File(out, "r") as fh:
        split_of = {
            (int(f), int(p)): int(s)
            for f, p, s in zip(fh["frame"][:], fh["particle"][:], fh["split"][:], strict=True)
        }
    phi = src["phi"]
    seen = 0
    for X, y, s in ((Xt, yt, 0), (Xv, yv, 1)):
        for seq, target in zip(X, y, strict=True):
            t = round(float(seq[-1, 0]) / 0.01)  # x of the last step is frame t
            i = int(np.flatnonzero(phi[t] == target)[0])
            assert split_of[(t, i)] == s
            for j in range(3):
                fr = t - 3 + 1 + j
                assert seq[j, 0] == src["positions"][fr, i, 0]
                assert seq[j, 1] == src["density"][fr, i]
                assert seq[j, 2] == phi[t - 3 + j, i]
            seen += 1
    assert seen == 6
    with pytest.raises(ValueError, match="no file has more than window"):
        lstm_sequences(out, None, window=6)


def test_feature_study(tmp_path: Path) -> None:
    write_sim(tmp_path / "a.h5", 30, 7)
    build_dataset([tmp_path / "a.h5"], tmp_path / "ds.h5")
    res = feature_study(tmp_path / "ds.h5", tmp_path / "study")
    m = res["matrix"]
    assert m.shape == (6, 6)
    np.testing.assert_allclose(m, m.T, atol=1e-12)
    np.testing.assert_allclose(np.diag(m), 1.0)
    with h5py.File(tmp_path / "ds.h5", "r") as fh:
        data = np.column_stack([fh["features"][:], fh["target"][:]]).astype(np.float64)
    np.testing.assert_allclose(m, np.corrcoef(data, rowvar=False), atol=1e-9)
    for name in ("correlation.csv", "correlation.png", "summary.csv", "summary.md"):
        assert (tmp_path / "study" / name).stat().st_size > 0
    assert "| phi |" in (tmp_path / "study" / "summary.md").read_text()
    rows = (tmp_path / "study" / "correlation.csv").read_text().splitlines()
    assert rows[0] == ",x,y,p,rho,N,phi" and len(rows) == 7
    assert res["summary"][5]["column"] == "phi" and res["summary"][5]["count"] == 210
