"""Bounds declared on param(): every bounded field of every params dataclass refuses a value
just past its bound with a message naming the field, and takes a value at (or, for an open
bound, just inside) it; the one checker runs before a class's own __post_init__."""

from __future__ import annotations

import ast
import dataclasses
import importlib
import math
import re
import typing
from dataclasses import dataclass
from pathlib import Path

import pytest

from shared import config as cfg
from shared.params import Params, bounds_text, check_value, describe, param

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("services", "shared", "sim_bridge", "training")
BOUND_KEYWORDS = {"ge", "gt", "le", "lt", "finite", "integer", "choices", "nonempty"}

# A value at one field's bound that a check across fields would refuse at the other's
# default: the other field's value that lets the bound be tried alone.
COMPANIONS = {
    ("FrontierParams", "min_frontier_size_m"): {"fallback_min_size_m": 0.0},
}


def _bounded_classes() -> list[type]:
    """Each class of the packages whose body declares a param() with bounds, found in the
    source so that a class declaring bounds without deriving from Params cannot hide."""
    found = []
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            tree = ast.parse(path.read_text())
            for node in tree.body:
                if not isinstance(node, ast.ClassDef):
                    continue
                bounded = any(
                    isinstance(st, ast.AnnAssign) and isinstance(st.value, ast.Call)
                    and getattr(st.value.func, "id", "") == "param"
                    and BOUND_KEYWORDS & {k.arg for k in st.value.keywords}
                    for st in node.body)
                if bounded:
                    module = ".".join(path.relative_to(ROOT).with_suffix("").parts)
                    found.append(getattr(importlib.import_module(module), node.name))
    return found


CLASSES = _bounded_classes()


def _cases() -> list:
    out = []
    for cls in CLASSES:
        for f in dataclasses.fields(cls):
            if f.metadata.get("bounds"):
                out.append(pytest.param(cls, f, id=f"{cls.__name__}.{f.name}"))
    return out


def _just(x: float, toward: float, hint: typing.Any) -> float:
    return x + (1 if toward > x else -1) if hint is int else math.nextafter(float(x), toward)


def _trials(cls: type, f: dataclasses.Field) -> tuple[list, list]:
    """(values refused, values taken) for field ``f``: just past and at each closed bound,
    at and just inside each open one, NaN and infinities where finite, one outside value and
    every choice, the empty sequence where non-empty."""
    b = f.metadata["bounds"]
    hint = typing.get_type_hints(cls)[f.name]
    seq = typing.get_origin(hint) in (tuple, list)
    item = typing.get_args(hint)[0] if seq else hint
    refused, taken = [], []
    for key, toward_out in (("ge", -math.inf), ("gt", -math.inf), ("le", math.inf), ("lt", math.inf)):
        if key not in b:
            continue
        bound = b[key]
        if key in ("ge", "le"):
            taken.append(bound)
            refused.append(_just(bound, toward_out, item))
        else:
            refused.append(bound)
            taken.append(_just(bound, -toward_out, item))
    if b.get("finite"):
        refused += [math.nan, math.inf, -math.inf]
    if b.get("integer"):
        refused += [True, 1.5]
    if "choices" in b:
        refused.append("not-a-choice")
        taken += list(b["choices"])
    out = ([(v,) for v in refused], [(v,) for v in taken]) if seq else (refused, taken)
    if b.get("nonempty"):
        out[0].append(())
    return out


@pytest.mark.parametrize("cls, f", _cases())
def test_each_bound_refuses_just_past_it_naming_the_field_and_takes_its_edge(cls, f):
    refused, taken = _trials(cls, f)
    assert refused and (taken or f.metadata["bounds"].keys() <= {"finite", "nonempty"})
    others = COMPANIONS.get((cls.__name__, f.name), {})
    for value in refused:
        with pytest.raises(ValueError, match=rf"^{re.escape(f.name)}(\[\d+\])? must be ") as err:
            cls(**others, **{f.name: value})
        assert "\n" not in str(err.value)
    for value in taken:
        assert getattr(cls(**others, **{f.name: value}), f.name) == value


@pytest.mark.parametrize("cls", CLASSES, ids=lambda c: c.__name__)
def test_a_class_declaring_bounds_derives_from_params_and_its_defaults_meet_them(cls):
    assert issubclass(cls, Params), f"{cls.__name__} declares bounds its base never checks"
    cls()


def test_the_messages_say_the_bound():
    assert bounds_text({"ge": 0, "le": 1}) == "in [0, 1]"
    assert bounds_text({"gt": 0.0, "finite": True}) == "a finite number > 0"
    assert bounds_text({"integer": True, "ge": 0, "le": 8}) == "an integer in [0, 8]"
    assert bounds_text({"lt": 0}) == "< 0"
    assert bounds_text({"choices": ("a", "b")}) == "one of ['a', 'b']"
    with pytest.raises(ValueError, match=r"^beta must be in \[0, 1\], got 1\.5$"):
        check_value("beta", 1.5, {"ge": 0, "le": 1})
    with pytest.raises(ValueError, match=r"^xs\[1\] must be in \(0, 1\], got 0$"):
        check_value("xs", (0.5, 0), {"gt": 0, "le": 1})
    with pytest.raises(ValueError, match=r"^xs must be non-empty, got \(\)$"):
        check_value("xs", (), {"nonempty": True, "gt": 0})
    with pytest.raises(ValueError, match="got '3'"):
        check_value("n", "3", {"ge": 0})
    with pytest.raises(TypeError, match="one lower bound"):
        param(1.0, "x", ge=0, gt=0)


@dataclass(frozen=True)
class _Pair(Params):
    lo: float = param(0.0, "lower", ge=0)
    hi: float = param(1.0, "upper", le=10)

    def __post_init__(self) -> None:
        if not self.lo < self.hi:
            raise ValueError(f"need lo < hi, got {self.lo}, {self.hi}")


def test_bounds_come_before_the_class_own_checks_and_replace_is_checked_too():
    with pytest.raises(ValueError, match="^lo must be >= 0"):
        _Pair(lo=-1.0, hi=-2.0)
    with pytest.raises(ValueError, match="need lo < hi"):
        _Pair(lo=5.0, hi=2.0)
    with pytest.raises(ValueError, match="^hi must be <= 10"):
        dataclasses.replace(_Pair(), hi=11.0)
    assert describe(_Pair)[0]["bounds"] == ">= 0"


def test_a_bad_value_in_a_config_is_one_line_naming_its_keys():
    with pytest.raises(cfg.ConfigError) as err:
        cfg.load(None, sets=["run.pipeline.goal_to_sim_ticks=9"], sections=cfg.section_classes(["run"]))
    assert str(err.value) == "run.pipeline: goal_to_sim_ticks must be an integer in [0, 8], got 9"
    with pytest.raises(cfg.ConfigError, match=r"^scheduler\.utility: strategy must be one of "):
        cfg.load(None, sets=["scheduler.utility.strategy=best"],
                 sections=cfg.section_classes(["scheduler"]))
