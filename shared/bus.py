"""Opening Zenoh sessions from our configuration, never from Zenoh's own defaults.

Zenoh's defaults listen on every interface and scout by multicast. Ours: a peer that listens
on an ephemeral port of 127.0.0.1, connects to the stack's router on 127.0.0.1, and never
scouts by multicast. A deployment across hosts overrides ``mode``, ``listen`` and ``connect``.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import re
import time
from dataclasses import dataclass

import zenoh

from shared.params import param

log = logging.getLogger(__name__)

# Port 0 in the router's endpoints: a free loopback port, chosen when a stack starts
# (resolve_router_port) and written into its run folder's config.yaml, which every command
# naming that folder reads (docs/architecture.md "Run folders and ports").
AUTO_PORT = 0
_ENDPOINT = re.compile(r"^(?:tcp|udp|tls|quic)/(?:\[[0-9a-fA-F:.]+\]|[^\s:/\[\]]+):(\d+)(?:#.*)?$")
# Control queries (status, reset, finish, ...) and their replies (which take the query's QoS)
# travel on their own priority lane, ahead of any data flood in Zenoh's transmission queues
# (issue 13: status within 100 ms under a flood; tests/shared/test_flood.py).
CONTROL_PRIORITY = zenoh.Priority.INTERACTIVE_HIGH
CONNECT_RETRY = {"period_init_ms": 100, "period_max_ms": 1000, "period_increase_factor": 2}


@dataclass(frozen=True)
class BusParams:
    """How a process joins the Zenoh network."""

    mode: str = param("peer", "Zenoh mode: peer, client or router")
    listen: list = param(["tcp/127.0.0.1:0"], "endpoints this session listens on")
    connect: list = param(
        [f"tcp/127.0.0.1:{AUTO_PORT}"], "endpoints this session connects to (the router); port 0 "
        "is the router's, chosen when the stack starts")
    multicast_scouting: bool = param(False, "scout for peers by UDP multicast")
    gossip_scouting: bool = param(
        True, "let peers learn of each other through the router and link directly (off, peers "
        "do not see each other's liveliness tokens through the router)")
    shared_memory: bool = param(
        False, "Zenoh's shared-memory transport between processes of one host (off: every "
        "receiver kept each sending process's 16 MB pool mapped and locked after that process "
        "exited, so every restart of a service cost every other process 17 MB for good; "
        "tests/shared/test_flood.py)", source="issue 13; zenoh issue 2787")
    block_when_congested: bool = param(
        True, "a service's publication waits for room in a link's transmission queue (Zenoh's "
        "congestion control block, up to 5 s before the link is closed) instead of being "
        "dropped after 1 ms: with drop, 13 of an episode's 1201 map/semantic grids never reached "
        "the recorder, uncounted", source="issue 13")
    prefix: str = param("doorway", "first chunk of every key expression")
    robot: str = param("tb3", "robot namespace: one stack per robot name")
    router_listen: list = param(
        [f"tcp/127.0.0.1:{AUTO_PORT}"], "endpoints the stack's router listens on; port 0: a free "
        "loopback port chosen when the stack starts (--router-port names one)")

    def __post_init__(self) -> None:
        for name in ("listen", "connect", "router_listen"):
            for ep in getattr(self, name):
                port = endpoint_port(ep)
                if port is not None and not 0 <= port <= 65535:
                    raise ValueError(f"bus.{name}: port of {ep!r} must be in 0..65535")

    @property
    def router_port_auto(self) -> bool:
        """Whether the router's port is still to be chosen (an endpoint with port 0)."""
        return any(endpoint_port(ep) == AUTO_PORT for ep in self.router_listen)

    def with_router_port(self, port: int) -> BusParams:
        """The same settings with the router (listen and connect) on another loopback port."""
        ep = [f"tcp/127.0.0.1:{port}"]
        return dataclasses.replace(self, connect=ep, router_listen=ep)


