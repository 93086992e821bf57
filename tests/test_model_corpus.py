"""The shared model-file corpus (tests/model_corpus/, scripts/make_model_corpus.py, committed): the
Python reader accepts and refuses exactly what expected.json says — the same table the Rust
reader is held to (crates/isotrack-core/tests/model_corpus.rs)."""

from __future__ import annotations

import json
from pathlib import Path

import isotrack
import numpy as np
import pytest
from isotrack.modelfile import load_model_file, predict_numpy

CORPUS = Path(__file__).parent / "model_corpus"
EXPECTED = json.loads((CORPUS / "expected.json").read_text())


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_python_reader_agrees_with_the_corpus(name):
    want = EXPECTED[name]
    if want is None:
        tensors, meta = load_model_file(CORPUS / name)
        assert meta["format"] == "isotrack-model" and tensors
    else:
        with pytest.raises(ValueError) as info:
            load_model_file(CORPUS / name)
        assert want in str(info.value), str(info.value)


def test_native_and_numpy_inference_agree_on_the_accepted_mlps():
    for name in ("good_proposed", "good_linear", "good_no_training", "good_surface"):
        path = CORPUS / f"{name}.safetensors"
        m = isotrack.load_model(path)
        X = np.random.default_rng(0).normal(size=(50, len(m.features))).astype(np.float32)
        np.testing.assert_allclose(m.predict(X), predict_numpy(path, X), rtol=1e-5, atol=1e-7)
    with pytest.raises(ValueError, match="PyTorch only"):
        isotrack.load_model(CORPUS / "good_lstm.safetensors")


def test_the_corpus_is_what_the_script_writes(tmp_path, monkeypatch):
    import importlib.util

    spec = importlib.util.spec_from_file_location("corpus", CORPUS.parent.parent / "scripts" / "make_model_corpus.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    monkeypatch.setattr(mod, "OUT", tmp_path)
    mod.main()
    # safetensors orders metadata by hash, so the bytes differ run to run; the table must not.
    assert json.loads((tmp_path / "expected.json").read_text()) == EXPECTED
    assert sorted(p.name for p in tmp_path.glob("*.safetensors")) == sorted(EXPECTED)
