"""Furnishing one room without blocking it: furniture, door-like distractors, wall decor.

Every floor-standing candidate is rasterized on a local grid of its room and kept only when

* it stays clear of the keep-out zone in front of each door of the room (where a leaf swings and
  the robot enters),
* it does not overlap anything placed before, and
* afterwards the robot (radius plus a slack) can still get from every door of the room into one
  connected free region that holds most of the room's remaining traversable area (small
  pockets behind furniture are allowed; they are not part of the reachable ground truth).

Wall-mounted distractors (pictures, windows) sit on a wall face away from doors and corners,
clear of every taller object in front of it; they are above the robot and never obstruct it.
"""

from __future__ import annotations

import colorsys
import math
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from shared.grid import GridSpec
from sim_bridge.layouts.ground_truth import (
    GroundTruthParams,
    footprint_window,
    rasterize,
    rasterize_footprints,
    traversable,
)
from sim_bridge.layouts.model import FRAME_WIDTH_M, Box, Cylinder, Doorway, Layout, Rgb, Wall

SIDES = ("S", "N", "W", "E")

# Gap left between a wall face and furniture pushed against it.
_WALL_GAP_M = 0.02
# Extra cells of local grid around the room, so that doorways and the space just beyond them
# belong to the connectivity check.
_GRID_BORDER_M = 0.4
# Room beyond the tip of a swung leaf that stays clear.
_LEAF_ZONE_EXTRA_M = 0.3
# Objects taller than this hide the wall behind them, so no picture or window goes there.
_TALL_M = 0.8


def hsv(rng: np.random.Generator, h: tuple[float, float], s: tuple[float, float],
        v: tuple[float, float]) -> Rgb:
    """A colour drawn uniformly in HSV ranges (hue wraps), returned as RGB in 0..1."""
    hue = rng.uniform(*h) % 1.0
    r, g, b = colorsys.hsv_to_rgb(hue, rng.uniform(*s), rng.uniform(*v))
    return (round(r, 4), round(g, 4), round(b, 4))


@dataclass(frozen=True)
class RoomShell:
    """What a furnisher needs to know about a room.

    ``inner`` is the free rectangle between the wall faces ``(x0, y0, x1, y1)``;
    ``outer_sides`` the sides on the building's outside; ``doors`` the doorways of the room with
    the side of the room each sits on.
    """

    inner: tuple[float, float, float, float]
    outer_sides: frozenset[str]
    doors: tuple[tuple[Doorway, str], ...]

    @property
    def area_m2(self) -> float:
        x0, y0, x1, y1 = self.inner
        return (x1 - x0) * (y1 - y0)


def door_zone_depth_m(width_m: float, leaf_swings_here: bool, gt: GroundTruthParams) -> float:
    """How far into a room the keep-out zone of a doorway reaches from the wall face: past the
    tip of a leaf that swings into the room, else past the doorway probe."""
    return width_m + _LEAF_ZONE_EXTRA_M if leaf_swings_here else 2 * gt.doorway_probe_m


def door_zone(d: Doorway, room_side_sign: float, depth_m: float, margin_m: float) -> Box:
    """The keep-out rectangle in front of a doorway on one side (``+1``: towards its normal)."""
    n = (-math.sin(d.direction_rad), math.cos(d.direction_rad))
    off = 0.5 * d.wall_thickness_m + 0.5 * depth_m
    return Box(
        d.cx + room_side_sign * off * n[0], d.cy + room_side_sign * off * n[1],
        d.width_m + 2 * margin_m, depth_m, 0.0, d.direction_rad,
    )


