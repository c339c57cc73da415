"""Furnishing one room without blocking it: furniture, door-like distractors, wall decor.

Every floor-standing candidate is rasterized on a local grid of its room and kept only when

* it stays clear of the keep-out zone in front of each door of the room (where a leaf swings and
  the robot enters),
* it does not overlap anything placed before, and
* afterwards the robot (radius plus a slack) can still get from every door of the room into one
  connected free region that holds most of the room's remaining traversable area (small
  pockets behind furniture are allowed; they are not part of the reachable ground truth), and
* given a wide-robot radius (the passage rule of :mod:`sim_bridge.layouts.families`), a disc of
  that radius can still get from the opening of every door of the room into the room's main
  area (its largest region of wide-robot cells), so that the way in and the way between the
  doors stay at least the passage width; in a corridor no wide-robot space may be cut off at
  all.

The local grid shares the lattice of the layout's ground-truth grid when given its origin, so
that an object the furnisher accepts passes the final check on the layout's own rasterization.

Wall-mounted distractors (pictures, windows) sit on a wall face away from doors and corners,
clear of every taller object in front of it; they are above the robot and never obstruct it.
"""

from __future__ import annotations

import colorsys
import math
from dataclasses import dataclass

import cv2
import numpy as np
from scipy import ndimage

