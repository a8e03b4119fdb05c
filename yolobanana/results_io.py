"""Result files of ``yolobanana run``: JSON lines or CSV, appended record by record, resumable.

A run killed at any moment loses at most the record in flight: each record (a JSON line, or a frame's
CSV rows) is written in one call and synced. ``done_frames`` reads back which frames a file already
holds (ignoring a torn last line), by :func:`~yolobanana.frames.frame_key`, so ``--resume`` processes
each frame exactly once however its path is spelt. A frame that failed is not done:
``resume_frames`` takes its error record out, and the resumed run tries it again. Beside the file,
``FILE.settings.json`` keeps the settings that made its records
(:meth:`~yolobanana.pipeline.Pipeline.settings`): ``--resume`` refuses to append records made another
way (another model, threshold or ``--plane-offset``). Without ``--resume`` a file that already holds
records is refused, not overwritten.
"""

from __future__ import annotations

import csv
import io
import json
import os
from pathlib import Path

from .atomic import write_text
from .errors import InputError
from .frames import frame_key
from .record import BUNCH_KEYS, to_json_line

CSV_FRAME_KEYS = ("frame", "index", "status", "error", "camera_frame", "bunch")
# A record's boxes and points take one number a cell in the CSV, as a spreadsheet wants them.
CSV_SPREAD = {
    "bunch_box": ("bunch_x1", "bunch_y1", "bunch_x2", "bunch_y2"),
    "stalk_box": ("stalk_x1", "stalk_y1", "stalk_x2", "stalk_y2"),
    "stalk_xyz_mm": ("stalk_x_mm", "stalk_y_mm", "stalk_z_mm"),
    "stalk_axis_xyz_mm": ("stalk_axis_x_mm", "stalk_axis_y_mm", "stalk_axis_z_mm"),
}
CSV_KEYS = (CSV_FRAME_KEYS + tuple(c for k in BUNCH_KEYS if k != "status" for c in CSV_SPREAD.get(k, (k,)))
            + ("bunch_status",))


def _kind(path: Path) -> str:
    suffix = path.suffix.lower()
    if suffix in (".jsonl", ".json", ".ndjson"):
        return "jsonl"
    if suffix == ".csv":
        return "csv"
    raise InputError("output must end in .jsonl or .csv", path)


def _complete_text(path: Path) -> str:
    """The file's text up to its last newline; a torn last line (killed mid-write) is cut off."""
    data = path.read_bytes()
    end = data.rfind(b"\n") + 1
    if end < len(data):
        with open(path, "r+b") as f:
            f.truncate(end)
    return data[:end].decode("utf-8", errors="replace")


def _check_columns(path: Path, text: str) -> None:
    """Refuse to add to a CSV whose header is not this version's: the new rows would misalign."""
    if _kind(path) == "csv" and text:
        header = next(csv.reader(io.StringIO(text)), None)
        if header is not None and tuple(header) != CSV_KEYS:
            raise InputError("its columns are not this version's (written by another yolobanana?); "
                             "appending would misalign them: resume into a new --out", path)


def check_output(path: str | os.PathLike, resume: bool) -> None:
    """Refuse (:class:`InputError`) an ``--out`` of another kind than ``.jsonl`` / ``.csv``, and one
    that already holds records unless the run resumes it."""
    path = Path(path)
    _kind(path)
    folder = next(p for p in (path.parent, *path.parent.parents) if p.exists())
    if not folder.is_dir():
        raise InputError(f"cannot be written: {folder} is a file, not a folder", path)
    if not resume and path.is_file() and path.stat().st_size > 0:
        raise InputError("already holds results: pass --resume to continue it, or write to another --out "
                         "(or delete it first)", path)


def _entries(path: Path, text: str) -> list[tuple[str, str, str]]:
    """``(frame, status, line)`` for each record line (JSON lines) or row (CSV) of a results file."""
    if _kind(path) == "jsonl":
        entries = []
        for n, line in enumerate(text.splitlines(keepends=True), 1):
            if line.strip():
                try:
                    record = json.loads(line)
                    entries.append((record["frame"], record.get("status"), line))
                except (json.JSONDecodeError, KeyError, TypeError):
                    raise InputError(f"line {n} is not a yolobanana record; cannot resume", path) from None
        return entries
    rows = csv.DictReader(io.StringIO(text))
    if rows.fieldnames is not None and "frame" not in rows.fieldnames:
        raise InputError("not a yolobanana results CSV (no 'frame' column); cannot resume", path)
    return [(row["frame"], row.get("status"), row) for row in rows]


def done_frames(path: str | os.PathLike) -> set[str]:
    """The :func:`~yolobanana.frames.frame_key` of each frame a results file holds (empty when it does
    not exist)."""
    path = Path(path)
    if not path.exists():
        return set()
    return {frame_key(frame) for frame, _, _ in _entries(path, _complete_text(path))}


def resume_frames(path: str | os.PathLike) -> tuple[set[str], int]:
    """Ready a results file for ``--resume``, reading it once: its error records are taken out (the file
    rewritten atomically), so that the resumed run tries those frames again and each frame stays in the
    file once. Returns the :func:`~yolobanana.frames.frame_key` of each frame it still holds, and how
    many frames had failed."""
    path = Path(path)
    if not path.exists():
        return set(), 0
    text = _complete_text(path)
    _check_columns(path, text)
    entries = _entries(path, text)
    failed = {frame for frame, status, _ in entries if status == "error"}
    kept = [(frame, line) for frame, _, line in entries if frame not in failed]
    if failed and _kind(path) == "jsonl":
        write_text(path, "".join(line for _, line in kept))
    elif failed:
        out = io.StringIO(newline="")
        writer = csv.DictWriter(out, fieldnames=CSV_KEYS, extrasaction="ignore")
        writer.writeheader()
        writer.writerows(row for _, row in kept)
        write_text(path, out.getvalue())
    return {frame_key(frame) for frame, _ in kept}, len(failed)


