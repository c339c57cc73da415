"""A synthetic world for the SLAM tests and bench: wall segments, an analytic lidar and a loop
drive, no simulator.

The world is a ring corridor (a 12 x 9 m room around a 7 x 4 m block, corridors 2.5 m wide)
with cabinets, niches and pillars along the walls, so that no stretch of corridor looks like
the next and every scan pins the pose along the corridor as well as across it. Every beam is
intersected with every segment at once in numpy (no loop over beams).
"""

from __future__ import annotations

import math

import numpy as np

from shared.pose import wrap_angle

# Corridor centre lines of the ring, which the loop drive follows: (xmin, ymin, xmax, ymax).
RING_CENTRE_LINE_M = (1.25, 1.25, 10.75, 7.75)


def box_segments(boxes_m: np.ndarray) -> np.ndarray:
    """``(4k, 4)`` float64 segments ``(x0, y0, x1, y1)`` of the outlines of the axis-aligned
    ``boxes_m`` ``(k, 4)`` ``(xmin, ymin, xmax, ymax)`` metres."""
    b = np.asarray(boxes_m, dtype=np.float64).reshape(-1, 4)
    x0, y0, x1, y1 = b.T
    return np.concatenate([np.column_stack(s) for s in (
        (x0, y0, x1, y0), (x1, y0, x1, y1), (x1, y1, x0, y1), (x0, y1, x0, y0))])


def ring_world() -> np.ndarray:
    """``(S, 4)`` float64 wall segments of the ring corridor world (module docstring)."""
    rooms = box_segments([[0.0, 0.0, 12.0, 9.0], [2.5, 2.5, 9.5, 6.5]])
    furniture = box_segments([
        [3.0, 0.0, 3.6, 0.4], [6.5, 2.1, 6.8, 2.5], [8.2, 0.0, 8.5, 0.6], [5.0, 0.6, 5.2, 0.8],
        [11.5, 3.0, 12.0, 3.5], [9.5, 5.5, 9.9, 5.8], [11.4, 6.0, 11.6, 6.2],
        [4.0, 8.6, 4.8, 9.0], [7.0, 6.5, 7.4, 6.9], [6.0, 8.4, 6.2, 8.6],
        [0.0, 4.0, 0.5, 4.4], [2.1, 5.0, 2.5, 5.6], [0.5, 7.9, 0.7, 8.1],
    ])
    return np.concatenate([rooms, furniture])


def ray_cast(segments_m: np.ndarray, pose_xyyaw: np.ndarray, angles_rad: np.ndarray) -> np.ndarray:
    """``(B,)`` float64 distance in metres from ``pose_xyyaw`` ``(3,)`` along each beam
    ``pose yaw + angles_rad`` ``(B,)`` to the nearest of ``segments_m`` ``(S, 4)``; ``inf``
    where a beam hits none."""
    seg = np.asarray(segments_m, dtype=np.float64)
    x, y, yaw = (float(v) for v in pose_xyyaw)
    a = yaw + np.asarray(angles_rad, dtype=np.float64)
    dx, dy = np.cos(a)[:, None], np.sin(a)[:, None]
    ex, ey = (seg[:, 2] - seg[:, 0])[None, :], (seg[:, 3] - seg[:, 1])[None, :]
    ax, ay = (seg[:, 0] - x)[None, :], (seg[:, 1] - y)[None, :]
    # Ray o + t d meets segment a + u e where t = (a x e) / (d x e), u = (a x d) / (d x e).
    denom = dx * ey - dy * ex
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (ax * ey - ay * ex) / denom
        u = (ax * dy - ay * dx) / denom
    hit = (np.abs(denom) > 1e-12) & (t > 0.0) & (u >= 0.0) & (u <= 1.0)
    return np.where(hit, t, np.inf).min(axis=1)


def segment_points(segments_m: np.ndarray, spacing_m: float) -> np.ndarray:
    """``(m, 2)`` float64 points along every segment, at most ``spacing_m`` apart, ends
    included (a map of the world's walls, to rasterise)."""
    seg = np.asarray(segments_m, dtype=np.float64)
    length = np.hypot(seg[:, 2] - seg[:, 0], seg[:, 3] - seg[:, 1])
    n = np.maximum(np.ceil(length / spacing_m).astype(np.int64), 1) + 1
    which = np.repeat(np.arange(len(seg)), n)
    t = (np.arange(n.sum()) - np.repeat(np.cumsum(n) - n, n)) / np.repeat(n - 1, n)
    s = seg[which]
    return np.column_stack([s[:, 0] + t * (s[:, 2] - s[:, 0]), s[:, 1] + t * (s[:, 3] - s[:, 1])])


def ring_loop_poses(ticks: int, speed_mps: float = 0.22, tick_s: float = 0.1,
                    corner_radius_m: float = 0.8) -> np.ndarray:
    """``(ticks, 3)`` float64 true poses (m, m, rad) of a robot driving the ring's corridor
    centre lines counter-clockwise at ``speed_mps``, one pose per ``tick_s``, rounding each
    corner on an arc of ``corner_radius_m``; it starts at the bottom corridor's left end
    heading +x and laps the ring (about 31 m) as often as ``ticks`` lasts."""
    if ticks < 1 or not (speed_mps > 0.0 and tick_s > 0.0):
        raise ValueError(f"need ticks >= 1 and positive speed and tick, got {ticks}, {speed_mps}, {tick_s}")
    x0, y0, x1, y1 = RING_CENTRE_LINE_M
    r = corner_radius_m
    # Arc centres in driving order, with the heading entering each corner.
    corners = [((x1 - r, y0 + r), 0.0), ((x1 - r, y1 - r), 0.5 * math.pi),
               ((x0 + r, y1 - r), math.pi), ((x0 + r, y0 + r), 1.5 * math.pi)]
    pieces, start = [], np.array([x0 + r, y0])
    phi = np.linspace(0.0, 0.5 * math.pi, 200)
    for (cx, cy), heading in corners:
        arc_start = np.array([cx + r * math.sin(heading), cy - r * math.cos(heading)])
        line = np.linspace(0.0, 1.0, 400)[:-1, None]
        pieces.append(np.column_stack([start + line * (arc_start - start), np.full(len(line), heading)]))
        ang = heading - 0.5 * math.pi + phi[:-1]
        pieces.append(np.column_stack([cx + r * np.cos(ang), cy + r * np.sin(ang), heading + phi[:-1]]))
        start = np.array([cx + r * math.cos(heading + 0.0), cy + r * math.sin(heading)])
    dense = np.concatenate(pieces + [np.array([[x0 + r, y0, 2.0 * math.pi]])])
    seg = np.hypot(np.diff(dense[:, 0]), np.diff(dense[:, 1]))
    along = np.concatenate([[0.0], np.cumsum(seg)])
    s = (speed_mps * tick_s * np.arange(ticks)) % along[-1]
    poses = np.column_stack([np.interp(s, along, dense[:, c]) for c in range(3)])
    poses[:, 2] = wrap_angle(poses[:, 2])
    return poses
