"""Grid geometry shared by every map-shaped array (ROS OccupancyGrid conventions).

A grid is ``rows x cols`` with ``row = y`` and ``col = x``; ``origin_xy_m`` is the world
position of the corner of cell (0, 0); cell (r, c) covers
``[ox + c*res, ox + (c+1)*res) x [oy + r*res, oy + (r+1)*res)``.
Cell values follow ROS: -1 unknown, 0..100 occupancy probability in percent.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

UNKNOWN = -1
FREE = 0
OCCUPIED = 100


@dataclass(frozen=True)
class GridSpec:
    """Placement of a 2-D grid in the world frame."""

    origin_xy_m: tuple[float, float]
    resolution_m: float
    shape: tuple[int, int]  # (rows, cols)

    @classmethod
    def covering(
        cls, bounds_m: tuple[float, float, float, float], resolution_m: float, margin_m: float = 0.0
    ) -> GridSpec:
        """The grid that covers ``(xmin, ymin, xmax, ymax)`` plus ``margin_m`` on each side."""
        xmin, ymin, xmax, ymax = bounds_m
        xmin, ymin, xmax, ymax = xmin - margin_m, ymin - margin_m, xmax + margin_m, ymax + margin_m
        cols = int(np.ceil((xmax - xmin) / resolution_m))
        rows = int(np.ceil((ymax - ymin) / resolution_m))
        return cls((float(xmin), float(ymin)), float(resolution_m), (rows, cols))

    @classmethod
    def of(cls, msg) -> GridSpec:
        """The placement a grid message states (``origin_xy_m``, ``resolution_m``, ``grid``:
        ``map/occupancy``, ``map/semantic``)."""
        return cls(tuple(msg.origin_xy_m), msg.resolution_m, tuple(msg.grid.shape))

    @property
    def rows(self) -> int:
        return self.shape[0]

    @property
    def cols(self) -> int:
        return self.shape[1]

    @property
    def bounds_m(self) -> tuple[float, float, float, float]:
        ox, oy = self.origin_xy_m
        return (ox, oy, ox + self.cols * self.resolution_m, oy + self.rows * self.resolution_m)

    def world_to_cell(self, xy_m: np.ndarray) -> np.ndarray:
        """``(..., 2)`` world x, y in metres -> ``(..., 2)`` int64 (row, col); may lie outside."""
        xy = np.asarray(xy_m, dtype=np.float64)
        col = np.floor((xy[..., 0] - self.origin_xy_m[0]) / self.resolution_m)
        row = np.floor((xy[..., 1] - self.origin_xy_m[1]) / self.resolution_m)
        return np.stack([row, col], axis=-1).astype(np.int64)

    def cell_to_world(self, rc: np.ndarray) -> np.ndarray:
        """``(..., 2)`` (row, col) -> ``(..., 2)`` float64 world x, y of the cell centres."""
        rc = np.asarray(rc, dtype=np.float64)
        x = self.origin_xy_m[0] + (rc[..., 1] + 0.5) * self.resolution_m
        y = self.origin_xy_m[1] + (rc[..., 0] + 0.5) * self.resolution_m
        return np.stack([x, y], axis=-1)

    def inside(self, rc: np.ndarray) -> np.ndarray:
        """Boolean mask of which ``(..., 2)`` (row, col) lie inside the grid."""
        rc = np.asarray(rc)
        return (rc[..., 0] >= 0) & (rc[..., 0] < self.rows) & (rc[..., 1] >= 0) & (rc[..., 1] < self.cols)

    def cell_centres(self) -> tuple[np.ndarray, np.ndarray]:
        """World x and y of every cell centre, each ``(rows, cols)`` float64."""
        ox, oy = self.origin_xy_m
        xs = ox + (np.arange(self.cols) + 0.5) * self.resolution_m
        ys = oy + (np.arange(self.rows) + 0.5) * self.resolution_m
        return np.meshgrid(xs, ys)

    def to_dict(self) -> dict:
        return {"origin_xy_m": list(self.origin_xy_m), "resolution_m": self.resolution_m, "shape": list(self.shape)}

    @classmethod
    def from_dict(cls, d: dict) -> GridSpec:
        return cls(tuple(map(float, d["origin_xy_m"])), float(d["resolution_m"]), tuple(map(int, d["shape"])))


def distance_cells(free: np.ndarray) -> np.ndarray:
    """``(rows, cols)`` float64 Euclidean distance, in cells, from each cell centre of the bool
    mask ``free`` to the nearest centre of a cell outside it (0 on those; every cell is ``free``:
    ``inf``).

    OpenCV's precise mask is the exact Euclidean transform (as scipy's distance_transform_edt)
    at a tenth of the time on map-sized grids, but its float32 result is not a function of its
    input alone: the same mask transformed twice in one process differs in the last bit of some
    cells (OpenCV 5.1, with one thread or several). Cell-centre distances are square roots of
    whole numbers, so the squares are rounded back to them and the root taken again, which makes
    the result exact and repeatable.
    """
    import cv2  # here: a process that only reads grid specs (a CLI) need not load OpenCV

    free = np.ascontiguousarray(free, dtype=bool)
    if free.all():
        return np.full(free.shape, np.inf)
    cells = cv2.distanceTransform(free.view(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    sq = cells.astype(np.float64)
    np.square(sq, out=sq)
    np.rint(sq, out=sq)
    return np.sqrt(sq, out=sq)
