"""The model family: ``yolobanana bench models`` (SPEC §8: training images per second).

1. Parameters and GFLOPs of every registered model at 416 × 416 (the ``yolobanana models`` table).
2. CPU training throughput: images per second of a full training step (forward, CIoU/BCE loss,
   backward, gradient clipping, SGD step, EMA update) of ``yolo-banana-n`` on random images with 4
   boxes each, median over ``steps`` timed steps after one warm-up step, for each torch thread count.

Needs torch (the ``train`` extra).
"""

from __future__ import annotations

import datetime as dt
import statistics
import sys
import time

from ..errors import InputError, require
from .common import BenchResult, machine

MODEL = "yolo-banana-n"
TABLE_IMGSZ = 416


def train_throughput(name: str, imgsz: int, batch: int, steps: int, threads: int) -> tuple[float, list[float]]:
    """(images per second, the ``steps`` timed step times in seconds) of training ``name`` at ``imgsz``
    with ``threads`` torch threads (the process's thread count is restored afterwards)."""
    import torch

    from ..models import build
    from ..train.ema import ModelEMA
    from ..train.loss import YoloLoss
    from ..train.trainer import param_groups

    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        torch.manual_seed(0)
        model = build(name).train()
        crit = YoloLoss(model.config, imgsz=imgsz)
        opt = torch.optim.SGD(param_groups(model, 5e-4), lr=0.01, momentum=0.937, nesterov=True)
        ema = ModelEMA(model)
        g = torch.Generator().manual_seed(0)
        x = torch.rand(batch, 3, imgsz, imgsz, generator=g)
        # targets (image, class, cx, cy, w, h), normalised: 4 boxes per image, classes 0 and 1
        t = torch.rand(batch * 4, 6, generator=g) * torch.tensor([0, 2, 0.8, 0.8, 0.3, 0.3]) + torch.tensor(
            [0, 0, 0.1, 0.1, 0.02, 0.02])
        t[:, 0] = torch.arange(batch).repeat_interleave(4).float()
        t[:, 1] = t[:, 1].floor()
        times = []
        for k in range(steps + 1):  # step 0 warms up
            t0 = time.perf_counter()
            loss, _ = crit(model(x), t)
            opt.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), 10.0)
            opt.step()
            ema.update(model)
            if k:
                times.append(time.perf_counter() - t0)
    finally:
        torch.set_num_threads(before)
    return batch / statistics.median(times), times


def run(steps: int = 6, batch: int = 8, imgsz: int = 416, threads=(1, 2), command: str | None = None,
        log=None) -> BenchResult:
    """The parameter/GFLOPs table and the training throughput of ``yolo-banana-n`` at ``imgsz`` (a
    multiple of 32), batch ``batch``, with each count in ``threads``; ``command`` is the command line the
    section records (default: the ``yolobanana bench models`` one with these options)."""
    log = log or (lambda msg: print(msg, file=sys.stderr))
    threads = [int(th) for th in threads]
    for flag, value in (("--steps", steps), ("--batch", batch)):
        if value < 1:
            raise InputError(f"{flag} must be at least 1, got {value}")
    if imgsz < 32 or imgsz % 32:
        raise InputError(f"--imgsz must be a positive multiple of 32, got {imgsz}")
    if not threads or min(threads) < 1:
        raise InputError(f"--threads takes thread counts of at least 1, got {' '.join(map(str, threads)) or 'none'}")
    torch = require("torch", "train", "the training benchmark")
    from ..commands.models import rows

    if command is None:
        command = (f"yolobanana bench models --steps {steps} --batch {batch} --imgsz {imgsz} "
                   f"--threads {' '.join(map(str, threads))}")
    where = machine()  # before the timed steps: the load average says what else was running
    log(f"bench models: parameters and GFLOPs at {TABLE_IMGSZ}")
    table = rows(TABLE_IMGSZ)
    speed = []
    for th in threads:
        log(f"bench models: training {MODEL} at {imgsz} px, batch {batch}, {th} thread(s), {steps} timed steps")
        ips, times = train_throughput(MODEL, imgsz, batch, steps, th)
        speed.append({"threads": th, "images_per_s": ips, "step_s": times})
        log(f"bench models: {th} thread(s): {ips:.2f} images/s")
    summary = {"command": command, "machine": where, "date": dt.date.today().isoformat(),
               "torch": torch.__version__, "table_imgsz": TABLE_IMGSZ, "models": table,
               "train": {"model": MODEL, "imgsz": imgsz, "batch": batch, "steps": steps, "speed": speed}}
    return BenchResult("models", _markdown(summary), summary)


def _markdown(s: dict) -> str:
    from ..commands.models import table

    tr = s["train"]
    lines = [
        "## Model family: parameters, GFLOPs, training throughput, AP",
        "",
        f"`{s['command']}` on the {s['machine']}, {s['date']} (torch {s['torch']}). GFLOPs = 2 × multiply-adds",
        f"of one {s['table_imgsz']} × {s['table_imgsz']} image (torch.utils.flop_counter); 'vs YOLOv4' = "
        "parameters / YOLOv4 baseline of the same",
        "size. The l-size YOLOv4 baseline is the real YOLOv4 (≈ 64 M parameters); YOLO-Banana-l keeps CSPDarknet53",
        "whole, drops SPP and cuts the neck stacks to three convolutions: 0.59 × the parameters (the paper's",
        "weight file: 137 / 244 MB = 0.56 ×).",
        "",
        "```",
        table(s["models"], s["table_imgsz"]),
        "```",
        "",
        f"Training throughput of `{tr['model']}` at {tr['imgsz']} × {tr['imgsz']}, batch {tr['batch']}",
        f"(forward + loss + backward + SGD + EMA, random images, median of {tr['steps']} steps).",
        "Other jobs on the machine lower these figures (see the load average above); with two threads, OpenMP",
        "barriers suffer most from the contention (use `--threads 1` on a busy machine).",
        "",
        "| threads | images/s | step times (s) |",
        "| --- | --- | --- |",
    ]
    for row in tr["speed"]:
        steps = ", ".join(f"{t:.2f}" for t in row["step_s"])
        lines.append(f"| {row['threads']} | {row['images_per_s']:.2f} | {steps} |")
    lines += ["", "AP of the shipped model: see the accuracy section below and "
              "`yolobanana/assets/models/MODEL_CARD.md`."]
    return "\n".join(lines)
