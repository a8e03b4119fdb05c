"""``yolobanana measure`` and ``fit-weight``: outputs, the light import path, and bad input (SPEC §7)."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys

import cv2
import numpy as np
import pytest

from tests.helpers.blocked import run_blocked
from yolobanana.cli import main
from yolobanana.commands.measure import sample_dir
from yolobanana.record import BUNCH_KEYS

SAMPLE = sample_dir()


def test_measure_sample_prints_a_table(capfd):
    assert main(["measure", "--sample"]) == 0
    out, err = capfd.readouterr()
    lines = out.strip().splitlines()
    assert lines[0].endswith("ok (points in mm, depth camera frame)")
    assert "stalk XYZ (mm)" in lines[1] and "weight (kg)" in lines[1]
    assert lines[2].split()[-1] == "ok" and len(lines) == 3
    assert "h+Vp" in err


def test_measure_json_record_layout(capfd):
    assert main(["measure", str(SAMPLE), "--boxes", str(SAMPLE / "boxes.json"), "--json"]) == 0
    out, _ = capfd.readouterr()
    (line,) = out.strip().splitlines()
    rec = json.loads(line)
    assert rec["frame"] == str(SAMPLE) and rec["status"] == "ok"
    (b,) = rec["bunches"]
    assert tuple(b) == BUNCH_KEYS
    for key in ("stalk_xyz_mm", "stalk_axis_xyz_mm"):
        assert len(b[key]) == 3 and all(isinstance(v, float) for v in b[key])
    assert b["weight_kg"] == pytest.approx(-2.301 + 0.0233 * b["h_mm"] + 5.331e-8 * b["Vp_mm3"], abs=2e-3)
    # The word 'sample' is the packaged sample too.
    assert main(["measure", "sample", "--json"]) == 0
    assert json.loads(capfd.readouterr()[0])["bunches"] == rec["bunches"]


def test_measure_keeps_the_given_stalk_box_unless_asked_to_tighten_it(capfd):
    from yolobanana.frames import load_frame
    from yolobanana.stalk_box import tighten_stalk_box

    given = next(b["xyxy"] for b in json.loads((SAMPLE / "boxes.json").read_text()) if b["cls"] == "stalk")
    assert main(["measure", "--sample", "--json"]) == 0
    assert json.loads(capfd.readouterr()[0])["bunches"][0]["stalk_box"] == pytest.approx(given)
    assert main(["measure", "--sample", "--json", "--tighten-stalks"]) == 0
    tight = json.loads(capfd.readouterr()[0])["bunches"][0]["stalk_box"]
    assert tight == pytest.approx(tighten_stalk_box(load_frame(SAMPLE).depth_mm, given), abs=0.01)
    assert tight != pytest.approx(given)


def test_measure_reports_nulls_with_status(tmp_path, capfd):
    folder = tmp_path / "frame"
    shutil.copytree(SAMPLE, folder)
    depth = cv2.imread(str(folder / "depth.png"), cv2.IMREAD_UNCHANGED)
    depth[:, :250] = 0  # no depth on the left of the picture
    cv2.imwrite(str(folder / "depth.png"), depth)
    boxes = [
        {"cls": "bunch", "xyxy": [532.5, 137.5, 834.5, 649.5], "score": 0.9},
        {"cls": "bunch", "xyxy": [10.0, 300.0, 110.0, 400.0], "score": 0.5},
    ]
    path = tmp_path / "boxes.json"
    path.write_text(json.dumps(boxes))
    assert main(["measure", str(folder), "--boxes", str(path), "--json"]) == 0
    rec = json.loads(capfd.readouterr()[0])
    first, second = rec["bunches"]
    assert first["status"] == "no_stalk" and first["stalk_xyz_mm"] is None and first["h_mm"] > 0
    assert second["status"] == "no_depth" and second["h_mm"] is None and second["weight_kg"] is None


def test_measure_with_a_fitted_weight_model(tmp_path, capfd):
    rng = np.random.default_rng(0)
    h, w, p = rng.uniform(500, 1000, 40), rng.uniform(300, 500, 40), rng.uniform(0.5, 0.9, 40)
    weight = 1.0 + 0.02 * h + rng.normal(0, 0.2, 40)
    csv = tmp_path / "weighed.csv"
    csv.write_text(
        "h_mm,w_mm,P,weight_kg\n"
        + "".join(f"{a},{b},{c},{d}\n" for a, b, c, d in zip(h, w, p, weight, strict=True))
    )
    model, plot = tmp_path / "model.json", tmp_path / "fit.png"
    assert (
        main(
            [
                "fit-weight",
                str(csv),
                "--model",
                "h",
                "--out",
                str(model),
                "--plot",
                str(plot),
                "--test-size",
                "0.25",
                "--seed",
                "1",
            ]
        )
        == 0
    )
    out, _ = capfd.readouterr()
    assert "train" in out and "held-out" in out and "R²" in out
    saved = json.loads(model.read_text())
    assert saved["metrics"]["test"]["n"] == 10 and saved["coef"][0] == pytest.approx(0.02, rel=0.1)
    assert plot.read_bytes().startswith(b"\x89PNG")
    assert main(["measure", "--sample", "--json", "--weight-model", str(model)]) == 0
    b = json.loads(capfd.readouterr()[0])["bunches"][0]
    assert b["weight_kg"] == pytest.approx(saved["intercept"] + saved["coef"][0] * b["h_mm"], abs=2e-3)


def test_fit_weight_reads_runs_csv_with_the_scales_kilograms_added_as_a_column(tmp_path, capfd):
    """The calibration a user does: ``run --out FILE.csv``, a column of weighed kilograms added to the rows
    of the bunches they weighed, then ``fit-weight --target`` that column. Rows without a size (a bunch cut
    by the frame) or without a weighing are left out; the fit is the least-squares line through the rest."""
    import csv as csvlib

    runs = tmp_path / "run.csv"
    assert main(["demo", "--out", str(runs), "--no-progress"]) == 0
    capfd.readouterr()
    rows = list(csvlib.DictReader(runs.open()))
    sized = [r for r in rows if r["h_mm"]]
    assert len(sized) >= 3 and len(sized) < len(rows)  # the demo has a bunch cut by the frame: no size
    scale = {id(r): 5.0 + 0.01 * float(r["h_mm"]) + 0.5 * k for k, r in enumerate(sized)}
    with runs.open("w", newline="") as f:
        out = csvlib.DictWriter(f, [*rows[0].keys(), "scale_kg"])
        out.writeheader()
        out.writerows({**r, "scale_kg": scale.get(id(r), "")} for r in rows)
    model = tmp_path / "m.json"
    assert main(["fit-weight", str(runs), "--target", "scale_kg", "--model", "h", "--test-size", "0",
                 "--out", str(model)]) == 0
    assert (tmp_path / "m.png").read_bytes().startswith(b"\x89PNG")  # the scatter plot, by default beside it
    assert main(["fit-weight", str(runs), "--target", "scale_kg", "--model", "h", "--test-size", "0",
                 "--out", str(tmp_path / "m2.json"), "--no-plot"]) == 0
    assert not (tmp_path / "m2.png").exists()
    saved = json.loads(model.read_text())
    h = np.array([float(r["h_mm"]) for r in sized])
    slope, intercept = np.polyfit(h, [scale[id(r)] for r in sized], 1)
    assert saved["metrics"]["train"]["n"] == len(sized)
    assert saved["coef"][0] == pytest.approx(slope, rel=1e-6) and saved["intercept"] == pytest.approx(intercept)
    assert "dropped 1 row(s) with missing values" in capfd.readouterr().err


def test_import_and_measure_work_without_torch_and_open3d():
    code = """
