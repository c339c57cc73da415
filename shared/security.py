"""The secure profile: who may do what on the bus, as the router's access-control list.

In the secure profile (``bus.security.enabled``) every process is a Zenoh *client* of the
stack's router over mutually authenticated TLS, presenting the certificate of its identity
(its service name; ``cli`` for the command line and the episode runner), so every message
crosses the router, where :func:`access_control` filters what each identity sends
(ingress): Zenoh matches the certificate's common name. Peers would link to each other
directly, past the router's list, which is why the profile refuses ``bus.mode`` peer.

:data:`GRANTS` is the one table of the profile: what each identity may put, under which name
it serves queryables and its liveliness token, and whether it may send control queries.
Everything else is denied. Read-only queries (:data:`READ_QUERIES`) are open to every
identity, since services ask each other for them (a rejoining service asks the recorder for
``latest`` and ``replay``, the recorder asks the sim for ``ground_truth`` and everyone for
``status``). Pure: the table and the Zenoh settings it yields, no session.
"""

from __future__ import annotations

import stat
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from shared.bus import CLI_IDENTITY
from shared.certs import CA, cert_path, key_path

CLI = CLI_IDENTITY  # the identity of the command line and the episode runner


@dataclass(frozen=True)
class Grant:
    """What one identity may send into the router."""

    service: str = ""  # its queryables and liveliness token: <prefix>/<robot>/<service>/*
    publishes: tuple[str, ...] = ()  # the topics it may put, as key expressions under the robot
    control: bool = False  # may send every query: reset, configure, finish, sim start/stop ...


# One row per identity: every service of deploy/stack.yaml (a test checks) and the CLI.
GRANTS: dict[str, Grant] = {
    "router": Grant("router"),
    "sim": Grant("sim", ("sim/*",)),
    "slam": Grant("slam", ("slam/*",)),
    "perception": Grant("perception", ("perception/*",)),
    "anchors": Grant("anchors", ("anchors/*",)),
    "mapping": Grant("mapping", ("map/*",)),
    "navigator": Grant("navigator", ("nav/*",)),
    "scheduler": Grant("scheduler", ("scheduler/*",)),
    "recorder": Grant("recorder"),  # it records; it publishes nothing on the bus
    "echo": Grant("echo", ("demo/pong",)),
    CLI: Grant("", ("demo/ping",), control=True),
}
# Queries that change nothing: open to every identity. Every other query (reset, configure,
# recorder/finish, sim/start, sim/stop, and any queryable added later) is the CLI's alone.
READ_QUERIES = ("*/status", "*/config", "sim/ground_truth", "sim/episode", "sim/render",
                "mapping/map", "recorder/latest", "recorder/replay")
# The Zenoh message types of an access-control rule (zenoh 1.x "messages").
ALL_MESSAGES = ("put", "delete", "declare_subscriber", "query", "reply", "declare_queryable",
                "liveliness_token", "liveliness_query", "declare_liveliness_subscriber")


def _rule(rule_id: str, messages: list[str], key_exprs: list[str], flow: str = "ingress") -> dict:
    return {"id": rule_id, "messages": messages, "flows": [flow], "permission": "allow",
            "key_exprs": key_exprs}


def access_control(prefix: str, robot: str, grants: dict[str, Grant] | None = None) -> dict:
    """Zenoh's ``access_control`` section for the router of robot ``robot``: deny by default;
    to every identity: receiving anything (egress), subscribing to the robot's keys, the
    read-only queries, watching liveliness; to each identity: putting its own topics, serving
    its own queryables, its own liveliness token; to the CLI: every query."""
    grants = GRANTS if grants is None else grants
    ns = f"{prefix}/{robot}"
    rules = [
        _rule("egress", list(ALL_MESSAGES), ["**"], flow="egress"),
        _rule("subscribe", ["declare_subscriber"], [f"{ns}/**"]),
        _rule("read-queries", ["query"], [f"{ns}/{q}" for q in READ_QUERIES]),
        _rule("liveliness", ["liveliness_query", "declare_liveliness_subscriber"], [f"{ns}/*/alive"]),
    ]
    policies = [{"id": "everyone", "rules": [r["id"] for r in rules], "subjects": list(grants)}]
    for identity, g in grants.items():
        own = []
        if g.publishes:
            own.append(_rule(f"{identity}-publish", ["put", "delete"], [f"{ns}/{t}" for t in g.publishes]))
        if g.service:
            own.append(_rule(f"{identity}-serve", ["declare_queryable", "reply"], [f"{ns}/{g.service}/*"]))
            own.append(_rule(f"{identity}-alive", ["liveliness_token"], [f"{ns}/{g.service}/alive"]))
        if g.control:
            own.append(_rule(f"{identity}-control", ["query"], [f"{ns}/**"]))
        rules += own
        if own:
            policies.append({"id": identity, "rules": [r["id"] for r in own], "subjects": [identity]})
    return {"enabled": True, "default_permission": "deny", "rules": rules,
            "subjects": [{"id": i, "cert_common_names": [i]} for i in grants],
            "policies": policies}


def identity_files(certs_dir: str | Path, identity: str) -> tuple[Path, Path]:
    """``(certificate, key)`` of ``identity`` in ``certs_dir``; a one-line ``ValueError``
    when either is missing or the key is readable by anyone but its owner."""
    cert, key = cert_path(certs_dir, identity), key_path(certs_dir, identity)
    if identity not in GRANTS:
        raise ValueError(f"no identity {identity!r} in the access-control table "
                         f"(shared.security.GRANTS has {', '.join(GRANTS)})")
    for f in (cert, key):
        if not f.is_file():
            raise ValueError(f"the secure profile needs {f} for identity {identity!r}: "
                             f"`doorway certs --out {certs_dir}` issues what is missing")
    mode = stat.S_IMODE(key.stat().st_mode)
    if mode & 0o077:
        raise ValueError(f"{key} is readable by others (mode {mode:04o}): `chmod 600 {key}`")
    return cert, key


def zenoh_settings(prefix: str, robot: str, certs_dir: str | Path, identity: str,
                   as_router: bool) -> dict[str, Any]:
    """Zenoh configuration paths and values of the secure profile for one session: TLS only,
    both ends authenticated by this folder's CA, the router's name checked against its
    certificate, links closed when a certificate expires; the router's with its
    access-control list. ``ValueError`` (one line) for a missing certificate."""
    cert, key = identity_files(certs_dir, identity)
    side = "listen" if as_router else "connect"
    out: dict[str, Any] = {
        "transport/link/protocols": ["tls"],
        "transport/link/tls/root_ca_certificate": str(cert_path(certs_dir, CA)),
        "transport/link/tls/enable_mtls": True,
        "transport/link/tls/verify_name_on_connect": True,
        "transport/link/tls/close_link_on_expiration": True,
        f"transport/link/tls/{side}_private_key": str(key),
        f"transport/link/tls/{side}_certificate": str(cert),
    }
    if as_router:
        out["access_control"] = access_control(prefix, robot)
    return out
