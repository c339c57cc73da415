"""The navigator passes every gap the ground truth calls reachable: gaps of 0.60,
0.75 and 0.90 m between obstacle faces, driven straight through and with a 90-degree turn into
them, on the truth's own occupancy, with the configured robot (footprint plus clearance); and
out of a pocket whose mapped exit reads narrower than that, on the footprint alone."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from nav_worlds import clearance_m, drive, room

from services.navigator.navigator import Navigator, NavigatorParams
from shared.grid import OCCUPIED, GridSpec
from shared.robot import RobotParams
from sim_bridge.layouts import ground_truth as gtm
from sim_bridge.layouts.model import Layout, Wall

ROBOT = RobotParams()
T = 0.1  # wall thickness


def _walls(segments: list[tuple[float, float, float, float]]) -> list[Wall]:
    return [Wall(*s, thickness_m=T) for s in segments]


def straight(gap_m: float) -> tuple[Layout, tuple[float, float, float], tuple[float, float]]:
    """A 6 x 4 m room split at x = 3 by a wall with a gap of ``gap_m`` between its faces,
    centred at y = 2; the robot starts facing the gap, 2 m before it, the goal 2 m beyond."""
    lo, hi = 2.0 - gap_m / 2, 2.0 + gap_m / 2
    walls = _walls([(0, 0, 6, 0), (6, 0, 6, 4), (6, 4, 0, 4), (0, 4, 0, 0),
                    (3, 0, 3, lo), (3, hi, 3, 4)])
    start = (1.0, 2.0, 0.0)
    return Layout("straight", walls=walls, start_poses=[start]), start, (5.0, 2.0)


def turn(gap_m: float) -> tuple[Layout, tuple[float, float, float], tuple[float, float]]:
    """A 1.2 m corridor along y = 0 .. 1.2 whose upper wall has a gap of ``gap_m`` between its
    faces at x = 3, opening into a room above: the robot drives along the corridor and turns
    90 degrees into the gap."""
    lo, hi = 3.0 - gap_m / 2, 3.0 + gap_m / 2
    walls = _walls([(0, 0, 6, 0), (6, 0, 6, 4), (6, 4, 0, 4), (0, 4, 0, 0),
                    (0, 1.2, lo, 1.2), (hi, 1.2, 6, 1.2)])
    start = (0.8, 0.6, 0.0)
    return Layout("turn", walls=walls, start_poses=[start]), start, (3.0, 3.0)


def _distance_to_walls(layout: Layout, xy: np.ndarray) -> float:
    """Exact distance from a point to the nearest wall solid (axis-aligned here)."""
    best = np.inf
    for w in layout.walls:
        x0, x1 = sorted((w.x0, w.x1))
        y0, y1 = sorted((w.y0, w.y1))
        h = w.thickness_m / 2
        if x0 == x1:
            x0, x1 = x0 - h, x1 + h
        else:
            y0, y1 = y0 - h, y1 + h
        dx = max(x0 - xy[0], 0.0, xy[0] - x1)
        dy = max(y0 - xy[1], 0.0, xy[1] - y1)
        best = min(best, float(np.hypot(dx, dy)))
    return best


@pytest.mark.parametrize("gap_m", [0.60, 0.75, 0.90])
@pytest.mark.parametrize("world", [straight, turn], ids=["straight", "turn"])
def test_a_gap_the_truth_calls_reachable_is_driven_through(world, gap_m):
    layout, start, goal = world(gap_m)
    params = gtm.GroundTruthParams(robot_radius_m=ROBOT.passage_radius_m)
    truth = gtm.compute(layout, params)
    rc = truth.spec.world_to_cell(np.array(goal))
    assert truth.reachable[rc[0], rc[1]], "the truth must call the far side reachable"
    occ = np.where(truth.occupied, OCCUPIED, 0).astype(np.int8)
    nav = Navigator(NavigatorParams(), ROBOT)
    nav.set_goal("g", goal)
    outs, poses = drive(nav, np.array(start), lambda t: occ, truth.spec, 120.0)
    final = outs[-1].status
    assert final["state"] == "succeeded", final
    assert final["recoveries"] == 0
    clearance = min(_distance_to_walls(layout, p[:2]) for p in poses)
    assert clearance >= ROBOT.footprint_radius_m, clearance


def test_a_gap_narrower_than_footprint_and_clearance_is_neither_reachable_nor_planned():
    layout, start, goal = straight(2 * ROBOT.passage_radius_m - 0.06)
    truth = gtm.compute(layout, gtm.GroundTruthParams(robot_radius_m=ROBOT.passage_radius_m))
    rc = truth.spec.world_to_cell(np.array(goal))
    assert not truth.reachable[rc[0], rc[1]]
    occ = np.where(truth.occupied, OCCUPIED, 0).astype(np.int8)
    nav = Navigator(NavigatorParams(), ROBOT)
    nav.set_goal("g", goal)
    outs, _ = drive(nav, np.array(start), lambda t: occ, truth.spec, 30.0)
    assert outs[-1].status["state"] == "aborted"


def pocket(gap_cells: int) -> tuple[np.ndarray, GridSpec]:
    """A 6 x 4 m room split at x = 3 by a one-cell wall (column 60) with a gap of
    ``gap_cells`` free cells centred on row 40 (y = 2): the map as a robot that came through a
    wider gap would read it after the scans grew the gap's edges by a cell."""
    occ, spec = room(6.0, 4.0)
    occ[:, 60] = OCCUPIED
    lo = 40 - gap_cells // 2
    occ[lo : lo + gap_cells, 60] = 0
    return occ, spec


def test_a_robot_squeezes_out_of_a_pocket_whose_mapped_exit_narrowed():
    # 9 free cells: the gap's middle cell lies 0.25 m from the cell centres of its edges,
    # inside the inscribed radius (0.27 m) but clear of the footprint (0.22 m).
    occ, spec = pocket(9)
    start, goal = np.array([2.6, 2.025, 0.0]), (5.0, 2.0)
    shut = Navigator(NavigatorParams(), dataclasses.replace(ROBOT, squeeze_radius_m=0.0))
    shut.set_goal("g", goal)
    outs, _ = drive(shut, start, lambda t: occ, spec, 10.0)
    assert (outs[-1].status["state"], outs[-1].status["reason"]) == ("aborted", "unreachable")
    nav = Navigator(NavigatorParams(), ROBOT)
    nav.set_goal("g", goal)
    outs, poses = drive(nav, start, lambda t: occ, spec, 60.0)
    final = outs[-1].status
    assert final["state"] == "succeeded", final
    assert final["recoveries"] == 0
    assert poses[-1][0] > 4.5
    assert min(clearance_m(occ, spec, p[:2]) for p in poses) > ROBOT.footprint_radius_m


def test_the_squeeze_reaches_only_squeeze_radius_from_the_robot():
    occ, spec = pocket(9)
    nav = Navigator(NavigatorParams(), ROBOT)
    nav.set_goal("g", (5.0, 2.0))
    outs, _ = drive(nav, np.array([1.0, 2.025, 0.0]), lambda t: occ, spec, 10.0)  # 2 m away
    assert (outs[-1].status["state"], outs[-1].status["reason"]) == ("aborted", "unreachable")
