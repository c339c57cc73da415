"""The layout model: everything a scene, a metric or a test needs to know about a building.

All coordinates are world metres in the REP-103 frame (z up); angles are radians. Walls are
segments already cut at their doorways: a doorway is the gap itself, and its frame or leaf is
geometry that the scene builder adds from the :class:`Doorway` record.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path

DOORWAY_STYLES = ("open", "framed", "leaf")
DISTRACTOR_KINDS = ("wardrobe", "picture", "window", "cabinet")

# Door frame and leaf proportions (ordinary interior doors); the scene and the ground truth both
# build frames and leaves through Doorway.frame_boxes / Doorway.leaf_box so that they agree.
FRAME_WIDTH_M = 0.07
FRAME_PROTRUSION_M = 0.02
LINTEL_HEIGHT_M = 0.08
LEAF_THICKNESS_M = 0.04

Rgb = tuple[float, float, float]


@dataclass
class Wall:
    """A straight wall: centre line from (x0, y0) to (x1, y1).

    The solid is the rectangle around that segment, ``thickness_m`` wide, without end caps: a
    wall covers exactly the length of its segment, so a doorway gap between two collinear walls
    is the distance between their facing end points.
    """

    x0: float
    y0: float
    x1: float
    y1: float
    thickness_m: float = 0.12
    height_m: float = 2.5
    color: Rgb = (0.85, 0.85, 0.82)


@dataclass
class Doorway:
    """A passage through a wall.

    ``direction_rad`` is the direction of the wall line the doorway sits in; the passage
    normal is ``direction_rad + pi/2``. ``width_m`` is the clear opening between jambs.
    ``leaf_angle_rad`` is how far a ``leaf``-style door is swung open from closed.
    """

    cx: float
    cy: float
    width_m: float
    direction_rad: float
    style: str = "open"
    height_m: float = 2.0
    wall_thickness_m: float = 0.12
    leaf_angle_rad: float = 1.4
    frame_color: Rgb = (0.55, 0.4, 0.25)

    def _axes(self) -> tuple[tuple[float, float], tuple[float, float]]:
        d = (math.cos(self.direction_rad), math.sin(self.direction_rad))
        return d, (-d[1], d[0])

    def frame_boxes(self) -> list[Box]:
        """Jambs and lintel of a ``framed`` or ``leaf`` doorway (empty for ``open``).

        The jambs stand just outside the clear opening, over the wall ends, and stand proud of
        both wall faces; the lintel spans them at ``height_m``.
        """
        if self.style == "open":
            return []
        d, _ = self._axes()
        depth = self.wall_thickness_m + 2 * FRAME_PROTRUSION_M
        off = 0.5 * (self.width_m + FRAME_WIDTH_M)
        boxes = [
            Box(self.cx + k * off * d[0], self.cy + k * off * d[1], FRAME_WIDTH_M, depth,
                self.height_m + LINTEL_HEIGHT_M, self.direction_rad, 0.0, self.frame_color, "frame")
            for k in (-1.0, 1.0)
        ]
        boxes.append(
            Box(self.cx, self.cy, self.width_m, depth, LINTEL_HEIGHT_M, self.direction_rad,
                self.height_m, self.frame_color, "frame")
        )
        return boxes

    def leaf_box(self) -> Box | None:
        """The door leaf of a ``leaf`` doorway, swung open by ``leaf_angle_rad`` (else None).

        The hinge is at the jamb on the ``-direction`` side, on the wall face towards which the
        leaf swings; a positive angle swings it to the left of ``direction_rad`` (towards the
        passage normal), a negative one to the right. At angle 0 it lies flat over the opening.
        """
        if self.style != "leaf":
            return None
        d, n = self._axes()
        side = 1.0 if self.leaf_angle_rad >= 0 else -1.0
        hinge_along = -0.5 * self.width_m + 0.5 * LEAF_THICKNESS_M
        hinge_normal = side * 0.5 * (self.wall_thickness_m + LEAF_THICKNESS_M)
        yaw = self.direction_rad + self.leaf_angle_rad
        u = (math.cos(yaw), math.sin(yaw))
        half = 0.5 * (self.width_m - LEAF_THICKNESS_M)
        cx = self.cx + hinge_along * d[0] + hinge_normal * n[0] + half * u[0]
        cy = self.cy + hinge_along * d[1] + hinge_normal * n[1] + half * u[1]
        return Box(cx, cy, self.width_m - LEAF_THICKNESS_M, LEAF_THICKNESS_M, self.height_m,
                   yaw, 0.0, self.frame_color, "leaf")


@dataclass
class Box:
    """An axis-aligned (up to yaw) box resting on the floor or, with ``z_m``, lifted above it.

    Used for furniture and for door-like distractors (``kind`` in :data:`DISTRACTOR_KINDS`).
    ``z_m`` is the height of the box's bottom face.
    """

    cx: float
    cy: float
    sx_m: float
    sy_m: float
    sz_m: float
    yaw_rad: float = 0.0
    z_m: float = 0.0
    color: Rgb = (0.5, 0.5, 0.5)
    kind: str = "furniture"


@dataclass
class Cylinder:
    """An upright cylinder (table legs, bins, the SDF importer's cylinders)."""

    cx: float
    cy: float
    radius_m: float
    height_m: float
    color: Rgb = (0.5, 0.5, 0.5)


@dataclass
class Layout:
    """A building: geometry, appearance, start poses; ground truth follows from it."""

    name: str
    walls: list[Wall] = field(default_factory=list)
    doorways: list[Doorway] = field(default_factory=list)
    furniture: list[Box] = field(default_factory=list)
    cylinders: list[Cylinder] = field(default_factory=list)
    distractors: list[Box] = field(default_factory=list)
    start_poses: list[tuple[float, float, float]] = field(default_factory=list)  # x_m, y_m, yaw_rad
    floor_color: Rgb = (0.6, 0.55, 0.5)
    family: str = ""
    seed: int = 0

    def bounds_m(self) -> tuple[float, float, float, float]:
        """``(xmin, ymin, xmax, ymax)`` over walls, furniture and cylinders."""
        xs: list[float] = []
        ys: list[float] = []
        for w in self.walls:
            xs += [w.x0, w.x1]
            ys += [w.y0, w.y1]
        for b in self.furniture + self.distractors:
            c, s = abs(math.cos(b.yaw_rad)), abs(math.sin(b.yaw_rad))
            ex, ey = 0.5 * (b.sx_m * c + b.sy_m * s), 0.5 * (b.sx_m * s + b.sy_m * c)
            xs += [b.cx - ex, b.cx + ex]
            ys += [b.cy - ey, b.cy + ey]
        for c in self.cylinders:
            xs += [c.cx - c.radius_m, c.cx + c.radius_m]
            ys += [c.cy - c.radius_m, c.cy + c.radius_m]
        if not xs:
            raise ValueError(f"layout {self.name!r} has no geometry")
        return (min(xs), min(ys), max(xs), max(ys))

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> Layout:
        def tup(v):
            return tuple(v) if isinstance(v, list) else v

        def build(kind, items):
            return [kind(**{k: tup(v) for k, v in it.items()}) for it in items]

        return cls(
            name=d["name"],
            walls=build(Wall, d.get("walls", [])),
            doorways=build(Doorway, d.get("doorways", [])),
            furniture=build(Box, d.get("furniture", [])),
            cylinders=build(Cylinder, d.get("cylinders", [])),
            distractors=build(Box, d.get("distractors", [])),
            start_poses=[tuple(map(float, p)) for p in d.get("start_poses", [])],
            floor_color=tup(d.get("floor_color", (0.6, 0.55, 0.5))),
            family=d.get("family", ""),
            seed=int(d.get("seed", 0)),
        )

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=1)

    @classmethod
    def from_json(cls, text: str) -> Layout:
        return cls.from_dict(json.loads(text))

    def save(self, path: str | Path) -> None:
        Path(path).write_text(self.to_json())

    @classmethod
    def load(cls, path: str | Path) -> Layout:
        return cls.from_json(Path(path).read_text())
