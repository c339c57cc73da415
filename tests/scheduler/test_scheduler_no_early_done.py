"""The scheduler's remedies against an early "done", goal flipping and stalls (docs/architecture.md, Scheduling), on
hand-built grids: confirmed done, expiring blacklist, retried blacklist, progress check, goals
kept on the way, switches counted by reason, and frontiers broken up by the lidar's range arc."""

from __future__ import annotations

import dataclasses

import numpy as np
from scheduler_grids import RES, cell_xy, corridor, spec_for

from services.scheduler.frontiers import FrontierParams, extract_frontiers
from services.scheduler.scheduling import Scheduler, SchedulerParams
from shared.grid import FREE, OCCUPIED, UNKNOWN
from shared.robot import RobotParams

NO_ANCHORS = np.zeros((0, 3))
SP = SchedulerParams()


def pose(r: float, c: float) -> np.ndarray:
    return np.array([(c + 0.5) * RES, (r + 0.5) * RES, 0.0])


def status(d, state: str) -> dict:
    return {"goal_id": d.goal_id, "state": state}


def long_corridor(free_from_col: int) -> np.ndarray:
    """Free rows 5..25 from ``free_from_col`` to col 130, walled on rows 4 and 26 and closed at
    col 131; unknown to the left, so the only frontier is the corridor's left end."""
    occ = np.full((31, 140), UNKNOWN, np.int8)
    occ[4, free_from_col:132] = OCCUPIED
    occ[26, free_from_col:132] = OCCUPIED
    occ[4:27, 131] = OCCUPIED
    occ[5:26, free_from_col:131] = FREE
    return occ


def test_a_frontier_broken_up_along_the_range_arc_is_one_cluster_not_done():
    occ = np.full((60, 80), UNKNOWN, np.int8)
    occ[5:55, 10:50] = FREE
    occ[4, 10:50] = OCCUPIED
    occ[55, 10:50] = OCCUPIED
    occ[4:56, 9] = OCCUPIED
    # The far edge as a sparse lidar leaves it: cells seen free by a single beam are only 40 %
    # likely occupied, neither free (<= 25) nor unknown, so every third cell of the frontier
    # column 49 drops out and it falls apart into two-cell pieces a cell apart.
    occ[6:55:3, 49] = 40
    spec = spec_for(occ)
    cost = np.where(occ == FREE, 1.0, np.inf)
    plain = extract_frontiers(occ, spec, cost, FrontierParams(bridge_cells=0))
    assert len(plain) == 0  # every piece is under min_frontier_size_m (15 cells)
    fr = extract_frontiers(occ, spec, cost, FrontierParams())
    assert len(fr) == 1 and fr.size_cells[0] >= 2 * 15
    d = Scheduler().tick(0.0, occ, spec, pose(30, 20), NO_ANCHORS, None)
    assert (d.state, d.reason) == ("goal", "new_goal:initial")


def test_an_expired_blacklist_entry_may_be_a_goal_again():
    occ = corridor(right_open=False, rows=(5, 65))
    spec = spec_for(occ)
    robot = pose(35, 50)
    s = Scheduler()
    d1 = s.tick(0.0, occ, spec, robot, NO_ANCHORS, None)
    d2 = s.tick(0.1, occ, spec, robot, NO_ANCHORS, status(d1, "aborted"))
    assert d2.reason == "new_goal:aborted" and s.blacklist_xy_m.shape == (1, 2)
    later = 0.1 + SP.blacklist_expiry_s
    d3 = s.tick(later, occ, spec, robot, NO_ANCHORS, status(d2, "canceled"))
    assert s.blacklist_xy_m.shape == (0, 2) and s.counters["blacklist_expired"] == 1
    np.testing.assert_allclose(d3.goal_xy_m, d1.goal_xy_m)


def test_blacklisted_frontiers_are_retried_rather_than_declared_done():
    occ = corridor(right_open=False)  # the left end is the only frontier
    spec = spec_for(occ)
    s = Scheduler()
    d1 = s.tick(0.0, occ, spec, pose(15, 40), NO_ANCHORS, None)
    d2 = s.tick(0.1, occ, spec, pose(15, 40), NO_ANCHORS, status(d1, "aborted"))
    assert (d2.state, d2.reason, d2.goal_id) == ("goal", "new_goal:aborted", 2)
    assert s.counters["blacklist_retries"] == 1 and s.blacklist_xy_m.shape == (0, 2)
    np.testing.assert_allclose(d2.goal_xy_m, d1.goal_xy_m)
    # explore_lite's rule: blacklisted for good, and then done.
    lite = Scheduler(dataclasses.replace(SP, retry_blacklisted_before_done=False,
                                         blacklist_expiry_s=np.inf, done_confirm_s=0.0))
    d1 = lite.tick(0.0, occ, spec, pose(15, 40), NO_ANCHORS, None)
    d2 = lite.tick(0.1, occ, spec, pose(15, 40), NO_ANCHORS, status(d1, "aborted"))
    assert (d2.state, d2.reason) == ("done", "done")


