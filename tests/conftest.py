"""Fixtures shared by the whole suite."""

from __future__ import annotations

import pytest
from bus_helpers import free_tcp_port


@pytest.fixture
def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago (for a test's own router)."""
    return free_tcp_port()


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
