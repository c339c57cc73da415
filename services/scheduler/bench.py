"""Benchmark: milliseconds per replan of the scheduler on a 400 x 400 grid.

Run as ``python -m services.scheduler.bench``. A seeded synthetic house (5 x 5 rooms of 3.6 m,
0.9 m doorways, furniture) fills a 20 m x 20 m grid at 0.05 m. Exploration is modelled as the
cells within a geodesic distance of the start plus occlusion pockets left unknown: ``mid``
(7 m reach, about 30 frontiers, the known area covers about half the grid's width) and ``late``
(16 m reach, the known area spans the whole grid). 20 anchors, half of them active: the
scheduler is given those 10.

A replan is one evaluating :meth:`Scheduler.tick`: crop, navigator costmap, cost-distance,
frontiers, utilities, decision; its stages are also timed alone. In the running system a
scheduler replans once a second on a map that changed near the robot since the last replan
(in the demo episode 100-1400 cells a second), and keeps its block graph from one replan to the
next (:class:`~services.scheduler.costs.PathCostCache`): ``replan`` alternates between the
scenario's map and a copy with a few pockets near the robot unknown (``changed_cells``), so
every replan rebuilds the blocks those cells touch. ``replan_cold`` is a fresh scheduler's first
replan, which builds the whole graph. Each figure is the median over repeated runs, as
wall-clock and as process CPU time (on a shared machine the CPU time is the steadier of the
two). The block transform's error against the exact one is given at the frontier goal cells,
with whether both lead to the same goal. Prints the report of :func:`shared.bench.print_report`.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy import ndimage
from skimage.graph import MCP_Geometric

from services.anchors.anchors import AnchorParams, lifecycle
from services.navigator.costmap import CostmapParams, build_costmap
from services.scheduler.costs import PathCostCache, PathCostParams, cost_distance, path_costs
from services.scheduler.frontiers import extract_frontiers
from services.scheduler.scheduling import Scheduler, SchedulerParams
from services.scheduler.utility import (
    anchor_attraction,
    choose_target,
    information_gain,
    score_candidates,
)
from shared.bench import measure_ms, print_report, seeded_args
from shared.grid import FREE, OCCUPIED, UNKNOWN, GridSpec

RES_M = 0.05
SIZE_CELLS = 400
BUDGET_MS = 10.0


def synthetic_house(rng: np.random.Generator) -> np.ndarray:
    """``(400, 400)`` int8 ground truth: 0 free, 100 occupied."""
    n = SIZE_CELLS
    occ = np.full((n, n), OCCUPIED, np.int8)
    room, wall, door = 72, 2, 18
    lo = (n - 5 * room) // 2
    occ[lo : lo + 5 * room, lo : lo + 5 * room] = FREE
    for k in range(6):
        e = lo + k * room
        occ[max(e - 1, 0) : e + 1, lo : lo + 5 * room] = OCCUPIED
        occ[lo : lo + 5 * room, max(e - 1, 0) : e + 1] = OCCUPIED
    # Doorways on every inner wall: a connected plan with loops, as houses have.
    for i in range(5):
        for j in range(5):
            r0, c0 = lo + i * room, lo + j * room
            if j < 4:
                off = int(rng.integers(8, room - door - 8))
                occ[r0 + off : r0 + off + door, c0 + room - 1 : c0 + room + wall - 1] = FREE
            if i < 4 and rng.random() < 0.7:
                off = int(rng.integers(8, room - door - 8))
                occ[r0 + room - 1 : r0 + room + wall - 1, c0 + off : c0 + off + door] = FREE
            for _ in range(2):  # furniture boxes away from the walls
                h, w = rng.integers(8, 20, size=2)
                rr = r0 + int(rng.integers(14, room - 14 - h))
                cc = c0 + int(rng.integers(14, room - 14 - w))
                occ[rr : rr + h, cc : cc + w] = OCCUPIED
    return occ


def partial_map(
    truth: np.ndarray,
    start_rc: tuple[int, int],
    reach_m: float,
    pockets: int,
    rng: np.random.Generator,
) -> np.ndarray:
    """The truth seen within ``reach_m`` of geodesic distance from the start, with ``pockets``
    occlusion pockets (discs of 0.3-0.6 m) left unknown."""
    free = truth == FREE
    acc, _ = MCP_Geometric(np.where(free, 1.0, np.inf), fully_connected=True).find_costs([start_rc])
    seen = np.where(free, acc, np.inf) * RES_M <= reach_m
    seen = ndimage.binary_dilation(seen, structure=np.ones((3, 3), bool), iterations=2)
    occ = np.where(seen, truth, UNKNOWN).astype(np.int8)
    rr, cc = np.nonzero(seen & free)
    yy, xx = np.mgrid[0 : truth.shape[0], 0 : truth.shape[1]]
    for k in rng.choice(rr.size, size=pockets, replace=False):
        rad = rng.uniform(0.3, 0.6) / RES_M
        occ[(yy - rr[k]) ** 2 + (xx - cc[k]) ** 2 <= rad**2] = UNKNOWN
    return occ


def local_changes(
    occ: np.ndarray, robot_rc: tuple[int, int], pockets: int, rng: np.random.Generator
) -> np.ndarray:
    """``occ`` with ``pockets`` discs of 0.3 m unknown, centred 0.5-3 m from the robot: what a
    second of driving changes in a map, where the sensors see."""
    out = occ.copy()
    yy, xx = np.mgrid[0 : occ.shape[0], 0 : occ.shape[1]]
    for _ in range(pockets):
        angle, dist = rng.uniform(0.0, 2.0 * np.pi), rng.uniform(0.5, 3.0) / RES_M
        r, c = robot_rc[0] + dist * np.sin(angle), robot_rc[1] + dist * np.cos(angle)
        out[(yy - r) ** 2 + (xx - c) ** 2 <= (0.3 / RES_M) ** 2] = UNKNOWN
    return out


def median_ms(fn, repeats: int) -> tuple[float, float]:
    """Median wall-clock and process CPU milliseconds of ``fn()`` over ``repeats`` runs."""
    t = measure_ms(fn, repeats)
    return t.median_ms, t.cpu_median_ms


def measure(
    occ: np.ndarray, changed: np.ndarray, robot_xy: np.ndarray, anchors: np.ndarray, repeats: int
) -> dict:
    """The figures of one scenario: ``occ`` its map, ``changed`` the map a second later."""
    spec = GridSpec((0.0, 0.0), RES_M, occ.shape)
    p = SchedulerParams()
    pc = path_costs(occ, spec, robot_xy, CostmapParams(), p.path_cost)
    if pc.start_rc is None:
        raise SystemExit("benchmark start pose is not traversable: pick another seed")
    r0, r1, c0, c1 = pc.window
    crop = occ[r0:r1, c0:c1]
    costmap = build_costmap(crop, RES_M, CostmapParams())
    start = (pc.start_rc[0] - r0, pc.start_rc[1] - c0)
    fr = extract_frontiers(occ, spec, pc.cost_m, p.frontier)
    unknown = occ < 0

    def utilities():
        info = information_gain(unknown, spec, fr.goal_rc, p.utility.sensor_radius_m)
        a = anchor_attraction(fr.goal_xy_m, anchors, p.utility.tau_d_m)
        choose_target(score_candidates(info, fr.goal_cost_m, fr.size_m, a, p.utility), p.utility)

    pose = np.array([*robot_xy, 0.0])

    def replanner(params: SchedulerParams, maps: tuple[np.ndarray, ...] = (occ,)):
        sched, clock = Scheduler(params), [0.0]

        def replan():
            clock[0] += params.replan_period_s  # every call is a due re-evaluation
            grid = maps[round(clock[0] / params.replan_period_s) % len(maps)]
            return sched.tick(clock[0], grid, spec, pose, anchors, None)

        return replan

    def cold_replan():
        return Scheduler(p).tick(p.replan_period_s, occ, spec, pose, anchors, None)

    cache, maps, calls = PathCostCache(), (occ, changed), [0]

    def warm_path_costs():
        calls[0] += 1
        grid = maps[calls[0] % 2]
        return path_costs(grid, spec, robot_xy, CostmapParams(), p.path_cost, cache=cache)

    # Accuracy of the block transform against the exact one, at the frontier goal cells.
    block = p.path_cost.downsample_cells
    exact_params = dataclasses.replace(p, path_cost=PathCostParams(downsample_cells=1))
    exact = path_costs(occ, spec, robot_xy, CostmapParams(), exact_params.path_cost).cost_m
    g = tuple(fr.goal_rc.T)
    rel_err = np.abs(pc.cost_m[g] - exact[g]) / np.maximum(exact[g], RES_M)
    same = replanner(p)().frontier_id == replanner(exact_params)().frontier_id

    stages = {
        "costmap": lambda: build_costmap(crop, RES_M, CostmapParams()),
        "cost_distance": lambda: cost_distance(costmap, start, RES_M, block),
        "path_costs_cold": lambda: path_costs(occ, spec, robot_xy, CostmapParams(), p.path_cost),
        "path_costs": warm_path_costs,
        "frontiers": lambda: extract_frontiers(occ, spec, pc.cost_m, p.frontier),
        "utilities": utilities,
        "replan": replanner(p, maps),
        "replan_cold": cold_replan,
    }
    out: dict = {
        "crop_cells": int(crop.size),
        "n_frontiers": len(fr),
        "changed_cells": int((occ != changed).sum()),
    }
    for name, fn in stages.items():
        out[f"{name}_ms"], out[f"{name}_cpu_ms"] = median_ms(fn, repeats)
    out["exact_cost_distance_ms"], _ = median_ms(
        lambda: cost_distance(costmap, start, RES_M, 1), max(3, repeats // 5)
    )
    out["goal_cost_rel_err_median"] = float(np.median(rel_err))
    out["goal_cost_rel_err_max"] = float(np.max(rel_err))
    out["same_choice_as_exact"] = bool(same)
    return out


def main(argv: list[str] | None = None) -> None:
    args, rng = seeded_args(__doc__, argv, repeats=30)
    truth = synthetic_house(rng)
    start_rc = (SIZE_CELLS // 2, SIZE_CELLS // 2)
    while truth[start_rc] != FREE:
        start_rc = (start_rc[0], start_rc[1] + 1)
    robot_xy = np.array([(start_rc[1] + 0.5) * RES_M, (start_rc[0] + 0.5) * RES_M])
    q = np.r_[rng.uniform(0.6, 1.0, 10), rng.uniform(0.1, 0.59, 10)]
    anchors = np.column_stack([rng.uniform(1.0, 19.0, size=(20, 2)), q])
    # The scheduler is given the anchors flagged active, as the service passes them.
    anchors = anchors[lifecycle(q, np.zeros(len(q), np.int64), AnchorParams())[1]]
    scenarios = {
        "mid": partial_map(truth, start_rc, 7.0, 17, rng),
        "late": partial_map(truth, start_rc, 16.0, 30, rng),
    }
    changed = {name: local_changes(occ, start_rc, 3, rng) for name, occ in scenarios.items()}
    results = {
        name: measure(occ, changed[name], robot_xy, anchors, args.repeats)
        for name, occ in scenarios.items()
    }
    verdict = "within" if results["mid"]["replan_ms"] <= BUDGET_MS else "OVER"
    cold = "within" if results["mid"]["replan_cold_ms"] <= BUDGET_MS else "over"
    figures = dict(results["mid"])
    figures.update({f"late_{k}": v for k, v in results["late"].items()})
    figures["downsample_cells"] = PathCostParams().downsample_cells
    print_report(
        f"scheduler replan, {SIZE_CELLS} x {SIZE_CELLS} grid at {RES_M} m, 20 anchors, "
        f"median of {args.repeats} runs",
        list(results), [(k, *(results[n][k] for n in results)) for k in results["mid"]], figures,
        notes=[f"budget {BUDGET_MS:.0f} ms per replan (mid): {verdict}; "
               f"an episode's first replan (cold): {cold}"],
    )

if __name__ == "__main__":
    main()
