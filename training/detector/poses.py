"""Camera poses for training and evaluation renders: free reachable cells, varied headings.

A share of the poses is *aimed*: the robot stands on a reachable cell at a chosen distance from
a doorway, preferably with a clear line of sight to its centre on the ground-truth grid, and
looks towards it with some heading noise, so that doorways appear often and at every place in
the image. The rest are uniform over the reachable area with uniform headings (mostly walls,
furniture and door-like distractors: the negatives).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from shared.params import param
from sim_bridge.layouts.ground_truth import GroundTruth
from sim_bridge.layouts.model import Layout


@dataclass(frozen=True)
class PoseParams:
    """How render poses are drawn."""

    aimed_fraction: float = param(
        0.5, "share of poses aimed at a doorway", source="doorway-explorer"
    )
    aim_distance_m: tuple[float, float] = param(
        (0.8, 6.0),
        "distance range from an aimed pose to its doorway centre",
        source="doorway-explorer",
    )
    aim_heading_sigma_rad: float = param(
        0.3,
        "heading noise of an aimed pose around the bearing of the doorway",
        source="doorway-explorer",
    )
    line_of_sight_tries: int = param(
        24,
        "candidate cells tried for a clear line of sight before one without is taken",
        source="doorway-explorer",
    )


def line_of_sight(
    gt: GroundTruth, a_xy: np.ndarray, b_xy: np.ndarray, stop_short_m: float = 0.3
) -> np.ndarray:
    """``(K,)`` bool: whether the segments from ``a_xy`` (K, 2) to ``b_xy`` (2,) metres cross no
    occupied ground-truth cell, ignoring the last ``stop_short_m`` before ``b`` (the jambs)."""
    a = np.asarray(a_xy, np.float64).reshape(-1, 2)
    b = np.asarray(b_xy, np.float64).reshape(2)
    length = np.linalg.norm(b - a, axis=1)
    step = 0.5 * gt.spec.resolution_m
    n = max(2, int(np.ceil(length.max() / step)) + 1)
    s = np.linspace(0.0, 1.0, n)[None, :, None]
    pts = a[:, None, :] + s * (b - a)[:, None, :]
    near_end = (1.0 - s[..., 0]) * length[:, None] < stop_short_m
    rc = gt.spec.world_to_cell(pts.reshape(-1, 2)).reshape(len(a), n, 2)
    inside = gt.spec.inside(rc.reshape(-1, 2)).reshape(len(a), n)
    rr = np.clip(rc[..., 0], 0, gt.spec.rows - 1)
    cc = np.clip(rc[..., 1], 0, gt.spec.cols - 1)
    blocked = inside & gt.occupied[rr, cc] & ~near_end
    return ~blocked.any(axis=1)


def sample_poses(
    layout: Layout,
    gt: GroundTruth,
    n: int,
    rng: np.random.Generator,
    params: PoseParams | None = None,
) -> np.ndarray:
    """``(n, 3)`` float64 robot poses ``(x_m, y_m, yaw_rad)`` on reachable cells of ``gt``.

    Aimed poses (share ``aimed_fraction``) need a doorway with reachable cells in the distance
    range; with none the pose is drawn uniformly instead.
    """
    params = PoseParams() if params is None else params
    if n < 0:
        raise ValueError(f"pose count must be >= 0, got {n}")
    cells = np.argwhere(gt.reachable)
    if len(cells) == 0:
        raise ValueError(f"layout {layout.name!r} has no reachable cell to place the camera on")
    xy_all = gt.spec.cell_to_world(cells)
    res = gt.spec.resolution_m
    lo, hi = params.aim_distance_m
    out = np.zeros((n, 3))
    aimed = rng.random(n) < params.aimed_fraction if layout.doorways else np.zeros(n, bool)
    for i in range(n):
        if aimed[i]:
            d = layout.doorways[int(rng.integers(len(layout.doorways)))]
            centre = np.array([d.cx, d.cy])
            dist = np.linalg.norm(xy_all - centre, axis=1)
            cand = np.flatnonzero((dist >= lo) & (dist <= hi))
            if len(cand):
                pick = cand[
                    rng.integers(len(cand), size=min(len(cand), params.line_of_sight_tries))
                ]
                clear = line_of_sight(gt, xy_all[pick], centre)
                j = pick[int(np.argmax(clear))] if clear.any() else pick[0]
                xy = xy_all[j] + rng.uniform(-0.5 * res, 0.5 * res, 2)
                bearing = math.atan2(centre[1] - xy[1], centre[0] - xy[0])
                out[i] = (xy[0], xy[1], bearing + rng.normal(0.0, params.aim_heading_sigma_rad))
                continue
        j = int(rng.integers(len(cells)))
        xy = xy_all[j] + rng.uniform(-0.5 * res, 0.5 * res, 2)
        out[i] = (xy[0], xy[1], rng.uniform(-math.pi, math.pi))
    out[:, 2] = (out[:, 2] + math.pi) % (2.0 * math.pi) - math.pi
    return out
