"""``yolobanana train``: train a YOLO-Banana detector on a ``yolobanana synth`` folder.

Checkpoints go to ``--out`` (``last.pt`` every epoch, ``best.pt``), with ``metrics.csv`` and
``curves.png``. ``--resume`` continues ``--out``/last.pt (or the given checkpoint) exactly where it
stopped; ``--time-limit`` stops gracefully (mid-epoch) and saves, for runs spread over sessions.
Several processes: ``torchrun --nproc_per_node K -m yolobanana train ...`` (DDP).
"""

from __future__ import annotations

from pathlib import Path

from ..errors import InputError, require

HELP = "train a YOLO-Banana detector on a synthetic dataset (resumable, DDP under torchrun)"


def add_arguments(parser) -> None:
    parser.add_argument("--data", type=Path, help="dataset folder written by 'yolobanana synth' (required, unless "
                        "--resume)")
    parser.add_argument("--model", default="yolo-banana-n",
                        help="model name (default yolo-banana-n; see 'yolobanana models')")
    parser.add_argument("--imgsz", type=int, default=416, help="training image side, multiple of 32 (default 416)")
    parser.add_argument("--epochs", type=int, default=50, help="epochs (default 50)")
    parser.add_argument("--batch", type=int, default=16, help="total batch size, split over DDP processes (default 16)")
    parser.add_argument("--workers", type=int, default=2,
                        help="data-loader processes (default 2; 0 = in the main process)")
    parser.add_argument("--out", type=Path, default=Path("runs/train"), help="output folder (default runs/train)")
    parser.add_argument("--resume", nargs="?", const=True, default=None, metavar="CKPT",
                        help="continue OUT/last.pt (or CKPT) with its own options")
    parser.add_argument("--seed", type=int, default=0, help="seed of the weights and augmentation (default 0)")
    parser.add_argument("--optimizer", choices=("sgd", "adamw"), default="sgd", help="default sgd (Nesterov)")
    parser.add_argument("--lr0", type=float, default=None, help="initial learning rate (sgd 0.01, adamw 0.001)")
    parser.add_argument("--warmup-epochs", type=float, default=3.0, help="learning-rate warm-up (default 3.0)")
    parser.add_argument("--small-imgsz", type=int, default=None,
                        help="train the first --small-epochs at this smaller side (faster early epochs)")
    parser.add_argument("--small-epochs", type=int, default=0, help="epochs at --small-imgsz (default 0)")
    parser.add_argument("--close-mosaic", type=int, default=0, help="turn mosaic off for the last N epochs")
    parser.add_argument("--mosaic", type=float, default=1.0, help="mosaic probability (default 1.0)")
    parser.add_argument("--no-val", action="store_true", help="skip validation after each epoch")
    parser.add_argument("--time-limit", type=float, default=None, metavar="MIN",
                        help="stop gracefully after MIN minutes, saving a resumable checkpoint")
    parser.add_argument("--init", type=Path, default=None, metavar="CKPT",
                        help="start from this checkpoint's weights (fine-tuning; new optimiser and schedule)")
    parser.add_argument("--activation", default=None, metavar="{mish,leaky,silu,relu}",
                        help="backbone activation instead of the model's (CSPDarknet53: mish, which SPEC §4.3 "
                             "specifies; the others are for latency experiments); --init may then start from "
                             "weights trained with another one")
    parser.add_argument("--threads", type=int, default=None, help="torch CPU threads (1 is faster on a busy CPU)")
    parser.add_argument("--device", default="auto", help="auto, cpu, cuda, cuda:0 ...")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


# the options that define a run: --resume refuses one given with another value than the run's
RUN_OPTIONS = ("model", "imgsz", "epochs", "batch", "seed", "optimizer", "lr0", "warmup_epochs", "small_imgsz",
               "small_epochs", "close_mosaic", "mosaic", "init", "activation")


def _run_options_given(args) -> dict:
    """The run-defining options on the command line (those not at their default), as TrainOptions has them."""
    import argparse

    parser = argparse.ArgumentParser()
    add_arguments(parser)
    defaults = vars(parser.parse_args([]))
    given = {k: getattr(args, k) for k in RUN_OPTIONS if getattr(args, k) != defaults[k]}
    if "init" in given:
        given["init"] = str(given["init"])
    if args.no_val:
        given["val"] = False
    return given


def run(args) -> int:
    require("torch", "train", "training")
    from ..train.trainer import Trainer, TrainOptions

    if args.time_limit is not None and not args.time_limit > 0:
        raise InputError(f"--time-limit must be a positive number of minutes, got {args.time_limit:g}")

    if args.resume is not None:
        path = Path(args.out) / "last.pt" if args.resume is True else Path(args.resume)
        trainer = Trainer.resume(path, time_limit=args.time_limit, workers=args.workers,
                                 progress=False if args.no_progress else None, device=args.device, out=str(args.out),
                                 data=str(Path(args.data).resolve()) if args.data else None, threads=args.threads,
                                 **_run_options_given(args))
    else:
        if args.data is None:
            raise InputError("--data DIR is required (unless --resume)")
        if not Path(args.data).is_dir():
            raise InputError("dataset folder not found", args.data)
        opt = TrainOptions(
            data=str(Path(args.data).resolve()),  # resumable from any folder
            model=args.model, imgsz=args.imgsz, epochs=args.epochs, batch=args.batch,
            workers=args.workers, out=str(args.out), seed=args.seed, optimizer=args.optimizer, lr0=args.lr0,
            warmup_epochs=args.warmup_epochs, small_imgsz=args.small_imgsz, small_epochs=args.small_epochs,
            close_mosaic=args.close_mosaic, mosaic=args.mosaic, val=not args.no_val, time_limit=args.time_limit,
            threads=args.threads, device=args.device, progress=not args.no_progress,
            init=str(args.init) if args.init else None, activation=args.activation,
        )
        if (Path(args.out) / "last.pt").exists():
            raise InputError("holds a previous run's last.pt: pass --resume to continue it or pick another --out",
                             args.out)
        trainer = Trainer(opt)
    try:
        result = trainer.fit()
    except BaseException:
        trainer.close(wait=False)  # the other ranks may be stuck elsewhere: no barrier
        raise
    trainer.close()
    if trainer.main:
        summary = f"{result.status}: {result.epoch}/{trainer.opt.epochs} epochs"
        if result.metrics:
            last = result.metrics[-1]
            summary += f", last loss {last['loss']:.4f}"
            if "mAP50" in last:
                summary += f", val mAP50 {last['mAP50']:.3f}, mAP50:95 {last['mAP50_95']:.3f}"
        print(summary)
        print(f"weights: {result.best if result.best and result.best.exists() else result.last}")
    return 0