class RoomFurnisher:
    """Places objects in one room, checking each against doors and connectivity.

    Accepted objects accumulate in ``furniture``, ``distractors`` and ``cylinders``.
    """

    def __init__(
        self,
        shell: RoomShell,
        walls: list[Wall],
        doorways: list[Doorway],
        rng: np.random.Generator,
        gt: GroundTruthParams,
        slack_m: float,
        keep_fraction: float,
        zone_margin_m: float,
    ) -> None:
        self.shell = shell
        self.rng = rng
        self.gt = gt
        self.radius_m = gt.robot_radius_m + slack_m
        self.keep_fraction = keep_fraction
        self.furniture: list[Box] = []
        self.distractors: list[Box] = []
        self.cylinders: list[Cylinder] = []
        x0, y0, x1, y1 = shell.inner
        self.spec = GridSpec.covering((x0, y0, x1, y1), gt.resolution_m, _GRID_BORDER_M)
        doors_only = Layout("doors", doorways=list(doorways))
        door_parts = rasterize(doors_only, self.spec, gt)
        self.occ = rasterize(Layout("shell", walls=list(walls), doorways=list(doorways)), self.spec, gt)
        self.tall = door_parts.copy()
        gx, gy = self.spec.cell_centres()
        self.inside = (gx > x0) & (gx < x1) & (gy > y0) & (gy < y1)
        zones, probes = [], []
        for d, _side in shell.doors:
            sign = self._side_sign(d)
            leaf = d.leaf_box()
            swings_here = leaf is not None and (d.leaf_angle_rad >= 0) == (sign > 0)
            depth = door_zone_depth_m(d.width_m, swings_here, gt)
            zones.append(door_zone(d, sign, depth, zone_margin_m))
            n = np.array([-math.sin(d.direction_rad), math.cos(d.direction_rad)])
            probes.append(np.array([d.cx, d.cy]) + sign * (0.5 * d.wall_thickness_m + gt.doorway_probe_m) * n)
        zone_rows = np.array(
            [(z.cx, z.cy, 0.5 * z.sx_m, 0.5 * z.sy_m, z.yaw_rad) for z in zones]
        ).reshape(-1, 5)
        self.keepout = rasterize_footprints(zone_rows, np.zeros((0, 3)), self.spec)
        self.probe_cells = [self._disk(p, gt.doorway_probe_radius_m) for p in probes]
        self.probe_cells = [c for c in self.probe_cells if c[0].size]
        self.blocked = ~traversable(self.occ, self.spec.resolution_m, self.radius_m)
        self.main = self._main_component(self.blocked)

    def _side_sign(self, d: Doorway) -> float:
        """+1 when the room lies on the side of the doorway's passage normal, else -1."""
        n = np.array([-math.sin(d.direction_rad), math.cos(d.direction_rad)])
        x0, y0, x1, y1 = self.shell.inner
        to_room = np.array([0.5 * (x0 + x1) - d.cx, 0.5 * (y0 + y1) - d.cy])
        return 1.0 if float(n @ to_room) > 0 else -1.0

    def _disk(self, p: np.ndarray, radius_m: float) -> tuple[np.ndarray, np.ndarray]:
        gx, gy = self.spec.cell_centres()
        return np.nonzero((gx - p[0]) ** 2 + (gy - p[1]) ** 2 <= radius_m**2)

    def _main_component(self, blocked: np.ndarray) -> np.ndarray | None:
        """The free component with the most cells in the room, if every door probe reaches it."""
        labels, n = ndimage.label(~blocked, structure=np.ones((3, 3), dtype=bool))
        if n == 0:
            return None
        counts = np.bincount(labels[self.inside], minlength=n + 1)
        counts[0] = 0
        best = int(np.argmax(counts))
        if best == 0:
            return None
        main = labels == best
        if not all(main[c].any() for c in self.probe_cells):
            return None
        return main

    @staticmethod
    def _row(item: Box | Cylinder) -> tuple[float, ...]:
        if isinstance(item, Cylinder):
            return (item.cx, item.cy, item.radius_m)
        return (item.cx, item.cy, 0.5 * item.sx_m, 0.5 * item.sy_m, item.yaw_rad)

    def place_floor(self, item: Box | Cylinder, distractor: bool = False) -> bool:
        """Keep a floor-standing object if it passes the checks of the module; say whether."""
        if self.main is None:
            return False
        row = self._row(item)
        hit = footprint_window(self.spec, row)
        if hit is None:
            return False
        win, fp = hit
        if (fp & ~self.inside[win]).any() or (fp & (self.occ[win] | self.keepout[win])).any():
            return False
        # Cells whose clearance to the new object's occupied cells would fall below the radius.
        grown = footprint_window(self.spec, row, self.radius_m + 0.5 * self.spec.resolution_m)
        blocked = self.blocked.copy()
        blocked[grown[0]] |= grown[1]
        main = self._main_component(blocked)
        if main is None or (main & self.inside).sum() < self.keep_fraction * (~blocked & self.inside).sum():
            return False
        self.occ[win] |= fp
        self.blocked, self.main = blocked, main
        height = item.height_m if isinstance(item, Cylinder) else item.sz_m
        if height > _TALL_M:
            self.tall[win] |= fp
        if isinstance(item, Cylinder):
            self.cylinders.append(item)
        elif distractor:
            self.distractors.append(item)
        else:
            self.furniture.append(item)
        return True

    def place_on_wall(self, item: Box) -> bool:
        """Keep a wall-mounted distractor if nothing taller stands in front of it."""
        hit = footprint_window(self.spec, self._row(item))
        near = footprint_window(self.spec, self._row(item), self.spec.resolution_m)
        if hit is None or (near[1] & self.tall[near[0]]).any():
            return False
        self.tall[hit[0]] |= hit[1]
        self.distractors.append(item)
        return True

    # Poses -----------------------------------------------------------------------------------

    def against_wall(
        self, along_m: float, depth_m: float, side: str | None = None
    ) -> tuple[float, float, float, str] | None:
        """A random ``(cx, cy, yaw, side)`` for a box backed against a wall, front facing in.

        The box's local x runs along the wall and its local +y points into the room.
        """
        x0, y0, x1, y1 = self.shell.inner
        side = side or SIDES[int(self.rng.integers(len(SIDES)))]
        span = (x0, x1) if side in ("S", "N") else (y0, y1)
        if span[1] - span[0] < along_m:
            return None
        a = self.rng.uniform(span[0] + 0.5 * along_m, span[1] - 0.5 * along_m)
        off = _WALL_GAP_M + 0.5 * depth_m
        if side == "S":
            return (a, y0 + off, 0.0, side)
        if side == "N":
            return (a, y1 - off, math.pi, side)
        if side == "W":
            return (x0 + off, a, -0.5 * math.pi, side)
        return (x1 - off, a, 0.5 * math.pi, side)

    def free_spot(self, half_extent_m: float) -> tuple[float, float] | None:
        x0, y0, x1, y1 = self.shell.inner
        if x1 - x0 < 2 * half_extent_m or y1 - y0 < 2 * half_extent_m:
            return None
        return (
            self.rng.uniform(x0 + half_extent_m, x1 - half_extent_m),
            self.rng.uniform(y0 + half_extent_m, y1 - half_extent_m),
        )

    def wall_spot(
        self, width_m: float, thickness_m: float, sides: tuple[str, ...], corner_m: float
    ) -> tuple[float, float, float] | None:
        """``(cx, cy, yaw)`` for a thin box on a wall face of one of ``sides``, clear of doors."""
        if not sides:
            return None
        side = sides[int(self.rng.integers(len(sides)))]
        x0, y0, x1, y1 = self.shell.inner
        lo, hi = (x0, x1) if side in ("S", "N") else (y0, y1)
        lo, hi = lo + corner_m + 0.5 * width_m, hi - corner_m - 0.5 * width_m
        if hi <= lo:
            return None
        a = self.rng.uniform(lo, hi)
        for d, s in self.shell.doors:
            if s != side:
                continue
            centre = d.cx if side in ("S", "N") else d.cy
            if abs(a - centre) < 0.5 * (d.width_m + width_m) + FRAME_WIDTH_M + corner_m:
                return None
        off = 0.5 * thickness_m
        if side == "S":
            return (a, y0 + off, 0.0)
        if side == "N":
            return (a, y1 - off, math.pi)
        if side == "W":
            return (x0 + off, a, -0.5 * math.pi)
        return (x1 - off, a, 0.5 * math.pi)
