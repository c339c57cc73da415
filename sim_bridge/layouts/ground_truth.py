"""Ground truth of a layout: the occupancy a robot meets, its reachable free area, the doorways.

Obstacle rule: a wall, a cylinder, a door leaf or jamb, and every furniture or distractor box
whose bottom face ``z_m`` lies below ``robot_height_m`` blocks the robot over its whole footprint;
boxes entirely above that height (pictures, windows, lintels, table tops on a column) do not.

A cell is occupied when its centre lies inside an obstacle footprint. Footprints thinner than one
cell are widened to one cell so that thin leaves and panels leave a trace. A free cell is
*traversable* when its clearance, the Euclidean distance from its centre to the nearest occupied
cell centre less half a cell (about the distance to that cell's edge), is at least the robot
radius; the *reachable free area* is the traversable component that holds the first start pose, less
the cells outside the building (free cells connected to the grid border once every doorway is
shut), unless the start pose itself is outside.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, replace

import numpy as np
from scipy import ndimage

from shared.grid import GridSpec, distance_cells
from shared.params import param
from shared.robot import RobotParams
from sim_bridge.layouts.model import Box, Doorway, Layout

logger = logging.getLogger(__name__)

# How far past its own footprint a thin object's cell test reaches, so that round-off on a
# footprint edge that falls exactly on a cell centre does not flip the cell.
_EDGE_EPS_M = 1e-9


@dataclass(frozen=True)
class GroundTruthParams:
    """How the ground-truth grid is built."""

    resolution_m: float = param(0.05, "cell size of the ground-truth grid", source="docs/architecture.md Conventions")
    robot_radius_m: float = param(
        RobotParams().footprint_radius_m,
        "radius the robot's centre keeps from obstacles; the sim passes its robot's footprint "
        "plus clearance", source="shared.robot (config section robot)"
    )
    robot_height_m: float = param(
        0.2, "objects whose bottom face is below this height block the robot",
        source="docs/architecture.md Robot (camera height)",
    )
    margin_m: float = param(0.5, "free border added around the layout bounds", source="doorway-explorer")
    exclude_outside: bool = param(
        True, "free cells connected to the grid border with all doorways shut are not reachable",
        source="doorway-explorer",
    )
    doorway_probe_m: float = param(
        0.5, "distance beyond each wall face at which a doorway's two sides are probed",
        source="doorway-explorer",
    )
    doorway_probe_radius_m: float = param(
        0.3, "a doorway side counts as reachable when a reachable cell lies this close to its probe",
        source="doorway-explorer",
    )


@dataclass(frozen=True)
class GroundTruth:
    """Everything the metrics need about one layout.

    ``occupied`` and ``reachable`` are ``(rows, cols)`` bool on ``spec``; ``doorways`` is
    ``(N, 2)`` float64 doorway centres in metres.
    """

    spec: GridSpec
    occupied: np.ndarray
    reachable: np.ndarray
    doorways: np.ndarray

    @property
    def reachable_area_m2(self) -> float:
        return float(self.reachable.sum()) * self.spec.resolution_m**2


def _box_row(b: Box) -> tuple[float, float, float, float, float]:
    return (b.cx, b.cy, 0.5 * b.sx_m, 0.5 * b.sy_m, b.yaw_rad)


def footprints(
    layout: Layout, robot_height_m: float, doorways_closed: bool = False
) -> tuple[np.ndarray, np.ndarray]:
    """Obstacle footprints of a layout under the module's obstacle rule.

    Returns ``boxes`` ``(N, 5)`` float64 ``[cx_m, cy_m, half_x_m, half_y_m, yaw_rad]`` and
    ``circles`` ``(M, 3)`` float64 ``[cx_m, cy_m, radius_m]``. With ``doorways_closed`` every
    doorway gap is filled as if by a wall (used to split the free space into rooms).
    """
    rows: list[tuple[float, float, float, float, float]] = []
    for w in layout.walls:
        dx, dy = w.x1 - w.x0, w.y1 - w.y0
        rows.append(
            (0.5 * (w.x0 + w.x1), 0.5 * (w.y0 + w.y1), 0.5 * float(np.hypot(dx, dy)),
             0.5 * w.thickness_m, float(np.arctan2(dy, dx)))
        )
    for d in layout.doorways:
        parts: list[Box] = list(d.frame_boxes())
        leaf = d.leaf_box()
        if leaf is not None:
            parts.append(leaf)
        rows += [_box_row(b) for b in parts if b.z_m < robot_height_m]
        if doorways_closed:
            rows.append((d.cx, d.cy, 0.5 * d.width_m, 0.5 * d.wall_thickness_m, d.direction_rad))
    rows += [_box_row(b) for b in layout.furniture + layout.distractors if b.z_m < robot_height_m]
    boxes = np.array(rows, dtype=np.float64).reshape(-1, 5)
    circles = np.array(
        [(c.cx, c.cy, c.radius_m) for c in layout.cylinders], dtype=np.float64
    ).reshape(-1, 3)
    return boxes, circles


def footprint_window(
    spec: GridSpec, shape: tuple[float, ...], grow_m: float = 0.0
) -> tuple[tuple[slice, slice], np.ndarray] | None:
    """Cells near one footprint, on the window of the grid its bounding box covers.

    ``shape`` is a box row ``(cx, cy, half_x, half_y, yaw)`` or a circle row ``(cx, cy, r)``
    (metres, radians). Returns ``((row_slice, col_slice), mask)`` where ``mask`` marks the cells
    whose centre lies inside the footprint grown by ``grow_m`` (sides thinner than one cell are
    first widened to one cell), or None when the window misses the grid.
    """
    res = spec.resolution_m
    ox, oy = spec.origin_xy_m
    half_min = 0.5 * res
    if len(shape) == 5:
        cx, cy, hx, hy, yaw = shape
        hx, hy = max(hx, half_min) + _EDGE_EPS_M, max(hy, half_min) + _EDGE_EPS_M
        c, s = math.cos(yaw), math.sin(yaw)
        ex = abs(hx * c) + abs(hy * s) + grow_m
        ey = abs(hx * s) + abs(hy * c) + grow_m
    else:
        cx, cy, r = shape
        r = max(r, half_min) + _EDGE_EPS_M
        ex = ey = r + grow_m
    c0 = max(0, math.ceil((cx - ex - ox) / res - 0.5))
    c1 = min(spec.cols, math.floor((cx + ex - ox) / res - 0.5) + 1)
    r0 = max(0, math.ceil((cy - ey - oy) / res - 0.5))
    r1 = min(spec.rows, math.floor((cy + ey - oy) / res - 0.5) + 1)
    if c1 <= c0 or r1 <= r0:
        return None
    if len(shape) == 5 and grow_m == 0 and min(abs(c), abs(s)) < 1e-12:
        # Axis-aligned box: the window is the footprint.
        return (slice(r0, r1), slice(c0, c1)), np.ones((r1 - r0, c1 - c0), dtype=bool)
    dx = (ox + (np.arange(c0, c1) + 0.5) * res - cx)[None, :]
    dy = (oy + (np.arange(r0, r1) + 0.5) * res - cy)[:, None]
    if len(shape) == 5:
        u = np.abs(dx * c + dy * s) - hx
        v = np.abs(dy * c - dx * s) - hy
        if grow_m > 0:
            mask = np.hypot(np.maximum(u, 0.0), np.maximum(v, 0.0)) <= grow_m
        else:
            mask = (u <= 0) & (v <= 0)
    else:
        mask = dx**2 + dy**2 <= (r + grow_m) ** 2
    return (slice(r0, r1), slice(c0, c1)), mask


def rasterize_footprints(boxes: np.ndarray, circles: np.ndarray, spec: GridSpec) -> np.ndarray:
    """``(rows, cols)`` bool: cells whose centre lies in any footprint (see :func:`footprints`).

    Each footprint is tested only on the window of cells its bounding box covers.
    """
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 5)
    circles = np.asarray(circles, dtype=np.float64).reshape(-1, 3)
    if not (np.isfinite(boxes).all() and np.isfinite(circles).all()):
        raise ValueError("footprints contain non-finite numbers")
    occ = np.zeros(spec.shape, dtype=bool)
    x0, y0, x1, y1 = spec.bounds_m
    # Cull with a bounding circle first: only footprints near the grid reach the cell test.
    reach = np.concatenate([np.hypot(boxes[:, 2], boxes[:, 3]), circles[:, 2]]) + spec.resolution_m
    cx = np.concatenate([boxes[:, 0], circles[:, 0]])
    cy = np.concatenate([boxes[:, 1], circles[:, 1]])
    near = (cx + reach >= x0) & (cx - reach <= x1) & (cy + reach >= y0) & (cy - reach <= y1)
    rows = boxes.tolist() + circles.tolist()
    for i in np.flatnonzero(near).tolist():
        hit = footprint_window(spec, tuple(rows[i]))
        if hit is not None:
            occ[hit[0]] |= hit[1]
    return occ


def rasterize(
    layout: Layout,
    spec: GridSpec,
    params: GroundTruthParams | None = None,
    doorways_closed: bool = False,
) -> np.ndarray:
    """``(rows, cols)`` bool occupied cells of ``layout`` on ``spec`` (module obstacle rule)."""
    params = params or GroundTruthParams()
    boxes, circles = footprints(layout, params.robot_height_m, doorways_closed)
    return rasterize_footprints(boxes, circles, spec)


def clearance_m(occupied: np.ndarray, resolution_m: float) -> np.ndarray:
    """``(rows, cols)`` float64 metres from each cell centre to the nearest occupied cell's edge.

    Zero on occupied cells; ``inf`` everywhere when nothing is occupied.
    """
    occupied = np.asarray(occupied, dtype=bool)
    if not occupied.any():
        return np.full(occupied.shape, np.inf)
    d = distance_cells(~occupied) * resolution_m
    return np.where(occupied, 0.0, d - 0.5 * resolution_m)


def traversable(occupied: np.ndarray, resolution_m: float, robot_radius_m: float) -> np.ndarray:
    """``(rows, cols)`` bool: cells where the robot's centre may be (clearance >= radius)."""
    return clearance_m(occupied, resolution_m) >= robot_radius_m


