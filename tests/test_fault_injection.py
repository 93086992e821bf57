"""No data lost (issue 8): kill long-running commands midway and check what is left.

* `isotrack simulate` killed with SIGKILL or SIGTERM leaves a readable file holding
  `frames_completed` frames; `--resume` finishes it with exactly the datasets of an
  uninterrupted run.
* `isotrack dataset` killed at any moment leaves either no file under the output name or a
  complete one (it writes to a temporary name and renames).
* `isotrack train` killed midway resumes from its per-epoch checkpoint to the same final
  model as an uninterrupted run.

Every wait is bounded (polling with deadlines); each test takes a few seconds.
"""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest
from isotrack.simulate import FORMAT_VERSION

# Long enough that the kill lands midway with margin (a frame of this run takes a few ms).
SIM_FRAMES = 1000
SIM_ARGS = ["dam_break", "--spacing", "0.04", "--frames", str(SIM_FRAMES), "--quiet"]
SIM_DATASETS = ("positions", "velocities", "density", "pressure", "neighbors", "phi", "active",
                "time", "boundary")


def _cli(*args) -> list[str]:
    return [sys.executable, "-m", "isotrack.cli", *map(str, args)]


def _run(*args, timeout=300) -> subprocess.CompletedProcess:
    r = subprocess.run(_cli(*args), capture_output=True, text=True, timeout=timeout)
    assert r.returncode == 0, r.stderr
    return r


def _wait_for(pred, timeout: float, what: str, proc: subprocess.Popen | None = None) -> None:
    deadline = time.monotonic() + timeout
    while not pred():
        if proc is not None and proc.poll() is not None:
            pytest.fail(f"process ended (rc {proc.returncode}) before {what}")
        if time.monotonic() > deadline:
            pytest.fail(f"timed out after {timeout} s waiting for {what}")
        time.sleep(0.02)


def _kill(proc: subprocess.Popen, sig: int, timeout: float = 30) -> int:
    proc.send_signal(sig)
    try:
        return proc.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
        pytest.fail(f"process did not stop within {timeout} s of signal {sig}")


def _completed(path: Path) -> int:
    """frames_completed as a concurrent reader sees it (0 while the file is being changed)."""
    try:
        with h5py.File(path, "r", locking=False) as f:
            return int(f.attrs["frames_completed"])
    except (OSError, KeyError):
        return 0


def _read_sim(path: Path) -> tuple[dict[str, np.ndarray], int]:
    with h5py.File(path, "r") as f:
        n = int(f.attrs["frames_completed"])
        return {k: f[k][()] for k in SIM_DATASETS}, n


