"""Analytic depth images of a wall with one doorway, for tests and the benchmark.

The scene is exact geometry ray-cast per pixel (no renderer): a floor at z = 0, an infinitely
long wall slab of given thickness with a rectangular opening, and a far wall parallel to it
behind the opening. It gives ground truth for the geometry gate and the position core without
the simulator.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class DoorwayScene:
    """A wall with an opening; the opening's centre ``(cx_m, cy_m)`` lies on the wall's centre
    line, the wall runs along ``direction_rad``."""

    cx_m: float
    cy_m: float
    direction_rad: float
    width_m: float = 1.0
    height_m: float = 2.0
    thickness_m: float = 0.12
    wall_height_m: float = 2.5
    far_wall_offset_m: float = 3.0

    def axes(self) -> tuple[np.ndarray, np.ndarray]:
        """Unit vectors (along the wall, wall normal) in the world xy plane."""
        a = np.array([np.cos(self.direction_rad), np.sin(self.direction_rad)])
        return a, np.array([-a[1], a[0]])


def render_depth(
    scene: DoorwayScene,
    K: np.ndarray,
    T_world_cam: np.ndarray,
    shape: tuple[int, int],
    max_depth_m: float = 10.0,
    noise_sigma_m: float = 0.0,
    rng: np.random.Generator | None = None,
) -> np.ndarray:
    """``(H, W)`` float32 depth along the camera z axis in metres, 0 where nothing is hit
    within ``max_depth_m``; optional Gaussian noise (needs ``rng``)."""
    h, w = shape
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    rays_cam = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)
    d = rays_cam.reshape(-1, 3) @ T_world_cam[:3, :3].T  # world direction per unit camera z
    o = T_world_cam[:3, 3]
    a, n = scene.axes()
    c = np.array([scene.cx_m, scene.cy_m])
    l0, s0 = float((o[:2] - c) @ a), float((o[:2] - c) @ n)
    dl, ds, dz = d[:, :2] @ a, d[:, :2] @ n, d[:, 2]
    z0 = float(o[2])
    half_t, half_w = 0.5 * scene.thickness_m, 0.5 * scene.width_m
    t_hit = np.full(d.shape[0], np.inf)

    def consider(t: np.ndarray, ok: np.ndarray) -> None:
        ok &= np.isfinite(t) & (t > 1e-9)
        np.minimum(t_hit, np.where(ok, t, np.inf), out=t_hit)

    def at(t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return l0 + t * dl, s0 + t * ds, z0 + t * dz

    eps = 1e-9
    with np.errstate(divide="ignore", invalid="ignore"):
        t = -z0 / dz
        consider(t, dz < 0)
        for s_face in (-half_t, half_t):
            t = (s_face - s0) / ds
            lt, _, zt = at(t)
            in_hole = (np.abs(lt) < half_w) & (zt < scene.height_m)
            consider(t, ~in_hole & (zt >= 0) & (zt <= scene.wall_height_m))
        for l_face in (-half_w, half_w):
            t = (l_face - l0) / dl
            _, st, zt = at(t)
            consider(t, (np.abs(st) <= half_t + eps) & (zt >= 0) & (zt < scene.height_m))
        t = (scene.height_m - z0) / dz
        lt, st, _ = at(t)
        consider(t, (np.abs(st) <= half_t + eps) & (np.abs(lt) <= half_w))
        far_s = -(np.sign(s0) or 1.0) * scene.far_wall_offset_m
        t = (far_s - s0) / ds
        _, _, zt = at(t)
        consider(t, (zt >= 0) & (zt <= scene.wall_height_m))
    depth = t_hit.reshape(h, w)
    if noise_sigma_m > 0:
        if rng is None:
            raise ValueError("noise_sigma_m > 0 needs an rng (numpy.random.Generator)")
        depth = depth + rng.normal(0.0, noise_sigma_m, depth.shape)
    depth = np.where(np.isfinite(depth) & (depth <= max_depth_m) & (depth > 0), depth, 0.0)
    return depth.astype(np.float32)


def doorway_box(
    scene: DoorwayScene, K: np.ndarray, T_world_cam: np.ndarray, shape: tuple[int, int]
) -> np.ndarray:
    """``(4,)`` float32 box ``[x0, y0, x1, y1]`` in pixels bounding the projected front-face
    opening (the face towards the camera), clipped to the image; what an ideal detector reports."""
    a, n = scene.axes()
    c = np.array([scene.cx_m, scene.cy_m])
    o = T_world_cam[:3, 3]
    side = np.sign(float((o[:2] - c) @ n)) or 1.0
    face = c + side * 0.5 * scene.thickness_m * n
    corners = np.array(
        [
            [*(face + sl * 0.5 * scene.width_m * a), z]
            for sl in (-1.0, 1.0)
            for z in (0.0, scene.height_m)
        ]
    )
    cam = (corners - o) @ T_world_cam[:3, :3]
    if np.any(cam[:, 2] <= 0):
        raise ValueError("doorway corners behind the camera: choose a pose facing the doorway")
    u = K[0, 0] * cam[:, 0] / cam[:, 2] + K[0, 2]
    v = K[1, 1] * cam[:, 1] / cam[:, 2] + K[1, 2]
    h, w = shape
    box = [np.clip(u.min(), 0, w - 1), np.clip(v.min(), 0, h - 1),
           np.clip(u.max(), 0, w - 1), np.clip(v.max(), 0, h - 1)]
    return np.array(box, dtype=np.float32)