def component_of(mask: np.ndarray, seeds_rc: np.ndarray, search_cells: int = 0) -> np.ndarray:
    """The 8-connected components of ``mask`` that hold any of ``seeds_rc`` (``(K, 2)`` int).

    A seed on a cell outside ``mask`` takes the nearest mask cell within ``search_cells``
    (Chebyshev); seeds with none are ignored. Returns ``(rows, cols)`` bool.
    """
    labels, _ = ndimage.label(mask, structure=np.ones((3, 3), dtype=bool))
    keep = _labels_near(labels, np.asarray(seeds_rc, dtype=np.int64).reshape(-1, 2), search_cells)
    keep = keep[keep > 0]
    return np.isin(labels, keep) if keep.size else np.zeros(mask.shape, dtype=bool)


def _labels_near(labels: np.ndarray, seeds_rc: np.ndarray, search_cells: int) -> np.ndarray:
    """Label under each seed, or the label of the nearest labelled cell within the window (0: none)."""
    rows, cols = labels.shape
    out = np.zeros(len(seeds_rc), dtype=labels.dtype)
    k = np.arange(-search_cells, search_cells + 1)
    dr, dc = np.meshgrid(k, k, indexing="ij")
    order = np.argsort((dr**2 + dc**2).ravel(), kind="stable")
    dr, dc = dr.ravel()[order], dc.ravel()[order]
    for i, (r, c) in enumerate(seeds_rc):
        rr, cc = r + dr, c + dc
        ok = (rr >= 0) & (rr < rows) & (cc >= 0) & (cc < cols)
        lab = labels[rr[ok], cc[ok]]
        hit = np.flatnonzero(lab > 0)
        out[i] = lab[hit[0]] if hit.size else 0
    return out


