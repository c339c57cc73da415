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

Rejections and fallbacks, reported as ``method``. Jambs whose line meets the viewing ray at
less than ``min_incidence_deg`` give no position (``none``): at a grazing view a pixel of box
edge is a large distance along the wall, and two jambs on different surfaces (the far doorway's
wall and the end of a nearer wall occluding it, a jamb strip hitting the next wall) look like
one steep line. A box edge within ``border_margin_px`` of the image border, or whose strip the
border cuts to fewer than ``strip_min_px`` columns, gives no jamb: that edge may be the border,
not the opening's. Jambs implausibly close (an occluder in front of one jamb) keep the farther,
implausibly far apart (no wall beside one edge) the nearer. One jamb valid (``one_jamb``): the
box-centre ray at that jamb's depth, pushed ``wall_offset_m`` along the ray (exact for a
frontal wall), unless the other box edge is at the border (the opening's extent is unknown),
the box, seen frontally at that depth, spans less than ``min_opening_m`` (the jamb is an
occluder in front, e.g. furniture), or the strip's wall (its 1/z line) meets the edge ray at
less than ``min_incidence_deg``: ``none``. No jamb (``plane_centroid``): the gate's plane
centroid; nothing (``none``): NaN. The pipeline rejects ``none`` as ``no_position``.
"""

from __future__ import annotations

import math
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

_SRC = "doorway-explorer: recover the doorway's own position"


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
    border_margin_px: float = param(
        4.0, "a box edge this close to the image border may be the border, not a jamb: no "
        "jamb there", source=_SRC,
    )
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
    min_incidence_deg: float = param(
        15.0, "jambs whose line (a single jamb: whose strip's wall) meets the viewing ray at "
        "less than this angle are a grazing view (or two surfaces, e.g. a nearer wall's end): "
        "no position", source=_SRC,
    )
    min_opening_m: float = param(
        0.4, "narrowest opening the box may span at a single jamb's depth (narrower: the jamb "
        "is an occluder, not the doorway's wall)", source=_SRC,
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
    xm, ym = x.sum() / x.size, y.sum() / y.size  # as mean(), without its Python overhead
    sxx = float(np.sum((x - xm) ** 2))
    slope = float(np.sum((x - xm) * (y - ym)) / sxx) if sxx > 0 else 0.0
    return slope, float(ym - slope * xm)


def jamb_fit(
    depth_m: np.ndarray,
    rows: tuple[int, int],
    cols: np.ndarray,
    u_edge: float,
    depth_range_m: tuple[float, float],
    params: PositionParams,
) -> tuple[float, float, float]:
    """Wall depth (m) on the ray of column ``u_edge`` from the strip ``depth_m[rows, cols]``
    and the strip's wall line ``1/z = slope u + intercept``: ``(depth, slope, intercept)``, all
    NaN when the strip holds too little wall. ``cols`` (S,) int columns inside the image."""
    nan = (float("nan"),) * 3
    sub = depth_m[rows[0] : rows[1], cols].astype(np.float64)
    with np.errstate(invalid="ignore"):
        valid = np.isfinite(sub) & (sub >= depth_range_m[0]) & (sub <= depth_range_m[1])
    enough = valid.sum(axis=0) >= params.min_column_samples
    if enough.sum() < params.min_wall_columns:
        return nan
    d_col = column_percentile(sub[:, enough], valid[:, enough], params.near_percentile)
    u_col = cols[enough].astype(np.float64)
    d_min = d_col.min()
    wall = d_col <= d_min + params.near_tol_m + params.near_tol_rel * d_min
    if wall.sum() < params.min_wall_columns:
        return nan
    d_wall, u_wall = d_col[wall], u_col[wall]
    slope, intercept = line_fit(u_wall, 1.0 / d_wall)
    inv = slope * u_edge + intercept
    d_edge = 1.0 / inv if inv > 0 else float(np.median(d_wall))
    # Extrapolating past a gap of opening columns must not leave the wall's observed range.
    tol = params.near_tol_m + params.near_tol_rel * d_min
    return float(min(max(d_edge, d_wall.min() - tol), d_wall.max() + tol)), slope, intercept


def strip_incidence_sin(slope: float, intercept: float, u: float, K: np.ndarray) -> float:
    """Sine of the angle at which the ray of column ``u`` meets the vertical plane whose inverse
    depth is ``slope u + intercept`` (level camera): the plane's normal in the camera's x-z plane
    is proportional to ``(slope fx, slope cx + intercept)``."""
    fx, cx = float(K[0, 0]), float(K[0, 2])
    a, b = slope * fx, slope * cx + intercept
    xr = (u - cx) / fx
    return abs(a * xr + b) / max(float(np.hypot(a, b) * np.hypot(xr, 1.0)), 1e-12)


def locate(
    box: np.ndarray,
    depth_m: np.ndarray,
    K: np.ndarray,
    T_world_cam: np.ndarray,
    params: PositionParams,
    depth_range_m: tuple[float, float],
    fallback_world: np.ndarray | None = None,
    *,
    check: bool = True,
) -> PositionResult:
    """The doorway position p_i for one box.

    ``box`` (4,) ``[x0, y0, x1, y1]`` pixels; ``depth_m`` (H, W) metres, 0 invalid; ``K``
    (3, 3); ``T_world_cam`` (4, 4); ``depth_range_m`` the valid depth interval (the gate's);
    ``fallback_world`` (3,) world point used when no jamb is found (the gate's plane centroid).
    ``check=False`` skips validating the frame, for a caller that has (once per frame).
    """
    if check:
        check_frame(depth_m, K, T_world_cam)
    box = np.asarray(box, dtype=np.float64).reshape(-1)
    if box.shape != (4,) or not np.all(np.isfinite(box)) or box[2] <= box[0] or box[3] <= box[1]:
        raise ValueError(f"box must be a finite [x0, y0, x1, y1] with x1 > x0, y1 > y0, got {box}")
    h, w = depth_m.shape
    x0, y0, x1, y1 = (float(b) for b in box)
    bh, bw = y1 - y0, x1 - x0
    r0 = min(max(math.floor(y0 + params.band_top_frac * bh), 0), h - 1)
    r1 = min(max(math.ceil(y0 + params.band_bottom_frac * bh), r0 + 1), h)
    v_mid = 0.5 * (r0 + r1 - 1)
    strip = min(max(round(params.strip_frac * bw), params.strip_min_px), params.strip_max_px)
    last_left, first_right = int(np.ceil(x0)) - 1, int(np.floor(x1)) + 1
    left_cols = np.arange(last_left - strip + 1, last_left + 1)
    right_cols = np.arange(first_right, first_right + strip)
    R, t = T_world_cam[:3, :3], T_world_cam[:3, 3]
    cam_xy = t[:2]

    def world(u: float, z: float) -> np.ndarray:
        return R @ back_project(u, v_mid, z, K) + t

    jambs = np.full((2, 3), np.nan)
    cut = [False, False]  # box edge at the image border: it need not be a jamb
    inc_sin = np.ones(2)  # sine of the edge ray's incidence on the strip's wall
    for i, (cols, u_edge) in enumerate(((left_cols, x0), (right_cols, x1))):
        cols = cols[(cols >= 0) & (cols < w)]
        if len(cols) < params.strip_min_px or min(u_edge, w - u_edge) < params.border_margin_px:
            cut[i] = True
            continue
        d, slope, intercept = jamb_fit(depth_m, (r0, r1), cols, u_edge, depth_range_m, params)
        if np.isfinite(d):
            jambs[i] = world(u_edge, d)
            inc_sin[i] = strip_incidence_sin(slope, intercept, u_edge, K)
    valid = np.all(np.isfinite(jambs), axis=1)
    none = PositionResult(np.full(2, np.nan), NONE, jambs)

    if valid.all():
        sep = float(np.linalg.norm(jambs[1, :2] - jambs[0, :2]))
        if params.min_jamb_separation_m <= sep <= params.max_jamb_separation_m:
            mid = 0.5 * (jambs[0, :2] + jambs[1, :2])
            along = (jambs[1, :2] - jambs[0, :2]) / sep
            ray = (mid - cam_xy) / max(float(np.linalg.norm(mid - cam_xy)), 1e-9)
            if abs(ray[0] * along[1] - ray[1] * along[0]) < np.sin(
                np.deg2rad(params.min_incidence_deg)
            ):
                return none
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
        # The other edge at the image border, or a box too narrow for a doorway at this depth:
        # the opening's extent is unknown, or the jamb is an occluder.
        if (
            cut[1 - i]
            or bw * z / K[0, 0] < params.min_opening_m
            or inc_sin[i] < np.sin(np.deg2rad(params.min_incidence_deg))
        ):
            return PositionResult(np.full(2, np.nan), NONE, np.where(valid[:, None], jambs, np.nan))
        p = world(0.5 * (x0 + x1), z)
        ray = p[:2] - cam_xy
        p_xy = p[:2] + params.wall_offset_m * ray / max(np.linalg.norm(ray), 1e-9)
        return PositionResult(p_xy, ONE_JAMB, np.where(valid[:, None], jambs, np.nan))

    if fallback_world is not None and np.all(np.isfinite(fallback_world)):
        return PositionResult(np.asarray(fallback_world, float)[:2].copy(), PLANE_CENTROID, jambs)
    return none
