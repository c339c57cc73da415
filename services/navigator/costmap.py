"""Nav2-style inflated costmap from a ROS occupancy grid.

Two views of one inflation formula:

* :func:`nav2_cost` gives Nav2's 0-255 cell costs (``nav2_costmap_2d`` semantics: 254 lethal,
  253 inscribed, 255 unknown, ``252 * exp(-cost_scaling_factor * (d - inscribed))`` falloff out to
  the inflation radius, 0 beyond);
* :func:`build_costmap` turns those into float64 traversal costs for the planner: NavFn's
  ``neutral + factor * cost`` weighting normalised so that free space far from obstacles costs
  exactly 1.0 per cell, ``np.inf`` where the robot cannot be.

Distances are Euclidean between cell centres (OpenCV's exact ``DIST_MASK_PRECISE`` transform)
times the resolution, as Nav2's inflation layer measures them.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from shared.params import param

LETHAL = 254
INSCRIBED = 253
NO_INFORMATION = 255
MAX_NON_OBSTACLE = 252


@dataclass(frozen=True)
class CostmapParams:
    """Inflation and traversal-cost parameters (Nav2 inflation layer, NavFn cost weighting)."""

    robot_radius_m: float = param(
        0.22, "inscribed radius: cells this close to an obstacle are unreachable", source="Nav2"
    )
    inflation_radius_m: float = param(
        0.55, "distance from an obstacle beyond which no inflation cost is added", source="Nav2"
    )
    cost_scaling_factor: float = param(
        3.0,
        "exponential decay rate (1/m) of the inflation cost beyond the inscribed radius",
        source="Nav2",
    )
    occupied_threshold: int = param(
        65,
        "ROS occupancy value (0-100) at or above which a cell is an obstacle",
        source="Nav2 map_server occupied_thresh",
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
        source="doorway-explorer",
    )
    neutral_cost: float = param(
        50.0,
        "NavFn cost of a free cell; with cost_factor sets the weight of inflation cost",
        source="Nav2 NavFn",
    )
    cost_factor: float = param(
        0.8, "NavFn weight of the 0-252 inflation cost added to neutral_cost", source="Nav2 NavFn"
    )

    def __post_init__(self) -> None:
        if not self.robot_radius_m >= 0.0:
            raise ValueError(f"robot_radius_m must be >= 0, got {self.robot_radius_m}")
        if not self.inflation_radius_m >= self.robot_radius_m:
            raise ValueError(
                f"inflation_radius_m ({self.inflation_radius_m}) must be >= robot_radius_m "
                f"({self.robot_radius_m})"
            )
        if not self.cost_scaling_factor >= 0.0:
            raise ValueError(f"cost_scaling_factor must be >= 0, got {self.cost_scaling_factor}")
        if not 0 <= self.occupied_threshold <= 100:
            raise ValueError(f"occupied_threshold must be in 0..100, got {self.occupied_threshold}")
        if not self.unknown_cost >= 1.0:
            raise ValueError(f"unknown_cost must be >= 1.0 (free space), got {self.unknown_cost}")
        if not (self.neutral_cost > 0.0 and self.cost_factor >= 0.0):
            raise ValueError("neutral_cost must be > 0 and cost_factor >= 0")


def _check_occupancy(occupancy: np.ndarray, resolution_m: float) -> np.ndarray:
    occ = np.asarray(occupancy)
    if occ.ndim != 2 or occ.size == 0:
        raise ValueError(f"occupancy must be a non-empty 2-D (rows, cols) array, got {occ.shape}")
    if not np.issubdtype(occ.dtype, np.integer):
        raise ValueError(f"occupancy must be an integer array of ROS values, got {occ.dtype}")
    if not (np.isfinite(resolution_m) and resolution_m > 0.0):
        raise ValueError(f"resolution_m must be a positive number, got {resolution_m}")
    return occ


def obstacle_distance_m(lethal: np.ndarray, resolution_m: float) -> np.ndarray:
    """``(rows, cols)`` float64 distance in metres from each cell centre to the nearest lethal
    cell centre (0 on lethal cells, ``inf`` everywhere when there is none)."""
    if not lethal.any():
        return np.full(lethal.shape, np.inf)
    # OpenCV's precise mask is the exact Euclidean transform (as scipy's
    # distance_transform_edt) at a tenth of the time on map-sized grids.
    cells = cv2.distanceTransform((~lethal).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    return cells.astype(np.float64) * resolution_m


def inflation_cost(distance_m: np.ndarray, params: CostmapParams) -> np.ndarray:
    """Nav2's inflation cost for distances to the nearest obstacle: ``(...)`` float64 metres ->
    ``(...)`` uint8 (254 at 0, 253 within the inscribed radius, 252 * exp(-k (d - r)) out to the
    inflation radius, 0 beyond). The one place the inflation formula lives."""
    d = np.asarray(distance_m, dtype=np.float64)
    cost = np.zeros(d.shape, dtype=np.uint8)
    near = d <= params.inflation_radius_m
    beyond = np.maximum(d[near] - params.robot_radius_m, 0.0)
    cost[near] = np.floor(MAX_NON_OBSTACLE * np.exp(-params.cost_scaling_factor * beyond))
    cost[d <= params.robot_radius_m] = INSCRIBED
    cost[d <= 0.0] = LETHAL
    return cost


def _nav2_from_distance(
    distance_m: np.ndarray, unknown: np.ndarray, params: CostmapParams
) -> np.ndarray:
    cost = inflation_cost(distance_m, params)
    cost[unknown & (cost < INSCRIBED)] = NO_INFORMATION
    return cost


def nav2_cost(occupancy: np.ndarray, resolution_m: float, params: CostmapParams) -> np.ndarray:
    """ROS occupancy ``(rows, cols)`` int (-1 unknown, 0..100) -> ``(rows, cols)`` uint8 Nav2
    costs (0 free .. 252 inflated, 253 inscribed, 254 lethal, 255 unknown).

    As in Nav2 with ``inflate_unknown: false``, an unknown cell keeps 255 unless it lies within
    the inscribed radius of an obstacle, where it becomes 253.
    """
    return build_layers(occupancy, resolution_m, params).nav2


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


def build_costmap(occupancy: np.ndarray, resolution_m: float, params: CostmapParams) -> np.ndarray:
    """occupancy int8 ``(rows, cols)`` ROS values (-1 unknown, 0..100) -> float64
    ``(rows, cols)`` traversal cost per cell: 1.0 on free space far from obstacles, rising with
    Nav2's exponential inflation decay toward the inscribed radius, ``np.inf`` for
    lethal/inscribed cells (and for unknown cells when not traversable)."""
    return build_layers(occupancy, resolution_m, params).cost


@dataclass(frozen=True)
class CostmapLayers:
    """The costmap views of one occupancy grid, each ``(rows, cols)``: ``distance_m`` float64
    distance to the nearest obstacle cell, ``nav2`` uint8 Nav2 costs, ``cost`` float64
    traversal costs (:func:`build_costmap`), ``unknown`` bool cells of unknown occupancy."""

    distance_m: np.ndarray
    nav2: np.ndarray
    cost: np.ndarray
    unknown: np.ndarray


def build_layers(
    occupancy: np.ndarray, resolution_m: float, params: CostmapParams
) -> CostmapLayers:
    """All costmap views of ``occupancy`` from a single distance transform."""
    occ = _check_occupancy(occupancy, resolution_m)
    unknown = occ < 0
    distance = obstacle_distance_m(occ >= params.occupied_threshold, resolution_m)
    nav2 = _nav2_from_distance(distance, unknown, params)
    return CostmapLayers(distance, nav2, costs_from_nav2(nav2, params), unknown)
