"""The Service base over real Zenoh on loopback: a router and the echo service in threads."""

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

from shared.bus import BusParams, open_session
from shared.echo import EchoParams, EchoService
from shared.messages import CmdVel, Header, Ping, Pong, SimFrame
from shared.router import RouterService
from shared.schema import decode, encode
from shared.service import Service


@pytest.fixture
def stack(free_port):
    bus = BusParams().with_router_port(free_port)
    services = [RouterService(bus, bus), EchoService(EchoParams(), bus)]
    threads = [threading.Thread(target=s.run, daemon=True) for s in services]
    for t in threads:
        t.start()
        time.sleep(0.2)
    client = open_session(bus, settle_s=0.3)
    yield bus, client, services[1]
    client.close()
    for s in reversed(services):
        s.stop()
    for t in threads:
        t.join(timeout=3)
        assert not t.is_alive()


def get_json(client, key, payload=None):
    replies = list(client.get(key, payload=payload, timeout=3.0))
    assert len(replies) == 1
    r = replies[0]
    return (json.loads(r.ok.payload.to_bytes()), None) if r.ok else (None, json.loads(r.err.payload.to_bytes()))


def test_ping_pong_rejections_and_status(stack):
    bus, client, echo = stack
    pongs = []
    sub = client.declare_subscriber("doorway/tb3/demo/pong", lambda s: pongs.append(decode(s.payload.to_bytes(), Pong)))
    time.sleep(0.2)
    data = np.arange(100, dtype=np.uint8)
    for i in range(20):
        client.put("doorway/tb3/demo/ping", encode(Ping(header=Header(tick=i), seq=i, data=data)))
    client.put("doorway/tb3/demo/ping", b"\xc1 not msgpack")
    client.put("doorway/tb3/demo/ping", encode(CmdVel(header=Header(), v_mps=0.1, w_rps=0.0)))
    deadline = time.monotonic() + 5
    while len(pongs) < 20 and time.monotonic() < deadline:
        time.sleep(0.02)
    sub.undeclare()
    assert [p.seq for p in pongs] == list(range(20))
    assert all(np.array_equal(p.data, data) for p in pongs)
    status, err = get_json(client, "doorway/tb3/echo/status")
    assert err is None
    assert status["received"] == {"demo/ping": 20} and status["echoed"] == 20
    assert status["rejected"] == {"malformed": 1, "wrong_schema": 1}
    assert status["last_tick"] == 19 and status["handler_errors"] == 0


def test_bad_query_payload_gets_an_error_and_the_service_survives(stack):
    _, client, echo = stack
    value, err = get_json(client, "doorway/tb3/echo/reset", payload=b"{not json")
    assert value is None and "error" in err
    value, err = get_json(client, "doorway/tb3/echo/reset", payload=b"{}")
    assert value == {"reset": True}
    # an episode id every message would carry: a string, bounded
    for bad in (b'{"episode": 42}', b'{"episode": "' + b"x" * 201 + b'"}'):
        value, err = get_json(client, "doorway/tb3/echo/reset", payload=bad)
        assert value is None and "at most 200 characters" in err["error"]
    config, _ = get_json(client, "doorway/tb3/echo/config")
    assert config == {"echo": {"reply": True}}
    assert get_json(client, "doorway/tb3/echo/status")[0]["handler_errors"] == 3


