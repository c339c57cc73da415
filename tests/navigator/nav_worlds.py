"""Hand-made maps and a kinematic unicycle for the navigator tests."""

from __future__ import annotations

import numpy as np

from services.navigator.navigator import Navigator, NavOutput
from shared.grid import GridSpec

RES_M = 0.05


def room(width_m: float, height_m: float) -> tuple[np.ndarray, GridSpec]:
    """Free rectangle with one-cell occupied walls on its border, origin at (0, 0)."""
    spec = GridSpec((0.0, 0.0), RES_M, (round(height_m / RES_M), round(width_m / RES_M)))
    occ = np.zeros(spec.shape, dtype=np.int8)
    occ[0, :] = occ[-1, :] = occ[:, 0] = occ[:, -1] = 100
    return occ, spec


def box(occ: np.ndarray, spec: GridSpec, x0: float, y0: float, x1: float, y1: float) -> None:
    """Mark the world rectangle [x0, x1] x [y0, y1] occupied."""
    (r0, c0), (r1, c1) = spec.world_to_cell(np.array([[x0, y0], [x1, y1]]))
    occ[max(r0, 0) : r1 + 1, max(c0, 0) : c1 + 1] = 100


def closed_room() -> tuple[np.ndarray, GridSpec]:
    """A 6 x 6 m room holding a closed 2 x 2 m room (walls 0.2 m thick) around (4.5, 4.5)."""
    occ, spec = room(6.0, 6.0)
    for x0, y0, x1, y1 in [
        (3.5, 3.5, 5.5, 3.7),
        (3.5, 3.5, 3.7, 5.5),
        (3.5, 5.3, 5.5, 5.5),
        (5.3, 3.5, 5.5, 5.5),
    ]:
        box(occ, spec, x0, y0, x1, y1)
    return occ, spec


def clearance_m(occ: np.ndarray, spec: GridSpec, xy: np.ndarray) -> float:
    """Distance from ``xy`` to the nearest occupied cell centre."""
    rr, cc = np.nonzero(occ >= 65)
    centres = spec.cell_to_world(np.stack([rr, cc], axis=1))
    return float(np.min(np.hypot(*(centres - xy).T)))


def drive(
    nav: Navigator,
    pose: np.ndarray,
    occ_at,
    spec: GridSpec,
    t_end_s: float,
    dt_s: float = 0.1,
    on_tick=None,
) -> tuple[list[NavOutput], np.ndarray]:
    """Run the navigator on a unicycle until its goal ends or ``t_end_s``.

    ``occ_at(t)`` gives the occupancy map at time t. Returns the outputs and the poses
    ``(T, 3)`` visited.
    """
    pose = np.asarray(pose, dtype=np.float64).copy()
    outs, poses = [], [pose.copy()]
    t = 0.0
    while t <= t_end_s:
        out = nav.tick(t, pose, occ_at(t), spec)
        outs.append(out)
        if on_tick is not None:
            on_tick(t, pose, out)
        if out.status["state"] in ("succeeded", "aborted", "canceled"):
            break
        v = float(np.clip(out.cmd_v, -0.26, 0.26))
        w = float(np.clip(out.cmd_w, -1.82, 1.82))
        pose[0] += v * np.cos(pose[2]) * dt_s
        pose[1] += v * np.sin(pose[2]) * dt_s
        pose[2] = (pose[2] + w * dt_s + np.pi) % (2 * np.pi) - np.pi
        poses.append(pose.copy())
        t = round(t + dt_s, 9)
    return outs, np.array(poses)
