"""``yolobanana demo``: the shipped model on the shipped sample frames (raw and aligned).

The sample frames are synthetic (``yolobanana synth``), so each carries its truth (``truth.json``).
Under each frame's table the demo prints what the truth says for the bunches it found: how far the
stalk's axis point lies from the true one and from the true stalk's axis (the centreline: a point moved
along the stalk is still on it), and the true height, width and weight.
"""

from __future__ import annotations

import argparse
import json
import math
from importlib import resources
from pathlib import Path

HELP = "run the shipped detector and weight model on the sample frames inside the package"

MATCH_IOU = 0.5  # a found bunch is compared with the true bunch its box overlaps this much (eval's rule)


def demo_dir() -> Path:
    """The packaged demo frames (``yolobanana/assets/samples/demo``)."""
    return Path(str(resources.files("yolobanana") / "assets" / "samples" / "demo"))


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from .run import add_pipeline_arguments

    add_pipeline_arguments(parser)


def truth_lines(record: dict) -> list[str]:
    """Lines comparing a demo frame's record with its ``truth.json`` (none when the frame has no truth)."""
    from ..accuracy import distance_to_polyline, match_bunches

    path = Path(record["frame"]) / "truth.json"
    if record.get("status") == "error" or not path.is_file():
        return []
    truth = [t for t in json.loads(path.read_text()).get("bunches", []) if not t.get("ignore", False)]
    index = {id(b): i for i, b in enumerate(record["bunches"])}
    lines = []
    for rec, t, _ in sorted(match_bunches(record["bunches"], truth, MATCH_IOU), key=lambda m: index[id(m[0])]):
        parts = []
        if rec.get("stalk_axis_xyz_mm") is not None and t.get("stalk_axis_xyz_mm") is not None:
            off = math.dist(rec["stalk_axis_xyz_mm"], t["stalk_axis_xyz_mm"])
            text = f"stalk axis point {off:.0f} mm from the true one"
            if t.get("stalk_centreline_xyz_mm"):  # a point moved along the stalk is still on it
                axis = distance_to_polyline(rec["stalk_axis_xyz_mm"], t["stalk_centreline_xyz_mm"])
                text += f", {axis:.0f} mm off the stalk's axis"
            parts.append(text)
        parts.append(f"true h {t['h_mm']:.0f} mm, w {t['w_mm']:.0f} mm, weight {t['weight_kg']:.2f} kg")
        lines.append(f"   truth, bunch {index[id(rec)]}: " + "; ".join(parts))
    return lines


def run(args: argparse.Namespace) -> int:
    from ..errors import InputError
    from .run import process

    folder = demo_dir()
    if not folder.is_dir():
        raise InputError("the demo frames are missing from this installation", folder)
    code = process([str(folder)], args, notes=truth_lines)
    if not args.json and args.weight_model is None:
        print("(The weights come from the paper's h+Vp coefficients, fitted to bunches of a real orchard and "
              "camera, not to these synthetic ones; 'yolobanana fit-weight' fits a model to bunches you weighed.)")
    return code
