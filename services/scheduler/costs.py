"""Path cost from the robot to every cell: one cost-distance transform per replan.

The cost of a frontier is the cost of the path the navigator would take, not a straight line:
the occupancy grid is turned into traversal costs by the navigator's own rules
(:func:`services.navigator.costmap.build_costmap`, 1.0 per cell on open floor, more near walls
and in unknown space, ``inf`` where the robot cannot be), and a shortest-path transform
accumulates them from the robot's cell over the 8-connected grid with the step rule of
``skimage.graph.MCP_Geometric`` (step length times the mean cost of the two cells). Cost times
the cell size gives metres on open floor ("metres-like" units elsewhere, where a cell costs more
than its length).

Two reductions keep a replan near its budget on a 400 x 400 map (``bench.py`` measures both the
time and the error against the exact transform):

* **Crop**: frontiers and obstacles are known cells, so the transform runs only inside the
  bounding box of the known cells and the robot, plus ``crop_margin_m``. Because every obstacle
  lies inside the crop, the costmap built on the crop equals the full costmap there. Paths that
  would leave the crop through unknown space further than the margin are not found.
* **Blocks**: the transform runs on a graph of square blocks ``downsample_cells`` cells a side
  (:func:`block_graph_distance`), each block split into its connected pieces of traversable
  cells, so the graph keeps the full grid's connectivity (no shortcut through a thin obstacle,
  no goal in a pocket the robot cannot enter) while costs are resolved to about one block.
  ``downsample_cells = 1`` gives ``MCP_Geometric``'s exact transform.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from scipy import sparse
from scipy.sparse import csgraph
from skimage.graph import MCP_Geometric

from services.navigator.costmap import CostmapParams, build_costmap
from shared.grid import GridSpec
from shared.params import param


@dataclass(frozen=True)
class PathCostParams:
    """How the cost-distance transform from the robot is computed."""

    downsample_cells: int = param(
        4,
        "the transform runs on square blocks this many cells a side (1 = full resolution)",
        source="doorway-explorer: 10 ms replan budget",
    )
    crop_margin_m: float = param(
        0.5,
        "paths may leave the bounding box of known cells by this much",
        source="doorway-explorer",
    )
    start_search_radius_m: float = param(
        0.5,
        "if the robot's cell is not traversable, start from the nearest traversable cell "
        "within this radius",
        source="doorway-explorer",
    )

    def __post_init__(self) -> None:
        if int(self.downsample_cells) != self.downsample_cells or self.downsample_cells < 1:
            raise ValueError(
                f"downsample_cells must be an integer >= 1, got {self.downsample_cells}"
            )
        if not self.crop_margin_m >= 0.0:
            raise ValueError(f"crop_margin_m must be >= 0, got {self.crop_margin_m}")
        if not self.start_search_radius_m >= 0.0:
            raise ValueError(
                f"start_search_radius_m must be >= 0, got {self.start_search_radius_m}"
            )


@dataclass(frozen=True)
class PathCosts:
    """Result of :func:`path_costs`."""

    cost_m: np.ndarray  # (rows, cols) float64 path cost from the robot, inf where unreachable
    start_rc: tuple[int, int] | None  # cell the transform started from; None: no traversable start
    window: tuple[int, int, int, int]  # (row0, row1, col0, col1) crop the transform ran on


def _boundary_offsets(f: int) -> list[tuple[int, int, float, np.ndarray, np.ndarray]]:
    """For the four forward block directions (E, S, SE, SW): ``(di, dj, length, cells_a,
    cells_b)`` with the block step, its length in blocks and the in-block ``(L, 2)`` (row, col)
    offsets of the 8-adjacent cell pairs that cross that boundary, side a and side b."""
    near = np.array([(a, b) for a in range(f) for b in (a - 1, a, a + 1) if 0 <= b < f])
    last, zero = np.full(near.shape[0], f - 1), np.zeros(near.shape[0], dtype=np.int64)
    diag = math.sqrt(2.0)
    return [
        (0, 1, 1.0, np.stack([near[:, 0], last], -1), np.stack([near[:, 1], zero], -1)),
        (1, 0, 1.0, np.stack([last, near[:, 0]], -1), np.stack([zero, near[:, 1]], -1)),
        (1, 1, diag, np.array([[f - 1, f - 1]]), np.array([[0, 0]])),
        (1, -1, diag, np.array([[f - 1, 0]]), np.array([[0, f - 1]])),
    ]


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


def block_means(image: np.ndarray, R: int, C: int) -> np.ndarray:
    """Mean of each block of an ``(R * f, C * f)`` array -> ``(R, C)`` float64."""
    return cv2.resize(image, (C, R), interpolation=cv2.INTER_AREA).astype(np.float64).reshape(R, C)


def _label_blocks(blocks: np.ndarray) -> tuple[np.ndarray, int]:
    """8-connected components within each of ``(M, f, f)`` bool blocks, never across blocks:
    ``(M, f, f)`` int32 labels 1..n (0 off), and n."""
    M, f, _ = blocks.shape
    if M == 0:
        return np.zeros(blocks.shape, dtype=np.int32), 0
    # Side by side with an empty column between neighbours, one OpenCV labelling does them all.
    strip = np.zeros((f, M, f + 1), dtype=np.uint8)
    strip[:, :, :f] = blocks.transpose(1, 0, 2)
    n1, labels = cv2.connectedComponents(strip.reshape(f, M * (f + 1)), connectivity=8)
    labels = labels.reshape(f, M, f + 1)[:, :, :f].transpose(1, 0, 2)
    return np.ascontiguousarray(labels, dtype=np.int32), n1 - 1


def block_graph_distance(
    costmap: np.ndarray, start_rc: tuple[int, int], resolution_m: float, block: int
) -> np.ndarray:
    """:func:`cost_distance` on a graph of blocks ``block`` cells a side (same units).

    Each block is split into its 8-connected components of traversable cells (pieces); two
    nodes are joined when some of their cells are 8-adjacent. A node costs the midpoint of the
    mean and the minimum of its block's traversable cell costs; a step costs the distance between
    the block centres (one block, sqrt 2 diagonally) times the mean of the two nodes' costs, the
    rule of ``MCP_Geometric``, which this equals for ``block == 1``. Every cell of a node gets
    the node's path cost (Dijkstra, ``scipy.sparse.csgraph``). Because nodes only join where
    cells touch, the graph has exactly the connectivity of the full grid: no path slips through
    an obstacle thinner than a block, and no cell the robot cannot reach gets a finite cost.
    """
    r, c = start_rc
    if not np.isfinite(costmap[r, c]):
        raise ValueError(f"start cell {start_rc} is not traversable")
    f = block
    rows, cols = costmap.shape
    R, C = -(-rows // f), -(-cols // f)
    if (rows, cols) == (R * f, C * f):
        padded = costmap
    else:
        padded = np.full((R * f, C * f), np.inf)
        padded[:rows, :cols] = costmap
    fin = np.isfinite(padded)
    fin4 = fin.reshape(R, f, C, f)
    # Block statistics in single precision through OpenCV (area resampling for sums, erosion
    # for minima): several times faster than numpy's strided reductions or double precision,
    # at relative errors below 1e-6 on costs of order one.
    cost32 = padded.astype(np.float32)
    n_fin = np.rint(block_means(fin.view(np.uint8).astype(np.float32), R, C) * (f * f))
    n_fin = n_fin.astype(np.int64)
    sums = block_means(np.where(fin, cost32, np.float32(0.0)), R, C) * (f * f)
    block_mean = sums / np.maximum(n_fin, 1)
    block_min = cv2.erode(cost32, np.ones((f, f), np.uint8), anchor=(0, 0))[::f, ::f]
    # A node's cost is the midpoint of its cells' mean and minimum: a path crossing a block
    # keeps to its cheaper cells but not always the cheapest. On the benchmark house the mean
    # alone overestimated path costs by a median 10 %, the minimum underestimated them by 9 %,
    # the midpoint by 1 %. All pieces of a block share its value.
    block_cost = 0.5 * (block_mean + block_min)
    full = n_fin == f * f
    mixed = (n_fin > 0) & ~full
    nonempty = n_fin > 0

    # Node ids: one per full block (raster order), then the pieces of the mixed blocks.
    n_full = int(full.sum())
    full_ids = np.zeros((R, C), dtype=np.int32)
    full_ids[full] = np.arange(1, n_full + 1, dtype=np.int32)
    nodes4 = np.broadcast_to(full_ids[:, None, :, None], (R, f, C, f)).copy()
    mi, mj = np.nonzero(mixed)
    sub_lab, n_mixed = _label_blocks(fin4[mi, :, mj, :])  # (M, f, f)
    nodes4[mi, :, mj, :] = np.where(sub_lab > 0, sub_lab + n_full, 0)
    n = n_full + n_mixed
    owner = np.zeros(n_mixed + 1, dtype=np.int64)  # mixed block of each piece
    owner[sub_lab.reshape(mi.shape[0], f * f)] = np.arange(mi.shape[0])[:, None]
    node_cost = np.concatenate([[0.0], block_cost[full], block_cost[mi[owner[1:]], mj[owner[1:]]]])

    # Edges: full-full block pairs directly, pairs with a mixed block through their cells.
    flat_nodes = nodes4.reshape(-1)  # row-major over the (R * f, C * f) grid
    width = C * f
    src, dst, step = [], [], []
    for di, dj, length, cells_a, cells_b in _boundary_offsets(f):
        a_sl = (slice(0, R - di), slice(max(-dj, 0), C - max(dj, 0)))
        b_sl = (slice(di, R), slice(max(dj, 0), C - max(-dj, 0)))
        both_full = full[a_sl] & full[b_sl]
        pa, pb = [full_ids[a_sl][both_full]], [full_ids[b_sl][both_full]]
        ai, aj = np.nonzero(nonempty[a_sl] & nonempty[b_sl] & ~both_full)
        if ai.size:
            base_a = (ai + a_sl[0].start) * f * width + (aj + a_sl[1].start) * f
            base_b = base_a + di * f * width + dj * f
            na = flat_nodes[base_a[:, None] + (cells_a[:, 0] * width + cells_a[:, 1])[None, :]]
            nb = flat_nodes[base_b[:, None] + (cells_b[:, 0] * width + cells_b[:, 1])[None, :]]
            # A piece lies in one block, so a node pair repeats only within its block pair's
            # row: sorting each row and keeping the changes removes the duplicates.
            key = np.where((na > 0) & (nb > 0), na.astype(np.int64) * (n + 1) + nb, -1)
            key.sort(axis=1)
            keep = key >= 0
            keep[:, 1:] &= key[:, 1:] != key[:, :-1]
            pa.append(key[keep] // (n + 1))
            pb.append(key[keep] % (n + 1))
        src += pa
        dst += pb
        step.append(np.full(sum(x.shape[0] for x in pa), length * f))
    src_a, dst_a = np.concatenate(src), np.concatenate(dst)
    weight = np.concatenate(step) * (0.5 * resolution_m) * (node_cost[src_a] + node_cost[dst_a])
    graph = sparse.csr_matrix((weight, (src_a, dst_a)), shape=(n + 1, n + 1))
    start = int(flat_nodes[r * width + c])
    dist = csgraph.dijkstra(graph, directed=False, indices=start)
    dist[0] = np.inf
    return dist[nodes4.reshape(R * f, C * f)][:rows, :cols]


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


def _grow_to_multiple(lo: int, hi: int, size: int, block: int) -> tuple[int, int]:
    """Grow ``[lo, hi)`` within ``[0, size)`` toward a length that is a multiple of ``block``."""
    need = -(hi - lo) % block
    grow_hi = min(need, size - hi)
    return max(lo - (need - grow_hi), 0), hi + grow_hi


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
) -> PathCosts:
    """Path cost from the robot to every cell of an occupancy grid.

    ``occupancy``: ``(rows, cols)`` int8 ROS values; ``robot_xy_m``: ``(2,)`` world position in
    metres. Returns :class:`PathCosts` whose ``cost_m`` is ``(rows, cols)`` float64 metres-like
    path cost (``inf`` unreachable or outside the crop). A robot off the grid, or with no
    traversable cell within ``start_search_radius_m``, gets all-``inf`` costs and ``start_rc``
    ``None``.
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
    # Whole blocks spare the transform a padded copy; the grid's edge may still cut one.
    r0, r1 = _grow_to_multiple(r0, r1, occupancy.shape[0], block)
    c0, c1 = _grow_to_multiple(c0, c1, occupancy.shape[1], block)
    costmap = build_costmap(occupancy[r0:r1, c0:c1], res, costmap_params)
    radius = math.ceil(params.start_search_radius_m / res)
    start = nearest_traversable(costmap, (robot_rc[0] - r0, robot_rc[1] - c0), radius)
    if start is None:
        return PathCosts(out, None, (r0, r1, c0, c1))
    out[r0:r1, c0:c1] = cost_distance(costmap, start, res, block)
    return PathCosts(out, (start[0] + r0, start[1] + c0), (r0, r1, c0, c1))