import json, sys, io, contextlib
import yolobanana
from yolobanana.cli import main
buf = io.StringIO()
with contextlib.redirect_stdout(buf):
    rc = main(["measure", "--sample", "--json"])
rec = json.loads(buf.getvalue())
heavy = sorted(m for m in sys.modules if m.split(".")[0] in ("torch", "torchvision", "open3d"))
print(json.dumps({"rc": rc, "status": rec["bunches"][0]["status"], "heavy": heavy}))
"""
    proc = run_blocked(code)
    assert proc.returncode == 0, proc.stderr
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    assert result == {"rc": 0, "status": "ok", "heavy": []}


def test_torch_subpackages_without_torch_name_the_extra_to_install():
    proc = run_blocked("""
import json
found = {}
for name in ("yolobanana.models", "yolobanana.train", "yolobanana.export"):
    try:
        __import__(name)
    except ImportError as exc:
        found[name] = [type(exc).__name__, str(exc)]
print(json.dumps(found))
""")
    assert proc.returncode == 0, proc.stderr
    found = json.loads(proc.stdout.strip().splitlines()[-1])
    assert sorted(found) == ["yolobanana.export", "yolobanana.models", "yolobanana.train"]
    for kind, message in found.values():
        assert kind == "MissingExtraError" and message.startswith("torch is needed for ")
        assert message.endswith("but is not installed: pip install 'yolobanana[train]'")


def test_bag_without_open3d_names_the_extra(tmp_path):
    bag = tmp_path / "rec.bag"
    bag.write_bytes(b"#ROSBAG V2.0\n")
    proc = run_blocked(f"""
