"""Model family benchmark: parameters and GFLOPs at 416, and CPU training throughput.

    python bench/models.py [--steps 6] [--batch 8] [--imgsz 416] [--threads 1 2] [--no-write]

Training throughput = images per second of a full training step (forward, CIoU/BCE loss, backward,
gradient clipping, SGD step, EMA update) of ``yolo-banana-n`` on random images with 4 boxes each,
median over ``--steps`` timed steps after one warm-up step. Rewrites the ``models`` section of
bench/RESULTS.md.
"""

from __future__ import annotations

import argparse
import datetime
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import torch  # noqa: E402

from bench.results_md import command_line, write_section  # noqa: E402
from yolobanana.benchmarks.common import machine  # noqa: E402
from yolobanana.commands.models import rows, table  # noqa: E402
from yolobanana.models import build  # noqa: E402
from yolobanana.train.ema import ModelEMA  # noqa: E402
from yolobanana.train.loss import YoloLoss  # noqa: E402
from yolobanana.train.trainer import param_groups  # noqa: E402


def train_throughput(name: str, imgsz: int, batch: int, steps: int, threads: int) -> tuple[float, list[float]]:
    torch.set_num_threads(threads)
    torch.manual_seed(0)
    model = build(name).train()
    crit = YoloLoss(model.config, imgsz=imgsz)
    opt = torch.optim.SGD(param_groups(model, 5e-4), lr=0.01, momentum=0.937, nesterov=True)
    ema = ModelEMA(model)
    g = torch.Generator().manual_seed(0)
    x = torch.rand(batch, 3, imgsz, imgsz, generator=g)
    t = torch.rand(batch * 4, 6, generator=g) * torch.tensor([0, 2, 0.8, 0.8, 0.3, 0.3]) + torch.tensor(
        [0, 0, 0.1, 0.1, 0.02, 0.02])
    t[:, 0] = torch.arange(batch).repeat_interleave(4).float()
    t[:, 1] = t[:, 1].floor()
    times = []
    for k in range(steps + 1):
        t0 = time.perf_counter()
        loss, _ = crit(model(x), t)
        opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 10.0)
        opt.step()
        ema.update(model)
        if k:
            times.append(time.perf_counter() - t0)
    return batch / statistics.median(times), times


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=6)
    ap.add_argument("--batch", type=int, default=8)
    ap.add_argument("--imgsz", type=int, default=416)
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--no-write", action="store_true")
    args = ap.parse_args()
    where = machine()  # before the timed steps: the load average says what else was running
    data = rows(416)
    print(table(data, 416))
    speed = []
    for th in args.threads:
        ips, times = train_throughput("yolo-banana-n", args.imgsz, args.batch, args.steps, th)
        speed.append((th, ips, times))
        print(f"yolo-banana-n train {args.imgsz}px batch {args.batch}, {th} thread(s): {ips:.2f} images/s "
              f"(step times {', '.join(f'{s:.2f}' for s in times)} s)")
    if args.no_write:
        return 0
    date = datetime.date.today().isoformat()
    lines = [
        "## Model family: parameters, GFLOPs, training throughput, AP",
        "",
        f"`{command_line('models.py')}` on the {where}, {date} (torch {torch.__version__}). GFLOPs = 2 × multiply-adds",
        "of one 416 × 416 image (torch.utils.flop_counter); 'vs YOLOv4' = parameters / YOLOv4 baseline of the same",
        "size. The l-size YOLOv4 baseline is the real YOLOv4 (≈ 64 M parameters); YOLO-Banana-l keeps CSPDarknet53",
        "whole, drops SPP and cuts the neck stacks to three convolutions: 0.59 × the parameters (the paper's",
        "weight file: 137 / 244 MB = 0.56 ×).",
        "",
        "```",
        table(data, 416),
        "```",
        "",
        f"Training throughput of `yolo-banana-n` at {args.imgsz} × {args.imgsz}, batch {args.batch}",
        f"(forward + loss + backward + SGD + EMA, random images, median of {args.steps} steps).",
        "Other jobs on the machine lower these figures (see the load average above); with two threads, OpenMP",
        "barriers suffer most from the contention (use `--threads 1` on a busy machine).",
        "",
        "| threads | images/s | step times (s) |",
        "| --- | --- | --- |",
    ]
    for th, ips, times in speed:
        lines.append(f"| {th} | {ips:.2f} | {', '.join(f'{s:.2f}' for s in times)} |")
    lines += ["", "AP of the shipped model: see the accuracy section below and "
              "`yolobanana/assets/models/MODEL_CARD.md`."]
    write_section("models", "\n".join(lines))
    print("wrote the models section of bench/RESULTS.md")
    return 0


if __name__ == "__main__":
    sys.exit(main())
