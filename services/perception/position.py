"""Where a verified doorway is: p_i in the world (map) frame from depth beside the box edges.

The gate's patch at the centre of an open doorway looks through it (the next room, the far
wall), so its plane centroid is not the doorway. The doorway's own position comes from its
jambs, the wall on either side of the opening:

1. For each box edge, a strip of columns just outside the box, over a band of rows around the
   box's upper middle (walls beside a doorway are rarely occluded there; the band stays within
   the opening's height even when the box top is cut by the image edge).
2. Per column, a low percentile of the valid depths: the wall face rather than anything seen
   past it. Columns within a tolerance of the strip's nearest column are the wall.
3. A plane's inverse depth is affine in the pixel column, so a least-squares line of 1/z over
   the wall columns, evaluated at the box edge, is the wall's depth exactly on the edge ray,
   even for an oblique wall and when a too-tight box leaves a few opening columns in the strip.
4. The two edge rays at those depths give the jamb points; p_i is their midpoint pushed
   ``wall_offset_m`` away from the camera along the jamb line's normal (a layout's doorway
   centre lies on the wall's centre line, the camera sees its face).

Fallbacks, reported as ``method``: one jamb valid (``one_jamb``): the box-centre ray at that
jamb's depth, pushed ``wall_offset_m`` along the ray; jambs implausibly close (an occluder in
front of one jamb) keep the farther, implausibly far apart (no wall beside one edge) the nearer;
no jamb (``plane_centroid``): the gate's plane centroid; nothing (``none``): NaN.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from services.perception.camera import check_frame
from services.perception.geometry_gate import back_project
from shared.params import param

JAMBS = "jambs"
ONE_JAMB = "one_jamb"
PLANE_CENTROID = "plane_centroid"
NONE = "none"
METHODS = (JAMBS, ONE_JAMB, PLANE_CENTROID, NONE)

_SRC = "doorway-explorer (issue 6: recover the doorway's own position)"


@dataclass(frozen=True)
class PositionParams:
    """Jamb-strip doorway localisation."""

    band_top_frac: float = param(
        0.2, "top of the row band, as a fraction of the box height from its top", source=_SRC
    )
    band_bottom_frac: float = param(
        0.55, "bottom of the row band, as a fraction of the box height from its top", source=_SRC
    )
    strip_frac: float = param(
        0.15, "width of each jamb strip outside the box, as a fraction of the box width",
        source=_SRC,
    )
    strip_min_px: int = param(3, "narrowest jamb strip", source=_SRC)
    strip_max_px: int = param(16, "widest jamb strip", source=_SRC)
    near_percentile: float = param(
        20.0, "percentile of a column's valid depths taken as its wall depth", source=_SRC
    )
    min_column_samples: int = param(
        3, "fewest valid depths in a column's band for the column to count", source=_SRC
    )
    near_tol_m: float = param(
        0.25, "a column within this much (plus near_tol_rel of the depth) of the strip's "
        "nearest column belongs to the wall", source=_SRC,
    )
    near_tol_rel: float = param(
        0.05, "depth-proportional part of the wall-column tolerance", source=_SRC
    )
    min_wall_columns: int = param(2, "fewest wall columns for a jamb to count", source=_SRC)
    min_jamb_separation_m: float = param(
        0.4, "jambs closer than this are implausible (one is an occluder)", source=_SRC
    )
    max_jamb_separation_m: float = param(
        3.0, "jambs farther apart than this are implausible (no wall beside one edge)",
        source=_SRC,
    )
    wall_offset_m: float = param(
        0.06, "distance from the visible wall face to the doorway centre line: half the "
        "layout model's default wall thickness", source="sim_bridge.layouts.model.Doorway",
    )


@dataclass(frozen=True)
class PositionResult:
    """A doorway position estimate."""

    p_xy: np.ndarray  # (2,) float64 world metres, NaN when method == "none"
    method: str  # one of METHODS
    jambs_world: np.ndarray  # (2, 3) float64 left / right jamb points, NaN rows where invalid

    @property
    def ok(self) -> bool:
        return self.method != NONE


def column_percentile(values: np.ndarray, valid: np.ndarray, percentile: float) -> np.ndarray:
    """Per-column percentile (numpy's linear interpolation) of the valid entries of
    ``values`` (R, C); (C,) float64. Every column needs at least one valid entry."""
    ordered = np.sort(np.where(valid, values, np.inf), axis=0)
    n = valid.sum(axis=0)
    pos = percentile / 100.0 * (n - 1)
    lo = np.floor(pos).astype(np.int64)
    hi = np.minimum(lo + 1, n - 1)
    cols = np.arange(values.shape[1])
    frac = pos - lo
    return ordered[lo, cols] * (1.0 - frac) + ordered[hi, cols] * frac


def line_fit(x: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """Least-squares ``y = slope x + intercept``; a flat line through the mean when x is
    constant."""
    xm, ym = x.mean(), y.mean()
    sxx = float(np.sum((x - xm) ** 2))
    slope = float(np.sum((x - xm) * (y - ym)) / sxx) if sxx > 0 else 0.0
    return slope, float(ym - slope * xm)


def jamb_depth(
    depth_m: np.ndarray,
    rows: tuple[int, int],
    cols: np.ndarray,
    u_edge: float,
    depth_range_m: tuple[float, float],
    params: PositionParams,
) -> float:
    """Wall depth (m) on the ray of column ``u_edge`` from the strip ``depth_m[rows, cols]``,
    NaN when the strip holds too little wall. ``cols`` (S,) int columns inside the image."""
    sub = depth_m[rows[0] : rows[1], cols].astype(np.float64)
    with np.errstate(invalid="ignore"):
        valid = np.isfinite(sub) & (sub >= depth_range_m[0]) & (sub <= depth_range_m[1])
    enough = valid.sum(axis=0) >= params.min_column_samples
    if enough.sum() < params.min_wall_columns:
        return float("nan")
    d_col = column_percentile(sub[:, enough], valid[:, enough], params.near_percentile)
    u_col = cols[enough].astype(np.float64)
    d_min = d_col.min()
    wall = d_col <= d_min + params.near_tol_m + params.near_tol_rel * d_min
    if wall.sum() < params.min_wall_columns:
        return float("nan")
    d_wall, u_wall = d_col[wall], u_col[wall]
    slope, intercept = line_fit(u_wall, 1.0 / d_wall)
    inv = slope * u_edge + intercept
    d_edge = 1.0 / inv if inv > 0 else float(np.median(d_wall))
    # Extrapolating past a gap of opening columns must not leave the wall's observed range.
    tol = params.near_tol_m + params.near_tol_rel * d_min
    return float(np.clip(d_edge, d_wall.min() - tol, d_wall.max() + tol))


def locate(
    box: np.ndarray,
    depth_m: np.ndarray,
    K: np.ndarray,
    T_world_cam: np.ndarray,
    params: PositionParams,
    depth_range_m: tuple[float, float],
    fallback_world: np.ndarray | None = None,
) -> PositionResult:
    """The doorway position p_i for one box.

    ``box`` (4,) ``[x0, y0, x1, y1]`` pixels; ``depth_m`` (H, W) metres, 0 invalid; ``K``
    (3, 3); ``T_world_cam`` (4, 4); ``depth_range_m`` the valid depth interval (the gate's);
    ``fallback_world`` (3,) world point used when no jamb is found (the gate's plane centroid).
    """
    check_frame(depth_m, K, T_world_cam)
    box = np.asarray(box, dtype=np.float64).reshape(-1)
    if box.shape != (4,) or not np.all(np.isfinite(box)) or box[2] <= box[0] or box[3] <= box[1]:
        raise ValueError(f"box must be a finite [x0, y0, x1, y1] with x1 > x0, y1 > y0, got {box}")
    h, w = depth_m.shape
    x0, y0, x1, y1 = (float(b) for b in box)
    bh, bw = y1 - y0, x1 - x0
    r0 = int(np.clip(np.floor(y0 + params.band_top_frac * bh), 0, h - 1))
    r1 = int(np.clip(np.ceil(y0 + params.band_bottom_frac * bh), r0 + 1, h))
    v_mid = 0.5 * (r0 + r1 - 1)
    strip = int(np.clip(round(params.strip_frac * bw), params.strip_min_px, params.strip_max_px))
    last_left, first_right = int(np.ceil(x0)) - 1, int(np.floor(x1)) + 1
    left_cols = np.arange(last_left - strip + 1, last_left + 1)
    right_cols = np.arange(first_right, first_right + strip)
    R, t = T_world_cam[:3, :3], T_world_cam[:3, 3]
    jambs = np.full((2, 3), np.nan)
    for i, (cols, u_edge) in enumerate(((left_cols, x0), (right_cols, x1))):
        cols = cols[(cols >= 0) & (cols < w)]
        if len(cols) == 0:
            continue
        d = jamb_depth(depth_m, (r0, r1), cols, u_edge, depth_range_m, params)
        if np.isfinite(d):
            jambs[i] = R @ back_project(u_edge, v_mid, d, K) + t
    valid = np.all(np.isfinite(jambs), axis=1)
    cam_xy = t[:2]

    if valid.all():
        sep = float(np.linalg.norm(jambs[1, :2] - jambs[0, :2]))
        if params.min_jamb_separation_m <= sep <= params.max_jamb_separation_m:
            mid = 0.5 * (jambs[0, :2] + jambs[1, :2])
            along = (jambs[1, :2] - jambs[0, :2]) / sep
            normal = np.array([-along[1], along[0]])
            if normal @ (mid - cam_xy) < 0:
                normal = -normal
            return PositionResult(mid + params.wall_offset_m * normal, JAMBS, jambs)
        dist = np.linalg.norm(jambs[:, :2] - cam_xy, axis=1)
        keep = int(np.argmax(dist) if sep < params.min_jamb_separation_m else np.argmin(dist))
        valid = np.arange(2) == keep

    if valid.any():
        i = int(np.argmax(valid))
        z = float((R.T @ (jambs[i] - t))[2])
        p = R @ back_project(0.5 * (x0 + x1), v_mid, z, K) + t
        ray = p[:2] - cam_xy
        p_xy = p[:2] + params.wall_offset_m * ray / max(np.linalg.norm(ray), 1e-9)
        return PositionResult(p_xy, ONE_JAMB, np.where(valid[:, None], jambs, np.nan))

    if fallback_world is not None and np.all(np.isfinite(fallback_world)):
        return PositionResult(np.asarray(fallback_world, float)[:2].copy(), PLANE_CENTROID, jambs)
    return PositionResult(np.full(2, np.nan), NONE, jambs)
