"""Passage widths of a layout: doorway clear openings and the wide-robot passage rule.

A passage is at least ``W`` wide when a disc of diameter ``W`` can travel it. On the ground-truth
grid (cells of ``resolution_m``) that is a *wide robot* of radius ``W / 2 - tolerance``; the
tolerance (half a cell by default, see ``FamilyParams.passage_tolerance_m``) absorbs the
discretisation of the occupancy: a gap between two axis-aligned faces (of obstacles at least a
cell thick) that is wider than ``W`` always passes, one narrower than ``W - 2 * tolerance`` never
does, whatever the grid's alignment. A slanted face may take up to about a cell more, which is
why swung leaves are drawn with a slack (``FamilyParams.doorway_clear_slack_m``).

:func:`passage_problem` checks the rule the procedural families guarantee (stated in
:mod:`sim_bridge.layouts.families`); :func:`doorway_clear_widths_m` measures doorway openings on
the actual geometry (walls, jambs, a swung leaf, anything standing in the opening) and
:func:`leaf_clear_width_m` is the same measure in closed form for a doorway's own leaf.
"""

from __future__ import annotations

import math

import numpy as np
from scipy import ndimage

from shared.grid import GridSpec
from sim_bridge.layouts import ground_truth as gtm
from sim_bridge.layouts.model import (
    FRAME_PROTRUSION_M,
    FRAME_WIDTH_M,
    LEAF_THICKNESS_M,
    Layout,
)

# A free region of the walls (doorways shut) smaller than this is a nook, not a room.
MIN_ROOM_M2 = 1.0


def wide_radius_m(passage_width_m: float, tolerance_m: float) -> float:
    """Radius of the disc that tests a passage of ``passage_width_m`` on the grid."""
    if not (math.isfinite(passage_width_m) and math.isfinite(tolerance_m)):
        raise ValueError(f"passage width and tolerance must be finite, got {passage_width_m}, {tolerance_m}")
    if tolerance_m < 0 or passage_width_m <= 2 * tolerance_m:
        raise ValueError(
            f"passage_width_m ({passage_width_m}) must exceed twice the tolerance ({tolerance_m}) "
            "and the tolerance must be >= 0"
        )
    return 0.5 * passage_width_m - tolerance_m


# Doorway clear widths -------------------------------------------------------------------------


def leaf_clear_width_m(width_m: float, angle_rad: float) -> float:
    """Clear width between a doorway's swung leaf and its opposite jamb (closed form).

    The leaf (thickness :data:`LEAF_THICKNESS_M`, see :meth:`Doorway.leaf_box`) hinges at one
    jamb; the jamb opposite has its corner on the swing-side wall face. For ``|angle|`` up to
    pi/2 the corner's nearest leaf point is on the leaf's face, at ``(w - t/2) sin|a| - t/2``;
    beyond pi/2 the leaf leans back over its own wall and leaves ``w - t``.
    """
    if not (math.isfinite(width_m) and math.isfinite(angle_rad)) or width_m <= LEAF_THICKNESS_M:
        raise ValueError(f"need a finite width > {LEAF_THICKNESS_M} m and angle, got {width_m}, {angle_rad}")
    a = min(abs(angle_rad), 0.5 * math.pi)
    return (width_m - 0.5 * LEAF_THICKNESS_M) * math.sin(a) - 0.5 * LEAF_THICKNESS_M


def min_leaf_angle_rad(width_m: float, clear_m: float) -> float | None:
    """Smallest leaf angle in ``[0, pi/2]`` leaving ``clear_m`` (None when even pi/2 leaves less)."""
    s = (clear_m + 0.5 * LEAF_THICKNESS_M) / (width_m - 0.5 * LEAF_THICKNESS_M)
    if not math.isfinite(s) or width_m <= LEAF_THICKNESS_M or s > 1.0:
        return None
    return math.asin(max(s, 0.0))


def _box_corners(rows: np.ndarray) -> np.ndarray:
    """``(N, 4, 2)`` corners of box rows ``(cx, cy, half_x, half_y, yaw)``."""
    c, s = np.cos(rows[:, 4]), np.sin(rows[:, 4])
    ux = np.stack([c, s], axis=1) * rows[:, 2:3]
    uy = np.stack([-s, c], axis=1) * rows[:, 3:4]
    centre = rows[:, :2]
    return np.stack([centre - ux - uy, centre + ux - uy, centre + ux + uy, centre - ux + uy], axis=1)


