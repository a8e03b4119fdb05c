"""The end-to-end pipeline: detector + bunch measurement + weight model (SPEC §4.6).

``Pipeline.default()`` loads the ONNX detector and the paper's ``h+Vp`` weight model that ship inside
the package; ``Pipeline.run(frame)`` returns the frame's record (:mod:`yolobanana.record`).
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

from .boxes import BUNCH, Detection
from .bunch import check_plane_offset
from .detector import NMS_IOU, Detector
from .digest import file_sha256
from .errors import InputError, path_argument
from .frames import Frame
from .record import RECORD_VERSION, measure_frame
from .stalk_refine import StalkRefiner, load_stalk_refiner
from .weight import WeightModel, shipped_weight_model_path

DEFAULT_MODEL_NAME = "yolo-banana-n.onnx"
#: The same network exported with torch's Mish (``yolobanana export --native-mish``): what the ``opencv``
#: engine loads by default, since OpenCV fuses that form into the convolutions.
NATIVE_MISH_MODEL_NAME = "yolo-banana-n.native-mish.onnx"
#: Bunch detections scoring below this are dropped (stalks keep the detector's ``conf``). The shipped
#: model, trained on rendered scenes only, scores yellow walls and labels in real rooms at 0.3–0.45; on
#: the synthetic benchmark set 0.5 keeps 97.0 % of the target bunches (0.25: 98.3 %).
BUNCH_CONF = 0.5
#: A bunch detection whose larger side on the object plane measures under this (mm) is listed under the
#: record's ``rejected``, not its ``bunches``: it is smaller than one banana finger. The benchmark set's
#: smallest true bunch is 453 × 323 mm, and its matched detections measure at least 143 mm on their
#: larger side (stage 4, partly hidden bunches); a yellow marker box in a real office measured 60 × 44 mm.
MIN_BUNCH_MM = 120.0
#: A paired stalk the stalk refiner scores below this keeps its box and score in the record but gets no
#: stalk points (status ``stalk_low_score``): the refiner judges its box off the stalk. Chosen on the
#: selection frames (val_q: ``yolobanana synth --n 200 --seed 7 --preset train``, its 180 train frames,
#: 108 located target stalks, 2026-12-22; ``python bench/stalk_score.py``): every threshold from 0.40 to
#: 0.45 withheld the 8 points that lay 175–500 mm off the true stalk's axis and none within 50 mm of it
#: (0.5 withheld 3 of those); 0.4 is the lower end. Rerun the same day after boxes were first read in
#: image coordinates (``boxes.to_pixel``; 109 located): 0.40–0.45 withhold 9, 8 of them 130–434 mm off
#: the axis and one 28 mm off (scored 0.21: every gate from 0.25 withholds it); 0.5 withholds one more,
#: 1 mm off. Applies to the refiner's scores only: without it every paired stalk is measured.
STALK_CONF = 0.4


def shipped_model_path(engine: str = "onnxruntime") -> Path:
    """Where the packaged detector lives (``yolobanana/assets/models/yolo-banana-n.onnx``; for the
    ``opencv`` engine its copy with torch's Mish, :data:`NATIVE_MISH_MODEL_NAME`)."""
    name = NATIVE_MISH_MODEL_NAME if engine == "opencv" else DEFAULT_MODEL_NAME
    return Path(str(resources.files("yolobanana") / "assets" / "models" / name))


@dataclass
class Timing:
    """Seconds spent per stage on the last frame (``detect`` includes pre/post-processing)."""

    detect: float = 0.0
    measure: float = 0.0

    @property
    def total(self) -> float:
        return self.detect + self.measure


@dataclass
class Pipeline:
    """Detect bunches and stalks, measure them on the aligned depth, estimate each bunch's weight."""

    detector: Detector
    weight_model: WeightModel = field(default_factory=WeightModel.paper)
    bunch_conf: float = BUNCH_CONF
    min_bunch_mm: float = MIN_BUNCH_MM
    stalk_conf: float = STALK_CONF
    plane_offset: float = 0.0
    tighten_stalks: bool = True
    refiner: StalkRefiner | None = None
    last_timing: Timing = field(default_factory=Timing)

    @classmethod
    def default(cls, model: str | os.PathLike | None = None, weight_model: str | os.PathLike | None = None,
                *, conf: float = 0.25, iou: float = NMS_IOU, threads: int | None = None, imgsz: int | None = None,
                bunch_conf: float = BUNCH_CONF, min_bunch_mm: float = MIN_BUNCH_MM,
                stalk_conf: float = STALK_CONF, tta: bool = False,
                tighten_stalks: bool = True, refiner: str | os.PathLike | None = None,
                refine_stalks: bool = True, refiner_passes: int | None = None,
                engine: str = "onnxruntime", plane_offset: float = 0.0) -> Pipeline:
        """The shipped detector (or ``model``) and the shipped weight model, the paper's ``h+Vp``
        (:func:`~yolobanana.weight.shipped_weight_model_path`; or ``weight_model``, a ``fit-weight`` JSON).

        ``engine``: the detector's runtime (:class:`~yolobanana.detector.Detector`); with ``"opencv"`` and
        no ``model``, the shipped network's copy with torch's Mish.
        ``imgsz``: the detector's input side, if not the one the model was exported for. ``tta``: mirror
        test-time augmentation (:class:`~yolobanana.detector.Detector`). ``tighten_stalks``: fit each
        stalk box's sides to the stalk's depth before measuring
        (:func:`~yolobanana.stalk_box.tighten_stalk_box`); ``False`` keeps the detector's boxes.
        ``refine_stalks``: then redraw each tightened stalk box with the shipped stalk refiner (or
        ``refiner``, an ONNX file of ``yolobanana train-refiner``; :mod:`yolobanana.stalk_refine`),
        ``refiner_passes`` times (``None``: :data:`~yolobanana.stalk_refine.PASSES`). ``stalk_conf``: a
        paired stalk the refiner scores below it gets no stalk points (:data:`STALK_CONF`; not applied
        without the refiner). ``plane_offset``: measure each bunch's size on a plane that far behind the
        paper's, in units of its width (:func:`~yolobanana.bunch.bunch_size`; 0, the paper's plane, which
        the paper's weight coefficients assume).
        """
        if not 0 <= bunch_conf <= 1:
            raise InputError(f"bunch_conf must lie in [0, 1], got {bunch_conf}")
        if not min_bunch_mm >= 0:
            raise InputError(f"min_bunch_mm must be 0 or more, got {min_bunch_mm}")
        if not 0 <= stalk_conf <= 1:
            raise InputError(f"stalk_conf must lie in [0, 1], got {stalk_conf}")
        plane_offset = check_plane_offset(plane_offset)
        path = shipped_model_path(engine) if model is None else path_argument(model, "the detector (model)")
        if model is None and not path.is_file():
            raise InputError("the shipped detector is missing from this installation; pass --model", path)
        detector = Detector(path, conf=conf, iou=iou, threads=threads, imgsz=imgsz, tta=tta, engine=engine)
        if weight_model is None and not shipped_weight_model_path().is_file():
            raise InputError("the shipped weight model is missing from this installation; pass --weight-model",
                             shipped_weight_model_path())
        weights = WeightModel.load(shipped_weight_model_path() if weight_model is None else weight_model)
        stalk_refiner = None
        if tighten_stalks and refine_stalks:
            stalk_refiner = load_stalk_refiner(refiner, threads=threads, passes=refiner_passes)
        return cls(detector, weights, bunch_conf=bunch_conf, min_bunch_mm=min_bunch_mm, stalk_conf=stalk_conf,
                   plane_offset=plane_offset, tighten_stalks=tighten_stalks, refiner=stalk_refiner)

    def settings(self) -> dict:
        """Everything that shapes this pipeline's records, as JSON values: the detector's and refiner's
        files (name and SHA-256) and options, the weight model, the rules and the object plane. A results
        file keeps it beside itself, so that ``--resume`` continues only with the same settings."""
        d = self.detector
        refiner = None
        if self.refiner is not None:
            refiner = {"file": self.refiner.path.name, "sha256": file_sha256(self.refiner.path),
                       "passes": self.refiner.passes}
        weights = {k: v for k, v in self.weight_model.to_dict().items() if k != "metrics"}
        return {
            "detector": {"file": d.path.name, "sha256": file_sha256(d.path), "engine": d.engine,
                         "imgsz": list(d.imgsz), "conf": d.conf, "iou": d.iou, "tta": d.tta},
            "weight_model": weights,
            "bunch_conf": self.bunch_conf,
            "min_bunch_mm": self.min_bunch_mm,
            "stalk_conf": self.stalk_conf if self.refiner is not None else None,
            "plane_offset": self.plane_offset,
            "tighten_stalks": self.tighten_stalks,
            "refiner": refiner,
            "record_version": RECORD_VERSION,
        }

    def detect(self, frame) -> list[Detection]:
        """Bunch and stalk boxes of one :class:`~yolobanana.frames.Frame` (colour pixels), as the detector
        drew them (:meth:`run` tightens the stalks' when ``tighten_stalks``)."""
        return [d for d in self.detector(frame.color).as_detections()
                if d.cls != BUNCH or d.score >= self.bunch_conf]

    def run(self, frame) -> dict:
        """The record of one :class:`~yolobanana.frames.Frame` (from :func:`~yolobanana.frames.load_frames`):
        its detections measured and weighed, the layout of :mod:`yolobanana.record` (keys
        :data:`~yolobanana.record.BUNCH_KEYS` per bunch)."""
        if not isinstance(frame, Frame):
            raise InputError(f"Pipeline.run takes a Frame (yolobanana.frames.load_frames or load_frame reads one "
                             f"from a path), got {type(frame).__name__}")
        t0 = time.perf_counter()
        detections = self.detect(frame)
        t1 = time.perf_counter()
        record = measure_frame(frame, detections, self.weight_model, self.min_bunch_mm, self.tighten_stalks,
                               self.detector.iou, self.refiner,
                               stalk_conf=self.stalk_conf if self.refiner is not None else 0.0,
                               plane_offset=self.plane_offset)
        t2 = time.perf_counter()
        self.last_timing = Timing(t1 - t0, t2 - t1)
        return record