def test_a_short_frontier_is_a_goal_when_no_long_one_is_left():
    occ = corridor(left_open=False, right_open=False)
    occ[15:17, 60:62] = UNKNOWN  # a patch not yet seen: a ring of 12 frontier cells (0.6 m)
    spec = spec_for(occ)
    s = Scheduler()
    d = s.tick(0.0, occ, spec, pose(15, 40), NO_ANCHORS, None)
    assert (d.state, d.reason) == ("goal", "new_goal:initial")
    assert SP.frontier.fallback_min_size_m <= d.frontiers.size_m[0] < SP.frontier.min_frontier_size_m
    assert s.counters["fallback_evaluations"] == 1
    occ[15:17, 60:62] = 0  # seen: no frontier at all, done once confirmed
    s = Scheduler(dataclasses.replace(SP, done_confirm_s=0.0))
    assert s.tick(0.0, occ, spec, pose(15, 40), NO_ANCHORS, None).reason == "done"


def test_a_goal_without_progress_is_given_up_for_another():
    occ = corridor()
    spec = spec_for(occ)
    s = Scheduler()
    d = s.tick(0.0, occ, spec, pose(15, 40), NO_ANCHORS, None)
    np.testing.assert_allclose(d.goal_xy_m, cell_xy(15, 10))
    period = SP.replan_period_s
    t = period
    while t < SP.progress_window_s - 1e-9:
        held = s.tick(t, occ, spec, pose(15, 40), NO_ANCHORS, None)
        assert held.goal_id == 1, t
        t += period
    gave_up = s.tick(t, occ, spec, pose(15, 40), NO_ANCHORS, None)
    assert (gave_up.goal_id, gave_up.reason) == (2, "new_goal:no_progress")
    np.testing.assert_allclose(gave_up.goal_xy_m, cell_xy(15, 90))
    np.testing.assert_allclose(s.blacklist_xy_m, [d.goal_xy_m])
    assert s.switches == {"better_goal": 0, "frontier_gone": 0, "no_progress": 1}
    assert s.status()["switches"]["no_progress"] == 1


def test_a_goal_approached_slowly_is_progress():
    occ = corridor()
    spec = spec_for(occ)
    s = Scheduler()
    s.tick(0.0, occ, spec, pose(15, 40), NO_ANCHORS, None)
    # 0.6 m closer in every progress window (12 cells over 30 s), nothing learnt.
    for k in range(1, 41):
        d = s.tick(k * SP.replan_period_s, occ, spec, pose(15, 40 - 0.4 * k), NO_ANCHORS, None)
        assert d.goal_id == 1, k
    assert s.switches["no_progress"] == 0


def test_a_vanished_goal_on_the_way_to_the_next_frontier_is_driven_to_the_end():
    s = Scheduler()
    first = long_corridor(30)
    spec = spec_for(first)
    d = s.tick(0.0, first, spec, pose(15, 120), NO_ANCHORS, None)
    np.testing.assert_allclose(d.goal_xy_m, cell_xy(15, 30))
    # The frontier moved 1.25 m further on: the goal lies on the way to it.
    on = s.tick(SP.replan_period_s, long_corridor(5), spec, pose(15, 100), NO_ANCHORS, None)
    assert (on.goal_id, on.reason) == (1, "vanished_on_the_way")
    assert s.switches["frontier_gone"] == 0


def test_a_vanished_goal_off_the_way_is_a_counted_switch():
    occ = corridor()
    s = Scheduler()
    d = s.tick(0.0, occ, spec_for(occ), pose(15, 40), NO_ANCHORS, None)
    far = 10 + round(1.2 * SP.finish_within_m / RES)  # beyond finish_within_m of the goal
    v = s.tick(SP.replan_period_s, corridor(left_open=False), spec_for(occ), pose(15, far),
               NO_ANCHORS, None)
    assert (v.goal_id, v.reason) == (d.goal_id + 1, "new_goal:vanished")
    assert s.switches == {"better_goal": 0, "frontier_gone": 1, "no_progress": 0}


