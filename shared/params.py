"""Declaring parameters once: typed dataclass fields with a default, a unit and a description.

Every tunable of the project is a field of a frozen dataclass declared with :func:`param`.
The YAML config, the variant overlays, ``--set`` overrides and the README's parameter table
are all derived from these declarations, so a default lives in exactly one place.
"""

from __future__ import annotations

import dataclasses
from typing import Any


def param(default: Any, help: str, *, source: str = "") -> Any:
    """A dataclass field carrying its documentation.

    ``help`` says what the parameter does (units belong in the field name, ``_m``, ``_s``,
    ``_rad``); ``source`` names where the default comes from (``"Table 1"``, ``"Nav2"``).
    Mutable defaults (lists, tuples of lists) are wrapped in a factory.
    """
    meta = {"help": help, "source": source}
    if isinstance(default, (list, dict, set)):
        return dataclasses.field(default_factory=lambda d=default: type(d)(d), metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def describe(cls: type) -> list[dict[str, Any]]:
    """Rows ``{name, type, default, help, source}`` for each field of a params dataclass."""
    rows = []
    for f in dataclasses.fields(cls):
        if f.default is not dataclasses.MISSING:
            default = f.default
        elif f.default_factory is not dataclasses.MISSING:  # type: ignore[misc]
            default = f.default_factory()  # type: ignore[misc]
        else:
            default = None
        rows.append(
            {
                "name": f.name,
                "type": f.type if isinstance(f.type, str) else getattr(f.type, "__name__", str(f.type)),
                "default": default,
                "help": f.metadata.get("help", ""),
                "source": f.metadata.get("source", ""),
            }
        )
    return rows
