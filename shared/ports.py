"""Free loopback ports for stacks that start at the same moment on one host.

A stack's router binds its port only seconds after the port is chosen (supervisord starts
it). Two things may take the port meanwhile:

* another ``doorway run`` choosing at the same moment. So every port handed out here is
  written, under an exclusive lock, to a small file of this host's temporary folder and not
  handed out again for :data:`RESERVE_S`; a port a process holds is busy anyway
  (:func:`shared.supervisor.busy_endpoints`);
* any socket the kernel gives a port of its own: each service's listener
  (``tcp/127.0.0.1:0``) and each outgoing connection's local end. The kernel takes those from
  its ephemeral range (``/proc/sys/net/ipv4/ip_local_port_range``, 32768-60999 by default),
  so a port chosen there (as binding port 0 does) was once taken in those seconds and the
  router failed with "Address already in use". The ports handed out here lie outside that
  range, from :data:`LOWEST_PORT` up, where the kernel never hands one out by itself; only
  when the range leaves no room there is a port of the range handed out.
"""

from __future__ import annotations

import fcntl
import json
import os
import random
import socket
import tempfile
import time
from pathlib import Path

RESERVE_S = 300.0  # longer than any stack takes to start (start_stack waits 60 s)
# One file per user: a file another user created may not be writable.
RESERVATIONS = Path(tempfile.gettempdir()) / f"doorway-explorer-ports-{os.getuid()}.json"
MAX_TRIES = 64
EPHEMERAL_RANGE = Path("/proc/sys/net/ipv4/ip_local_port_range")
LINUX_DEFAULT_RANGE = (32768, 60999)
LOWEST_PORT = 20000  # below: well-known and registered ports other software on a host may use


def ephemeral_range(path: Path = EPHEMERAL_RANGE) -> tuple[int, int]:
    """The ports the kernel hands out by itself, ``(first, last)``; Linux's default where
    ``path`` is unreadable (another system) or damaged."""
    try:
        first, last = (int(v) for v in Path(path).read_text().split())
    except (OSError, ValueError):
        return LINUX_DEFAULT_RANGE
    return (first, last) if 1 <= first <= last <= 65535 else LINUX_DEFAULT_RANGE


def outside_range(first: int, last: int) -> list[range]:
    """The ports from :data:`LOWEST_PORT` to 65535 outside ``first..last``, as ranges (none
    when the kernel's range covers them all)."""
    return [r for r in (range(LOWEST_PORT, first), range(max(last + 1, LOWEST_PORT), 65536)) if len(r)]


def _bindable(host: str, port: int) -> bool:
    """Whether a TCP socket can bind ``host:port`` now (no listener, no connection on it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        try:
            s.bind((host, port))
        except OSError:
            return False
    return True


def _free_port(host: str) -> int:
    """A port free on ``host``: outside the kernel's ephemeral range where it leaves room
    (module docstring), else one the kernel names."""
    spans = outside_range(*ephemeral_range())
    if spans:
        pick = random.SystemRandom()  # stacks starting together must not try the same ports
        total = sum(len(r) for r in spans)
        for _ in range(MAX_TRIES):
            i = pick.randrange(total)
            port = spans[0][i] if i < len(spans[0]) else spans[1][i - len(spans[0])]
            if _bindable(host, port):
                return port
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def reserve_free_port(host: str = "127.0.0.1", path: Path = RESERVATIONS) -> int:
    """A TCP port of ``host`` that no process holds and nobody was handed in the last
    :data:`RESERVE_S` seconds; recorded as handed out now."""
    path = Path(path)
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o600)
    with os.fdopen(fd, "r+") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        try:
            held = {int(p): float(t) for p, t in json.loads(f.read() or "{}").items()}
        except (ValueError, TypeError, AttributeError):  # a damaged file is an empty one
            held = {}
        now = time.time()
        held = {p: t for p, t in held.items() if now - t < RESERVE_S}
        for _ in range(MAX_TRIES):
            port = _free_port(host)
            if port not in held:
                break
        else:
            raise RuntimeError(f"no free port on {host} after {MAX_TRIES} tries")
        held[port] = now
        f.seek(0)
        f.truncate()
        f.write(json.dumps({str(p): t for p, t in held.items()}))
        return port
