"""Navigator benchmark: ``python -m services.navigator.bench``.

On a seeded 400 x 400 house-like map (rooms off a grid of walls with doorways, furniture boxes,
an unexplored band) it times the costmap build, a global plan across the whole map, a short
plan (a typical frontier goal a few metres away), and one Regulated Pure Pursuit step along
the long plan. Prints a table, then one JSON line of medians in milliseconds.
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np

from shared.bench import measure_ms
from shared.grid import GridSpec

from .costmap import CostmapParams, build_layers
from .planner import PlannerParams, plan
from .pure_pursuit import RegulatedPurePursuit, RppParams

RES_M = 0.05
SIZE = 400


def house(rng: np.random.Generator) -> tuple[np.ndarray, GridSpec]:
    """Occupancy of a 20 m x 20 m house: 4 x 4 rooms with doorways, boxes, unknown band."""
    spec = GridSpec((0.0, 0.0), RES_M, (SIZE, SIZE))
    occ = np.zeros(spec.shape, dtype=np.int8)
    room = SIZE // 4
    for k in range(5):
        w = min(k * room, SIZE - 3)
        occ[w : w + 3, :] = 100
        occ[:, w : w + 3] = 100
    door = int(0.9 / RES_M)
    for i in range(4):
        for j in range(1, 4):
            at = i * room + int(rng.integers(5, room - door - 5))
            occ[at : at + door, j * room : j * room + 3] = 0  # doorway in a vertical wall
            at = i * room + int(rng.integers(5, room - door - 5))
            occ[j * room : j * room + 3, at : at + door] = 0  # doorway in a horizontal wall
    for _ in range(40):
        r, c = rng.integers(10, SIZE - 20, 2)
        h, w = rng.integers(4, 14, 2)
        occ[r : r + h, c : c + w] = 100
    occ[:, 3 * room + 10 : 3 * room + 30] = -1  # not yet explored
    return occ, spec


def _time_ms(fn, repeats: int) -> tuple[float, float]:
    """(median, fastest) milliseconds of ``repeats`` calls."""
    t = measure_ms(fn, repeats, warmup=0)
    return t.median_ms, t.min_ms


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=30)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    rng = np.random.default_rng(args.seed)
    occ, spec = house(rng)
    cparams, pparams = CostmapParams(), PlannerParams()

    costmap_ms = _time_ms(lambda: build_layers(occ, RES_M, cparams), args.repeats)
    layers = build_layers(occ, RES_M, cparams)

    free = np.argwhere(np.isfinite(layers.cost))
    start = free[np.argmin(free.sum(axis=1))]  # corner room
    goal = free[np.argmax(free.sum(axis=1))]  # opposite corner room
    long_plan = plan(layers.cost, start, goal, pparams, spec)
    if not long_plan.found:
        raise RuntimeError(f"benchmark map has no path from {start} to {goal}: {long_plan.status}")
    plan_ms = _time_ms(lambda: plan(layers.cost, start, goal, pparams, spec), args.repeats)
    near = free[np.argmin(np.abs(np.hypot(*(free - start).T) * RES_M - 3.0))]
    short_ms = _time_ms(lambda: plan(layers.cost, start, near, pparams, spec), args.repeats)

    # Controller steps along the long plan, as the robot would meet them, slightly off the path.
    ctrl = RegulatedPurePursuit(RppParams(), cparams)
    path = long_plan.path_xy
    heading = np.arctan2(*np.diff(path, axis=0).T[::-1])
    poses = np.column_stack([path[:-1, 0] + 0.03, path[:-1, 1] - 0.02, heading + 0.1])
    times = []
    while len(times) < max(args.repeats * 20, 200):
        ctrl.set_path(path)
        for pose in poses[::5]:
            t0 = time.perf_counter()
            ctrl.compute(pose, (0.2, 0.0), layers, spec, 0.1)
            times.append(time.perf_counter() - t0)
    step_ms = float(np.median(times) * 1e3), float(np.min(times) * 1e3)

    rows = [
        ("costmap build (inflation + costs)", costmap_ms),
        (f"plan across the map ({long_plan.length_m:.1f} m)", plan_ms),
        ("global plan to a goal 3 m away", short_ms),
        ("controller step (RPP + collision check)", step_ms),
    ]
    print(f"navigator bench on a {spec.rows} x {spec.cols} grid, medians")
    # Timings on a shared machine depend on its load: print it beside them.
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs")
    print(f"{'stage':<46}{'median ms':>10}{'min ms':>10}")
    for name, (median, best) in rows:
        print(f"{name:<46}{median:>10.3f}{best:>10.3f}")
    figures = {
        "costmap_build_ms": round(costmap_ms[0], 3),
        "plan_ms": round(plan_ms[0], 3),
        "plan_short_ms": round(short_ms[0], 3),
        "controller_step_ms": round(step_ms[0], 3),
    }
    print(json.dumps(figures))
    return figures


if __name__ == "__main__":
    main()
