"""One stalk refiner from two: the edge moves of one refiner and the predicted IoU of another.

A refiner trained with ``yolobanana train-refiner --negatives`` has seen the detector's boxes on things
other than a stalk, so its predicted IoU ranks the boxes better; one trained without them draws slightly
tighter edges (``docs/measurement.md``, "A second look at each stalk box"). :func:`merge_refiners` puts
both networks into one ONNX graph: both read the same ``crops``, and ``refined`` takes its four edge
moves from the first and its predicted IoU from the second. :class:`~yolobanana.stalk_refine.StalkRefiner`
reads the result as it reads either part, and the pipeline runs it unchanged (each pass costs both
networks). Needs the ``onnx`` package (the ``int8`` or ``train`` extra), not torch.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .atomic import atomic_path
from .digest import file_sha256
from .errors import InputError, require
from .stalk_refine import CHANNELS, METADATA_KEY, StalkRefiner, geometry_json

#: Where each output column of the merged graph comes from: (part, first column, end column).
COLUMNS = (("moves", 0, 4), ("quality", 4, 5))


@dataclass(frozen=True)
class MergeReport:
    """What :func:`merge_refiners` wrote, and how far the merged outputs are from its parts' on a check batch
    (the same graphs on the same input, so 0 up to the float order of ONNX Runtime's kernels)."""

    path: Path
    max_abs_diff: float


def merge_refiners(moves: str | os.PathLike, quality: str | os.PathLike, out: str | os.PathLike) -> MergeReport:
    """Write to ``out`` (atomically) the refiner whose edge moves are ``moves``' and whose predicted IoU is
    ``quality``'s. Both must be stalk refiners with the same crop geometry and opset; the metadata keeps
    the moves part's training metrics as the refiner's own, and names both parts with their SHA-256."""
    onnx = require("onnx", "int8", "merging stalk refiners")
    from onnx import TensorProto, compose, helper

    paths = {"moves": Path(moves), "quality": Path(quality)}
    parts = {name: StalkRefiner(path) for name, path in paths.items()}
    if parts["moves"].geometry != parts["quality"].geometry:
        raise InputError(f"the two refiners crop differently ({parts['moves'].geometry} against "
                         f"{parts['quality'].geometry}); only refiners of one crop geometry can be merged")
    protos = {name: onnx.load(str(path)) for name, path in paths.items()}
    opsets = {name: {o.domain: o.version for o in p.opset_import} for name, p in protos.items()}
    if opsets["moves"] != opsets["quality"]:
        raise InputError(f"the two refiners use different opsets ({opsets['moves']} against {opsets['quality']})")

    nodes, initializers = [], []
    for name, proto in protos.items():
        part = compose.add_prefix(proto, f"{name}/")
        nodes += [helper.make_node("Identity", ["crops"], [f"{name}/crops"]), *part.graph.node]
        initializers += part.graph.initializer
    initializers.append(helper.make_tensor("columns_axis", TensorProto.INT64, [1], [1]))
    for name, start, end in COLUMNS:
        initializers += [helper.make_tensor(f"{name}_start", TensorProto.INT64, [1], [start]),
                         helper.make_tensor(f"{name}_end", TensorProto.INT64, [1], [end])]
        nodes.append(helper.make_node("Slice", [f"{name}/refined", f"{name}_start", f"{name}_end", "columns_axis"],
                                      [f"{name}_columns"]))
    nodes.append(helper.make_node("Concat", [f"{name}_columns" for name, _, _ in COLUMNS], ["refined"], axis=1))
    first = protos["moves"]
    graph = helper.make_graph(nodes, "stalk_refiner_merged", [first.graph.input[0]], [first.graph.output[0]],
                              initializers)
    merged = helper.make_model(graph, opset_imports=first.opset_import, ir_version=first.ir_version,
                               producer_name="yolobanana merge-refiners")
    described = {name: {"file": paths[name].name, "sha256": file_sha256(paths[name]), "metrics": parts[name].metrics}
                 for name in paths}
    helper.set_model_props(merged, {METADATA_KEY: geometry_json(parts["moves"].geometry,
                                                                metrics=parts["moves"].metrics, parts=described)})
    onnx.checker.check_model(merged)
    out = Path(out)
    with atomic_path(out, suffix=".onnx") as tmp:
        onnx.save(merged, str(tmp))

    geometry = parts["moves"].geometry
    check = np.random.default_rng(0).uniform(-0.5, 0.5, (3, CHANNELS, geometry.out_h, geometry.out_w))
    check = check.astype(np.float32)
    got = StalkRefiner(out).predict(check)
    want = (parts["moves"].predict(check)[0], parts["quality"].predict(check)[1])
    diff = max(float(np.max(np.abs(g - w))) for g, w in zip(got, want, strict=True))
    return MergeReport(out, diff)

