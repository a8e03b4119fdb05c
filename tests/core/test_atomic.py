"""Atomic writes: the target is replaced whole or left alone, and no temporary file stays behind."""

import os
import stat

import pytest

from yolobanana.atomic import atomic_path, write_bytes, write_text


def test_write_replaces_the_file_and_leaves_only_it(tmp_path):
    target = tmp_path / "sub" / "out.json"  # the folder is made
    write_text(target, "first")
    write_bytes(target, b"second")
    assert target.read_bytes() == b"second"
    assert [p.name for p in target.parent.iterdir()] == ["out.json"]


def test_a_failed_write_keeps_the_old_file_and_removes_the_temporary(tmp_path):
    target = tmp_path / "model.onnx"
    target.write_text("old")
    with pytest.raises(RuntimeError, match="disk full"), atomic_path(target, suffix=".onnx") as tmp:
        assert tmp.parent == tmp_path and tmp.name.startswith(".model.onnx.") and tmp.suffix == ".onnx"
        tmp.write_text("half a mod")
        raise RuntimeError("disk full")
    assert target.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["model.onnx"]


def test_the_file_gets_the_permissions_of_a_new_file_not_owner_only(tmp_path):
    old = os.umask(0o022)
    try:
        write_text(tmp_path / "a.csv", "x")
        (tmp_path / "b.csv").write_text("x")
    finally:
        os.umask(old)
    mode = stat.S_IMODE((tmp_path / "a.csv").stat().st_mode)
    assert mode == stat.S_IMODE((tmp_path / "b.csv").stat().st_mode) == 0o644


def test_rows_go_to_csv_with_every_key_as_a_column(tmp_path):
    import csv

    from yolobanana.atomic import write_rows_csv

    path = tmp_path / "m.csv"
    write_rows_csv(path, [{"epoch": 1, "loss": 0.5}, {"epoch": 2, "loss": 0.25, "mAP50": 0.7}])
    rows = list(csv.DictReader(path.open()))
    assert list(rows[0]) == ["epoch", "loss", "mAP50"]
    assert rows == [{"epoch": "1", "loss": "0.5", "mAP50": ""}, {"epoch": "2", "loss": "0.25", "mAP50": "0.7"}]
    assert [p.name for p in tmp_path.iterdir()] == ["m.csv"]  # no temporary file left


@pytest.mark.skipif(not os.path.isdir("/proc/self"), reason="needs Linux's /proc, where no file can be made")
def test_a_folder_that_takes_no_file_is_reported_with_the_file_asked_for():
    with pytest.raises(OSError) as info:
        write_text("/proc/yolobanana-results.csv", "x")
    assert info.value.filename == "/proc/yolobanana-results.csv"  # not the hidden temporary beside it
