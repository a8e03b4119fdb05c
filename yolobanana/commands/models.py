"""``yolobanana models``: the detector family with parameters and GFLOPs at 416 × 416."""

from __future__ import annotations

import json

from ..errors import require

HELP = "list the detector family (YOLO-Banana n/s/m/l/n4/l4, YOLOv4 baseline) with params and GFLOPs"


def add_arguments(parser) -> None:
    parser.add_argument("--imgsz", type=int, default=416, help="square input side for GFLOPs (default 416)")
    parser.add_argument("--json", action="store_true", help="print one JSON object per model")


def rows(imgsz: int = 416) -> list[dict]:
    """One dict per registered model: name, params (M), GFLOPs, SPP, neck, strides, ratio to YOLOv4 of its size."""
    require("torch", "train", "the detector models")
    from ..models import MODELS, config_for, summarize

    out = {}
    for name in MODELS:
        s = summarize(config_for(name), imgsz)
        out[name] = {"name": name, "params_M": round(s.params_m, 3), "gflops": round(s.gflops, 2), "spp": s.spp,
                     "neck": s.neck, "strides": list(s.strides), "params": s.params}
    for name, row in out.items():
        base = "yolov4-" + name.rsplit("-", 1)[1].rstrip("4")
        row["params_vs_yolov4"] = round(row["params"] / out[base]["params"], 3)
    return list(out.values())


def table(data: list[dict], imgsz: int) -> str:
    lines = [f"{'model':<16} {'params (M)':>10} {f'GFLOPs@{imgsz}':>11} {'SPP':>4} {'neck':>5} {'strides':>12} "
             f"{'vs YOLOv4':>9}"]
    for r in data:
        strides = "/".join(str(s) for s in r["strides"])
        lines.append(f"{r['name']:<16} {r['params_M']:>10.2f} {r['gflops']:>11.2f} {'yes' if r['spp'] else 'no':>4} "
                     f"{r['neck']:>5} {strides:>12} {r['params_vs_yolov4']:>8.2f}x")
    return "\n".join(lines)


def run(args) -> int:
    from ..errors import InputError

    if args.imgsz < 32 or args.imgsz % 32:
        raise InputError(f"--imgsz must be a positive multiple of 32, got {args.imgsz}")
    data = rows(args.imgsz)
    if args.json:
        for r in data:
            print(json.dumps(r))
    else:
        print(table(data, args.imgsz))
    return 0
