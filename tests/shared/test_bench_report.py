"""Every bench prints one shape: title, load, notes, a table, and last one JSON line."""

from __future__ import annotations

import json

import pytest

from shared.bench import print_report


def _shape(out: str) -> dict:
    lines = out.strip().splitlines()
    assert lines[1].startswith("load average ") and any(line.startswith("figure") for line in lines)
    return json.loads(lines[-1])


def test_the_report_formats_cells_and_ends_with_the_figures(capsys):
    got = print_report("a bench", ("median ms", "note"), [("float", 1.23456, "x"), ("none", None, True),
                                                           ("int", 3, "")], {"a_ms": 1.235},
                       notes=["budget: within"])
    out = capsys.readouterr().out
    lines = out.strip().splitlines()
    assert lines[0] == "a bench" and lines[2] == "budget: within"
    assert lines[3].split() == ["figure", "median", "ms", "note"]
    assert lines[4].split() == ["float", "1.235", "x"] and lines[5].split() == ["none", "n/a", "True"]
    assert lines[6].split() == ["int", "3"]
    assert _shape(out) == got and got["a_ms"] == 1.235 and "load_average_1min" in got


@pytest.mark.parametrize("module", ["services.navigator.bench", "services.recorder.bench"])
def test_a_bench_prints_the_report(module, capsys):
    import importlib

    returned = importlib.import_module(module).main(["--repeats", "2"])
    assert _shape(capsys.readouterr().out) == returned
