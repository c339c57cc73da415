"""Opening Zenoh sessions from our configuration, never from Zenoh's own defaults.

Zenoh's defaults listen on every interface and scout by multicast. Ours (the plain profile):
a peer that listens on an ephemeral port of 127.0.0.1, connects to the stack's router on
127.0.0.1, and never scouts by multicast. The plain profile authenticates nobody, so it takes
loopback endpoints only; a deployment across hosts uses the secure profile
(``bus.security``, :mod:`shared.security`): every process a client of the router over mutual
TLS, the router holding an access-control list.
"""

from __future__ import annotations

import dataclasses
import ipaddress
import json
import logging
import math
import re
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import zenoh

from shared.params import param

TOPOLOGY = "doorway-explorer (docs/architecture.md Zenoh topology)"

log = logging.getLogger(__name__)

# Port 0 in the router's endpoints: a free loopback port, chosen when a stack starts
# (resolve_router_port) and written into its run folder's config.yaml, which every command
# naming that folder reads (docs/architecture.md "Run folders and ports").
AUTO_PORT = 0
_ENDPOINT = re.compile(r"^(tcp|udp|tls|quic)/(?:\[([0-9a-fA-F:.]+)\]|([^\s:/\[\]]+)):(\d+)(?:#.*)?$")
# Control queries (status, reset, finish, ...) and their replies (which take the query's QoS)
# travel on their own priority lane, ahead of any data flood in Zenoh's transmission queues
# (status within 100 ms under a flood: tests/shared/test_flood.py).
CONTROL_PRIORITY = zenoh.Priority.INTERACTIVE_HIGH
CONNECT_RETRY = {"period_init_ms": 100, "period_max_ms": 1000, "period_increase_factor": 2}
# A client session (the secure profile's mode) cannot open without its router: it tries for
# this long at a time, so that a service waiting for its router still sees its stop signal.
CLIENT_ATTEMPT_S = 1.0
CLI_IDENTITY = "cli"  # the identity of every session but a service's (shared.security.CLI)
LOOPBACK_NAMES = ("localhost",)


