"""Mapping benchmark: ``python -m services.mapping.bench``.

Times one occupancy update (360 beams, 3.5 m range) on a 400 x 400 grid, the ROS export of the
grid, one semantic-support cycle (eq. 15 observations, eq. 16 decay, conflict reset), one
depth-camera obstacle layer update (a 320 x 240 depth image with the sim's noise model of a
floor, a 3 cm plate and a wall, every 4th pixel) and the merge of both layers into
``map/occupancy``; then whole ticks as the service runs them (:func:`house_ticks`): a robot
driving through a house on the same grid, its scan every tick, on every second tick a depth
image and a semantic cycle, and both published grids every tick. Prints the report of
:func:`shared.bench.print_report`: medians in milliseconds.
"""

from __future__ import annotations

import numpy as np

from shared.bench import measure_ms, print_report, seeded_args
from shared.grid import GridSpec
from shared.pose import camera_on_pose

from .depth_obstacles import (
    DepthObstacleLayer,
    DepthObstacleParams,
    combine_indices,
)
from .occupancy import OccupancyGrid, OccupancyParams
from .quantise import quantise_semantic
from .semantic import SemanticLayer, SemanticParams
from .synthetic_depth import camera_pose, pinhole_K, render_depth

BEAMS = 360
RANGE_MIN_M, RANGE_MAX_M = 0.12, 3.5


