"""Export of a real YOLO-Banana checkpoint: parity on a second input size, metadata round trip, CLI."""

import json

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("onnx")

from yolobanana.cli import main  # noqa: E402
from yolobanana.detector import Detector  # noqa: E402
from yolobanana.errors import InputError  # noqa: E402


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    from yolobanana.models import build
    from yolobanana.train.checkpoint import save_checkpoint, versions

    torch.manual_seed(0)
    model = build("yolo-banana-n").eval()
    path = tmp_path_factory.mktemp("ckpt") / "n.pt"
    save_checkpoint({"config": model.config.to_dict(), "state_dict": model.state_dict(), "optimizer": None,
                     "epoch": 3, "metrics": {"AP50": {"bunch": 0.25, "stalk": 0.125}}, "versions": versions(),
                     "imgsz": 320}, path)
    return path


def test_export_parity_on_second_size_and_metadata(checkpoint, tmp_path, capsys):
    out = tmp_path / "n.onnx"
    assert main(["export", "--weights", str(checkpoint), "--out", str(out), "--dynamic"]) == 0
    printed = capsys.readouterr().out
    assert "parity ONNX Runtime vs torch on (2, 3, 256, 352)" in printed and printed.rstrip().endswith("ok")
    assert "(input (batch, 3, height, width), traced at (1, 3, 320, 320), raw output0)" in printed
    det = Detector(out)
    assert det.imgsz == (320, 320) and det.stride == 32 and det.names == ("bunch", "stalk")
    assert det.config["name"] == "yolo-banana-n" and det.config["spp"] is False
    assert det.metrics == {"AP50": {"bunch": 0.25, "stalk": 0.125}}
    assert det.dynamic


def test_onnx_mish_is_mish_and_the_graph_has_no_softplus(checkpoint, tmp_path):
    import onnx

    from yolobanana.export.onnx import OnnxMish, onnx_friendly
    from yolobanana.models import build

    x = torch.cat([torch.linspace(-60, 60, 20001), torch.tensor([-1e4, -88.0, 19.99, 20.0, 20.01, 1e4])])
    assert torch.allclose(OnnxMish()(x), torch.nn.functional.mish(x), rtol=1e-6, atol=1e-6)
    model = build("yolo-banana-n").eval()
    friendly = onnx_friendly(model)
    assert any(isinstance(m, torch.nn.Mish) for m in model.modules())  # the original is left alone
    assert not any(isinstance(m, torch.nn.Mish) for m in friendly.modules())
    out = tmp_path / "n.onnx"
    assert main(["export", "--weights", str(checkpoint), "--out", str(out)]) == 0  # parity against nn.Mish
    proto = onnx.load(out)
    ops = {node.op_type for node in proto.graph.node}
    assert "Softplus" not in ops and "Tanh" not in ops and "Exp" in ops
    assert {p.key: p.value for p in proto.metadata_props}["mish"] == "exp"


def test_native_mish_export_keeps_torchs_mish(checkpoint, tmp_path, capsys):
    import onnx

    out = tmp_path / "native.onnx"
    assert main(["export", "--weights", str(checkpoint), "--out", str(out), "--native-mish"]) == 0
    assert capsys.readouterr().out.rstrip().endswith("ok")  # parity against nn.Mish
    proto = onnx.load(out)
    ops = [node.op_type for node in proto.graph.node]
    assert ops.count("Softplus") == ops.count("Tanh") > 0 and "Exp" not in ops
    assert {p.key: p.value for p in proto.metadata_props}["mish"] == "native"


@pytest.mark.parametrize("engine, mish", [("onnxruntime", "exp"), ("opencv", "native")])
def test_eval_exports_a_checkpoint_in_the_form_of_mish_its_engine_runs_fastest(checkpoint, tmp_path, engine, mish):
    from yolobanana.commands.eval import EvalContext, _onnx_model

    ctx = EvalContext(tmp_path, checkpoint, "test", tmp_path, None, 1, "cpu", engine=engine)
    path, imgsz = _onnx_model(ctx)
    assert path == tmp_path / "model.onnx" and imgsz is None and _onnx_model(ctx)[0] == path  # exported once
    det = Detector(path)
    assert det.mish == mish and det.imgsz == (320, 320)


def test_exported_nms_graph_matches_runtime_nms(checkpoint, tmp_path):
    plain, nms = tmp_path / "plain.onnx", tmp_path / "nms.onnx"
    for path, extra in ((plain, []), (nms, ["--nms"])):
        assert main(["export", "--weights", str(checkpoint), "--out", str(path), "--no-check",
                     "--conf", "0.001", *extra]) == 0
    rng = np.random.default_rng(0)
    img = rng.integers(0, 255, (480, 640, 3), dtype=np.uint8)
    a = Detector(plain, conf=0.001, iou=0.45)(img)
    b = Detector(nms, conf=0.001, iou=0.45)(img)
    assert len(a) > 0
    order_a, order_b = np.lexsort((a.scores, a.classes)), np.lexsort((b.scores, b.classes))
    np.testing.assert_allclose(a.boxes[order_a], b.boxes[order_b], atol=1e-2)
    np.testing.assert_allclose(a.scores[order_a], b.scores[order_b], atol=1e-5)


