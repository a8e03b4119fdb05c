"""Scan log → one phenotype record per plant (seed 000 Fig. 4).

1. points: x from the encoder (Eq. 4), y the range, background made uniform (§2.3.1); x → −x when
   the encoder counts down over the log (:func:`travel_sign`);
2. trigger segmentation: one segment per plant, with its photo index (§2.3.2), taken from the log's
   ``trigger`` column when it has one (:func:`yolobanana.stem.trigger.match_triggers`);
3. a window of the segment plus ``margin_mm`` of travel each side is clustered into stem, noise
   and background (§2.3.3, :mod:`yolobanana.stem.cluster`);
4. an ellipse is fitted to the stem points (§2.3.5), by one of three methods:

   - ``"direct"``: the seed's procedure, the direct least-squares fit of the raw ``(x, range)``
     points, which treats every reading as a surface point straight ahead of the sensor;
   - ``"envelope"``: the direct fit of the surface points the readings came from under the cone
     model (:func:`yolobanana.stem.beam.envelope_points`);
   - ``"beam"`` (default): the ellipse whose predicted cone readings match the ranges
     (:func:`yolobanana.stem.beam.fit_ellipse_beam`).

   With ``fov_deg = 0`` in the calibration the three agree up to noise handling.
5. a fit is marked ``"uncertain"`` (ellipse kept, ``message`` says why) when the scan gives reason to
   doubt it (:func:`doubts`): readings of another object (pole, leaf sheath, weed blade) within a
   cone footprint of the stem's readings, which the fit may have merged into the stem or taken for
   it, or an axis ratio at the beam fit's bound. A one-sided scan cannot tell such cases apart from
   the readings alone; the seed settles them with the synchronous photo, so the record names it.
"""

from __future__ import annotations

import multiprocessing as mp
import warnings
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from functools import partial

import numpy as np

from ..errors import InputError
from .beam import MAX_SEMI_AXIS_MM, MIN_AXIS_RATIO, envelope_points, fit_ellipse_beam
from .cluster import NOISE, STEM, Clustering, cluster_points
from .ellipse import Ellipse, EllipseFitError, fit_ellipse_direct
from .outline import refine_stem
from .scanlog import Calibration, ScanLog
from .trigger import Segment, match_triggers, segment

METHODS = ("beam", "envelope", "direct")
MIN_STEM_LONG_MM = 40.0  # fits with a smaller long axis are weed blades or thin poles, not stems
CLUTTER_READINGS = 5  # this many readings of other objects next to the stem make a fit "uncertain"
CLUTTER_RUN = 2  # ... and so do this many in a row: an object, where a lone one is the stem's own noise
MOSTLY = 0.8  # share of the encoder's travel in one direction that makes it the direction of the log


@dataclass(frozen=True)
class PlantResult:
    """One plant: its segment and photo, the clustered window, and the fitted ellipse (or why not).

    ``window``: reading indices ``[lo, hi)`` clustered; ``points``: ``(hi − lo, 2)`` mm; ``photo``: None when
    the log's trigger column has no photo in the segment;
    ``ellipse`` is None when the fit failed, with ``status`` ``"no_fit"`` and ``message``;
    ``status`` is ``"rejected"`` (ellipse kept, ``message`` says why) when the fit cannot be a
    pseudo-stem's measurement (:func:`judge`: too small, a weed blade or pole fired the trigger; or
    stopped at the fit's size bound), and
    ``"uncertain"`` (ellipse kept, ``message`` says why) when the scan gives reason to doubt it
    (:func:`doubts`).
    """

    index: int
    segment: Segment
    window: tuple[int, int]
    points: np.ndarray
    clustering: Clustering
    ellipse: Ellipse | None
    status: str
    message: str = ""

    @property
    def photo(self) -> int | None:
        return self.segment.photo

    @property
    def stem_points(self) -> np.ndarray:
        return self.points[self.clustering.labels == STEM]

    @property
    def n_points(self) -> int:
        return int(np.sum(self.clustering.labels == STEM))

    def record(self) -> dict:
        """A JSON-ready record (mm; angle in degrees). ``rejected`` counts the window's readings the
        clustering classed noise and background (``{"noise": N, "background": M}``): points left out of
        the fit, not the plant's ``status``."""
        rec = {
            "plant": self.index,
            "photo": self.photo,
            "start": self.segment.start,
            "stop": self.segment.stop,
            "n_points": self.n_points,
            "rejected": {k: v for k, v in self.clustering.counts().items() if k != "stem"},
            "status": self.status,
        }
        if self.ellipse is not None:
            rec.update(self.ellipse.as_dict())
            if self.message:
                rec["message"] = self.message
        else:
            rec.update({"long_axis_mm": None, "short_axis_mm": None, "circumference_mm": None})
            rec["message"] = self.message
        return rec


