"""The shipped network on other CPU runtimes: ``python bench/runtimes.py [--weights CKPT] [--extra M.onnx ...]``.

ONNX Runtime's CPU provider has no fused Mish: each of the backbone's Mish activations runs as element-
wise passes over its tensor (``docs/speed.md``). OpenCV's DNN module (OpenCV ≥ 5) and OpenVINO fuse Mish
into the convolution before it, but only in torch's own form (``Softplus``, ``Tanh``, ``Mul``), which
ONNX Runtime runs several times slower. So this exports the checkpoint (default: the shipped one) in
both forms (``yolobanana export`` and ``--native-mish``) and times every runtime on each, interleaved,
on a 416×416 input and on the first demo frame's letterbox: ONNX Runtime (default threads, spinning off,
as the runtime detector runs it), OpenCV DNN (its default threads), and OpenVINO when the ``openvino``
package is installed. ``--extra`` adds other models (``.onnx`` files or checkpoints) under ONNX Runtime (another
network: no agreement column). Each runtime's output is compared with ONNX Runtime's on the shipped form. Needs
torch (the export). Run it in a process of its own: after OpenVINO had run, a torch training step in the
same process crashed (OpenVINO 2026.5.1, torch 2.14.1). Writes the ``runtimes`` section of
``bench/RESULTS.md`` (``--no-write``: prints it only).
"""

from __future__ import annotations

import argparse
import datetime as dt
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.results_md import command_line, write_section  # noqa: E402
from yolobanana.benchmarks.common import interleaved, machine, median_ms, versions  # noqa: E402

DEMO_FRAME = "00_raw_000003"
REFERENCE = ("ONNX Runtime", "exp")


def onnxruntime_runner(path: Path):
    from yolobanana.detector import open_session

    session = open_session(path)
    return lambda x: session.run(["output0"], {"images": x})[0]


def opencv_runner(path: Path):
    from yolobanana.detector import opencv_net

    net = opencv_net(path)  # as Detector(engine="opencv") opens it

    def run(x):
        net.setInput(x)
        return net.forward("output0")
    return run


def openvino_runner(path: Path):
    import openvino as ov

    compiled = ov.Core().compile_model(str(path), "CPU", {"PERFORMANCE_HINT": "LATENCY"})
    request = compiled.create_infer_request()
    return lambda x: request.infer({0: x})[0]


def runtimes() -> dict:
    """``{name: runner factory}`` for the runtimes this machine has (OpenVINO only when installed)."""
    found = {"ONNX Runtime": onnxruntime_runner, "OpenCV DNN": opencv_runner}
    try:
        import openvino  # noqa: F401
    except ImportError:
        pass
    else:
        found["OpenVINO"] = openvino_runner
    return found


def export_forms(weights: Path, folder: Path, forms=("exp", "native")) -> dict[str, Path]:
    """``{"exp": shipped form, "native": torch's Mish}``: the checkpoint exported (dynamic input) both ways."""
    from yolobanana.export.onnx import export_checkpoint

    folder.mkdir(parents=True, exist_ok=True)
    out = {}
    for form in forms:
        report = export_checkpoint(weights, folder / f"{form}.onnx", dynamic=True, native_mish=form == "native")
        if not report.parity_ok:
            raise SystemExit(f"bench/runtimes.py: error: the {form} export fails its parity check "
                             f"(max |diff| {report.max_abs_diff:.2e})")
        out[form] = report.path
    return out


def measure(models: dict, inputs: dict, repeats: int, rounds: int) -> tuple[dict, dict]:
    """``(agreement, medians)`` for ``models = {(runtime, form): (factory, path)}``: max |diff| of each
    one's output against the reference's per input (None for an extra model), and ``{(model, input):
    [median ms per round]}``. Each input gets runners of its own: OpenCV and OpenVINO set a network up
    again when the input's shape changes."""
    runners = {(key, name): factory(path) for key, (factory, path) in models.items() for name in inputs}

    def diff(key, name):
        x = inputs[name]
        return float(np.max(np.abs(runners[(key, name)](x) - runners[(REFERENCE, name)](x))))

    agreement = {key: None if key[1] == "extra" else max(diff(key, name) for name in inputs) for key in models}
    medians: dict = {}
    for _ in range(rounds):
        fns = {(key, name): (lambda fn=fn, x=inputs[name]: fn(x)) for (key, name), fn in runners.items()}
        for k, v in interleaved(fns, repeats).items():
            medians.setdefault(k, []).append(median_ms(v))
    return agreement, medians


