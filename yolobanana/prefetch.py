"""Read ahead: pull the items of an iterator on a worker thread while the caller works on the last one.

``yolobanana run`` wraps its frame stream in :func:`prefetch`, so the next frame's images are decoded
(and its depth aligned) while the detector runs on the current one. OpenCV and NumPy release the GIL
in that work, so the two overlap on a multi-core machine.
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Iterable, Iterator

_DONE = object()


class _Raised:
    def __init__(self, exc: BaseException):
        self.exc = exc


def prefetch(items: Iterable, depth: int = 1) -> Iterator:
    """Yield the items of ``items`` in order, reading up to ``depth`` of them ahead on a daemon thread.

    An exception raised while producing an item is raised here, where that item would have come. When
    the caller stops early (``break``, an error, Ctrl-C: the generator is closed), the worker stops
    after the item it is producing. ``depth`` < 1 reads nothing ahead: the items come straight from
    ``items``.
    """
    if depth < 1:
        yield from items
        return
    buffer: queue.Queue = queue.Queue(maxsize=depth)
    stop = threading.Event()

    def put(value) -> bool:
        while not stop.is_set():
            try:
                buffer.put(value, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def work() -> None:
        try:
            for item in items:
                if not put(item):
                    return
        except BaseException as exc:  # handed to the caller, raised there
            put(_Raised(exc))
            return
        put(_DONE)

    worker = threading.Thread(target=work, name="yolobanana-prefetch", daemon=True)
    worker.start()
    try:
        while True:
            value = buffer.get()
            if value is _DONE:
                return
            if isinstance(value, _Raised):
                raise value.exc
            yield value
    finally:
        stop.set()
