"""Export an isotrack MLP model file to ONNX, without PyTorch.

The graph is built directly with ``onnx.helper`` from the safetensors weights::

    features (batch, k) float32
      -> Sub(feature_mean) -> Div(feature_std)
      -> Gemm(W0, b0, transB=1) -> LeakyRelu(alpha) -> ... -> Gemm(W_last, b_last, transB=1)
      -> Mul(target_std) -> Add(target_mean)
    -> phi (batch, 1) float32, metres, WITHOUT offset_c

The model file's metadata (features, offset_c, arch, ...) is copied into the ONNX
``metadata_props`` so middleware can add ``offset_c`` itself. ``lstm`` is not exported.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from .atomic import atomic_write_bytes
from .modelfile import load_model_file

__all__ = ["export_onnx"]

#: ONNX IR version written; 8 is what opset 15 shipped with and every runtime since reads.
IR_VERSION = 8


def export_onnx(
    model_path: str | os.PathLike[str], out_path: str | os.PathLike[str], opset: int = 15
) -> Path:
    """Write ``out_path`` (ONNX) for the MLP model file ``model_path``; return the path.

    Input ``"features"`` ``["batch", k]`` float32 (raw features in the model's order),
    output ``"phi"`` ``["batch", 1]`` float32 (metres, without ``offset_c``). The model is
    checked with ``onnx.checker`` before it is written (atomically).
    """
    tensors, meta = load_model_file(model_path)
    if meta["arch"] == "lstm":
        raise ValueError(
            f"{model_path}: ONNX export supports the MLP archs (linear, one_layer, proposed, "
            "deep), not lstm"
        )
    if opset < 6:
        raise ValueError(f"opset {opset} is too old; need >= 6 for LeakyRelu/Gemm")
    # After the checks: a bad model file fails without the second it takes to import onnx.
    import onnx
    from onnx import TensorProto, helper, numpy_helper
    k = len(meta["features"])
    n_layers = len(meta["layers"]) - 1

    def const(name: str, arr: np.ndarray) -> onnx.TensorProto:
        return numpy_helper.from_array(np.ascontiguousarray(arr, dtype=np.float32), name)

    inits = [
        const("feature_mean", np.asarray(meta["feature_mean"], np.float32)),
        const("feature_std", np.asarray(meta["feature_std"], np.float32)),
        const("target_std", np.asarray([meta["target_std"]], np.float32)),
        const("target_mean", np.asarray([meta["target_mean"]], np.float32)),
    ]
    nodes = [
        helper.make_node("Sub", ["features", "feature_mean"], ["centred"], name="centre"),
        helper.make_node("Div", ["centred", "feature_std"], ["h0"], name="scale"),
    ]
    cur = "h0"
    for i in range(n_layers):
        w, b = f"layers.{i}.weight", f"layers.{i}.bias"
        inits += [const(w, tensors[w]), const(b, tensors[b])]
        lin = f"z{i + 1}"
        nodes.append(helper.make_node("Gemm", [cur, w, b], [lin], name=f"layer{i}", transB=1))
        cur = lin
        if i < n_layers - 1 and meta["activation"] == "leaky_relu":
            act = f"h{i + 1}"
            nodes.append(
                helper.make_node(
                    "LeakyRelu", [lin], [act], name=f"act{i}", alpha=float(meta["negative_slope"])
                )
            )
            cur = act
    nodes += [
        helper.make_node("Mul", [cur, "target_std"], ["phi_scaled"], name="unscale"),
        helper.make_node("Add", ["phi_scaled", "target_mean"], ["phi"], name="uncentre"),
    ]
    graph = helper.make_graph(
        nodes,
        f"isotrack_{meta['arch']}",
        [helper.make_tensor_value_info("features", TensorProto.FLOAT, ["batch", k])],
        [helper.make_tensor_value_info("phi", TensorProto.FLOAT, ["batch", 1])],
        initializer=inits,
    )
    model = helper.make_model(
        graph,
        producer_name="isotrack",
        opset_imports=[helper.make_opsetid("", opset)],
        doc_string=(
            f"isotrack {meta['arch']} level-set model; inputs {meta['features']} (raw); "
            "output phi in metres without offset_c"
        ),
    )
    model.ir_version = IR_VERSION
    props = {
        "arch": meta["arch"],
        "features": json.dumps(meta["features"]),
        "offset_c": repr(float(meta["offset_c"])),
        "layers": json.dumps(meta["layers"]),
        "source_format_version": str(meta["version"]),
    }
    helper.set_model_props(model, props)
    onnx.checker.check_model(model, full_check=True)
    return atomic_write_bytes(out_path, model.SerializeToString())
