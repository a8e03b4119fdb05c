"""Look at a dataset: a contact sheet (colour with boxes over colour-mapped depth) and the truth
distributions (distance, occlusion, h, w, weight, fingers) as JSON and PNG."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np

from ..accuracy import occluded_share
from ..atomic import write_bytes
from .writer import _json_bytes, frame_id

TILE = (320, 180)


def depth_colormap(depth: np.ndarray, max_mm: float = 6000.0) -> np.ndarray:
    """uint16 mm -> BGR uint8 (turbo, near = red... far = blue via inversion), no depth = black."""
    d = depth.astype(np.float32)
    x = np.clip(255 * (1 - d / max_mm), 0, 255).astype(np.uint8)
    img = cv2.applyColorMap(x, cv2.COLORMAP_TURBO)
    img[depth == 0] = 0
    return img


def _tile(folder: Path) -> np.ndarray:
    color = cv2.imread(str(folder / "color.png"), cv2.IMREAD_COLOR)
    depth = cv2.imread(str(folder / "depth.png"), cv2.IMREAD_UNCHANGED)
    truth = json.loads((folder / "truth.json").read_text())
    h, w = color.shape[:2]
    c = cv2.resize(color, TILE, interpolation=cv2.INTER_AREA)
    s = TILE[0] / w
    for b in truth["bunches"]:
        for box, ignore, col in (
            (b["box"], b["ignore"], (0, 230, 255)),
            (b["stalk_box"], b["stalk_ignore"], (255, 120, 0)),
        ):
            if box is None:
                continue
            p1 = (int(box[0] * s), int(box[1] * s))
            p2 = (int(box[2] * s) - 1, int(box[3] * s) - 1)
            cv2.rectangle(c, p1, p2, (128, 128, 128) if ignore else col, 1)
        if b["box"] is not None and not b["ignore"]:
            txt = f"{b['weight_kg']:.1f}kg v{b['visible_fraction']:.2f}"
            cv2.putText(
                c,
                txt,
                (int(b["box"][0] * s), max(10, int(b["box"][1] * s) - 3)),
                cv2.FONT_HERSHEY_SIMPLEX,
                0.35,
                (255, 255, 255),
                1,
                cv2.LINE_AA,
            )
    dist = truth.get("distance_mm") or 0
    cv2.putText(
        c,
        f"{folder.name} {truth['light']} {dist / 1000:.2f}m",
        (3, TILE[1] - 5),
        cv2.FONT_HERSHEY_SIMPLEX,
        0.35,
        (255, 255, 255),
        1,
        cv2.LINE_AA,
    )
    d = cv2.resize(depth_colormap(depth), TILE, interpolation=cv2.INTER_NEAREST)
    return np.vstack([c, d])


def contact_sheet(dataset: Path, indices, path: Path, cols: int = 4) -> Path:
    """PNG grid: per frame its colour (truth boxes: bunch yellow, stalk blue, ignored grey) above its
    raw depth (turbo, red near, black = no depth)."""
    tiles = [_tile(Path(dataset) / "frames" / frame_id(i)) for i in indices]
    while len(tiles) % cols:
        tiles.append(np.zeros_like(tiles[0]))
    rows = [np.hstack(tiles[r : r + cols]) for r in range(0, len(tiles), cols)]
    sheet = np.vstack(rows)
    ok, buf = cv2.imencode(path.suffix or ".png", sheet)
    write_bytes(path, buf.tobytes())
    return path


def truth_table(dataset: Path, indices) -> dict:
    """Per-frame target-bunch quantities and all labelled objects' visibility."""
    rows = {
        "distance_m": [],
        "occlusion": [],
        "h_mm": [],
        "w_mm": [],
        "weight_kg": [],
        "fingers": [],
        "stalk_occlusion": [],
        "out_of_frame": [],
        "stalk_out_of_frame": [],
    }
    light = {"front": 0, "back": 0}
    counts = {"bunch_boxes": 0, "stalk_boxes": 0, "bunch_ignored": 0, "stalk_ignored": 0}
    for i in indices:
        t = json.loads((Path(dataset) / "frames" / frame_id(i) / "truth.json").read_text())
        light[t["light"]] = light.get(t["light"], 0) + 1
        for b in t["bunches"]:
            counts["bunch_boxes"] += b["box"] is not None
            counts["stalk_boxes"] += b["stalk_box"] is not None
            counts["bunch_ignored"] += bool(b["ignore"] and b["box"] is not None)
            counts["stalk_ignored"] += bool(b["stalk_ignore"] and b["stalk_box"] is not None)
            if b["target"]:
                rows["distance_m"].append(t["distance_mm"] / 1000.0)
                for pre in ("", "stalk_"):
                    share, _ = occluded_share(b, pre)  # None: not seen at all
                    if share is not None:
                        rows[f"{pre}occlusion"].append(share)
                    if b.get(f"{pre}in_frame_fraction") is not None:  # absent in sets written before the split
                        rows[f"{pre}out_of_frame"].append(1.0 - b[f"{pre}in_frame_fraction"])
                for k in ("h_mm", "w_mm", "weight_kg", "fingers"):
                    rows[k].append(b[k])
    return {"rows": rows, "light": light, "counts": counts}


def summarize(table: dict) -> dict:
    out = {"frames": len(table["rows"]["distance_m"]), "light": table["light"], "objects": table["counts"]}
    for k, v in table["rows"].items():
        a = np.asarray(v, dtype=float)
        out[k] = (
            {
                "min": round(float(a.min()), 3),
                "p10": round(float(np.percentile(a, 10)), 3),
                "median": round(float(np.median(a)), 3),
                "p90": round(float(np.percentile(a, 90)), 3),
                "max": round(float(a.max()), 3),
                "mean": round(float(a.mean()), 3),
            }
            if len(a)
            else None
        )
    return out


def distributions(dataset: Path, indices, json_path: Path, png_path: Path) -> dict:
    """Write the truth summary JSON and a PNG of histograms (target bunch per frame)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    table = truth_table(dataset, indices)
    summary = summarize(table)
    write_bytes(json_path, _json_bytes(summary))
    keys = ("distance_m", "occlusion", "h_mm", "w_mm", "weight_kg", "fingers")
    fig, axes = plt.subplots(2, 3, figsize=(11, 6))
    for ax, k in zip(axes.ravel(), keys, strict=True):
        ax.hist(table["rows"][k], bins=20, color="#5a8f29", edgecolor="white")
        ax.set_title(k.replace("_", " "))
    fig.suptitle(
        f"target-bunch truth over {summary['frames']} frames "
        f"(front {table['light'].get('front', 0)}, back {table['light'].get('back', 0)})"
    )
    fig.tight_layout()
    fig.savefig(png_path, dpi=80)
    plt.close(fig)
    return summary
