"""Benchmark of the simulator core: ``python -m sim_bridge.bench``.

Milliseconds per call, medians over repeated runs on a house layout: camera rendering (RGB,
depth and segmentation) at 320x240 and 640x480, a lidar scan, a kinematic step with its
collision check, and whole :meth:`Simulator.step` calls on camera and non-camera ticks, in the
report of :func:`shared.bench.print_report`.

Budget on the 2-core development machine: <= 12 ms per camera tick at 320x240 and <= 2 ms
per lidar scan. Other processes on the machine inflate every figure (lavapipe renders on the
same two cores); the load average is printed with them. On a shared machine, ``nice -n -10
python -m sim_bridge.bench`` (as root) shows what the simulator costs without the others.

Hook: :func:`measure` returns the figures as a dict, and :func:`main` takes ``extra``, a
function of the warm :class:`Simulator` returning more figures (the service adds its Zenoh
publish cost this way) that are merged into the table and the JSON line.
"""

from __future__ import annotations

import argparse
import math
import statistics
import time
from collections.abc import Callable
from dataclasses import replace

import numpy as np

from shared.bench import print_report
from sim_bridge.layouts.model import Box, Doorway, Layout, Wall
from sim_bridge.robot import RobotParams, limit_velocity
from sim_bridge.scene import Scene
from sim_bridge.sensors import CameraParams
from sim_bridge.simulator import SimParams, Simulator


def house_layout(family: str = "house", seed: int = 1) -> Layout:
    """The family's layout for ``seed``, or a hand-built six-room house where the procedural
    families are not available."""
    try:
        from sim_bridge.layouts.families import generate

        return generate(family, seed)
    except (ImportError, RuntimeError):
        return _hand_built_house()


def _hand_built_house() -> Layout:
    """Six 4 x 4 m rooms on both sides of a 2 m corridor, one doorway each."""
    walls: list[Wall] = []
    doorways: list[Doorway] = []
    furniture: list[Box] = []
    w = 0.9
    walls += [Wall(0, 0, 12, 0), Wall(0, 10, 12, 10), Wall(0, 0, 0, 10), Wall(12, 0, 12, 10)]
    for i in range(3):
        x0, x1 = 4.0 * i, 4.0 * (i + 1)
        cx = 0.5 * (x0 + x1)
        for y, style in ((4.0, "leaf"), (6.0, "framed")):
            walls += [Wall(x0, y, cx - 0.5 * w, y), Wall(cx + 0.5 * w, y, x1, y)]
            doorways.append(Doorway(cx, y, w, 0.0, style=style))
        if i:
            walls += [Wall(x0, 0, x0, 4), Wall(x0, 6, x0, 10)]
        furniture += [Box(x0 + 1.0, 1.0, 1.2, 0.6, 0.75), Box(x1 - 1.0, 9.0, 0.8, 0.8, 1.8)]
    return Layout("hand-built house", walls=walls, doorways=doorways, furniture=furniture,
                  start_poses=[(2.0, 5.0, 0.0)])


def _median_ms(fn: Callable[[int], object], repeats: int) -> float:
    times = []
    for k in range(repeats):
        t0 = time.perf_counter()
        fn(k)
        times.append(time.perf_counter() - t0)
    return 1e3 * statistics.median(times)


def _free_poses(sim: Simulator, n: int, rng: np.random.Generator) -> np.ndarray:
    """``(n, 3)`` poses on reachable ground-truth cells with random headings."""
    gt = sim.ground_truth()
    cells = np.argwhere(gt.reachable)
    xy = gt.spec.cell_to_world(cells[rng.choice(len(cells), size=n)])
    return np.column_stack([xy, rng.uniform(-math.pi, math.pi, n)])


