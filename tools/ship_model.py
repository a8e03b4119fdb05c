"""Ship a trained detector into the package: slim checkpoint, ONNX export and model card.

    python tools/ship_model.py --run runs/shipped-n --eval runs/eval-shipped/eval.json \
        --train-data data/train --bench-data data/benchmark

writes ``yolobanana/assets/models/yolo-banana-n.pt`` (EMA weights, config, metrics, versions; loads
with ``weights_only=True``), ``yolo-banana-n.onnx`` (``yolobanana export`` with its parity check) and
``MODEL_CARD.md``, whose every figure is read from the run folder (``metrics.csv``, the checkpoint)
and the ``yolobanana eval`` report: nothing is typed in by hand.
"""

from __future__ import annotations

import argparse
import csv
import datetime as dt
import json
import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from yolobanana.atomic import write_text  # noqa: E402

ASSETS = ROOT / "yolobanana" / "assets" / "models"
ACTIVATION_NAMES = {"mish": "Mish", "leaky": "LeakyReLU", "silu": "SiLU", "relu": "ReLU"}


def _dataset(folder: Path) -> dict:
    info = json.loads((folder / "dataset.json").read_text()) if (folder / "dataset.json").is_file() else {}
    return info


def _measurement_rows(section: dict) -> list[str]:
    from yolobanana.accuracy import AccuracyReport, format_report

    return format_report(AccuracyReport.from_dict(section)).splitlines()


SHIPPED_CARD = "yolobanana/assets/models/MODEL_CARD.md"


def card_at(commit: str, path: str = SHIPPED_CARD) -> str:
    """The model card at ``path`` (repository-relative) as committed at ``commit`` (``git show``)."""
    return subprocess.run(["git", "-C", str(ROOT), "show", f"{commit}:{path}"],
                          check=True, capture_output=True, text=True).stdout


def parent_name(commit: str, path: str = SHIPPED_CARD) -> str:
    """How a card names the model a run started from: the shipped one, or a candidate's card elsewhere."""
    if path == SHIPPED_CARD:
        return f"the model shipped at commit `{commit}`"
    return f"the candidate model of `{Path(path).parent}` at commit `{commit}`"


def stage_lines(card_text: str) -> list[str]:
    """The training-data and training bullets of a model card, indented one level (nested ones keep theirs)."""
    keep, section = [], None
    for line in card_text.splitlines():
        if line.startswith("## "):
            section = line[3:]
        elif line.lstrip().startswith("- ") and (section == "Training" or (section or "").startswith("Data")):
            if not line.lstrip().startswith(("- Benchmark", "- No real")):
                keep.append("  " + line)
    return keep


def earlier_stages(parent: str, parent_card: str) -> list[str]:
    """The training bullets of a run started with ``--init``: the stages of the ``parent`` model
    (:func:`parent_name`; from its card), then this run as the next stage."""
    lines = stage_lines(parent_card)
    # The parent's own top-level stages: "- Stage N" or "- Stages 1–N" (nested ones are older cards').
    done = max((int(m.group(1)) for line in lines if (m := re.match(r"  - Stages? (?:1–)?(\d+)", line))), default=0)
    if done:
        head = f"- Stages 1–{done}, {parent} (its card):"
        lines = [line.replace(", this run:", ":") for line in lines]
    else:
        done = 1
        head = f"- Stage 1, {parent} (trained from random weights; its card):"
    return [head, *lines, f"- Stage {done + 1}, this run: started from stage {done}'s weights (`--init`, a fresh "
            "optimiser and schedule) on the whole training set above:"]


def run_size(eval_report: dict, opt: dict) -> int:
    """The input side the shipped ONNX model runs at: the one its benchmark figures were measured at."""
    return int(eval_report.get("detection", {}).get("imgsz") or opt["imgsz"])


def _letterbox_text(side: int) -> str:
    import numpy as np

    from yolobanana.detector import letterbox

    padded, _ = letterbox(np.zeros((720, 1280, 3), np.uint8), (side, side), auto=True)
    return f"a 1280×720 frame is letterboxed to {padded.shape[1]}×{padded.shape[0]}, not padded to {side}×{side}"


