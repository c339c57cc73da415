"""Log-odds occupancy grid built from planar lidar scans.

Each scan updates every cell it touches once (as OctoMap does per scan): cells holding a beam
end point get ``logit(p_hit)``, cells its rays passed through before their end point get
``logit(p_miss)``; a cell that is both in one scan counts as a hit. Log-odds are clamped so the
map can change its mind. Rays are sampled at sub-cell steps for all beams at once with numpy (no
loop over beams or cells); samples are scattered into boolean masks of the scan's window, which
also removes duplicates.

Beams follow ROS REP-117: ``range < range_min``, NaN and ``-inf`` are invalid and ignored; a
beam at or over ``range_max`` (or ``+inf``) saw nothing within range, so it clears free space up
to ``range_max`` and marks no obstacle.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from shared.grid import UNKNOWN, GridSpec
from shared.params import param

log = logging.getLogger(__name__)


def logit(p: float) -> float:
    """Log-odds of a probability in (0, 1)."""
    return float(np.log(p / (1.0 - p)))


@dataclass(frozen=True)
class OccupancyParams:
    """Occupancy mapping parameters (sensor model after OctoMap's defaults)."""

    resolution_m: float = param(0.05, "cell size of the occupancy grid", source="ROS map_server")
    margin_m: float = param(
        1.0, "margin added around the layout bounds when sizing the grid", source="doorway-explorer"
    )
    p_hit: float = param(0.7, "occupancy probability of a cell a beam ended in", source="OctoMap")
    p_miss: float = param(
        0.4, "occupancy probability of a cell a beam passed through", source="OctoMap"
    )
    clamp_min_logodds: float = param(
        -2.0,
        "lower clamp of a cell's log-odds (keeps free cells able to become occupied)",
        source="OctoMap",
    )
    clamp_max_logodds: float = param(
        3.5,
        "upper clamp of a cell's log-odds (keeps occupied cells able to become free)",
        source="OctoMap",
    )
    ray_step_fraction: float = param(
        0.5, "ray sampling step as a fraction of the resolution", source="doorway-explorer"
    )
    clear_on_max_range: bool = param(
        True,
        "beams at or over range_max clear free space up to range_max (no obstacle)",
        source="ROS REP-117",
    )

    def __post_init__(self) -> None:
        if not self.resolution_m > 0.0:
            raise ValueError(f"resolution_m must be > 0, got {self.resolution_m}")
        if not self.margin_m >= 0.0:
            raise ValueError(f"margin_m must be >= 0, got {self.margin_m}")
        if not 0.5 < self.p_hit < 1.0:
            raise ValueError(f"p_hit must be in (0.5, 1), got {self.p_hit}")
        if not 0.0 < self.p_miss < 0.5:
            raise ValueError(f"p_miss must be in (0, 0.5), got {self.p_miss}")
        if not self.clamp_min_logodds < 0.0 < self.clamp_max_logodds:
            raise ValueError(
                "clamp bounds must satisfy clamp_min_logodds < 0 < clamp_max_logodds, got "
                f"{self.clamp_min_logodds}, {self.clamp_max_logodds}"
            )
        if not 0.0 < self.ray_step_fraction <= 1.0:
            raise ValueError(f"ray_step_fraction must be in (0, 1], got {self.ray_step_fraction}")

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
        pose = np.asarray(pose_xyyaw, dtype=np.float64)
        if pose.shape != (3,) or not np.all(np.isfinite(pose)):
            raise ValueError(f"pose_xyyaw must be 3 finite numbers, got {pose_xyyaw!r}")
        r = np.asarray(ranges, dtype=np.float64)
        if r.ndim != 1:
            raise ValueError(f"ranges must be 1-D, got shape {r.shape}")
        if not (np.isfinite(angle_min_rad) and np.isfinite(angle_increment_rad)):
            raise ValueError("angle_min_rad and angle_increment_rad must be finite")
        if not (np.isfinite(range_max_m) and 0.0 <= range_min_m < range_max_m):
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

        # All geometry in cell units relative to the scan window's corner.
        step = p.ray_step_fraction
        rng_cells = range_max_m / res
        sx = (pose[0] - spec.origin_xy_m[0]) / res
        sy = (pose[1] - spec.origin_xy_m[1]) / res
        c0 = max(int(np.floor(sx - rng_cells)) - 1, 0)
        r0 = max(int(np.floor(sy - rng_cells)) - 1, 0)
        c1 = min(int(np.floor(sx + rng_cells)) + 2, spec.cols)
        r1 = min(int(np.floor(sy + rng_cells)) + 2, spec.rows)
        if c1 <= c0 or r1 <= r0:
            self.cells_touched_last = 0
            self.scans += 1
            return 0
        wr, wc = r1 - r0, c1 - c0
        lx, ly = sx - c0, sy - r0

        ang = pose[2] + angle_min_rad + angle_increment_rad * np.arange(r.size)
        cos, sin = np.cos(ang), np.sin(ang)
        t = np.arange(int(np.ceil(rng_cells / step)) + 1) * step
        along = t[None, :] < (free_len / res)[:, None]
        xs = lx + t[None, :] * cos[:, None]
        ys = ly + t[None, :] * sin[:, None]
        cols = np.floor(xs[along]).astype(np.int64)
        rows = np.floor(ys[along]).astype(np.int64)
        inside = (rows >= 0) & (rows < wr) & (cols >= 0) & (cols < wc)
        free_mask = np.zeros(wr * wc, dtype=bool)
        free_mask[rows[inside] * wc + cols[inside]] = True

        hx = np.floor(lx + (r[hit] / res) * cos[hit]).astype(np.int64)
        hy = np.floor(ly + (r[hit] / res) * sin[hit]).astype(np.int64)
        h_in = (hy >= 0) & (hy < wr) & (hx >= 0) & (hx < wc)
        hit_mask = np.zeros(wr * wc, dtype=bool)
        hit_mask[hy[h_in] * wc + hx[h_in]] = True
        free_mask &= ~hit_mask

        free_mask = free_mask.reshape(wr, wc)
        hit_mask = hit_mask.reshape(wr, wc)
        window = self.logodds[r0:r1, c0:c1]
        window[free_mask] += self._l_miss
        window[hit_mask] += self._l_hit
        np.clip(window, p.clamp_min_logodds, p.clamp_max_logodds, out=window)
        touched = free_mask | hit_mask
        self.observed[r0:r1, c0:c1] |= touched
        self.cells_touched_last = int(np.count_nonzero(touched))
        self.scans += 1
        return self.cells_touched_last

    def probability(self) -> np.ndarray:
        """``(rows, cols)`` float32 occupancy probability (0.5 where never observed)."""
        return (1.0 / (1.0 + np.exp(-self.logodds))).astype(np.float32)

    def to_ros(self) -> np.ndarray:
        """``(rows, cols)`` int8 ROS OccupancyGrid data: -1 never observed, else 0..100 percent."""
        out = np.rint(self.probability() * 100.0).astype(np.int8)
        out[~self.observed] = UNKNOWN
        return out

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
        return int(np.count_nonzero(known))

    def known_cells(self) -> int:
        """Number of cells observed at least once."""
        return int(np.count_nonzero(self.observed))

    def known_area_m2(self) -> float:
        """Area of the observed cells in square metres."""
        return self.known_cells() * self.spec.resolution_m**2
