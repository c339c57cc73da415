"""Fixtures shared by the whole suite."""

from __future__ import annotations

import socket

import numpy as np
import pytest


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago (for a test's own router)."""
    return _free_port()


class LoopbackStack:
    """A router and some services, each on its own thread, plus a client session."""

    def __init__(self, port: int):
        from shared.bus import BusParams
        from shared.router import RouterService

        self.bus = BusParams().with_router_port(port)
        self.services = []
        self.threads = []
        self.client = None
        self.add(RouterService(self.bus, self.bus))

    def add(self, service):
        import threading
        import time

        t = threading.Thread(target=service.run, daemon=True, name=service.NAME)
        t.start()
        self.services.append(service)
        self.threads.append(t)
        deadline = time.monotonic() + 10
        while service.session is None and time.monotonic() < deadline:
            time.sleep(0.01)
        return service

    def connect(self):
        from shared.bus import open_session

        self.client = open_session(self.bus, settle_s=0.3)
        return self.client

    def query(self, key: str, payload: dict | None = None, timeout: float = 5.0):
        import json

        body = json.dumps(payload).encode() if payload is not None else None
        replies = list(self.client.get(key, payload=body, timeout=timeout))
        assert len(replies) == 1, f"{len(replies)} replies for {key}"
        r = replies[0]
        if r.ok is None:
            raise AssertionError(f"{key} answered an error: {r.err.payload.to_bytes()!r}")
        return json.loads(r.ok.payload.to_bytes())

    def close(self):
        if self.client is not None:
            self.client.close()
        for s in reversed(self.services):
            s.stop()
        for t in self.threads:
            t.join(timeout=5)
        assert not any(t.is_alive() for t in self.threads), "a service did not stop"


@pytest.fixture
def loopback(free_port):
    """Start services on loopback with ``loopback.add(service)``; all stopped at the end."""
    stack = LoopbackStack(free_port)
    yield stack
    stack.close()


class Collector:
    """Decoded messages of one topic, in arrival order."""

    def __init__(self, session, key: str, msg_type):
        import threading

        from shared.schema import decode

        self.items = []
        self._cond = threading.Condition()

        def on_sample(sample):
            with self._cond:
                self.items.append(decode(sample.payload.to_bytes(), msg_type))
                self._cond.notify_all()

        self.sub = session.declare_subscriber(key, on_sample)

    def wait(self, n: int, timeout: float = 10.0):
        with self._cond:
            assert self._cond.wait_for(lambda: len(self.items) >= n, timeout), (
                f"got {len(self.items)} of {n} messages")
        return self.items

    def close(self):
        self.sub.undeclare()


def rect_room_scan(pose, bounds, beams=360, angle_min=-np.pi, range_max=3.5):
    """Exact lidar ranges float32 ``(beams,)`` from ``pose`` (x, y, yaw) to the walls of the
    rectangle ``bounds`` (x0, y0, x1, y1); beams at or past ``range_max`` read +inf."""
    x0, y0, x1, y1 = bounds
    x, y, yaw = pose
    a = yaw + angle_min + (2 * np.pi / beams) * np.arange(beams)
    c, s = np.cos(a), np.sin(a)
    with np.errstate(divide="ignore"):
        tx = np.where(c > 0, (x1 - x) / c, np.where(c < 0, (x0 - x) / c, np.inf))
        ty = np.where(s > 0, (y1 - y) / s, np.where(s < 0, (y0 - y) / s, np.inf))
    r = np.minimum(tx, ty)
    return np.where(r >= range_max, np.inf, r).astype(np.float32)
