"""Planar pose math in the world frame (REP-103: x forward, y left, yaw counter-clockwise)."""

from __future__ import annotations

import numpy as np


def wrap_angle(a: np.ndarray | float) -> np.ndarray | float:
    """Angle(s) in radians wrapped to ``[-pi, pi)``."""
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi if isinstance(a, np.ndarray) else (a + np.pi) % (2 * np.pi) - np.pi


def yaw_matrix(yaw_rad: float) -> np.ndarray:
    """``(2, 2)`` rotation matrix for a yaw angle."""
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    return np.array([[c, -s], [s, c]])


def se3_from_planar(x_m: float, y_m: float, yaw_rad: float, z_m: float = 0.0) -> np.ndarray:
    """``(4, 4)`` homogeneous transform of a planar pose lifted to height ``z_m``."""
    t = np.eye(4)
    t[:2, :2] = yaw_matrix(yaw_rad)
    t[:3, 3] = (x_m, y_m, z_m)
    return t


def camera_on_pose(T_world_cam: np.ndarray, true_xyyaw: np.ndarray, pose_xyyaw: np.ndarray) -> np.ndarray:
    """``(4, 4)`` camera-to-map transform with the robot at ``pose_xyyaw`` (the pose a stage
    works with: the odometry's, or the SLAM estimate).

    ``T_world_cam`` is the camera pose the sim rendered from (true robot pose ``true_xyyaw``);
    the camera's mount on the robot, ``inv(T_world_base) T_world_cam``, is carried over to
    ``pose_xyyaw``, as TF's map -> base -> camera chain would. Identical to ``T_world_cam``
    when the two poses are equal.
    """
    T = np.asarray(T_world_cam, dtype=np.float64)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise ValueError(f"T_world_cam must be a finite (4, 4) transform, got shape {T.shape}")
    true, pose = (np.asarray(p, dtype=np.float64) for p in (true_xyyaw, pose_xyyaw))
    for name, p in (("true_xyyaw", true), ("pose_xyyaw", pose)):
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            raise ValueError(f"{name} must be 3 finite numbers, got {p!r}")
    if np.array_equal(true, pose):
        return T
    return se3_from_planar(*pose) @ np.linalg.inv(se3_from_planar(*true)) @ T