def main(argv: list[str] | None = None) -> dict:
    args, rng = seeded_args(__doc__, argv, repeats=200)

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
    update_ms = measure_ms(update, args.repeats, warmup=0)
    to_ros_ms = measure_ms(grid.to_ros, args.repeats // 4 or 1, warmup=0)

    layer = SemanticLayer(spec, SemanticParams())
    prob = grid.probability()

    def semantic():
        layer.step(rng.uniform(-9.0, 9.0, (8, 2)), prob)

    semantic_ms = measure_ms(semantic, args.repeats, warmup=0)
    quantise_ms = measure_ms(lambda: quantise_semantic(layer.support), args.repeats // 4 or 1, warmup=0)

    from sim_bridge.sensors import CameraParams, apply_depth_noise

    cam = CameraParams()
    K = pinhole_K(cam.width_px, cam.height_px, cam.hfov_rad)
    views = []
    for _ in range(16):
        x, y, yaw = *rng.uniform(-6.0, 6.0, 2), rng.uniform(-np.pi, np.pi)
        T = camera_pose(x, y, yaw, cam.height_m)
        c, s = np.cos(yaw), np.sin(yaw)
        px, py = x + 1.5 * c, y + 1.5 * s
        wx, wy = x + 2.5 * c, y + 2.5 * s
        boxes = [(px - 0.25, py - 0.25, 0.0, px + 0.25, py + 0.25, 0.03),
                 (wx - 0.6, wy - 0.6, 0.0, wx + 0.6, wy + 0.6, 2.5)]
        depth = apply_depth_noise(render_depth(K, T, (cam.height_px, cam.width_px), boxes), cam, rng)
        views.append((depth, T, np.array([x, y, yaw])))
    depth_layer = DepthObstacleLayer(spec, DepthObstacleParams())
    j = iter(range(10**9))

    def depth_update():
        depth, T, pose = views[next(j) % len(views)]
        depth_layer.update(depth, K, camera_on_pose(T, pose, pose))

    for _ in range(len(views)):
        depth_update()
    depth_ms = measure_ms(depth_update, args.repeats, warmup=0)
    combine_ms = measure_ms(lambda: combine_indices(grid.to_ros(), depth_layer.occupied_indices()),
                            args.repeats // 4 or 1, warmup=0)
    tick, n_ticks = house_ticks(spec, K, cam, rng)
    tick_ms = measure_ms(tick, n_ticks, warmup=0)

    rows = [
        ("occupancy update (360 beams, 3.5 m)", update_ms),
        ("occupancy to_ros (probability + int8)", to_ros_ms),
        ("semantic step (observe + decay + conflicts)", semantic_ms),
        ("semantic quantise to uint8", quantise_ms),
        ("depth layer update (320x240, every 4th px)", depth_ms),
        ("map/occupancy: to_ros + depth layer merge", combine_ms),
        ("whole tick in a house (service's sequence)", tick_ms),
    ]
    figures = {
        "map_update_ms": round(update_ms.median_ms, 3),
        "map_to_ros_ms": round(to_ros_ms.median_ms, 3),
        "semantic_step_ms": round(semantic_ms.median_ms, 3),
        "semantic_quantise_ms": round(quantise_ms.median_ms, 3),
        "depth_update_ms": round(depth_ms.median_ms, 3),
        "map_combined_ms": round(combine_ms.median_ms, 3),
        "map_tick_ms": round(tick_ms.median_ms, 3),
    }
    figures = print_report(f"mapping bench on a {spec.rows} x {spec.cols} grid, median of {args.repeats} runs",
                           ("median ms", "min ms"), [(n, t.median_ms, t.min_ms) for n, t in rows], figures)
    return figures


# A 10 x 10 m house of four rooms: outer walls and two inner ones, each with a 1 m doorway.
# Axis-aligned segments (x0, y0, x1, y1), metres.
HOUSE_WALLS = np.array([
    (-5.0, -5.0, 5.0, -5.0), (-5.0, 5.0, 5.0, 5.0), (-5.0, -5.0, -5.0, 5.0), (5.0, -5.0, 5.0, 5.0),
    (0.0, -5.0, 0.0, -3.0), (0.0, -2.0, 0.0, 2.0), (0.0, 3.0, 0.0, 5.0),
    (-5.0, 0.0, -3.0, 0.0), (-2.0, 0.0, 2.0, 0.0), (3.0, 0.0, 5.0, 0.0),
])
# Through all four rooms and their doorways.
HOUSE_PATH = np.array([(-2.5, -2.5), (-2.5, 2.5), (2.5, 2.5), (2.5, -2.5), (-2.5, -2.5)])


def house_scan(pose: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """``(BEAMS,)`` float32 ranges (m) from ``pose`` ``(x, y, yaw)`` to :data:`HOUSE_WALLS`
    with 1 cm noise; +inf beyond ``RANGE_MAX_M`` (no return)."""
    ang = pose[2] - np.pi + 2 * np.pi / BEAMS * np.arange(BEAMS)
    c, s = np.cos(ang)[:, None], np.sin(ang)[:, None]
    x0, y0, x1, y1 = HOUSE_WALLS.T
    vertical = x0 == x1
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(vertical, (x0 - pose[0]) / c, (y0 - pose[1]) / s)
        along = np.where(vertical, pose[1] + t * s, pose[0] + t * c)
    lo, hi = np.where(vertical, np.minimum(y0, y1), x0), np.where(vertical, np.maximum(y0, y1), x1)
    t = np.where((t > 0) & (along >= lo) & (along <= hi), t, np.inf).min(axis=1)
    r = t + rng.normal(0.0, 0.01, BEAMS)
    return np.where(r < RANGE_MAX_M, r, np.inf).astype(np.float32)


def house_ticks(spec: GridSpec, K: np.ndarray, cam, rng: np.random.Generator):
    """``(tick, n)``: a function running the service's work of one tick at each call, and the
    number of ticks in its drive (scans, depth images and doorway sightings made beforehand)."""
    from sim_bridge.sensors import apply_depth_noise

    legs = np.diff(HOUSE_PATH, axis=0)
    steps = np.ceil(np.hypot(*legs.T) / 0.05).astype(int)  # 0.5 m/s at 10 Hz
    xy = np.concatenate([a + np.linspace(0.0, 1.0, n, endpoint=False)[:, None] * d
                         for a, d, n in zip(HOUSE_PATH[:-1], legs, steps)])
    yaw = np.repeat(np.arctan2(legs[:, 1], legs[:, 0]), steps)
    walls = [(min(a, c) - 0.05, min(b, d) - 0.05, 0.0, max(a, c) + 0.05, max(b, d) + 0.05, 2.5)
             for a, b, c, d in HOUSE_WALLS]
    plates = [(x - 0.25, y - 0.25, 0.0, x + 0.25, y + 0.25, 0.03) for x, y in ((-2, 2), (5, -5))]
    ticks = []
    for i, (p, heading) in enumerate(zip(xy, yaw)):
        pose = np.array([*p, heading])
        view = None
        if i % 2 == 0:
            T = camera_pose(*pose, cam.height_m)
            near = [b for b in walls + plates
                    if min(abs(b[0] - p[0]), abs(b[3] - p[0])) < 4 or min(abs(b[1] - p[1]), abs(b[4] - p[1])) < 4]
            depth = apply_depth_noise(render_depth(K, T, (cam.height_px, cam.width_px), near), cam, rng)
            doorways = np.array([(0.0, -2.5), (0.0, 2.5), (-2.5, 0.0), (2.5, 0.0)])
            seen = doorways[np.hypot(*(doorways - p).T) < 3.0]
            view = (depth, T, seen)
        ticks.append((pose, house_scan(pose, rng), view))
    grid = OccupancyGrid(spec, OccupancyParams())
    depth_layer = DepthObstacleLayer(spec, DepthObstacleParams())
    semantic = SemanticLayer(spec, SemanticParams())
    wire: list = []
    k = iter(range(10**9))

    def tick():
        pose, ranges, view = ticks[next(k) % len(ticks)]
        grid.update(pose, ranges, -np.pi, 2 * np.pi / BEAMS, RANGE_MIN_M, RANGE_MAX_M)
        if view is not None:
            depth, T, seen = view
            depth_layer.update(depth, K, T)
            semantic.step(seen, grid.probability())
            wire[:] = [quantise_semantic(semantic.support, SemanticParams().active_threshold),
                       semantic.active_cells()]
        combine_indices(grid.to_ros(), depth_layer.occupied_indices())

    return tick, len(ticks)


if __name__ == "__main__":
    main()
