"""The stack's Zenoh router: a Python session in router mode (there is no zenohd package here).

Every service connects to it on loopback by default; across hosts it is the one process the
others join, and in the secure profile it holds the access-control list of
:mod:`shared.security` (built into its Zenoh configuration by :func:`shared.bus.zenoh_config`)
and counts what the list denies (:mod:`shared.acl_denials`, from Zenoh's trace of its
decisions, which this process reads from its own standard output). It is a
:class:`~shared.service.Service` like the others, so it has a liveliness token and answers
``status``. Run as ``python -m shared.router [--config FILE]``.
"""

from __future__ import annotations

import logging
import os
import sys
import threading

from shared.acl_denials import ACL_TARGET, DenialCounter
from shared.service import Service, main

log = logging.getLogger(__name__)


def trace_acl_decisions(on_line) -> None:
    """Turn on Zenoh's log of this process with the access-control list's decisions, and send
    every line of it to ``on_line(text) -> bool`` on a thread of its own; a line it does not
    take (False) goes on to standard output. Once per process, before its session opens: Zenoh
    writes its log to file descriptor 1 only, so that becomes a pipe read here, and Python's
    own ``sys.stdout`` moves to a copy of the original descriptor."""
    import zenoh

    os.environ["RUST_LOG"] = f"{os.environ.get('RUST_LOG') or 'warn'},{ACL_TARGET}=trace"
    os.environ.setdefault("NO_COLOR", "1")  # plain lines in the router's log file
    read_fd, write_fd = os.pipe()
    sys.stdout.flush()
    out_fd = os.dup(1)
    os.dup2(write_fd, 1)
    os.close(write_fd)
    sys.stdout = open(out_fd, "w", buffering=1, closefd=False)  # noqa: SIM115 - for the process

    def pump() -> None:
        with os.fdopen(read_fd, "rb") as pipe:
            for raw in pipe:
                try:
                    taken = on_line(raw.decode("utf-8", "replace"))
                except Exception:  # a line the counter cannot read must not stop the log
                    log.exception("router: could not read a line of Zenoh's log")
                    taken = False
                if not taken:
                    os.write(out_fd, raw)

    threading.Thread(target=pump, name="zenoh-log", daemon=True).start()
    zenoh.try_init_log_from_env()  # RUST_LOG, as set above


class RouterService(Service):
    NAME = "router"
    SECTION = "bus"
    SESSION_AS_ROUTER = True
    _denials: DenialCounter | None = None  # the secure profile's, when it counts denials

    def run(self) -> int:
        sec = self.bus.security
        if sec.enabled and sec.count_denials:
            self._denials = DenialCounter()
            self._denials_lock = threading.Lock()  # the log's thread feeds, status reads
            trace_acl_decisions(self._on_zenoh_line)
        return super().run()

    def _on_zenoh_line(self, line: str) -> bool:
        with self._denials_lock:
            kind = self._denials.feed(line)
            first = bool(kind) and self._denials.by_kind[kind] == 1
        if kind is False:
            return False
        if first:  # the first of its kind is worth a line; the rest a count
            identity, message, key = kind
            log.warning("router: access-control list denied %s: %s on %s (counted in `doorway "
                        "status`; shared.security.GRANTS says who may do what)", identity, message, key)
        return True

    def status_extra(self) -> dict:
        sec = self.bus.security
        if not sec.enabled:
            return {"listen": list(self.bus.router_listen), "security": {"profile": "plain"}}
        from shared.security import GRANTS

        security = {"profile": "secure", "certs_dir": sec.certs_dir, "identities": list(GRANTS),
                    "default_permission": "deny"}
        if self._denials is not None:
            with self._denials_lock:
                security["denied"] = self._denials.snapshot()
        return {"listen": list(self.bus.router_listen), "security": security}


if __name__ == "__main__":
    raise SystemExit(main(RouterService))
