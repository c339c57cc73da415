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
