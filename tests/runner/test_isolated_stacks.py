"""Stacks side by side: every stack takes a free router port unless one is
named, records it in its run folder, and every command naming a folder talks to that folder's
stack; a folder without a live stack is one line and a non-zero exit. Real processes."""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import time

import pytest
import yaml
from stack_cli import doorway

from shared import config as cfg
from shared import ports as ports_mod
from shared.bus import BusParams, endpoint_port, resolve_router_port


# ----------------------------------------------------------------------------- cores
def test_a_port_handed_out_is_not_handed_out_again_until_its_reservation_expires(tmp_path, monkeypatch):
    offered = iter([5001, 5001, 5002, 5001])
    monkeypatch.setattr(ports_mod, "_free_port", lambda host: next(offered))
    book = tmp_path / "ports.json"
    assert ports_mod.reserve_free_port(path=book) == 5001
    assert ports_mod.reserve_free_port(path=book) == 5002  # 5001 was offered again, refused
    held = json.loads(book.read_text())
    assert sorted(held) == ["5001", "5002"]
    # an expired reservation is dropped: 5001 may be handed out again
    held["5001"] -= ports_mod.RESERVE_S + 1
    book.write_text(json.dumps(held))
    assert ports_mod.reserve_free_port(path=book) == 5001
    book.write_text("not json")  # a damaged book is an empty one
    monkeypatch.setattr(ports_mod, "_free_port", lambda host: 5003)
    assert ports_mod.reserve_free_port(path=book) == 5003


def test_the_real_kernel_ports_of_two_reservations_differ(tmp_path):
    book = tmp_path / "ports.json"
    a, b = (ports_mod.reserve_free_port(path=book) for _ in range(2))
    assert a != b and 1024 <= min(a, b) and max(a, b) <= 65535


def test_ports_are_chosen_outside_the_kernels_ephemeral_range(tmp_path, monkeypatch):
    rng = tmp_path / "ip_local_port_range"
    rng.write_text("32768\t60999\n")
    assert ports_mod.ephemeral_range(rng) == (32768, 60999)
    for bad in ("", "1 2 3", "60999 32768", "0 70000"):
        rng.write_text(bad)
        assert ports_mod.ephemeral_range(rng) == ports_mod.LINUX_DEFAULT_RANGE
    assert ports_mod.ephemeral_range(tmp_path / "missing") == ports_mod.LINUX_DEFAULT_RANGE
    assert ports_mod.outside_range(32768, 60999) == [range(20000, 32768), range(61000, 65536)]
    assert ports_mod.outside_range(10000, 40000) == [range(40001, 65536)]
    assert ports_mod.outside_range(1024, 65535) == []
    # The real kernel's range: a reserved port lies outside it.
    first, last = ports_mod.ephemeral_range()
    if ports_mod.outside_range(first, last):
        for _ in range(5):
            port = ports_mod.reserve_free_port(path=tmp_path / "book.json")
            assert not first <= port <= last and port >= ports_mod.LOWEST_PORT
    # A port something holds is passed over: of two, only the free one comes back.
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as held:
        held.bind(("127.0.0.1", 0))
        taken = held.getsockname()[1]
        free = taken + 1 if ports_mod._bindable("127.0.0.1", taken + 1) else taken - 1
        assert ports_mod._bindable("127.0.0.1", free) and not ports_mod._bindable("127.0.0.1", taken)
        monkeypatch.setattr(ports_mod, "outside_range", lambda a, b: [range(min(taken, free), max(taken, free) + 1)])
        assert {ports_mod._free_port("127.0.0.1") for _ in range(10)} == {free}
    # No room outside the range: the kernel names the port.
    monkeypatch.setattr(ports_mod, "outside_range", lambda a, b: [])
    assert ports_mod._bindable("127.0.0.1", ports_mod._free_port("127.0.0.1"))


def test_port_zero_is_resolved_once_for_router_and_connect_and_a_named_port_is_kept(monkeypatch):
    import shared.ports

    monkeypatch.setattr(shared.ports, "reserve_free_port", lambda: 43210)
    bus = BusParams()
    assert bus.router_port_auto and endpoint_port(bus.router_listen[0]) == 0
    got = resolve_router_port(bus)
    assert got.router_listen == ["tcp/127.0.0.1:43210"] and got.connect == ["tcp/127.0.0.1:43210"]
    assert got.listen == ["tcp/127.0.0.1:0"]  # a service's own listener stays ephemeral
    assert resolve_router_port(got) is got  # nothing left to choose
    assert resolve_router_port(bus, 7500).connect == ["tcp/127.0.0.1:7500"]
    named = BusParams(router_listen=["tcp/127.0.0.1:7447"], connect=["tcp/127.0.0.1:7447"])
    assert resolve_router_port(named) is named