def fit_stem(points, calib: Calibration, method: str = "beam") -> Ellipse:
    """Fit the stem ellipse to raw stem readings ``(N, 2)`` (mm) by ``method`` (see module doc)."""
    if method == "direct":
        return fit_ellipse_direct(points)
    if method == "envelope":
        return fit_ellipse_direct(envelope_points(points, calib.half_fov))
    if method == "beam":
        return fit_ellipse_beam(points, calib.half_fov)
    raise ValueError(f"unknown method {method!r}; choose one of {', '.join(METHODS)}")


def doubts(points, labels, ellipse: Ellipse, half_fov: float) -> list[str]:
    """Why a stem fit may be wrong, read from the window alone (empty: no reason to doubt it).

    ``points``: the window's ``(N, 2)`` readings ``(x, range)`` mm; ``labels``: their clusters after
    the fit. Two signs, each found on simulated rows to go with most of the large errors (the
    benchmark in ``bench/stem.py`` reports both subsets):

    - readings of another object (label noise: nearer than the threshold but not the stem) within
      one cone footprint ``2 r tan α`` of the stem's readings along the travel, ``r`` their median
      range: at least :data:`CLUTTER_READINGS` of them, or :data:`CLUTTER_RUN` in a row. That is a
      pole, leaf sheath or weed blade the cone saw together with the stem. An object under the cone
      shows in successive readings; a lone reading the fit left out is, on clean simulated stems,
      the stem's own range noise (3σ outliers of ~100 readings), so it alone raises no doubt;
    - the fitted axis ratio at (beam fit) or below (direct fit) :data:`MIN_AXIS_RATIO`: the readings
      asked for a flatter ellipse than a pseudo-stem (seed Table 1: 0.58–0.93), typically two
      objects merged.
    """
    p = np.asarray(points, dtype=np.float64)
    labels = np.asarray(labels)
    stem = p[labels == STEM]
    out = []
    if len(stem):
        footprint = 2.0 * float(np.median(stem[:, 1])) * np.tan(half_fov)
        near = (labels == NOISE) & (p[:, 0] > stem[:, 0].min() - footprint) & (p[:, 0] < stem[:, 0].max() + footprint)
        count, run = int(near.sum()), _longest_run(near)
        if count >= CLUTTER_READINGS or run >= CLUTTER_RUN:
            what = f"{count} readings" if count >= CLUTTER_READINGS else f"{run} successive readings"
            out.append(f"{what} of another object within {footprint:.0f} mm of the stem "
                       "(pole, leaf or weeds): check the photo")
    if ellipse.short_axis <= (MIN_AXIS_RATIO + 0.005) * ellipse.long_axis:
        out.append(f"axis ratio {ellipse.short_axis / ellipse.long_axis:.2f}, at or below the beam fit's bound "
                   f"{MIN_AXIS_RATIO} (flatter than a pseudo-stem): two objects merged?")
    return out


def _longest_run(mask: np.ndarray) -> int:
    """Length of the longest run of successive True values in a 1-D boolean array."""
    padded = np.concatenate([[0], np.asarray(mask, dtype=np.int8), [0]])
    edges = np.flatnonzero(np.diff(padded))
    return int((edges[1::2] - edges[::2]).max()) if edges.size else 0


def judge(points, labels, ellipse: Ellipse, half_fov: float, method: str = "beam") -> tuple[str, str]:
    """The status and message of a fitted stem: ``("ok", "")``, ``("uncertain", why)`` (:func:`doubts`) or
    ``("rejected", why)`` when the fit cannot be a pseudo-stem's measurement:

    - a long axis under :data:`MIN_STEM_LONG_MM`: a weed blade or pole fired the trigger;
    - (``method == "beam"``) a long semi-axis at the beam fit's bound ``MAX_SEMI_AXIS_MM`` (150 mm): the
      solver stopped at its limit, not at a minimum of the misfit. The readings asked for a larger object
      than any pseudo-stem (seed Table 1: at most 168 mm long), typically the stem merged with a leaf or
      pole beside it. The seed's direct fit has no such bound and is judged as the seed did.
    """
    if ellipse.long_axis < MIN_STEM_LONG_MM:
        return "rejected", (f"not a stem: long axis {ellipse.long_axis:.0f} mm < {MIN_STEM_LONG_MM:.0f} mm "
                            "(weed or pole)")
    if method == "beam" and ellipse.a >= MAX_SEMI_AXIS_MM * (1.0 - 1e-3):
        return "rejected", (f"long axis {ellipse.long_axis:.0f} mm, at the beam fit's bound "
                            f"{2 * MAX_SEMI_AXIS_MM:.0f} mm: not a pseudo-stem (merged with clutter?); check the photo")
    why = doubts(points, labels, ellipse, half_fov)
    return ("uncertain", "; ".join(why)) if why else ("ok", "")