@dataclass(frozen=True)
class SecurityParams:
    """The secure profile (docs/architecture.md "Zenoh topology"; deploy/config/secure.yaml)."""

    enabled: bool = param(
        False, "the secure profile: every link mutual TLS (each process presents its own "
        "identity's certificate: its service name, `cli` for the command line and the runner), "
        "every process a client of the router, and the router's access-control list "
        "(shared.security.GRANTS); needs bus.mode client and tls/ endpoints", source=TOPOLOGY)
    certs_dir: str = param(
        "", "the folder `doorway certs` wrote (ca.pem, <identity>.pem, <identity>.key); a "
        "relative path is taken from the current directory when the configuration is loaded, so "
        "the run folder's config.yaml names it absolute (keys are never copied)", source=TOPOLOGY)
    connect_wait_s: float = param(
        20.0, "how long a client session waits for the router before a one-line error (a "
        "client cannot open without its router; a service waits until it is there)",
        source=TOPOLOGY)
    count_denials: bool = param(
        True, "the router counts what its access-control list denies, by identity, message and "
        "key (its status, `doorway status`), from Zenoh's trace of every decision of the list, "
        "which it reads from its own output", source=TOPOLOGY)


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
        "tests/shared/test_flood.py)", source=f"{TOPOLOGY}; eclipse-zenoh/zenoh#2787")
    block_when_congested: bool = param(
        True, "a service's publication waits for room in a link's transmission queue (Zenoh's "
        "congestion control block, up to 5 s before the link is closed) instead of being "
        "dropped after 1 ms: with drop, 13 of an episode's 1201 map/semantic grids never reached "
        "the recorder, uncounted", source=TOPOLOGY)
    prefix: str = param("doorway", "first chunk of every key expression")
    robot: str = param("tb3", "robot namespace: one stack per robot name")
    router_listen: list = param(
        [f"tcp/127.0.0.1:{AUTO_PORT}"], "endpoints the stack's router listens on; port 0: a free "
        "loopback port chosen when the stack starts (--router-port names one)")
    security: SecurityParams = param(SecurityParams(), "the secure profile (off: the plain "
                                     "profile, loopback only)")

    def __post_init__(self) -> None:
        for name in ("listen", "connect", "router_listen"):
            for ep in getattr(self, name):
                port = endpoint_port(ep)
                if port is not None and not 0 <= port <= 65535:
                    raise ValueError(f"bus.{name}: port of {ep!r} must be in 0..65535")
        if not self.security.enabled:
            for name in ("listen", "connect", "router_listen"):
                for ep in getattr(self, name):
                    if not is_loopback(ep):
                        raise ValueError(
                            f"bus.{name}: {ep} is not a loopback address, and the plain profile "
                            "authenticates no one (anyone reaching it could drive the robot): use "
                            "the secure profile (`doorway certs --out certs`, then --config "
                            "deploy/config/secure.yaml), or a 127.0.0.1 endpoint")
            return
        if self.mode != "client":
            raise ValueError(f"bus.security needs bus.mode client, not {self.mode!r}: a peer links "
                             "to other peers directly, past the router's access-control list")
        for name in ("connect", "router_listen"):
            for ep in getattr(self, name):
                if not str(ep).startswith("tls/"):
                    raise ValueError(f"bus.{name}: {ep} is not a tls/ endpoint, and the secure "
                                     "profile links over mutual TLS only")
        certs = self.security.certs_dir
        if not certs:
            raise ValueError("bus.security.certs_dir is empty: name the folder `doorway certs "
                             "--out DIR` wrote")
        # Resolved once, where the configuration is loaded: the run folder's config.yaml then
        # names the folder for every process, whatever its working directory.
        resolved = str(Path(certs).expanduser().resolve())
        if resolved != certs:
            object.__setattr__(self, "security", dataclasses.replace(self.security, certs_dir=resolved))
        if not (Path(resolved) / "ca.pem").is_file():
            raise ValueError(f"bus.security.certs_dir {resolved} has no ca.pem: `doorway certs "
                             f"--out {resolved}` makes the CA and every identity's certificate")

    @property
    def router_port_auto(self) -> bool:
        """Whether the router's port is still to be chosen (an endpoint with port 0)."""
        return any(endpoint_port(ep) == AUTO_PORT for ep in self.router_listen)

    def with_router_port(self, port: int) -> BusParams:
        """The same settings with the router (listen and connect) on another loopback port
        (over TLS in the secure profile)."""
        ep = [f"{'tls' if self.security.enabled else 'tcp'}/127.0.0.1:{port}"]
        return dataclasses.replace(self, connect=ep, router_listen=ep)


def split_endpoint(endpoint: str) -> tuple[str, str, int] | None:
    """``(protocol, host, port)`` of a ``tcp/HOST:PORT`` (udp, tls, quic; ``[v6]`` hosts,
    ``#`` options) endpoint; None for kinds without a network address and port (unix sockets,
    vsock, serial, ws). Raises ValueError for a string that is not an endpoint at all."""
    ep = str(endpoint)
    if ep.startswith(("unixsock-stream/", "unixpipe/", "vsock/", "serial/", "ws/")):
        return None
    m = _ENDPOINT.match(ep)
    if m is None:
        raise ValueError(f"not a Zenoh endpoint: {ep!r} (expected e.g. tcp/127.0.0.1:7447)")
    return m.group(1), m.group(2) or m.group(3), int(m.group(4))