def _quad_distances(p: np.ndarray, r_p: np.ndarray, q: np.ndarray, r_q: np.ndarray) -> np.ndarray:
    """``(M,)`` distances between convex quadrilaterals ``p[m]`` and ``q[m]`` (``(M, 4, 2)``
    vertices in order; a point is four equal vertices) grown by radii ``r_p``, ``r_q``
    (``(M,)``); 0 where they touch or overlap."""
    # Separating axis test over the edge normals of both (a point's are zero and never separate).
    edges = np.concatenate([np.roll(p, -1, axis=1) - p, np.roll(q, -1, axis=1) - q], axis=1)
    axes = np.stack([-edges[..., 1], edges[..., 0]], axis=-1)
    pp = np.einsum("mvk,mak->mva", p, axes)
    qq = np.einsum("mvk,mak->mva", q, axes)
    apart = ((pp.max(axis=1) < qq.min(axis=1)) | (qq.max(axis=1) < pp.min(axis=1))).any(axis=1)
    # Least vertex-to-edge distance, both ways.
    d = np.inf
    for pts, poly in ((p, q), (q, p)):
        a, b = poly, np.roll(poly, -1, axis=1)
        ab = (b - a)[:, None, :, :]
        ap = pts[:, :, None, :] - a[:, None, :, :]
        t = np.clip((ap * ab).sum(-1) / np.maximum((ab * ab).sum(-1), 1e-18), 0.0, 1.0)
        d = np.minimum(d, np.linalg.norm(ap - t[..., None] * ab, axis=-1).min(axis=(1, 2)))
    points = (np.ptp(p, axis=1).max(axis=1) == 0) & (np.ptp(q, axis=1).max(axis=1) == 0)
    apart |= points & (d > 0)
    return np.where(apart, np.maximum(0.0, d - r_p - r_q), 0.0)


def shape_distance_m(p: np.ndarray, r_p: float, q: np.ndarray, r_q: float) -> float:
    """Distance between two convex shapes: a box or a point each (``(4, 2)`` corners in order,
    or ``(1, 2)``), grown by radii ``r_p``, ``r_q``; 0 when they touch or overlap."""
    p = np.broadcast_to(np.asarray(p, dtype=np.float64).reshape(-1, 2), (4, 2))
    q = np.broadcast_to(np.asarray(q, dtype=np.float64).reshape(-1, 2), (4, 2))
    return float(_quad_distances(p[None], np.array([r_p]), q[None], np.array([r_q]))[0])


