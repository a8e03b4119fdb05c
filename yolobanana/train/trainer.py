"""The training loop: data, loss, optimiser, EMA, schedule, validation, checkpoints, DDP.

One :class:`TrainOptions` describes a run. Outputs in ``out``: ``last.pt`` (after every epoch and
on a graceful stop), ``best.pt`` (best validation fitness), ``metrics.csv`` (one row per epoch) and
``curves.png``. Determinism: batches depend only on (seed, epoch, index) and the schedule only on
the global step, so ``resume`` from ``last.pt`` — also from the middle of an epoch after a
``time_limit`` stop — continues exactly as an uninterrupted run (same machine, same thread count).

DDP: under ``torchrun`` (``WORLD_SIZE > 1``) each process trains on every ``world``-th sample with
``batch // world`` images per step; backend ``nccl`` on CUDA, ``gloo`` on the CPU; rank 0 validates
and writes the files.
"""

from __future__ import annotations

import dataclasses
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn

from ..atomic import write_rows_csv
from ..coco_eval import APResult, load_coco_gt
from ..errors import InputError
from ..models.config import ACTIVATIONS
from ..models.yolo import MODELS, YoloDetector, config_for
from .augment import AugmentConfig
from .checkpoint import load_checkpoint, save_checkpoint, versions
from .dataset import DetectionDataset, EpochBatches, collate_train, steps_per_epoch
from .ema import ModelEMA, unwrap
from .evaluate import evaluate_dataset
from .loss import YoloLoss
from .schedule import lr_factor, warmup_momentum, warmup_steps_for
from .warm_start import conflicting_fields, transfer


@dataclass
class TrainOptions:
    """One training run. Sizes in pixels; ``time_limit`` in minutes (``None`` = no limit)."""

    data: str
    model: str = "yolo-banana-n"
    imgsz: int = 416
    epochs: int = 50
    batch: int = 16
    workers: int = 2
    out: str = "runs/train"
    seed: int = 0
    optimizer: str = "sgd"  # "sgd" (Nesterov) or "adamw"
    lr0: float | None = None  # default 0.01 (sgd) / 0.001 (adamw)
    lrf: float = 0.01
    momentum: float = 0.937
    weight_decay: float = 5e-4
    warmup_epochs: float = 3.0
    grad_clip: float = 10.0
    bn_momentum: float | None = None  # BatchNorm running-stat momentum (None: the model's 0.03; short runs want more)
    ema_decay: float = 0.9999
    ema_tau: float = 2000.0  # EMA ramp (in steps): decay = ema_decay * (1 - exp(-updates / ema_tau))
    small_imgsz: int | None = None  # multi-scale schedule: this size for the first small_epochs
    small_epochs: int = 0
    close_mosaic: int = 0  # last epochs without mosaic
    mosaic: float = 1.0
    scale: float = 0.5
    translate: float = 0.1
    fliplr: float = 0.5
    flipud: float = 0.0
    hsv_h: float = 0.015
    hsv_s: float = 0.7
    hsv_v: float = 0.4
    val: bool = True
    val_batch: int = 8
    time_limit: float | None = None
    max_steps_per_epoch: int | None = None  # cap (quick experiments and tests)
    device: str = "auto"
    progress: bool = True
    plots: bool = True  # redraw curves.png after every epoch
    threads: int | None = None  # torch intra-op threads (None: torch's default)
    init: str | None = None  # start from this checkpoint's EMA weights (same model); fresh optimiser and schedule
    activation: str | None = None  # backbone activation instead of the model's (CSPDarknet53: mish; see models.config)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> TrainOptions:
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"unknown training options: {', '.join(unknown)}")
        return cls(**d)

    def validate(self) -> None:
        if self.model not in MODELS:
            raise InputError(f"unknown model {self.model!r}; choose one of: {', '.join(MODELS)}")
        if self.activation is not None and self.activation not in ACTIVATIONS:
            raise InputError(f"unknown activation {self.activation!r}; choose one of: {', '.join(ACTIVATIONS)}")
        for name in ("imgsz", "small_imgsz"):
            v = getattr(self, name)
            if v is not None and (v < 32 or v % 32):
                raise InputError(f"--{name.replace('_', '-')} must be a positive multiple of 32, got {v}")
        if self.epochs < 1 or self.batch < 1:
            raise InputError(f"--epochs and --batch must be >= 1, got {self.epochs} and {self.batch}")
        if self.optimizer not in ("sgd", "adamw"):
            raise InputError(f"--optimizer must be sgd or adamw, got {self.optimizer!r}")
        if not 0.0 <= self.mosaic <= 1.0:
            raise InputError(f"--mosaic is a probability in [0, 1], got {self.mosaic:g}")
        if self.workers < 0 or self.warmup_epochs < 0 or self.close_mosaic < 0 or self.small_epochs < 0:
            raise InputError("--workers, --warmup-epochs, --close-mosaic and --small-epochs must be 0 or more, got "
                             f"{self.workers}, {self.warmup_epochs:g}, {self.close_mosaic} and {self.small_epochs}")
        if self.small_epochs and self.small_imgsz is None:
            raise InputError("--small-epochs needs --small-imgsz (the side of those first epochs)")
        if self.small_epochs >= self.epochs:
            raise InputError(f"--small-epochs {self.small_epochs} would leave none of the {self.epochs} epochs at "
                             f"--imgsz {self.imgsz}, the side the checkpoint records and export uses")


