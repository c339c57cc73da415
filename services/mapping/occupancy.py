"""Log-odds occupancy grid built from planar lidar scans.

Each scan updates every cell it touches once (as OctoMap does per scan): cells holding a beam
end point get ``logit(p_hit)``, cells its rays passed through before their end point get
``logit(p_miss)``; a cell that is both in one scan counts as a hit. Log-odds are clamped so the
map can change its mind. Rays are sampled at sub-cell steps for all beams at once with numpy (no
loop over beams or cells); samples are scattered into the scan's window as log-odds changes,
which also removes duplicates.

The probability and ROS exports (:meth:`OccupancyGrid.probability`, :meth:`OccupancyGrid.to_ros`)
are kept as arrays and recomputed, per cell and with the same float32 operations, only where a
scan changed a cell: once a room is mapped its free cells sit at the lower clamp, and a scan
changes about 1 % of its window, so the exports cost a copy instead of a whole-grid ``exp``.

Beams follow ROS REP-117: ``range < range_min``, NaN and ``-inf`` are invalid and ignored; a
beam at or over ``range_max`` (or ``+inf``) saw nothing within range, so it clears free space up
to ``range_max`` and marks no obstacle.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

from shared.grid import UNKNOWN, GridSpec
from shared.params import Params, param

log = logging.getLogger(__name__)


def logit(p: float) -> float:
    """Log-odds of a probability in (0, 1)."""
    return float(np.log(p / (1.0 - p)))


def probability_of(logodds: np.ndarray) -> np.ndarray:
    """Occupancy probability of log-odds: float32 of the shape of ``logodds`` (float32)."""
    return (1.0 / (1.0 + np.exp(-logodds))).astype(np.float32)


def ros_of(probability: np.ndarray, observed: np.ndarray) -> np.ndarray:
    """ROS OccupancyGrid values: int8 percent of ``probability`` (float32), -1 where not
    ``observed`` (bool, same shape)."""
    out = np.rint(probability * 100.0).astype(np.int8)
    out[~observed] = UNKNOWN
    return out


def _scan_deltas(lx: float, ly: float, cos: np.ndarray, sin: np.ndarray, t: np.ndarray,
                 free_cells: np.ndarray, hit_cells: np.ndarray, hit: np.ndarray,
                 corner: tuple[int, int], shape: tuple[int, int], l_miss: float,
                 l_hit: float) -> np.ndarray:
    """One scan's log-odds change on its unclipped window: ``shape`` ``(rows, cols)`` float32,
    ``l_hit`` in the cells a beam ended in, ``l_miss`` in the other cells rays passed through
    (each cell once however many samples fell in it), 0 elsewhere.

    Lengths in cells. The lidar is at ``(lx, ly)`` from the clipped window's corner, which lies
    at ``corner`` ``(row, col)`` in the unclipped one; beam i points along ``(cos[i], sin[i])``
    (``(B,)`` float64), is sampled at ``t`` ``(T,)`` float64 (ascending) where ``t <
    free_cells[i]`` and, where ``hit[i]`` (``(B,)`` bool), ends at ``hit_cells``
    (``(hit.sum(),)`` float64). Every sample and end point lies less than range_max from the
    lidar, so inside the unclipped window (one cell of margin): no bounds test is needed, and
    the caller crops what fell beyond the grid.
    """
    # Only the samples short of each beam's free length, which are the first n[i] of t: the
    # coordinates lx + t * cos of the dense (beams x samples) form, computed only where used
    # (about half of it); the same float64 operations, so the same cells. In place, as each
    # array is a few hundred kB: fresh temporaries cost more than the arithmetic on them.
    n = np.searchsorted(t, free_cells, side="left")
    j = np.arange(int(n.sum()))
    j -= np.repeat(np.cumsum(n) - n, n)
    tj = t[j]
    # Floor first, then the flat index in the unclipped window: integer arithmetic, exact in
    # float64.
    offset = corner[0] * shape[1] + corner[1]
    flat = np.repeat(sin, n)
    flat *= tj
    flat += ly
    np.floor(flat, out=flat)
    flat *= shape[1]
    x = np.repeat(cos, n)
    x *= tj
    x += lx
    np.floor(x, out=x)
    flat += x
    flat += offset
    end = np.floor(ly + hit_cells * sin[hit])
    end *= shape[1]
    end += np.floor(lx + hit_cells * cos[hit])
    end += offset
    delta = np.zeros(shape[0] * shape[1], dtype=np.float32)
    delta[flat.astype(np.intp)] = l_miss
    delta[end.astype(np.intp)] = l_hit  # after the free cells: a cell both is a hit
    return delta.reshape(shape)


@dataclass(frozen=True)
class OccupancyParams(Params):
    """Occupancy mapping parameters (sensor model after OctoMap's defaults)."""

    resolution_m: float = param(0.05, "cell size of the occupancy grid", source="ROS map_server",
                                gt=0)
    margin_m: float = param(
        1.0, "margin added around the layout bounds when sizing the grid", source="doorway-explorer",
        ge=0
    )
    p_hit: float = param(0.7, "occupancy probability of a cell a beam ended in", source="OctoMap",
                         gt=0.5, lt=1)
    p_miss: float = param(
        0.4, "occupancy probability of a cell a beam passed through", source="OctoMap", gt=0, lt=0.5
    )
    clamp_min_logodds: float = param(
        -2.0,
        "lower clamp of a cell's log-odds (keeps free cells able to become occupied)",
        source="OctoMap", lt=0,
    )
    clamp_max_logodds: float = param(
        3.5,
        "upper clamp of a cell's log-odds (keeps occupied cells able to become free)",
        source="OctoMap", gt=0,
    )
    ray_step_fraction: float = param(
        0.5, "ray sampling step as a fraction of the resolution", source="doorway-explorer",
        gt=0, le=1
    )
    clear_on_max_range: bool = param(
        True,
        "beams at or over range_max clear free space up to range_max (no obstacle)",
        source="ROS REP-117",
    )

    def grid_for(self, bounds_m: tuple[float, float, float, float]) -> GridSpec:
        """The grid covering layout ``bounds_m`` ``(xmin, ymin, xmax, ymax)`` plus the margin."""
        return GridSpec.covering(bounds_m, self.resolution_m, self.margin_m)


class OccupancyGrid:
    """Log-odds occupancy grid on ``spec`` (``(rows, cols)``, row = y, col = x)."""

    def __init__(self, spec: GridSpec, params: OccupancyParams | None = None) -> None:
        self.params = params or OccupancyParams()
        self._l_hit = logit(self.params.p_hit)
        self._l_miss = logit(self.params.p_miss)
        self.reset(spec)

    def reset(self, spec: GridSpec | None = None) -> None:
        """Forget everything (optionally on a new grid)."""
        if spec is not None:
            if spec.rows <= 0 or spec.cols <= 0:
                raise ValueError(f"grid shape must be positive, got {spec.shape}")
            self.spec = spec
        self.logodds = np.zeros(self.spec.shape, dtype=np.float32)
        self.observed = np.zeros(self.spec.shape, dtype=bool)
        # probability() and to_ros() of every cell, kept current by update() at the cells a
        # scan changed (module docstring). They follow logodds and observed as this class
        # changes them: code that writes those arrays itself must call _refresh() after.
        self._prob = np.empty(self.spec.shape, dtype=np.float32)
        self._ros = np.empty(self.spec.shape, dtype=np.int8)
        self._refresh()
        self.scans = 0
        self.cells_touched_last = 0
        self.rejected_beams_last = 0

    def update(
        self,
        pose_xyyaw: np.ndarray,
        ranges: np.ndarray,
        angle_min_rad: float,
        angle_increment_rad: float,
        range_min_m: float,
        range_max_m: float,
    ) -> int:
        """Integrate one scan.

        ``pose_xyyaw`` ``(3,)`` float64: the lidar's world pose (m, m, rad); ``ranges`` ``(B,)``
        float32 metres, beam i at bearing ``angle_min_rad + i * angle_increment_rad`` from the
        lidar's x axis. Returns the number of cells touched (free or hit).
        """
        window = self.scan_delta(pose_xyyaw, ranges, angle_min_rad, angle_increment_rad,
                                 range_min_m, range_max_m)
        self.scans += 1
        if window is None:
            self.cells_touched_last = 0
            return 0
        (r0, r1, c0, c1), delta = window
        p = self.params
        cells = self.logodds[r0:r1, c0:c1]
        updated = cells + delta  # + 0 leaves an untouched cell as it was
        np.clip(updated, p.clamp_min_logodds, p.clamp_max_logodds, out=updated)
        touched = delta != 0.0
        seen = self.observed[r0:r1, c0:c1]
        # Only cells whose log-odds changed need their exports recomputed, and those seen for
        # the first time (their ROS value leaves -1).
        changed = (updated != cells) | (touched & ~seen)
        cells[...] = updated
        seen |= touched
        rows, cols = np.divmod(np.flatnonzero(changed), c1 - c0)  # (np.nonzero is slower)
        self._refresh(rows + r0, cols + c0)
        self.cells_touched_last = int(np.count_nonzero(touched))
        return self.cells_touched_last

    def scan_delta(
        self,
        pose_xyyaw: np.ndarray,
        ranges: np.ndarray,
        angle_min_rad: float,
        angle_increment_rad: float,
        range_min_m: float,
        range_max_m: float,
    ) -> tuple[tuple[int, int, int, int], np.ndarray] | None:
        """One scan's log-odds change, without applying it: ``((r0, r1, c0, c1), delta)``, the
        window of this grid it touches (rows ``r0:r1``, columns ``c0:c1``) and ``delta``
        float32 of the window's shape (``l_hit``, ``l_miss`` or 0 per cell); None when the
        scan's reach lies off the grid. Arguments as :meth:`update`, which applies it."""
        pose = np.asarray(pose_xyyaw, dtype=np.float64)
        if pose.shape != (3,) or not np.all(np.isfinite(pose)):
            raise ValueError(f"pose_xyyaw must be 3 finite numbers, got {pose_xyyaw!r}")
        r = np.asarray(ranges, dtype=np.float64)
        if r.ndim != 1:
            raise ValueError(f"ranges must be 1-D, got shape {r.shape}")
        if not (math.isfinite(angle_min_rad) and math.isfinite(angle_increment_rad)):
            raise ValueError("angle_min_rad and angle_increment_rad must be finite")
        if not (math.isfinite(range_max_m) and 0.0 <= range_min_m < range_max_m):
            raise ValueError(
                f"need 0 <= range_min_m < range_max_m (finite), got {range_min_m}, {range_max_m}"
            )
        p, spec = self.params, self.spec
        res = spec.resolution_m

        with np.errstate(invalid="ignore"):
            too_far = r >= range_max_m
            valid = too_far | (r >= range_min_m)  # NaN compares False: dropped here
        hit = valid & ~too_far
        free_len = np.where(hit, r, range_max_m if p.clear_on_max_range else 0.0)
        free_len[~valid] = 0.0
        self.rejected_beams_last = int((~valid).sum())

        # All geometry in cell units relative to the scan window's corner (c0, r0): every cell
        # within range_max of the lidar plus one cell each side, clipped to the grid.
        step = p.ray_step_fraction
        rng_cells = range_max_m / res
        sx = (pose[0] - spec.origin_xy_m[0]) / res
        sy = (pose[1] - spec.origin_xy_m[1]) / res
        c0u, r0u = math.floor(sx - rng_cells) - 1, math.floor(sy - rng_cells) - 1
        c1u, r1u = math.floor(sx + rng_cells) + 2, math.floor(sy + rng_cells) + 2
        c0, r0 = max(c0u, 0), max(r0u, 0)
        c1, r1 = min(c1u, spec.cols), min(r1u, spec.rows)
        if c1 <= c0 or r1 <= r0:
            return None
        lx, ly = sx - c0, sy - r0
        ang = pose[2] + angle_min_rad + angle_increment_rad * np.arange(r.size)
        cos, sin = np.cos(ang), np.sin(ang)
        t = np.arange(int(np.ceil(rng_cells / step)) + 1) * step
        delta = _scan_deltas(lx, ly, cos, sin, t, free_len / res, r[hit] / res, hit,
                             (r0 - r0u, c0 - c0u), (r1u - r0u, c1u - c0u), self._l_miss, self._l_hit)
        # Crop the unclipped window to the grid: what lay beyond the grid's edge goes.
        return (r0, r1, c0, c1), delta[r0 - r0u:r1 - r0u, c0 - c0u:c1 - c0u]

    def integrate(self, pose_xyyaw: np.ndarray, frame, slam=None) -> int:
        """``frame``'s scan (a ``sim/frame``) from ``pose_xyyaw``; ``slam`` (the tick's
        ``slam/pose``) is for grids that follow keyframes, and unused here. A frame without a
        scan (between the lidar's turns) changes nothing."""
        if not len(frame.scan_m):
            self.cells_touched_last = 0
            return 0
        return self.update(pose_xyyaw, frame.scan_m, frame.scan_angle_min_rad,
                           frame.scan_angle_increment_rad, frame.scan_range_min_m,
                           frame.scan_range_max_m)

    def _refresh(self, rows: np.ndarray | slice = slice(None),
                 cols: np.ndarray | slice = slice(None)) -> None:
        """Recompute the probability and ROS caches at ``[rows, cols]`` from the log-odds and
        the observed mask (the whole grid by default): index arrays of the cells a scan
        changed, elementwise as a whole-grid recomputation, so with the same values."""
        prob = probability_of(self.logodds[rows, cols])
        self._prob[rows, cols] = prob
        self._ros[rows, cols] = ros_of(prob, self.observed[rows, cols])

    def probability(self) -> np.ndarray:
        """``(rows, cols)`` float32 occupancy probability (0.5 where never observed)."""
        return self._prob.copy()

    def to_ros(self) -> np.ndarray:
        """``(rows, cols)`` int8 ROS OccupancyGrid data: -1 never observed, else 0..100 percent."""
        return self._ros.copy()

    def seed_from_ros(self, values: np.ndarray) -> int:
        """Start from a published map instead of nothing (a restarted mapping rejoining its
        episode): ``values`` ``(rows, cols)`` int8 as :meth:`to_ros` gives on this grid, -1
        unknown, else 0..100 percent; each known cell gets the log-odds of its probability
        (within the clamps). Returns the number of known cells."""
        values = np.asarray(values)
        if values.shape != self.spec.shape:
            raise ValueError(f"seed map has shape {values.shape}, this grid {self.spec.shape}")
        self.reset()
        known = values >= 0
        p = np.clip(values.astype(np.float32) / 100.0, 0.01, 0.99)
        seeded = np.log(p / (1.0 - p))
        lo, hi = self.params.clamp_min_logodds, self.params.clamp_max_logodds
        self.logodds[known] = np.clip(seeded[known], lo, hi)
        self.observed[:] = known
        self._refresh()
        return int(np.count_nonzero(known))

    def known_cells(self) -> int:
        """Number of cells observed at least once."""
        return int(np.count_nonzero(self.observed))

    def known_area_m2(self) -> float:
        """Area of the observed cells in square metres."""
        return self.known_cells() * self.spec.resolution_m**2


def integrate_scan(grid: OccupancyGrid, frame, pose_xyyaw: np.ndarray | None = None,
                   slam=None) -> int:
    """A tick's scan, a ``sim/frame``, into ``grid`` from ``pose_xyyaw`` (the robot's pose of
    that tick, ``run.pose_source``; None: the frame's odometry pose), as a real robot would
    have it, with the tick's ``slam/pose`` when the pose is its estimate (a
    :class:`~services.mapping.submaps.SubmapGrid` follows its keyframes); returns the cells
    touched (:meth:`OccupancyGrid.update`)."""
    pose = frame.odom_xyyaw if pose_xyyaw is None else pose_xyyaw
    return grid.integrate(pose, frame, slam)