def test_a_path_cost_that_flips_between_two_routes_is_not_progress():
    occ = corridor()
    spec = spec_for(occ)
    s = Scheduler()
    s.tick(0.0, occ, spec, pose(15, 40), NO_ANCHORS, None)
    # The robot rocks between 1.5 m and 1.0 m from its goal: every other check the path cost
    # falls by 0.5 m, but never below its least value so far.
    t, d = 0.0, None
    while t < SP.progress_window_s + 2 * SP.replan_period_s:
        t += SP.replan_period_s
        col = 30 if round(t / SP.replan_period_s) % 2 else 40
        d = s.tick(t, occ, spec, pose(15, col), NO_ANCHORS, None)
        if d.goal_id != 1:
            break
    assert (d.goal_id, d.reason) == (2, "new_goal:no_progress")
    assert t <= SP.progress_window_s + SP.replan_period_s
    # The given-up goal's whole disc of stall_blacklist_radius_m is excluded.
    cost = np.ones(occ.shape)
    masked = s._mask_blacklist(cost, spec)
    xs, ys = spec.cell_centres()
    dist = np.hypot(xs - cell_xy(15, 10)[0], ys - cell_xy(15, 10)[1])
    assert np.isinf(masked[dist <= SP.stall_blacklist_radius_m - 1e-9]).all()
    assert np.isfinite(masked[dist > SP.stall_blacklist_radius_m + 1e-9]).all()


def test_the_scheduler_remembers_obstacles_as_the_navigator_does():
    from services.navigator.navigator import NavigatorParams

    memory = NavigatorParams().obstacle_memory_s
    open_ = corridor(left_open=False)  # the right end is the only frontier
    shut = open_.copy()
    shut[4:27, 60] = OCCUPIED  # a wall face between the robot and it, read at one scan only
    spec = spec_for(open_)
    s = Scheduler()
    assert s.tick(0.0, shut, spec, pose(15, 40), NO_ANCHORS, None).reason == "done_pending"
    # Read free again a second later: still an obstacle for the paths, so still no goal ...
    assert s.tick(1.0, open_, spec, pose(15, 40), NO_ANCHORS, None).state == "idle"
    # ... until it has read free for obstacle_memory_s.
    d = s.tick(memory, open_, spec, pose(15, 40), NO_ANCHORS, None)
    assert d.state == "goal" and d.goal_xy_m[0] > 4.0
    plain = Scheduler(obstacle_memory_s=0.0)
    plain.tick(0.0, shut, spec, pose(15, 40), NO_ANCHORS, None)
    assert plain.tick(1.0, open_, spec, pose(15, 40), NO_ANCHORS, None).state == "goal"


def narrowed_exit() -> np.ndarray:
    """A room (rows 5..45, cols 5..44 free) whose right wall (col 45) has an exit of 9 free
    cells (rows 21..29) into unknown space: the exit's middle cell lies 0.25 m from the cell
    centres of its edges, inside the inscribed radius (0.27 m), clear of the footprint."""
    occ = np.full((51, 80), UNKNOWN, np.int8)
    occ[4, 4:46] = occ[46, 4:46] = OCCUPIED
    occ[4:47, 4] = occ[4:47, 45] = OCCUPIED
    occ[5:46, 5:45] = FREE
    occ[21:30, 45] = FREE
    return occ


def test_a_frontier_past_a_narrowed_exit_near_the_robot_is_a_goal_not_done():
    occ = narrowed_exit()
    spec = spec_for(occ)
    robot = pose(25, 36)  # 0.45 m before the exit
    sp = dataclasses.replace(SP, done_confirm_s=0.0)
    shut = Scheduler(sp, robot=dataclasses.replace(RobotParams(), squeeze_radius_m=0.0))
    assert shut.tick(0.0, occ, spec, robot, NO_ANCHORS, None).reason == "done"
    s = Scheduler(sp)
    d = s.tick(0.0, occ, spec, robot, NO_ANCHORS, None)
    assert (d.state, d.reason) == ("goal", "new_goal:initial")
    assert d.goal_xy_m[0] > 45 * RES and s.counters["squeezed_evaluations"] == 1
    # 1.55 m from the exit, beyond squeeze_radius_m (1 m): the exit stays shut.
    far = Scheduler(sp)
    assert far.tick(0.0, occ, spec, pose(25, 14), NO_ANCHORS, None).reason == "done"
    assert far.counters["squeezed_evaluations"] == 0
