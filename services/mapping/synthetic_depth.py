"""Synthetic depth images for tests and the benchmark: a pinhole camera over a flat floor.

The scene is the floor plane ``z = 0`` plus axis-aligned boxes; every pixel's ray is cast
analytically (slab test), no renderer. Conventions as ``sim_bridge.sensors``: OpenCV intrinsics
and optical axes, depth in metres along the optical axis, 0 where nothing is hit within
``far_m``.
"""

from __future__ import annotations

import math

import numpy as np

from shared.pose import se3_from_planar

# Robot (x forward, y left, z up) to OpenCV camera axes (x right, y down, z forward), as the sim.
R_MOUNT_CV = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def pinhole_K(width_px: int = 320, height_px: int = 240, hfov_rad: float = 1.047) -> np.ndarray:
    """``(3, 3)`` float64 intrinsics with square pixels and a centred principal point."""
    fx = 0.5 * width_px / math.tan(0.5 * hfov_rad)
    return np.array([[fx, 0.0, 0.5 * (width_px - 1)], [0.0, fx, 0.5 * (height_px - 1)], [0.0, 0.0, 1.0]])


def camera_pose(x_m: float, y_m: float, yaw_rad: float, height_m: float = 0.2,
                pitch_down_rad: float = 0.0) -> np.ndarray:
    """``(4, 4)`` camera-to-world of a forward-looking camera at ``height_m``, tilted down by
    ``pitch_down_rad``."""
    t = se3_from_planar(x_m, y_m, yaw_rad, height_m)
    c, s = math.cos(pitch_down_rad), math.sin(pitch_down_rad)
    pitch = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])  # about the robot's y axis
    t[:3, :3] = t[:3, :3] @ pitch @ R_MOUNT_CV
    return t


def render_depth(K: np.ndarray, T_world_cam: np.ndarray, shape_hw: tuple[int, int],
                 boxes: list[tuple[float, float, float, float, float, float]] = (),
                 floor: bool = True, far_m: float = 10.0) -> np.ndarray:
    """``(H, W)`` float32 depth of the floor and ``boxes`` ``(xmin, ymin, zmin, xmax, ymax, zmax)``
    (metres, world axes) seen through ``K`` from ``T_world_cam``."""
    h, w = shape_hw
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    rays_cam = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)
    d = rays_cam @ T_world_cam[:3, :3].T  # world direction per unit of depth
    o = T_world_cam[:3, 3]
    best = np.full((h, w), np.inf)
    if floor:
        with np.errstate(divide="ignore", invalid="ignore"):
            t = -o[2] / d[..., 2]
        best = np.where((t > 0.0) & np.isfinite(t), t, best)
    for box in boxes:
        lo, hi = np.array(box[:3]), np.array(box[3:])
        with np.errstate(divide="ignore", invalid="ignore"):
            t0 = (lo - o) / d
            t1 = (hi - o) / d
        tmin = np.nanmax(np.minimum(t0, t1), axis=-1)
        tmax = np.nanmin(np.maximum(t0, t1), axis=-1)
        ok = (tmax >= tmin) & (tmin > 0.0)
        best = np.where(ok & (tmin < best), tmin, best)
    best[best > far_m] = 0.0
    return best.astype(np.float32)