def endpoint_port(endpoint: str) -> int | None:
    """The port of a ``tcp/HOST:PORT`` (udp, tls, quic) endpoint; None for other kinds.
    Raises ValueError for a string that is not an endpoint at all."""
    ep = str(endpoint)
    if ep.startswith(("unixsock-stream/", "unixpipe/", "vsock/", "serial/", "ws/")):
        return None
    m = _ENDPOINT.match(ep)
    if m is None:
        raise ValueError(f"not a Zenoh endpoint: {ep!r} (expected e.g. tcp/127.0.0.1:7447)")
    return int(m.group(1))


def resolve_router_port(bus: BusParams, port: int | None = None) -> BusParams:
    """``bus`` with its router on loopback ``port`` (``--router-port``); without one, every
    router endpoint with port 0 (and the connect endpoints with port 0) on one free port of
    this host (:func:`shared.ports.reserve_free_port`); else ``bus`` itself."""
    if port is not None:
        return bus.with_router_port(port)
    if not bus.router_port_auto:
        return bus
    from shared.ports import reserve_free_port

    chosen = reserve_free_port()

    def fill(eps: list) -> list:
        return [re.sub(r":0(?=$|#)", f":{chosen}", str(ep)) if endpoint_port(ep) == AUTO_PORT
                else ep for ep in eps]

    return dataclasses.replace(bus, router_listen=fill(bus.router_listen),
                               connect=fill(bus.connect))


def zenoh_config(bus: BusParams, *, as_router: bool = False) -> zenoh.Config:
    """The Zenoh configuration for a service session, or for the router with ``as_router``."""
    if bus.mode not in ("peer", "client", "router"):
        raise ValueError(f"bus.mode must be peer, client or router, not {bus.mode!r}")
    conf = zenoh.Config()
    mode = "router" if as_router else bus.mode
    eps = bus.router_listen if as_router else bus.connect
    if any(endpoint_port(ep) == AUTO_PORT for ep in eps):
        raise ValueError(f"bus.{'router_listen' if as_router else 'connect'} has port 0, which "
                         "only a starting stack resolves: run it under `doorway up`, or name "
                         "the router's port")
    conf.insert_json5("mode", json.dumps(mode))
    listen = bus.router_listen if as_router else bus.listen
    connect = [] if as_router else bus.connect
    if mode == "client":
        listen = []
    conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
    conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
    conf.insert_json5("scouting/multicast/enabled", json.dumps(bool(bus.multicast_scouting)))
    conf.insert_json5("scouting/gossip/enabled", json.dumps(bool(bus.gossip_scouting)))
    conf.insert_json5("transport/shared_memory/enabled", json.dumps(bool(bus.shared_memory)))
    # Processes start together under the supervisor, and the router may restart: retry the
    # connection soon and often rather than Zenoh's default back-off of seconds.
    conf.insert_json5("connect/retry", json.dumps(CONNECT_RETRY))
    return conf


def open_session(
    bus: BusParams, *, as_router: bool = False, wait_s: float = 2.0, settle_s: float = 0.0
) -> zenoh.Session:
    """Open a session configured by ``bus``; the caller must ``close()`` it.

    ``zenoh.open`` returns before the connection to the router exists, and a query sent in
    that window finds nothing; so wait up to ``wait_s`` until some router or peer is linked.
    Even then the router's declarations (queryables, liveliness tokens) arrive a moment later:
    a session opened to query at once passes ``settle_s`` to wait for them.
    """
    log.debug("opening zenoh session mode=%s listen=%s connect=%s", bus.mode, bus.listen, bus.connect)
    session = zenoh.open(zenoh_config(bus, as_router=as_router))
    if as_router or not bus.connect:
        return session
    deadline = time.monotonic() + wait_s
    while time.monotonic() < deadline:
        info = session.info
        if list(info.routers_zid()) or list(info.peers_zid()):
            break
        time.sleep(0.005)
    else:
        log.info("no router or peer reachable at %s yet; continuing", bus.connect)
    if settle_s > 0:
        time.sleep(settle_s)
    return session
