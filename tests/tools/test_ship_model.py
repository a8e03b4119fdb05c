"""tools/ship_model.py: the model card is assembled from the run's files, the eval report and git."""

from __future__ import annotations

from tests.helpers.scripts import load_script


def _tool():
    return load_script("tools/ship_model.py")


def _one_epoch_run(tmp_path, **opt):
    """A run folder with one epoch of metrics and a checkpoint dict with ``opt`` over a 6-epoch default."""
    run = tmp_path / "run"
    run.mkdir()
    (run / "metrics.csv").write_text("epoch,imgsz,loss,train_s,val_s,mAP50,mAP50_95\n1,416,0.08,300,20,0.6,0.3\n")
    opt = {"data": "d", "model": "yolo-banana-n", "imgsz": 416, "epochs": 6, "batch": 16, "close_mosaic": 2,
           "seed": 1, **opt}
    ckpt = {"train_options": opt, "config": {"name": "yolo-banana-n", "strides": [8, 16, 32],
                                             "names": ["bunch", "stalk"]}}
    return run, opt, ckpt


PARENT_CARD = """# Model card
## Data (synthetic only)
- Training: `synth --n 777`.
- Benchmark: `synth --preset benchmark`.
- No real orchard image was used.

## Training
- Command: `yolobanana train --epochs 32`.
  - nested: kept, one level deeper.

## Detection on the benchmark set
- not a training line
"""


def test_card_of_a_fine_tuned_run_names_both_stages(tmp_path):
    from types import SimpleNamespace

    tool = _tool()
    run = tmp_path / "run"
    run.mkdir()
    (run / "metrics.csv").write_text("epoch,imgsz,loss,train_s,val_s,mAP50,mAP50_95\n1,416,0.08,300,20,0.6,0.3\n"
                                     "2,416,0.07,310,20,0.62,0.31\n")
    (tmp_path / "train").mkdir()
    (tmp_path / "train" / "dataset.json").write_text('{"n": 2000, "seed": 0, "imgsz": 416, "preset": "train", '
                                                    '"splits": {"train": [1, 2], "val": [3]}}')
    opt = {"data": "d", "model": "yolo-banana-n", "imgsz": 416, "epochs": 10, "batch": 16, "small_imgsz": None,
           "small_epochs": 0, "close_mosaic": 2, "seed": 0, "init": "runs/n/best.pt", "lr0": 0.005,
           "warmup_epochs": 0.5}
    ckpt = {"train_options": opt, "config": {"name": "yolo-banana-n", "strides": [8, 16, 32],
                                             "names": ["bunch", "stalk"]}}
    report = {"split": "test", "detection": {"images": 3, "imgsz": 416, "mAP50": 0.5, "mAP50_95": 0.25,
                                             "per_class": {"bunch": {"AP50": 0.9, "AP50_95": 0.5}}}}
    text = tool.card(run, report, tmp_path / "train", tmp_path / "bench", ckpt,
                     SimpleNamespace(params=1.6e6, gflops=1.9), "abc1234", parent=tool.parent_name("e183ae8"),
                     parent_card=PARENT_CARD, bench_commit="71e5e1f")
    assert "(seed fixed in code: ?; generator at commit `71e5e1f`)" in text.split("- Benchmark:")[1].split("\n")[0]
    same = tool.card(run, report, tmp_path / "train", tmp_path / "bench", ckpt,
                     SimpleNamespace(params=1.6e6, gflops=1.9), "71e5e1f", bench_commit="71e5e1f")
    assert "generator at commit" not in same  # the card's commit is the generator's: nothing to point out
    assert "Stage 1, the model shipped at commit `e183ae8`" in text
    stage1 = text.split("Stage 1")[1].split("\n- Stage 2")[0]
    assert stage1.splitlines()[1:] == ["  - Training: `synth --n 777`.", "  - Command: `yolobanana train --epochs 32`.",
                                       "    - nested: kept, one level deeper."]
    assert "--init runs/n/best.pt --lr0 0.005 --warmup-epochs 0.5" in text and "--small-imgsz" not in text.split(
        "Stage 2")[1]
    assert "\n  - Epochs completed: 2 of 10; training + validation wall time 0.18 h" in text
    assert "load average" not in text.split("Stage 2")[1]  # the load when the card is written says nothing
    assert "| bunch | 90.0 % | 50.0 % | - |" in text and "--n 2000 --seed 0" in text
    assert "letterboxed to 416×256, not padded to 416×416" in text and "run at" not in text
    assert text.rstrip().endswith("--weights " + str(run / "best.pt") + "`.")
    assert "CSPDarknet53 backbone (Mish)" in text and "--activation" not in text
    ckpt["config"]["activation"], opt["activation"] = "leaky", "leaky"  # a latency experiment's run
    leaky = tool.card(run, report, tmp_path / "train", tmp_path / "bench", ckpt,
                      SimpleNamespace(params=1.6e6, gflops=1.9), "71e5e1f", bench_commit="71e5e1f")
    assert "CSPDarknet53 backbone (LeakyReLU)" in leaky and "--warmup-epochs 0.5 --activation leaky`." in leaky


