"""Navigator benchmark: ``python -m services.navigator.bench``.

On a seeded 400 x 400 house-like map (rooms off a grid of walls with doorways, furniture boxes,
an unexplored band) it times the costmap build, a global plan across the whole map, a short
plan (a typical frontier goal a few metres away), and one Regulated Pure Pursuit step along
the long plan. Prints the report of :func:`shared.bench.print_report`: medians in milliseconds.
"""

from __future__ import annotations

import time

import numpy as np

from shared.bench import measure_ms, print_report, seeded_args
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


def main(argv: list[str] | None = None) -> dict:
    args, rng = seeded_args(__doc__, argv, repeats=30)
    occ, spec = house(rng)
    cparams, pparams = CostmapParams(), PlannerParams()

    costmap_ms = measure_ms(lambda: build_layers(occ, RES_M, cparams), args.repeats, warmup=0)
    layers = build_layers(occ, RES_M, cparams)

    free = np.argwhere(np.isfinite(layers.cost))
    start = free[np.argmin(free.sum(axis=1))]  # corner room
    goal = free[np.argmax(free.sum(axis=1))]  # opposite corner room
    long_plan = plan(layers.cost, start, goal, pparams, spec)
    if not long_plan.found:
        raise RuntimeError(f"benchmark map has no path from {start} to {goal}: {long_plan.status}")
    plan_ms = measure_ms(lambda: plan(layers.cost, start, goal, pparams, spec), args.repeats, warmup=0)
    near = free[np.argmin(np.abs(np.hypot(*(free - start).T) * RES_M - 3.0))]
    short_ms = measure_ms(lambda: plan(layers.cost, start, near, pparams, spec), args.repeats, warmup=0)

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
    step_ms = float(np.median(times) * 1e3)

    rows = [
        ("costmap build (inflation + costs)", costmap_ms.median_ms, costmap_ms.min_ms),
        (f"plan across the map ({long_plan.length_m:.1f} m)", plan_ms.median_ms, plan_ms.min_ms),
        ("global plan to a goal 3 m away", short_ms.median_ms, short_ms.min_ms),
        ("controller step (RPP + collision check)", step_ms, float(np.min(times) * 1e3)),
    ]
    figures = {
        "costmap_build_ms": round(costmap_ms.median_ms, 3),
        "plan_ms": round(plan_ms.median_ms, 3),
        "plan_short_ms": round(short_ms.median_ms, 3),
        "controller_step_ms": round(step_ms, 3),
    }
    figures = print_report(f"navigator bench on a {spec.rows} x {spec.cols} grid, medians",
                           ("median ms", "min ms"), rows, figures)
    return figures


if __name__ == "__main__":
    main()