def grid_spec(layout: Layout, params: GroundTruthParams | None = None) -> GridSpec:
    """The ground-truth grid covering ``layout`` with the margin of ``params``."""
    params = params or GroundTruthParams()
    return GridSpec.covering(layout.bounds_m(), params.resolution_m, params.margin_m)


def reachable_free(
    layout: Layout,
    params: GroundTruthParams | None = None,
    *,
    resolution_m: float | None = None,
    robot_radius_m: float | None = None,
    margin_m: float | None = None,
) -> tuple[np.ndarray, GridSpec]:
    """Reachable free area of ``layout``: ``(mask (rows, cols) bool, spec)``.

    Traversable cells 8-connected to the first start pose (a start pose on a non-traversable
    cell takes the nearest traversable cell within one robot radius), outside cells excluded
    (:func:`outside`, with ``exclude_outside``). Keyword overrides replace the corresponding
    field of ``params``.
    """
    params = params or GroundTruthParams()
    over = {"resolution_m": resolution_m, "robot_radius_m": robot_radius_m, "margin_m": margin_m}
    params = replace(params, **{k: v for k, v in over.items() if v is not None})
    truth = compute(layout, params)
    return truth.reachable, truth.spec


def outside(layout: Layout, occupied: np.ndarray, spec: GridSpec) -> np.ndarray:
    """``(rows, cols)`` bool: free cells connected to the grid border with every doorway shut.

    Those lie outside the building (a yard beyond a front door, the margin around the walls).
    """
    shut = occupied.copy()
    for d in layout.doorways:
        hit = footprint_window(spec, (d.cx, d.cy, 0.5 * d.width_m, 0.5 * d.wall_thickness_m, d.direction_rad))
        if hit is not None:
            shut[hit[0]] |= hit[1]
    labels, _ = ndimage.label(~shut, structure=np.ones((3, 3), dtype=bool))
    border = np.unique(np.concatenate([labels[0], labels[-1], labels[:, 0], labels[:, -1]]))
    border = border[border > 0]
    return np.isin(labels, border)


