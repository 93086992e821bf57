"""Write tests/model_corpus/: model files the Python and the Rust readers must both accept or
both refuse (tests/test_model_corpus.py, crates/isotrack-core/tests/model_corpus.rs).

`expected.json` maps each file to null (accepted) or a substring of the refusal. Files are
built with `safetensors.numpy.save` directly, not with `modelfile.model_bytes`, which would
refuse the bad ones. Run: `python scripts/make_model_corpus.py` (the same table every time; safetensors orders
the metadata by hash, so the bytes vary).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from safetensors.numpy import save

OUT = Path(__file__).resolve().parent.parent / "tests" / "model_corpus"


def mlp_tensors(layers, rng):
    t = {}
    for k in range(len(layers) - 1):
        t[f"layers.{k}.weight"] = rng.standard_normal((layers[k + 1], layers[k])).astype(np.float32)
        t[f"layers.{k}.bias"] = rng.standard_normal(layers[k + 1]).astype(np.float32)
    return t


def lstm_tensors(n_in, hid, rng):
    f = np.float32
    return {"lstm.weight_ih_l0": rng.standard_normal((4 * hid, n_in)).astype(f),
            "lstm.weight_hh_l0": rng.standard_normal((4 * hid, hid)).astype(f),
            "lstm.bias_ih_l0": rng.standard_normal(4 * hid).astype(f),
            "lstm.bias_hh_l0": rng.standard_normal(4 * hid).astype(f),
            "head.weight": rng.standard_normal((1, hid)).astype(f), "head.bias": np.zeros(1, f)}


def meta(**over):
    m = {"format": "isotrack-model", "version": "2", "arch": "proposed", "layers": "[5, 4, 3, 1]",
         "activation": "leaky_relu", "negative_slope": "0.01",
         "features": '["x", "y", "p", "rho", "N"]', "feature_mean": "[1.0, 0.5, 100.0, 1000.0, 20.0]",
         "feature_std": "[0.5, 0.3, 50.0, 30.0, 5.0]", "target_mean": "-0.005", "target_std": "0.004",
         "offset_c": "0.0", "training": "{}", "target": "phi_zb", "feature_set": "paper", "units": "m"}
    m.update(over)
    return {k: v for k, v in m.items() if v is not None}


def main() -> None:
    OUT.mkdir(parents=True, exist_ok=True)
    for old in OUT.glob("*.safetensors"):
        old.unlink()
    rng = np.random.default_rng(7)
    good = mlp_tensors([5, 4, 3, 1], rng)
    files: dict[str, tuple[bytes, str | None]] = {}

    def add(name, tensors, m, expect):
        files[name] = (save(tensors, metadata=m), expect)

    add("good_proposed", good, meta(), None)
    add("good_linear", mlp_tensors([2, 1], rng),
        meta(arch="linear", layers="[2, 1]", activation="none", features='["p", "rho"]',
             feature_mean="[100.0, 1000.0]", feature_std="[50.0, 30.0]"), None)
    add("good_no_training", good, meta(training=None), None)
    add("good_version1_paper", good, meta(version="1", target=None, feature_set=None, units=None), None)
    inv = '["n", "wsum", "offset", "lam2", "grad"]'
    add("good_surface", good, meta(target="surface_distance", feature_set="invariant", units="d", features=inv), None)
    add("bad_version2_no_target", good, meta(target=None), "lacks")
    add("bad_unknown_target", good, meta(target="phi"), "unknown target")
    add("bad_target_units", good, meta(target="surface_distance", units="m", feature_set="invariant", features=inv),
        "is in units")
    add("bad_unknown_feature_set", good, meta(feature_set="mixed"), "unknown feature_set")
    add("bad_invariant_names_in_paper_set", good, meta(features=inv), "unknown feature name")
    add("good_lstm", lstm_tensors(6, 4, rng),
        meta(arch="lstm", layers="[6, 4, 1]", activation="none", hidden_size="4", window="3"), None)
    # The readers used to disagree on these two: Rust filled defaults and knew "relu".
    add("bad_activation_relu", good, meta(activation="relu"), "unknown activation")
    add("bad_missing_negative_slope", good, meta(negative_slope=None), "lacks")
    add("bad_missing_activation", good, meta(activation=None), "lacks")
    add("bad_missing_offset", good, meta(offset_c=None), "lacks")
    add("bad_future_version", good, meta(version="7"), "newer than this isotrack supports")
    add("bad_version_zero", good, meta(version="0"), "invalid model file version")
    add("bad_format_tag", good, meta(format="isotrack-mode1"), "not an isotrack model file")
    add("bad_unknown_arch", good, meta(arch="huge"), "unknown arch")
    add("bad_unknown_feature", good, meta(features='["x", "y", "p", "rh0", "N"]'), "unknown feature name")
    add("bad_duplicate_feature", good, meta(features='["x", "y", "p", "rho", "x"]'), "duplicate feature")
    add("bad_feature_count", good, meta(features='["x", "y", "p", "rho"]', feature_mean="[0, 0, 0, 0]",
                                        feature_std="[1, 1, 1, 1]"), "but the network takes 5 inputs")
    add("bad_feature_std_zero", good, meta(feature_std="[0.5, 0.0, 50.0, 30.0, 5.0]"), "feature_std must be")
    add("bad_target_std_negative", good, meta(target_std="-1"), "target_std must be")
    add("bad_offset_not_number", good, meta(offset_c="zero"), "is not a number")
    add("bad_layers_not_json", good, meta(layers="[5, 4,"), "layers")
    add("bad_training_not_json", good, meta(training="{oops"), "training")
    add("bad_lstm_no_window", lstm_tensors(6, 4, rng),
        meta(arch="lstm", layers="[6, 4, 1]", activation="none", hidden_size="4"), "window")
    add("bad_missing_tensor", {k: v for k, v in good.items() if k != "layers.2.bias"}, meta(), "missing tensor")
    add("bad_extra_tensor", {**good, "layers.9.bias": np.zeros(1, np.float32)}, meta(), "unexpected tensor")
    add("bad_tensor_shape", {**good, "layers.0.weight": good["layers.0.weight"].T.copy()}, meta(), "has shape")
    add("bad_tensor_float64", {**good, "layers.0.bias": good["layers.0.bias"].astype(np.float64)}, meta(),
        "expected float32")
    nan = good["layers.1.weight"].copy()
    nan[0, 0] = np.nan
    add("bad_tensor_nan", {**good, "layers.1.weight": nan}, meta(), "non-finite")
    raw = files["good_proposed"][0]
    files["bad_empty"] = (b"", "truncated")
    files["bad_cut_to_6_bytes"] = (raw[:6], "truncated")
    files["bad_cut_in_half"] = (raw[: len(raw) // 2], "truncated")
    files["bad_garbage"] = (np.random.default_rng(1).bytes(4000), "truncated or corrupt")
    files["bad_no_metadata"] = (save(good), "no metadata")
    expected = {}
    for name, (data, expect) in sorted(files.items()):
        (OUT / f"{name}.safetensors").write_bytes(data)
        expected[f"{name}.safetensors"] = expect
    (OUT / "expected.json").write_text(json.dumps(expected, indent=1) + "\n")
    print(f"wrote {len(files)} files to {OUT}")


if __name__ == "__main__":
    main()
