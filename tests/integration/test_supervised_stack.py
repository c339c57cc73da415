"""Two real processes under supervisord on loopback, driven through the ``doorway`` CLI."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from shared import supervisor
from shared.bus import BusParams, open_session
from shared.messages import Header, Ping, Pong
from shared.schema import decode, encode


def doorway(*args, timeout=60):
    return subprocess.run([sys.executable, "-m", "shared.cli", *args], capture_output=True, text=True,
                          timeout=timeout)


@pytest.fixture
def up(tmp_path, free_port):
    run = tmp_path / "run"
    res = doorway("up", "--only", "router,echo", "--run-dir", str(run), "--router-port", str(free_port))
    try:
        assert res.returncode == 0, res.stdout + res.stderr
        yield run, free_port
    finally:
        doorway("down", "--run", str(run))
    assert not supervisor.is_up(run)


def test_exchange_status_kill_and_restart(up):
    run, port = up
    assert (run / "supervisor.sock").stat().st_mode & 0o777 == 0o700
    bus = BusParams().with_router_port(port)
    client = open_session(bus, settle_s=0.2)
    tokens: list[tuple[str, str]] = []
    cond = threading.Condition()

    def on_token(sample):
        with cond:
            tokens.append((str(sample.key_expr), str(sample.kind).rsplit(".", 1)[-1]))
            cond.notify_all()

    pongs = []
    live = client.liveliness().declare_subscriber("doorway/tb3/echo/alive", on_token)
    sub = client.declare_subscriber("doorway/tb3/demo/pong", lambda s: pongs.append(decode(s.payload.to_bytes(), Pong).seq))
    try:
        time.sleep(0.3)
        for i in range(5):
            client.put("doorway/tb3/demo/ping", encode(Ping(header=Header(tick=i), seq=i, data=np.zeros(8, np.uint8))))
        deadline = time.monotonic() + 5
        while len(pongs) < 5 and time.monotonic() < deadline:
            time.sleep(0.02)
        assert pongs == [0, 1, 2, 3, 4]

        res = doorway("state", "--run", str(run), "doorway/tb3/echo/status")
        assert res.returncode == 0, res.stderr
        status = json.loads(res.stdout)["value"]
        assert status["echoed"] == 5 and status["last_tick"] == 4

        res = doorway("status", "--run", str(run), "--json")
        report = json.loads(res.stdout)
        assert report["alive"] == ["echo", "router"]
        assert report["supervisor"]["echo"]["state"] == "RUNNING"

        pid = {p["name"]: p["pid"] for p in supervisor.processes(run)}["echo"]
        os.kill(pid, signal.SIGKILL)
        with cond:
            assert cond.wait_for(lambda: ("doorway/tb3/echo/alive", "DELETE") in tokens, timeout=10)
            assert cond.wait_for(lambda: tokens[-1] == ("doorway/tb3/echo/alive", "PUT"), timeout=20)
        new_pid = {p["name"]: p for p in supervisor.processes(run)}["echo"]
        assert new_pid["pid"] != pid and new_pid["statename"] in ("STARTING", "RUNNING")
        # The restarted process serves again, with fresh counters.
        res = doorway("state", "--run", str(run), "doorway/tb3/echo/status")
        assert json.loads(res.stdout)["value"]["echoed"] == 0
        # a selector: one JSON document per line (JSON Lines), one per replying service
        res = doorway("state", "--run", str(run), "doorway/tb3/*/status")
        docs = [json.loads(line) for line in res.stdout.splitlines()]
        assert sorted(d["key"] for d in docs) == ["doorway/tb3/echo/status", "doorway/tb3/router/status"]
        # one row per service; a stopped one is MISSING and the exit is non-zero
        supervisor.rpc(run).supervisor.stopProcess("echo")
        res = doorway("status", "--run", str(run))
        rows = [line.split() for line in res.stdout.splitlines()[1:]]
        assert res.returncode == 1 and "missing echo" in res.stdout.splitlines()[0]
        assert [r[:2] for r in rows] == [["router", "alive"], ["echo", "MISSING"]]
    finally:
        sub.undeclare()
        live.undeclare()
        client.close()


def test_cli_help_and_rendered_programs(tmp_path):
    res = doorway("--help")
    for cmd in ("up", "down", "status", "state"):
        assert cmd in res.stdout
    progs = supervisor.programs()
    assert {p.name for p in progs} >= {"router", "sim_bridge", "perception", "anchors", "mapping",
                                        "scheduler", "navigator", "recorder"}
    assert all(p.runnable() for p in progs)
    conf = supervisor.render(tmp_path, [p for p in progs if p.name in ("router", "recorder")], "tb3")
    text = conf.read_text()
    assert "stopasgroup=true" in text and "killasgroup=true" in text and "chmod=0700" in text


def test_a_missing_module_is_a_start_up_error(tmp_path, monkeypatch, capsys):
    from services.runner.episode import EpisodeError, run_episode, start_stack
    from shared import cli
    from shared import config as cfg

    # A renamed module: before anything is written or started, one line naming it.
    renamed = supervisor.Program("recorder", "services.recorder_renamed", 50)
    assert not renamed.runnable()
    monkeypatch.setattr(supervisor, "programs", lambda path=None: [
        supervisor.Program("router", "shared.router", 10), renamed])
    run = tmp_path / "run"
    assert cli.main(["up", "--run-dir", str(run)]) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "recorder (services.recorder_renamed)" in err, err
    assert not run.exists()
    for start in (lambda: start_stack(cfg.load(None), run),
                  lambda: run_episode(cfg.load(None), run, progress=False)):
        with pytest.raises(EpisodeError, match=r"recorder \(services.recorder_renamed\)"):
            start()
        assert not run.exists()
    with pytest.raises(supervisor.MissingModule):
        supervisor.render(run, [renamed], "tb3")