def test_sigterm_stops_within_two_seconds(free_port):
    bus = BusParams().with_router_port(free_port)
    ep = f"tcp/127.0.0.1:{free_port}"
    sets = ["--set", f"bus.connect=[{ep}]", "--set", f"bus.router_listen=[{ep}]"]
    router = RouterService(bus, bus)
    t = threading.Thread(target=router.run, daemon=True)
    t.start()
    proc = subprocess.Popen([sys.executable, "-m", "shared.echo", *sets], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    try:
        client = open_session(bus, settle_s=0.1)
        deadline = time.monotonic() + 20
        alive = []
        while not alive and time.monotonic() < deadline:
            alive = [r for r in client.liveliness().get("doorway/tb3/echo/alive", timeout=0.5) if r.ok]
            time.sleep(0.1)
        assert alive, "echo never came alive"
        t0 = time.monotonic()
        os.kill(proc.pid, signal.SIGTERM)
        rc = proc.wait(timeout=5)
        assert time.monotonic() - t0 < 2.0 and rc == 0
        assert "echo stopped" in proc.stdout.read()
        client.close()
    finally:
        if proc.poll() is None:
            proc.kill()
        router.stop()
        t.join(3)


class _Probe(Service):
    """Takes sim/frame and demo/ping and keeps the ticks its handlers saw."""

    NAME = "probe"

    def setup(self) -> None:
        self.frames: list[int] = []
        self.pings: list[int] = []
        self.subscribe("sim/frame", SimFrame, lambda m: self.frames.append(m.header.tick))
        self.subscribe("demo/ping", Ping, lambda m: self.pings.append(m.header.tick))


def _frame(tick: int, robot: str = "tb3") -> bytes:
    return encode(SimFrame(header=Header(tick=tick, robot=robot), pose_xyyaw=np.zeros(3),
                           odom_xyyaw=np.zeros(3), velocity_vw=np.zeros(2),
                           scan_m=np.full(360, np.inf, np.float32)))


def test_forged_ticks_and_other_robots_are_refused_and_only_frames_move_the_horizon(loopback):
    probe = loopback.add(_Probe(EchoParams(), loopback.bus))
    client = loopback.connect()
    status = lambda: loopback.query("doorway/tb3/probe/status")  # noqa: E731

    def settle(cond):
        deadline = time.monotonic() + 5
        while not cond(status()) and time.monotonic() < deadline:
            time.sleep(0.05)
        return status()

    def handled(st):
        return sum(st["received"].values()) + sum(st["rejected"].values())

    def send(frames=(), pings=(), robot="tb3"):
        before = handled(status())
        for t in frames:
            client.put("doorway/tb3/sim/frame", _frame(t, robot))
        for t in pings:
            client.put("doorway/tb3/demo/ping", encode(Ping(header=Header(tick=t), seq=t,
                                                                  data=np.zeros(0, np.uint8))))
        return settle(lambda st: handled(st) >= before + len(frames) + len(pings))

    send(frames=range(5))
    st = send(frames=[10**9])  # one forged frame, far ahead: refused
    assert st["rejected"] == {"future_tick": 1} and st["tick_horizon"]["newest_frame"] == 4
    st = send(pings=[4 + 64, 4 + 65])  # the window of run.tick_horizon_ticks (64) past frame 4
    assert st["rejected"] == {"future_tick": 2}
    send(frames=range(5, 10))  # honest frames go on as if nothing had happened
    st = send(frames=[10], robot="other")
    assert st["rejected"] == {"future_tick": 2, "wrong_robot": 1}
    # a real jump of the sim (frames lost while stopped): taken at the third frame in a row
    st = send(frames=[500, 501, 502])
    assert st["rejected"] == {"future_tick": 4, "wrong_robot": 1}
    assert st["tick_horizon"] == {"newest_frame": 502, "limit": 566, "refused": 4, "jumps": 1}
    assert probe.frames == [*range(10), 502] and probe.pings == [68]
    assert st["received"] == {"sim/frame": 11, "demo/ping": 1}


def test_a_service_without_frame_inputs_follows_the_frames_for_its_horizon(stack):
    # The echo takes only demo/ping (as the anchors take only perception's output): the base
    # class subscribes sim/frame for the horizon, so ticks past the first window still pass.
    _, client, echo = stack
    pongs = []
    sub = client.declare_subscriber("doorway/tb3/demo/pong", lambda s: pongs.append(decode(s.payload.to_bytes(), Pong)))
    time.sleep(0.2)
    empty = np.zeros(0, np.uint8)
    client.put("doorway/tb3/demo/ping", encode(Ping(header=Header(tick=100), seq=1, data=empty)))
    # Zenoh keeps no order between keys: the frames go only once the first ping is refused.
    deadline = time.monotonic() + 5
    while get_json(client, "doorway/tb3/echo/status")[0]["rejected"].get("future_tick", 0) < 1 \
            and time.monotonic() < deadline:
        time.sleep(0.02)
    for t in range(0, 61):
        client.put("doorway/tb3/sim/frame", _frame(t))
    deadline = time.monotonic() + 5
    while get_json(client, "doorway/tb3/echo/status")[0]["tick_horizon"]["newest_frame"] < 60 \
            and time.monotonic() < deadline:
        time.sleep(0.05)
    client.put("doorway/tb3/demo/ping", encode(Ping(header=Header(tick=100), seq=2, data=empty)))
    deadline = time.monotonic() + 5
    while not pongs and time.monotonic() < deadline:
        time.sleep(0.02)
    sub.undeclare()
    assert [p.seq for p in pongs] == [2]  # tick 100 refused before frame 36, taken after
    st = get_json(client, "doorway/tb3/echo/status")[0]
    assert st["rejected"] == {"future_tick": 1} and st["received"]["sim/frame"] == 61
