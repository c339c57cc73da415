"""Frontier extraction: clusters of known-free cells bordering unknown space.

A frontier cell is a known-free cell 8-adjacent to an unknown cell. Frontier cells are grouped
into clusters by 8-connected components of the frontier cells grown by ``bridge_cells``, so
that cells a small gap apart are one cluster: at its range limit a lidar's beams are farther apart
than a cell (360 beams at 3.5 m: 6 cm), which breaks the frontier along the range arc into pieces
each shorter than the minimum size, and a long frontier would be dropped as a handful of crumbs. A
cluster's *goal point* is the frontier cell nearest its centroid among those the robot can reach. explore_lite sends the robot to the centroid itself,
which for a curved frontier often lies in unknown space or behind a wall; choosing a reachable
frontier cell avoids that flaw.

Cluster size follows explore_lite: a frontier is a band one cell wide, so its cell count times
the resolution approximates its length in metres (``size_m``); the minimum size is compared in
those metres. The approximation counts a diagonal run of ``n`` cells as ``n * resolution`` (its
true length is up to sqrt(2) times more) and a staircase boundary as somewhat longer than it is.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from shared.grid import GridSpec
from shared.params import Params, param

_EIGHT_U8 = np.ones((3, 3), dtype=np.uint8)


@dataclass(frozen=True)
class FrontierParams(Params):
    """How frontier cells and clusters are found."""

    min_frontier_size_m: float = param(
        0.75,
        "clusters shorter than this (cell count * resolution) are dropped",
        source="explore_lite (shipped launch file)", ge=0,
    )
    free_threshold: int = param(
        25,
        "occupancy values 0..free_threshold count as known free",
        source="ROS map_saver (threshold_free)", ge=0, le=100,
    )
    fallback_min_size_m: float = param(
        0.25,
        "when no cluster reaches min_frontier_size_m, clusters down to this size are the "
        "candidates, and exploration is done only when none of these remains either: a "
        "doorway seen at an angle leaves a frontier shorter than the minimum",
        source="doorway-explorer (docs/architecture.md Scheduling)", ge=0,
    )
    bridge_cells: int = param(
        1,
        "frontier cells join one cluster when the squares around them grown by this many cells "
        "touch, i.e. across gaps of up to twice as many cells (0: plain 8-connectivity)",
        source="doorway-explorer: a lidar's beams at its range limit are 1.2 cells apart",
        ge=0, le=5,
    )

    def __post_init__(self) -> None:
        if not self.fallback_min_size_m <= self.min_frontier_size_m:
            raise ValueError(
                f"fallback_min_size_m must be <= min_frontier_size_m, got "
                f"{self.fallback_min_size_m} > {self.min_frontier_size_m}")


@dataclass(frozen=True)
class Frontiers:
    """Kept frontier clusters as a struct of arrays, ``n`` clusters, ids ``0..n-1``.

    Clusters appear in the raster order of their first cell (row-major from cell (0, 0)), so the
    same grid always gives the same ids.
    """

    id: np.ndarray  # (n,) int64
    size_cells: np.ndarray  # (n,) int64, all frontier cells of the cluster
    size_m: np.ndarray  # (n,) float64, size_cells * resolution (see the module docstring)
    centroid_xy_m: np.ndarray  # (n, 2) float64, mean of the cluster's cell centres
    goal_rc: np.ndarray  # (n, 2) int64, reachable frontier cell nearest the centroid
    goal_xy_m: np.ndarray  # (n, 2) float64, world position of goal_rc's centre
    goal_cost_m: np.ndarray  # (n,) float64, reachable_cost at goal_rc
    cell_flat: np.ndarray  # (K,) int64 flat grid index of every cell of the kept clusters
    cell_label: np.ndarray  # (K,) int32 id + 1 of the cluster of each of those cells
    shape: tuple[int, int]  # the grid's

    def __len__(self) -> int:
        return int(self.id.shape[0])

    @classmethod
    def empty(cls, shape: tuple[int, int]) -> Frontiers:
        """No clusters, on a grid of ``shape``."""
        i, x = np.zeros(0, np.int64), np.zeros(0)
        xy, rc = np.zeros((0, 2)), np.zeros((0, 2), np.int64)
        return cls(i, i, x, xy, rc, xy, x, i, np.zeros(0, np.int32), tuple(shape))

    @property
    def labels(self) -> np.ndarray:
        """``(rows, cols)`` int32: 0 off-frontier, id + 1 on a kept cluster's cells. Drawn on
        demand: a replan needs only the clusters."""
        out = np.zeros(self.shape, dtype=np.int32)
        out.reshape(-1)[self.cell_flat] = self.cell_label
        return out


def _validate(occupancy: np.ndarray, spec: GridSpec, reachable_cost: np.ndarray) -> None:
    if not isinstance(occupancy, np.ndarray) or occupancy.dtype != np.int8:
        got = getattr(occupancy, "dtype", type(occupancy))
        raise ValueError(f"occupancy must be an int8 numpy array, got {got}")
    if occupancy.shape != tuple(spec.shape):
        raise ValueError(
            f"occupancy shape {occupancy.shape} differs from the grid spec {tuple(spec.shape)}"
        )
    if reachable_cost.shape != occupancy.shape:
        raise ValueError(
            f"reachable_cost shape {reachable_cost.shape} differs from occupancy {occupancy.shape}"
        )
    if occupancy.size and (occupancy.min() < -1 or occupancy.max() > 100):
        raise ValueError("occupancy values must be -1 (unknown) or 0..100 (ROS OccupancyGrid)")


def frontier_mask(occupancy: np.ndarray, free_threshold: int) -> np.ndarray:
    """``(rows, cols)`` bool: known-free cells 8-adjacent to an unknown cell.

    Cells beyond the grid's edge count as not unknown: nothing can be learnt there.
    """
    unknown = (occupancy < 0).view(np.uint8)
    free = (occupancy >= 0) & (occupancy <= free_threshold)
    # cv2.dilate pads with a value that never wins a maximum, as binary_dilation pads with 0.
    return free & cv2.dilate(unknown, _EIGHT_U8).view(bool)


def _free_window(occupancy: np.ndarray, free_threshold: int) -> tuple[slice, slice] | None:
    """Bounding box of the known-free cells grown by one cell (all their neighbours)."""
    free = (occupancy >= 0) & (occupancy <= free_threshold)
    c, r, w, h = cv2.boundingRect(free.view(np.uint8))
    if w == 0:
        return None
    r1, c1 = occupancy.shape
    return (slice(max(r - 1, 0), min(r + h + 1, r1)), slice(max(c - 1, 0), min(c + w + 1, c1)))


def _label_raster_order(mask: np.ndarray, bridge: int = 0) -> tuple[int, np.ndarray, np.ndarray]:
    """8-connected components of ``mask`` grown by ``bridge`` cells (so cells up to ``2 * bridge``
    empty cells apart join): ``(n, flat, lab)``, ``flat`` the ascending flat indices of the mask's
    cells and ``lab`` their labels 1..n, numbered in the raster order of each component's first
    mask cell (OpenCV's own numbering is an implementation detail, so ids never depend on it)."""
    grown = mask.view(np.uint8)
    if bridge > 0:
        grown = cv2.dilate(grown, np.ones((2 * bridge + 1, 2 * bridge + 1), np.uint8))
    n1, raw = cv2.connectedComponents(grown, connectivity=8, ltype=cv2.CV_32S)
    # Every component of the grown mask holds mask cells, so labels 1..n1-1 all occur.
    flat = np.flatnonzero(mask)
    lab = raw.ravel()[flat]
    first = np.full(n1, flat.size, dtype=np.int64)
    np.minimum.at(first, lab, np.arange(flat.size))
    rank = np.zeros(n1, dtype=np.int32)
    rank[np.argsort(first[1:], kind="stable") + 1] = np.arange(1, n1, dtype=np.int32)
    return n1 - 1, flat, rank[lab]


def extract_frontiers(
    occupancy: np.ndarray,
    spec: GridSpec,
    reachable_cost: np.ndarray,
    params: FrontierParams,
) -> Frontiers:
    """Frontier clusters of an occupancy grid, each with a reachable goal point.

    ``occupancy``: ``(rows, cols)`` int8, ROS values (-1 unknown, 0..100 percent occupied).
    ``reachable_cost``: ``(rows, cols)`` float64 path cost from the robot in metres, ``np.inf``
    where the robot cannot go (a cell that is not traversable, blacklisted or disconnected).
    Clusters shorter than ``params.min_frontier_size_m`` and clusters without a reachable cell are
    dropped. Ties in the distance to the centroid go to the earlier cell in raster order. The work
    runs on the bounding box of the known-free cells, which holds every frontier cell.
    """
    reachable_cost = np.asarray(reachable_cost)
    _validate(occupancy, spec, reachable_cost)
    res = spec.resolution_m
    window = _free_window(occupancy, params.free_threshold)
    if window is None:
        return Frontiers.empty(occupancy.shape)
    sub = occupancy[window]
    n_labels, flat, lab = _label_raster_order(
        frontier_mask(sub, params.free_threshold), params.bridge_cells
    )
    rows, cols = np.divmod(flat, sub.shape[1])

    counts = np.bincount(lab, minlength=n_labels + 1)
    # The comparison is done in cells so that 15 cells of 0.05 m meet 0.75 m despite rounding.
    min_cells = math.ceil(params.min_frontier_size_m / res - 1e-9)
    safe = np.maximum(counts, 1)
    cent_r = np.bincount(lab, weights=rows, minlength=n_labels + 1) / safe
    cent_c = np.bincount(lab, weights=cols, minlength=n_labels + 1) / safe

    cost = reachable_cost[window].ravel()[flat]
    cand = np.flatnonzero(np.isfinite(cost))
    d2 = (rows[cand] - cent_r[lab[cand]]) ** 2 + (cols[cand] - cent_c[lab[cand]]) ** 2
    # flat indices are ascending, so a stable sort by (label, d2) keeps raster order among ties.
    order = cand[np.lexsort((d2, lab[cand]))]
    first = np.ones(order.shape[0], dtype=bool)
    first[1:] = lab[order][1:] != lab[order][:-1]
    best = order[first]  # one index into `flat` per label that has a reachable cell

    best_lab = lab[best]
    keep = counts[best_lab] >= min_cells
    best, best_lab = best[keep], best_lab[keep]
    n = best.shape[0]

    lut = np.zeros(n_labels + 1, dtype=np.int32)
    lut[best_lab] = np.arange(1, n + 1, dtype=np.int32)
    offset = np.array([window[0].start, window[1].start])
    cell_label = lut[lab]
    on = np.flatnonzero(cell_label)
    cells = (
        (rows[on] + offset[0]) * occupancy.shape[1] + cols[on] + offset[1],
        cell_label[on],
        occupancy.shape,
    )
    goal_rc = np.stack([rows[best], cols[best]], axis=-1).astype(np.int64).reshape(n, 2) + offset
    centroid_rc = np.stack([cent_r[best_lab], cent_c[best_lab]], axis=-1).reshape(n, 2) + offset
    size_cells = counts[best_lab].astype(np.int64)
    return _frontiers(spec, size_cells, cost[best].astype(np.float64), centroid_rc, goal_rc, cells)


def _frontiers(
    spec: GridSpec,
    size_cells: np.ndarray,
    goal_cost_m: np.ndarray,
    centroid_rc: np.ndarray,
    goal_rc: np.ndarray,
    cells: tuple[np.ndarray, np.ndarray, tuple[int, int]],
) -> Frontiers:
    n = size_cells.shape[0]
    return Frontiers(
        id=np.arange(n, dtype=np.int64),
        size_cells=size_cells,
        size_m=size_cells * spec.resolution_m,
        centroid_xy_m=spec.cell_to_world(centroid_rc).reshape(n, 2),
        goal_rc=goal_rc,
        goal_xy_m=spec.cell_to_world(goal_rc).reshape(n, 2),
        goal_cost_m=goal_cost_m,
        cell_flat=cells[0],
        cell_label=cells[1],
        shape=tuple(cells[2]),
    )