def test_bad_endpoints_are_config_errors_and_port_zero_is_never_dialled():
    with pytest.raises(cfg.ConfigError, match="0..65535"):
        cfg.load(None, sets=["bus.connect=[tcp/127.0.0.1:70000]"])
    with pytest.raises(cfg.ConfigError, match="not a Zenoh endpoint"):
        cfg.load(None, sets=["bus.router_listen=[localhost]"])
    from shared.bus import zenoh_config

    with pytest.raises(ValueError, match="port 0"):
        zenoh_config(BusParams())


# ----------------------------------------------------------------------------- shells
@pytest.mark.parametrize("argv", [
    ["status", "--run", "{missing}"],
    ["state", "--run", "{missing}", "doorway/tb3/sim/status"],
    ["down", "--run", "{missing}"],
    ["map", "export", "--run", "{missing}", "--out", "{tmp}/m"],
    ["run", "--attach", "{missing}", "--window", "5", "--out", "{tmp}/ep"],
    ["status", "--run", "{dead}"],
    ["state", "--run", "{dead}", "doorway/tb3/sim/status"],
    ["down", "--run", "{dead}"],
    ["map", "export", "--run", "{dead}", "--out", "{tmp}/m"],
    ["run", "--attach", "{dead}", "--window", "5", "--out", "{tmp}/ep"],
])
def test_a_folder_without_a_live_stack_is_one_line_and_exit_1(tmp_path, argv):
    dead = tmp_path / "dead"  # a run folder whose stack has ended
    dead.mkdir()
    (dead / "config.yaml").write_text(cfg.load(None).to_yaml())
    names = {"missing": str(tmp_path / "nope"), "dead": str(dead), "tmp": str(tmp_path)}
    t0 = time.monotonic()
    res = doorway(*[a.format(**names) for a in argv], timeout=30)
    took = time.monotonic() - t0
    lines = res.stderr.strip().splitlines()
    assert res.returncode == 1, res.stdout + res.stderr
    assert len(lines) == 1 and lines[0].startswith("error: ")
    assert ("no run folder" in lines[0]) if "{missing}" in argv else ("no stack is running" in lines[0])
    assert took < 10.0
    assert not (tmp_path / "ep").exists() and not (tmp_path / "m").exists()


@pytest.mark.slow
def test_two_runs_started_at_the_same_moment_without_port_flags_both_finish(tmp_path):
    outs = [tmp_path / "a", tmp_path / "b"]
    procs = [subprocess.Popen([sys.executable, "-m", "shared.cli", "run", "--family", "compact",
                               "--seed", "3", "--window", "60", "--out", str(o)],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for o in outs]
    results = [p.communicate(timeout=600) for p in procs]
    for p, (out, err) in zip(procs, results):
        assert p.returncode == 0, (out + err)[-3000:]
    routers = [yaml.safe_load((o / "config.yaml").read_text())["bus"]["router_listen"] for o in outs]
    assert routers[0] != routers[1] and all(endpoint_port(r[0]) > 0 for r in routers)
    metrics = [json.loads((o / "metrics.json").read_text()) for o in outs]
    for o, m in zip(outs, metrics):
        assert m["normal_termination"] and not m["problems"] and m["sim_time_s"] > 0
        assert (o / "episode.mcap").stat().st_size > 0  # each stack's recorder wrote its own log


def test_an_attached_episode_goes_inside_the_stacks_folder_or_nowhere(tmp_path):
    run = tmp_path / "stack"
    up = doorway("up", "--only", "router", "--run-dir", str(run), timeout=60)
    try:
        assert up.returncode == 0, up.stdout + up.stderr
        conf = yaml.safe_load((run / "config.yaml").read_text())
        assert conf["run"]["out_root"] == str(run)  # what its services may write into
        res = doorway("run", "--attach", str(run), "--out", str(tmp_path / "elsewhere"),
                      "--window", "5", timeout=30)
        lines = res.stderr.strip().splitlines()
        assert res.returncode == 1 and len(lines) == 1, res.stderr
        assert "outside the stack's folder" in lines[0] and not (tmp_path / "elsewhere").exists()
    finally:
        doorway("down", "--run", str(run))
