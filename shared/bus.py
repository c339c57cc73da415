"""Opening Zenoh sessions from our configuration, never from Zenoh's own defaults.

Zenoh's defaults listen on every interface and scout by multicast. Ours: a peer that listens
on an ephemeral port of 127.0.0.1, connects to the stack's router on 127.0.0.1, and never
scouts by multicast. A deployment across hosts overrides ``mode``, ``listen`` and ``connect``.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import time
from dataclasses import dataclass

import zenoh

from shared.params import param

log = logging.getLogger(__name__)

DEFAULT_ROUTER_PORT = 7447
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
        [f"tcp/127.0.0.1:{DEFAULT_ROUTER_PORT}"], "endpoints this session connects to (the router)"
    )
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
        [f"tcp/127.0.0.1:{DEFAULT_ROUTER_PORT}"], "endpoints the stack's router listens on"
    )

    def with_router_port(self, port: int) -> BusParams:
        """The same settings with the router (listen and connect) on another loopback port."""
        ep = [f"tcp/127.0.0.1:{port}"]
        return dataclasses.replace(self, connect=ep, router_listen=ep)


def zenoh_config(bus: BusParams, *, as_router: bool = False) -> zenoh.Config:
    """The Zenoh configuration for a service session, or for the router with ``as_router``."""
    if bus.mode not in ("peer", "client", "router"):
        raise ValueError(f"bus.mode must be peer, client or router, not {bus.mode!r}")
    conf = zenoh.Config()
    mode = "router" if as_router else bus.mode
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