from shared.grid import GridSpec
from sim_bridge.layouts.ground_truth import (
    GroundTruthParams,
    clearance_m,
    footprint_window,
    rasterize,
    rasterize_footprints,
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


_EIGHT = np.ones((3, 3), dtype=bool)


class MainRegion:
    """The main free region of a room: its 8-connected free component with the most cells in
    the room, on a grid of blocked cells.

    ``region`` (None: everywhere) limits the free cells, ``inside`` marks the room's cells;
    ``main`` is the component's mask (None when no free cell is in the room), ``count`` its
    cells in the room and ``pocket`` (at most) the room cells of the next largest component.
    """

    __slots__ = ("region", "inside", "blocked", "main", "count", "pocket")

    def __init__(self, blocked: np.ndarray, region: np.ndarray | None, inside: np.ndarray) -> None:
        self.region, self.inside, self.blocked = region, inside, blocked
        free = ~blocked if region is None else ~blocked & region
        labels, n = ndimage.label(free, structure=_EIGHT)
        counts = np.bincount(labels[inside], minlength=n + 1)
        counts[0] = 0
        best = int(np.argmax(counts))
        self.main = labels == best if best else None
        self.count = int(counts[best])
        counts[best] = 0
        self.pocket = int(counts.max())

    def blocking(self, box: tuple[slice, slice], cells: np.ndarray) -> MainRegion:
        """The region once ``cells`` (a mask on the window ``box``) are blocked as well.

        When none of them is in the main component, it stays the main one (the others only
        shrink) and ``pocket`` stays as an upper bound; else the grid is labelled again."""
        blocked = self.blocked.copy()
        blocked[box] |= cells
        if self.main is not None and not (cells & self.main[box]).any():
            out = MainRegion.__new__(MainRegion)
            out.region, out.inside, out.blocked = self.region, self.inside, blocked
            out.main, out.count, out.pocket = self.main, self.count, self.pocket
            return out
        return MainRegion(blocked, self.region, self.inside)


def aligned_spec(
    bounds_m: tuple[float, float, float, float], resolution_m: float, border_m: float,
    lattice_xy_m: tuple[float, float] | None = None,
) -> GridSpec:
    """The grid covering ``bounds_m`` plus ``border_m``, its cells on the lattice of a grid whose
    origin is ``lattice_xy_m`` (None: :meth:`GridSpec.covering`)."""
    spec = GridSpec.covering(bounds_m, resolution_m, border_m)
    if lattice_xy_m is None:
        return spec
    lx, ly = lattice_xy_m
    if not (math.isfinite(lx) and math.isfinite(ly)):
        raise ValueError(f"lattice origin must be finite, got {lattice_xy_m}")
    x0, y0, x1, y1 = bounds_m
    ox = lx + math.floor((x0 - border_m - lx) / resolution_m) * resolution_m
    oy = ly + math.floor((y0 - border_m - ly) / resolution_m) * resolution_m
    cols = int(math.ceil((x1 + border_m - ox) / resolution_m))
    rows = int(math.ceil((y1 + border_m - oy) / resolution_m))
    return GridSpec((float(ox), float(oy)), float(resolution_m), (rows, cols))


class RoomFurnisher:
    """Places objects in one room, checking each against doors and connectivity.

    Accepted objects accumulate in ``furniture``, ``distractors`` and ``cylinders``.
    ``wide_radius_m`` (None: no passage check) is the radius of the wide robot that tests
    passages; ``corridor`` makes the room a corridor; ``lattice_xy_m`` is the origin of the
    layout's ground-truth grid.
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
        wide_radius_m: float | None = None,
        corridor: bool = False,
        lattice_xy_m: tuple[float, float] | None = None,
    ) -> None:
        if wide_radius_m is not None and not (math.isfinite(wide_radius_m) and wide_radius_m > 0):
            raise ValueError(f"wide_radius_m must be a positive number of metres, got {wide_radius_m}")
        self.shell = shell
        self.rng = rng
        self.gt = gt
        self.radius_m = gt.robot_radius_m + slack_m
        self.keep_fraction = keep_fraction
        self.furniture: list[Box] = []
        self.distractors: list[Box] = []
        self.cylinders: list[Cylinder] = []
        x0, y0, x1, y1 = shell.inner
        self.spec = aligned_spec((x0, y0, x1, y1), gt.resolution_m, _GRID_BORDER_M, lattice_xy_m)
        doors_only = Layout("doors", doorways=list(doorways))
        door_parts = rasterize(doors_only, self.spec, gt)
        self.occ = rasterize(Layout("walls", walls=list(walls)), self.spec, gt) | door_parts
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
        self._discs: dict[float, np.ndarray] = {}
        clear = clearance_m(self.occ, self.spec.resolution_m)
        self.reach = MainRegion(clear < self.radius_m, None, self.inside)
        # The wide robot: it must get from each door's opening into the room's main area.
        self.wide_radius_m = wide_radius_m
        self.corridor = corridor
        self.throats = []
        for d, _side in shell.doors:
            hit = footprint_window(
                self.spec, (d.cx, d.cy, 0.5 * d.width_m, 0.5 * d.wall_thickness_m, d.direction_rad)
            )
            if hit is not None:
                cells = np.zeros(self.spec.shape, dtype=bool)
                cells[hit[0]] = hit[1]
                self.throats.append(cells)
        region = self.inside.copy()
        for cells in self.throats:
            region |= cells
        self.throats = [np.nonzero(cells) for cells in self.throats]
        self.wide = None
        if wide_radius_m is not None:
            self.wide = MainRegion(clear < wide_radius_m, region, self.inside)

    def _side_sign(self, d: Doorway) -> float:
        """+1 when the room lies on the side of the doorway's passage normal, else -1."""
        n = np.array([-math.sin(d.direction_rad), math.cos(d.direction_rad)])
        x0, y0, x1, y1 = self.shell.inner
        to_room = np.array([0.5 * (x0 + x1) - d.cx, 0.5 * (y0 + y1) - d.cy])
        return 1.0 if float(n @ to_room) > 0 else -1.0

    def _disk(self, p: np.ndarray, radius_m: float) -> tuple[np.ndarray, np.ndarray]:
        hit = footprint_window(self.spec, (float(p[0]), float(p[1]), radius_m))
        if hit is None:
            return (np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64))
        (rs, cs), mask = hit
        r, c = np.nonzero(mask)
        return (r + rs.start, c + cs.start)

    def _reaches_doors(self, state: MainRegion, keep: bool = True) -> bool:
        """The robot's main region reaches every door probe and (with ``keep``) keeps most of
        the room's traversable cells."""
        return (
            state.main is not None
            and all(state.main[c].any() for c in self.probe_cells)
            and (not keep or state.count >= self.keep_fraction * (~state.blocked & self.inside).sum())
        )

    def _wide_through(self, state: MainRegion) -> bool:
        """The wide robot's main region reaches into every door's opening and, in a corridor,
        no wide space is cut off from it."""
        return (
            state.main is not None
            and all(state.main[c].any() for c in self.throats)
            and not (self.corridor and state.pocket > 0)
        )

    def _newly_blocked(self, radius_m: float, row: tuple[float, ...], win: tuple[slice, slice],
                       fp: np.ndarray) -> tuple[tuple[slice, slice], np.ndarray]:
        """The cells (a mask on a window) whose clearance falls below ``radius_m`` once the cells
        ``fp`` on ``win`` are occupied, exactly as :func:`clearance_m` has it: a cell's clearance
        is the least over obstacles, so only cells near the new ones change, those less than
        ``radius_m / resolution + 1/2`` cells from one of them (a dilation by that disc)."""
        kernel = self._disc(radius_m)
        k = kernel.shape[0] // 2
        rows, cols = self.spec.shape
        box = (slice(max(win[0].start - k, 0), min(win[0].stop + k, rows)),
               slice(max(win[1].start - k, 0), min(win[1].stop + k, cols)))
        near = np.zeros((box[0].stop - box[0].start, box[1].stop - box[1].start), dtype=np.uint8)
        near[win[0].start - box[0].start:win[0].stop - box[0].start,
             win[1].start - box[1].start:win[1].stop - box[1].start] = fp
        grown = cv2.dilate(near, kernel, borderType=cv2.BORDER_CONSTANT, borderValue=0)
        return box, grown.astype(bool)

    def _disc(self, radius_m: float) -> np.ndarray:
        """Cell offsets closer than ``radius_m / resolution + 1/2`` cells (uint8 kernel)."""
        if radius_m not in self._discs:
            reach = radius_m / self.spec.resolution_m + 0.5
            k = int(math.ceil(reach))
            i = np.arange(-k, k + 1)
            self._discs[radius_m] = (i[:, None] ** 2 + i[None, :] ** 2 < reach**2).astype(np.uint8)
        return self._discs[radius_m]

    @staticmethod
    def _row(item: Box | Cylinder) -> tuple[float, ...]:
        if isinstance(item, Cylinder):
            return (item.cx, item.cy, item.radius_m)
        return (item.cx, item.cy, 0.5 * item.sx_m, 0.5 * item.sy_m, item.yaw_rad)

    def place_floor(self, item: Box | Cylinder, distractor: bool = False) -> bool:
        """Keep a floor-standing object if it passes the checks of the module; say whether."""
        if not self._reaches_doors(self.reach, keep=False) or (self.wide is not None and not self._wide_through(self.wide)):
            return False
        row = self._row(item)
        hit = footprint_window(self.spec, row)
        if hit is None:
            return False
        win, fp = hit
        if (fp & ~self.inside[win]).any() or (fp & (self.occ[win] | self.keepout[win])).any():
            return False
        wide = self.wide
        if wide is not None:
            # Exactly the final check's cells (same lattice, same clearance), not a grown bound:
            # a conservative bound may pick another region as the room's main area than the check.
            # (Checked first: the wide robot is the stricter test.)
            wide = wide.blocking(*self._newly_blocked(self.wide_radius_m, row, win, fp))
            if not self._wide_through(wide):
                return False
        # Cells whose clearance to the new object's occupied cells would fall below the radius.
        reach = self.reach.blocking(*footprint_window(self.spec, row, self.radius_m + 0.5 * self.spec.resolution_m))
        if not self._reaches_doors(reach):
            return False
        self.reach, self.wide = reach, wide
        self.occ[win] |= fp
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
