"""Export a trained stalk refiner (``refiner.pt``) to the ONNX file :class:`~yolobanana.stalk_refine.
StalkRefiner` reads: input ``crops`` (N, 5, H, W) with a dynamic N, output ``refined`` (N, 5) — the four
edge moves and the predicted IoU, its sigmoid taken inside the graph — and the metadata prop
``yolobanana_refiner``. A parity check compares ONNX Runtime with torch on a batch of another size."""

from __future__ import annotations

import os
import warnings
from pathlib import Path

import numpy as np
import torch
from torch import nn

from ..atomic import atomic_path
from ..detector import session_options
from ..stalk_refine import CHANNELS, METADATA_KEY, CropGeometry, geometry_json
from .onnx import OPSET, ExportReport, _jsonable


class _Exported(nn.Module):
    def __init__(self, net: nn.Module):
        super().__init__()
        self.net = net

    def forward(self, crops: torch.Tensor) -> torch.Tensor:
        out = self.net(crops)
        return torch.cat([out[:, :4], torch.sigmoid(out[:, 4:])], 1)


def export_refiner(weights: str | os.PathLike, out: str | os.PathLike, *, rtol: float = 1e-3,
                   atol: float = 1e-4) -> ExportReport:
    """Write the ONNX refiner of checkpoint ``weights`` to ``out`` atomically; returns the parity report."""
    import onnx
    import onnxruntime as ort

    from ..train.refiner import load_refiner

    net, ckpt = load_refiner(weights)
    geometry = CropGeometry(**ckpt["config"]["geometry"])
    graph = _Exported(net).eval()
    out = Path(out)
    shape = (CHANNELS, geometry.out_h, geometry.out_w)
    example = torch.rand(1, *shape, generator=torch.Generator().manual_seed(0)) - 0.5
    with atomic_path(out, suffix=".onnx") as tmp:
        with warnings.catch_warnings(), torch.no_grad():
            warnings.simplefilter("ignore")
            torch.onnx.export(graph, (example,), tmp, input_names=["crops"], output_names=["refined"],
                              opset_version=OPSET, dynamic_axes={"crops": {0: "n"}, "refined": {0: "n"}},
                              do_constant_folding=True, dynamo=False)
        proto = onnx.load(tmp)
        entry = proto.metadata_props.add()
        entry.key = METADATA_KEY
        entry.value = geometry_json(geometry, metrics=_jsonable(ckpt.get("metrics", {})),
                                    epochs=int(ckpt.get("epoch", 0)), samples=int(ckpt.get("n_samples", 0)))
        onnx.checker.check_model(proto)
        onnx.save(proto, tmp)
    check = torch.rand(3, *shape, generator=torch.Generator().manual_seed(1)) - 0.5
    session = ort.InferenceSession(str(out), session_options(), providers=["CPUExecutionProvider"])
    got = session.run(["refined"], {"crops": check.numpy()})[0]
    with torch.no_grad():
        want = graph(check).numpy()
    ok = got.shape == want.shape and bool(np.allclose(got, want, rtol=rtol, atol=atol))
    diff = float(np.max(np.abs(got - want))) if got.shape == want.shape else float("nan")
    return ExportReport(out, tuple(example.shape), tuple(check.shape), diff, ok)
