"""Make the demo frames shipped in ``yolobanana/assets/samples/demo`` (what ``yolobanana demo`` runs on).

    python tools/make_demo_frames.py --candidates 40   # needs the synth extra (open3d)

Renders ``--candidates`` synthetic frames with ``yolobanana synth`` (seed 7, train preset), keeps the
first three whose target bunch and stalk are well visible (the bunch wholly in the frame), and writes
them as frame folders: two with raw 848×480 depth (aligned on load) and one already aligned to colour
(``"aligned": true``), each with its ``truth.json``. Colour is stored as JPEG (quality 92) to keep the
package small. Deterministic.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
from pathlib import Path

import cv2

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

OUT = ROOT / "yolobanana" / "assets" / "samples" / "demo"


def _good(frame_dir: Path) -> bool:
    """The target bunch well visible, wholly in the frame with room to spare (so a detector's box does not
    reach the border and make it ``cut_by_frame``), and its stalk at least half visible."""
    from yolobanana.bunch import cut_by_frame

    truth = json.loads((frame_dir / "truth.json").read_text())
    color = json.loads((frame_dir / "calibration.json").read_text())["color_intrinsics"]
    target = [b for b in truth["bunches"] if b.get("target")]
    if not target:
        return False
    b = target[0]
    return (b["visible_fraction"] >= 0.85 and b.get("stalk_box") is not None
            and not cut_by_frame(b["box"], color["width"], color["height"], margin=0.03)
            and b.get("stalk_visible_fraction", 0) >= 0.5 and truth["distance_mm"] <= 2000)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--candidates", type=int, default=16)
    p.add_argument("--seed", type=int, default=7)
    p.add_argument("--out", type=Path, default=OUT)
    args = p.parse_args(argv)

    from yolobanana.cli import main as cli
    from yolobanana.frames import read_frame_folder

    with tempfile.TemporaryDirectory() as tmp:
        src = Path(tmp) / "synth"
        if cli(["synth", "--out", str(src), "--n", str(args.candidates), "--seed", str(args.seed), "--quiet"]):
            return 1
        picked = [f for f in sorted((src / "frames").iterdir()) if _good(f)]
        if len(picked) < 3:
            print(f"only {len(picked)} usable frames among {args.candidates}; raise --candidates", file=sys.stderr)
            return 1
        if args.out.exists():
            shutil.rmtree(args.out)
        for k, frame_dir in enumerate(picked[:3]):
            aligned = k == 2
            dst = args.out / f"{k:02d}_{'aligned' if aligned else 'raw'}_{frame_dir.name}"
            dst.mkdir(parents=True)
            color = cv2.imread(str(frame_dir / "color.png"), cv2.IMREAD_COLOR)
            cv2.imwrite(str(dst / "color.jpg"), color, [cv2.IMWRITE_JPEG_QUALITY, 92])
            shutil.copyfile(frame_dir / "truth.json", dst / "truth.json")
            if aligned:
                frame = read_frame_folder(frame_dir)
                cv2.imwrite(str(dst / "depth.png"), frame.depth)
                calib = json.loads((frame_dir / "calibration.json").read_text())
                calib["aligned"] = True
                (dst / "calibration.json").write_text(json.dumps(calib, indent=1))
            else:
                shutil.copyfile(frame_dir / "depth.png", dst / "depth.png")
                shutil.copyfile(frame_dir / "calibration.json", dst / "calibration.json")
    size = sum(f.stat().st_size for f in args.out.rglob("*") if f.is_file())
    print(f"wrote 3 demo frames to {args.out} ({size / 1e6:.2f} MB)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