def card(run: Path, eval_report: dict, train_data: Path, bench_data: Path, ckpt: dict, summary, commit: str,
         status: str = "", parent: str = "", parent_card: str = "", bench_commit: str = "") -> str:
    from yolobanana.benchmarks.common import machine

    rows = list(csv.DictReader((run / "metrics.csv").open()))
    opt = ckpt["train_options"]
    seconds = sum(float(r.get("train_s") or 0) + float(r.get("val_s") or 0) for r in rows)
    tr, be = _dataset(train_data), _dataset(bench_data)
    side = run_size(eval_report, opt)
    resized = side != int(opt["imgsz"])
    stage = "  " if parent else ""
    act = ACTIVATION_NAMES[ckpt["config"].get("activation", "mish")]
    lines = [
        "# Model card: YOLO-Banana-n (shipped detector)",
        "",
        f"Shipped with yolobanana; written by `tools/ship_model.py` on {dt.date.today().isoformat()} from the "
        f"training run and the `yolobanana eval` report (generator and code at commit `{commit}`).",
        "",
        *([f"**Status: {status}**", ""] if status else []),
        "## Model",
        f"- `{ckpt['config']['name']}`: CSPDarknet53 backbone ({act}), no SPP, slim PAN neck, anchor heads at "
        f"strides {', '.join(map(str, ckpt['config']['strides']))}; classes {', '.join(ckpt['config']['names'])}.",
        f"- {summary.params / 1e6:.2f} M parameters, {summary.gflops:.2f} GFLOPs at 416×416.",
        "- Files: `yolo-banana-n.onnx` (what `yolobanana run` / `demo` load; input `images` B×3×H×W RGB 0–1, height "
        f"and width dynamic: {_letterbox_text(side)}), `yolo-banana-n.native-mish.onnx` (the same network with "
        "torch's Mish, `yolobanana export --native-mish`: what `--engine opencv` loads) and "
        "`yolo-banana-n.pt` (EMA weights + config; `torch.load(weights_only=True)`).",
        *([f"- Trained at {opt['imgsz']} px, run at {side} px: the ONNX model's `imgsz` metadata is {side}, the size "
           "every benchmark figure below was measured at (`yolobanana run --imgsz` overrides it)."]
          if resized else []),
        "",
        "## Data (synthetic only)",
        f"- Training: `yolobanana synth --out {train_data} --n {tr.get('n', '?')} --seed {tr.get('seed', '?')} "
        f"--preset {tr.get('preset', 'train')} --workers 2 --imgsz {tr.get('imgsz', '?')}` "
        f"(frames per split: {', '.join(f'{k} {len(v)}' for k, v in tr.get('splits', {}).items())}).",
        f"- Benchmark: `yolobanana synth --out {bench_data} --preset benchmark --n {be.get('n', '?')} --workers 2 "
        f"--imgsz {be.get('imgsz', '?')}` (seed fixed in code: {be.get('seed', '?')}"
        + (f"; generator at commit `{bench_commit}`" if bench_commit not in ("", commit)
           else "") + ").",
        "- No real orchard image was used for training or for any figure below.",
        "",
        "## Training",
        *(earlier_stages(parent, parent_card) if parent else []),
        f"{stage}- Command: `yolobanana train --data {opt['data']} --model {opt['model']} --imgsz {opt['imgsz']} "
        f"--epochs {opt['epochs']} --batch {opt['batch']}"
        + (f" --small-imgsz {opt['small_imgsz']} --small-epochs {opt['small_epochs']}" if opt.get("small_imgsz")
           else "")
        + f" --close-mosaic {opt.get('close_mosaic')} --seed {opt['seed']}"
        + (f" --init {opt['init']} --lr0 {opt['lr0']} --warmup-epochs {opt['warmup_epochs']}" if opt.get("init")
           else "")
        + (f" --activation {opt['activation']}" if opt.get("activation") else "")
        + "`.",
        f"{stage}- Epochs completed: {len(rows)} of {opt['epochs']}; training + validation wall time "
        f"{seconds / 3600:.2f} h on {machine(load=False)}, shared with other work.",
        f"{stage}- Last epoch: loss {float(rows[-1]['loss']):.4f}"
        + (f", val mAP50 {float(rows[-1]['mAP50']):.3f}, mAP50:95 {float(rows[-1]['mAP50_95']):.3f}"
           if rows[-1].get("mAP50") else "") + ".",
        "",
        *evaluation_sections(eval_report, f"yolobanana eval --data {bench_data} --weights {run / 'best.pt'}"
                             + (f" --imgsz {side}" if resized else "")),
    ]
    return "\n".join(lines) + "\n"


DETECTION_HEADING = "## Detection on the benchmark set"


def evaluation_sections(eval_report: dict, eval_command: str, preamble: str = "") -> list[str]:
    """The card's figures from a ``yolobanana eval`` report: AP per class, the measurement with the
    detector's and with the true boxes, the limits and the command (``preamble``: a line put first)."""
    from yolobanana.accuracy import ap_table, pipeline_ap_lines

    det = eval_report.get("detection", {})
    lines = [f"{DETECTION_HEADING} ({eval_report.get('split')}, {det.get('images', '?')} images, "
             f"{det.get('imgsz', '?')} px)", "", *([preamble, ""] if preamble else []), *ap_table(det)]
    if "detection_pipeline" in eval_report:
        lines += ["", *pipeline_ap_lines(eval_report)]
    for key, title in (("measurement_detector", "Measurement with the detector's boxes (ONNX pipeline)"),
                       ("measurement_truth_boxes", "Measurement with the true boxes (measurement alone)")):
        if key in eval_report:
            lines += ["", f"## {title}", "", *_measurement_rows(eval_report[key])]
    return lines + [
        "",
        "## Limits",
        "- Trained and scored on rendered scenes only; real orchard images differ (texture, light, leaves). "
        "Expect lower AP on real data until the model is fine-tuned on labelled real frames.",
        "- Weights in kg come from the paper's `h+Vp` coefficients unless a `fit-weight` model is given; calibrate "
        "on your own weighed bunches.",
        "",
        f"Evaluation command: `{eval_command}`.",
    ]