def reachable_from_occupancy(
    layout: Layout, occ: np.ndarray, spec: GridSpec, params: GroundTruthParams | None = None
) -> np.ndarray:
    """The reachable mask (see :func:`reachable_free`) from an occupancy already rasterized on
    ``spec``."""
    params = params or GroundTruthParams()
    if not layout.start_poses:
        raise ValueError(f"layout {layout.name!r} has no start pose to grow the reachable area from")
    start = layout.start_poses[0]
    trav = traversable(occ, spec.resolution_m, params.robot_radius_m)
    seed = spec.world_to_cell(np.array(start[:2]))[None, :]
    search = int(np.ceil(params.robot_radius_m / spec.resolution_m))
    mask = np.zeros(spec.shape, dtype=bool)
    if params.exclude_outside:
        mask = component_of(trav & ~outside(layout, occ, spec), seed, search)
        if not mask.any():
            logger.warning("layout %r: first start pose is outside the building; outside kept", layout.name)
    if not mask.any():
        mask = component_of(trav, seed, search)
    if not mask.any():
        raise ValueError(
            f"start pose {start[:2]} is not within {params.robot_radius_m} m of traversable space"
        )
    return mask


def doorway_centres(layout: Layout) -> np.ndarray:
    """``(N, 2)`` float64 doorway centres ``[x_m, y_m]`` in the order of ``layout.doorways``."""
    return np.array([(d.cx, d.cy) for d in layout.doorways], dtype=np.float64).reshape(-1, 2)


def doorway_side_points(doorways: list[Doorway], distance_m: float) -> np.ndarray:
    """``(N, 2, 2)`` points ``distance_m`` beyond each wall face on both sides of each doorway.

    Index 1 is the side of the passage normal (``direction_rad + pi/2``), index 0 the other.
    """
    out = np.zeros((len(doorways), 2, 2))
    for i, d in enumerate(doorways):
        n = np.array([-np.sin(d.direction_rad), np.cos(d.direction_rad)])
        off = 0.5 * d.wall_thickness_m + distance_m
        out[i, 0] = (d.cx, d.cy) - off * n
        out[i, 1] = (d.cx, d.cy) + off * n
    return out


