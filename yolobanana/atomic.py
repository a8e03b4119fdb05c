"""Atomic file writes: a temporary file beside the target, then ``os.replace``.

A reader (another process, a resumed run, a user's editor) sees the old file or the new one, never half
of one, and an interrupted write leaves no stray file behind. Checkpoints, exported and INT8 models,
weight models, scan logs, evaluation reports, dataset files and model cards are written through here;
the results stream of ``yolobanana run`` appends instead (``results_io``), and plots and ``--vis``
images are written in place.
"""

from __future__ import annotations

import os
import secrets
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path


@contextmanager
def atomic_path(path: str | os.PathLike, suffix: str = ".tmp") -> Iterator[Path]:
    """A temporary path in ``path``'s folder (created if missing) for the caller to write; on a normal exit
    it replaces ``path``, on an exception it is deleted and ``path`` is left as it was.

    ``suffix`` ends the temporary name: a writer that picks its format from the extension (``.onnx``)
    gets one it knows. The file gets the permissions of any new file (``0o666`` less the umask), not
    the owner-only ones of :func:`tempfile.mkstemp`.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = _new_file(path, suffix)
    try:
        yield Path(tmp)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (:func:`atomic_path`)."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def write_text(path: str | os.PathLike, text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically (:func:`atomic_path`)."""
    write_bytes(path, text.encode("utf-8"))


def write_rows_csv(path: str | os.PathLike, rows: list[dict]) -> None:
    """Write ``rows`` (dicts) to ``path`` as CSV atomically: one column per key any row has, in order of
    first appearance, a header line, then one line a row (a missing key is an empty cell)."""
    import csv

    keys = list(dict.fromkeys(k for row in rows for k in row))
    with atomic_path(path) as tmp, tmp.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys)
        w.writeheader()
        for row in rows:
            w.writerow(row)


def _new_file(path: Path, suffix: str) -> str:
    """Create an empty, hidden, uniquely named file beside ``path``; returns its name."""
    while True:
        name = str(path.parent / f".{path.name}.{secrets.token_hex(4)}{suffix}")
        try:
            os.close(os.open(name, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666))
        except FileExistsError:
            continue
        except OSError as exc:  # name the file the user asked for, not the temporary one
            raise OSError(exc.errno, exc.strerror, str(path)) from None
        return name
