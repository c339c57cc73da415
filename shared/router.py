"""The stack's Zenoh router: a Python session in router mode (there is no zenohd package here).

Every service connects to it on loopback by default; across hosts it is the one process the
others join, and in the secure profile it holds the access-control list of
:mod:`shared.security` (built into its Zenoh configuration by :func:`shared.bus.zenoh_config`).
It is a :class:`~shared.service.Service` like the others, so it has a liveliness token and
answers ``status``. Run as ``python -m shared.router [--config FILE]``.
"""

from __future__ import annotations

from shared.service import Service, main


class RouterService(Service):
    NAME = "router"
    SECTION = "bus"
    SESSION_AS_ROUTER = True

    def status_extra(self) -> dict:
        sec = self.bus.security
        if not sec.enabled:
            return {"listen": list(self.bus.router_listen), "security": {"profile": "plain"}}
        from shared.security import GRANTS

        # Zenoh counts what its access-control list drops only when built with its "stats"
        # feature, which the eclipse-zenoh wheel is not (its metrics hold the build only).
        return {"listen": list(self.bus.router_listen),
                "security": {"profile": "secure", "certs_dir": sec.certs_dir,
                             "identities": list(GRANTS), "default_permission": "deny"}}


if __name__ == "__main__":
    raise SystemExit(main(RouterService))