def doorway_sides_reachable(
    layout: Layout, reachable: np.ndarray, spec: GridSpec, params: GroundTruthParams | None = None
) -> np.ndarray:
    """``(N, 2)`` bool: whether each side of each doorway has reachable space near its probe.

    The probes are :func:`doorway_side_points` at ``doorway_probe_m``; a side is reachable when a
    ``reachable`` cell lies within ``doorway_probe_radius_m`` of its probe (a swung leaf may
    stand right on the probe).
    """
    params = params or GroundTruthParams()
    pts = doorway_side_points(layout.doorways, params.doorway_probe_m).reshape(-1, 2)
    return points_near_mask(reachable, spec, pts, params.doorway_probe_radius_m).reshape(-1, 2)


def points_near_mask(
    mask: np.ndarray, spec: GridSpec, points_xy_m: np.ndarray, radius_m: float
) -> np.ndarray:
    """``(K,)`` bool: whether a ``mask`` cell centre lies within ``radius_m`` of each point."""
    pts = np.asarray(points_xy_m, dtype=np.float64).reshape(-1, 2)
    out = np.zeros(len(pts), dtype=bool)
    for i, (x, y) in enumerate(pts.tolist()):
        hit = footprint_window(spec, (x, y, radius_m))
        out[i] = hit is not None and bool((mask[hit[0]] & hit[1]).any())
    return out


def compute(layout: Layout, params: GroundTruthParams | None = None) -> GroundTruth:
    """Occupancy, reachable free area and doorway centres of ``layout`` in one pass."""
    params = params or GroundTruthParams()
    if params.resolution_m <= 0 or params.robot_radius_m < 0:
        raise ValueError(f"resolution_m must be > 0 and robot_radius_m >= 0, got {params}")
    if not layout.start_poses:
        raise ValueError(f"layout {layout.name!r} has no start pose to grow the reachable area from")
    spec = grid_spec(layout, params)
    occ = rasterize(layout, spec, params)
    return GroundTruth(spec, occ, reachable_from_occupancy(layout, occ, spec, params), doorway_centres(layout))


def spread_start_poses(
    occupied: np.ndarray,
    spec: GridSpec,
    count: int,
    extra_clearance_m: float,
    params: GroundTruthParams | None = None,
    allowed: np.ndarray | None = None,
) -> list[tuple[float, float, float]]:
    """``count`` start poses ``(x_m, y_m, 0.0)`` spread over the largest traversable region.

    ``occupied`` and the optional ``allowed`` mask (e.g. the known-free cells of a map) are
    ``(rows, cols)`` bool on ``spec``. Regions touching the grid border are outside the building
    and taken only when there is no other. The first pose is the cell of greatest clearance, each
    next one the cell (with at least ``robot_radius_m + extra_clearance_m`` of clearance, where there
    is such a cell) farthest from those chosen: deterministic, no randomness.
    """
    params = params or GroundTruthParams()
    clear = clearance_m(occupied, spec.resolution_m)
    trav = clear >= params.robot_radius_m
    if allowed is not None:
        trav &= np.asarray(allowed, dtype=bool)
    labels, n = ndimage.label(trav, structure=np.ones((3, 3), dtype=bool))
    if n == 0:
        raise ValueError("no cell has room for the robot: cannot place start poses")
    sizes = np.bincount(labels.ravel(), minlength=n + 1)
    sizes[0] = 0
    inner = sizes.copy()
    inner[np.unique(np.concatenate([labels[0], labels[-1], labels[:, 0], labels[:, -1]]))] = 0
    region = labels == (int(np.argmax(inner)) if inner.any() else int(np.argmax(sizes)))
    ok = region & (clear >= params.robot_radius_m + extra_clearance_m)
    if not ok.any():
        ok = region
    rc = np.argwhere(ok)
    xy = spec.cell_to_world(rc)
    chosen = [int(np.argmax(clear[rc[:, 0], rc[:, 1]]))]
    dmin = np.linalg.norm(xy - xy[chosen[0]], axis=1)
    while len(chosen) < min(count, len(xy)):
        chosen.append(int(np.argmax(dmin)))
        dmin = np.minimum(dmin, np.linalg.norm(xy - xy[chosen[-1]], axis=1))
    return [(float(xy[k, 0]), float(xy[k, 1]), 0.0) for k in chosen]