@dataclass
class TrainResult:
    status: str  # "done" or "stopped" (time limit / interrupt)
    epoch: int  # epochs completed
    metrics: list
    last: Path | None
    best: Path | None
    model: nn.Module = None


def _log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def _dist_env() -> tuple[int, int, int]:
    world = int(os.environ.get("WORLD_SIZE", "1"))
    return int(os.environ.get("RANK", "0")), world, int(os.environ.get("LOCAL_RANK", "0"))


def _device(opt: TrainOptions, local_rank: int) -> torch.device:
    if opt.device == "auto":
        return torch.device(f"cuda:{local_rank}") if torch.cuda.is_available() else torch.device("cpu")
    return torch.device(opt.device)


def param_groups(model: nn.Module, weight_decay: float) -> list[dict]:
    """Weight decay on convolution weights only (not on BatchNorm weights or biases)."""
    decay, no_decay = [], []
    for module in model.modules():
        for name, p in module.named_parameters(recurse=False):
            (decay if name == "weight" and isinstance(module, nn.Conv2d) else no_decay).append(p)
    return [{"params": decay, "weight_decay": weight_decay}, {"params": no_decay, "weight_decay": 0.0}]


class Trainer:
    """Run :class:`TrainOptions`: ``Trainer(opt).fit()``, or ``Trainer.resume(path).fit()``."""

    def __init__(self, opt: TrainOptions, checkpoint: dict | None = None):
        opt.validate()
        self.opt = opt
        self.rank, self.world, local_rank = _dist_env()
        self.device = _device(opt, local_rank)
        self.distributed = self.world > 1
        self._owns_group = False
        if self.distributed and not torch.distributed.is_initialized():
            backend = "nccl" if self.device.type == "cuda" else "gloo"
            if self.device.type == "cuda":
                torch.cuda.set_device(self.device)
            torch.distributed.init_process_group(backend=backend)
            self._owns_group = True
        self.main = self.rank == 0
        self.out = Path(opt.out)
        if self.opt.batch % self.world:
            raise InputError(f"--batch {opt.batch} is not divisible by the {self.world} processes")

        if opt.threads:
            torch.set_num_threads(opt.threads)
        torch.manual_seed(opt.seed)
        self.config = config_for(opt.model)
        if opt.activation is not None:
            self.config = dataclasses.replace(self.config, activation=opt.activation)
        self.model = YoloDetector(self.config).to(self.device)
        if opt.init and checkpoint is None:
            self._init_weights(opt.init)
        if opt.bn_momentum is not None:
            for mod in self.model.modules():
                if isinstance(mod, nn.BatchNorm2d):
                    mod.momentum = opt.bn_momentum
        self.ema = ModelEMA(self.model, decay=opt.ema_decay, tau=opt.ema_tau)
        lr0 = opt.lr0 if opt.lr0 is not None else (0.01 if opt.optimizer == "sgd" else 0.001)
        self.lr0 = lr0
        groups = param_groups(self.model, opt.weight_decay)
        if opt.optimizer == "sgd":
            self.optimizer = torch.optim.SGD(groups, lr=lr0, momentum=opt.momentum, nesterov=True)
        else:
            self.optimizer = torch.optim.AdamW(groups, lr=lr0, betas=(opt.momentum, 0.999))
        self.loss_fn = YoloLoss(self.config, imgsz=opt.imgsz).to(self.device)

        aug = AugmentConfig(mosaic=opt.mosaic, scale=opt.scale, translate=opt.translate, fliplr=opt.fliplr,
                            flipud=opt.flipud, hsv_h=opt.hsv_h, hsv_s=opt.hsv_s, hsv_v=opt.hsv_v)
        self.aug = aug
        self.train_set = DetectionDataset(opt.data, "train", opt.imgsz, self.config.num_classes, aug, opt.seed,
                                          stride=max(self.config.strides))
        self.no_mosaic = dataclasses.replace(aug, mosaic=0.0)
        self.val_set = None
        if opt.val and self.main:
            self.val_set = DetectionDataset(opt.data, "val", opt.imgsz, self.config.num_classes, None,
                                            stride=max(self.config.strides))
            self.val_gt = load_coco_gt(opt.data, "val", self.val_set)

        self.spe = steps_per_epoch(len(self.train_set), opt.batch // self.world, self.world)
        if opt.max_steps_per_epoch:
            self.spe = min(self.spe, opt.max_steps_per_epoch)
        self.total_steps = self.spe * opt.epochs
        self.warmup = warmup_steps_for(opt.warmup_epochs, self.spe, self.total_steps)
        self.start_epoch, self.start_step = 0, 0
        self.partial = (torch.zeros(3), 0)  # loss sums and steps of an epoch cut short by a stop
        self.metrics: list[dict] = []
        self.best_fitness = -1.0
        if checkpoint is not None:
            self._load_state(checkpoint)
        if self.distributed:
            ddp_kwargs = {"device_ids": [self.device.index]} if self.device.type == "cuda" else {}
            self.net = nn.parallel.DistributedDataParallel(self.model, **ddp_kwargs)
        else:
            self.net = self.model

    def close(self, wait: bool = True) -> None:
        """End the DDP process group this trainer started. Without it a rank can exit while the gloo
        threads still run and abort ("terminate called without an active exception"). With ``wait`` all
        ranks meet first (after a finished run); after an error on this rank, pass ``wait=False``: the
        other ranks may never reach the barrier."""
        if self._owns_group and torch.distributed.is_initialized():
            if wait:
                torch.distributed.barrier()
            torch.distributed.destroy_process_group()
            self._owns_group = False

    def _init_weights(self, path) -> None:
        """Load the EMA weights of checkpoint ``path`` into the fresh model (a fine-tuning start).

        A checkpoint of the same config loads whole; one of a sibling variant that differs only in its
        detection strides (``yolo-banana-n`` for ``yolo-banana-n4``) loads what fits (:mod:`.warm_start`).
        """
        ckpt = load_checkpoint(path)
        src, dst = ckpt["config"], self.config.to_dict()
        if src == dst:
            self.model.load_state_dict(ckpt["state_dict"])
            return
        if {**src, "activation": dst["activation"]} == dst:  # the same tensors, another backbone nonlinearity
            self.model.load_state_dict(ckpt["state_dict"])
            if self.main:
                _log(f"train: --init from a {src.get('activation')!r}-backbone {src.get('name')!r}: its weights, "
                     f"trained on with {dst['activation']!r}")
            return
        differs = conflicting_fields(src, dst)
        if differs:
            raise InputError(f"--init checkpoint is a {src.get('name')!r} model with another config, "
                             f"not {self.opt.model!r} (differs in {', '.join(differs)})", path)
        done = transfer(self.model, ckpt["state_dict"], len(src["strides"]), len(dst["strides"]))
        if self.main:
            _log(f"train: --init from {src.get('name')!r} into {self.opt.model!r}: {done.summary()}")

    # ------------------------------------------------------------------ resume
    @classmethod
    def resume(cls, path, **overrides) -> Trainer:
        """Continue the run of checkpoint ``path`` (its options; ``overrides`` may change only
        ``time_limit``, ``workers``, ``progress``, ``device``, ``out``, ``data``, ``val_batch``, ``threads``
        and ``plots``; another option is refused unless it equals the run's own)."""
        ckpt = load_checkpoint(path)
        if "train_options" not in ckpt or "model" not in ckpt:
            raise InputError("checkpoint holds no training state (cannot resume)", path)
        opt = TrainOptions.from_dict(ckpt["train_options"])
        allowed = {"time_limit", "workers", "progress", "device", "out", "data", "val_batch", "threads", "plots"}
        fixed = {k: v for k, v in overrides.items() if k not in allowed and v is not None}
        bad = sorted(k for k, v in fixed.items() if not hasattr(opt, k) or getattr(opt, k) != v)
        if bad:
            changes = ", ".join(f"{k} {getattr(opt, k, None)!r} -> {fixed[k]!r}" for k in bad)
            raise InputError(f"cannot change {changes} on --resume: a resumed run keeps its own options "
                             "(--init CKPT starts a new run from its weights)", path)
        overrides = {k: v for k, v in overrides.items() if k in allowed}
        # The time limit belongs to a session, not to the run: never inherited.
        opt = dataclasses.replace(opt, time_limit=overrides.pop("time_limit", None))
        opt = dataclasses.replace(opt, **{k: v for k, v in overrides.items() if v is not None})
        if not Path(opt.data).is_dir():
            raise InputError(f"the run's dataset folder {opt.data} is not there (a relative path is read from the "
                             "current folder): pass --data DIR", path)
        return cls(opt, checkpoint=ckpt)

    def _load_state(self, ckpt: dict) -> None:
        self.model.load_state_dict(ckpt["model"])
        self.ema.load_state_dict({"state_dict": ckpt["state_dict"], "updates": ckpt["ema_updates"]})
        self.optimizer.load_state_dict(ckpt["optimizer"])
        self.metrics = list(ckpt["metrics"])
        self.best_fitness = float(ckpt.get("best_fitness", -1.0))
        self.start_epoch, self.start_step = int(ckpt["epoch"]), int(ckpt["step"])
        self.partial = (ckpt["partial_sums"].clone(), int(ckpt["partial_steps"]))
        if "rng" in ckpt:
            torch.set_rng_state(ckpt["rng"]["torch"])

    def _payload(self, epoch: int, step: int, sums: torch.Tensor | None = None, seen: int = 0) -> dict:
        return {
            "config": self.config.to_dict(),
            "state_dict": self.ema.ema.state_dict(),
            "model": unwrap(self.model).state_dict(),
            "ema_updates": self.ema.updates,
            "optimizer": self.optimizer.state_dict(),
            "epoch": epoch,
            "step": step,
            "partial_sums": torch.zeros(3) if sums is None else sums.clone(),
            "partial_steps": seen,
            "metrics": self.metrics,
            "best_fitness": self.best_fitness,
            "train_options": self.opt.to_dict(),
            "rng": {"torch": torch.get_rng_state()},
            "versions": versions(),
        }

    # ------------------------------------------------------------------ loop
    def epoch_size(self, epoch: int) -> int:
        """Training image side of ``epoch`` (the multi-scale schedule)."""
        if self.opt.small_imgsz and epoch < self.opt.small_epochs:
            return self.opt.small_imgsz
        return self.opt.imgsz

    def _loader(self, epoch: int, start: int):
        opt = self.opt
        closing = opt.close_mosaic and epoch >= opt.epochs - opt.close_mosaic
        self.train_set.augment = self.no_mosaic if closing else self.aug
        sampler = EpochBatches(len(self.train_set), opt.batch // self.world, epoch, self.epoch_size(epoch), opt.seed,
                               self.rank, self.world, start)
        sampler.batches = sampler.batches[: max(self.spe - start, 0)]
        kw = {}
        if opt.workers > 0:
            kw = {"num_workers": opt.workers, "multiprocessing_context": "fork"}
        return torch.utils.data.DataLoader(self.train_set, batch_sampler=sampler, collate_fn=collate_train, **kw)

    def _set_lr(self, step: int) -> float:
        f = lr_factor(step, self.total_steps, self.warmup, self.opt.lrf)
        mom = warmup_momentum(step, self.warmup, self.opt.momentum)
        for g in self.optimizer.param_groups:
            g["lr"] = self.lr0 * f
            if "momentum" in g:
                g["momentum"] = mom
            else:
                g["betas"] = (mom, g["betas"][1])
        return self.lr0 * f

    def fit(self) -> TrainResult:
        opt = self.opt
        t_start = time.monotonic()
        deadline = t_start + opt.time_limit * 60 if opt.time_limit else None
        if self.main:
            self.out.mkdir(parents=True, exist_ok=True)
            _log(f"train: {opt.model} on {len(self.train_set)} images, {self.spe} steps/epoch x {opt.epochs} epochs, "
                 f"batch {opt.batch}, device {self.device}" + (f", {self.world} processes" if self.distributed else ""))
        last = self.out / "last.pt" if self.main else None
        best = None
        epoch, step = self.start_epoch, self.start_step
        self.model.train()
        for epoch in range(self.start_epoch, opt.epochs):
            start = self.start_step if epoch == self.start_epoch else 0
            sums, n_seen = self.partial if epoch == self.start_epoch else (torch.zeros(3), 0)
            t_epoch = time.monotonic()
            batches = self._loader(epoch, start)
            bar = None
            if self.main and opt.progress:
                from tqdm import tqdm

                # In a log file (not a terminal), one progress line a minute instead of ten a second.
                bar = tqdm(total=self.spe, initial=start, desc=f"epoch {epoch + 1}/{opt.epochs}", unit="batch",
                           file=sys.stderr, leave=False, mininterval=0.1 if sys.stderr.isatty() else 60.0)
            step = start
            stopped = False
            lr = self.lr0
            for imgs, targets in batches:
                lr = self._set_lr(epoch * self.spe + step)
                x = imgs.to(self.device, non_blocking=True).float() / 255
                loss, parts = self.loss_fn(self.net(x), targets)
                self.optimizer.zero_grad(set_to_none=True)
                loss.backward()
                if opt.grad_clip:
                    nn.utils.clip_grad_norm_(self.model.parameters(), opt.grad_clip)
                self.optimizer.step()
                self.ema.update(self.model)
                step += 1
                sums += parts.cpu()
                n_seen += 1
                if bar is not None:
                    bar.set_postfix(box=f"{parts[0]:.4f}", obj=f"{parts[1]:.4f}", cls=f"{parts[2]:.4f}", refresh=False)
                    bar.update(1)
                if deadline is not None and self._should_stop(deadline):
                    stopped = step < self.spe
                    break
            if bar is not None:
                bar.close()
            if stopped:
                if self.main:
                    save_checkpoint(self._payload(epoch, step, sums, n_seen), last)
                    _log(f"train: time limit reached in epoch {epoch + 1} after step {step}/{self.spe}; "
                         f"saved {last} (continue with --resume)")
                return self._finish("stopped", epoch, last, best)
            row = self._end_epoch(epoch, sums / max(n_seen, 1), lr, time.monotonic() - t_epoch)
            if self.main:
                fitness = row.get("fitness", -row["loss"])
                save_checkpoint(self._payload(epoch + 1, 0), last)
                if fitness > self.best_fitness:
                    self.best_fitness = fitness
                    best = self.out / "best.pt"
                    save_checkpoint(self._payload(epoch + 1, 0), best)
                self._write_metrics()
            if deadline is not None and self._should_stop(deadline) and epoch + 1 < opt.epochs:
                if self.main:
                    _log(f"train: time limit reached after epoch {epoch + 1}; continue with --resume")
                return self._finish("stopped", epoch + 1, last, best)
        return self._finish("done", opt.epochs, last, best if best else (self.out / "best.pt" if self.main else None))

    def _should_stop(self, deadline: float) -> bool:
        stop = torch.tensor([float(time.monotonic() > deadline)])
        if self.distributed:  # every rank stops at the same step
            torch.distributed.all_reduce(stop, op=torch.distributed.ReduceOp.MAX)
        return bool(stop.item())

    def _end_epoch(self, epoch: int, parts: torch.Tensor, lr: float, seconds: float) -> dict:
        parts = parts.to(self.device)
        if self.distributed:
            torch.distributed.all_reduce(parts)
            parts = parts / self.world
        parts = parts.cpu()
        row = {"epoch": epoch + 1, "imgsz": self.epoch_size(epoch), "lr": lr, "box": float(parts[0]),
               "obj": float(parts[1]), "cls": float(parts[2]), "loss": float(parts.sum()),
               "train_s": round(seconds, 2)}
        if self.val_set is not None:
            t = time.monotonic()
            ap = evaluate_dataset(self.ema.ema, self.val_set, self.val_gt, self.config.names,
                                  batch=self.opt.val_batch, device=self.device)
            row.update(_ap_columns(ap))
            row["fitness"] = 0.1 * ap.map50 + 0.9 * ap.map
            row["val_s"] = round(time.monotonic() - t, 2)
        if self.main:
            self.metrics.append(row)
            msg = f"epoch {epoch + 1}/{self.opt.epochs}: loss {row['loss']:.4f} (box {row['box']:.4f} " \
                  f"obj {row['obj']:.4f} cls {row['cls']:.4f}), {seconds:.0f} s"
            if "mAP50" in row:
                msg += f", val mAP50 {row['mAP50']:.3f} mAP50:95 {row['mAP50_95']:.3f}"
            _log(msg)
        return row

    def _finish(self, status: str, epoch: int, last, best) -> TrainResult:
        if self.distributed:
            self._check_ranks_in_sync()
        if self.main and status == "done":
            _log(f"train: done, {epoch} epochs; weights {best if best and best.exists() else last}")
        return TrainResult(status, epoch, self.metrics, last, best, self.ema.ema)

    def _check_ranks_in_sync(self) -> None:
        """DDP sanity check: every rank holds the same weights (a float64 checksum per rank)."""
        s = torch.stack([p.detach().double().sum() for p in self.model.parameters()]).sum().view(1).to(self.device)
        gathered = [torch.zeros_like(s) for _ in range(self.world)]
        torch.distributed.all_gather(gathered, s)
        values = [float(g) for g in gathered]
        if len(set(values)) != 1:
            raise RuntimeError(f"DDP ranks diverged: parameter checksums {values}")
        if self.main:
            _log(f"train: {self.world} ranks in sync (parameter checksum {values[0]:.6f})")

    # ------------------------------------------------------------------ files
    def _write_metrics(self) -> None:
        if not self.metrics:
            return
        write_rows_csv(self.out / "metrics.csv", self.metrics)
        if self.opt.plots or len(self.metrics) == self.opt.epochs:
            plot_curves(self.metrics, self.out / "curves.png")


def _ap_columns(ap: APResult) -> dict:
    cols = {"mAP50": ap.map50, "mAP50_95": ap.map}
    for n, v in ap.per_class.items():
        cols[f"AP50_{n}"] = v["AP50"]
        cols[f"AP50_95_{n}"] = v["AP50_95"]
    return cols


def plot_curves(metrics: list[dict], path) -> Path:
    """Loss parts and validation AP against epoch (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import MaxNLocator

    ep = np.array([m["epoch"] for m in metrics])
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for key in ("box", "obj", "cls", "loss"):
        axes[0].plot(ep, [m[key] for m in metrics], marker=".", label=key)
    axes[0].set(xlabel="epoch", ylabel="training loss", yscale="log", title="Loss")
    axes[0].legend()
    for key in [k for k in metrics[-1] if k.startswith(("mAP", "AP50"))]:
        axes[1].plot(ep, [m.get(key, np.nan) for m in metrics], marker=".", label=key)
    axes[1].set(xlabel="epoch", ylabel="AP", ylim=(0, 1), title="Validation (EMA weights)")
    if any(k.startswith("mAP") for k in metrics[-1]):
        axes[1].legend(fontsize=7)
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))  # whole epochs
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)