def travel_sign(x, source: str = "") -> int:
    """+1 when the encoder's x ``(N,)`` (mm) mostly increases over the log, −1 when it mostly decreases.

    "Mostly": at least :data:`MOSTLY` of the travel (the sum of ``|Δx|``) goes that way, so a cart
    rolled back a few pulses keeps its direction. Raises :class:`InputError` when neither does.
    """
    step = np.diff(np.asarray(x, dtype=np.float64))
    up, down = float(step[step > 0].sum()), float(-step[step < 0].sum())
    if down <= (1.0 - MOSTLY) * (up + down):
        return 1
    if up <= (1.0 - MOSTLY) * (up + down):
        return -1
    raise InputError(f"the encoder goes neither mostly forward nor mostly back ({up:.0f} mm up, {down:.0f} mm "
                     f"down): pulses must count the travel one way", source or None)


def measure_scan(
    log: ScanLog, calib: Calibration, method: str = "beam", jump_mm: float = 40.0, seed: int = 0,
    workers: int = 1, progress=None, note=None,
) -> list[PlantResult]:
    """Run the whole chain on a log; one :class:`PlantResult` per trigger segment, in scan order.

    ``workers`` > 1 measures the segments in that many processes (each segment is independent and
    deterministic, so the results do not depend on it). ``progress``: an optional callable
    ``progress(iterable, total)`` wrapping the stream of finished plants (a tqdm bar). ``note``: called
    with one line for each thing the log made the chain assume (an encoder counting down; a trigger
    column that disagrees with the segmentation); default :func:`warnings.warn`.
    """
    if not isinstance(log, ScanLog):
        raise InputError(f"measure_scan takes a ScanLog (yolobanana.stem.scanlog.read_scan reads one from a CSV), "
                         f"got {type(log).__name__}")
    if not isinstance(calib, Calibration):
        raise InputError(f"measure_scan takes a Calibration (Calibration.load reads one; a simulation's is "
                         f"sim.settings.calibration()), got {type(calib).__name__}")
    if method not in METHODS:
        raise InputError(f"unknown method {method!r}; choose one of {', '.join(METHODS)}")
    if workers < 1:
        raise InputError(f"workers must be at least 1, got {workers}")
    note = note or partial(warnings.warn, stacklevel=2)
    where = f"{log.source}: " if log.source else ""
    pts = log.points(calib)
    if travel_sign(pts[:, 0], log.source) < 0:
        pts[:, 0] *= -1.0
        note(f"{where}the encoder counts down over the log: measured the mirrored row, x = −pulses·π d/(f i), "
             "so x and cx_mm grow along the travel and angle_deg is measured in that frame")
    x = pts[:, 0]
    segments = segment(pts[:, 1], calib.threshold_mm)
    if log.trigger is not None and not log.trigger.any():  # a logger that never fired: a column of zeros
        note(f"{where}the trigger column holds no trigger: photos are numbered by the segmentation at "
             f"threshold_mm {calib.threshold_mm:g}")
    elif log.trigger is not None:
        segments, disagree = match_triggers(segments, log.trigger)
        for line in disagree:
            note(f"{where}{line}; photos follow the trigger column (does the logger's threshold differ from "
                 f"threshold_mm {calib.threshold_mm:g}?)")
    jobs = []
    for k, seg in enumerate(segments):
        lo = int(np.searchsorted(x, x[seg.start] - calib.margin_mm, side="left"))
        hi = int(np.searchsorted(x, x[seg.stop - 1] + calib.margin_mm, side="right"))
        lo, hi = min(lo, seg.start), max(hi, seg.stop)
        jobs.append((k, seg, (lo, hi), pts[lo:hi]))
    work = partial(_measure_segment, calib=calib, method=method, jump_mm=jump_mm, seed=seed)
    if workers == 1 or len(jobs) < 2:
        done = map(work, jobs)
        return list(progress(done, len(jobs)) if progress else done)
    with ProcessPoolExecutor(min(workers, len(jobs)), mp_context=mp.get_context("spawn")) as pool:
        done = pool.map(work, jobs)
        return list(progress(done, len(jobs)) if progress else done)


def _measure_segment(job, calib: Calibration, method: str, jump_mm: float, seed: int) -> PlantResult:
    """Cluster one segment's window and fit its stem: ``job = (index, segment, (lo, hi), window points)``."""
    k, seg, bounds, window = job
    clus = cluster_points(window, calib.threshold_mm, jump_mm=jump_mm, seed=seed)
    counts = clus.counts()
    if method != "beam" and counts["stem"] == 0:  # the beam fit starts from every reading in front
        msg = f"no reading was classed as stem ({counts['noise']} noise, {counts['background']} background)"
        return PlantResult(k, seg, bounds, window, clus, None, "no_fit", msg)
    try:
        if method == "beam":  # the stem cluster post-processed by outline consistency
            ell, clus = refine_stem(window, clus, calib.half_fov, jump_mm=jump_mm)
        else:
            ell = fit_stem(window[clus.labels == STEM], calib, method)
        status, msg = judge(window, clus.labels, ell, calib.half_fov, method)
    except EllipseFitError as exc:
        ell, status, msg = None, "no_fit", str(exc)
    return PlantResult(k, seg, bounds, window, clus, ell, status, msg)
