"""The stack's Zenoh router: a Python session in router mode (there is no zenohd package here).

Every service connects to it on loopback by default; across hosts it is the one process the
others join. It is a :class:`~shared.service.Service` like the others, so it has a liveliness
token and answers ``status``. Run as ``python -m shared.router [--config FILE]``.
"""

from __future__ import annotations

from shared.service import Service, main


class RouterService(Service):
    NAME = "router"
    SECTION = "bus"
    SESSION_AS_ROUTER = True

    def status_extra(self) -> dict:
        return {"listen": list(self.bus.router_listen)}


if __name__ == "__main__":
    raise SystemExit(main(RouterService))