def test_card_of_a_model_run_above_its_training_size_says_so(tmp_path):
    from types import SimpleNamespace

    tool = _tool()
    run, opt, ckpt = _one_epoch_run(tmp_path)
    report = {"split": "test", "detection": {"images": 3, "imgsz": 480}}
    assert tool.run_size(report, opt) == 480 and tool.run_size({"detection": {}}, opt) == 416
    text = tool.card(run, report, tmp_path / "train", tmp_path / "bench", ckpt,
                     SimpleNamespace(params=1.6e6, gflops=1.9), "abc1234")
    assert "letterboxed to 480×288, not padded to 480×480" in text  # 720 · 480/1280 = 270, up to a multiple of 32
    assert "- Trained at 416 px, run at 480 px: the ONNX model's `imgsz` metadata is 480" in text
    assert "test, 3 images, 480 px)" in text
    assert text.rstrip().endswith("--weights " + str(run / "best.pt") + " --imgsz 480`.")


def test_card_of_a_third_stage_counts_the_parent_stages(tmp_path):
    from types import SimpleNamespace

    tool = _tool()
    run, opt, ckpt = _one_epoch_run(tmp_path, init="runs/n2/best.pt", lr0=0.003, warmup_epochs=0.3)
    args = (run, {"split": "test", "detection": {}}, tmp_path / "train", tmp_path / "bench", ckpt,
            SimpleNamespace(params=1.6e6, gflops=1.9), "abc1234")
    two = tool.card(*args, parent=tool.parent_name("e183ae8"), parent_card=PARENT_CARD)
    three = tool.card(*args, parent=tool.parent_name("0f8eecd"), parent_card=two)
    assert "- Stages 1–2, the model shipped at commit `0f8eecd` (its card):" in three
    assert "\n  - Stage 1, the model shipped at commit `e183ae8`" in three
    assert "\n  - Stage 2: started from stage 1's weights" in three
    assert three.count(", this run:") == 1 and "\n- Stage 3, this run: started from stage 2's weights" in three
    four = tool.card(*args, parent=tool.parent_name("0cbe9db"), parent_card=three)
    assert "- Stages 1–3, the model shipped at commit `0cbe9db` (its card):" in four
    assert "\n  - Stages 1–2, the model shipped at commit `0f8eecd` (its card):" in four
    assert "\n  - Stage 3: started from stage 2's weights" in four
    assert four.count(", this run:") == 1 and "\n- Stage 4, this run: started from stage 3's weights" in four
    cand = tool.parent_name("c426dab", "candidates/yolo-banana-n-stage4/MODEL_CARD.md")
    five = tool.card(*args, parent=cand, parent_card=four)
    want = "- Stages 1–4, the candidate model of `candidates/yolo-banana-n-stage4` at commit `c426dab` (its card):"
    assert want in five
    assert "\n- Stage 5, this run: started from stage 4's weights" in five


def test_refresh_rewrites_only_the_figures_of_a_card():
    tool = _tool()
    old = (PARENT_CARD.replace("- not a training line\n", "| stalk | 12.0 % | 3.0 % | - |\n\n"
                               "These figures were measured at shipping, before ...\n\n## Limits\n- old\n"))
    report = {"split": "test", "detection": {"images": 3, "imgsz": 416, "mAP50": 0.5, "mAP50_95": 0.25,
                                             "per_class": {"stalk": {"AP50": 0.571, "AP50_95": 0.178}}}}
    text = tool.refreshed_card(old, report, "yolobanana eval --data B --weights W", "abc1234")
    head = old[: old.index("## Detection on the benchmark set")]
    assert text.startswith(head)  # model, data and training kept verbatim
    rest = text[len(head):]
    assert rest.startswith("## Detection on the benchmark set (test, 3 images, 416 px)")
    assert "| stalk | 57.1 % | 17.8 % | - |" in rest and "12.0 %" not in rest and "at shipping" not in rest
    assert "with the code at commit `abc1234` (`tools/ship_model.py --refresh`)" in rest
    assert rest.count("## Limits") == 1 and rest.rstrip().endswith("`yolobanana eval --data B --weights W`.")
    assert "the pipeline measures" not in rest
    report["detection_pipeline"] = {"images": 3, "imgsz": 416, "mAP50": 0.6, "mAP50_95": 0.3,
                                    "per_class": {"stalk": {"AP50": 0.617, "AP50_95": 0.233}}}
    rest = tool.refreshed_card(old, report, "cmd", "abc1234")[len(head):]
    piped = rest.index("Detection with the boxes the pipeline measures (3 frames at full resolution, 416 px)")
    assert rest.index("| stalk | 57.1 % |") < piped < rest.index("| stalk | 61.7 % | 23.3 % | - |")
    import pytest

    with pytest.raises(ValueError, match="no '## Detection on the benchmark set' section"):
        tool.refreshed_card("# a card\n", report, "cmd", "abc1234")
