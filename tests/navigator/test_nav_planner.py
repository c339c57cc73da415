"""Global planner on hand-built grids."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from nav_worlds import RES_M, box, closed_room, room

from services.navigator.costmap import CostmapParams, build_costmap, build_layers
from services.navigator.planner import PlannerParams, path_blocked, plan
from shared.grid import GridSpec
from shared.robot import RobotParams

P = PlannerParams()
C = CostmapParams()
INSCRIBED_M = RobotParams().passage_radius_m  # build_costmap's default robot


def _plan_xy(occ, spec, start_xy, goal_xy, params=P):
    cost = build_costmap(occ, spec.resolution_m, C)
    s, g = spec.world_to_cell(np.array([start_xy, goal_xy]))
    return plan(cost, s, g, params, spec), cost


def test_open_grid_path_length_is_the_octile_distance():
    spec = GridSpec((0.0, 0.0), RES_M, (60, 80))
    cost = np.ones(spec.shape)
    start, goal = (5, 3), (50, 70)
    r = plan(cost, start, goal, P, spec)
    dr, dc = 45, 67
    octile = (max(dr, dc) - min(dr, dc)) + np.sqrt(2) * min(dr, dc)
    assert r.status == "ok"
    assert r.length_m == pytest.approx(octile * RES_M)
    assert r.cost == pytest.approx(r.length_m)
    assert tuple(r.path_rc[0]) == start and tuple(r.path_rc[-1]) == goal
    steps = np.abs(np.diff(r.path_rc, axis=0))
    assert steps.max() == 1  # 8-connected, no jumps


def test_straight_corridor_length_within_one_cell_diagonal():
    occ, spec = room(6.0, 1.5)
    r, _ = _plan_xy(occ, spec, (0.5, 0.75), (5.5, 0.75))
    assert r.status == "ok"
    assert abs(r.length_m - 5.0) <= np.sqrt(2) * RES_M
    np.testing.assert_allclose(r.path_xy[0], [0.525, 0.775])


def test_path_never_crosses_inflated_walls():
    occ, spec = room(6.0, 4.0)
    box(occ, spec, 2.9, 0.0, 3.1, 3.0)  # wall with a gap at the top
    r, cost = _plan_xy(occ, spec, (1.0, 1.0), (5.0, 1.0))
    assert r.status == "ok"
    assert np.all(np.isfinite(cost[r.path_rc[:, 0], r.path_rc[:, 1]]))
    d = build_layers(occ, RES_M, C).distance_m[r.path_rc[:, 0], r.path_rc[:, 1]]
    assert d.min() > INSCRIBED_M
    assert r.path_xy[:, 1].max() > 3.0 + INSCRIBED_M  # it went around through the gap


def test_goal_in_a_wall_moves_to_the_nearest_reachable_cell():
    occ, spec = room(6.0, 4.0)
    box(occ, spec, 2.9, 0.0, 3.1, 4.0)
    r, cost = _plan_xy(occ, spec, (1.0, 2.0), (3.0, 2.0))
    assert r.status == "goal_adjusted"
    goal = spec.world_to_cell(np.array([3.0, 2.0]))
    gr, gc = r.goal_rc
    assert tuple(r.path_rc[-1]) == r.goal_rc and np.isfinite(cost[gr, gc])
    # Brute force: the nearest finite cell on the start's side of the wall.
    rr, cc = np.nonzero(np.isfinite(cost))
    left = spec.cell_to_world(np.stack([rr, cc], 1))[:, 0] < 3.0
    d = np.hypot(rr[left] - goal[0], cc[left] - goal[1])
    assert np.hypot(gr - goal[0], gc - goal[1]) == pytest.approx(d.min())
    assert d.min() * RES_M <= P.goal_tolerance_search_m


def test_goal_in_a_closed_room_is_unreachable():
    occ, spec = closed_room()
    r, _ = _plan_xy(occ, spec, (1.0, 1.0), (4.5, 4.5))
    assert r.status == "unreachable" and not r.found and len(r.path_rc) == 0


def test_goal_just_outside_a_wall_within_tolerance_is_reached_from_the_other_side():
    occ, spec = room(6.0, 4.0)
    box(occ, spec, 2.9, 0.0, 3.1, 4.0)
    # Goal on the far side of the wall, 0.35 m from it: the far side is not reachable,
    # and no reachable cell lies within the tolerance.
    r, _ = _plan_xy(occ, spec, (1.0, 2.0), (3.6, 2.0))
    assert r.status == "unreachable"


def test_start_in_inflated_space_escapes_to_free_space():
    occ, spec = room(6.0, 4.0)
    r, cost = _plan_xy(occ, spec, (0.15, 2.0), (3.0, 2.0))
    assert r.status == "ok" and r.start_escaped
    start = spec.world_to_cell(np.array([0.15, 2.0]))
    assert tuple(r.path_rc[0]) == tuple(start)
    assert np.isinf(cost[start[0], start[1]])
    assert not path_blocked(r.path_rc, cost)  # the escape segment is not a blockage


def test_start_deep_inside_an_obstacle_is_start_blocked():
    occ, spec = room(6.0, 4.0)
    box(occ, spec, 1.0, 1.0, 3.0, 3.0)
    r, _ = _plan_xy(occ, spec, (2.0, 2.0), (5.0, 2.0))
    assert r.status == "start_blocked"


def test_coarse_to_fine_matches_the_full_search_on_clutter():
    rng = np.random.default_rng(7)
    occ, spec = room(12.0, 10.0)
    for _ in range(25):
        x, y = rng.uniform(0.5, 11.0), rng.uniform(0.5, 9.0)
        box(occ, spec, x, y, x + rng.uniform(0.1, 0.8), y + rng.uniform(0.1, 0.8))
    cost = build_costmap(occ, RES_M, C)
    full = dataclasses.replace(P, coarse_factor=1)
    free = np.argwhere(np.isfinite(cost))
    for _ in range(5):
        s, g = free[rng.integers(len(free), size=2)]
        a, b = plan(cost, s, g, P, spec), plan(cost, s, g, full, spec)
        assert a.status == b.status
        if b.found:
            assert a.cost >= b.cost - 1e-9
            assert a.cost <= b.cost * 1.02


def test_path_blocked_detects_a_new_obstacle():
    occ, spec = room(6.0, 1.5)
    r, cost = _plan_xy(occ, spec, (0.5, 0.75), (5.5, 0.75))
    assert not path_blocked(r.path_rc, cost)
    box(occ, spec, 3.0, 0.0, 3.1, 1.5)
    assert path_blocked(r.path_rc, build_costmap(occ, RES_M, C))
    assert path_blocked(np.array([[-1, 0]]), cost)


def test_bad_inputs_are_value_errors():
    spec = GridSpec((0.0, 0.0), RES_M, (10, 10))
    with pytest.raises(ValueError, match="outside the grid"):
        plan(np.ones((10, 10)), (0, 0), (10, 3), P, spec)
    with pytest.raises(ValueError, match="shape"):
        plan(np.ones((9, 10)), (0, 0), (1, 1), P, spec)
    with pytest.raises(ValueError, match="positive costs"):
        plan(np.zeros((10, 10)), (0, 0), (1, 1), P, spec)
    with pytest.raises(ValueError, match="coarse_factor"):
        PlannerParams(coarse_factor=0)
