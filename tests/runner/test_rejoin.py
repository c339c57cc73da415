"""A service killed mid-episode costs ticks, not the episode (issue 13, item 1 in part):
supervisord restarts it, the runner sees its liveliness token come back and resets it into the
running episode at the sim's tick. Real processes, kill -9."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest

from shared import supervisor
from shared.bus import BusParams, open_session

pytestmark = pytest.mark.slow


def sim_tick(client) -> int:
    replies = [r for r in client.get("doorway/tb3/sim/status", timeout=3.0) if r.ok]
    if not replies:
        return -1
    st = json.loads(replies[0].ok.payload.to_bytes())
    return st["tick"] if st.get("state") == "running" else -1


def test_killed_navigator_scheduler_and_mapping_rejoin_and_the_episode_completes(tmp_path, free_port):
    run = tmp_path / "run"
    ep = f"tcp/127.0.0.1:{free_port}"
    err = (tmp_path / "stderr").open("w")
    runner = subprocess.Popen([sys.executable, "-m", "shared.cli", "run", "--family", "compact",
                               "--seed", "1", "--window", "40", "--out", str(run), "--json",
                               "--set", f"bus.router_listen=[{ep}]", "--set", f"bus.connect=[{ep}]"],
                              stdout=subprocess.PIPE, stderr=err, text=True)
    client = None
    killed = []
    try:
        deadline = time.monotonic() + 240
        while not (run / "supervisord.pid").exists() and time.monotonic() < deadline:
            time.sleep(0.2)
        client = open_session(BusParams().with_router_port(free_port), settle_s=0.5)
        for name, at in (("navigator", 100), ("scheduler", 200), ("mapping", 300)):
            while sim_tick(client) < at and time.monotonic() < deadline:
                time.sleep(0.1)
            pid = next(p["pid"] for p in supervisor.processes(run) if p["name"] == name)
            os.kill(pid, signal.SIGKILL)
            killed.append((name, pid))
        out, _ = runner.communicate(timeout=300)
    finally:
        if client is not None:
            client.close()
        if runner.poll() is None:
            runner.kill()
        err.close()
        supervisor.stop(run)
    text = (tmp_path / "stderr").read_text()
    assert runner.returncode == 0, text[-3000:]
    assert [n for n, _ in killed] == ["navigator", "scheduler", "mapping"]
    for name, _ in killed:
        assert f"{name} restarted; reset into the episode at tick" in text
    m = json.loads(out.strip().splitlines()[-1])["metrics"]
    assert m["complete"] and m["problems"] == [] and m["normal_termination"]
    assert m["degraded_ticks"] <= 50 and m["collisions"] == 0
    assert m["coverage_final"] > 0.8  # undisturbed: 0.94 after 40 s (test_closed_loop)
    # both re-seeded from the recorder (recorder/latest), not started empty
    assert "scheduler: rejoined, driving goal" in (run / "logs" / "scheduler.log").read_text()
    assert "mapping: rejoined with the map of tick" in (run / "logs" / "mapping.log").read_text()
