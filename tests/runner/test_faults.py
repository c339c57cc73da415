"""A crash costs ticks, not the episode: faults injected into a real stack under
supervisord on loopback while ``doorway run --attach`` drives short episodes on it.

One stack serves the whole module (a stack start costs more than an episode): first an
undisturbed episode, the reference; then forged and foreign messages that must change nothing;
then kill -9 of each of the 8 processes mid-episode (supervisord restarts it, the runner resets
it into the episode, the sim resumes, the recorder replays its log), and SIGSTOP/SIGCONT.
SIGTERM to the runner and a second ``up`` on a busy port are in test_stack_lifecycle.py, the
memory-bounded flood in tests/shared/test_flood.py."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh
from bus_helpers import free_tcp_port
from stack_cli import doorway, ports

from shared import supervisor
from shared.bus import BusParams, open_session
from shared.messages import Header, SimFrame
from shared.schema import encode

pytestmark = pytest.mark.slow

WINDOW_S = 30
FAULT_TICK = 120  # mid-episode: 12 s into the 30 s window
# Identical for the stack and every episode on it: an attached stack refuses another recorder
# configuration.
SETS = ["--set", "recorder.mcap.exclude_topics=[sim/rgbd]"]
PROGRAMS = ("router", "sim_bridge", "slam", "perception", "anchors", "mapping", "navigator", "scheduler",
            "recorder")


@pytest.fixture(scope="module")
def stack(tmp_path_factory):
    run = tmp_path_factory.mktemp("faults") / "stack"
    port = free_tcp_port()
    # The episodes go to the tests' own folders: the stack may write anywhere under pytest's.
    res = doorway("up", "--run-dir", str(run), *ports(port), *SETS, "--set",
                  f"run.out_root={tmp_path_factory.getbasetemp()}", "--timeout", "120")
    try:
        assert res.returncode == 0, res.stdout + res.stderr
        client = open_session(BusParams().with_router_port(port), settle_s=0.5)
        try:
            yield {"run": run, "port": port, "client": client}
        finally:
            client.close()
    finally:
        doorway("down", "--run", str(run))
    assert not supervisor.stack_processes(run)


def sim_status(client) -> dict:
    replies = [r for r in client.get("doorway/tb3/sim/status", timeout=3.0) if r.ok]
    return json.loads(replies[0].ok.payload.to_bytes()) if replies else {}


def episode(stack, out: Path, fault=None, at_tick: int = FAULT_TICK) -> tuple[int, dict, str]:
    """Run one episode on the module's stack, calling ``fault(stack, sim_status)`` once the
    sim passed ``at_tick``; returns the runner's exit code, the metrics and its stderr."""
    err_path = out.with_suffix(".err")
    with err_path.open("w") as err:
        runner = subprocess.Popen(
            [sys.executable, "-m", "shared.cli", "run", "--attach", str(stack["run"]), "--family",
             "compact", "--seed", "1", "--window", str(WINDOW_S), "--out", str(out), "--json",
             *ports(stack["port"]), *SETS], stdout=subprocess.PIPE, stderr=err, text=True)
        try:
            if fault is not None:
                deadline = time.monotonic() + 240
                while time.monotonic() < deadline:
                    st = sim_status(stack["client"])
                    if st.get("state") == "running" and st["tick"] >= at_tick:
                        break
                    assert runner.poll() is None, err_path.read_text()[-2000:]
                    time.sleep(0.1)
                fault(stack, st)
            stdout, _ = runner.communicate(timeout=300)
        finally:
            if runner.poll() is None:
                runner.kill()
    text = err_path.read_text()
    metrics = json.loads((out / "metrics.json").read_text()) if (out / "metrics.json").exists() else {}
    assert stdout.strip() or runner.returncode != 0, text[-2000:]
    return runner.returncode, metrics, text


def mcap_opens(path: Path) -> int:
    """Messages of an MCAP file per its summary, read with the standard reader."""
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics is not None
    return summary.statistics.message_count


def pid_of(stack, program: str) -> int:
    return next(p["pid"] for p in supervisor.processes(stack["run"]) if p["name"] == program)


@pytest.fixture(scope="module")
def undisturbed(stack, tmp_path_factory):
    out = tmp_path_factory.mktemp("faults") / "undisturbed"
    rc, m, err = episode(stack, out)
    assert rc == 0 and m["problems"] == [] and m["complete"], err[-2000:]
    return m


# Everything in metrics.json that a run's sim-time history decides (not wall-clock figures).
SAME = ("final_tick", "ticks", "coverage_final", "t90_s", "path_length_m", "collisions",
        "goals_issued", "goals_succeeded", "degraded_ticks", "verified_observations",
        "anchors_active_final", "max_active_cells", "semantic_updates")


