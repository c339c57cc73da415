"""The end points of a planar lidar scan in the scanner's frame.

Readings follow ``sensor_msgs/LaserScan`` and REP 117 as ``sim_bridge.sensors`` produces them:
``+inf`` (no return within range), ``-inf`` (closer than the minimum range) and NaN carry no
end point, and neither does a finite reading outside ``[range_min_m, range_max_m)``: only a
surface the beam hit places a point, which is all that scan matching against walls can use.
"""

from __future__ import annotations

import math

import numpy as np


def check_scan(ranges: np.ndarray, angles_rad: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``ranges`` and ``angles_rad`` as float64 ``(B,)`` arrays of one length, or a one-line
    ValueError; the angles must be finite, the ranges may hold the REP 117 codes."""
    r = np.asarray(ranges, dtype=np.float64)
    a = np.asarray(angles_rad, dtype=np.float64)
    if r.ndim != 1 or a.shape != r.shape:
        raise ValueError(f"ranges and angles_rad must be 1-D of one length, got {r.shape} and {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError("angles_rad must be finite")
    return r, a


def scan_points(ranges: np.ndarray, angles_rad: np.ndarray, range_min_m: float,
                range_max_m: float) -> np.ndarray:
    """``(n, 2)`` float64 end points (metres, scanner frame: x forward, y left) of the beams
    whose reading ``r`` satisfies ``range_min_m <= r < range_max_m``; ``ranges`` ``(B,)``
    float32/64 metres, beam i along ``angles_rad[i]`` (``(B,)``, counter-clockwise from x).
    Points keep the beams' order."""
    r, a = check_scan(ranges, angles_rad)
    if not (math.isfinite(range_max_m) and 0.0 <= range_min_m < range_max_m):
        raise ValueError(f"need 0 <= range_min_m < range_max_m (finite), got {range_min_m}, {range_max_m}")
    with np.errstate(invalid="ignore"):
        hit = (r >= range_min_m) & (r < range_max_m)  # NaN and +-inf compare False or fail here
    r, a = r[hit], a[hit]
    return np.column_stack([r * np.cos(a), r * np.sin(a)])
