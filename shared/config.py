"""Configuration: typed dataclass sections, a YAML file, named variant overlays, ``--set``.

Precedence, lowest first: the dataclass defaults (the paper's Table 1), a YAML file where one
is given (``--config``), the variant overlay (``deploy/config/variants.yaml``), then ``--set
section.key=value`` overrides. A key that no dataclass declares is an error naming the key; a
value of the wrong type is an error naming the key and the expected type, and one outside the
bounds its ``param()`` declares an error naming the key and the bound.

``deploy/config/default.yaml`` (:data:`REFERENCE_FILE`) is generated from the dataclasses for
reading and copying, and never loaded unless named: loaded, a copy generated before a default
changed would silently keep the old value.
"""

from __future__ import annotations

import dataclasses
import importlib
import typing
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import yaml

REPO_ROOT = Path(__file__).resolve().parent.parent
CONFIG_DIR = REPO_ROOT / "deploy" / "config"
REFERENCE_FILE = CONFIG_DIR / "default.yaml"
VARIANTS_FILE = CONFIG_DIR / "variants.yaml"

# Section name -> "module:Class" of its params dataclass, imported on first use so that
# loading the bus section does not import torch or SAPIEN.
SECTIONS: dict[str, str] = {
    "bus": "shared.bus:BusParams",
    "run": "shared.run_params:RunParams",
    "robot": "shared.robot:RobotParams",
    "echo": "shared.echo:EchoParams",
    "sim": "sim_bridge.simulator:SimParams",
    "perception": "services.perception.pipeline:PerceptionParams",
    "slam": "services.slam.slam:SlamParams",
    "anchors": "services.anchors.anchors:AnchorParams",
    "mapping": "services.mapping.params:MappingParams",
    "navigator": "services.navigator.navigator:NavigatorParams",
    "scheduler": "services.scheduler.scheduling:SchedulerParams",
    "recorder": "services.recorder.params:RecorderParams",
}


class ConfigError(ValueError):
    """A configuration key or value that cannot be accepted."""


def section_classes(names: Iterable[str] | None = None) -> dict[str, type]:
    """The params dataclass of each named section (all sections by default)."""
    out = {}
    for name in names if names is not None else SECTIONS:
        if name not in SECTIONS:
            raise ConfigError(f"unknown config section {name!r}; known: {sorted(SECTIONS)}")
        mod, _, cls = SECTIONS[name].partition(":")
        out[name] = getattr(importlib.import_module(mod), cls)
    return out


def to_tree(obj: Any) -> Any:
    """A dataclass instance as nested plain dicts/lists (tuples become lists)."""
    if dataclasses.is_dataclass(obj):
        return {f.name: to_tree(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, (list, tuple)):
        return [to_tree(v) for v in obj]
    return obj


def _merge(base: dict, overlay: Mapping, cls: type, path: str) -> dict:
    if not isinstance(overlay, Mapping):
        raise ConfigError(f"{path or 'config'} must be a mapping, got {type(overlay).__name__}")
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    out = dict(base)
    for key, value in overlay.items():
        where = f"{path}.{key}" if path else str(key)
        if key not in names:
            raise ConfigError(f"unknown config key {where!r}; {cls.__name__} has {sorted(names)}")
        hint = hints[key]
        if dataclasses.is_dataclass(hint):
            out[key] = _merge(base[key], value, hint, where)
        else:
            out[key] = _coerce(value, hint, where)
    return out


# Apart from shared.schema's checkers on purpose: a configuration takes inf (a check that is
# off, a blacklist for good) and its errors name a key for a person; the wire refuses
# non-finite numbers, bounds every size and answers reason codes, from checkers compiled once
# per type for its hot path. One walker would have to carry both policies in every branch.
def _coerce(value: Any, hint: Any, where: str) -> Any:
    origin = typing.get_origin(hint)
    args = typing.get_args(hint)
    if origin is typing.Union or str(origin) == "<class 'types.UnionType'>":
        if value is None and type(None) in args:
            return None
        errors = []
        for a in (a for a in args if a is not type(None)):
            try:
                return _coerce(value, a, where)
            except ConfigError as exc:
                errors.append(str(exc))
        raise ConfigError(f"{where}: {value!r} fits none of {args}")
    if origin is typing.Literal:
        if value not in args:
            raise ConfigError(f"{where} must be one of {list(args)}, got {value!r}")
        return value
    if hint is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where} must be true or false, got {value!r}")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where} must be an integer, got {value!r}")
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where} must be a number, got {value!r}")
        return float(value)
    if hint is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where} must be a string, got {value!r}")
        return value
    if origin in (list, tuple) or hint in (list, tuple):
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{where} must be a list, got {value!r}")
        if origin is tuple and args and args[-1] is not Ellipsis:
            if len(value) != len(args):
                raise ConfigError(f"{where} must have {len(args)} items, got {len(value)}")
            return [_coerce(v, a, f"{where}[{i}]") for i, (v, a) in enumerate(zip(value, args))]
        inner = args[0] if args else Any
        return [v if inner is Any else _coerce(v, inner, f"{where}[{i}]") for i, v in enumerate(value)]
    return value


