"""Training end to end: overfitting, bit-for-bit resume, checkpoints, DDP (gloo), the CLI."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from yolobanana.cli import main
from yolobanana.coco_eval import load_coco_gt
from yolobanana.errors import InputError
from yolobanana.train import Trainer, TrainOptions, load_checkpoint, model_from_checkpoint, save_checkpoint
from yolobanana.train.dataset import DetectionDataset
from yolobanana.train.evaluate import evaluate_dataset

ROOT = Path(__file__).resolve().parents[2]

NO_AUG = {"mosaic": 0.0, "scale": 0.0, "translate": 0.0, "fliplr": 0.0, "hsv_h": 0.0, "hsv_s": 0.0, "hsv_v": 0.0}


@pytest.mark.slow
def test_loss_falls_and_the_model_overfits_four_images(overfit_dataset, tmp_path):
    # 150 epochs: at 100 the AMD EPYC (AVX2) machines stopped one bunch short of memorised (bunch AP50 0.894:
    # by the AP value, one true box ranked below three false ones) where the Intel ones passed; at 150 both reach 1.0.
    opt = TrainOptions(data=str(overfit_dataset), model="yolo-banana-n", imgsz=128, epochs=150, batch=4, workers=0,
                       out=str(tmp_path), optimizer="adamw", lr0=0.003, weight_decay=0.0, warmup_epochs=0,
                       bn_momentum=0.3, val=False, progress=False, plots=False, device="cpu", **NO_AUG)
    result = Trainer(opt).fit()
    losses = [m["loss"] for m in result.metrics]
    assert result.status == "done" and len(losses) == 150
    assert losses[-1] < 0.15 * losses[0]
    ds = DetectionDataset(overfit_dataset, "val", 128)
    ap = evaluate_dataset(result.model, ds, load_coco_gt(overfit_dataset, "val", ds), ("bunch", "stalk"))
    assert ap.per_class["bunch"]["AP50"] > 0.9
    assert ap.per_class["stalk"]["AP50"] > 0.7


def small_options(data, out, **kw):
    base = dict(data=str(data), model="yolo-banana-n", imgsz=96, epochs=2, batch=4, workers=0, out=str(out),
                seed=3, val=False, progress=False, plots=False, warmup_epochs=0.5, device="cpu")
    base.update(kw)
    return TrainOptions(**base)


def test_resume_mid_epoch_equals_an_uninterrupted_run(tiny_dataset, tmp_path):
    full = Trainer(small_options(tiny_dataset, tmp_path / "full")).fit()
    assert full.status == "done" and full.epoch == 2
    # The same run stopped by the time limit right after its first step (mid-epoch), then resumed
    # in a new Trainer with a data-loader worker process (the data order must not depend on it).
    first = Trainer(small_options(tiny_dataset, tmp_path / "cut", time_limit=1e-9)).fit()
    assert first.status == "stopped"
    ckpt = load_checkpoint(tmp_path / "cut" / "last.pt")
    assert (ckpt["epoch"], ckpt["step"]) == (0, 1)
    resumed = Trainer.resume(tmp_path / "cut" / "last.pt", workers=1).fit()
    assert resumed.status == "done"
    a = load_checkpoint(tmp_path / "full" / "last.pt")
    b = load_checkpoint(tmp_path / "cut" / "last.pt")
    for key in ("model", "state_dict"):
        for name, tensor in a[key].items():
            assert torch.equal(tensor, b[key][name]), f"{key}.{name} differs after resume"
    sa, sb = a["optimizer"]["state"], b["optimizer"]["state"]
    assert all(torch.equal(sa[k]["momentum_buffer"], sb[k]["momentum_buffer"]) for k in sa)
    assert [m["loss"] for m in a["metrics"]] == [m["loss"] for m in b["metrics"]]
    with pytest.raises(InputError, match="cannot change epochs 2 -> 5 on --resume: a resumed run keeps its own"):
        Trainer.resume(tmp_path / "cut" / "last.pt", epochs=5)


def test_checkpoint_is_plain_data_atomic_and_validated(tiny_dataset, tmp_path):
    Trainer(small_options(tiny_dataset, tmp_path, epochs=1, val=True, plots=True)).fit()
    ckpt = torch.load(tmp_path / "last.pt", weights_only=True)
    for key in ("config", "state_dict", "optimizer", "epoch", "metrics", "versions"):
        assert key in ckpt
    assert ckpt["config"]["name"] == "yolo-banana-n" and ckpt["epoch"] == 1
    assert "mAP50" in ckpt["metrics"][0] and "AP50_95_stalk" in ckpt["metrics"][0]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["best.pt", "curves.png", "last.pt", "metrics.csv"]
    assert (tmp_path / "metrics.csv").read_text().splitlines()[0].startswith("epoch,imgsz,lr,box,obj,cls,loss")
    model = model_from_checkpoint(tmp_path / "last.pt")
    assert not model.training and model.config.num_classes == 2
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"garbage")
    with pytest.raises(InputError, match=r"bad.pt: not a loadable checkpoint \(not a file written by torch.save\)"):
        load_checkpoint(bad)
    bad.write_bytes((tmp_path / "last.pt").read_bytes()[:100])
    with pytest.raises(InputError, match="not a loadable checkpoint .RuntimeError: .*failed reading zip archive"):
        load_checkpoint(bad)
    torch.save({"config": {}, "path": Path("x")}, bad)  # an object of a class the safe loader refuses
    with pytest.raises(InputError, match="the weights-only loader refuses it: Unsupported global") as refused:
        load_checkpoint(bad)
    assert "weights_only" not in str(refused.value) and len(str(refused.value).splitlines()) == 1
    torch.save({"weights": torch.zeros(1)}, bad)
    with pytest.raises(InputError, match="not a yolobanana checkpoint"):
        load_checkpoint(bad)
    with pytest.raises(ValueError, match="lacks"):
        save_checkpoint({"config": {}}, tmp_path / "x.pt")
    assert not list(tmp_path.glob(".*"))  # no temporary file left


def test_init_starts_a_new_run_from_a_checkpoints_weights(tiny_dataset, tmp_path):
    Trainer(small_options(tiny_dataset, tmp_path / "a", epochs=1, max_steps_per_epoch=2)).fit()
    source = load_checkpoint(tmp_path / "a" / "last.pt")
    tr = Trainer(small_options(tiny_dataset, tmp_path / "b", init=str(tmp_path / "a" / "last.pt")))
    for name, tensor in tr.model.state_dict().items():
        assert torch.equal(tensor, source["state_dict"][name]), name
        assert torch.equal(tr.ema.ema.state_dict()[name], tensor), name
    assert (tr.start_epoch, tr.start_step) == (0, 0)  # a new schedule, not a resume
    with pytest.raises(InputError, match=r"another config, not 'yolo-banana-s' \(differs in width\)"):
        Trainer(small_options(tiny_dataset, tmp_path / "c", model="yolo-banana-s", init=tr.opt.init))


def test_init_of_the_four_scale_variant_from_a_three_scale_checkpoint(tiny_dataset, tmp_path, capsys):
    Trainer(small_options(tiny_dataset, tmp_path / "a", epochs=1, max_steps_per_epoch=1)).fit()
    source = load_checkpoint(tmp_path / "a" / "last.pt")["state_dict"]
    init = str(tmp_path / "a" / "last.pt")
    tr = Trainer(small_options(tiny_dataset, tmp_path / "b", model="yolo-banana-n4", init=init))
    assert "--init from 'yolo-banana-n' into 'yolo-banana-n4'" in capsys.readouterr().err
    got = tr.model.state_dict()
    assert torch.equal(got["head.convs.1.weight"], source["head.convs.0.weight"])
    assert all(torch.equal(got[k], v) for k, v in source.items() if k.startswith("backbone."))
    assert tr.fit().status == "done"


def test_progress_bar_in_a_log_file_is_not_redrawn_every_step(tiny_dataset, tmp_path, capsys):
    Trainer(small_options(tiny_dataset, tmp_path, epochs=1, max_steps_per_epoch=4, progress=True)).fit()
    err = capsys.readouterr().err  # not a terminal: at most one line a minute
    assert "epoch 1/1" in err and err.count("\r") <= 3, err


def test_multiscale_schedule_and_close_mosaic(tiny_dataset, tmp_path):
    tr = Trainer(small_options(tiny_dataset, tmp_path, epochs=3, small_imgsz=64, small_epochs=2, close_mosaic=1,
                               max_steps_per_epoch=1))
    assert [tr.epoch_size(e) for e in range(3)] == [64, 64, 96]
    result = tr.fit()
    assert [m["imgsz"] for m in result.metrics] == [64, 64, 96]
    assert tr.train_set.augment.mosaic == 0.0  # last epoch ran without mosaic


def test_ddp_with_gloo_on_two_cpu_processes(tiny_dataset, tmp_path):
    env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONPATH=str(ROOT))
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2", "--master_port", "29517",
           "-m", "yolobanana", "train", "--data", str(tiny_dataset), "--imgsz", "64", "--epochs", "1",
           "--batch", "4", "--workers", "0", "--no-val", "--no-progress", "--device", "cpu",
           "--out", str(tmp_path / "ddp")]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=env)
    assert res.returncode == 0, res.stderr[-3000:]
    assert "2 processes" in res.stderr and "2 ranks in sync" in res.stderr
    assert "terminate called" not in res.stderr  # the process group is closed before the ranks exit
    ckpt = load_checkpoint(tmp_path / "ddp" / "last.pt")
    assert ckpt["epoch"] == 1 and ckpt["ema_updates"] == 2  # 8 images, 2 ranks x 2 images a step


def test_train_and_eval_commands(tiny_dataset, tmp_path, capsys, monkeypatch):
    out = tmp_path / "run"
    args = ["train", "--data", str(tiny_dataset), "--imgsz", "64", "--epochs", "1", "--batch", "4",
            "--workers", "0", "--no-progress", "--out", str(out), "--threads", "1"]
    assert main(args) == 0
    printed = capsys.readouterr().out
    assert "done: 1/1 epochs" in printed and "val mAP50" in printed
    assert main(args) == 2  # refuses to overwrite a run
    assert "pass --resume" in capsys.readouterr().err
    assert main(["train", "--resume", "--out", str(out), "--no-progress"]) == 0  # already finished: no-op
    capsys.readouterr()
    # the run's own options may be repeated; another value is refused, naming it (it had been ignored)
    assert main([*args, "--resume"]) == 0
    capsys.readouterr()
    assert main([*args, "--resume", "--epochs", "4", "--imgsz", "96"]) == 2
    assert "cannot change epochs 1 -> 4, imgsz 64 -> 96 on --resume" in capsys.readouterr().err
    assert main([*args, "--resume", "--time-limit", "0"]) == 2
    assert "--time-limit must be a positive number of minutes, got 0" in capsys.readouterr().err
    new = ["train", "--data", str(tiny_dataset), "--imgsz", "64", "--batch", "4", "--workers", "0", "--no-progress",
           "--threads", "1"]
    for flags, problem in ((["--mosaic", "2"], "--mosaic is a probability in [0, 1], got 2"),
                           (["--small-imgsz", "32", "--small-epochs", "2", "--epochs", "2"],
                            "--small-epochs 2 would leave none of the 2 epochs at --imgsz 64"),
                           (["--small-epochs", "1", "--epochs", "2"], "--small-epochs needs --small-imgsz")):
        assert main([*new, "--out", str(tmp_path / "bad"), *flags]) == 2
        assert problem in capsys.readouterr().err
    # stopped by the time limit before its first epoch ended: it says so; resumed from another folder
    cut = tmp_path / "cut"
    monkeypatch.chdir(tiny_dataset.parent)
    relative = ["--data", tiny_dataset.name, *new[3:]]  # the data as a path relative to here
    assert main(["train", *relative, "--epochs", "1", "--out", str(cut), "--time-limit", "1e-9"]) == 0
    assert capsys.readouterr().out.startswith("stopped: 0/1 epochs\nweights: ")
    monkeypatch.chdir(tmp_path / "cut")
    assert main(["train", "--resume", "--out", str(cut), "--no-progress", "--workers", "0"]) == 0
    assert capsys.readouterr().out.startswith("done: 1/1 epochs, last loss ")
    ev = tmp_path / "eval"
    assert main(["eval", "--data", str(tiny_dataset), "--weights", str(out / "last.pt"), "--out", str(ev)]) == 0
    printed = capsys.readouterr().out
    assert "Detection (val, 4 images, 64 px, yolo-banana-n)" in printed
    assert "bunch" in printed and "stalk" in printed and "AP50:95" in printed
    assert (ev / "eval.json").exists()
    assert main(["eval", "--data", str(tiny_dataset), "--weights", str(tmp_path / "none.pt")]) == 2
    assert "none.pt: checkpoint not found" in capsys.readouterr().err
    assert main(["train", "--data", str(tmp_path / "nowhere"), "--out", str(tmp_path / "x")]) == 2
    assert main(["train", "--data", str(tiny_dataset), "--imgsz", "100", "--out", str(tmp_path / "y")]) == 2
    assert "multiple of 32" in capsys.readouterr().err


def test_init_with_another_backbone_activation_keeps_the_weights(tiny_dataset, tmp_path, capsys):
    """A latency experiment: Mish-trained weights fine-tuned with LeakyReLU (same tensors, another
    nonlinearity); the run's checkpoint config records the activation, so it rebuilds as trained."""
    from torch import nn

    from yolobanana.train.checkpoint import model_from_checkpoint

    Trainer(small_options(tiny_dataset, tmp_path / "a", epochs=1, max_steps_per_epoch=1)).fit()
    source = load_checkpoint(tmp_path / "a" / "last.pt")["state_dict"]
    tr = Trainer(small_options(tiny_dataset, tmp_path / "b", epochs=1, max_steps_per_epoch=1, activation="leaky",
                               init=str(tmp_path / "a" / "last.pt")))
    err = capsys.readouterr().err
    assert "--init from a 'mish'-backbone 'yolo-banana-n': its weights, trained on with 'leaky'" in err
    assert all(torch.equal(v, source[k]) for k, v in tr.model.state_dict().items())
    assert not any(isinstance(m, nn.Mish) for m in tr.model.backbone.modules())
    tr.fit()
    rebuilt = model_from_checkpoint(load_checkpoint(tmp_path / "b" / "last.pt"))
    assert rebuilt.config.activation == "leaky" and not any(isinstance(m, nn.Mish) for m in rebuilt.modules())
    with pytest.raises(InputError, match="unknown activation 'gelu'; choose one of: mish, leaky, silu, relu"):
        Trainer(small_options(tiny_dataset, tmp_path / "c", activation="gelu"))