def doorway_clear_widths_m(layout: Layout, robot_height_m: float | None = None) -> np.ndarray:
    """``(N,)`` float64 clear opening of each doorway, measured on the layout's obstacles.

    The obstacles are those of the ground truth's obstacle rule (walls, jambs, leaves, furniture
    and cylinders below ``robot_height_m``). Those meeting the doorway's throat (the opening and
    its jambs, from one wall face, frames included, to the other, and on the swing side out to
    the tip of its leaf) are split by the side of the opening's centre line their centre lies
    on; the clear width is the least distance between the two sides (``inf`` when a side has
    none): between the jambs (the wall ends of an ``open`` doorway) and, for a leaf, between the
    leaf and the opposite jamb.
    """
    if robot_height_m is None:
        robot_height_m = gtm.GroundTruthParams().robot_height_m
    doors = layout.doorways
    out = np.full(len(doors), np.inf)
    if not doors:
        return out
    boxes, circles = gtm.footprints(layout, robot_height_m)
    world = np.concatenate([_box_corners(boxes), np.repeat(circles[:, None, :2], 4, axis=1)])
    radii = np.concatenate([np.zeros(len(boxes)), circles[:, 2]])
    # Each doorway's frame: (along, normal) offsets from its centre, and its throat window.
    ang = np.array([d.direction_rad for d in doors])
    u = np.stack([np.cos(ang), np.sin(ang)], axis=1)
    frames = np.stack([u, np.stack([-u[:, 1], u[:, 0]], axis=1)], axis=2)  # (D, 2 world, 2 local)
    centres = np.array([(d.cx, d.cy) for d in doors])
    half_a = np.array([0.5 * d.width_m + FRAME_WIDTH_M for d in doors])
    n_lo = np.array([0.5 * d.wall_thickness_m + FRAME_PROTRUSION_M for d in doors])
    n_hi = n_lo.copy()
    for i, d in enumerate(doors):
        leaf = d.leaf_box()
        if leaf is not None:
            ln = (_box_corners(np.array([[leaf.cx, leaf.cy, 0.5 * leaf.sx_m, 0.5 * leaf.sy_m, leaf.yaw_rad]]))[0]
                  - centres[i]) @ frames[i]
            n_lo[i], n_hi[i] = max(n_lo[i], -ln[:, 1].min()), max(n_hi[i], ln[:, 1].max())
    windows = np.stack([np.stack([-half_a, -n_lo], 1), np.stack([half_a, -n_lo], 1),
                        np.stack([half_a, n_hi], 1), np.stack([-half_a, n_hi], 1)], axis=1)
    # Bounding circles first (every doorway and shape at once), then boxes in the doorway's
    # frame, then the exact test on the few left.
    s_centre = world.mean(axis=1)
    s_reach = np.linalg.norm(world - s_centre[:, None, :], axis=2).max(axis=1) + radii
    d_reach = np.hypot(half_a, np.maximum(n_lo, n_hi))
    gap = np.linalg.norm(s_centre[None, :, :] - centres[:, None, :], axis=2)
    di, si = np.nonzero(gap <= s_reach[None, :] + d_reach[:, None])
    local = np.einsum("pvk,pkl->pvl", world[si] - centres[di][:, None, :], frames[di])
    lo = local.min(axis=1) - radii[si, None]
    hi = local.max(axis=1) + radii[si, None]
    keep = (lo[:, 0] <= half_a[di]) & (hi[:, 0] >= -half_a[di]) & (lo[:, 1] <= n_hi[di]) & (hi[:, 1] >= -n_lo[di])
    di, si, local = di[keep], si[keep], local[keep]
    keep = _quad_distances(local, radii[si], windows[di], np.zeros(len(di))) == 0.0
    di, si, local = di[keep], si[keep], local[keep]
    low = local[:, :, 0].mean(axis=1) < 0.0
    # Every (low, high) pair of shapes of one doorway.
    a, b = np.nonzero((di[:, None] == di[None, :]) & low[:, None] & ~low[None, :])
    if not a.size:
        return out
    pd = di[a]
    dist = _quad_distances(local[a], radii[si[a]], local[b], radii[si[b]])
    np.minimum.at(out, pd, dist)
    return out


# The wide-robot rule ----------------------------------------------------------------------------


def room_regions(layout: Layout, spec: GridSpec, gt: gtm.GroundTruthParams) -> tuple[np.ndarray, int]:
    """``(labels (rows, cols) int32, count)``: the rooms as the walls make them.

    A room is a 4-connected free region of the walls, jambs and leaves with every doorway shut,
    not touching the grid border (that is outside) and of at least :data:`MIN_ROOM_M2`.
    Labels run ``1..count``; 0 elsewhere.
    """
    shell = Layout("shell", walls=layout.walls, doorways=layout.doorways)
    shut = gtm.rasterize(shell, spec, gt, doorways_closed=True)
    labels, n = ndimage.label(~shut)
    border = np.unique(np.concatenate([labels[0], labels[-1], labels[:, 0], labels[:, -1]]))
    sizes = np.bincount(labels.ravel(), minlength=n + 1) * spec.resolution_m**2
    keep = sizes >= MIN_ROOM_M2
    keep[border] = False
    keep[0] = False
    remap = np.zeros(n + 1, dtype=np.int32)
    remap[keep] = np.arange(1, int(keep.sum()) + 1, dtype=np.int32)
    return remap[labels], int(keep.sum())


