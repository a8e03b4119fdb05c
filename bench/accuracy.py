"""Accuracy on the benchmark set, from a ``yolobanana eval`` report: ``python bench/accuracy.py EVAL.json``.

Run ``yolobanana eval --data DATA/benchmark --weights CKPT --out DIR`` first; this writes the ``accuracy``
section of ``bench/RESULTS.md`` from ``DIR/eval.json`` (AP per class, stalk localization, bunch size,
weight with the paper's and with fitted coefficients), naming the command, machine and date. A report
of ``yolobanana eval --tta`` goes to the ``accuracy_tta`` section instead, one of an ONNX model to
``accuracy_onnx`` and one with ``--plane-offset`` to ``accuracy_plane``; ``--section NAME`` names another
(a run at another ``--imgsz``, say).
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.results_md import RESULTS, write_section  # noqa: E402
from yolobanana.accuracy import AccuracyReport, ap_table, format_report, pipeline_ap_lines  # noqa: E402
from yolobanana.benchmarks.common import machine  # noqa: E402


def _default_section(report: dict) -> str:
    """Where a report goes unless ``--section`` says: ``accuracy`` holds the checkpoint's own report, so
    that a run through a runtime, with TTA or on another plane does not overwrite it."""
    det = report.get("detection", {})
    if det.get("tta"):
        return "accuracy_tta"
    if report.get("plane_offset"):
        return "accuracy_plane"
    return {"onnxruntime": "accuracy_onnx", "opencv": "accuracy_opencv"}.get(det.get("runtime"), "accuracy")


def markdown(report: dict, command: str, section: str = "accuracy") -> str:
    det = report.get("detection", {})
    title = "## Accuracy on the benchmark set" + (", mirror test-time augmentation (`--tta`)" if det.get("tta") else "")
    onnx = det.get("runtime") in ("onnxruntime", "opencv")
    plane = report.get("plane_offset") or 0
    if det.get("runtime") == "opencv":
        title += ", the ONNX model on OpenCV's DNN module (`--engine opencv`)"
    elif onnx:
        title += ", the exported ONNX model through ONNX Runtime"
    if plane:
        title += f", the object plane {plane:g} × the bunch's width behind the paper's (`--plane-offset {plane:g}`)"
    if not onnx and not plane and section not in ("accuracy", "accuracy_tta"):
        title += f", detector input side {det.get('imgsz', '?')} px"
    lines = [title, "",
             f"Command: `{command}`, then `python bench/accuracy.py {report.get('_path', 'eval.json')}"
             f"{'' if section == _default_section(report) else f' --section {section}'}`. "
             f"Machine: {machine(load=False)}. Date: {dt.date.today().isoformat()}. Data: `{report['data']}`, split "
             f"`{report['split']}`; weights `{report['weights']}` ({det.get('model', '?')}).", "",
             f"Detection ({det.get('images', '?')} images at {det.get('imgsz', '?')} px, COCOeval"
             + (", the runtime detector at score 0.001 and NMS IoU 0.6" if onnx else "") + "):", "",
             *ap_table(det)]
    if "detection_pipeline" in report:
        lines += ["", *pipeline_ap_lines(report)]
    for key, title in (("measurement_detector", "Measurement with the detector's boxes (ONNX pipeline)"),
                       ("measurement_truth_boxes", "Measurement with the true boxes (the measurement alone)")):
        if key in report:
            lines += ["", f"{title}:", "", format_report(AccuracyReport.from_dict(report[key]))]
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("eval_json", type=Path)
    p.add_argument("--command", default=None,
                   help="the eval command that produced it (for the record; default: the one eval.json names)")
    p.add_argument("--section", default=None, help="the RESULTS.md section to write (default: accuracy; "
                                                     "accuracy_tta, accuracy_plane or accuracy_onnx for a --tta, "
                                                     "--plane-offset or ONNX model's report)")
    p.add_argument("--results", type=Path, default=RESULTS, help="RESULTS.md to update (default: bench/RESULTS.md)")
    args = p.parse_args(argv)
    report = json.loads(args.eval_json.read_text())
    report["_path"] = str(args.eval_json)
    command = (args.command or report.get("command")
               or f"yolobanana eval --data {report['data']} --weights {report['weights']}")
    section = args.section or _default_section(report)
    write_section(section, markdown(report, command, section), args.results)
    print(f"wrote the {section} section of {args.results}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