def test_export_errors(tmp_path, capsys):
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"nope")
    assert main(["export", "--weights", str(bad), "--out", str(tmp_path / "x.onnx")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "bad.pt" in err[0] and "not a loadable checkpoint" in err[0]
    assert main(["export", "--weights", str(bad), "--out", str(tmp_path / "x.onnx"), "--imgsz", "100"]) == 2
    assert "multiple of 32" in capsys.readouterr().err
    assert not (tmp_path / "x.onnx").exists()


def test_runtimes_bench_times_both_forms_on_each_runtime(checkpoint, capsys, monkeypatch):
    import sys

    from tests.helpers.scripts import load_script

    # OpenVINO stays out where it is installed: torch segfaulted in a later training test of the same
    # process after it had run (OpenVINO 2026.5, torch 2.14)
    monkeypatch.setitem(sys.modules, "openvino", None)
    tool = load_script("bench/runtimes.py")
    assert tool.main(["--weights", str(checkpoint), "--extra", str(checkpoint), "--repeats", "1", "--rounds", "1",
                      "--no-write"]) == 0
    rows = {tuple(c.strip() for c in line.split("|")[1:3]): line.split("|")
            for line in capsys.readouterr().out.splitlines() if line.startswith("| ") and "---" not in line}
    assert {("ONNX Runtime", "exp"), ("ONNX Runtime", "native"), ("OpenCV DNN", "exp"), ("OpenCV DNN", "native"),
            ("ONNX Runtime, ckpt0", "(other network)")} <= set(rows)  # the extra checkpoint named by its folder
    assert rows[("ONNX Runtime", "exp")][4].strip() == "1.00" and rows[("ONNX Runtime", "exp")][7].strip() == "0.0e+00"
    for key, cells in rows.items():
        if key[1] in ("exp", "native"):  # one network in every runtime: the outputs agree
            assert float(cells[7]) < 1e-3, cells
    assert rows[("ONNX Runtime, ckpt0", "(other network)")][7].strip() == "—"
    with pytest.raises(SystemExit):
        tool.main(["--weights", "missing.pt"])
    assert "no such file: missing.pt" in capsys.readouterr().err


def test_a_graph_unlike_torch_fails_the_nms_export_check_though_nms_leaves_no_row(checkpoint, tmp_path,
                                                                                   monkeypatch):
    """On random images the in-graph NMS keeps nothing, so comparing its rows alone proved nothing: the
    check compares the raw predictions before NMS as well."""
    from yolobanana.export import onnx as export_onnx
    from yolobanana.train.checkpoint import load_checkpoint, model_from_checkpoint

    model = model_from_checkpoint(load_checkpoint(checkpoint))
    kwargs = {"config": model.config.to_dict(), "strides": model.config.strides, "imgsz": 320, "nms": True}
    good = export_onnx.export_onnx(model, tmp_path / "good.onnx", **kwargs)
    assert good.parity_ok and good.nms_rows == 0 and good.max_abs_diff < 1e-4

    friendly = export_onnx.onnx_friendly

    def off_by_a_little(m):  # an exported graph that no longer computes what torch does
        wrong = friendly(m)
        with torch.no_grad():
            [p for name, p in wrong.named_parameters() if name.endswith("bias")][-1].add_(0.5)  # a head's
        return wrong

    monkeypatch.setattr(export_onnx, "onnx_friendly", off_by_a_little)
    bad = export_onnx.export_onnx(model, tmp_path / "bad.onnx", **kwargs)
    assert bad.nms_rows == 0 and not bad.parity_ok and bad.max_abs_diff > 1e-3


def test_a_model_with_nms_inside_refuses_a_lower_conf_or_another_iou_than_it_was_exported_with(checkpoint,
                                                                                                 tmp_path):
    path = tmp_path / "nms.onnx"
    assert main(["export", "--weights", str(checkpoint), "--out", str(path), "--no-check", "--nms",
                 "--conf", "0.3", "--iou", "0.5"]) == 0
    assert Detector(path, conf=0.3, iou=0.5).has_nms and Detector(path, conf=0.6, iou=0.5).conf == 0.6
    message = (r"NMS is in this model's graph, exported with --conf 0.3 --iou 0.5: a conf \(--conf\) of {} with an "
               r"NMS IoU \(--iou\) of {} needs a model exported without --nms, or with --nms --conf {} --iou {}")
    with pytest.raises(InputError, match=message.format(0.25, 0.5, 0.25, 0.5)):
        Detector(path, conf=0.25, iou=0.5)
    with pytest.raises(InputError, match=message.format(0.3, 0.45, 0.3, 0.45)):
        Detector(path, conf=0.3, iou=0.45)


def test_metadata_metrics_are_strict_json_with_a_missing_class_as_null(tmp_path):
    from yolobanana.export import onnx as export_onnx
    from yolobanana.models import build

    model = build("yolo-banana-n").eval()
    out = tmp_path / "m.onnx"
    export_onnx.export_onnx(model, out, config=model.config.to_dict(), strides=model.config.strides, imgsz=128,
                            metrics={"AP50_stalk": float("nan"), "AP50_bunch": 0.5}, check=False)
    text = Detector(out).session.get_modelmeta().custom_metadata_map["metrics"]
    assert "NaN" not in text and json.loads(text) == {"AP50_bunch": 0.5, "AP50_stalk": None}