def _label_near(labels: np.ndarray, spec: GridSpec, xy: np.ndarray, radius_m: float) -> int:
    """The most common non-zero label within ``radius_m`` of ``xy`` (0: none)."""
    hit = gtm.footprint_window(spec, (float(xy[0]), float(xy[1]), radius_m))
    if hit is None:
        return 0
    lab = labels[hit[0]][hit[1]]
    lab = lab[lab > 0]
    return int(np.bincount(lab).argmax()) if lab.size else 0


def _joined(comp: np.ndarray, t_lab: np.ndarray, n_t: int, comp_room: np.ndarray, rooms: list[int],
            ends: tuple[int, int]) -> bool:
    """Whether the in-room regions ``ends`` are joined through the opening's regions ``t_lab``
    (``1..n_t``), stepping only on the regions of ``comp`` (labels, room of each in
    ``comp_room``) that belong to ``rooms`` and touch the opening: a small union-find."""
    parent: dict[int, int] = {}

    def find(x: int) -> int:
        while parent.setdefault(x, x) != x:
            x = parent[x]
        return x

    eight = np.ones((3, 3), dtype=bool)
    for j in range(1, n_t + 1):
        touched = np.unique(comp[ndimage.binary_dilation(t_lab == j, structure=eight) & (comp > 0)])
        for c in touched.tolist():
            if comp_room[c] in rooms:
                parent[find(c)] = find(-j)
    return any(find(ends[0]) == find(-j) == find(ends[1]) for j in range(1, n_t + 1))


def _room_at(labels: np.ndarray, spec: GridSpec, xy: np.ndarray, radius_m: float) -> int:
    """The label under ``xy``, else the most common one within ``radius_m`` (0: none)."""
    rc = spec.world_to_cell(np.asarray(xy, dtype=np.float64))
    if spec.inside(rc[None, :])[0] and labels[rc[0], rc[1]] > 0:
        return int(labels[rc[0], rc[1]])
    return _label_near(labels, spec, xy, radius_m)


def _describe_room(k: int, labels: np.ndarray, spec: GridSpec) -> str:
    rc = np.argwhere(labels == k)
    x, y = spec.cell_to_world(rc).mean(axis=0)
    return f"room {k} (around x={x:.1f}, y={y:.1f})"


