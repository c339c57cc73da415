"""Bad arguments are one line and exit 2 before anything starts: the runner
checks the configuration and the layout before it writes a run folder or starts a process."""

from __future__ import annotations

import subprocess
import sys
import time

import pytest

from shared import supervisor


@pytest.mark.parametrize("args, says", [
    (["--window", "0"], "window_s must be a finite number > 0, got 0.0"),
    (["--window", "-5"], "window_s must be a finite number > 0, got -5.0"),
    (["--family", "nope"], "unknown layout family 'nope'; choose one of house, apartment, compact"),
    (["--layout", "missing.sdf"], "no layout file"),
    (["--variant", "nope"], "unknown variant 'nope'"),
])
def test_a_bad_run_argument_is_one_line_and_exit_2_with_nothing_started(tmp_path, args, says):
    out = tmp_path / "ep"
    t0 = time.monotonic()
    res = subprocess.run([sys.executable, "-m", "shared.cli", "run", "--out", str(out), *args],
                         capture_output=True, text=True, timeout=60, cwd=tmp_path)
    took = time.monotonic() - t0
    lines = res.stderr.strip().splitlines()
    assert res.returncode == 2 and len(lines) == 1 and says in lines[0], res.stderr
    assert lines[0].startswith("error: ")
    assert not out.exists() and supervisor.stack_processes(out) == []
    print(f"{' '.join(args)}: rc 2 in {took:.1f} s: {lines[0]}")


def test_a_bad_experiment_argument_is_one_line_and_exit_2(tmp_path):
    for args, says in ((["--family", "nope"], "unknown layout family 'nope'"),
                       (["--variants", "baseline,nope"], "unknown variant 'nope'"),
                       (["--window", "-1"], "window_s must be a finite number > 0"),
                       (["--pairs", "0"], "--pairs must be >= 1, got 0"),
                       (["--runs", "-1"], "--runs must be >= 1, got -1"),
                       (["--layouts", "0"], "--layouts must be >= 1, got 0"),
                       (["--first-seed", "-3"], "--first-seed must be >= 0, got -3"),
                       (["--window", "abc"], "argument --window: invalid float value: 'abc'")):
        res = subprocess.run([sys.executable, "-m", "shared.cli", "experiment", "--out",
                              str(tmp_path / "x"), "--pairs", "1", *args],
                             capture_output=True, text=True, timeout=60, cwd=tmp_path)
        lines = res.stderr.strip().splitlines()
        assert res.returncode == 2 and len(lines) == 1 and says in lines[0], res.stderr
        assert not (tmp_path / "x").exists()


@pytest.mark.parametrize("argv, says", [
    (["benchmark", "--suite", "smoke", "--episode-seed", "-1"], "--episode-seed must be >= 0, got -1"),
    (["benchmark", "--suite", "smoke", "--faster-of", "baseline,rooms"],
     "--faster-of needs two or more of the variants nearest, explore_lite, baseline, proposed, "
     "got 'baseline,rooms'"),
    (["up", "--router-port", "99999"], "a port must be in 1..65535, got 99999"),
    (["up", "--set", "bus.connect=[tcp/127.0.0.1:70000]"], "port of 'tcp/127.0.0.1:70000' must be in 0..65535"),
    (["status", "--router-port", "x"], "a port must be an integer, got 'x'"),
])
def test_bad_ports_seeds_and_usage_are_one_line_and_exit_2(tmp_path, argv, says):
    res = subprocess.run([sys.executable, "-m", "shared.cli", *argv, *(
        ["--out", str(tmp_path / "b")] if argv[0] == "benchmark" else
        ["--run-dir", str(tmp_path / "b")] if argv[0] == "up" else [])],
        capture_output=True, text=True, timeout=60, cwd=tmp_path)
    lines = res.stderr.strip().splitlines()
    assert res.returncode == 2 and len(lines) == 1 and says in lines[0], res.stderr
    assert not (tmp_path / "b").exists()
