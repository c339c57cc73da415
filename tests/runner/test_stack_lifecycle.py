"""Stacks that start only where they may and end completely: ``up`` refuses a
taken port or a live run folder before it starts anything; a killed supervisord leaves no
service behind; ``down`` ends a stack whose supervisord is gone; SIGTERM ends ``doorway run``
like Ctrl-C, with the metrics of what ran and nothing left running. Real processes throughout."""

from __future__ import annotations

import json
import os
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from stack_cli import doorway, ports

from shared import supervisor


def wait_until(cond, timeout_s: float, step_s: float = 0.1) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(step_s)
    return cond()


def port_is_free(port: int) -> bool:
    return supervisor.busy_endpoints([f"tcp/127.0.0.1:{port}"]) == []


# ----------------------------------------------------------------------------- cores
def test_busy_endpoints_names_the_taken_tcp_port_only(free_port):
    with socket.socket() as s:
        s.bind(("127.0.0.1", free_port))
        s.listen()
        taken = f"tcp/127.0.0.1:{free_port}"
        assert supervisor.busy_endpoints([taken]) == [taken]
    assert supervisor.busy_endpoints([taken]) == []  # closed: free again (TIME_WAIT aside)
    # not an address of this host, not a port endpoint: left to the router to report
    assert supervisor.busy_endpoints(["tcp/192.0.2.1:7447", "unixsock-stream//tmp/x"]) == []


def test_stack_processes_finds_a_process_naming_the_run_folder_and_stop_ends_it(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    other = tmp_path / "other"
    stray = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)",
                              "--config", str(run / "config.yaml")])
    elsewhere = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)",
                                  "--config", str(other / "config.yaml")])
    try:
        assert wait_until(lambda: supervisor.stack_processes(run) == [stray.pid], 5)
        with pytest.raises(supervisor.StackBusy, match=f"already running in {run}"):
            supervisor.check_can_start(run, [])
        assert supervisor.stop(run) is True  # no supervisord: the sweep ends it
        assert stray.wait(timeout=10) == -signal.SIGTERM
        assert supervisor.stack_processes(run) == []
        assert elsewhere.poll() is None  # another folder's process is not touched
        assert supervisor.stop(run) is False
    finally:
        for p in (stray, elsewhere):
            p.kill()
            p.wait()


def test_a_child_that_asked_dies_with_its_parent(tmp_path):
    # parent (a shell-less python) starts a child that calls die_with_parent, then is killed -9
    code = ("import subprocess, sys, time; "
            "c = subprocess.Popen([sys.executable, '-c', "
            "'from shared.service import die_with_parent; import time; "
            "assert die_with_parent(); time.sleep(60)']); "
            "print(c.pid, flush=True); time.sleep(60)")
    parent = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True,
                              cwd=Path(__file__).resolve().parents[2])
    child = int(parent.stdout.readline())
    time.sleep(1.0)  # the child has made its prctl call
    assert Path(f"/proc/{child}").exists()
    parent.kill()
    parent.wait()
    assert wait_until(lambda: not Path(f"/proc/{child}").exists()
                      or Path(f"/proc/{child}/stat").read_text().rsplit(")", 1)[1].split()[0] == "Z", 5)


# ----------------------------------------------------------------------------- shells
def test_up_on_a_taken_port_exits_non_zero_with_one_line_and_starts_nothing(tmp_path, free_port):
    run = tmp_path / "run"
    with socket.socket() as s:
        s.bind(("127.0.0.1", free_port))
        s.listen()
        res = doorway("up", "--run-dir", str(run), "--router-port", str(free_port), timeout=60)
    assert res.returncode == 1
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"error: router endpoint tcp/127.0.0.1:{free_port} is in use")
    assert not run.exists()  # nothing written, nothing started
    assert supervisor.stack_processes(run) == []


@pytest.mark.slow
def test_sigterm_ends_a_run_like_ctrl_c_and_a_killed_supervisord_leaves_nothing(tmp_path, free_port):
    run = tmp_path / "run"
    err = (tmp_path / "stderr").open("w")
    runner = subprocess.Popen([sys.executable, "-m", "shared.cli", "run", "--family", "house",
                               "--seed", "1", "--window", "120", "--out", str(run), *ports(free_port)],
                              stdout=subprocess.DEVNULL, stderr=err)
    try:
        # stepping: the progress (one line per tenth, stderr being a file) passed 10 %
        def stepping() -> bool:
            text = (tmp_path / "stderr").read_text()
            return re.search(r"^\s*\d+% [\d.]+/120 sim s", text, re.MULTILINE) is not None

        assert wait_until(stepping, 180, 0.5), (tmp_path / "stderr").read_text()[-2000:]
        assert supervisor.stack_processes(run)
        # a second stack in the same folder, or on the same port, is refused before it starts
        again = doorway("up", "--run-dir", str(run), "--router-port", str(free_port + 1))
        assert again.returncode == 1 and len(again.stderr.strip().splitlines()) == 1
        assert f"already running in {run}" in again.stderr
        other = tmp_path / "other"
        again = doorway("up", "--run-dir", str(other), *ports(free_port))
        assert again.returncode == 1 and "is in use" in again.stderr and not other.exists()

        t0 = time.monotonic()
        runner.send_signal(signal.SIGTERM)
        rc = runner.wait(timeout=30)
        took = time.monotonic() - t0
    finally:
        if runner.poll() is None:
            runner.kill()
        err.close()
        supervisor.stop(run)
    text = (tmp_path / "stderr").read_text()
    assert rc == 130, text[-2000:]
    assert "Traceback" not in text
    assert "\r" not in text  # no bar redraws in a file
    assert text.strip().splitlines()[-1].startswith("interrupted; metrics of the")
    assert took < 10.0, f"{took:.1f} s to end"
    assert supervisor.stack_processes(run) == [] and port_is_free(free_port)
    m = json.loads((run / "metrics.json").read_text())
    assert m["end_reason"] == "interrupted" and m["normal_termination"] is False
    assert 0 < m["sim_time_s"] < 120

    from services.experiment.experiment import is_finished
    assert not is_finished(run)  # a resumed experiment runs it again

    # a stack whose supervisord is killed -9: its services die with it (die_with_parent)
    up = doorway("up", "--run-dir", str(run), *ports(free_port))
    try:
        assert up.returncode == 0, up.stdout + up.stderr
        pids = supervisor.stack_processes(run)
        sup_pid = int((run / "supervisord.pid").read_text())
        assert sup_pid in pids and len(pids) >= 8
        os.kill(sup_pid, signal.SIGKILL)
        assert wait_until(lambda: supervisor.stack_processes(run) == [], 15), supervisor.stack_processes(run)
        assert wait_until(lambda: port_is_free(free_port), 5)
    finally:
        supervisor.stop(run)
    down = doorway("down", "--run", str(run))
    assert down.returncode == 1 and down.stderr.strip() == f"error: no stack is running in {run}"
