"""Pinhole camera conventions shared by the perception cores.

OpenCV conventions throughout: camera axes x right, y down, z forward; pixel ``(u, v)`` =
(column, row) with integer values at pixel centres; ``K = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]``;
depth ``z`` in metres along the camera z axis. ``T_world_cam`` (4, 4) float64 maps camera
coordinates to the REP-103 world frame (x forward, y left, z up).
"""

from __future__ import annotations

import numpy as np


def intrinsics_from_hfov(width_px: int, height_px: int, hfov_rad: float) -> np.ndarray:
    """``(3, 3)`` float64 K of a square-pixel camera with the principal point at the centre."""
    if width_px <= 0 or height_px <= 0 or not 0.0 < hfov_rad < np.pi:
        raise ValueError(
            f"camera needs positive size and 0 < hfov < pi, got {width_px}x{height_px}, {hfov_rad}"
        )
    f = 0.5 * width_px / np.tan(0.5 * hfov_rad)
    return np.array(
        [[f, 0.0, 0.5 * (width_px - 1)], [0.0, f, 0.5 * (height_px - 1)], [0.0, 0.0, 1.0]]
    )


def camera_to_world(
    x_m: float, y_m: float, yaw_rad: float, height_m: float, pitch_rad: float = 0.0
) -> np.ndarray:
    """``(4, 4)`` float64 T_world_cam of a camera at planar pose ``(x, y, yaw)`` and height.

    ``pitch_rad`` > 0 tilts the optical axis down. With zero pitch the optical axis is the
    robot's heading, camera x points to the robot's right and camera y straight down.
    """
    cy, sy = np.cos(yaw_rad), np.sin(yaw_rad)
    cp, sp = np.cos(pitch_rad), np.sin(pitch_rad)
    forward = np.array([cy * cp, sy * cp, -sp])
    right = np.array([sy, -cy, 0.0])
    down = np.cross(forward, right)
    t = np.eye(4)
    t[:3, 0], t[:3, 1], t[:3, 2] = right, down, forward
    t[:3, 3] = (x_m, y_m, height_m)
    return t


def check_frame(depth_m: np.ndarray, K: np.ndarray, T_world_cam: np.ndarray) -> None:
    """Raise ValueError naming the first malformed input of a camera frame."""
    if not isinstance(depth_m, np.ndarray) or depth_m.ndim != 2 or depth_m.size == 0:
        raise ValueError(f"depth_m must be a non-empty (H, W) array, got {_shape(depth_m)}")
    if not np.issubdtype(depth_m.dtype, np.floating):
        raise ValueError(f"depth_m must be floating point metres, got dtype {depth_m.dtype}")
    K = np.asarray(K)
    if K.shape != (3, 3) or not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise ValueError(f"K must be a finite (3, 3) intrinsics matrix with fx, fy > 0, got {K!r}")
    T = np.asarray(T_world_cam)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise ValueError(f"T_world_cam must be a finite (4, 4) transform, got {_shape(T)}")
    R = T[:3, :3]
    if np.abs(R.T @ R - np.eye(3)).max() > 1e-6:
        raise ValueError("T_world_cam rotation block is not orthonormal")


def _shape(a: object) -> str:
    return str(getattr(a, "shape", type(a).__name__))