def _build(cls: type, tree: Mapping, where: str) -> Any:
    hints = typing.get_type_hints(cls)
    kwargs = {}
    for f in dataclasses.fields(cls):
        v = tree[f.name]
        hint = hints[f.name]
        if dataclasses.is_dataclass(hint):
            v = _build(hint, v, f"{where}.{f.name}")
        elif typing.get_origin(hint) is tuple or hint is tuple:
            v = tuple(v)
        kwargs[f.name] = v
    try:
        return cls(**kwargs)
    except (TypeError, ValueError) as exc:
        # Named by its keys, not its class: the keys are what a file or --set can change.
        raise ConfigError(f"{where}: {exc}") from exc


def parse_set(item: str) -> dict:
    """``"a.b.c=value"`` as the nested overlay ``{"a": {"b": {"c": value}}}`` (value as YAML)."""
    key, sep, raw = item.partition("=")
    if not sep or not key.strip():
        raise ConfigError(f"--set expects section.key=value, got {item!r}")
    value = yaml.safe_load(raw) if raw.strip() else ""
    tree: dict = {}
    node = tree
    parts = key.strip().split(".")
    for p in parts[:-1]:
        node = node.setdefault(p, {})
    node[parts[-1]] = value
    return tree


def _deep_update(a: dict, b: Mapping) -> dict:
    out = dict(a)
    for k, v in b.items():
        out[k] = _deep_update(out[k], v) if isinstance(v, Mapping) and isinstance(out.get(k), dict) else v
    return out


def variants(path: Path = VARIANTS_FILE) -> dict[str, dict]:
    """The named overlays: variant name -> partial config tree."""
    data = yaml.safe_load(Path(path).read_text()) if Path(path).exists() else {}
    return data or {}


class Config:
    """A fully resolved configuration: one params instance per section."""

    def __init__(self, sections: dict[str, Any], variant: str | None, sources: list[str]):
        self.sections = sections
        self.variant = variant
        self.sources = sources

    def __getitem__(self, name: str) -> Any:
        return self.sections[name]

    def __getattr__(self, name: str) -> Any:
        try:
            return self.__dict__["sections"][name]
        except KeyError:
            raise AttributeError(name) from None

    def to_tree(self) -> dict:
        return {name: to_tree(obj) for name, obj in self.sections.items()}

    def with_section(self, name: str, params: Any) -> Config:
        """The same configuration with section ``name`` replaced by ``params``."""
        return Config({**self.sections, name: params}, self.variant, self.sources)

    def to_yaml(self) -> str:
        return yaml.safe_dump(self.to_tree(), sort_keys=False)


def section_from_tree(name: str, tree: Mapping) -> Any:
    """The params of section ``name`` from a (partial) tree such as :meth:`Config.to_tree`
    gives: validated as a file's would be (defaults for what the tree leaves out); raises
    :class:`ConfigError`."""
    cls = section_classes([name])[name]
    return _build(cls, _merge(to_tree(cls()), tree, cls, name), name)


def load(
    file: str | Path | None = None,
    variant: str | None = None,
    sets: Iterable[str] = (),
    *,
    sections: Mapping[str, type] | None = None,
    variants_file: str | Path = VARIANTS_FILE,
) -> Config:
    """Resolve defaults < file < variant < ``--set``; raises :class:`ConfigError`. ``file``
    None: the dataclass defaults, no file.

    ``sections`` restricts loading to some sections (a process loads only its own and
    ``bus``); keys of other known sections are then skipped, unknown sections still refused.
    """
    classes = dict(sections) if sections is not None else section_classes()
    trees = {name: to_tree(cls()) for name, cls in classes.items()}
    sources = ["defaults"]

    def apply(overlay: Mapping, what: str) -> None:
        if not isinstance(overlay, Mapping):
            raise ConfigError(f"{what} must be a mapping of sections")
        for name, sub in overlay.items():
            if name not in classes and name in SECTIONS:
                continue  # a section this process does not load; its owner validates it
            if name not in classes:
                raise ConfigError(f"unknown config section {name!r} in {what}; known: {sorted(classes)}")
            trees[name] = _merge(trees[name], sub, classes[name], name)

    if file is not None:
        if not Path(file).exists():
            raise ConfigError(f"config file {file} does not exist")
        apply(yaml.safe_load(Path(file).read_text()) or {}, str(file))
        sources.append(str(file))
    if variant:
        table = variants(Path(variants_file))
        if variant not in table:
            raise ConfigError(f"unknown variant {variant!r}; known: {sorted(table)}")
        apply(table[variant] or {}, f"variant {variant}")
        sources.append(f"variant:{variant}")
    overlay: dict = {}
    for item in sets:
        overlay = _deep_update(overlay, parse_set(item))
    if overlay:
        apply(overlay, "--set")
        sources.append("--set")
    built = {name: _build(classes[name], trees[name], name) for name in classes}
    return Config(built, variant, sources)
