"""Typed messages on the wire: a header, declared fields, and validation on decode.

A message type is a dataclass decorated with :func:`message` that names its schema. Array
fields declare their dtype and shape limits with :func:`array`. :func:`decode` checks a payload
against its schema and raises :class:`Rejected` with one of :data:`REASONS`; the service layer
counts the reason and drops the message, so bad input never reaches an algorithm.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from dataclasses import dataclass
from typing import Any, ClassVar, TypeVar

import numpy as np

from shared import codec

REASONS = (
    "malformed",
    "oversize",
    "unknown_schema",
    "wrong_schema",
    "missing_field",
    "unknown_field",
    "wrong_type",
    "bad_dtype",
    "bad_shape",
    "non_finite",
    "too_long",     # a string or list above its cap
    "bad_tick",     # a header tick below 0 or above MAX_TICK
    "wrong_robot",  # a header naming another robot than the service's (shared.service)
    "future_tick",  # a tick beyond what the sim has reached (shared.tick_horizon)
)

SERVICE_REASONS = ("wrong_robot", "future_tick")  # found by the receiving service, not decode

DEFAULT_MAX_BYTES = 16 * 1024 * 1024
MAX_TICK = 2**31 - 1  # ticks: 6.8 years of sim time at 10 Hz; anything above is not a tick
MAX_HEADER_CHARS = 256  # each header string: schema, robot, frame id, episode id
MAX_STRING_CHARS = 4096  # any other string field
MAX_LIST_ITEMS = 100_000  # any list field


class Rejected(ValueError):
    """A message that failed validation; ``reason`` is one of :data:`REASONS`."""

    def __init__(self, reason: str, detail: str):
        assert reason in REASONS, reason
        super().__init__(f"{reason}: {detail}")
        self.reason = reason
        self.detail = detail


@dataclass(frozen=True)
class ArraySpec:
    """Limits on an array field: allowed dtypes, shape (None = any extent), finiteness."""

    dtypes: tuple[str, ...]
    shape: tuple[int | None, ...]
    finite: bool = True
    max_elements: int = 8_000_000

    def check(self, name: str, value: Any) -> np.ndarray:
        if not isinstance(value, np.ndarray):
            raise Rejected("wrong_type", f"{name} must be an array, got {type(value).__name__}")
        if value.dtype.name not in self.dtypes:
            raise Rejected("bad_dtype", f"{name} has dtype {value.dtype.name}, allowed {self.dtypes}")
        if value.ndim != len(self.shape) or any(
            want is not None and got != want for got, want in zip(value.shape, self.shape)
        ):
            raise Rejected("bad_shape", f"{name} has shape {value.shape}, expected {self.shape}")
        if value.size > self.max_elements:
            raise Rejected("bad_shape", f"{name} has {value.size} elements, limit {self.max_elements}")
        if self.finite and value.dtype.kind == "f" and value.size and not np.isfinite(value).all():
            raise Rejected("non_finite", f"{name} holds NaN or infinity")
        return value


def array_spec(cls: type, name: str) -> ArraySpec:
    """The limits the message type ``cls`` declares for its array field ``name``."""
    return next(f.metadata["array"] for f in dataclasses.fields(cls) if f.name == name)


def array(dtype: str | tuple[str, ...], shape: tuple[int | None, ...], *, finite: bool = True,
          max_elements: int = 8_000_000) -> Any:
    """A message field holding a numpy array within the given limits."""
    dtypes = (dtype,) if isinstance(dtype, str) else tuple(dtype)
    spec = ArraySpec(dtypes, tuple(shape), finite, max_elements)
    return dataclasses.field(metadata={"array": spec})


@dataclass
class Header:
    """Carried by every message: which schema, whose, and for which tick of sim time."""

    schema: str = ""
    robot: str = "tb3"
    tick: int = 0
    sim_time_s: float = 0.0
    frame_id: str = "map"
    episode: str = ""


M = TypeVar("M", bound="Message")

_REGISTRY: dict[str, type[Message]] = {}


@dataclass
class Message:
    """Base of every wire message; concrete ones are declared with :func:`message`."""

    SCHEMA: ClassVar[str] = ""
    MAX_BYTES: ClassVar[int] = DEFAULT_MAX_BYTES
    header: Header


def message(name: str, version: int, *, max_bytes: int = DEFAULT_MAX_BYTES):
    """Class decorator: make a dataclass a registered message of schema ``name@version``."""

    def wrap(cls):
        cls = dataclass(cls, kw_only=True)
        cls.SCHEMA = f"{name}@{version}"
        cls.MAX_BYTES = max_bytes
        if cls.SCHEMA in _REGISTRY:
            raise ValueError(f"schema {cls.SCHEMA} declared twice")
        _REGISTRY[cls.SCHEMA] = cls
        return cls

    return wrap


def schema_of(name: str) -> type[Message]:
    return _REGISTRY[name]


def _load_schemas() -> None:
    """Register the project's messages: a process that only decodes (the recorder, a CLI)
    may never have imported :mod:`shared.messages` itself."""
    import shared.messages  # noqa: F401


def for_topic(topic: str) -> type[Message]:
    """The message type carried on ``topic`` (its schema name), newest version."""
    _load_schemas()
    found = [(int(k.rsplit("@", 1)[1]), c) for k, c in _REGISTRY.items() if k.rsplit("@", 1)[0] == topic]
    if not found:
        raise KeyError(f"no message schema for topic {topic!r}")
    return max(found, key=lambda vc: vc[0])[1]


def registered() -> dict[str, type[Message]]:
    """Every message type of the project, by schema name."""
    _load_schemas()
    return dict(_REGISTRY)


def encode(msg: Message) -> bytes:
    """Serialise a message; the header's schema is set from the type."""
    msg.header.schema = type(msg).SCHEMA
    tree = {f.name: getattr(msg, f.name) for f in dataclasses.fields(msg)}
    tree["header"] = dataclasses.asdict(msg.header)
    return codec.pack(tree)