def test_forged_far_future_frames_and_a_wrong_robot_flood_change_nothing(stack, undisturbed,
                                                                          tmp_path):
    """A frame stamped tick 10^9 with the episode's id, and 1000 frames of another robot, are
    rejected and counted by every service; the episode's metrics are the undisturbed ones."""
    def inject(stack, st):
        client = stack["client"]
        frame = SimFrame(header=Header(tick=10**9, sim_time_s=1e8, episode=st["episode"]),
                         pose_xyyaw=np.zeros(3), odom_xyyaw=np.zeros(3), velocity_vw=np.zeros(2),
                         scan_m=np.full(360, 1.0, np.float32))
        client.put("doorway/tb3/sim/frame", encode(frame))
        frame.header.tick, frame.header.robot = st["tick"] + 1, "intruder"
        # Blocking, so that all 1000 reach the services (a dropping put may lose some on a
        # busy link before any service sees them, and then no count could add up).
        for _ in range(1000):
            client.put("doorway/tb3/sim/frame", encode(frame),
                       congestion_control=zenoh.CongestionControl.BLOCK)

    before = {n: status(stack, n)["rejected"] for n in ("mapping", "perception", "recorder")}
    rc, m, err = episode(stack, tmp_path / "ep", inject, at_tick=60)
    assert rc == 0 and m["problems"] == [] and m["complete"], err[-2000:]
    assert {k: m[k] for k in SAME} == {k: undisturbed[k] for k in SAME}
    for name, old in before.items():
        new = status(stack, name)["rejected"]
        assert new.get("future_tick", 0) - old.get("future_tick", 0) >= 1, (name, new)
        assert new.get("wrong_robot", 0) - old.get("wrong_robot", 0) == 1000, (name, new)


def status(stack, name: str) -> dict:
    replies = [r for r in stack["client"].get(f"doorway/tb3/{name}/status", timeout=5.0) if r.ok]
    assert replies, f"{name} did not answer status"
    return json.loads(replies[0].ok.payload.to_bytes())


@pytest.mark.parametrize("program", PROGRAMS)
def test_a_process_killed_mid_episode_costs_ticks_not_the_episode(stack, undisturbed, tmp_path,
                                                                   program):
    """kill -9 at tick 120 of 300: the episode completes, run exits 0, coverage within 5 % of
    the undisturbed episode, at most 50 degraded ticks, and the MCAP opens with the standard
    reader."""
    killed = []

    def kill(stack, st):
        pid = pid_of(stack, program)
        os.kill(pid, signal.SIGKILL)
        killed.append((pid, st["tick"]))

    rc, m, err = episode(stack, tmp_path / "ep", kill)
    assert killed and rc == 0, err[-3000:]
    assert m["problems"] == [] and m["normal_termination"], m["problems"]
    assert m["degraded_ticks"] <= 50 and m["collisions"] == 0
    assert m["coverage_final"] >= 0.95 * undisturbed["coverage_final"]
    assert mcap_opens(tmp_path / "ep" / "episode.mcap") > 1000
    if program not in ("router",):
        service = {"sim_bridge": "sim"}.get(program, program)
        assert f"{service} restarted" in err, err[-3000:]
    if program == "recorder":  # what it had not flushed is lost, within run.max_lost_ticks
        assert m["log_segments"] == 2 and 0 <= m["lost_ticks"] <= 20
        assert "replayed" in (stack["run"] / "logs" / "recorder.log").read_text()
    else:
        assert m["lost_ticks"] == 0 and m["complete"]
    if program == "sim_bridge":
        assert "resumed the episode at tick" in err
    if program == "mapping":  # rebuilt from the recorder's log, not started empty
        assert "mapping: rejoined, rebuilt from" in (stack["run"] / "logs" / "mapping.log").read_text()
    if program == "navigator":  # its goal totals and path from the recorder's last nav/status,
        text = (stack["run"] / "logs" / "navigator.log").read_text()  # and the held tick's inputs
        assert "(following its path)" in text and "navigator: caught up with tick" in text
    if program == "scheduler":
        assert "scheduler: rejoined, driving goal" in (stack["run"] / "logs" / "scheduler.log").read_text()
    assert wait_alive(stack, program)


def wait_alive(stack, program: str, timeout_s: float = 60.0) -> bool:
    """The next test needs the whole stack back: every program RUNNING under supervisord."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        procs = supervisor.processes(stack["run"])
        if procs and all(p["statename"] == "RUNNING" for p in procs):
            return True
        time.sleep(0.5)
    return False


def test_a_stopped_and_continued_navigator_costs_a_few_degraded_ticks(stack, undisturbed, tmp_path):
    """SIGSTOP for 5 s: the sim steps with zero commands after each lockstep timeout (1 s),
    then the navigator goes on; no restart, no problem."""
    def pause(stack, st):
        pid = pid_of(stack, "navigator")
        os.kill(pid, signal.SIGSTOP)
        time.sleep(5.0)
        os.kill(pid, signal.SIGCONT)

    rc, m, err = episode(stack, tmp_path / "ep", pause)
    assert rc == 0 and m["problems"] == [], err[-2000:]
    assert 1 <= m["degraded_ticks"] <= 10 and m["collisions"] == 0
    assert m["coverage_final"] >= 0.95 * undisturbed["coverage_final"]
