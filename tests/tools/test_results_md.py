"""bench/results_md.py: the command line a section records, and the section it replaces."""

import os

from tests.helpers.scripts import load_script


def test_the_recorded_command_is_the_one_run_with_its_niceness(monkeypatch):
    results_md = load_script("bench/results_md.py")
    monkeypatch.setattr(os, "nice", lambda inc: 0)
    got = results_md.command_line("stem.py", ["--plants", "10", "--quick"])
    assert got == "python bench/stem.py --plants 10 --quick"  # every option given, --quick too
    monkeypatch.setattr(os, "nice", lambda inc: 19)
    assert results_md.command_line("synth.py", ["--out", "a b"]) == "nice -n 19 python bench/synth.py --out 'a b'"


def test_a_section_is_replaced_in_place_and_a_new_one_appended(tmp_path):
    results_md = load_script("bench/results_md.py")
    path = tmp_path / "RESULTS.md"
    path.write_text("# R\n\n<!-- section: a -->\nold\n<!-- /section: a -->\n\ntail\n")
    results_md.write_section("a", "## A\nnew", path)
    results_md.write_section("b", "## B", path)
    assert path.read_text() == ("# R\n\n<!-- section: a -->\n## A\nnew\n<!-- /section: a -->\n\ntail\n\n"
                                "<!-- section: b -->\n## B\n<!-- /section: b -->\n")
