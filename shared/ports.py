"""Free loopback ports for stacks that start at the same moment on one host.

The kernel names a free port when a socket binds port 0, but the stack's router binds it only
seconds later (supervisord starts it), and meanwhile another ``doorway run`` may be handed
the same number. So every port handed out here is written, under an exclusive lock, to a small
file of this host's temporary folder and not handed out again for :data:`RESERVE_S`; a port a
process holds is busy anyway (:func:`shared.supervisor.busy_endpoints`).
"""

from __future__ import annotations

import fcntl
import json
import os
import socket
import tempfile
import time
from pathlib import Path

RESERVE_S = 300.0  # longer than any stack takes to start (start_stack waits 60 s)
# One file per user: a file another user created may not be writable.
RESERVATIONS = Path(tempfile.gettempdir()) / f"doorway-explorer-ports-{os.getuid()}.json"
MAX_TRIES = 64


def _kernel_free_port(host: str) -> int:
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
            port = _kernel_free_port(host)
            if port not in held:
                break
        else:
            raise RuntimeError(f"no free port on {host} after {MAX_TRIES} tries")
        held[port] = now
        f.seek(0)
        f.truncate()
        f.write(json.dumps({str(p): t for p, t in held.items()}))
        return port
