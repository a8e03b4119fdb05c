"""``yolobanana train-refiner``: train the stalk refiner on synthetic frames and export it to ONNX."""

from __future__ import annotations

import argparse
import zipfile
from pathlib import Path

HELP = "train the stalk box refiner on 'yolobanana synth' folders (crops of the detector's stalk boxes) and export it"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--data", required=True, nargs="+", metavar="DIR", help="'yolobanana synth' folders")
    parser.add_argument("--split", default="train", help="split of each folder to read (default train)")
    parser.add_argument("--out", required=True, metavar="DIR",
                        help="writes samples.npz (reused on a rerun), refiner.pt, metrics.csv, stalk-refiner.onnx")
    parser.add_argument("--detector", default=None, metavar="MODEL.onnx",
                        help="detector whose stalk boxes are refined (default: the shipped one)")
    parser.add_argument("--from-refiner", default=None, metavar="REFINER.onnx",
                        help="also sample the boxes this refiner's first pass draws from the detector's matched "
                             "ones: what the pipeline's second pass sees")
    parser.add_argument("--negatives", action="store_true",
                        help="also sample the detector's unmatched stalk boxes, which teach the predicted IoU "
                             "(and so the rescoring) to push down boxes on something other than a stalk")
    parser.add_argument("--epochs", type=int, default=10, help="epochs (default 10)")
    parser.add_argument("--batch", type=int, default=128, help="batch size (default 128)")
    parser.add_argument("--lr", type=float, default=2e-3, help="peak learning rate (default 2e-3)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the jitter, the split and the weights")
    parser.add_argument("--threads", type=int, default=None, help="torch and ONNX Runtime threads")
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")


def _cache_key(data, split: str, detector: Path, first: Path | None, seed: int, negatives: bool) -> str:
    """What the cached samples were collected from: each set (its folder and ``dataset.json``), the
    detector and first refiner by content, not only by name (a model re-exported to the same path has
    other boxes), the seed and whether negatives were kept."""
    from ..digest import file_sha256

    def sets():
        for d in data:
            meta = Path(d) / "dataset.json"
            yield f"{Path(d).resolve()}:{split}:{file_sha256(meta) if meta.is_file() else ''}"

    models = [f"{detector.resolve()}:{file_sha256(detector) if detector.is_file() else ''}"]
    if first is not None:
        models.append(f"{first}:{file_sha256(first) if first.is_file() else ''}")
    return "\n".join([*sets(), *models, str(seed)] + (["negatives"] if negatives else []))


def run(args: argparse.Namespace) -> int:
    from ..errors import InputError, require

    require("torch", "train", "train-refiner")
    require("onnx", "train", "train-refiner")
    import numpy as np
    import torch

    from ..detector import Detector
    from ..export.refiner import export_refiner
    from ..pipeline import shipped_model_path
    from ..train.refiner import RefinerOptions, Samples, collect_samples, train_refiner

    if args.epochs < 1 or args.batch < 2:
        raise InputError(f"--epochs must be 1 or more and --batch 2 or more, got {args.epochs} and {args.batch}")
    if args.threads:
        torch.set_num_threads(args.threads)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    cache = out / "samples.npz"
    detector_path = Path(args.detector) if args.detector else shipped_model_path()
    first = Path(args.from_refiner).resolve() if args.from_refiner else None
    key = _cache_key(args.data, args.split, detector_path, first, args.seed, args.negatives)
    samples = None
    if cache.is_file():
        try:
            with np.load(cache) as z:
                if str(z["key"]) == key:
                    samples = Samples(*(z[k] for k in Samples.FIELDS))
                    print(f"reusing {len(samples)} samples from {cache}")
        except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile):  # a cache, not data: made again
            print(f"{cache} is unreadable; collecting the samples again")
    if samples is None:
        detector = Detector(detector_path, threads=args.threads)
        refiner = None
        if first is not None:
            from ..stalk_refine import StalkRefiner

            refiner = StalkRefiner(first, threads=args.threads, passes=1)
        parts = []
        for i, data in enumerate(args.data):
            progress = None
            if not args.no_progress:
                from tqdm import tqdm

                def progress(items, _name=data):
                    return tqdm(items, desc=f"collect {_name}", unit="frame")
            parts.append(collect_samples(data, args.split, detector, seed=args.seed + i, progress=progress,
                                         refiner=refiner, negatives=args.negatives))
            part = parts[-1]
            print(f"{data}: {len(part)} samples ({int(part.jittered.sum())} jittered labels, "
                  f"{int((~part.positive).sum())} negatives)")
        samples = Samples.concat(parts)
        from ..atomic import atomic_path

        with atomic_path(cache, suffix=".npz") as tmp:
            with open(tmp, "wb") as f:
                np.savez(f, key=np.array(key), **{k: getattr(samples, k) for k in Samples.FIELDS})
    options = RefinerOptions(epochs=args.epochs, batch=args.batch, lr=args.lr, seed=args.seed)
    train_refiner(samples, options, out, progress=not args.no_progress)
    report = export_refiner(out / "refiner.pt", out / "stalk-refiner.onnx")
    verdict = "ok" if report.parity_ok else "FAILED"
    print(f"wrote {report.path}; parity ONNX Runtime vs torch on {report.check_shape}: "
          f"max |diff| {report.max_abs_diff:.2e}: {verdict}")
    return 0 if report.parity_ok else 1