def markdown(models, inputs, agreement, medians, command: str, repeats: int, rounds: int) -> str:
    def span(values, digits=1):
        lo, hi = (f"{v:.{digits}f}" for v in (min(values), max(values)))
        return lo if lo == hi else f"{lo}–{hi}"

    lines = [
        "## The network on other CPU runtimes: ONNX Runtime, OpenCV DNN, OpenVINO",
        "",
        f"`{command}` on {dt.date.today().isoformat()}: {machine()}; "
        f"{versions('onnxruntime', 'opencv-python-headless', 'openvino')}.",
        f"Medians of {repeats} interleaved runs, in each of {rounds} rounds (ranges over the rounds); the ratio "
        "is to ONNX Runtime on the shipped form in the same round. Form `exp`: Mish as `yolobanana export` writes it "
        "(`export.onnx.OnnxMish`); `native`: torch's Softplus, Tanh, Mul (`--native-mish`). Agreement: max |diff| of "
        "the raw output (boxes in input pixels, scores) against ONNX Runtime on the `exp` form.",
        "",
        "| runtime | form | " + " | ".join(f"{n} (ms) | ratio" for n in inputs) + " | agreement |",
        "| --- | --- | " + " | ".join("---: | ---:" for _ in inputs) + " | ---: |",
    ]
    for key in models:
        cells = []
        for name in inputs:
            ms, ref = medians[(key, name)], medians[(REFERENCE, name)]
            cells += [span(ms), span([a / b for a, b in zip(ms, ref, strict=True)], 2)]
        agree = "—" if agreement[key] is None else f"{agreement[key]:.1e}"
        runtime, form = key if key[1] != "extra" else (key[0], "")
        lines.append(f"| {runtime} | {form or '(other network)'} | " + " | ".join(cells) + f" | {agree} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--weights", type=Path, default=ROOT / "yolobanana/assets/models/yolo-banana-n.pt")
    ap.add_argument("--extra", type=Path, nargs="*", default=[], metavar="MODEL",
                    help="more models run by ONNX Runtime: exported .onnx files, or checkpoints (.pt, "
                         "exported here, named by their folder), e.g. a candidate")
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--no-write", action="store_true", help="print the section, leave bench/RESULTS.md alone")
    args = ap.parse_args(argv)
    for path in [args.weights, *args.extra]:
        if not path.is_file():
            ap.error(f"no such file: {path}")
    from yolobanana.commands.demo import demo_dir
    from yolobanana.detector import Detector
    from yolobanana.frames import load_frame

    with tempfile.TemporaryDirectory() as tmp:
        forms = export_forms(args.weights, Path(tmp))
        frame = load_frame(demo_dir() / DEMO_FRAME)
        blob, _ = Detector(forms["exp"]).preprocess(frame.color)
        inputs = {"416×416": np.random.default_rng(0).random((1, 3, 416, 416), dtype=np.float32),
                  f"frame letterbox {blob.shape[3]}×{blob.shape[2]}": blob}
        models = {(runtime, form): (factory, path) for runtime, factory in runtimes().items()
                  for form, path in forms.items()}
        for path in args.extra:
            label = path.parent.name if path.suffix == ".pt" else path.name
            if path.suffix == ".pt":
                path = export_forms(path, Path(tmp) / label, forms=("exp",))["exp"]
            models[(f"ONNX Runtime, {label}", "extra")] = (onnxruntime_runner, path)
        agreement, medians = measure(models, inputs, args.repeats, args.rounds)
    command = command_line("runtimes.py", argv)
    text = markdown(models, inputs, agreement, medians, command, args.repeats, args.rounds)
    print(text)
    if not args.no_write:
        write_section("runtimes", text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
