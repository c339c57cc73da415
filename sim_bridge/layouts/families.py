"""Seeded procedural layout families: ``house``, ``apartment`` and ``compact``.

* ``house``: a corridor with rooms off both sides (rooms deeper than two minimum rooms may be
  split into a front and a back room), optionally a large room across each end; doorway-rich.
* ``apartment``: a rectangle split recursively (binary space partition) into a few rooms joined
  by a random spanning tree of doors plus some extra doors.
* ``compact``: a small partition with dense clutter and furniture dividers that leave narrow
  passages.

Walls are cut full height at doorways; frames, leaves and the header above a framed doorway
follow from the :class:`Doorway` records (the scene builder adds them).

Everything random comes from ``numpy.random.default_rng(seed)``, so one family and seed give one
layout, bit for bit. A candidate that fails the final check (:func:`layout_problem`) is discarded
and the generator draws again from the same stream.

Passages a TurtleBot3 can live in. With ``W = passage_width_m`` (0.75 m, a real
interior door's clear opening), every layout of every family satisfies:

1. *Doorways*: every doorway's clear opening, measured on the actual geometry, is at least
   ``W``: between its jambs (the wall ends of an ``open`` doorway) and, for a ``leaf`` doorway,
   between the swung leaf and the opposite jamb (:func:`passages.doorway_clear_widths_m`).
   Doorways are drawn at least ``W`` wide, and a leaf's angle is drawn so that it leaves
   ``W + doorway_clear_slack_m`` (:func:`passages.min_leaf_angle_rad`).
2. *The way in*: a *wide robot*, a disc of radius ``W / 2 - passage_tolerance_m`` (0.35 m: half
   a 0.05 m ground-truth cell of discretisation tolerance), tested with
   :func:`ground_truth.traversable` on the layout's rasterized occupancy, with each room the
   free region of the walls with every doorway shut and its *main area* the largest
   8-connected region of wide-robot cells in it:

   a. every room's main area is reachable by the wide robot from the first start pose, and
      every doorway is reachable by it on both sides (as :func:`layout_problem` requires of the
      real robot);
   b. through every doorway the wide robot gets from the main area of the room on one side to
      the main area of the room on the other, using only those two rooms and that doorway's
      opening: so the approach to every door, the way from each door into its room and the
      way between a room's doors are all at least ``W``;
   c. in a corridor no wide-robot space is cut off from the corridor's main area: furniture
      never narrows a corridor below ``W``.

   Pockets elsewhere (behind a table, between a bed and a wall) may be narrower.

The furnisher enforces 2 object by object on a room grid aligned with the layout's grid
(:class:`furnish.RoomFurnisher` with ``wide_radius_m``); compact-family dividers leave
``divider_gap_m`` >= ``W``; :func:`layout_problem` checks 1 and 2 on the finished layout
(:func:`passages.passage_problem`).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np
from scipy import ndimage
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components, minimum_spanning_tree

from shared.params import param
from sim_bridge.layouts import ground_truth as gtm
from sim_bridge.layouts import passages
from sim_bridge.layouts.floorplan import DoorCut, Room, adjacency, door_record, plan_walls
from sim_bridge.layouts.furnish import RoomFurnisher, RoomShell, door_zone_depth_m, hsv
from sim_bridge.layouts.model import LEAF_THICKNESS_M, Box, Cylinder, Layout

logger = logging.getLogger(__name__)

FAMILIES = ("house", "apartment", "compact")

Range = tuple[float, float]


@dataclass(frozen=True)
class FamilyParams:
    """Shape, appearance and clutter of the procedural families."""

    house_size_m: tuple[tuple[float, float], tuple[float, float]] = param(
        ((12.0, 20.0), (8.0, 14.0)), "house outer size ranges (x, y)", source="doorway-explorer (docs/architecture.md Layouts)"
    )
    apartment_size_m: tuple[tuple[float, float], tuple[float, float]] = param(
        ((8.0, 12.5), (6.0, 9.5)), "apartment outer size ranges (x, y)", source="doorway-explorer"
    )
    compact_size_m: tuple[tuple[float, float], tuple[float, float]] = param(
        ((5.0, 8.0), (4.5, 6.5)), "compact outer size ranges (x, y)", source="doorway-explorer"
    )
    house_min_rooms: int = param(8, "fewest rooms of a house, corridor not counted", source="doorway-explorer (docs/architecture.md Layouts)")
    apartment_rooms: tuple[int, int] = param((4, 6), "room count range of an apartment", source="doorway-explorer (docs/architecture.md Layouts)")
    compact_rooms: tuple[int, int] = param((2, 4), "room count range of a compact layout", source="doorway-explorer (docs/architecture.md Layouts)")
    doorway_width_m: tuple[float, float] = param((0.8, 1.2), "clear doorway width range", source="doorway-explorer (docs/architecture.md Layouts)")
    compact_doorway_width_m: tuple[float, float] = param(
        (0.8, 0.95), "clear doorway width range of the compact family", source="doorway-explorer"
    )
    corridor_width_m: tuple[float, float] = param((1.3, 1.8), "house corridor width range", source="doorway-explorer")
    room_min_side_m: float = param(2.6, "shortest room side (wall centre to wall centre)", source="doorway-explorer")
    compact_room_min_side_m: float = param(2.2, "shortest room side of the compact family", source="doorway-explorer")
    room_max_side_m: float = param(4.8, "widest room along a house corridor", source="doorway-explorer")
    end_room_width_m: tuple[float, float] = param((3.5, 5.0), "width range of a room across a house end", source="doorway-explorer")
    end_room_prob: float = param(0.6, "probability of a large room across each end of a house", source="doorway-explorer")
    split_room_prob: float = param(0.5, "probability that a deep house room is split front/back", source="doorway-explorer")
    extra_door_prob: float = param(0.25, "probability of a door between rooms that are already connected", source="doorway-explorer")
    wall_thickness_m: tuple[float, float] = param((0.1, 0.16), "interior wall thickness range", source="doorway-explorer")
    outer_wall_thickness_m: float = param(0.2, "outer wall thickness", source="doorway-explorer")
    wall_height_m: tuple[float, float] = param((2.4, 2.8), "wall height range", source="doorway-explorer")
    door_height_m: tuple[float, float] = param((1.95, 2.1), "doorway clear height range", source="doorway-explorer")
    door_corner_clearance_m: float = param(
        0.3, "least wall left between a doorway and a room corner", source="doorway-explorer"
    )
    style_weights: tuple[float, float, float] = param(
        (0.3, 0.35, 0.35), "relative frequency of open, framed and leaf doorways", source="doorway-explorer"
    )
    leaf_angle_rad: tuple[float, float] = param(
        (1.35, 1.57),
        "how far door leaves stand open (from closed); per door the lower end rises so that the leaf "
        "leaves passage_width_m + doorway_clear_slack_m clear", source="doorway-explorer",
    )
    passage_width_m: float = param(
        0.75, "least clear width of every doorway and of every passage on a room's way in "
        "(corridors, door approaches, between a room's doors)",
        source="doorway-explorer: a real interior door's clear opening",
    )
    passage_tolerance_m: float = param(
        0.025, "discretisation tolerance of the rasterized passage check: the wide robot's radius is "
        "passage_width_m / 2 less this (half a 0.05 m ground-truth cell)", source="doorway-explorer",
    )
    doorway_clear_slack_m: float = param(
        0.05, "clear width beyond passage_width_m that a swung leaf is drawn to leave, so that its "
        "slanted cells pass the rasterized check at any grid alignment (one cell)", source="doorway-explorer",
    )
    door_zone_margin_m: float = param(
        0.15, "keep-out in front of a doorway reaches this far past each jamb", source="doorway-explorer"
    )
    clutter_per_m2: float = param(0.12, "floor objects per square metre of room", source="doorway-explorer")
    compact_clutter_per_m2: float = param(0.22, "floor objects per square metre, compact family", source="doorway-explorer")
    divider_gap_m: tuple[float, float] = param(
        (0.8, 1.0), "clear passage a compact-family divider leaves to the opposite wall (>= passage_width_m)",
        source="doorway-explorer: at least a real interior door's clear opening",
    )
    passage_slack_m: float = param(
        0.05, "clearance beyond the robot radius that furniture must leave in passages", source="doorway-explorer"
    )
    keep_fraction: float = param(
        0.9, "share of a room's traversable area that must stay connected to its doors", source="doorway-explorer"
    )
    start_pose_count: int = param(4, "start poses per layout", source="doorway-explorer")
    start_clearance_m: float = param(
        0.2, "clearance beyond the robot radius around a start pose", source="doorway-explorer"
    )
    max_attempts: int = param(30, "candidates drawn before giving up", source="doorway-explorer")


# Furniture catalogue: placement ("wall": backed against a wall, "free": anywhere, "cyl": an
# upright cylinder), size ranges along the wall / depth / height (cylinders: radius, -, height),
# and which list of the layout it joins.
_CATALOGUE: dict[str, tuple[str, Range, Range, Range, str]] = {
    "bed": ("wall", (1.4, 1.8), (1.9, 2.1), (0.45, 0.6), "furniture"),
    "single_bed": ("wall", (0.9, 1.0), (1.9, 2.0), (0.45, 0.6), "furniture"),
    "sofa": ("wall", (1.6, 2.2), (0.8, 0.95), (0.75, 0.9), "furniture"),
    "desk": ("wall", (1.0, 1.6), (0.6, 0.75), (0.72, 0.78), "furniture"),
    "bookcase": ("wall", (0.6, 1.2), (0.3, 0.4), (1.2, 2.0), "furniture"),
    "counter": ("wall", (1.6, 2.8), (0.6, 0.65), (0.88, 0.92), "furniture"),
    "fridge": ("wall", (0.6, 0.75), (0.65, 0.75), (1.7, 1.9), "furniture"),
    "bathtub": ("wall", (1.5, 1.7), (0.7, 0.8), (0.5, 0.6), "furniture"),
    "nightstand": ("wall", (0.4, 0.5), (0.35, 0.45), (0.45, 0.6), "furniture"),
    "console": ("wall", (0.8, 1.2), (0.3, 0.35), (0.75, 0.85), "furniture"),
    "wardrobe": ("wall", (0.8, 1.2), (0.55, 0.65), (1.9, 2.2), "wardrobe"),
    "cabinet": ("wall", (0.6, 1.2), (0.4, 0.5), (0.8, 1.1), "cabinet"),
    "table": ("free", (1.2, 1.8), (0.8, 1.0), (0.72, 0.78), "furniture"),
    "coffee_table": ("free", (0.9, 1.2), (0.5, 0.6), (0.4, 0.45), "furniture"),
    "chair": ("free", (0.42, 0.5), (0.42, 0.5), (0.8, 1.0), "furniture"),
    "armchair": ("free", (0.75, 0.9), (0.75, 0.9), (0.75, 0.9), "furniture"),
    "crate": ("free", (0.3, 0.7), (0.3, 0.7), (0.3, 0.8), "furniture"),
    "plant": ("cyl", (0.15, 0.25), (0.0, 0.0), (0.5, 1.3), "cylinder"),
    "bin": ("cyl", (0.12, 0.2), (0.0, 0.0), (0.3, 0.6), "cylinder"),
}
_RECIPES = {
    "living": ("sofa", "coffee_table", "armchair", "bookcase", "cabinet", "plant", "table", "chair", "chair"),
    "bedroom": ("bed", "wardrobe", "nightstand", "desk", "chair", "bookcase"),
    "kids": ("single_bed", "wardrobe", "desk", "chair", "crate", "crate"),
    "kitchen": ("counter", "fridge", "table", "chair", "chair", "chair", "bin", "cabinet"),
    "bath": ("bathtub", "cabinet", "bin"),
    "office": ("desk", "chair", "bookcase", "cabinet", "wardrobe", "plant"),
    "storage": ("bookcase", "cabinet", "crate", "crate", "wardrobe"),
    "corridor": ("plant", "console", "cabinet", "bin"),
}
# Wall decor: (width, height, bottom z, thickness) ranges in metres; colours as HSV ranges.
_PICTURE = ((0.4, 1.0), (0.3, 0.9), (1.0, 1.5), (0.02, 0.04))
_POSTER = ((0.7, 0.9), (1.6, 1.9), (0.25, 0.35), (0.02, 0.04))
_WINDOW = ((0.8, 1.6), (1.0, 1.4), (0.8, 1.0), (0.05, 0.05))
_PICTURE_HSV = ((0.0, 1.0), (0.2, 0.9), (0.2, 0.95))
_WINDOW_HSV = ((0.5, 0.65), (0.1, 0.35), (0.7, 0.95))
_POSTER_PROB = 0.25
_WINDOW_PROB = 0.8
_MAX_PICTURES = 2
_PICTURE_CORNER_M = 0.1
_WINDOW_CORNER_M = 0.3
# Compact-family dividers: depth and height ranges of the long piece of furniture.
_DIVIDER_DEPTH_M = (0.4, 0.6)
_DIVIDER_HEIGHT_M = (0.9, 1.8)
_DIVIDER_PROB = 0.7
_DIVIDER_MIN_LENGTH_M = 1.0
# Layout palette: walls (one base colour, jittered per wall), floor, door frames, furniture.
_WALL_HSV = ((0.0, 1.0), (0.0, 0.5), (0.5, 0.95))
_WALL_JITTER = 0.03
_WALL_SHADES = 6
_FLOOR_HSV = ((0.0, 1.0), (0.05, 0.6), (0.3, 0.85))
_FRAME_HSV = ((0.0, 1.0), (0.0, 0.6), (0.15, 0.95))
_FURNITURE_HSV = ((0.0, 1.0), (0.05, 0.7), (0.2, 0.9))
_WARDROBE_FRAME_COLOUR_PROB = 0.5
# Least distance between two start poses.
_START_SPACING_M = 1.0
# Where along a room the binary space partition cuts it, as a fraction of its side.
_SPLIT_FRACTION = (0.35, 0.65)
# Rooms smaller than this (m2) become baths or storage rooms.
_SMALL_ROOM_M2 = 7.5
_SCATTER = ("crate", "chair", "plant", "bin", "armchair", "cabinet", "wardrobe", "crate")
_RECIPE_ITEM_PROB = 0.85
_TRIES_PER_ITEM = 6


def generate(family: str, seed: int, params: FamilyParams | None = None) -> Layout:
    """The layout of ``family`` (one of :data:`FAMILIES`) for ``seed`` (an int >= 0)."""
    if family not in FAMILIES:
        raise ValueError(f"unknown layout family {family!r}; choose one of {FAMILIES}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be a non-negative int, got {seed!r}")
    params = params or FamilyParams()
    _check_params(params)
    rng = np.random.default_rng(int(seed))
    gt = gtm.GroundTruthParams()
    for attempt in range(params.max_attempts):
        thickness = float(rng.uniform(*params.wall_thickness_m))
        plan = _PLANNERS[family](rng, params, thickness)
        if plan is None:
            continue
        rooms, cuts = plan
        layout = _build(family, int(seed), rooms, cuts, thickness, rng, params, gt)
        spec = gtm.grid_spec(layout, gt)
        occ = gtm.rasterize(layout, spec, gt)
        layout.start_poses = _start_poses(rooms, occ, spec, rng, params, gt)
        if len(layout.start_poses) < params.start_pose_count:
            problem = "too few start poses"
        else:
            problem = layout_problem(layout, rooms, gt, occ, params)
        if problem is None:
            return layout
        logger.warning("%s seed %d attempt %d discarded: %s", family, seed, attempt, problem)
    raise RuntimeError(f"no valid {family} layout for seed {seed} in {params.max_attempts} attempts")


def _check_params(p: FamilyParams) -> None:
    """Raise ValueError when the passage parameters cannot give the guarantees of the module."""
    passages.wide_radius_m(p.passage_width_m, p.passage_tolerance_m)
    for name in ("doorway_width_m", "compact_doorway_width_m", "divider_gap_m"):
        lo, hi = getattr(p, name)
        if not (math.isfinite(lo) and math.isfinite(hi) and p.passage_width_m <= lo <= hi):
            raise ValueError(
                f"{name} {(lo, hi)} must be an ordered range starting at passage_width_m "
                f"({p.passage_width_m} m) or more"
            )
    lo, hi = p.leaf_angle_rad
    if not (0.0 < lo <= hi <= 0.5 * math.pi):
        raise ValueError(f"leaf_angle_rad {(lo, hi)} must be an ordered range within (0, pi/2]")
    if not (math.isfinite(p.doorway_clear_slack_m) and p.doorway_clear_slack_m >= 0):
        raise ValueError(f"doorway_clear_slack_m must be >= 0, got {p.doorway_clear_slack_m}")


# Plans -----------------------------------------------------------------------------------------


def _partition(rng: np.random.Generator, lo: float, hi: float, min_w: float, max_w: float,
               at_least: int) -> list[tuple[float, float]]:
    """Split ``[lo, hi]`` into widths within ``[min_w, max_w]`` where possible."""
    length = hi - lo
    n_lo = max(1, math.ceil(length / max_w), at_least)
    n_hi = max(1, math.floor(length / min_w))
    n = int(rng.integers(min(n_lo, n_hi), n_hi + 1))
    widths = min_w + (length - n * min_w) * rng.dirichlet(np.full(n, 3.0))
    edges = lo + np.concatenate([[0.0], np.cumsum(widths)])
    edges[-1] = hi
    return [(float(a), float(b)) for a, b in zip(edges[:-1], edges[1:])]


def _room_kinds(rooms: list[Room], rng: np.random.Generator) -> None:
    """Name rooms by size: the largest is the living room, small ones baths or storage."""
    order = sorted((i for i, r in enumerate(rooms) if r.kind != "corridor"), key=lambda i: -rooms[i].area_m2)
    kitchen_done = False
    for rank, i in enumerate(order):
        r = rooms[i]
        if rank == 0:
            r.kind = "living"
        elif r.area_m2 < _SMALL_ROOM_M2:
            r.kind = str(rng.choice(["bath", "storage"]))
        elif not kitchen_done:
            r.kind, kitchen_done = "kitchen", True
        else:
            r.kind = str(rng.choice(["bedroom", "bedroom", "kids", "office"]))


def _house_plan(rng: np.random.Generator, p: FamilyParams, t: float):
    w = float(rng.uniform(*p.house_size_m[0]))
    h = float(rng.uniform(*p.house_size_m[1]))
    cw = float(rng.uniform(*p.corridor_width_m))
    mn = p.room_min_side_m
    db = float(rng.uniform(mn, h - cw - mn))
    rooms: list[Room] = []
    xa, xb = 0.0, w
    min_run = 3 * mn
    if rng.random() < p.end_room_prob:
        wl = float(rng.uniform(*p.end_room_width_m))
        if xb - xa - wl >= min_run:
            rooms.append(Room(0.0, 0.0, wl, h))
            xa = wl
    if rng.random() < p.end_room_prob:
        wr = float(rng.uniform(*p.end_room_width_m))
        if xb - xa - wr >= min_run:
            rooms.append(Room(w - wr, 0.0, w, h))
            xb = w - wr
    n_end = len(rooms)
    corridor = len(rooms)
    rooms.append(Room(xa, db, xb, db + cw, "corridor"))
    per_side = math.ceil(max(0, p.house_min_rooms - n_end) / 2)
    tree: list[tuple[int, int]] = [(i, corridor) for i in range(n_end)]
    for y0, y1, front_at_top in ((0.0, db, True), (db + cw, h, False)):
        for x0, x1 in _partition(rng, xa, xb, mn, p.room_max_side_m, per_side):
            depth = y1 - y0
            if depth >= 2 * mn and rng.random() < p.split_room_prob:
                cut = float(rng.uniform(y0 + mn, y1 - mn))
                front = Room(x0, cut, x1, y1) if front_at_top else Room(x0, y0, x1, cut)
                back = Room(x0, y0, x1, cut) if front_at_top else Room(x0, cut, x1, y1)
                rooms += [front, back]
                tree += [(len(rooms) - 2, corridor), (len(rooms) - 1, len(rooms) - 2)]
            else:
                rooms.append(Room(x0, y0, x1, y1))
                tree.append((len(rooms) - 1, corridor))
    if len(rooms) - 1 < p.house_min_rooms:
        return None
    _room_kinds(rooms, rng)
    return _doors(rooms, tree, rng, p, t, p.doorway_width_m)


def _bsp_plan(rng: np.random.Generator, p: FamilyParams, t: float, size: tuple[Range, Range],
              count: tuple[int, int], min_side: float, widths: Range):
    w = float(rng.uniform(*size[0]))
    h = float(rng.uniform(*size[1]))
    target = int(rng.integers(count[0], count[1] + 1))
    rooms = [Room(0.0, 0.0, w, h)]
    while len(rooms) < target:
        splittable = [
            i for i in np.argsort([-r.area_m2 for r in rooms], kind="stable")
            if max(rooms[i].width_m, rooms[i].depth_m) >= 2 * min_side
        ]
        if not splittable:
            return None
        r = rooms.pop(int(splittable[0]))
        can_x, can_y = r.width_m >= 2 * min_side, r.depth_m >= 2 * min_side
        along_x = can_x and (not can_y or r.width_m >= r.depth_m)
        lo, hi = (r.x0, r.x1) if along_x else (r.y0, r.y1)
        f0, f1 = _SPLIT_FRACTION
        cut = float(np.clip(rng.uniform(lo + f0 * (hi - lo), lo + f1 * (hi - lo)), lo + min_side, hi - min_side))
        if along_x:
            rooms += [Room(r.x0, r.y0, cut, r.y1), Room(cut, r.y0, r.x1, r.y1)]
        else:
            rooms += [Room(r.x0, r.y0, r.x1, cut), Room(r.x0, cut, r.x1, r.y1)]
    _room_kinds(rooms, rng)
    need = widths[0] + 2 * (p.door_corner_clearance_m + 0.5 * t)
    adj = adjacency(rooms, need)
    if not adj:
        return None
    pairs = sorted(adj)
    weights = rng.uniform(1.0, 2.0, len(pairs))
    n = len(rooms)
    graph = coo_matrix((weights, ([a for a, _ in pairs], [b for _, b in pairs])), shape=(n, n))
    if connected_components(graph, directed=False)[0] != 1:
        return None
    mst = minimum_spanning_tree(graph).tocoo()
    tree = sorted(zip(mst.row.tolist(), mst.col.tolist()))
    return _doors(rooms, tree, rng, p, t, widths)


def _apartment_plan(rng: np.random.Generator, p: FamilyParams, t: float):
    return _bsp_plan(rng, p, t, p.apartment_size_m, p.apartment_rooms, p.room_min_side_m, p.doorway_width_m)


def _compact_plan(rng: np.random.Generator, p: FamilyParams, t: float):
    return _bsp_plan(rng, p, t, p.compact_size_m, p.compact_rooms, p.compact_room_min_side_m,
                     p.compact_doorway_width_m)


def _zone_rects(cut: DoorCut, rooms: list[Room], t: float, p: FamilyParams, gt: gtm.GroundTruthParams):
    """Axis-aligned keep-out rectangles ``(room, x0, y0, x1, y1, leaf)`` of a cut on both sides."""
    out = []
    half = 0.5 * cut.width_m + p.door_zone_margin_m
    for room in (cut.a, cut.b):
        r = rooms[room]
        leaf = cut.swing_room == room
        depth = door_zone_depth_m(cut.width_m, leaf, gt)
        toward = 1.0 if (r.centre[1] if cut.horizontal else r.centre[0]) > cut.line else -1.0
        n0 = cut.line + toward * 0.5 * t
        n1 = n0 + toward * depth
        lo, hi = sorted((n0, n1))
        if cut.horizontal:
            out.append((room, cut.along - half, lo, cut.along + half, hi, leaf))
        else:
            out.append((room, lo, cut.along - half, hi, cut.along + half, leaf))
    return out


def _overlaps(a, b, gap_m: float) -> bool:
    """Zones in the same room conflict when one of them is a leaf's swing and they overlap, or
    when both are and they leave less than ``gap_m`` between them (so that two swung leaves
    never box in the way past them)."""
    g = gap_m if a[5] and b[5] else 0.0
    return (
        a[0] == b[0] and (a[5] or b[5])
        and a[1] < b[3] + g and b[1] < a[3] + g and a[2] < b[4] + g and b[2] < a[4] + g
    )


def _doors(rooms: list[Room], tree: list[tuple[int, int]], rng: np.random.Generator, p: FamilyParams,
           t: float, widths: Range):
    """Door cuts for the spanning ``tree`` (all required) and some extra adjacent pairs."""
    gt = gtm.GroundTruthParams()
    need = widths[0] + 2 * (p.door_corner_clearance_m + 0.5 * t)
    adj = adjacency(rooms, need)
    tree_set = {tuple(sorted(e)) for e in tree}
    extras = [e for e in sorted(adj) if e not in tree_set and rng.random() < p.extra_door_prob]
    cuts: list[DoorCut] = []
    zones: list[tuple] = []
    styles = ("open", "framed", "leaf")
    # Narrowest door whose leaf, swung to the widest angle, leaves the clear target.
    leaf_clear = p.passage_width_m + p.doorway_clear_slack_m
    leaf_min_w = (leaf_clear + 0.5 * LEAF_THICKNESS_M) / math.sin(p.leaf_angle_rad[1]) + 0.5 * LEAF_THICKNESS_M
    leaf_min_w += 1e-9
    weights = np.asarray(p.style_weights, dtype=np.float64)
    weights = weights / weights.sum()
    for a, b in [tuple(sorted(e)) for e in tree] + extras:
        edge = adj.get((a, b))
        if edge is None:
            if (a, b) in tree_set:
                return None
            continue
        horizontal, line, lo, hi = edge
        placed = None
        style = str(rng.choice(styles, p=weights))
        for trial in range(_TRIES_PER_ITEM):
            if trial == _TRIES_PER_ITEM // 2 and style == "leaf":
                style = "framed"
            room_w = hi - lo - 2 * (p.door_corner_clearance_m + 0.5 * t)
            w_hi = min(widths[1], room_w)
            if style == "leaf" and leaf_min_w > w_hi:
                style = "framed"
            w_lo = max(widths[0], leaf_min_w) if style == "leaf" else widths[0]
            width = float(rng.uniform(w_lo, w_hi))
            margin = p.door_corner_clearance_m + 0.5 * t + 0.5 * width
            along = float(rng.uniform(lo + margin, hi - margin))
            swing = -1
            if style == "leaf":
                kinds = (rooms[a].kind, rooms[b].kind)
                if "corridor" in kinds:
                    swing = b if kinds[0] == "corridor" else a
                else:
                    swing = a if rng.random() < 0.5 else b
            # The leaf leaves the clear target: its least angle rises for narrow doors.
            least = passages.min_leaf_angle_rad(width, leaf_clear)
            angle_lo = min(max(p.leaf_angle_rad[0], least if least is not None else math.inf), p.leaf_angle_rad[1])
            cut = DoorCut(a, b, horizontal, line, along, width, style, swing, bool(rng.random() < 0.5),
                          float(rng.uniform(angle_lo, p.leaf_angle_rad[1])))
            rects = _zone_rects(cut, rooms, t, p, gt)
            if not any(_overlaps(r, z, p.passage_width_m) for r in rects for z in zones):
                placed = cut
                break
        if placed is None:
            if (a, b) in tree_set:
                return None
            continue
        cuts.append(placed)
        zones += _zone_rects(placed, rooms, t, p, gt)
    return rooms, cuts


_PLANNERS = {"house": _house_plan, "apartment": _apartment_plan, "compact": _compact_plan}


# Building and furnishing ---------------------------------------------------------------------


def _room_shell(room: Room, bounds: tuple[float, float, float, float], cuts: list[DoorCut],
                doorways, t: float, t_out: float) -> RoomShell:
    eps = 1e-6
    xmin, ymin, xmax, ymax = bounds
    outer = {
        "S": abs(room.y0 - ymin) < eps, "N": abs(room.y1 - ymax) < eps,
        "W": abs(room.x0 - xmin) < eps, "E": abs(room.x1 - xmax) < eps,
    }
    th = {s: (t_out if o else t) for s, o in outer.items()}
    inner = (room.x0 + 0.5 * th["W"], room.y0 + 0.5 * th["S"], room.x1 - 0.5 * th["E"], room.y1 - 0.5 * th["N"])
    doors = []
    for cut, d in zip(cuts, doorways):
        if cut.horizontal and abs(cut.line - room.y0) < eps and room.x0 < cut.along < room.x1:
            doors.append((d, "S"))
        elif cut.horizontal and abs(cut.line - room.y1) < eps and room.x0 < cut.along < room.x1:
            doors.append((d, "N"))
        elif not cut.horizontal and abs(cut.line - room.x0) < eps and room.y0 < cut.along < room.y1:
            doors.append((d, "W"))
        elif not cut.horizontal and abs(cut.line - room.x1) < eps and room.y0 < cut.along < room.y1:
            doors.append((d, "E"))
    return RoomShell(inner, frozenset(s for s, o in outer.items() if o), tuple(doors))


def _furniture_color(rng: np.random.Generator):
    return hsv(rng, *_FURNITURE_HSV)


def _try_item(f: RoomFurnisher, name: str, rng: np.random.Generator, frame_colors) -> bool:
    placement, a_rng, b_rng, h_rng, where = _CATALOGUE[name]
    for _ in range(_TRIES_PER_ITEM):
        height = float(rng.uniform(*h_rng))
        if placement == "cyl":
            radius = float(rng.uniform(*a_rng))
            spot = f.free_spot(radius)
            if spot is None:
                return False
            if f.place_floor(Cylinder(spot[0], spot[1], radius, height, _furniture_color(rng))):
                return True
            continue
        along, depth = float(rng.uniform(*a_rng)), float(rng.uniform(*b_rng))
        if where == "wardrobe" and frame_colors and rng.random() < _WARDROBE_FRAME_COLOUR_PROB:
            color = frame_colors[int(rng.integers(len(frame_colors)))]
        else:
            color = _furniture_color(rng)
        kind = where if where in ("wardrobe", "cabinet") else "furniture"
        if placement == "wall":
            pose = f.against_wall(along, depth)
            if pose is None:
                continue
            cx, cy, yaw, _ = pose
        else:
            spot = f.free_spot(0.5 * math.hypot(along, depth))
            if spot is None:
                return False
            cx, cy = spot
            axis = 0.5 * math.pi * int(rng.integers(2))
            yaw = float(rng.uniform(-math.pi, math.pi)) if name in ("chair", "crate", "armchair") else axis
        box = Box(cx, cy, along, depth, height, yaw, 0.0, color, kind)
        if f.place_floor(box, distractor=kind != "furniture"):
            return True
    return False


def _try_divider(f: RoomFurnisher, rng: np.random.Generator, p: FamilyParams) -> bool:
    """A long piece of furniture from one wall towards the opposite one, leaving a narrow gap."""
    x0, y0, x1, y1 = f.shell.inner
    for _ in range(_TRIES_PER_ITEM):
        gap = float(rng.uniform(*p.divider_gap_m))
        depth = float(rng.uniform(*_DIVIDER_DEPTH_M))
        height = float(rng.uniform(*_DIVIDER_HEIGHT_M))
        s = ("S", "N", "W", "E")[int(rng.integers(4))]
        span = (y1 - y0) if s in ("S", "N") else (x1 - x0)
        length = span - gap - 0.02
        if length < _DIVIDER_MIN_LENGTH_M:
            continue
        pose = f.against_wall(depth, length, s)
        if pose is None:
            continue
        cx, cy, yaw, _ = pose
        if f.place_floor(Box(cx, cy, depth, length, height, yaw, 0.0, _furniture_color(rng), "furniture")):
            return True
    return False


def _decorate(f: RoomFurnisher, rng: np.random.Generator) -> None:
    """Pictures on any wall, windows on outside walls: thin boxes lifted off the floor."""
    for _ in range(int(rng.integers(0, _MAX_PICTURES + 1))):
        for _ in range(_TRIES_PER_ITEM):
            # Some pictures are door-sized posters: the most door-like distractor.
            sizes = _POSTER if rng.random() < _POSTER_PROB else _PICTURE
            width, height, z, thick = (float(rng.uniform(*r)) for r in sizes)
            spot = f.wall_spot(width, thick, ("S", "N", "W", "E"), _PICTURE_CORNER_M)
            if spot is None:
                continue
            box = Box(spot[0], spot[1], width, thick, height, spot[2], z, hsv(rng, *_PICTURE_HSV), "picture")
            if f.place_on_wall(box):
                break
    for side in sorted(f.shell.outer_sides):
        if rng.random() > _WINDOW_PROB:
            continue
        for _ in range(_TRIES_PER_ITEM):
            width, height, z, thick = (float(rng.uniform(*r)) for r in _WINDOW)
            spot = f.wall_spot(width, thick, (side,), _WINDOW_CORNER_M)
            if spot is None:
                continue
            box = Box(spot[0], spot[1], width, thick, height, spot[2], z, hsv(rng, *_WINDOW_HSV), "window")
            if f.place_on_wall(box):
                break


def _build(family: str, seed: int, rooms: list[Room], cuts: list[DoorCut], t: float,
           rng: np.random.Generator, p: FamilyParams, gt: gtm.GroundTruthParams) -> Layout:
    wall_h = float(rng.uniform(*p.wall_height_m))
    base = hsv(rng, *_WALL_HSV)
    wall_colors = [
        tuple(round(float(np.clip(c + rng.normal(0.0, _WALL_JITTER), 0.0, 1.0)), 4) for c in base)
        for _ in range(_WALL_SHADES)
    ]
    walls = plan_walls(rooms, cuts, t, p.outer_wall_thickness_m, wall_h, wall_colors)
    door_h = float(rng.uniform(*p.door_height_m))
    doorways = [
        door_record(c, rooms, t, door_h, hsv(rng, *_FRAME_HSV)) for c in cuts
    ]
    bounds = (min(r.x0 for r in rooms), min(r.y0 for r in rooms), max(r.x1 for r in rooms), max(r.y1 for r in rooms))
    layout = Layout(
        name=f"{family}-{seed}", walls=walls, doorways=doorways,
        floor_color=hsv(rng, *_FLOOR_HSV), family=family, seed=seed,
    )
    frame_colors = [d.frame_color for d in doorways]
    density = p.compact_clutter_per_m2 if family == "compact" else p.clutter_per_m2
    # The ground-truth grid's origin (the plan's corner less the margin; furniture stays inside):
    # the furnishers' room grids share its lattice, so that their passage checks are the final one's.
    lattice = (bounds[0] - gt.margin_m, bounds[1] - gt.margin_m)
    wide = passages.wide_radius_m(p.passage_width_m, p.passage_tolerance_m)
    for room in rooms:
        shell = _room_shell(room, bounds, cuts, doorways, t, p.outer_wall_thickness_m)
        f = RoomFurnisher(shell, walls, doorways, rng, gt, p.passage_slack_m, p.keep_fraction, p.door_zone_margin_m,
                          wide_radius_m=wide, corridor=room.kind == "corridor", lattice_xy_m=lattice)
        if family == "compact" and room.kind != "corridor" and rng.random() < _DIVIDER_PROB:
            _try_divider(f, rng, p)
        for name in _RECIPES.get(room.kind, ()):
            if rng.random() < _RECIPE_ITEM_PROB:
                _try_item(f, name, rng, frame_colors)
        target = int(round(density * shell.area_m2))
        placed = len(f.furniture) + len(f.distractors) + len(f.cylinders)
        for _ in range(3 * max(0, target - placed)):
            if len(f.furniture) + len(f.distractors) + len(f.cylinders) >= target:
                break
            _try_item(f, str(rng.choice(_SCATTER)), rng, frame_colors)
        _decorate(f, rng)
        layout.furniture += f.furniture
        layout.distractors += f.distractors
        layout.cylinders += f.cylinders
    return layout


def _largest_inner(mask: np.ndarray) -> np.ndarray:
    """The largest 8-connected component of ``mask`` not touching the grid border."""
    labels, n = ndimage.label(mask, structure=np.ones((3, 3), dtype=bool))
    sizes = np.bincount(labels.ravel(), minlength=n + 1)
    sizes[np.unique(np.concatenate([labels[0], labels[-1], labels[:, 0], labels[:, -1]]))] = 0
    sizes[0] = 0
    return labels == int(np.argmax(sizes)) if sizes.any() else np.zeros(mask.shape, dtype=bool)


def _start_poses(rooms: list[Room], occ: np.ndarray, spec, rng: np.random.Generator, p: FamilyParams,
                 gt: gtm.GroundTruthParams) -> list[tuple[float, float, float]]:
    """Start poses in distinct rooms (corridor last; rooms repeat when there are too few), on
    cells of the building's traversable region with the start clearance that the wide robot of
    the passage rule also reaches (never in a narrow pocket), at least a metre apart."""
    clear = gtm.clearance_m(occ, spec.resolution_m)
    main = _largest_inner(clear >= gt.robot_radius_m)
    main &= _largest_inner(clear >= passages.wide_radius_m(p.passage_width_m, p.passage_tolerance_m))
    good = main & (clear >= gt.robot_radius_m + p.start_clearance_m)
    gx, gy = spec.cell_centres()
    order = [int(i) for i in rng.permutation(len(rooms))]
    order.sort(key=lambda i: rooms[i].kind == "corridor")
    poses: list[tuple[float, float, float]] = []
    for _round in range(p.start_pose_count):
        for i in order:
            if len(poses) >= p.start_pose_count:
                return poses
            r = rooms[i]
            cells = np.stack([gx[good], gy[good]], axis=1)
            cells = cells[(cells[:, 0] > r.x0) & (cells[:, 0] < r.x1) & (cells[:, 1] > r.y0) & (cells[:, 1] < r.y1)]
            if poses and len(cells):
                taken = np.array([q[:2] for q in poses])
                far = np.min(np.linalg.norm(cells[:, None, :] - taken[None, :, :], axis=2), axis=1) > _START_SPACING_M
                cells = cells[far]
            if len(cells):
                x, y = cells[int(rng.integers(len(cells)))]
                poses.append((float(x), float(y), float(rng.uniform(-math.pi, math.pi))))
    return poses


def layout_problem(layout: Layout, rooms: list[Room] | None = None,
                   gt: gtm.GroundTruthParams | None = None, occupied: np.ndarray | None = None,
                   params: FamilyParams | None = None) -> str | None:
    """Why ``layout`` fails the family guarantees, or None when every doorway side, every start
    pose and (given ``rooms``) every room is reachable by the robot, and the passage rule of the
    module holds (with ``params``' passage width; given ``rooms``, those of kind ``corridor`` are
    corridors). ``occupied`` may pass the layout's rasterization on its ground-truth grid when
    it is at hand."""
    gt = gt or gtm.GroundTruthParams()
    params = params or FamilyParams()
    spec = gtm.grid_spec(layout, gt)
    occ = gtm.rasterize(layout, spec, gt) if occupied is None else occupied
    reach = gtm.reachable_from_occupancy(layout, occ, spec, gt)
    sides = gtm.doorway_sides_reachable(layout, reach, spec, gt)
    if not sides.all():
        bad = np.flatnonzero(~sides.all(axis=1)).tolist()
        return f"doorways {bad} not reachable on both sides"
    rc = spec.world_to_cell(np.array([q[:2] for q in layout.start_poses]))
    if not (spec.inside(rc).all() and reach[rc[:, 0], rc[:, 1]].all()):
        return "a start pose is outside the reachable area"
    if rooms:
        gx, gy = spec.cell_centres()
        for i, r in enumerate(rooms):
            inside = (gx > r.x0) & (gx < r.x1) & (gy > r.y0) & (gy < r.y1)
            if not (reach & inside).any():
                return f"room {i} ({r.kind}) is not reachable"
    corridors = np.array([r.centre for r in rooms or () if r.kind == "corridor"], dtype=np.float64)
    return passages.passage_problem(layout, occ, spec, gt, params.passage_width_m, params.passage_tolerance_m,
                                    corridors)
