"""Mapping benchmark: ``python -m services.mapping.bench``.

Times one occupancy update (360 beams, 3.5 m range) on a 400 x 400 grid, the ROS export of the
grid, and one semantic-support cycle (eq. 15 observations, eq. 16 decay, conflict reset).
Prints a table, then one JSON line of medians in milliseconds.
"""

from __future__ import annotations

import argparse
import json
import os

import numpy as np

from shared.bench import measure_ms
from shared.grid import GridSpec

from .occupancy import OccupancyGrid, OccupancyParams
from .quantise import quantise_semantic
from .semantic import SemanticLayer, SemanticParams

BEAMS = 360
RANGE_MIN_M, RANGE_MAX_M = 0.12, 3.5


def _time_ms(fn, repeats: int) -> tuple[float, float]:
    """(median, fastest) milliseconds of ``repeats`` calls."""
    t = measure_ms(fn, repeats, warmup=0)
    return t.median_ms, t.min_ms


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    rng = np.random.default_rng(args.seed)

    params = OccupancyParams()
    spec = GridSpec((-10.0, -10.0), params.resolution_m, (400, 400))
    grid = OccupancyGrid(spec, params)
    scans = []
    for _ in range(32):
        ranges = rng.uniform(0.3, RANGE_MAX_M, BEAMS).astype(np.float32)
        ranges[rng.random(BEAMS) < 0.1] = np.inf
        scans.append((np.array([*rng.uniform(-8.0, 8.0, 2), rng.uniform(-np.pi, np.pi)]), ranges))
    k = iter(range(10**9))

    def update():
        pose, ranges = scans[next(k) % len(scans)]
        grid.update(pose, ranges, -np.pi, 2 * np.pi / BEAMS, RANGE_MIN_M, RANGE_MAX_M)

    for _ in range(len(scans)):
        update()
    update_ms = _time_ms(update, args.repeats)
    to_ros_ms = _time_ms(grid.to_ros, args.repeats // 4 or 1)

    layer = SemanticLayer(spec, SemanticParams())
    prob = grid.probability()

    def semantic():
        layer.step(rng.uniform(-9.0, 9.0, (8, 2)), prob)

    semantic_ms = _time_ms(semantic, args.repeats)
    quantise_ms = _time_ms(lambda: quantise_semantic(layer.support), args.repeats // 4 or 1)

    rows = [
        ("occupancy update (360 beams, 3.5 m)", update_ms),
        ("occupancy to_ros (probability + int8)", to_ros_ms),
        ("semantic step (observe + decay + conflicts)", semantic_ms),
        ("semantic quantise to uint8", quantise_ms),
    ]
    print(f"mapping bench on a {spec.rows} x {spec.cols} grid, median of {args.repeats} runs")
    # Timings on a shared machine depend on its load: print it beside them.
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs")
    print(f"{'stage':<46}{'median ms':>10}{'min ms':>10}")
    for name, (median, best) in rows:
        print(f"{name:<46}{median:>10.3f}{best:>10.3f}")
    figures = {
        "map_update_ms": round(update_ms[0], 3),
        "map_to_ros_ms": round(to_ros_ms[0], 3),
        "semantic_step_ms": round(semantic_ms[0], 3),
        "semantic_quantise_ms": round(quantise_ms[0], 3),
    }
    print(json.dumps(figures))
    return figures


if __name__ == "__main__":
    main()
