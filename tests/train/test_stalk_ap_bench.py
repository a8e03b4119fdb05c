"""bench/stalk_ap.py: AP of a subset of the truth boxes, and the size error of the best match."""

from __future__ import annotations

import numpy as np
import pytest

from tests.helpers.scripts import load_script

pytest.importorskip("pycocotools")

NAMES = ("bunch", "stalk")


def _gt():
    # Two stalks in one 100x100 image: A (thin, half visible), B (wide, fully visible).
    return {"images": [{"id": 1, "width": 100, "height": 100}],
            "categories": [{"id": 1, "name": "bunch"}, {"id": 2, "name": "stalk"}],
            "annotations": [
                {"id": 1, "image_id": 1, "category_id": 2, "bbox": [10, 10, 4, 30], "visible_fraction": 0.4},
                {"id": 2, "image_id": 1, "category_id": 2, "bbox": [60, 10, 20, 30], "visible_fraction": 0.9},
            ]}


def test_subset_ap_counts_only_the_kept_truth_and_ignores_detections_on_the_rest():
    tool = load_script("bench/stalk_ap.py")
    dets = [{"image_id": 1, "category_id": 2, "bbox": [10, 10, 4, 30], "score": 0.9}]  # A exactly
    assert tool.subset_ap(_gt(), dets, NAMES, 2, lambda a: True)["AP50"] == pytest.approx(51 / 101)  # recall 1/2
    assert tool.subset_ap(_gt(), dets, NAMES, 2, lambda a: a["id"] == 1)["AP50"] == pytest.approx(1.0)
    # Only B counts: the detection on A falls on a crowd region, so it is no false positive, and B is missed.
    assert tool.subset_ap(_gt(), dets, NAMES, 2, lambda a: a["id"] == 2)["AP50"] == pytest.approx(0.0)


def test_size_errors_pair_each_truth_with_its_best_detection():
    tool = load_script("bench/stalk_ap.py")
    dets = [{"image_id": 1, "category_id": 2, "bbox": [9, 10, 6, 30], "score": 0.8},  # A, 1.5x too wide
            {"image_id": 1, "category_id": 2, "bbox": [60, 10, 20, 30], "score": 0.05},  # below the score floor
            {"image_id": 1, "category_id": 1, "bbox": [60, 10, 20, 30], "score": 0.9}]  # another class
    rows = tool.size_errors(_gt(), dets, 2)
    np.testing.assert_allclose(rows[0], [4 / 6, 4, 30, 6, 30])
    assert rows[1][0] == 0.0  # nothing usable on B (IoU with A's detection is 0)
    res = tool.analyse(_gt(), dets, NAMES, imgsz=100)
    assert res["n"] == 2 and [r["n"] for r in res["visible"]] == [1, 0, 1]
    thin = res["bias"][0]
    assert thin["pairs"] == 1 and thin["dw"] == pytest.approx(0.5) and thin["dh"] == pytest.approx(0.0)
    text = tool.markdown({100: res, 200: res}, "cmd", "machine")
    assert "| visible fraction 0.2–0.5 | 1 |" in text and "+50 %" in text
    assert text.startswith("## Stalk AP") and text.count("## ") == 3  # one section, a block per side
    assert text.index("### Input side 100 px") < text.index("### Input side 200 px")
    piped = tool.markdown({100: res, 200: res}, "cmd", "machine", piped={100: res})
    own, tight = piped.index("### Input side 100 px\n"), piped.index("### Input side 100 px, the pipeline's boxes")
    assert own < tight < piped.index("### Input side 200 px") and piped.count("## ") == 4



def test_size_errors_that_round_to_zero_read_plus_zero():
    tool = load_script("bench/stalk_ap.py")
    res = {"n": 1, "all": {"AP50": 1.0, "AP30": 1.0}, "visible": [], "width": [],
           "bias": [{"band": (0.0, 7.8), "pairs": 3, "iou": 0.7, "dw": -0.004, "dh": -0.012}]}
    assert "| 0.0–7.8 px | 3 | 0.70 | +0 % | -1 % |" in "\n".join(tool.side_block(res, 416))