def settings_path(path: str | os.PathLike) -> Path:
    """Where the settings of the results file ``path`` are kept: ``FILE.settings.json`` beside it."""
    path = Path(path)
    return path.with_name(path.name + ".settings.json")


def write_settings(path: str | os.PathLike, settings: dict) -> None:
    """Keep ``settings`` (JSON values) beside the results file ``path``, atomically."""
    write_text(settings_path(path), json.dumps(settings, indent=2, sort_keys=True) + "\n")


def _brief(value) -> str:
    if isinstance(value, dict) and "file" in value:
        return f"{value['file']} ({value.get('sha256', '')[:12]})" if "sha256" in value else str(value["file"])
    text = json.dumps(value, sort_keys=True)
    return text if len(text) <= 60 else text[:57] + "..."


def check_settings(path: str | os.PathLike, settings: dict) -> bool:
    """Refuse (:class:`InputError`) to resume the results file ``path`` with other ``settings`` than the
    ones kept beside it, naming each that differs; ``False`` when none are kept (a file from before they
    were), ``True`` when they match."""
    kept_path = settings_path(path)
    if not kept_path.exists():
        return False
    try:
        kept = json.loads(kept_path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(f"cannot read the settings of {Path(path).name}: {exc}", kept_path) from None
    if not isinstance(kept, dict):
        raise InputError("not the settings of a yolobanana results file", kept_path)
    now = json.loads(json.dumps(settings))  # tuples as lists, as they were kept
    changed = []
    for key in sorted(set(kept) | set(now)):
        old, new = kept.get(key), now.get(key)
        if old == new:
            continue
        if isinstance(old, dict) and isinstance(new, dict) and old.get("sha256") == new.get("sha256"):
            parts = [f"{k} {_brief(old.get(k))} -> {_brief(new.get(k))}" for k in sorted(set(old) | set(new))
                     if old.get(k) != new.get(k)]
            changed.append(f"{key}: " + ", ".join(parts))
        else:
            changed.append(f"{key} {_brief(old)} -> {_brief(new)}")
    if changed:
        raise InputError("its records were made with other settings (" + "; ".join(changed) + "); resume with the "
                         "flags that made them, or write to a new --out", path)
    return True


def _cell(value):
    return "" if value is None else value


def _spread(key: str, value) -> dict:
    """A bunch record's ``key`` as CSV cells: a box or point over its columns (:data:`CSV_SPREAD`)."""
    columns = CSV_SPREAD.get(key)
    if columns is None:
        return {key: value}
    return dict(zip(columns, [None] * len(columns) if value is None else value, strict=True))


def csv_rows(record: dict) -> list[dict]:
    """One CSV row per bunch, then one per rejected detection (``bunch`` empty, ``bunch_status``
    ``too_small``); a frame with neither still gets one row. Boxes and points spread over a column
    for each number (:data:`CSV_SPREAD`)."""
    base = {"frame": record["frame"], "index": record.get("index"), "status": record["status"],
            "error": record.get("error"), "camera_frame": record.get("camera_frame")}
    listed = [(i, b) for i, b in enumerate(record["bunches"])] + [(None, b) for b in record.get("rejected", [])]
    if not listed:
        return [{**dict.fromkeys(CSV_KEYS), **base}]
    rows = []
    for i, b in listed:
        row = {**dict.fromkeys(CSV_KEYS), **base, "bunch": i, "bunch_status": b["status"]}
        for k, v in b.items():
            if k != "status":
                row.update({c: x for c, x in _spread(k, v).items() if c in CSV_KEYS})
        rows.append(row)
    return rows


class ResultWriter:
    """Append records to a ``.jsonl`` or ``.csv`` file. Each record (all of its CSV rows) goes to the file
    in one ``write`` call and is then synced, so a run killed at any moment leaves whole records and at
    most a torn last line, never a frame with some of its bunch rows (which ``--resume`` would count as
    done)."""

    def __init__(self, path: str | os.PathLike, append: bool = False):
        self.path = Path(path)
        self.kind = _kind(self.path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fresh = not (append and self.path.exists() and self.path.stat().st_size > 0)
        if append and not fresh:
            _check_columns(self.path, _complete_text(self.path))
        self._f = open(self.path, "wb" if fresh else "ab", buffering=0)
        if self.kind == "csv" and fresh:
            self._put(self._csv_text([dict(zip(CSV_KEYS, CSV_KEYS, strict=True))]))

    @staticmethod
    def _csv_text(rows: list[dict]) -> str:
        out = io.StringIO(newline="")
        writer = csv.DictWriter(out, fieldnames=CSV_KEYS)
        writer.writerows({k: _cell(v) for k, v in row.items()} for row in rows)
        return out.getvalue()

    def _put(self, text: str) -> None:
        data = memoryview(text.encode("utf-8"))
        while data:  # a regular file takes it whole; loop in case the OS takes part of it
            data = data[self._f.write(data):]
        os.fsync(self._f.fileno())

    def write(self, record: dict) -> None:
        self._put(to_json_line(record) + "\n" if self.kind == "jsonl" else self._csv_text(csv_rows(record)))

    def close(self) -> None:
        self._f.close()

    def __enter__(self) -> ResultWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
