"""Doorway boxes from the simulator's knowledge: the visible part of each opening and frame.

The rule (numbers in :class:`LabelParams`):

1. A doorway's *opening* is the vertical rectangle between its jambs, from the floor to
   ``Doorway.height_m``, widened by the jambs (``FRAME_WIDTH_M`` each side) and raised by the
   lintel (``LINTEL_HEIGHT_M``) when the doorway has a frame. It lies in the plane of the wall
   face (or frame face) on the camera's side, so the jambs' inner faces lie behind it.
2. Each image pixel whose ray meets that rectangle in front of the camera belongs to the
   doorway's *projection*; the depth of the rectangle there is the ray's depth at the
   intersection.
3. A projected pixel is *visible* when the rendered depth there is at least the rectangle's
   depth less ``depth_tolerance_m`` (nothing nearer stands in front of it), when the renderer saw
   nothing there (depth 0: beyond the far plane), or when its segmentation id is one of the
   doorway's own frame or leaf actors.
4. The label box is the bounding box of the visible pixels. The doorway is *labelled* when
   ``visible / projected >= min_visible_fraction``, enough of the rectangle lies inside the
   image (at least ``min_in_view_width_fraction`` of its width and ``min_in_view_height_fraction``
   of its height: the camera is low, so a near doorway's top is always cut off), and the box is
   at least ``min_box_width_px`` by ``min_box_height_px``, and the camera sees the opening
   face-on enough: at least ``min_plane_distance_m`` in front of its plane and within
   ``max_view_angle_rad`` of its normal (a doorway passed at arm's length or seen edge-on is
   ambiguous even to a person). A doorway that fails but still shows
   at least ``min_difficult_visible_px`` visible pixels is *difficult*: evaluation ignores
   detections on it (PASCAL VOC's rule) and training does not punish them.

A doorway seen through a wall projects onto pixels whose rendered depth is the wall's, nearer
than the opening: none is visible, so it is neither labelled nor difficult.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from shared.params import param
from sim_bridge.layouts.model import FRAME_PROTRUSION_M, FRAME_WIDTH_M, LINTEL_HEIGHT_M, Doorway

LABELLED, DIFFICULT, UNSEEN = "labelled", "difficult", "unseen"


@dataclass(frozen=True)
class LabelParams:
    """When a doorway counts as seen in a frame (module docstring)."""

    depth_tolerance_m: float = param(
        0.1,
        "a projected pixel is occluded when the rendered depth is nearer than the opening "
        "by more than this",
        source="doorway-explorer",
    )
    min_visible_fraction: float = param(
        0.5,
        "least fraction of the in-image projection that must be visible",
        source="doorway-explorer",
    )
    min_in_view_width_fraction: float = param(
        0.8,
        "least fraction of the opening's width that must lie inside the image",
        source="doorway-explorer",
    )
    min_in_view_height_fraction: float = param(
        0.25,
        "least fraction of the opening's height that must lie inside the image",
        source="doorway-explorer",
    )
    min_box_width_px: float = param(10.0, "narrowest labelled box", source="doorway-explorer")
    min_box_height_px: float = param(20.0, "lowest labelled box", source="doorway-explorer")
    min_difficult_visible_px: int = param(
        60,
        "a doorway failing the rule with at least this many visible pixels is difficult",
        source="doorway-explorer",
    )
    view_samples: int = param(
        24,
        "samples per side of the opening used to measure the in-view fractions",
        source="doorway-explorer",
    )
    min_plane_distance_m: float = param(
        0.5,
        "least distance of the camera in front of the opening's plane",
        source="doorway-explorer",
    )
    max_view_angle_rad: float = param(
        1.2,
        "largest angle between the opening's normal and the direction from its centre to the camera",
        source="doorway-explorer",
    )
    near_m: float = param(
        0.05,
        "rectangle points nearer than this count as behind the camera",
        source="sim_bridge CameraParams.near_m",
    )


@dataclass(frozen=True)
class DoorwayLabel:
    """One doorway in one frame."""

    doorway: int  # index into layout.doorways
    status: str  # LABELLED, DIFFICULT or UNSEEN
    box: np.ndarray  # (4,) float32 [x0, y0, x1, y1] pixels of the visible part (zeros if none)
    projected_px: int
    visible_px: int
    in_view_width: float  # fraction of the opening's width inside the image
    in_view_height: float  # fraction of its height inside the image
    plane_distance_m: float = 0.0  # camera in front of the opening's plane
    view_angle_rad: float = 0.0  # between the opening's normal and the line to the camera


def opening_rectangle(
    d: Doorway, camera_xy: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, float, float]:
    """The opening of ``d`` facing a camera at ``camera_xy`` (rule 1).

    Returns ``(centre (3,) world m at floor level, along (3,) unit vector along the wall,
    normal (3,) unit horizontal normal towards the camera, half_width_m, height_m)``.
    """
    along = np.array([math.cos(d.direction_rad), math.sin(d.direction_rad), 0.0])
    normal = np.array([-along[1], along[0], 0.0])
    side = 1.0 if normal[:2] @ (np.asarray(camera_xy, float) - (d.cx, d.cy)) >= 0.0 else -1.0
    framed = d.style != "open"
    face = 0.5 * d.wall_thickness_m + (FRAME_PROTRUSION_M if framed else 0.0)
    centre = np.array([d.cx, d.cy, 0.0]) + side * face * normal
    half = 0.5 * d.width_m + (FRAME_WIDTH_M if framed else 0.0)
    height = d.height_m + (LINTEL_HEIGHT_M if framed else 0.0)
    return centre, along, side * normal, half, height


def pixel_rays(K: np.ndarray, width_px: int, height_px: int) -> np.ndarray:
    """``(H, W, 3)`` float64 camera-frame rays with unit z through every pixel centre."""
    u, v = np.meshgrid(
        np.arange(width_px, dtype=np.float64), np.arange(height_px, dtype=np.float64)
    )
    pix = np.stack([u, v, np.ones_like(u)], axis=-1)
    return pix @ np.linalg.inv(K).T


def _in_view(centre, along, half, height, K, T_world_cam, shape, n, near_m) -> tuple[float, float]:
    """Fractions of the rectangle's width and height inside the image: of an ``n x n`` grid of
    samples, the columns (along the wall) and rows (heights) with a sample in view."""
    s = (np.arange(n) + 0.5) / n
    a, z = np.meshgrid((2.0 * s - 1.0) * half, s * height)
    pts = centre[None] + a.reshape(-1, 1) * along[None]
    pts[:, 2] += z.reshape(-1)
    R, t = T_world_cam[:3, :3], T_world_cam[:3, 3]
    cam = (pts - t) @ R
    z_cam = cam[:, 2]
    front = z_cam > near_m
    uv = cam[:, :2] / np.where(front, z_cam, 1.0)[:, None] @ K[:2, :2].T + K[:2, 2]
    h, w = shape
    inside = (
        front
        & (uv[:, 0] >= -0.5)
        & (uv[:, 0] <= w - 0.5)
        & (uv[:, 1] >= -0.5)
        & (uv[:, 1] <= h - 0.5)
    )
    grid = inside.reshape(n, n)  # rows: heights, columns: positions along the wall
    return float(grid.any(axis=0).mean()), float(grid.any(axis=1).mean())


def _window(
    centre, along, half, height, K, T_world_cam, shape, near_m
) -> tuple[int, int, int, int]:
    """Rows ``r0:r1`` and columns ``c0:c1`` that hold the rectangle's projection: the bounding
    box of its projected corners, or the whole image when a corner lies behind the camera."""
    h, w = shape
    corners = np.array(
        [centre + k * half * along + (0.0, 0.0, z) for k in (-1, 1) for z in (0.0, height)]
    )
    cam = (corners - T_world_cam[:3, 3]) @ T_world_cam[:3, :3]
    if np.any(cam[:, 2] <= near_m):
        return 0, h, 0, w
    uv = cam[:, :2] / cam[:, 2:3] @ K[:2, :2].T + K[:2, 2]
    c0 = max(0, int(np.floor(uv[:, 0].min())) - 1)
    c1 = min(w, int(np.ceil(uv[:, 0].max())) + 2)
    r0 = max(0, int(np.floor(uv[:, 1].min())) - 1)
    r1 = min(h, int(np.ceil(uv[:, 1].max())) + 2)
    return r0, r1, c0, c1


def label_doorway(
    d: Doorway,
    index: int,
    depth_m: np.ndarray,
    seg: np.ndarray,
    own_ids: set[int],
    K: np.ndarray,
    T_world_cam: np.ndarray,
    rays_cam: np.ndarray,
    params: LabelParams,
) -> DoorwayLabel:
    """The label of doorway ``d`` (``index``) in one frame (module rule).

    ``depth_m`` (H, W) float metres along the optical axis, 0 where nothing was seen; ``seg``
    (H, W) int actor ids; ``own_ids`` the doorway's frame and leaf actor ids; ``K`` (3, 3);
    ``T_world_cam`` (4, 4) camera-to-world, OpenCV axes; ``rays_cam`` from :func:`pixel_rays`.
    """
    shape = depth_m.shape
    R, o = T_world_cam[:3, :3], T_world_cam[:3, 3]
    centre, along, normal, half, height = opening_rectangle(d, o[:2])
    zero = np.zeros(4, np.float32)
    fw, fh = _in_view(
        centre, along, half, height, K, T_world_cam, shape, params.view_samples, params.near_m
    )
    if fw == 0.0:
        return DoorwayLabel(index, UNSEEN, zero, 0, 0, 0.0, 0.0)
    r0, r1, c0, c1 = _window(centre, along, half, height, K, T_world_cam, shape, params.near_m)
    if r1 <= r0 or c1 <= c0:
        return DoorwayLabel(index, UNSEEN, zero, 0, 0, fw, fh)
    depth_w = depth_m[r0:r1, c0:c1]
    # Ray r(t) = o + t R ray: t is the depth along the optical axis because rays have unit z.
    rays_w = rays_cam[r0:r1, c0:c1] @ R.T
    denom = rays_w @ normal
    t = np.divide(
        (centre - o) @ normal, denom, out=np.full(depth_w.shape, -1.0), where=np.abs(denom) > 1e-12
    )
    rel = o - centre + t[..., None] * rays_w
    a = rel @ along
    proj = (
        (t > params.near_m) & (np.abs(a) <= half) & (rel[..., 2] >= 0.0) & (rel[..., 2] <= height)
    )
    n_proj = int(proj.sum())
    if n_proj == 0:
        return DoorwayLabel(index, UNSEEN, zero, 0, 0, fw, fh)
    vis = proj & ((depth_w >= t - params.depth_tolerance_m) | (depth_w <= 0.0))
    if own_ids:
        ids = np.fromiter(own_ids, dtype=np.int64, count=len(own_ids))
        vis |= proj & np.isin(seg[r0:r1, c0:c1], ids)
    n_vis = int(vis.sum())
    if n_vis == 0:
        return DoorwayLabel(index, UNSEEN, zero, n_proj, 0, fw, fh)
    rows = r0 + np.flatnonzero(vis.any(axis=1))
    cols = c0 + np.flatnonzero(vis.any(axis=0))
    # Pixel centres are at integers, so a pixel covers [c - 0.5, c + 0.5]; clip to the image.
    box = np.array([cols[0] - 0.5, rows[0] - 0.5, cols[-1] + 0.5, rows[-1] + 0.5], np.float32)
    box = np.clip(box, 0.0, np.array([shape[1] - 1, shape[0] - 1] * 2, np.float32))
    dist = float((o - centre) @ normal)
    horizontal = np.hypot(*(o - centre)[:2])
    angle = float(np.arccos(np.clip(dist / max(horizontal, 1e-9), -1.0, 1.0)))
    ok = (
        dist >= params.min_plane_distance_m
        and angle <= params.max_view_angle_rad
        and n_vis / n_proj >= params.min_visible_fraction
        and fw >= params.min_in_view_width_fraction
        and fh >= params.min_in_view_height_fraction
        and box[2] - box[0] >= params.min_box_width_px
        and box[3] - box[1] >= params.min_box_height_px
    )
    if ok:
        status = LABELLED
    elif n_vis >= params.min_difficult_visible_px:
        status = DIFFICULT
    else:
        status = UNSEEN
    return DoorwayLabel(index, status, box, n_proj, n_vis, fw, fh, dist, angle)


def label_frame(
    doorways: list[Doorway],
    doorway_actor_ids: list[set[int]],
    depth_m: np.ndarray,
    seg: np.ndarray,
    K: np.ndarray,
    T_world_cam: np.ndarray,
    params: LabelParams | None = None,
    rays_cam: np.ndarray | None = None,
) -> list[DoorwayLabel]:
    """Labels of every doorway of a layout in one rendered frame (see :func:`label_doorway`).

    ``doorway_actor_ids[i]`` are doorway ``i``'s frame/leaf segmentation ids (``Scene``'s
    attribute of that name). ``rays_cam`` may be passed to reuse :func:`pixel_rays`.
    """
    params = LabelParams() if params is None else params
    depth_m = np.asarray(depth_m)
    seg = np.asarray(seg)
    if depth_m.ndim != 2 or seg.shape != depth_m.shape:
        raise ValueError(f"depth_m and seg must be (H, W) alike, got {depth_m.shape}, {seg.shape}")
    if len(doorway_actor_ids) != len(doorways):
        raise ValueError(f"{len(doorways)} doorways but {len(doorway_actor_ids)} actor id sets")
    K = np.asarray(K, np.float64)
    T = np.asarray(T_world_cam, np.float64)
    if K.shape != (3, 3) or T.shape != (4, 4):
        raise ValueError(f"K must be (3, 3) and T_world_cam (4, 4), got {K.shape}, {T.shape}")
    if rays_cam is None:
        rays_cam = pixel_rays(K, depth_m.shape[1], depth_m.shape[0])
    return [
        label_doorway(d, i, depth_m, seg, doorway_actor_ids[i], K, T, rays_cam, params)
        for i, d in enumerate(doorways)
    ]


def boxes_of(labels: list[DoorwayLabel]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(boxes (N, 4) float32, difficult (N,) bool, doorway (N,) int32)`` of the labelled and
    difficult doorways, in doorway order."""
    kept = [lb for lb in labels if lb.status != UNSEEN]
    boxes = np.array([lb.box for lb in kept], np.float32).reshape(-1, 4)
    difficult = np.array([lb.status == DIFFICULT for lb in kept], bool)
    index = np.array([lb.doorway for lb in kept], np.int32)
    return boxes, difficult, index