def refreshed_card(card_text: str, eval_report: dict, eval_command: str, commit: str) -> str:
    """``card_text`` with everything from its detection section on re-measured from ``eval_report`` (the
    model, data and training sections kept): for a shipped model whose measurement code has changed."""
    if DETECTION_HEADING not in card_text:
        raise ValueError(f"the card has no '{DETECTION_HEADING}' section to replace")
    head = card_text[: card_text.index(DETECTION_HEADING)]
    preamble = (f"Re-measured on {dt.date.today().isoformat()} with the code at commit `{commit}` "
                "(`tools/ship_model.py --refresh`); the model is the one trained above.")
    return head + "\n".join(evaluation_sections(eval_report, eval_command, preamble)) + "\n"


def refresh_main(args) -> int:
    """``--refresh``: rewrite the shipped card's figures from ``--eval``, keeping the model and training."""
    path = args.out / "MODEL_CARD.md"
    commit = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"], check=True,
                            capture_output=True, text=True).stdout.strip()
    text = refreshed_card(path.read_text(), json.loads(args.eval.read_text()), args.eval_command, commit)
    write_text(path, text)
    print(f"wrote {path}")
    return 0


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--refresh", action="store_true",
                   help="only rewrite the shipped card's figures from --eval (given with --eval-command), "
                        "keeping its model, data and training sections")
    p.add_argument("--eval-command", default="", help="with --refresh: the eval command that wrote --eval")
    p.add_argument("--run", type=Path, help="training run folder (best.pt, metrics.csv)")
    p.add_argument("--weights", default="best.pt", help="checkpoint in the run folder (default best.pt)")
    p.add_argument("--eval", type=Path, required=True, help="eval.json from 'yolobanana eval' on the benchmark set")
    p.add_argument("--train-data", type=Path)
    p.add_argument("--bench-data", type=Path)
    p.add_argument("--commit", default="", help="generator/code commit the data and run used")
    p.add_argument("--out", type=Path, default=ASSETS)
    p.add_argument("--status", default="", help="a line saying what this model is (e.g. an interim model)")
    p.add_argument("--bench-commit", default="",
                   help="generator commit of the benchmark set, when it differs from --commit")
    p.add_argument("--parent-commit", default="",
                   help="for a run started with --init: the commit whose shipped model card describes that start")
    p.add_argument("--parent-card", default=SHIPPED_CARD,
                   help="with --parent-commit: that start's card, repository-relative, when it is not the shipped "
                        "one (e.g. candidates/NAME/MODEL_CARD.md)")
    args = p.parse_args(argv)
    if args.refresh:
        if not args.eval_command:
            p.error("--refresh needs --eval-command (the command that wrote --eval)")
        return refresh_main(args)
    missing = [f"--{k.replace('_', '-')}" for k in ("run", "train_data", "bench_data") if getattr(args, k) is None]
    if missing:
        p.error(f"the following arguments are required: {', '.join(missing)}")

    from yolobanana.export.onnx import export_checkpoint
    from yolobanana.models import summarize
    from yolobanana.models.config import YoloConfig
    from yolobanana.train.checkpoint import load_checkpoint, save_checkpoint

    ckpt = load_checkpoint(args.run / args.weights)
    args.out.mkdir(parents=True, exist_ok=True)
    slim = {k: ckpt[k] for k in ("config", "state_dict", "epoch", "metrics", "versions", "train_options")}
    slim["optimizer"] = None
    pt = save_checkpoint(slim, args.out / "yolo-banana-n.pt")
    eval_report = json.loads(args.eval.read_text())
    # dynamic, at the size the eval measured: as `yolobanana eval` exports it for its measurement section
    report = export_checkpoint(pt, args.out / "yolo-banana-n.onnx", dynamic=True,
                               imgsz=run_size(eval_report, ckpt["train_options"]))
    native = export_checkpoint(pt, args.out / "yolo-banana-n.native-mish.onnx", dynamic=True,
                               imgsz=run_size(eval_report, ckpt["train_options"]), native_mish=True)
    for r in (report, native):
        if not r.parity_ok:
            print(f"parity check failed for {r.path.name} (max |diff| {r.max_abs_diff:.2e})", file=sys.stderr)
            return 1
    summary = summarize(YoloConfig.from_dict(ckpt["config"]))
    parent, parent_card = "", ""
    if args.parent_commit:
        parent = parent_name(args.parent_commit, args.parent_card)
        parent_card = card_at(args.parent_commit, args.parent_card)
    text = card(args.run, eval_report, args.train_data, args.bench_data, ckpt, summary, args.commit, args.status,
                parent, parent_card, args.bench_commit)
    write_text(args.out / "MODEL_CARD.md", text)
    print(f"wrote {pt}, {report.path} (parity max |diff| {report.max_abs_diff:.1e}), {native.path} (parity max "
          f"|diff| {native.max_abs_diff:.1e}), {args.out / 'MODEL_CARD.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
