"""Rectilinear floor plans: rooms as rectangles, doors cut into the walls they share.

A plan is a set of axis-aligned rooms tiling an outer rectangle. Room edges are wall centre
lines; the walls of a plan are the union of all room edges on each line, minus the door gaps.
The procedural families build plans; :func:`plan_walls` and :func:`door_record` turn them into
layout walls and doorways.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sim_bridge.layouts.model import Doorway, Rgb, Wall

# Coordinates closer than this are the same wall line (plans are built from exact split values,
# so this only absorbs float round-off).
_LINE_EPS_M = 1e-6


@dataclass
class Room:
    """An axis-aligned room between wall centre lines ``x0..x1`` and ``y0..y1`` (metres)."""

    x0: float
    y0: float
    x1: float
    y1: float
    kind: str = "room"

    @property
    def width_m(self) -> float:
        return self.x1 - self.x0

    @property
    def depth_m(self) -> float:
        return self.y1 - self.y0

    @property
    def area_m2(self) -> float:
        return self.width_m * self.depth_m

    @property
    def centre(self) -> tuple[float, float]:
        return (0.5 * (self.x0 + self.x1), 0.5 * (self.y0 + self.y1))


@dataclass
class DoorCut:
    """A door between rooms ``a`` and ``b`` on their shared wall line.

    ``horizontal``: the wall runs along x at ``y = line``; else along y at ``x = line``.
    ``along`` is the door centre's coordinate along the wall; ``swing_room`` the room a leaf
    opens into (-1: no leaf).
    """

    a: int
    b: int
    horizontal: bool
    line: float
    along: float
    width_m: float
    style: str = "open"
    swing_room: int = -1
    hinge_flip: bool = False
    leaf_angle_rad: float = 0.0

    @property
    def centre(self) -> tuple[float, float]:
        return (self.along, self.line) if self.horizontal else (self.line, self.along)


def shared_edge(ra: Room, rb: Room) -> tuple[bool, float, float, float] | None:
    """``(horizontal, line, lo, hi)`` of the wall two rooms share, or None when they only touch
    at a corner or not at all."""
    for horizontal, (a_lo, a_hi, b_lo, b_hi), pairs in (
        (True, (ra.x0, ra.x1, rb.x0, rb.x1), ((ra.y1, rb.y0), (ra.y0, rb.y1))),
        (False, (ra.y0, ra.y1, rb.y0, rb.y1), ((ra.x1, rb.x0), (ra.x0, rb.x1))),
    ):
        for p, q in pairs:
            if abs(p - q) < _LINE_EPS_M:
                lo, hi = max(a_lo, b_lo), min(a_hi, b_hi)
                if hi - lo > _LINE_EPS_M:
                    return horizontal, p, lo, hi
    return None


def adjacency(rooms: list[Room], min_shared_m: float) -> dict[tuple[int, int], tuple]:
    """Pairs ``(i, j)``, ``i < j``, of rooms sharing at least ``min_shared_m`` of wall."""
    out = {}
    for i in range(len(rooms)):
        for j in range(i + 1, len(rooms)):
            e = shared_edge(rooms[i], rooms[j])
            if e is not None and e[3] - e[2] >= min_shared_m:
                out[(i, j)] = e
    return out


def _union(intervals: list[tuple[float, float]]) -> list[tuple[float, float]]:
    out: list[list[float]] = []
    for lo, hi in sorted(intervals):
        if out and lo <= out[-1][1] + _LINE_EPS_M:
            out[-1][1] = max(out[-1][1], hi)
        else:
            out.append([lo, hi])
    return [(a, b) for a, b in out]


def _subtract(
    intervals: list[tuple[float, float]], holes: list[tuple[float, float]]
) -> list[tuple[float, float]]:
    out = []
    for lo, hi in intervals:
        pieces = [(lo, hi)]
        for h0, h1 in holes:
            nxt = []
            for a, b in pieces:
                if h1 <= a or h0 >= b:
                    nxt.append((a, b))
                    continue
                if h0 > a:
                    nxt.append((a, h0))
                if h1 < b:
                    nxt.append((h1, b))
            pieces = nxt
        out += [(a, b) for a, b in pieces if b - a > _LINE_EPS_M]
    return out


def plan_walls(
    rooms: list[Room],
    doors: list[DoorCut],
    thickness_m: float,
    outer_thickness_m: float,
    height_m: float,
    colors: list[Rgb],
) -> list[Wall]:
    """Walls of a plan, cut at its doors.

    Each wall line is the union of the room edges lying on it; lines on the plan's bounding
    rectangle get ``outer_thickness_m``. ``colors`` are drawn from in turn, one per wall.
    """
    xmin = min(r.x0 for r in rooms)
    xmax = max(r.x1 for r in rooms)
    ymin = min(r.y0 for r in rooms)
    ymax = max(r.y1 for r in rooms)
    lines: dict[tuple[bool, float], list[tuple[float, float]]] = {}

    def key(horizontal: bool, c: float) -> tuple[bool, float]:
        for k in lines:
            if k[0] == horizontal and abs(k[1] - c) < _LINE_EPS_M:
                return k
        return (horizontal, c)

    for r in rooms:
        for horizontal, c, lo, hi in (
            (True, r.y0, r.x0, r.x1), (True, r.y1, r.x0, r.x1),
            (False, r.x0, r.y0, r.y1), (False, r.x1, r.y0, r.y1),
        ):
            lines.setdefault(key(horizontal, c), []).append((lo, hi))
    walls: list[Wall] = []
    for (horizontal, c), spans in sorted(lines.items()):
        holes = [
            (d.along - 0.5 * d.width_m, d.along + 0.5 * d.width_m)
            for d in doors
            if d.horizontal == horizontal and abs(d.line - c) < _LINE_EPS_M
        ]
        outer = (
            min(abs(c - ymin), abs(c - ymax)) < _LINE_EPS_M
            if horizontal
            else min(abs(c - xmin), abs(c - xmax)) < _LINE_EPS_M
        )
        t = outer_thickness_m if outer else thickness_m
        for lo, hi in _subtract(_union(spans), holes):
            color = colors[len(walls) % len(colors)]
            if horizontal:
                walls.append(Wall(lo, c, hi, c, t, height_m, color))
            else:
                walls.append(Wall(c, lo, c, hi, t, height_m, color))
    return walls


def door_record(
    cut: DoorCut, rooms: list[Room], wall_thickness_m: float, height_m: float, frame_color: Rgb
) -> Doorway:
    """The :class:`Doorway` of a cut: direction along the wall, leaf swung into ``swing_room``.

    ``hinge_flip`` turns the direction by pi, which moves the hinge to the other jamb; the sign
    of the leaf angle is then chosen so that the leaf opens into ``swing_room``.
    """
    direction = 0.0 if cut.horizontal else 0.5 * math.pi
    if cut.hinge_flip:
        direction += math.pi
    angle = 0.0
    if cut.style == "leaf":
        n = np.array([-math.sin(direction), math.cos(direction)])
        cx, cy = cut.centre
        to_room = np.array(rooms[cut.swing_room].centre) - (cx, cy)
        side = 1.0 if float(n @ to_room) > 0 else -1.0
        angle = side * abs(cut.leaf_angle_rad)
    cx, cy = cut.centre
    return Doorway(
        cx, cy, cut.width_m, direction, cut.style, height_m, wall_thickness_m,
        angle if cut.style == "leaf" else Doorway.leaf_angle_rad, frame_color,
    )
