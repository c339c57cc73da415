"""A router restart in the secure profile costs a second, not the episode.

In the secure profile every process is a client of the router, so when the router is killed
every link goes with it: the sim holds for every service of ``run.hold_for`` and the runner's
own link drops too. supervisord restarts the router, the clients link again, and the runner
sees the same processes back (their status's ``instance``): it releases the holds without
resetting anyone, since nothing restarted but the router (before, the sim held for 60 s,
``run.rejoin_wait_s``, and then went on without them)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from stack_cli import doorway

from shared import config as cfg
from shared import supervisor
from shared.cli import query

pytestmark = pytest.mark.slow

SECURE = str(cfg.CONFIG_DIR / "secure.yaml")
FAULT_TICK = 120


def _episode(run: Path, out: Path, sets: list[str], kill_router: bool) -> tuple[int, dict, str, float]:
    """One 30 s episode on the stack in ``run``; with ``kill_router``, kill -9 of the router
    once the sim passed FAULT_TICK. Returns rc, metrics, the runner's stderr and the wall
    time from the kill (or the start) to the end."""
    bus = cfg.load(run / "config.yaml")["bus"]
    err_path = out.with_suffix(".err")
    with err_path.open("w") as err:
        runner = subprocess.Popen(
            [sys.executable, "-m", "shared.cli", "run", "--attach", str(run), "--config", SECURE,
             *sets, "--family", "compact", "--seed", "1", "--window", "30", "--out", str(out),
             "--json"], stdout=subprocess.PIPE, stderr=err, text=True)
        try:
            t0 = time.monotonic()
            if kill_router:
                deadline = time.monotonic() + 240
                while time.monotonic() < deadline:
                    replies = query(bus, "doorway/tb3/sim/status", timeout_s=3.0)
                    st = replies[0][1] if replies else {}
                    if st.get("state") == "running" and st["tick"] >= FAULT_TICK:
                        break
                    assert runner.poll() is None, err_path.read_text()[-2000:]
                    time.sleep(0.1)
                pid = next(p["pid"] for p in supervisor.processes(run) if p["name"] == "router")
                os.kill(pid, signal.SIGKILL)
                t0 = time.monotonic()
            runner.communicate(timeout=300)
            took = time.monotonic() - t0
        finally:
            if runner.poll() is None:
                runner.kill()
    metrics = json.loads((out / "metrics.json").read_text()) if (out / "metrics.json").exists() else {}
    return runner.returncode, metrics, err_path.read_text(), took


def test_a_router_killed_mid_episode_costs_a_second_and_resets_no_one(tmp_path):
    certs_dir = tmp_path / "certs"
    res = doorway("certs", "--out", str(certs_dir), timeout=60)
    assert res.returncode == 0, res.stderr
    run = tmp_path / "stack"
    sets = ["--set", f"bus.security.certs_dir={certs_dir}", "--set",
            "recorder.mcap.exclude_topics=[sim/rgbd]", "--set", f"run.out_root={tmp_path}"]
    res = doorway("up", "--config", SECURE, "--run-dir", str(run), *sets, "--timeout", "120")
    try:
        assert res.returncode == 0, res.stdout + res.stderr
        rc, undisturbed, err, _ = _episode(run, tmp_path / "undisturbed", sets, kill_router=False)
        assert rc == 0 and undisturbed["complete"], err[-2000:]
        rc, m, err, took = _episode(run, tmp_path / "killed", sets, kill_router=True)
        sim_log = (run / "logs" / "sim_bridge.log").read_text()
    finally:
        doorway("down", "--run", str(run))
    print(f"\nrouter killed at tick {FAULT_TICK}: episode ended {took:.1f} s later; "
          f"degraded {m.get('degraded_ticks')}, coverage {m.get('coverage_final')} "
          f"(undisturbed {undisturbed['coverage_final']})")
    assert rc == 0, err[-3000:]
    assert m["problems"] == [] and m["normal_termination"] and m["collisions"] == 0
    # Every message crosses the router here: what was on its way when it died is lost (seen: 0
    # or 1 tick's frames), unlike the plain profile's direct links.
    assert m["degraded_ticks"] <= 10 and m["lost_ticks"] <= 2
    assert m["coverage_final"] >= 0.95 * undisturbed["coverage_final"]
    assert "the same process: only its link went" in err
    assert "reset into the episode" not in err  # nothing restarted but the router
    assert "given up" not in sim_log  # every hold released, none waited out
    assert took < 40.0  # 18 sim s to go at 4x or so, plus the link coming back; not a 60 s hold