@pytest.fixture(scope="module")
def reference_run(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("ref") / "ref.h5"
    _run("simulate", *SIM_ARGS, "--out", out)
    return out


@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM], ids=["SIGKILL", "SIGTERM"])
def test_simulate_killed_midway_is_readable_and_resumes_exactly(tmp_path, reference_run, sig):
    out = tmp_path / "run.h5"
    proc = subprocess.Popen(_cli("simulate", *SIM_ARGS, "--out", out), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    # The empty layout appears atomically; then frames follow every few milliseconds.
    _wait_for(out.exists, 60, "the output file", proc)
    _wait_for(lambda: _completed(out) >= 3, 60, "three frames", proc)
    if proc.poll() is not None:
        pytest.fail("simulate finished before it could be killed; make the run longer")
    rc = _kill(proc, sig)
    _, err = proc.communicate()
    if sig == signal.SIGTERM:
        assert rc == 130, err
        assert "Traceback" not in err
        assert "stopped after" in err and "--resume" in err
    else:
        assert rc == -signal.SIGKILL
    data, done = _read_sim(out)  # must open and read without error
    assert 0 < done < SIM_FRAMES, done
    ref, _ = _read_sim(reference_run)
    for k in SIM_DATASETS:
        if k == "boundary":
            np.testing.assert_array_equal(data[k], ref[k])
        else:  # the completed frames are already exactly the reference's
            np.testing.assert_array_equal(data[k][:done], ref[k][:done], err_msg=k)
    _run("simulate", *SIM_ARGS, "--out", out, "--resume")
    data, done = _read_sim(out)
    assert done == SIM_FRAMES
    for k in SIM_DATASETS:
        np.testing.assert_array_equal(data[k], ref[k], err_msg=k)


def _fake_run(path: Path, frames: int, n: int) -> None:
    """A valid simulation file with random contents, large enough to take a while to convert."""
    rng = np.random.default_rng(0)
    with h5py.File(path, "w") as f:
        f["positions"] = rng.random((frames, n, 2), dtype=np.float32)
        for k in ("density", "pressure", "phi"):
            f[k] = rng.random((frames, n), dtype=np.float32)
        f["neighbors"] = rng.integers(0, 30, (frames, n), dtype=np.int32)
        f["time"] = np.arange(frames) / 60.0
        f.attrs.update({"scene": "fake", "frames": frames, "frames_completed": frames, "d": 0.02,
                        "format_version": FORMAT_VERSION})


def _dataset_complete(path: Path, samples: int) -> None:
    with h5py.File(path, "r") as f:
        assert f["features"].shape == (samples, 5)
        assert int(f.attrs["n_train"]) + int(f.attrs["n_val"]) == samples
        assert np.isfinite(f["features"][-1000:]).all()


@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM], ids=["SIGKILL", "SIGTERM"])
def test_dataset_killed_never_leaves_a_partial_output(tmp_path, sig):
    frames, n = 100, 8000
    runs = tmp_path / "runs"
    runs.mkdir()
    _fake_run(runs / "fake.h5", frames, n)
    out = tmp_path / "data" / "d.h5"
    args = ["dataset", "--scenes", "fake", "--frames", frames, "--runs-dir", runs, "--out", out,
            "--preset", "paper", "--quiet"]
    outcomes = []
    # Kill while the temporary file is being written (it appears, then data goes in), and
    # once more around the rename.
    for delay in (0.0, 0.05, 0.15, 0.4):
        out.unlink(missing_ok=True)
        for p in out.parent.glob(".*.tmp") if out.parent.exists() else ():
            p.unlink()
        proc = subprocess.Popen(_cli(*args), stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        _wait_for(lambda: out.exists() or any(out.parent.glob(f".{out.name}.*.tmp")), 60,
                  "the temporary output", proc)
        time.sleep(delay)
        _kill(proc, sig)
        proc.communicate()
        if out.exists():  # only ever the complete file
            _dataset_complete(out, frames * n)
        outcomes.append("complete" if out.exists() else "absent")
        leftovers = sorted(p.name for p in out.parent.iterdir() if p.name != out.name)
        if sig == signal.SIGTERM:  # a clean stop removes its temporary file
            assert not leftovers, (delay, leftovers)
    assert "absent" in outcomes, outcomes  # at least one kill landed before the rename


def _make_dataset(tmp_path: Path) -> Path:
    runs = tmp_path / "runs"
    runs.mkdir()
    _fake_run(runs / "fake.h5", 10, 400)
    out = tmp_path / "d.h5"
    _run("dataset", "--scenes", "fake", "--frames", 10, "--runs-dir", runs, "--out", out,
         "--block-frames", 2, "--preset", "paper", "--quiet")
    return out


def test_train_killed_midway_resumes_to_the_same_model(tmp_path):
    from isotrack.modelfile import load_model_file

    data = _make_dataset(tmp_path)
    common = ["train", "--model", "one_layer", "--data", data, "--epochs", 200, "--patience", 1000,
              "--batch-size", 256, "--lr", 1e-3, "--device", "cpu", "--no-offset", "--quiet"]
    ref = tmp_path / "ref" / "m.safetensors"
    ref.parent.mkdir()
    _run(*common, "--out", ref)

    out = tmp_path / "run" / "m.safetensors"
    out.parent.mkdir()
    ckpt = out.with_suffix(".ckpt")
    proc = subprocess.Popen(_cli(*common, "--out", out), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE)
    _wait_for(ckpt.exists, 120, "the first checkpoint", proc)
    time.sleep(0.3)
    if proc.poll() is not None:
        pytest.fail("train finished before it could be killed; use more epochs")
    _kill(proc, signal.SIGKILL)
    proc.communicate()
    assert not out.exists()  # the model file is written only at the end
    import torch

    done = torch.load(ckpt, weights_only=False)["epoch"]
    assert 0 < done < 200, done
    _run(*common, "--out", out, "--resume")
    t_ref, m_ref = load_model_file(ref)
    t_out, m_out = load_model_file(out)
    assert sorted(t_ref) == sorted(t_out)
    for k in t_ref:
        np.testing.assert_array_equal(t_out[k], t_ref[k], err_msg=k)
    for k in ("feature_mean", "feature_std", "target_mean", "target_std", "layers"):
        assert m_out[k] == m_ref[k], k
    tr_ref, tr_out = m_ref["training"], m_out["training"]
    assert tr_out["resumed"] is True and tr_ref["resumed"] is False
    for k in ("epochs_run", "best_epoch", "val_loss", "train_loss"):
        assert tr_out[k] == tr_ref[k], (k, tr_out[k], tr_ref[k])
    # The loss history written next to the model is the same too.
    csv_ref = ref.with_suffix(".loss.csv").read_text()
    csv_out = out.with_suffix(".loss.csv").read_text()
    assert csv_out == csv_ref


def test_a_swallowed_sigterm_is_raised_again_at_the_next_unit_of_work():
    # A SIGTERM that lands while Python runs a weakref/GC callback has its KeyboardInterrupt
    # swallowed ("Exception ignored in ..."); the loops call check_interrupt to raise it again.
    from isotrack.atomic import check_interrupt, stop_on_signals

    with stop_on_signals():
        check_interrupt()  # nothing pending
        handler = signal.getsignal(signal.SIGTERM)
        with pytest.raises(KeyboardInterrupt):
            handler(signal.SIGTERM, None)  # the raise a callback would swallow
        with pytest.raises(KeyboardInterrupt, match="signal 15"):
            check_interrupt()
    check_interrupt()  # cleared on the way out


def test_a_signal_swallowed_by_a_finaliser_is_silent_and_raised_again(capfd):
    # A SIGTERM landing in a __del__ (or a weakref callback) has its KeyboardInterrupt
    # swallowed by Python; it must print no traceback and still stop the next check.
    import os

    from isotrack.atomic import check_interrupt, stop_on_signals

    class Finaliser:
        def __del__(self):
            os.kill(os.getpid(), signal.SIGTERM)
            for _ in range(1000):  # the handler runs between bytecodes, here
                pass

    with stop_on_signals():
        f = Finaliser()
        del f
        with pytest.raises(KeyboardInterrupt):
            check_interrupt()
    assert "Exception ignored" not in capfd.readouterr().err
