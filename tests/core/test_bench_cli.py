"""`yolobanana bench`: each target listed with its help, each its own flags, refused values and missing extras
as one line (no extra needed: these fail before any benchmark runs)."""

from __future__ import annotations

import os
import sys

import pytest

from yolobanana.cli import main
from yolobanana.commands import bench


def _one_error_line(capsys) -> str:
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "Traceback" not in err, err
    return err


def test_bench_help_lists_every_target_with_its_line_of_help(capsys):
    with pytest.raises(SystemExit) as done:
        main(["bench", "--help"])
    assert done.value.code == 0
    out = " ".join(capsys.readouterr().out.split())  # argparse wraps the help lines
    assert list(bench.TARGETS) == ["align", "detector", "models", "synth"]
    for name, (_, help_, _) in bench.TARGETS.items():
        assert f"{name} {' '.join(help_.split())}" in out


def test_each_target_takes_only_its_own_flags(capsys):
    with pytest.raises(SystemExit) as done:
        main(["bench", "synth", "--help"])
    assert done.value.code == 0
    out = capsys.readouterr().out
    assert all(flag in out for flag in ("--frames", "--workers", "--sensor-scale", "--no-results", "--json"))
    assert "--repeats" not in out and "--data" not in out
    with pytest.raises(SystemExit) as done:
        main(["bench", "synth", "--repeats", "3"])
    assert done.value.code == 2 and "unrecognized arguments: --repeats 3" in capsys.readouterr().err
    with pytest.raises(SystemExit) as done:
        main(["bench", "models", "--help"])
    out = capsys.readouterr().out
    assert all(flag in out for flag in ("--steps", "--batch", "--imgsz", "--threads")) and "--frames" not in out


@pytest.mark.parametrize("argv, message", [
    (["synth", "--workers", "1"], "--workers is the count compared with one worker: 2 or more, got 1"),
    (["synth", "--frames", "0"], "--frames must be at least 1, got 0"),
    (["synth", "--frames", "2", "--workers", "3"], "--frames must be at least --workers (3) so that every worker "
                                                   "renders, got 2"),
    (["models", "--steps", "0"], "--steps must be at least 1, got 0"),
    (["models", "--batch", "0"], "--batch must be at least 1, got 0"),
    (["models", "--imgsz", "100"], "--imgsz must be a positive multiple of 32, got 100"),
    (["models", "--threads", "1", "0"], "--threads takes thread counts of at least 1, got 1 0"),
    (["align", "--repeats", "0"], "--repeats must be at least 1, got 0"),
])
def test_refused_options_are_one_line_errors(argv, message, capsys):
    assert main(["bench", *argv, "--no-results"]) == 2
    assert _one_error_line(capsys) == f"yolobanana bench: error: {message}"


@pytest.mark.parametrize("target, module, extra, what", [
    ("synth", "open3d", "synth", "synthetic scenes"),
    ("models", "torch", "train", "the training benchmark"),
])
def test_a_missing_extra_is_one_line_naming_it(target, module, extra, what, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, module, None)  # `import module` now raises ImportError
    assert main(["bench", target, "--no-results"]) == 3
    assert _one_error_line(capsys) == (f"yolobanana bench: error: {module} is needed for {what} but is not installed: "
                                       f"pip install 'yolobanana[{extra}]'")


def test_the_recorded_command_is_the_one_run_with_its_niceness(monkeypatch):
    monkeypatch.setattr(os, "nice", lambda inc: 0)
    assert bench.command_line(["bench", "synth", "--frames", "2"]) == "yolobanana bench synth --frames 2"
    monkeypatch.setattr(os, "nice", lambda inc: 10)
    assert bench.command_line(["bench", "synth", "--frames", "a b"]) == (
        "nice -n 10 yolobanana bench synth --frames 'a b'")
    # where the results went is not how they were measured
    assert bench.command_line(["bench", "models", "--results", "/tmp/R.md", "--steps", "1", "--json", "--no-results",
                               "--results=x.md"]) == "nice -n 10 yolobanana bench models --steps 1"