def passage_problem(
    layout: Layout,
    occupied: np.ndarray,
    spec: GridSpec,
    gt: gtm.GroundTruthParams,
    passage_width_m: float,
    tolerance_m: float,
    corridors_xy: np.ndarray | None = None,
) -> str | None:
    """Why ``layout`` breaks the passage rule of :mod:`sim_bridge.layouts.families`, or None.

    ``occupied`` is the layout's rasterization on ``spec``; ``corridors_xy`` (``(K, 2)``
    metres) are points inside rooms that are corridors, where no wide-robot space may be cut
    off at all.
    """
    occupied = np.asarray(occupied, dtype=bool)
    if occupied.shape != spec.shape:
        raise ValueError(f"occupancy shape {occupied.shape} does not match the grid {spec.shape}")
    radius = wide_radius_m(passage_width_m, tolerance_m)
    what = f"{passage_width_m:.2f} m passage (a {2 * radius:.2f} m disc on the grid)"
    # Doorway openings on the actual geometry.
    clear = doorway_clear_widths_m(layout, gt.robot_height_m)
    narrow = np.flatnonzero(clear < passage_width_m - 1e-9)
    if narrow.size:
        i = int(narrow[0])
        return (f"doorway {i} at ({layout.doorways[i].cx:.2f}, {layout.doorways[i].cy:.2f}) has a clear "
                f"opening of {clear[i]:.3f} m, less than {passage_width_m:.2f} m")
    wide = gtm.traversable(occupied, spec.resolution_m, radius)
    rooms, n_rooms = room_regions(layout, spec, gt)
    # Main area of each room: its largest component of wide-robot cells.
    comp, n_comp = ndimage.label(wide & (rooms > 0), structure=np.ones((3, 3), dtype=bool))
    in_comp = comp > 0
    comp_room = np.zeros(n_comp + 1, dtype=np.int64)
    comp_room[comp[in_comp]] = rooms[in_comp]  # one room each: wide-robot cells never touch a wall
    comp_size = np.bincount(comp[in_comp], minlength=n_comp + 1)
    ids = np.arange(1, n_comp + 1)
    order = np.lexsort((ids, -comp_size[1:], comp_room[1:]))  # by room, largest first
    room_sorted = comp_room[1:][order]
    starts = np.flatnonzero(np.r_[True, room_sorted[1:] != room_sorted[:-1]]) if n_comp else []
    main = np.zeros(n_rooms + 1, dtype=np.int64)
    main[room_sorted[starts]] = ids[order][starts]
    for k in range(1, n_rooms + 1):
        if main[k] == 0:
            return f"{_describe_room(k, rooms, spec)} has no room for a {what}"
    # Every room's main area is reachable from the first start pose (as the ground truth grows
    # the reachable area, with the wide robot's radius).
    if not layout.start_poses:
        raise ValueError(f"layout {layout.name!r} has no start pose to check its passages from")
    seed = spec.world_to_cell(np.array(layout.start_poses[0][:2]))[None, :]
    search = int(np.ceil(radius / spec.resolution_m))
    reach = gtm.component_of(wide & ~gtm.outside(layout, occupied, spec) if gt.exclude_outside else wide,
                             seed, search)
    if not reach.any():
        return f"the first start pose {layout.start_poses[0][:2]} has no room for a {what} around it"
    reached = np.bincount(comp[reach & in_comp], minlength=n_comp + 1) > 0
    for k in range(1, n_rooms + 1):
        if not reached[main[k]]:
            return f"the main area of {_describe_room(k, rooms, spec)} is not reachable through a {what}"
    sides = gtm.doorway_sides_reachable(layout, reach, spec, gt)
    if not sides.all():
        bad = np.flatnonzero(~sides.all(axis=1)).tolist()
        return f"doorways {bad} are not reachable on both sides through a {what}"
    # Through every doorway, from the main area of the room on one side to that on the other,
    # using only those rooms and that doorway's opening: on a graph of the wide-robot regions
    # in the opening and the in-room regions (``comp``) they touch.
    probes = gtm.doorway_side_points(layout.doorways, gt.doorway_probe_m)
    eight = np.ones((3, 3), dtype=bool)
    for i, d in enumerate(layout.doorways):
        ks = [_room_at(rooms, spec, probes[i, s], gt.doorway_probe_radius_m) for s in (0, 1)]
        if 0 in ks:
            return f"doorway {i} at ({d.cx:.2f}, {d.cy:.2f}) does not open into a room on both sides"
        throat = gtm.footprint_window(spec, (d.cx, d.cy, 0.5 * d.width_m, 0.5 * d.wall_thickness_m, d.direction_rad))
        joined = False
        if throat is not None:  # (off the grid: not joined)
            (rs, cs), t_cells = throat
            win = (slice(max(rs.start - 1, 0), rs.stop + 1), slice(max(cs.start - 1, 0), cs.stop + 1))
            t_mask = np.zeros((win[0].stop - win[0].start, win[1].stop - win[1].start), dtype=bool)
            t_mask[rs.start - win[0].start:rs.stop - win[0].start, cs.start - win[1].start:cs.stop - win[1].start] = t_cells
            t_lab, n_t = ndimage.label(wide[win] & t_mask, structure=eight)
            joined = _joined(comp[win], t_lab, n_t, comp_room, ks, (int(main[ks[0]]), int(main[ks[1]])))
        if not joined:
            a, b = (_describe_room(k, rooms, spec) for k in ks)
            return (f"no {what} through doorway {i} at ({d.cx:.2f}, {d.cy:.2f}) between the main areas "
                    f"of {a} and {b}: something narrows the doorway or its approach")
    # Corridors: no wide-robot space cut off from the corridor's main area.
    for xy in np.asarray(corridors_xy if corridors_xy is not None else [], dtype=np.float64).reshape(-1, 2):
        k = _label_near(rooms, spec, xy, spec.resolution_m)
        if k == 0:
            continue
        cut_off = wide & (rooms == k) & (comp != main[k])
        if cut_off.any():
            x, y = spec.cell_to_world(np.argwhere(cut_off)).mean(axis=0)
            return (f"the corridor {_describe_room(k, rooms, spec)} is narrowed below a {what} "
                    f"(space cut off around x={x:.1f}, y={y:.1f})")
    return None
