"""Nav2-style inflated costmap from a ROS occupancy grid.

Two views of one inflation formula:

* :func:`nav2_cost` gives Nav2's 0-255 cell costs (``nav2_costmap_2d`` semantics: 254 lethal,
  253 inscribed, 255 unknown, ``252 * exp(-cost_scaling_factor * (d - inscribed))`` falloff out to
  the inflation radius, 0 beyond);
* :func:`build_costmap` turns those into float64 traversal costs for the planner: NavFn's
  ``neutral + factor * cost`` weighting normalised so that free space far from obstacles costs
  exactly 1.0 per cell, ``np.inf`` where the robot cannot be.

Distances are Euclidean between cell centres (:func:`shared.grid.distance_cells`)
times the resolution, as Nav2's inflation layer measures them.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import cv2
import numpy as np

from shared.grid import GridSpec, distance_cells
from shared.params import Params, param
from shared.robot import RobotParams

# The inscribed radius is the robot's (config section ``robot``: footprint plus clearance), not
# a costmap parameter; this default is the default robot's, for callers without a config.
DEFAULT_INSCRIBED_M = RobotParams().passage_radius_m

LETHAL = 254
INSCRIBED = 253
NO_INFORMATION = 255
MAX_NON_OBSTACLE = 252


@dataclass(frozen=True)
class CostmapParams(Params):
    """Inflation and traversal-cost parameters (Nav2 inflation layer, NavFn cost weighting)."""

    inflation_radius_m: float = param(
        0.55, "distance from an obstacle beyond which no inflation cost is added", source="Nav2",
        ge=0
    )
    cost_scaling_factor: float = param(
        3.0,
        "exponential decay rate (1/m) of the inflation cost beyond the inscribed radius",
        source="Nav2", ge=0,
    )
    occupied_threshold: int = param(
        65,
        "ROS occupancy value (0-100) at or above which a cell is an obstacle",
        source="Nav2 map_server occupied_thresh", ge=0, le=100,
    )
    unknown_traversable: bool = param(
        True,
        "plan through unknown cells (Nav2 allow_unknown) instead of treating them as blocked",
        source="Nav2",
    )
    unknown_cost: float = param(
        2.0,
        "traversal cost of an unknown cell relative to free space (1.0); our choice: mildly "
        "prefers explored space while still letting paths cross short unexplored gaps",
        source="doorway-explorer", ge=1,
    )
    neutral_cost: float = param(
        50.0,
        "NavFn cost of a free cell; with cost_factor sets the weight of inflation cost",
        source="Nav2 NavFn", gt=0,
    )
    cost_factor: float = param(
        0.8, "NavFn weight of the 0-252 inflation cost added to neutral_cost", source="Nav2 NavFn",
        ge=0
    )


def _check_occupancy(occupancy: np.ndarray, resolution_m: float) -> np.ndarray:
    occ = np.asarray(occupancy)
    if occ.ndim != 2 or occ.size == 0:
        raise ValueError(f"occupancy must be a non-empty 2-D (rows, cols) array, got {occ.shape}")
    if not np.issubdtype(occ.dtype, np.integer):
        raise ValueError(f"occupancy must be an integer array of ROS values, got {occ.dtype}")
    if not (np.isfinite(resolution_m) and resolution_m > 0.0):
        raise ValueError(f"resolution_m must be a positive number, got {resolution_m}")
    return occ


def _check_inscribed(inscribed_radius_m: float, params: CostmapParams) -> float:
    r = float(inscribed_radius_m)
    if not (math.isfinite(r) and 0.0 <= r <= params.inflation_radius_m):
        raise ValueError(
            f"inscribed radius {r} m must be in [0, inflation_radius_m = {params.inflation_radius_m}]"
        )
    return r


def inflation_cost(
    distance_m: np.ndarray, params: CostmapParams, inscribed_radius_m: float = DEFAULT_INSCRIBED_M
) -> np.ndarray:
    """Nav2's inflation cost for distances to the nearest obstacle: ``(...)`` float64 metres ->
    ``(...)`` uint8 (254 at 0, 253 within the inscribed radius ``r`` (the robot's footprint plus
    clearance, :class:`shared.robot.RobotParams`), 252 * exp(-k (d - r)) out to the inflation
    radius, 0 beyond). The one place the inflation formula lives."""
    r = _check_inscribed(inscribed_radius_m, params)
    d = np.asarray(distance_m, dtype=np.float64)
    cost = np.zeros(d.shape, dtype=np.uint8)
    near = d <= params.inflation_radius_m
    beyond = np.maximum(d[near] - r, 0.0)
    cost[near] = np.floor(MAX_NON_OBSTACLE * np.exp(-params.cost_scaling_factor * beyond))
    cost[d <= r] = INSCRIBED
    cost[d <= 0.0] = LETHAL
    return cost


def nav2_cost(
    occupancy: np.ndarray,
    resolution_m: float,
    params: CostmapParams,
    inscribed_radius_m: float = DEFAULT_INSCRIBED_M,
) -> np.ndarray:
    """ROS occupancy ``(rows, cols)`` int (-1 unknown, 0..100) -> ``(rows, cols)`` uint8 Nav2
    costs (0 free .. 252 inflated, 253 inscribed, 254 lethal, 255 unknown).

    As in Nav2 with ``inflate_unknown: false``, an unknown cell keeps 255 unless it lies within
    the inscribed radius of an obstacle, where it becomes 253.
    """
    return build_layers(occupancy, resolution_m, params, inscribed_radius_m).nav2


def costs_from_nav2(cost_u8: np.ndarray, params: CostmapParams) -> np.ndarray:
    """Nav2 uint8 costs ``(rows, cols)`` -> float64 traversal costs per cell (1.0 on free
    space, NavFn weighting ``(neutral + factor * c) / neutral`` for inflated cells, ``inf`` for
    lethal/inscribed cells, ``unknown_cost`` or ``inf`` for unknown cells)."""
    c = np.asarray(cost_u8)
    out = (params.neutral_cost + params.cost_factor * c.astype(np.float64)) / params.neutral_cost
    out[c >= INSCRIBED] = np.inf
    if params.unknown_traversable:
        out[c == NO_INFORMATION] = params.unknown_cost
    return out


def build_costmap(
    occupancy: np.ndarray,
    resolution_m: float,
    params: CostmapParams,
    inscribed_radius_m: float = DEFAULT_INSCRIBED_M,
) -> np.ndarray:
    """occupancy int8 ``(rows, cols)`` ROS values (-1 unknown, 0..100) -> float64
    ``(rows, cols)`` traversal cost per cell: 1.0 on free space far from obstacles, rising with
    Nav2's exponential inflation decay toward the inscribed radius, ``np.inf`` for
    lethal/inscribed cells (and for unknown cells when not traversable)."""
    return build_layers(occupancy, resolution_m, params, inscribed_radius_m).cost


@dataclass(frozen=True)
class CostmapLayers:
    """The costmap views of one occupancy grid, each ``(rows, cols)``: ``distance_m`` float64
    distance to the nearest obstacle cell, ``nav2`` uint8 Nav2 costs, ``cost`` float64
    traversal costs (:func:`build_costmap`), ``unknown`` bool cells of unknown occupancy."""

    distance_m: np.ndarray
    nav2: np.ndarray
    cost: np.ndarray
    unknown: np.ndarray


def squeeze_cost(
    layers: CostmapLayers,
    resolution_m: float,
    params: CostmapParams,
    footprint_radius_m: float,
    centre_rc: tuple[int, int],
    radius_m: float,
) -> np.ndarray:
    """``layers.cost`` ``(rows, cols)`` float64 with the cells within ``radius_m`` of
    ``centre_rc`` (the robot's cell) where the footprint fits but the clearance does not (an
    obstacle closer than the inscribed radius, farther than ``footprint_radius_m``) made
    traversable at the highest finite cost (Nav2's 252).

    Mapped walls grow by a cell where a scan grazes them, so a gap the robot drove through can
    read narrower than the inscribed radius behind it: the robot then stands in a pocket with
    no path out at the clearance, and exploration would end there (docs/architecture.md,
    Robot). Unknown cells stay impassable where unknown space is not traversable."""
    r0, c0 = (int(v) for v in centre_rc)
    k = int(math.floor(radius_m / resolution_m))
    rows, cols = layers.cost.shape
    lo_r, hi_r = max(r0 - k, 0), min(r0 + k + 1, rows)
    lo_c, hi_c = max(c0 - k, 0), min(c0 + k + 1, cols)
    out = layers.cost.copy()
    if lo_r >= hi_r or lo_c >= hi_c:
        return out
    rr, cc = np.ogrid[lo_r:hi_r, lo_c:hi_c]
    fits = (
        ((rr - r0) ** 2 + (cc - c0) ** 2 <= (radius_m / resolution_m) ** 2)
        & (layers.nav2[lo_r:hi_r, lo_c:hi_c] == INSCRIBED)
        & (layers.distance_m[lo_r:hi_r, lo_c:hi_c] > footprint_radius_m)
    )
    if not params.unknown_traversable:
        fits &= ~layers.unknown[lo_r:hi_r, lo_c:hi_c]
    top = costs_from_nav2(np.array([MAX_NON_OBSTACLE], np.uint8), params)[0]
    out[lo_r:hi_r, lo_c:hi_c][fits] = top
    return out


class DistanceCache:
    """The distance transform :func:`build_layers` computed last, by the lethal cells it came
    from, and its update for the next map.

    A map changes every tick, but its lethal cells (the only input of the transform, the
    costmap's largest cost) change on few ticks and then only in the window the scan reached.
    With ``cap_m`` set, distances are held only up to ``cap_m`` (a cell farther from every
    obstacle reads ``cap_m``): such a distance depends only on the obstacles within ``cap_m``,
    so a change of lethal cells is redone in the window around the changed cells, ``cap_m``
    wide, from the obstacles within ``cap_m`` of it, with the same values as the whole grid's
    transform capped. Without ``cap_m``, only a map with the same lethal cells is reused.
    """

    def __init__(self, cap_m: float | None = None) -> None:
        if cap_m is not None and not (math.isfinite(cap_m) and cap_m > 0.0):
            raise ValueError(f"distance cap must be a positive number of metres, got {cap_m}")
        self.cap_m = cap_m
        self.lethal: np.ndarray | None = None
        self.key: tuple[float, int] | None = None
        self.value: tuple[np.ndarray, np.ndarray] | None = None
        self.hits = 0  # the same lethal cells as the map before
        self.windows = 0  # a window redone
        self.misses = 0  # the whole grid transformed

    def distances(self, lethal: np.ndarray, resolution_m: float, n: int) -> tuple[np.ndarray, np.ndarray]:
        """:func:`_distances` of ``lethal`` (capped at :attr:`cap_m` when set), from the
        transform before where it can."""
        key = (float(resolution_m), int(n))
        cap = self._cap_cells(resolution_m)
        if cap is not None and cap * cap < n:  # the Nav2 costs would read the cap
            raise ValueError(f"distance cap {self.cap_m} m is within the inflation radius "
                             f"({math.sqrt(n) * resolution_m:.3f} m)")
        if self.lethal is None or self.key != key or self.lethal.shape != lethal.shape:
            return self._store(lethal, key, _distances(lethal, resolution_m, n, cap), "misses")
        changed = lethal != self.lethal
        if not changed.any():
            self.hits += 1
            assert self.value is not None  # stored with lethal
            return self.value
        if self.cap_m is None:
            return self._store(lethal, key, _distances(lethal, resolution_m, n), "misses")
        k = int(math.ceil(cap)) + 1  # cells: farther from every change than the cap
        rows, cols = np.flatnonzero(changed.any(axis=1)), np.flatnonzero(changed.any(axis=0))
        rr, cc = lethal.shape
        w0, w1 = max(rows[0] - k, 0), min(rows[-1] + k + 1, rr)
        v0, v1 = max(cols[0] - k, 0), min(cols[-1] + k + 1, cc)
        s0, s1 = max(w0 - k, 0), min(w1 + k, rr)
        u0, u1 = max(v0 - k, 0), min(v1 + k, cc)
        d_win, sq_win = _distances(lethal[s0:s1, u0:u1], resolution_m, n, cap)
        distance, sq = (a.copy() for a in self.value)
        distance[w0:w1, v0:v1] = d_win[w0 - s0:w1 - s0, v0 - u0:v1 - u0]
        sq[w0:w1, v0:v1] = sq_win[w0 - s0:w1 - s0, v0 - u0:v1 - u0]
        for a in (distance, sq):
            a.setflags(write=False)
        return self._store(lethal, key, (distance, sq), "windows")

    def _cap_cells(self, resolution_m: float) -> float | None:
        return None if self.cap_m is None else self.cap_m / resolution_m

    def _store(self, lethal: np.ndarray, key: tuple[float, int], value: tuple[np.ndarray, np.ndarray],
               counter: str) -> tuple[np.ndarray, np.ndarray]:
        self.lethal, self.key, self.value = lethal, key, value
        setattr(self, counter, getattr(self, counter) + 1)
        return value


def build_layers(
    occupancy: np.ndarray,
    resolution_m: float,
    params: CostmapParams,
    inscribed_radius_m: float = DEFAULT_INSCRIBED_M,
    cache: DistanceCache | None = None,
) -> CostmapLayers:
    """All costmap views of ``occupancy`` from a single distance transform (through
    ``cache`` when given: :class:`DistanceCache`; with its cap, ``distance_m`` reads the cap
    where an obstacle is farther, and every other layer is the same either way).

    Cell-centre distances are square roots of integers (in cells), so the Nav2 cost of every
    cell is a table look-up by squared distance and unknown flag, and its traversal cost one by
    Nav2 cost: both tables come from :func:`inflation_cost` and :func:`costs_from_nav2`, and the
    look-ups cost a fraction of evaluating the formula per cell (the scheduler rebuilds a costmap
    every replan).
    """
    occ = _check_occupancy(occupancy, resolution_m)
    unknown = occ < 0
    lethal = occ >= params.occupied_threshold
    inscribed = _check_inscribed(inscribed_radius_m, params)
    nav2_lut, byte_lut, cost_lut = _lookup_tables(float(resolution_m), params, inscribed)
    if not lethal.any():
        distance = np.full(occ.shape, np.inf)
        nav2 = np.where(unknown, nav2_lut[1, -1], nav2_lut[0, -1]).astype(np.uint8)
        return CostmapLayers(distance, nav2, cv2.LUT(nav2, cost_lut), unknown)
    n = nav2_lut.shape[1] - 1  # squared distances at or beyond this index cost nothing
    if cache is None:
        distance, sq = _distances(lethal, float(resolution_m), n)
    else:
        distance, sq = cache.distances(lethal, float(resolution_m), n)
    if byte_lut is not None:
        # One byte holds the index and the unknown flag: OpenCV's table look-up, several
        # times faster than numpy's fancy indexing.
        index = sq.astype(np.uint8) | (unknown.view(np.uint8) << 7)
        nav2 = cv2.LUT(index, byte_lut)
    else:
        nav2 = nav2_lut[unknown.view(np.uint8), sq.astype(np.intp)]
    return CostmapLayers(distance, nav2, cv2.LUT(nav2, cost_lut), unknown)


def _distances(lethal: np.ndarray, resolution_m: float, n: int,
               cap_cells: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``(rows, cols)`` float64 distance (m) from each cell centre to the nearest ``lethal``
    one (:func:`shared.grid.distance_cells`, at most ``cap_cells`` cells when given; read-only),
    and float32 squared cell distances capped at ``n``, plus 0.5 (read-only): the
    float-to-integer conversions of the table look-ups truncate."""
    cells = distance_cells(~lethal)
    if cap_cells is not None:
        np.minimum(cells, cap_cells, out=cells)
    distance = cells * resolution_m
    sq = np.square(cells, dtype=np.float32)  # whole numbers: float32 holds them exactly below 2**24
    np.minimum(sq, n, out=sq)
    sq += 0.5
    distance.setflags(write=False)
    sq.setflags(write=False)
    return distance, sq


_HALF_BYTE = 128


@functools.lru_cache(maxsize=32)
def _lookup_tables(
    resolution_m: float, params: CostmapParams, inscribed_radius_m: float
) -> tuple[np.ndarray, np.ndarray | None, np.ndarray]:
    """``(2, n + 1)`` uint8 Nav2 cost by (unknown flag, squared cell distance, the last column
    for every distance beyond the inflation radius), that table indexed by one byte
    (:func:`_byte_table`) when ``n < 128`` (else None), and ``(256,)`` float64 traversal cost by Nav2 cost."""
    # The epsilon keeps a cell exactly at the radius in the table despite rounding.
    n = math.floor((params.inflation_radius_m / resolution_m) ** 2 + 1e-9) + 1
    d_m = np.sqrt(np.arange(n + 1, dtype=np.float64)) * resolution_m
    d_m[-1] = np.inf
    known = inflation_cost(d_m, params, inscribed_radius_m)
    unknown = known.copy()
    unknown[unknown < INSCRIBED] = NO_INFORMATION
    nav2 = np.stack([known, unknown])
    nav2.setflags(write=False)
    byte = _byte_table(nav2) if n < _HALF_BYTE else None
    cost = costs_from_nav2(np.arange(256, dtype=np.uint8), params)
    cost.setflags(write=False)
    return nav2, byte, cost


def _byte_table(nav2_lut: np.ndarray) -> np.ndarray:
    """``(256,)`` uint8: :func:`_lookup_tables`'s Nav2 table indexed by one byte, the squared
    distance in the low seven bits (``< 128``) and the unknown flag in the high bit."""
    pad = _HALF_BYTE - nav2_lut.shape[1]
    return np.concatenate([np.r_[row, np.repeat(row[-1:], pad)] for row in nav2_lut])


class ObstacleMemory:
    """Cells that read occupied (at or above ``occupied_threshold``) within the last
    ``memory_s`` of sim time stay occupied: a wall face on a cell boundary flickers across the
    threshold from scan to scan, and a narrow gap beside it opens and shuts, so a planner that
    takes the map as it is turns back and forth between two routes. The navigator and the
    scheduler each keep one, fed the same map every tick, so that they agree on the obstacles.
    """

    def __init__(self, memory_s: float, occupied_threshold: int) -> None:
        if not (math.isfinite(memory_s) and memory_s >= 0.0):
            raise ValueError(f"obstacle memory must be a finite number of seconds >= 0, got {memory_s}")
        self.memory_s = float(memory_s)
        self.occupied_threshold = int(occupied_threshold)
        self.reset()

    def reset(self) -> None:
        """Forget every reading (a new episode's map starts afresh)."""
        self._occupied_at: np.ndarray | None = None

    def apply(self, occupancy: np.ndarray, t_s: float) -> np.ndarray:
        """``occupancy`` ``(rows, cols)`` int8 ROS values read at sim time ``t_s``, with every
        cell that read occupied in the last ``memory_s`` set to 100; the same array when none
        is remembered (or the memory is off)."""
        occ = np.asarray(occupancy)
        if self.memory_s <= 0.0:
            return occ
        if self._occupied_at is None or self._occupied_at.shape != occ.shape:
            self._occupied_at = np.full(occ.shape, -np.inf)
        occupied = occ >= self.occupied_threshold
        self._occupied_at[occupied] = t_s
        remembered = ~occupied & (t_s - self._occupied_at < self.memory_s)
        if not remembered.any():
            return occ
        out = occ.copy()
        out[remembered] = 100
        return out


def obstacle_distance_at(
    layers: CostmapLayers, spec: GridSpec, xy_m: np.ndarray, exact_within_m: float
) -> np.ndarray:
    """Distance (m) from world points ``(N, 2)`` to the nearest obstacle cell centre: exact for
    the points themselves where an obstacle lies within ``exact_within_m``, else the distance
    layer's value at the point's cell (which is then at least about that far). ``-inf`` for
    points off the grid.

    The distance layer holds one value per cell, so along a motion it steps by up to a cell: a
    robot backing off a corner it stands 0.224 m from read 0.212 m one cell on and looked as
    if it closed in, and a collision check comparing the two kept it there for good. The
    exact distance rises as the robot moves away.
    """
    pts = np.asarray(xy_m, dtype=np.float64).reshape(-1, 2)
    out = np.full(len(pts), -np.inf)
    rc = spec.world_to_cell(pts)
    inside = spec.inside(rc)
    if not inside.any():
        return out
    out[inside] = layers.distance_m[rc[inside, 0], rc[inside, 1]]
    near = inside & (out <= exact_within_m + spec.resolution_m)
    if not near.any():
        return out
    k = int(math.ceil(exact_within_m / spec.resolution_m)) + 2
    r0, c0 = np.maximum(rc[near].min(axis=0) - k, 0)
    r1 = min(int(rc[near, 0].max()) + k + 1, spec.rows)
    c1 = min(int(rc[near, 1].max()) + k + 1, spec.cols)
    occ_r, occ_c = np.nonzero(layers.distance_m[r0:r1, c0:c1] <= 0.0)
    if occ_r.size == 0:
        return out
    centres = spec.cell_to_world(np.stack([occ_r + r0, occ_c + c0], axis=1))
    # The window reaches two cells past exact_within_m around every near point, so it holds
    # each one's nearest obstacle cell.
    diff = pts[near][:, None, :] - centres[None, :, :]
    out[near] = np.sqrt((diff**2).sum(axis=2)).min(axis=1)
    return out
