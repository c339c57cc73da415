"""Key expressions: ``<prefix>/<robot>/<service>/<topic>``."""

from __future__ import annotations

import re

DEFAULT_PREFIX = "doorway"
DEFAULT_ROBOT = "tb3"

_CHUNK = re.compile(r"^[A-Za-z0-9_\-]+$")


def _chunk(name: str, what: str) -> str:
    if not _CHUNK.match(name):
        raise ValueError(f"{what} {name!r} must be letters, digits, '_' or '-' (no '/', '*', '$')")
    return name


def topic_key(topic: str, robot: str = DEFAULT_ROBOT, prefix: str = DEFAULT_PREFIX) -> str:
    """Key of a topic named ``<service>/<topic>``, e.g. ``sim/frame``."""
    parts = topic.split("/")
    if len(parts) != 2:
        raise ValueError(f"topic {topic!r} must be '<service>/<topic>'")
    return "/".join([_chunk(prefix, "prefix"), _chunk(robot, "robot"), *(_chunk(p, "topic part") for p in parts)])


def service_key(service: str, leaf: str, robot: str = DEFAULT_ROBOT, prefix: str = DEFAULT_PREFIX) -> str:
    """Key of a service's own endpoint: ``alive``, ``status``, ``config``, ``reset`` ..."""
    return topic_key(f"{service}/{leaf}", robot, prefix)


def alive_key(service: str, robot: str = DEFAULT_ROBOT, prefix: str = DEFAULT_PREFIX) -> str:
    return service_key(service, "alive", robot, prefix)


def all_alive(robot: str = DEFAULT_ROBOT, prefix: str = DEFAULT_PREFIX) -> str:
    """Selector matching every service's liveliness token of one robot."""
    return f"{_chunk(prefix, 'prefix')}/{_chunk(robot, 'robot')}/*/alive"


def split(key: str) -> tuple[str, str, str, str]:
    """``(prefix, robot, service, leaf)`` of a concrete four-part key."""
    parts = str(key).split("/")
    if len(parts) != 4:
        raise ValueError(f"key {key!r} is not <prefix>/<robot>/<service>/<leaf>")
    return parts[0], parts[1], parts[2], parts[3]