def measure(layout: Layout | None = None, repeats: int = 40, seed: int = 0) -> dict[str, float]:
    """The benchmark figures (module docstring) as ``{name_with_unit: value}``."""
    layout = house_layout() if layout is None else layout
    rng = np.random.default_rng(seed)
    figures: dict[str, float] = {}

    sim = Simulator()
    t0 = time.perf_counter()
    sim.reset(layout, 0, seed)
    figures["reset_first_s"] = time.perf_counter() - t0  # includes compiling the shaders once
    scene = sim.scene
    figures["actors"] = float(len(scene.actor_kind))
    poses = _free_poses(sim, repeats, rng)

    figures["render_320x240_ms"] = _median_ms(lambda k: scene.render(poses[k]), repeats)
    figures["lidar_ms"] = _median_ms(lambda k: scene.lidar(poses[k], rng), repeats)

    p, robot = sim.params, sim.robot
    state = sim._state

    def kinematic(k: int) -> None:
        v, w = limit_velocity(state.v_mps, state.w_rps, robot.max_linear_mps, 0.5, p.tick_s, robot)
        sim._move(replace(state, x_m=poses[k, 0], y_m=poses[k, 1], yaw_rad=poses[k, 2]), v, w)

    figures["kinematics_collision_ms"] = _median_ms(kinematic, repeats)

    wall: dict[bool, list[float]] = {True: [], False: []}
    frame = sim.frame
    scan = frame.scan
    for _ in range(2 * repeats):
        cmd = _wander(scan, p, robot)
        t0 = time.perf_counter()
        frame = sim.step(*cmd)
        scan = frame.scan if len(frame.scan) else scan  # the last scan between the lidar's turns
        wall[frame.camera is not None].append(1e3 * (time.perf_counter() - t0))
    figures["step_camera_tick_ms"] = statistics.median(wall[True])
    figures["step_plain_tick_ms"] = statistics.median(wall[False])
    figures["collisions"] = float(frame.collisions)
    sim.close()

    big = CameraParams(width_px=640, height_px=480)
    with Scene(layout, big, seed=seed) as scene640:
        scene640.render(poses[0])
        figures["render_640x480_ms"] = _median_ms(lambda k: scene640.render(poses[k]), repeats)

    t0 = time.perf_counter()
    with Scene(layout, seed=seed + 1):
        figures["scene_build_s"] = time.perf_counter() - t0
    return figures


def _wander(scan: np.ndarray, p: SimParams, robot: RobotParams) -> tuple[float, float]:
    """A reactive explorer for the step benchmark: ahead at full speed while the front is
    clear, else turn on the spot (a robot pinned to a wall renders unrepresentative frames)."""
    lidar = p.sensors.lidar
    half = int(round(math.radians(35.0) / lidar.angle_increment_rad))
    front = np.concatenate([scan[:half], scan[-half:]])
    clear = np.where(front == np.inf, lidar.range_max_m, np.abs(front))
    if clear.min() > 2.5 * robot.footprint_radius_m:
        return robot.max_linear_mps, 0.0
    return 0.0, robot.max_angular_rps


BUDGETS = {"step_camera_tick_ms": 12.0, "lidar_ms": 2.0}


def _budget(name: str, value: float) -> str:
    budget = BUDGETS.get(name)
    return "" if budget is None else f"<= {budget:g} {'ok' if value <= budget else 'OVER'}"


def main(argv: list[str] | None = None,
         extra: Callable[[Simulator], dict[str, float]] | None = None) -> dict[str, float]:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--family", default="house")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--repeats", type=int, default=40)
    args = ap.parse_args(argv)
    layout = house_layout(args.family, args.seed)
    figures = measure(layout, args.repeats)
    if extra is not None:
        sim = Simulator(SimParams())
        sim.reset(layout, 0, 0)
        figures.update(extra(sim))
        sim.close()
    print_report(f"sim bench, layout {layout.name!r}: {len(layout.walls)} walls, {len(layout.doorways)} "
                 f"doorways, {len(layout.furniture) + len(layout.cylinders)} furniture, "
                 f"{len(layout.distractors)} distractors, median of {args.repeats} runs",
                 ("value", "budget"), [(k, v, _budget(k, v)) for k, v in figures.items()],
                 {k: round(v, 3) for k, v in figures.items()})
    return figures


if __name__ == "__main__":
    from sim_bridge.bench_bus import publish_figures

    main(extra=publish_figures)
