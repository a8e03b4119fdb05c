"""Synchronous trigger segmentation (seed 000 §2.3.2, Fig. 2).

The logger compares every range reading with a threshold. When ``run`` (three) readings in a
row are below it, it fires the camera (one photo, the encoder value marked) and locks; it
unlocks once ``run`` readings in a row are above the threshold. So a dip of fewer than ``run``
readings below the threshold fires nothing, and a spike of fewer than ``run`` readings above it
inside a plant does not end the plant.

A :class:`Segment` covers the readings from the first of the firing run to the last reading
before the unlocking run (``stop`` exclusive), i.e. every reading between the two edges.
Readings equal to the threshold count as neither below nor above.

When the log has the logger's own ``trigger`` column, :func:`match_triggers` takes each segment's
photo and firing reading from it (the logger's threshold may differ from the calibration's).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

RUN = 3  # readings in a row below the threshold that fire the camera (and above it that unlock it)


@dataclass(frozen=True)
class Segment:
    """Readings ``[start, stop)`` of one plant; ``fire`` is the reading that took ``photo``
    (``photo`` None: the logger's trigger column shows no photo in the segment)."""

    start: int
    stop: int
    fire: int
    photo: int | None


def _run_ends(mask: np.ndarray, run: int) -> np.ndarray:
    """Indices ``k`` where ``mask[k - run + 1 : k + 1]`` are all true."""
    if len(mask) < run:
        return np.zeros(0, dtype=np.int64)
    windows = np.lib.stride_tricks.sliding_window_view(mask, run)
    return np.flatnonzero(windows.all(axis=1)) + run - 1


def segment(range_mm, threshold_mm: float, run: int = RUN) -> list[Segment]:
    """Split a scan into plants by the logger's hysteresis rule.

    ``range_mm``: ``(N,)`` readings (mm). Returns segments in scan order, photo indices 0, 1, ...
    The state machine visits only the run events (not every reading).
    """
    if run < 1:
        raise ValueError("run must be at least 1")
    r = np.asarray(range_mm, dtype=np.float64)
    fire_at = _run_ends(r < threshold_mm, run)  # third reading of a below run
    free_at = _run_ends(r > threshold_mm, run)  # third reading of an above run
    out: list[Segment] = []
    k = 0
    while True:
        i = np.searchsorted(fire_at, k)
        if i == len(fire_at):
            break
        fire = int(fire_at[i])
        j = np.searchsorted(free_at, fire + 1)
        if j == len(free_at):
            out.append(Segment(fire - run + 1, len(r), fire, len(out)))
            break
        free = int(free_at[j])
        out.append(Segment(fire - run + 1, free - run + 1, fire, len(out)))
        k = free + 1
    return out


def trigger_flags(segments: list[Segment], n: int) -> np.ndarray:
    """``(n,)`` int8 flags with 1 at each firing reading (the logger's ``trigger`` column)."""
    flags = np.zeros(n, dtype=np.int8)
    flags[[s.fire for s in segments]] = 1
    return flags


def match_triggers(segments: list[Segment], flags) -> tuple[list[Segment], list[str]]:
    """``segments`` with ``fire`` and ``photo`` from the logger's ``(N,)`` 0/1 ``trigger`` column.

    Photo ``k`` is the ``k``-th flagged reading of the log. A segment takes the first flag inside it;
    one with none gets ``photo`` None. Returns the segments and one line per kind of disagreement
    (segments with no flag; flags that no segment took); empty when the two agree.
    """
    fired = np.flatnonzero(np.asarray(flags))
    starts = np.array([s.start for s in segments], dtype=np.int64)
    stops = np.array([s.stop for s in segments], dtype=np.int64)
    first = np.searchsorted(fired, starts)
    hit = first < len(fired)
    hit[hit] = fired[first[hit]] < stops[hit]
    out = [replace(s, fire=int(fired[i]), photo=int(i)) if h else replace(s, photo=None)
           for s, i, h in zip(segments, first, hit, strict=True)]
    notes = []
    if not hit.all():
        where = [f"{s.start}-{s.stop - 1}" for s, h in zip(segments, hit, strict=True) if not h]
        notes.append(f"{len(where)} trigger segment(s) with no logged trigger, so no photo (readings {_few(where)})")
    spare = np.setdiff1d(np.arange(len(fired)), first[hit])
    if spare.size:
        where = [f"{k} at reading {fired[k]}" for k in spare]
        notes.append(f"{len(where)} logged trigger(s) match no trigger segment (photo {_few(where)})")
    return out, notes


def _few(items: list[str], keep: int = 5) -> str:
    """The first ``keep`` of ``items`` joined by commas, and how many more."""
    more = f" and {len(items) - keep} more" if len(items) > keep else ""
    return ", ".join(items[:keep]) + more
