"""Path cost from the robot to every cell: one cost-distance transform per replan.

The cost of a frontier is the cost of the path the navigator would take, not a straight line:
the occupancy grid is turned into traversal costs by the navigator's own rules
(:func:`services.navigator.costmap.build_costmap`, 1.0 per cell on open floor, more near walls
and in unknown space, ``inf`` where the robot cannot be), and a shortest-path transform
accumulates them from the robot's cell over the 8-connected grid with the step rule of
``skimage.graph.MCP_Geometric`` (step length times the mean cost of the two cells). Cost times
the cell size gives metres on open floor ("metres-like" units elsewhere, where a cell costs more
than its length).

Two reductions keep a replan within its budget on a 400 x 400 map (``bench.py`` measures both the
time and the error against the exact transform):

* **Crop**: frontiers and obstacles are known cells, so the transform runs only inside the
  bounding box of the known cells and the robot, plus ``crop_margin_m``. Because every obstacle
  lies inside the crop, the costmap built on the crop equals the full costmap there. Paths that
  would leave the crop through unknown space further than the margin are not found.
* **Blocks**: the transform runs on a graph of square blocks ``downsample_cells`` cells a side
  (:mod:`services.scheduler.block_graph`), aligned with the grid's origin, each block split into
  its connected pieces of traversable cells, so the graph keeps the full grid's connectivity
  (no shortcut through a thin obstacle, no goal in a pocket the robot cannot enter) while costs
  are resolved to about one block. ``downsample_cells = 1`` gives ``MCP_Geometric``'s exact
  transform.

A :class:`PathCostCache` carries the block graph from one replan to the next, so that a replan
rebuilds only the blocks within the inflation reach of changed cells; its costs are bit for bit
those of a graph built afresh.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from skimage.graph import MCP_Geometric

from services.navigator.costmap import (
    DEFAULT_INSCRIBED_M,
    CostmapParams,
    build_costmap,
    build_layers,
    squeeze_cost,
)
from services.scheduler.block_graph import BlockGraph
from shared.grid import GridSpec
from shared.params import Params, param


@dataclass(frozen=True)
class PathCostParams(Params):
    """How the cost-distance transform from the robot is computed."""

    downsample_cells: int = param(
        4,
        "the transform runs on square blocks this many cells a side (1 = full resolution)",
        source="doorway-explorer: 10 ms replan budget", integer=True, ge=1,
    )
    crop_margin_m: float = param(
        0.5,
        "paths may leave the bounding box of known cells by this much",
        source="doorway-explorer", ge=0,
    )
    start_search_radius_m: float = param(
        0.5,
        "if the robot's cell is not traversable, start from the nearest traversable cell "
        "within this radius",
        source="doorway-explorer", ge=0,
    )


@dataclass(frozen=True)
class PathCosts:
    """Result of :func:`path_costs`."""

    cost_m: np.ndarray  # (rows, cols) float64 path cost from the robot, inf where unreachable
    start_rc: tuple[int, int] | None  # cell the transform started from; None: no traversable start
    window: tuple[int, int, int, int]  # (row0, row1, col0, col1) crop the transform ran on


def cost_distance(
    costmap: np.ndarray, start_rc: tuple[int, int], resolution_m: float, block: int
) -> np.ndarray:
    """Accumulated path cost from ``start_rc`` over an 8-connected grid.

    ``costmap``: ``(rows, cols)`` float64 per-cell traversal cost (>= 1, ``inf`` impassable);
    ``start_rc`` must be a traversable cell. Returns ``(rows, cols)`` float64 in metres-like
    units (cost * resolution), ``inf`` where unreachable. ``block == 1`` is
    ``skimage.graph.MCP_Geometric``'s exact transform (a step costs its length times the mean of
    the two cells' costs); ``block > 1`` is :func:`block_graph_distance`.
    """
    r, c = start_rc
    if not np.isfinite(costmap[r, c]):
        raise ValueError(f"start cell {start_rc} is not traversable")
    if block == 1:
        acc, _ = MCP_Geometric(costmap, fully_connected=True).find_costs([(r, c)])
        return np.where(np.isfinite(costmap), acc * resolution_m, np.inf)
    return block_graph_distance(costmap, start_rc, resolution_m, block)


def block_graph_distance(
    costmap: np.ndarray, start_rc: tuple[int, int], resolution_m: float, block: int
) -> np.ndarray:
    """:func:`cost_distance` on the graph of blocks ``block`` cells a side
    (:mod:`services.scheduler.block_graph`, blocks aligned with the costmap's origin), built
    from scratch; same units. Every cell of a node gets the node's path cost."""
    r, c = start_rc
    if not np.isfinite(costmap[r, c]):
        raise ValueError(f"start cell {start_rc} is not traversable")
    graph = BlockGraph(costmap.shape, block)
    graph.update(costmap, 0, 0)
    dist = graph.distances((0, graph.R, 0, graph.C), start_rc, resolution_m)
    return graph.cell_costs(
        dist, (0, graph.R, 0, graph.C), (0, costmap.shape[0], 0, costmap.shape[1])
    )


def known_window(
    occupancy: np.ndarray, robot_rc: tuple[int, int], margin_cells: int
) -> tuple[int, int, int, int]:
    """``(row0, row1, col0, col1)``: bounding box of the known cells and the robot's cell, grown
    by ``margin_cells`` and clipped to the grid (row1, col1 exclusive)."""
    rows, cols = occupancy.shape
    c, r, w, h = cv2.boundingRect((occupancy >= 0).view(np.uint8))
    r_lo, r_hi, c_lo, c_hi = robot_rc[0], robot_rc[0], robot_rc[1], robot_rc[1]
    if w > 0:
        r_lo, r_hi = min(r_lo, r), max(r_hi, r + h - 1)
        c_lo, c_hi = min(c_lo, c), max(c_hi, c + w - 1)
    return (
        max(r_lo - margin_cells, 0),
        min(r_hi + margin_cells + 1, rows),
        max(c_lo - margin_cells, 0),
        min(c_hi + margin_cells + 1, cols),
    )


def _to_blocks(lo: int, hi: int, size: int, block: int) -> tuple[int, int]:
    """``[lo, hi)`` grown to block boundaries (multiples of ``block`` from 0), clipped at
    ``size``."""
    return lo // block * block, min(-(-hi // block) * block, size)


def _block_range(cells: tuple[int, int, int, int], block: int) -> tuple[int, int, int, int]:
    """Cells ``(r0, r1, c0, c1)`` -> the blocks ``(i0, i1, j0, j1)`` that meet them."""
    r0, r1, c0, c1 = cells
    return r0 // block, -(-r1 // block), c0 // block, -(-c1 // block)


def _inflation_reach_cells(costmap_params: CostmapParams, resolution_m: float) -> int:
    """How far, in cells, a change of occupancy can change the costmap: the inflation radius
    and the cell it starts from."""
    return math.ceil(costmap_params.inflation_radius_m / resolution_m) + 1


class PathCostCache:
    """What :func:`path_costs` keeps from one call to the next on the same grid: the occupancy
    it last saw and the block graph of its costmap, so that a replan rebuilds only the blocks
    near changed cells (:class:`~services.scheduler.block_graph.BlockGraph`). The result is
    the same as without the cache."""

    def __init__(self) -> None:
        self.graph: BlockGraph | None = None
        self.occupancy: np.ndarray | None = None
        self.key: tuple | None = None
        self.calls = self.rebuilds = 0
        self.blocks_recomputed = 0  # by the last call


def _write_costmap(
    graph: BlockGraph,
    occupancy: np.ndarray,
    region: tuple[int, int, int, int],
    resolution_m: float,
    costmap_params: CostmapParams,
    inscribed_radius_m: float,
    origin: tuple[int, int] = (0, 0),
) -> int:
    """Build the costmap of the cells ``region`` (block-aligned) and write it into ``graph``,
    whose cell (0, 0) is the grid's cell ``origin``. The costmap of a cell depends on the
    occupancy within the inflation radius only, so the occupancy read is the region grown by
    that reach: the result equals the costmap of the whole grid there."""
    r0, r1, c0, c1 = region
    if r0 >= r1 or c0 >= c1:
        return 0
    reach = _inflation_reach_cells(costmap_params, resolution_m)
    rows, cols = occupancy.shape
    g0, g1 = max(r0 - reach, 0), min(r1 + reach, rows)
    h0, h1 = max(c0 - reach, 0), min(c1 + reach, cols)
    costmap = build_costmap(occupancy[g0:g1, h0:h1], resolution_m, costmap_params, inscribed_radius_m)
    return graph.update(
        costmap[r0 - g0 : r1 - g0, c0 - h0 : c1 - h0], r0 - origin[0], c0 - origin[1]
    )


def _block_graph_for(
    occupancy: np.ndarray,
    window: tuple[int, int, int, int],
    resolution_m: float,
    costmap_params: CostmapParams,
    inscribed_radius_m: float,
    block: int,
    cache: PathCostCache | None,
) -> tuple[BlockGraph, tuple[int, int]]:
    """A block graph whose blocks in ``window`` (block-aligned) hold the costmap of
    ``occupancy``, and the grid cell of the graph's cell (0, 0): without a cache, a graph of
    the window alone; with one, the cache's graph of the whole grid, built once and then
    updated where the occupancy changed. Both have the same blocks, nodes in the same order,
    so the same distances."""
    if cache is None:
        r0, r1, c0, c1 = window
        graph = BlockGraph((r1 - r0, c1 - c0), block)
        _write_costmap(
            graph, occupancy, window, resolution_m, costmap_params, inscribed_radius_m, (r0, c0)
        )
        return graph, (r0, c0)
    key = (occupancy.shape, float(resolution_m), costmap_params, float(inscribed_radius_m), block)
    if cache.graph is None or cache.key != key:
        graph = BlockGraph(occupancy.shape, block)
        n = _write_costmap(
            graph, occupancy, window, resolution_m, costmap_params, inscribed_radius_m
        )
        cache.graph, cache.key = graph, key
        cache.rebuilds += 1
    else:
        graph = cache.graph
        assert cache.occupancy is not None
        n = _update_graph(
            graph, occupancy, cache.occupancy, window, resolution_m, costmap_params,
            inscribed_radius_m,
        )
    cache.occupancy = occupancy.copy()
    cache.calls += 1
    cache.blocks_recomputed = n
    return graph, (0, 0)


def _update_graph(
    graph: BlockGraph,
    occupancy: np.ndarray,
    before: np.ndarray,
    window: tuple[int, int, int, int],
    resolution_m: float,
    costmap_params: CostmapParams,
    inscribed_radius_m: float,
) -> int:
    """Bring the window's blocks of ``graph`` (which holds the costmap of ``before`` where
    valid) to the costmap of ``occupancy``; returns the blocks recomputed.

    A cell's cost can change within the inflation reach of a changed cell: blocks there outside
    the window are forgotten, those inside are rebuilt, together with the window's blocks not
    yet written. Each group of touching blocks to rebuild is one costmap region, so two changes
    far apart cost two small costmaps, not one spanning both."""
    f, (rows, cols) = graph.block, occupancy.shape
    R, C = graph.R, graph.C
    reach = _inflation_reach_cells(costmap_params, resolution_m)
    x, y, w, h = cv2.boundingRect((occupancy != before).view(np.uint8))
    touched = np.zeros((R, C), dtype=np.uint8)
    if w > 0:
        r0, r1 = _to_blocks(y, y + h, rows, f)
        c0, c1 = _to_blocks(x, x + w, cols, f)
        diff = np.zeros((-(-(r1 - r0) // f) * f, -(-(c1 - c0) // f) * f), dtype=np.uint8)
        diff[: r1 - r0, : c1 - c0] = occupancy[r0:r1, c0:c1] != before[r0:r1, c0:c1]
        bh, bw = diff.shape[0] // f, diff.shape[1] // f
        touched[r0 // f : r0 // f + bh, c0 // f : c0 // f + bw] = diff.reshape(bh, f, bw, f).max(
            axis=(1, 3)
        )
        grow = -(-reach // f)
        touched = cv2.dilate(touched, np.ones((2 * grow + 1, 2 * grow + 1), np.uint8))
    i0, i1, j0, j1 = _block_range(window, f)
    inside = np.zeros((R, C), dtype=bool)
    inside[i0:i1, j0:j1] = True
    graph.valid &= ~(touched.view(bool) & ~inside)
    todo = ((touched.view(bool) | ~graph.valid) & inside).view(np.uint8)
    if not todo.any():
        return 0
    _, _, stats, _ = cv2.connectedComponentsWithStats(todo, connectivity=8)
    boxes = stats[1:, :4]  # (left, top, width, height) in blocks
    union = np.r_[boxes[:, :2].min(axis=0), (boxes[:, :2] + boxes[:, 2:]).max(axis=0)]
    # Groups far apart are written one by one; when their boxes fill most of their union,
    # one region does (each write has a fixed cost).
    if 2 * int((boxes[:, 2] * boxes[:, 3]).sum()) >= int(np.prod(union[2:] - union[:2])):
        boxes = np.array([[union[0], union[1], union[2] - union[0], union[3] - union[1]]])
    done = 0
    for left, top, width, height in boxes.tolist():
        region = (top * f, min((top + height) * f, rows), left * f, min((left + width) * f, cols))
        done += _write_costmap(
            graph, occupancy, region, resolution_m, costmap_params, inscribed_radius_m
        )
    return done


def nearest_traversable(
    costmap: np.ndarray, rc: tuple[int, int], radius_cells: int
) -> tuple[int, int] | None:
    """The finite-cost cell nearest ``rc`` within ``radius_cells`` (Euclidean, ties in raster
    order), ``rc`` itself when it is traversable, ``None`` when there is none."""
    r, c = rc
    rows, cols = costmap.shape
    if 0 <= r < rows and 0 <= c < cols and np.isfinite(costmap[r, c]):
        return (r, c)
    r0, r1 = max(r - radius_cells, 0), min(r + radius_cells + 1, rows)
    c0, c1 = max(c - radius_cells, 0), min(c + radius_cells + 1, cols)
    if r0 >= r1 or c0 >= c1:
        return None
    rr, cc = np.mgrid[r0:r1, c0:c1]
    d2 = (rr - r) ** 2 + (cc - c) ** 2
    d2 = np.where(
        np.isfinite(costmap[r0:r1, c0:c1]) & (d2 <= radius_cells**2), d2, np.iinfo(np.int64).max
    )
    k = int(np.argmin(d2))
    if d2.flat[k] == np.iinfo(np.int64).max:
        return None
    return (int(rr.flat[k]), int(cc.flat[k]))


def path_costs(
    occupancy: np.ndarray,
    spec: GridSpec,
    robot_xy_m: np.ndarray,
    costmap_params: CostmapParams,
    params: PathCostParams,
    cache: PathCostCache | None = None,
    inscribed_radius_m: float = DEFAULT_INSCRIBED_M,
    squeeze: tuple[float, float] | None = None,
) -> PathCosts:
    """Path cost from the robot to every cell of an occupancy grid.

    ``occupancy``: ``(rows, cols)`` int8 ROS values; ``robot_xy_m``: ``(2,)`` world position in
    metres. Returns :class:`PathCosts` whose ``cost_m`` is ``(rows, cols)`` float64 metres-like
    path cost (``inf`` unreachable or outside the crop). A robot off the grid, or with no
    traversable cell within ``start_search_radius_m``, gets all-``inf`` costs and ``start_rc``
    ``None``. ``cache`` (one per grid, e.g. per scheduler) carries the block graph from one
    call to the next; the result does not depend on it. ``inscribed_radius_m``: the robot's
    footprint plus clearance (:class:`shared.robot.RobotParams`), as the navigator plans.
    ``squeeze`` ``(footprint_radius_m, radius_m)``: price paths on the squeezed costmap
    (:func:`services.navigator.costmap.squeeze_cost`, the footprint alone within ``radius_m``
    of the robot), as the navigator plans when no path keeps the clearance; it is built afresh
    on the crop, without the cache.
    """
    if occupancy.shape != tuple(spec.shape):
        raise ValueError(
            f"occupancy shape {occupancy.shape} differs from the grid spec {tuple(spec.shape)}"
        )
    xy = np.asarray(robot_xy_m, dtype=np.float64)
    if xy.shape != (2,) or not np.all(np.isfinite(xy)):
        raise ValueError(f"robot_xy_m must be 2 finite numbers, got {robot_xy_m!r}")
    res = spec.resolution_m
    out = np.full(occupancy.shape, np.inf)
    robot_rc = tuple(int(v) for v in spec.world_to_cell(xy))
    if not bool(spec.inside(np.array(robot_rc))):
        return PathCosts(out, None, (0, 0, 0, 0))
    block = int(params.downsample_cells)
    margin = math.ceil(params.crop_margin_m / res)
    r0, r1, c0, c1 = known_window(occupancy, robot_rc, margin)
    radius = math.ceil(params.start_search_radius_m / res)
    if squeeze is not None:
        layers = build_layers(occupancy[r0:r1, c0:c1], res, costmap_params, inscribed_radius_m)
        local_rc = (robot_rc[0] - r0, robot_rc[1] - c0)
        costmap = squeeze_cost(layers, res, costmap_params, squeeze[0], local_rc, squeeze[1])
        start = nearest_traversable(costmap, local_rc, radius)
        if start is None:
            return PathCosts(out, None, (r0, r1, c0, c1))
        out[r0:r1, c0:c1] = cost_distance(costmap, start, res, block)
        return PathCosts(out, (start[0] + r0, start[1] + c0), (r0, r1, c0, c1))
    if block == 1:
        costmap = build_costmap(occupancy[r0:r1, c0:c1], res, costmap_params, inscribed_radius_m)
        start = nearest_traversable(costmap, (robot_rc[0] - r0, robot_rc[1] - c0), radius)
        if start is None:
            return PathCosts(out, None, (r0, r1, c0, c1))
        out[r0:r1, c0:c1] = cost_distance(costmap, start, res, 1)
        return PathCosts(out, (start[0] + r0, start[1] + c0), (r0, r1, c0, c1))
    # Blocks aligned with the grid's origin stay the same blocks as the window grows, which
    # is what lets the cache keep them.
    r0, r1 = _to_blocks(r0, r1, occupancy.shape[0], block)
    c0, c1 = _to_blocks(c0, c1, occupancy.shape[1], block)
    window = (r0, r1, c0, c1)
    graph, (g_r, g_c) = _block_graph_for(
        occupancy, window, res, costmap_params, inscribed_radius_m, block, cache
    )
    local = (r0 - g_r, r1 - g_r, c0 - g_c, c1 - g_c)  # the window in graph cells
    start = nearest_traversable(
        graph.cost[local[0] : local[1], local[2] : local[3]],
        (robot_rc[0] - r0, robot_rc[1] - c0),
        radius,
    )
    if start is None:
        return PathCosts(out, None, window)
    blocks = _block_range(local, block)
    dist = graph.distances(blocks, (start[0] + local[0], start[1] + local[2]), res)
    out[r0:r1, c0:c1] = graph.cell_costs(dist, blocks, local)
    return PathCosts(out, (start[0] + r0, start[1] + c0), window)