import sys
from yolobanana.cli import main
sys.exit(main(["measure", {str(bag)!r}, "--boxes", "b.json"]))
""")
    assert proc.returncode == 3
    assert proc.stderr.strip().count("\n") == 0 and "yolobanana[3d]" in proc.stderr


# ------------------------------------------------------------------------------------- bad input


@pytest.fixture(scope="module")
def bad_inputs(tmp_path_factory):
    """(name, argv, text naming the file, text naming the problem) for malformed inputs."""
    root = tmp_path_factory.mktemp("bad")
    good = root / "good"
    shutil.copytree(SAMPLE, good)
    boxes = str(good / "boxes.json")
    calib = json.loads((good / "calibration.json").read_text())

    def frame(name, edit):
        folder = root / name
        shutil.copytree(good, folder)
        edit(folder)
        return str(folder)

    def calib_with(change):
        def edit(folder):
            c = json.loads(json.dumps(calib))
            change(c)
            (folder / "calibration.json").write_text(json.dumps(c))

        return edit

    def write(name, text):
        path = root / name
        path.write_text(text)
        return str(path)

    depth = cv2.imread(str(good / "depth.png"), cv2.IMREAD_UNCHANGED)
    cases = [
        (
            "truncated colour JPEG",
            [
                frame("tj", lambda f: (f / "color.jpg").write_bytes((f / "color.jpg").read_bytes()[:5000])),
                "--boxes",
                boxes,
            ],
            "color.jpg",
            "truncated JPEG",
        ),
        (
            "truncated depth PNG",
            [
                frame("tp", lambda f: (f / "depth.png").write_bytes((f / "depth.png").read_bytes()[:20000])),
                "--boxes",
                boxes,
            ],
            "depth.png",
            "truncated",
        ),
        (
            "8-bit depth",
            [
                frame("d8", lambda f: cv2.imwrite(str(f / "depth.png"), (depth // 64).astype(np.uint8))),
                "--boxes",
                boxes,
            ],
            "depth.png",
            "8-bit",
        ),
        (
            "depth size mismatch",
            [frame("ds", lambda f: cv2.imwrite(str(f / "depth.png"), depth[:, :640])), "--boxes", boxes],
            "depth.png",
            "640x480 but the calibration says 848x480",
        ),
        (
            "colour size mismatch",
            [
                frame("cs", lambda f: cv2.imwrite(str(f / "color.jpg"), np.zeros((720, 1000, 3), np.uint8))),
                "--boxes",
                boxes,
            ],
            "color.jpg",
            "1000x720",
        ),
        (
            "calibration missing key",
            [frame("ck", calib_with(lambda c: c.pop("depth_to_color"))), "--boxes", boxes],
            "calibration.json",
            "missing key(s) depth_to_color",
        ),
        (
            "calibration NaN",
            [
                frame("cn", calib_with(lambda c: c["color_intrinsics"].update(ppx=float("nan")))),
                "--boxes",
                boxes,
            ],
            "calibration.json",
            "finite",
        ),
        (
            "negative focal length",
            [frame("cf", calib_with(lambda c: c["depth_intrinsics"].update(fx=-425.6))), "--boxes", boxes],
            "calibration.json",
            "focal length fx must be positive",
        ),
        (
            "calibration not JSON",
            [frame("cj", lambda f: (f / "calibration.json").write_text("{depth_scale")), "--boxes", boxes],
            "calibration.json",
            "malformed JSON",
        ),
        ("boxes malformed JSON", [str(good), "--boxes", write("b1.json", "[{")], "b1.json", "malformed JSON"),
        (
            "box outside the image",
            [
                str(good),
                "--boxes",
                write("b2.json", json.dumps([{"cls": "bunch", "xyxy": [1500, 10, 1600, 100]}])),
            ],
            "b2.json",
            "outside the 1280x720 image",
        ),
        (
            "box inverted",
            [
                str(good),
                "--boxes",
                write("b3.json", json.dumps([{"cls": "bunch", "xyxy": [500, 400, 300, 600]}])),
            ],
            "b3.json",
            "empty or inverted",
        ),
        (
            "box unknown class",
            [str(good), "--boxes", write("b4.json", json.dumps([{"cls": "leaf", "xyxy": [1, 1, 9, 9]}]))],
            "b4.json",
            "'cls' must be",
        ),
        (
            "box missing xyxy",
            [str(good), "--boxes", write("b5.json", json.dumps([{"cls": "stalk"}]))],
            "b5.json",
            "missing key 'xyxy'",
        ),
        ("boxes file missing", [str(good), "--boxes", str(root / "nope.json")], "nope.json", "not found"),
        ("empty folder", [str(root / "empty"), "--boxes", boxes], "empty", "folder is empty"),
        (
            "unknown file kind",
            [write("scan.txt", "x"), "--boxes", boxes],
            "scan.txt",
            "unknown input file kind",
        ),
        ("missing path", [str(root / "ghost"), "--boxes", boxes], "ghost", "no such file"),
        (
            "incomplete frame folder",
            [frame("inc", lambda f: (f / "calibration.json").unlink()), "--boxes", boxes],
            "inc",
            "missing calibration.json",
        ),
        (
            "bad weight model",
            [str(good), "--boxes", boxes, "--weight-model", write("wm.json", "{}")],
            "wm.json",
            "not a yolobanana weight model",
        ),
    ]
    (root / "empty").mkdir()
    fit_cases = [
        (
            "CSV without weight_kg",
            [write("a.csv", "h_mm\n800\n"), "--out", str(root / "m.json")],
            "a.csv",
            "no 'weight_kg' column",
        ),
        (
            "CSV with text",
            [write("b.csv", "h_mm,weight_kg\n800,heavy\n"), "--out", str(root / "m.json")],
            "b.csv",
            "not a number",
        ),
        ("CSV missing", [str(root / "no.csv"), "--out", str(root / "m.json")], "no.csv", "not found"),
        (
            "run's own CSV, whose weight_kg is the estimate",
            [write("run.csv", "frame,h_mm,weight_kg,bunch_status\nf,800,15.2,ok\n"), "--out", str(root / "m.json")],
            "run.csv",
            "its weight_kg column is the pipeline's estimate, not a weighed mass",
        ),
        (
            "--target naming no column",
            [write("c.csv", "h_mm,weight_kg\n800,12\n"), "--target", "scale_kg", "--out", str(root / "m.json")],
            "c.csv",
            "no 'scale_kg' column",
        ),
    ]
    return [(n, ["measure", *a], f, p) for n, a, f, p in cases] + [
        (n, ["fit-weight", *a], f, p) for n, a, f, p in fit_cases
    ]


def test_at_least_twelve_malformed_inputs_are_covered(bad_inputs):
    assert len(bad_inputs) >= 12


def test_each_malformed_input_gives_one_line_and_a_nonzero_exit(bad_inputs, capfd):
    for name, argv, where, problem in bad_inputs:
        rc = main(argv)
        out, err = capfd.readouterr()  # file-descriptor level: C libraries' messages would show here
        assert rc == 2, (name, rc, err)
        lines = err.strip().splitlines()
        assert len(lines) == 1, (name, err)
        assert lines[0].startswith(f"yolobanana {argv[0]}: error: "), (name, err)
        assert where in lines[0] and problem in lines[0], (name, lines[0])
        assert "Traceback" not in err and out == "", name


def test_malformed_input_in_a_subprocess_has_no_traceback(bad_inputs):
    name, argv, where, problem = next(c for c in bad_inputs if c[0] == "truncated depth PNG")
    proc = subprocess.run(
        [sys.executable, "-m", "yolobanana", *argv], capture_output=True, text=True, timeout=120
    )
    assert proc.returncode == 2 and proc.stdout == ""
    assert proc.stderr.count("\n") == 1 and where in proc.stderr and problem in proc.stderr
    assert "Traceback" not in proc.stderr


def test_an_output_folder_that_cannot_be_made_is_one_line_not_a_traceback(tmp_path, capsys):
    blocker = tmp_path / "a-file"
    blocker.write_text("x")
    out = blocker / "sub" / "scan.csv"
    assert main(["stem", "--simulate", str(out), "--plants", "2"]) == 1
    err = capsys.readouterr().err
    assert err == f"yolobanana stem: error: {blocker / 'sub'}: Not a directory\n"
    assert blocker.read_text() == "x"
