"""Declaring parameters once: typed dataclass fields with a default, a unit, a description and
the values they may take.

Every tunable of the project is a field of a frozen dataclass declared with :func:`param`.
The YAML config, the variant overlays, ``--set`` overrides and the README's parameter table
are all derived from these declarations, so a default lives in exactly one place. A params
dataclass derives from :class:`Params`, so that the bounds its fields declare are checked
whenever one is made (defaults, a config file, ``--set``, ``dataclasses.replace``) by one
function, :func:`check_bounds`: a bad value is a one-line ValueError naming the field.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import numbers
from collections.abc import Iterable
from typing import Any


def param(
    default: Any,
    help: str,
    *,
    source: str = "",
    ge: float | None = None,
    gt: float | None = None,
    le: float | None = None,
    lt: float | None = None,
    finite: bool = False,
    integer: bool = False,
    choices: Iterable[Any] | None = None,
    nonempty: bool = False,
) -> Any:
    """A dataclass field carrying its documentation and its bounds.

    ``help`` says what the parameter does (units belong in the field name, ``_m``, ``_s``,
    ``_rad``); ``source`` names where the default comes from (``"Table 1"``, ``"Nav2"``).
    Mutable defaults (lists, tuples of lists) are wrapped in a factory.

    Bounds, checked by :func:`check_bounds` when a :class:`Params` is made: ``ge``/``gt`` and
    ``le``/``lt`` (>=, >, <=, <; NaN meets none of them, a bool is no number), ``finite``
    (not NaN or infinite), ``integer`` (an int, not a bool), ``choices`` (one of these). On a
    list or tuple field they hold for each item; ``nonempty`` asks for at least one item.
    """
    if ge is not None and gt is not None or le is not None and lt is not None:
        raise TypeError("param() takes one lower bound (ge or gt) and one upper (le or lt)")
    bounds: dict[str, Any] = {k: v for k, v in (("ge", ge), ("gt", gt), ("le", le), ("lt", lt))
                              if v is not None}
    if finite:
        bounds["finite"] = True
    if integer:
        bounds["integer"] = True
    if choices is not None:
        bounds["choices"] = tuple(choices)
    if nonempty:
        bounds["nonempty"] = True
    meta = {"help": help, "source": source, "bounds": bounds}
    if isinstance(default, (list, dict, set)):
        return dataclasses.field(default_factory=lambda d=default: type(d)(d), metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def _num(x: Any) -> str:
    # 0.0 reads "0" as the hand-written messages had it; any other float keeps every digit,
    # so that a value just past a bound never seems to equal it.
    if isinstance(x, float) and x.is_integer():
        return str(int(x))
    return repr(x)


def bounds_text(bounds: dict[str, Any]) -> str:
    """What ``bounds`` allow, as the error messages and the README say it: ``"> 0"``,
    ``"a finite number in (0, 1]"``, ``"an integer >= 1"``, ``"one of ['a', 'b']"``; ``""``
    for none."""
    words = []
    if bounds.get("integer"):
        words.append("an integer")
    elif bounds.get("finite"):
        words.append("a finite number")
    lo = ("[", bounds["ge"]) if "ge" in bounds else ("(", bounds["gt"]) if "gt" in bounds else None
    hi = ("]", bounds["le"]) if "le" in bounds else (")", bounds["lt"]) if "lt" in bounds else None
    if lo and hi:
        words.append(f"in {lo[0]}{_num(lo[1])}, {_num(hi[1])}{hi[0]}")
    elif lo:
        words.append(f"{'>=' if lo[0] == '[' else '>'} {_num(lo[1])}")
    elif hi:
        words.append(f"{'<=' if hi[0] == ']' else '<'} {_num(hi[1])}")
    if "choices" in bounds:
        words.append(f"one of {list(bounds['choices'])}")
    return " ".join(words)


def _holds(v: Any, b: dict[str, Any]) -> bool:
    if "choices" in b and v not in b["choices"]:
        return False
    numeric = any(k in b for k in ("ge", "gt", "le", "lt", "finite", "integer"))
    if not numeric:
        return True
    if isinstance(v, bool) or not isinstance(v, numbers.Real):
        return False
    if b.get("integer") and not isinstance(v, numbers.Integral):
        return False
    if b.get("finite") and not math.isfinite(v):
        return False
    # Written as "holds" rather than "fails", so that NaN meets no bound.
    return (("ge" not in b or v >= b["ge"]) and ("gt" not in b or v > b["gt"])
            and ("le" not in b or v <= b["le"]) and ("lt" not in b or v < b["lt"]))


def check_value(name: str, value: Any, bounds: dict[str, Any]) -> None:
    """Raise a one-line ValueError naming ``name`` (and the item) when ``value`` is outside
    ``bounds``, as :func:`param` declares them."""
    if not bounds:
        return
    if bounds.get("nonempty") and not len(value):
        raise ValueError(f"{name} must be non-empty, got {value!r}")
    items = ([(f"{name}[{i}]", v) for i, v in enumerate(value)]
             if isinstance(value, (list, tuple)) else [(name, value)])
    rule = {k: v for k, v in bounds.items() if k != "nonempty"}
    if not rule:
        return
    for where, v in items:
        if not _holds(v, rule):
            raise ValueError(f"{where} must be {bounds_text(rule)}, got {v!r}")


def check_bounds(obj: Any) -> None:
    """Check each field of the params instance ``obj`` against the bounds its :func:`param`
    declares. A nested params field is not entered: it was checked when it was made."""
    for f in dataclasses.fields(obj):
        check_value(f.name, getattr(obj, f.name), f.metadata.get("bounds", {}))


class Params:
    """Base of the params dataclasses: making one checks its fields' bounds
    (:func:`check_bounds`) before the class's own ``__post_init__``, which keeps only what
    bounds cannot say (one field against another)."""

    def __post_init__(self) -> None:
        check_bounds(self)

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        own = cls.__dict__.get("__post_init__")
        if own is None or getattr(own, "_after_bounds", False):
            return

        # Wrapped rather than left to a super() call, so that a class cannot skip the bounds.
        @functools.wraps(own)
        def __post_init__(self: Any) -> None:
            check_bounds(self)
            own(self)

        __post_init__._after_bounds = True  # type: ignore[attr-defined]
        cls.__post_init__ = __post_init__  # type: ignore[attr-defined]


def describe(cls: type) -> list[dict[str, Any]]:
    """Rows ``{name, type, default, help, source, bounds}`` for each field of a params
    dataclass (``bounds`` as :func:`bounds_text` says them, with "non-empty" where asked)."""
    rows = []
    for f in dataclasses.fields(cls):
        if f.default is not dataclasses.MISSING:
            default = f.default
        elif f.default_factory is not dataclasses.MISSING:  # type: ignore[misc]
            default = f.default_factory()  # type: ignore[misc]
        else:
            default = None
        b = f.metadata.get("bounds", {})
        said = bounds_text(b)
        if b.get("nonempty"):
            said = f"non-empty, each {said}" if said else "non-empty"
        rows.append(
            {
                "name": f.name,
                "type": f.type if isinstance(f.type, str) else getattr(f.type, "__name__", str(f.type)),
                "default": default,
                "help": f.metadata.get("help", ""),
                "source": f.metadata.get("source", ""),
                "bounds": said,
            }
        )
    return rows