def is_loopback(endpoint: str) -> bool:
    """Whether ``endpoint`` stays on this host: a tcp/udp/tls/quic endpoint on 127.0.0.0/8,
    ::1 or ``localhost``, or a kind without a network address (unix sockets). Any other name
    or address (0.0.0.0 included) may be reached from elsewhere."""
    ep = str(endpoint)
    if ep.startswith(("unixsock-stream/", "unixpipe/")):
        return True
    parts = split_endpoint(ep)
    if parts is None:  # vsock, serial, ws: they leave this host
        return False
    host = parts[1]
    if host.lower() in LOOPBACK_NAMES:
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def endpoint_port(endpoint: str) -> int | None:
    """The port of a ``tcp/HOST:PORT`` (udp, tls, quic) endpoint (:func:`split_endpoint`);
    None for other kinds."""
    parts = split_endpoint(endpoint)
    return None if parts is None else parts[2]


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


def zenoh_config(bus: BusParams, *, as_router: bool = False,
                 identity: str = CLI_IDENTITY) -> zenoh.Config:
    """The Zenoh configuration for a service session, or for the router with ``as_router``;
    in the secure profile with the certificate of ``identity`` (a service's name, else the
    CLI's), ``ValueError`` (one line) where it is missing."""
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
    if bus.security.enabled:
        from shared.security import zenoh_settings

        for path, value in zenoh_settings(bus.prefix, bus.robot, bus.security.certs_dir, identity,
                                          as_router).items():
            conf.insert_json5(path, json.dumps(value))
    return conf


def open_session(
    bus: BusParams, *, as_router: bool = False, identity: str = CLI_IDENTITY, wait_s: float = 2.0,
    settle_s: float = 0.0, router_wait_s: float | None = None, stop: threading.Event | None = None,
) -> zenoh.Session:
    """Open a session configured by ``bus`` (as ``identity`` in the secure profile); the
    caller must ``close()`` it.

    ``zenoh.open`` returns before the connection to the router exists, and a query sent in
    that window finds nothing; so wait up to ``wait_s`` until some router or peer is linked.
    Even then the router's declarations (queryables, liveliness tokens) arrive a moment later:
    a session opened to query at once passes ``settle_s`` to wait for them. A client session
    (the secure profile) does not open at all without its router: it waits for it
    ``router_wait_s`` (default ``bus.security.connect_wait_s``; a service waits forever) or
    until ``stop`` is set, and then raises :class:`shared.supervisor.NoStack` (one line).
    """
    log.debug("opening zenoh session mode=%s listen=%s connect=%s", bus.mode, bus.listen, bus.connect)
    conf = zenoh_config(bus, as_router=as_router, identity=identity)
    if not as_router and bus.mode == "client" and bus.connect:
        wait = bus.security.connect_wait_s if router_wait_s is None else router_wait_s
        session = _open_client(conf, bus, wait, stop)
        if settle_s > 0:
            time.sleep(settle_s)
        return session
    session = zenoh.open(conf)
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


def _open_client(conf: zenoh.Config, bus: BusParams, wait_s: float,
                 stop: threading.Event | None) -> zenoh.Session:
    """A client session, tried :data:`CLIENT_ATTEMPT_S` at a time until its router answers,
    ``wait_s`` has passed or ``stop`` is set (then :class:`shared.supervisor.NoStack`)."""
    deadline = time.monotonic() + wait_s
    while True:
        left = deadline - time.monotonic()
        attempt = CLIENT_ATTEMPT_S if math.isinf(left) else max(0.1, min(CLIENT_ATTEMPT_S, left))
        conf.insert_json5("connect/timeout_ms", json.dumps(int(attempt * 1000)))
        try:
            return zenoh.open(conf)
        except zenoh.ZError as exc:
            reason = str(exc).split(" at ", 1)[0]
        if (stop is not None and stop.is_set()) or time.monotonic() >= deadline:
            from shared.supervisor import NoStack

            why = "stopped" if stop is not None and stop.is_set() else f"within {wait_s:g} s"
            raise NoStack(f"no router answered at {', '.join(bus.connect)} {why} ({reason}); a "
                          "client session cannot open without one: is the stack up, this "
                          "identity's certificate of the router's CA, and that address in the "
                          "router's certificate (`doorway certs --router-address`)?")
        log.info("no router at %s yet (%s); trying again", bus.connect, reason)
