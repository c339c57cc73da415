"""``doorway layout ...``: draw and import layouts from the command line.

``register(subparsers)`` adds the ``layout`` command to the project's argparse tree; each leaf
sets ``func(args) -> int`` (the exit status). :func:`load_layout_arg` is the one way any command
turns "family + seed, or a file" into a layout.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path

from sim_bridge.layouts.families import FAMILIES, generate
from sim_bridge.layouts.model import Layout

logger = logging.getLogger(__name__)

SDF_SUFFIXES = (".sdf", ".world")
MAP_SUFFIXES = (".yaml", ".yml")


def load_layout_arg(
    family: str | None = None,
    seed: int | None = None,
    path: str | Path | None = None,
    frame_doorways: bool = False,
) -> Layout:
    """A layout from ``family`` + ``seed`` or from a file (``.json`` layout, ``.sdf``/``.world``
    Gazebo model, ``.yaml`` map_server map), exactly one of the two."""
    if path is not None and (family is not None or seed is not None):
        raise ValueError("give either a layout file or --family/--seed, not both")
    if path is None:
        if family is None:
            raise ValueError(f"give a layout file or --family (one of {', '.join(FAMILIES)})")
        return generate(family, 0 if seed is None else int(seed))
    p = Path(path)
    if not p.is_file():
        raise ValueError(f"layout file {p} does not exist")
    suffix = p.suffix.lower()
    if suffix == ".json":
        try:
            return Layout.load(p)
        except (KeyError, TypeError, json.JSONDecodeError) as e:
            raise ValueError(f"{p} is not a layout JSON file: {e}") from e
    if suffix in SDF_SUFFIXES:
        from sim_bridge.layouts.sdf_import import import_sdf

        return import_sdf(p, frame_doorways=frame_doorways)
    if suffix in MAP_SUFFIXES:
        from sim_bridge.layouts.map_import import import_map_yaml

        return import_map_yaml(p)
    raise ValueError(f"{p}: unknown layout file type {suffix!r} (.json, .sdf, .world, .yaml)")


def add_layout_arguments(parser: argparse.ArgumentParser) -> None:
    """``FILE`` or ``--family F --seed S`` (and ``--frame-doorways`` for SDF files)."""
    parser.add_argument("file", nargs="?", help="layout .json, Gazebo .sdf/.world or map_server .yaml")
    parser.add_argument("--family", choices=FAMILIES, help="procedural layout family")
    parser.add_argument("--seed", type=int, help="seed of the procedural layout (default 0)")
    parser.add_argument("--frame-doorways", action="store_true", help="SDF import: give found doorways frames")


def layout_from_args(args: argparse.Namespace) -> Layout:
    """The layout chosen by the arguments of :func:`add_layout_arguments`."""
    return load_layout_arg(args.family, args.seed, args.file, args.frame_doorways)


def _summary(layout: Layout) -> dict:
    xmin, ymin, xmax, ymax = layout.bounds_m()
    return {
        "name": layout.name, "family": layout.family, "seed": layout.seed,
        "extent_m": [round(xmax - xmin, 3), round(ymax - ymin, 3)],
        "walls": len(layout.walls), "doorways": len(layout.doorways),
        "furniture": len(layout.furniture), "cylinders": len(layout.cylinders),
        "distractors": len(layout.distractors), "start_poses": len(layout.start_poses),
    }


def _show(args: argparse.Namespace) -> int:
    from sim_bridge.layouts.draw import draw_layout

    layout = layout_from_args(args)
    out = draw_layout(layout, args.out, show_ground_truth=not args.no_ground_truth)
    if args.json == "-":
        print(layout.to_json())
    else:
        if args.json:
            layout.save(args.json)
        s = _summary(layout)
        print(f"{out}: {s['name']} {s['extent_m'][0]} x {s['extent_m'][1]} m, {s['walls']} walls, "
              f"{s['doorways']} doorways, {s['start_poses']} start poses")
    return 0


def _import(args: argparse.Namespace) -> int:
    layout = load_layout_arg(path=args.file, frame_doorways=args.frame_doorways)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    layout.save(args.out)
    print(json.dumps({**_summary(layout), "out": str(args.out)}))
    return 0


def _guard(func):
    def run(args: argparse.Namespace) -> int:
        try:
            return func(args)
        except ValueError as e:
            print(f"doorway layout: {e}", file=sys.stderr)
            return 2

    return run


def register(subparsers) -> argparse.ArgumentParser:
    """Add ``layout show`` and ``layout import`` to an argparse ``add_subparsers()`` object."""
    layout = subparsers.add_parser("layout", help="draw, import and export layouts")
    sub = layout.add_subparsers(dest="layout_command", required=True)
    show = sub.add_parser("show", help="draw a layout top-down to a PNG")
    add_layout_arguments(show)
    show.add_argument("-o", "--out", required=True, help="PNG to write")
    show.add_argument("--json", nargs="?", const="-", metavar="PATH",
                      help="also write the layout JSON to PATH (stdout without PATH)")
    show.add_argument("--no-ground-truth", action="store_true", help="do not shade the reachable area")
    show.set_defaults(func=_guard(_show))
    imp = sub.add_parser("import", help="convert an .sdf/.world/.yaml (or .json) file to a layout JSON")
    imp.add_argument("file", help="Gazebo .sdf/.world, map_server .yaml or layout .json")
    imp.add_argument("-o", "--out", required=True, help="layout JSON to write")
    imp.add_argument("--frame-doorways", action="store_true", help="SDF import: give found doorways frames")
    imp.set_defaults(func=_guard(_import))
    return layout
