"""Read-ahead of the frame stream: order, errors where they happened, early stop, real overlap."""

import threading
import time

import pytest

from yolobanana.prefetch import prefetch


def test_items_come_in_order_and_the_worker_reads_ahead():
    produced = []

    def source():
        for i in range(5):
            produced.append(i)
            yield i

    got = []
    for item in prefetch(source(), depth=2):
        time.sleep(0.02)  # the consumer is slow; the worker fills the buffer meanwhile
        got.append(item)
        assert len(produced) >= min(len(got) + 1, 5)
    assert got == [0, 1, 2, 3, 4]
    assert list(prefetch(iter([1, 2]), depth=0)) == [1, 2]


def test_an_error_in_the_source_is_raised_where_its_item_would_be():
    def source():
        yield 1
        yield 2
        raise OSError("disk gone")

    got = []
    with pytest.raises(OSError, match="disk gone"):
        for item in prefetch(source()):
            got.append(item)
    assert got == [1, 2]


def test_stopping_early_stops_the_worker():
    produced = []

    def source():
        for i in range(1000):
            produced.append(i)
            yield i

    for item in prefetch(source(), depth=1):
        if item == 2:
            break
    time.sleep(0.3)
    assert len(produced) <= 5  # at most the buffered item and the one in production past the break
    assert not any(t.name == "yolobanana-prefetch" and t.is_alive() for t in threading.enumerate())


def test_producing_and_consuming_overlap():
    def source():
        for i in range(6):
            time.sleep(0.05)  # decoding a frame
            yield i

    start = time.perf_counter()
    for _ in prefetch(source()):
        time.sleep(0.05)  # detecting on it
    elapsed = time.perf_counter() - start
    assert elapsed < 0.5  # 6 x (50 + 50) ms = 0.6 s one after the other; about 0.35 s overlapped
