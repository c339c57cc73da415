"""Global planner: least-cost 8-connected path on the float costmap.

Edge costs follow ``skimage.graph.MCP_Geometric``: a move between neighbouring cells u, v costs
``|uv| * (c(u) + c(v)) / 2`` (``|uv|`` is 1 or sqrt 2 cells), so on free space (cost 1.0) the path
cost is its length. Cells of infinite cost are impassable.

To meet the per-plan budget on large grids the search is coarse-to-fine, and exact in what it
returns: a coarse plan with ``MCP_Geometric`` over ``coarse_factor``-pooled blocks (each block
takes the cheapest of its cells, so coarse connectivity contains fine connectivity and a coarse
failure proves the goal unreachable) selects a corridor, and Dijkstra
(``scipy.sparse.csgraph``) finds the least-cost fine path inside it. If the corridor holds no fine
path (a coarse block that only looked passable), the fine search runs on the whole grid.

Goal and start handling as Nav2's planners tolerate them: a goal in an impassable cell, or not
reachable from the start, is moved to the nearest reachable cell within
``goal_tolerance_search_m``; a start in an impassable cell (the robot inside inflated space)
escapes along a straight segment to the nearest passable cell within ``start_escape_search_m``.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np
from scipy import ndimage
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra
from skimage.draw import line as draw_line
from skimage.graph import MCP_Geometric

from shared.grid import GridSpec
from shared.params import Params, param

log = logging.getLogger(__name__)

_NEIGHBOURS = np.array([(-1, -1), (-1, 0), (-1, 1), (0, -1), (0, 1), (1, -1), (1, 0), (1, 1)])
_STEP_LEN = np.hypot(_NEIGHBOURS[:, 0], _NEIGHBOURS[:, 1])
_EIGHT = np.ones((3, 3), dtype=bool)

PLAN_STATUSES = ("ok", "goal_adjusted", "start_blocked", "unreachable")


@dataclass(frozen=True)
class PlannerParams(Params):
    """Global planner parameters."""

    goal_tolerance_search_m: float = param(
        0.5,
        "radius searched for a reachable cell when the goal is blocked or unreachable",
        source="Nav2 NavFn tolerance", ge=0,
    )
    start_escape_search_m: float = param(
        0.5,
        "radius searched for a passable cell when the start lies in inflated space",
        source="doorway-explorer", ge=0,
    )
    coarse_factor: int = param(
        4,
        "block size (cells) of the coarse search that selects the fine corridor; 1 disables",
        source="doorway-explorer", ge=1,
    )
    corridor_halfwidth_blocks: int = param(
        1,
        "coarse blocks added on each side of the coarse path to form the fine corridor",
        source="doorway-explorer", ge=0,
    )


@dataclass(frozen=True)
class PlanResult:
    """A global plan.

    ``path_rc`` ``(K, 2)`` int64 cells from the start cell to the goal cell (``K = 0`` when no
    plan), ``path_xy`` ``(K, 2)`` float64 world metres of their centres, ``length_m`` the
    polyline length, ``cost`` the MCP_Geometric cost in metres of free-space equivalent (equals
    ``length_m`` on free space; the start escape segment is counted by length only),
    ``status`` one of :data:`PLAN_STATUSES`, ``goal_rc`` the cell actually planned to,
    ``squeezed`` whether it was planned on a squeezed costmap
    (:func:`services.navigator.costmap.squeeze_cost`) centred on ``squeeze_rc``.
    """

    status: str
    path_rc: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), np.int64))
    path_xy: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), np.float64))
    length_m: float = 0.0
    cost: float = float("inf")
    goal_rc: tuple[int, int] | None = None
    start_escaped: bool = False
    squeezed: bool = False
    squeeze_rc: tuple[int, int] | None = None

    @property
    def found(self) -> bool:
        return self.status in ("ok", "goal_adjusted")


def _cell(rc, name: str, shape: tuple[int, int]) -> tuple[int, int]:
    a = np.asarray(rc)
    if a.shape != (2,) or not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be a (row, col) pair, got {rc!r}")
    r, c = int(a[0]), int(a[1])
    if not (0 <= r < shape[0] and 0 <= c < shape[1]):
        raise ValueError(f"{name} {(r, c)} lies outside the grid of shape {shape}")
    return r, c


def _nearest_in_disk(
    candidates: np.ndarray, centre: tuple[int, int], radius_cells: float
) -> tuple[int, int] | None:
    """Nearest True cell of ``candidates`` (bool grid) within ``radius_cells`` of ``centre``."""
    r0, c0 = centre
    k = int(np.floor(radius_cells))
    rows, cols = candidates.shape
    lo_r, hi_r, lo_c, hi_c = (
        max(r0 - k, 0),
        min(r0 + k + 1, rows),
        max(c0 - k, 0),
        min(c0 + k + 1, cols),
    )
    win = candidates[lo_r:hi_r, lo_c:hi_c]
    rr, cc = np.nonzero(win)
    if rr.size == 0:
        return None
    d2 = (rr + lo_r - r0) ** 2 + (cc + lo_c - c0) ** 2
    inside = d2 <= radius_cells**2
    if not inside.any():
        return None
    i = np.flatnonzero(inside)[np.argmin(d2[inside])]
    return int(rr[i] + lo_r), int(cc[i] + lo_c)


def grid_dijkstra(
    costmap: np.ndarray, mask: np.ndarray, start: tuple[int, int], goal: tuple[int, int]
) -> tuple[np.ndarray, float] | None:
    """Least-cost 8-connected path from ``start`` to ``goal`` through the cells of ``mask``
    (bool ``(rows, cols)``, all of finite cost) with MCP_Geometric edge costs.

    Returns ``((K, 2) int64 cells, cost in cell units)`` or ``None`` when not connected.
    """
    if not (mask[start] and mask[goal]):
        return None
    if start == goal:
        return np.array([start], dtype=np.int64), 0.0
    # Work in the bounding box of the mask: the graph only needs the cells it holds.
    rr, cc = np.nonzero(mask.any(axis=1))[0], np.nonzero(mask.any(axis=0))[0]
    r0, c0 = int(rr[0]), int(cc[0])
    box = mask[r0 : rr[-1] + 1, c0 : cc[-1] + 1]
    rows, cols = np.nonzero(box)
    n = rows.size
    width = box.shape[1] + 2
    ids = np.full((box.shape[0] + 2) * width, -1, dtype=np.int32)
    flat = (rows + 1) * width + (cols + 1)
    ids[flat] = np.arange(n, dtype=np.int32)
    c = costmap[rows + r0, cols + c0]
    # The (n, 8) neighbour table read row-major is sorted by source: CSR without a sort.
    nb = np.take(ids, flat[:, None] + (_NEIGHBOURS[:, 0] * width + _NEIGHBOURS[:, 1]))
    valid = nb >= 0
    c_nb = np.take(c, nb)  # index -1 reads a real cost; those entries are masked out below
    w = (0.5 * _STEP_LEN) * (c[:, None] + c_nb)
    indptr = np.zeros(n + 1, dtype=np.int32)
    np.cumsum(valid.sum(axis=1, dtype=np.int32), out=indptr[1:])
    graph = csr_matrix((w[valid], nb[valid], indptr), shape=(n, n))
    s = int(ids[(start[0] - r0 + 1) * width + start[1] - c0 + 1])
    t = int(ids[(goal[0] - r0 + 1) * width + goal[1] - c0 + 1])
    dist, pred = dijkstra(graph, indices=s, return_predecessors=True)
    if not np.isfinite(dist[t]):
        return None
    # Walking predecessors visits path nodes only (K of them), never the grid.
    pred_list = pred.tolist()
    chain = [t]
    while chain[-1] != s:
        chain.append(pred_list[chain[-1]])
    nodes = np.asarray(chain[::-1])
    cells = np.stack([rows[nodes] + r0, cols[nodes] + c0], axis=1).astype(np.int64)
    return cells, float(dist[t])


def _coarse_corridor(
    costmap: np.ndarray, start: tuple[int, int], goal: tuple[int, int], params: PlannerParams
) -> np.ndarray | None:
    """Bool ``(rows, cols)`` corridor around the coarse path, or ``None`` if the coarse search
    proves the goal unreachable."""
    f = params.coarse_factor
    rows, cols = costmap.shape
    pr, pc = (-rows) % f, (-cols) % f
    padded = (
        costmap if pr == pc == 0 else np.pad(costmap, ((0, pr), (0, pc)), constant_values=np.inf)
    )
    # Pooling by strided slices: far faster than a reduction over a reshaped middle axis.
    by_rows = padded[0::f]
    for k in range(1, f):
        by_rows = np.minimum(by_rows, padded[k::f])
    coarse = by_rows[:, 0::f]
    for k in range(1, f):
        coarse = np.minimum(coarse, by_rows[:, k::f])
    sb, gb = (start[0] // f, start[1] // f), (goal[0] // f, goal[1] // f)
    mcp = MCP_Geometric(coarse, fully_connected=True)
    cum, _ = mcp.find_costs([sb], [gb], find_all_ends=False)
    if not np.isfinite(cum[gb]):
        return None
    blocks = np.asarray(mcp.traceback(gb))
    band = np.zeros(coarse.shape, dtype=bool)
    band[blocks[:, 0], blocks[:, 1]] = True
    if params.corridor_halfwidth_blocks > 0:
        band = ndimage.binary_dilation(band, _EIGHT, iterations=params.corridor_halfwidth_blocks)
    return np.repeat(np.repeat(band, f, axis=0), f, axis=1)[:rows, :cols]


def _search(
    costmap: np.ndarray,
    finite: np.ndarray,
    start: tuple[int, int],
    goal: tuple[int, int],
    params: PlannerParams,
) -> tuple[np.ndarray, float] | None:
    if params.coarse_factor > 1:
        corridor = _coarse_corridor(costmap, start, goal, params)
        if corridor is None:
            return None
        found = grid_dijkstra(costmap, corridor & finite, start, goal)
        if found is not None:
            return found
        log.debug("corridor held no fine path from %s to %s; searching the component", start, goal)
        labels, _ = ndimage.label(finite, structure=_EIGHT)
        if labels[start] != labels[goal]:
            return None
        finite = labels == labels[start]
    return grid_dijkstra(costmap, finite, start, goal)


def _polyline_length(cells: np.ndarray) -> float:
    if len(cells) < 2:
        return 0.0
    return float(np.hypot(*np.diff(cells, axis=0).T).sum())


def plan(
    costmap: np.ndarray,
    start_rc,
    goal_rc,
    params: PlannerParams,
    spec: GridSpec,
) -> PlanResult:
    """Plan from ``start_rc`` to ``goal_rc`` (``(row, col)`` cells inside the grid) over
    ``costmap`` (float64 ``(rows, cols)`` from ``build_costmap``: >= 1 per cell, ``inf``
    impassable) on the grid ``spec``. See the module docstring for goal and start handling."""
    cm = np.asarray(costmap, dtype=np.float64)
    if cm.ndim != 2 or tuple(cm.shape) != tuple(spec.shape):
        raise ValueError(f"costmap shape {cm.shape} does not match the grid shape {spec.shape}")
    if not cm.min() > 0:  # also catches NaN
        raise ValueError("costmap must hold positive costs or inf (no NaN, no cost <= 0)")
    start = _cell(start_rc, "start_rc", cm.shape)
    goal = _cell(goal_rc, "goal_rc", cm.shape)
    finite = np.isfinite(cm)
    res = spec.resolution_m

    escape = np.zeros((0, 2), dtype=np.int64)
    s = start
    if not finite[start]:
        found = _nearest_in_disk(finite, start, params.start_escape_search_m / res)
        if found is None:
            return PlanResult("start_blocked")
        s = found
        er, ec = draw_line(start[0], start[1], s[0], s[1])
        escape = np.stack([er, ec], axis=1)[:-1].astype(np.int64)

    status = "ok"
    searched = _search(cm, finite, s, goal, params) if finite[goal] else None
    g = goal
    if searched is None:
        labels, _ = ndimage.label(finite, structure=_EIGHT)
        reachable = labels == labels[s]
        g = _nearest_in_disk(reachable, goal, params.goal_tolerance_search_m / res)
        if g is None:
            return PlanResult("unreachable", start_escaped=len(escape) > 0)
        status = "goal_adjusted"
        searched = _search(cm, reachable, s, g, params)
        if searched is None:  # pragma: no cover - reachable by construction
            return PlanResult("unreachable", start_escaped=len(escape) > 0)

    cells, cost_cells = searched
    path_rc = np.concatenate([escape, cells], axis=0)
    return PlanResult(
        status=status,
        path_rc=path_rc,
        path_xy=spec.cell_to_world(path_rc),
        length_m=_polyline_length(path_rc) * res,
        cost=(cost_cells + _polyline_length(np.concatenate([escape, cells[:1]]))) * res,
        goal_rc=g,
        start_escaped=len(escape) > 0,
    )


def path_blocked(path_rc: np.ndarray, costmap: np.ndarray) -> bool:
    """Whether a path ``(K, 2)`` int cells crosses an impassable cell of ``costmap``.

    Leading impassable cells are not a blockage: they are the robot's own escape from inflated
    space. Cells outside the grid count as blocked.
    """
    p = np.asarray(path_rc)
    if p.ndim != 2 or p.shape[1] != 2:
        raise ValueError(f"path_rc must be (K, 2), got {p.shape}")
    if len(p) == 0:
        return False
    inside = (
        (p[:, 0] >= 0)
        & (p[:, 0] < costmap.shape[0])
        & (p[:, 1] >= 0)
        & (p[:, 1] < costmap.shape[1])
    )
    if not inside.all():
        return True
    ok = np.isfinite(costmap[p[:, 0], p[:, 1]])
    first_ok = np.argmax(ok)
    if not ok[first_ok]:
        return True
    return not ok[first_ok:].all()