def decode(payload: bytes | bytearray | memoryview, expected: type[M] | None = None) -> M:
    """Parse and validate a payload; raises :class:`Rejected` naming the first problem found."""
    limit = expected.MAX_BYTES if expected is not None else DEFAULT_MAX_BYTES
    if len(payload) > limit:
        raise Rejected("oversize", f"{len(payload)} bytes exceeds {limit}")
    try:
        tree = codec.unpack(payload)
    except codec.CodecError as exc:
        raise Rejected("malformed", str(exc)) from exc
    if not isinstance(tree, dict) or not isinstance(tree.get("header"), dict):
        raise Rejected("malformed", "payload is not a map with a header")
    name = tree["header"].get("schema")
    _load_schemas()
    cls = _REGISTRY.get(name) if isinstance(name, str) else None
    if cls is None:
        raise Rejected("unknown_schema", f"schema {name!r} is not registered")
    if expected is not None and cls is not expected:
        raise Rejected("wrong_schema", f"got {name}, expected {expected.SCHEMA}")
    if len(payload) > cls.MAX_BYTES:
        raise Rejected("oversize", f"{len(payload)} bytes exceeds {cls.MAX_BYTES} for {name}")
    msg = _build(cls, tree, "")
    _check_header(msg.header)
    return msg


def _check_header(h: Header) -> None:
    if not 0 <= h.tick <= MAX_TICK:
        raise Rejected("bad_tick", f"header.tick {h.tick} is outside 0..{MAX_TICK}")
    for name in ("schema", "robot", "frame_id", "episode"):
        if len(getattr(h, name)) > MAX_HEADER_CHARS:
            raise Rejected("too_long", f"header.{name} has {len(getattr(h, name))} characters, "
                                       f"limit {MAX_HEADER_CHARS}")


def _build(cls: type, tree: dict, path: str):
    hints = _hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    extra = set(tree) - set(fields)
    if extra:
        raise Rejected("unknown_field", f"{path or cls.__name__} has unknown fields {sorted(extra)}")
    values = {}
    for name, f in fields.items():
        where = f"{path}{name}"
        if name not in tree:
            if f.default is not dataclasses.MISSING or f.default_factory is not dataclasses.MISSING:
                continue
            raise Rejected("missing_field", f"{where} is required")
        spec = f.metadata.get("array")
        if spec is not None:
            values[name] = spec.check(where, tree[name])
        else:
            values[name] = _check(where, hints[name], tree[name])
    return cls(**values)


def _check(where: str, hint: Any, value: Any):
    origin = typing.get_origin(hint)
    args = typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        inner = [a for a in args if a is not type(None)]
        if len(inner) == 1:
            return _check(where, inner[0], value)
        for a in inner:
            try:
                return _check(where, a, value)
            except Rejected:
                continue
        raise Rejected("wrong_type", f"{where} matches none of {inner}")
    if hint is Any:
        return value
    if dataclasses.is_dataclass(hint):
        if not isinstance(value, dict):
            raise Rejected("wrong_type", f"{where} must be a map")
        return _build(hint, value, where + ".")
    if origin is list:
        if not isinstance(value, list):
            raise Rejected("wrong_type", f"{where} must be a list, got {type(value).__name__}")
        if len(value) > MAX_LIST_ITEMS:
            raise Rejected("too_long", f"{where} has {len(value)} items, limit {MAX_LIST_ITEMS}")
        return [_check(f"{where}[{i}]", args[0], v) for i, v in enumerate(value)] if args else value
    if origin is tuple:
        if not isinstance(value, list) or (args and len(value) != len(args)):
            raise Rejected("wrong_type", f"{where} must be a list of {len(args)}")
        return tuple(_check(f"{where}[{i}]", a, v) for i, (a, v) in enumerate(zip(args, value)))
    if origin is dict or hint is dict:
        if not isinstance(value, dict):
            raise Rejected("wrong_type", f"{where} must be a map")
        return value
    if hint is bool:
        if not isinstance(value, bool):
            raise Rejected("wrong_type", f"{where} must be a bool")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise Rejected("wrong_type", f"{where} must be an int, got {type(value).__name__}")
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise Rejected("wrong_type", f"{where} must be a number, got {type(value).__name__}")
        if not math.isfinite(value):
            raise Rejected("non_finite", f"{where} is {value}")
        return float(value)
    if hint is str:
        if not isinstance(value, str):
            raise Rejected("wrong_type", f"{where} must be a string")
        if len(value) > MAX_STRING_CHARS:
            raise Rejected("too_long", f"{where} has {len(value)} characters, limit {MAX_STRING_CHARS}")
        return value
    if hint is bytes:
        if not isinstance(value, bytes):
            raise Rejected("wrong_type", f"{where} must be bytes")
        return value
    raise TypeError(f"schema field {where} has unsupported type {hint!r}")


_HINTS: dict[type, dict[str, Any]] = {}


def _hints(cls: type) -> dict[str, Any]:
    if cls not in _HINTS:
        _HINTS[cls] = typing.get_type_hints(cls)
    return _HINTS[cls]
