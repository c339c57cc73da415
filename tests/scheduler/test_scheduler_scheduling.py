from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
from scheduler_grids import RES, cell_xy, corridor, gap_room, spec_for

from services.scheduler.costs import PathCostParams
from services.scheduler.scheduling import Scheduler, SchedulerParams
from services.scheduler.utility import exceeds_by_ratio
from shared.grid import OCCUPIED

NO_ANCHORS = np.zeros((0, 3))
SP = SchedulerParams()


def pose(r: float, c: float) -> np.ndarray:
    return np.array([(c + 0.5) * RES, (r + 0.5) * RES, 0.0])


def with_strategy(strategy: str, **kw) -> SchedulerParams:
    return dataclasses.replace(SP, utility=dataclasses.replace(SP.utility, strategy=strategy), **kw)


def status(d, state: str) -> dict:
    return {"goal_id": d.goal_id, "state": state}


def test_first_tick_issues_goal_1_on_a_frontier_and_holds_between_evaluations():
    occ = corridor()
    spec = spec_for(occ)
    s = Scheduler()
    d = s.tick(0.0, occ, spec, pose(15, 40), NO_ANCHORS, None)
    assert (d.goal_id, d.reason, d.choice, d.done) == (1, "new_goal:initial", "geometric", False)
    np.testing.assert_allclose(d.goal_xy_m, cell_xy(15, 10))  # the nearer of the two ends
    table = d.candidates()
    assert table["id"].tolist() == [0, 1] and table["chosen"].tolist() == [True, False]
    assert d.utility == pytest.approx(table["utility"][0])
    assert d.reference_utility == pytest.approx(table["utility_geo"].max())
    half = s.tick(0.5 * SP.replan_period_s, occ, spec, pose(15, 40), NO_ANCHORS, None)
    assert (half.goal_id, half.reason, half.evaluated) == (1, "hold", False)
    again = s.tick(SP.replan_period_s, occ, spec, pose(15, 40), NO_ANCHORS, None)
    assert (again.goal_id, again.reason, again.evaluated) == (1, "keep", True)


def test_decisions_are_deterministic_and_reset_restarts_ids():
    occ = corridor()
    spec = spec_for(occ)
    runs = []
    for _ in range(2):
        s = Scheduler()
        out = []
        for k, c in enumerate((40, 45, 52, 60, 80)):
            d = s.tick(float(k), occ, spec, pose(15, c), NO_ANCHORS, None)
            out.append((d.goal_id, d.goal_xy_m, d.reason, d.utility))
        runs.append(out)
        s.reset()
        assert s.tick(0.0, occ, spec, pose(15, 40), NO_ANCHORS, None).goal_id == 1
    assert runs[0] == runs[1]


def test_active_anchor_near_one_of_two_equal_frontiers_makes_it_win():
    occ = corridor()
    spec = spec_for(occ)
    p = dataclasses.replace(SP, path_cost=PathCostParams(downsample_cells=1))
    robot = pose(15, 50)  # the corridor's middle column
    first = Scheduler(p).tick(0.0, occ, spec, robot, NO_ANCHORS, None)
    u_geo = first.terms.utility_geo
    assert abs(u_geo[0] - u_geo[1]) < 1e-9  # the two ends are equal
    assert first.choice == "geometric" and first.anchor == 0.0
    loser = 1 - first.frontier_id
    near_loser = first.frontiers.goal_xy_m[loser] + [0.0, 0.3]
    # The anchors given are the active ones (the anchors service's flag); an inactive one is
    # not given (tests/scheduler/test_scheduler_service.py).
    active = Scheduler(p).tick(0.0, occ, spec, robot, np.array([[*near_loser, 0.6]]), None)
    assert active.frontier_id == loser and active.choice == "anchor_bonus_retained"
    assert active.utility > active.reference_utility


def test_aborted_goal_is_blacklisted_and_a_success_nearby_clears_it():
    occ = corridor(right_open=False, rows=(5, 65))
    spec = spec_for(occ)
    robot = pose(35, 50)
    s = Scheduler()
    d1 = s.tick(0.0, occ, spec, robot, NO_ANCHORS, None)
    np.testing.assert_allclose(d1.goal_xy_m, cell_xy(35, 10))
    d2 = s.tick(0.1, occ, spec, robot, NO_ANCHORS, status(d1, "aborted"))
    assert (d2.goal_id, d2.reason) == (2, "new_goal:aborted")
    np.testing.assert_allclose(s.blacklist_xy_m, [d1.goal_xy_m])
    gap = np.linalg.norm(np.subtract(d2.goal_xy_m, d1.goal_xy_m))
    assert SP.blacklist_radius_m < gap <= SP.blacklist_clear_radius_m
    # The next-nearest cell of the same frontier just outside the blacklisted disc, the earlier
    # row first.
    k = int(np.floor(SP.blacklist_radius_m / RES + 1e-9))
    np.testing.assert_allclose(d2.goal_xy_m, cell_xy(35 - k - 1, 10))
    d3 = s.tick(0.2, occ, spec, robot, NO_ANCHORS, status(d2, "succeeded"))
    # The abort nearby is forgotten; the reached point itself is listed (seen from there).
    np.testing.assert_allclose(s.blacklist_xy_m, [d2.goal_xy_m])
    assert (d3.goal_id, d3.reason) == (3, "new_goal:succeeded")
    np.testing.assert_allclose(d3.goal_xy_m, d1.goal_xy_m)


def test_success_far_away_does_not_clear_the_blacklist():
    occ = corridor()
    spec = spec_for(occ)
    s = Scheduler()
    d1 = s.tick(0.0, occ, spec, pose(15, 40), NO_ANCHORS, None)
    d2 = s.tick(0.1, occ, spec, pose(15, 40), NO_ANCHORS, status(d1, "aborted"))
    # The whole left end lies within the blacklist radius: the right end is next.
    np.testing.assert_allclose(d2.goal_xy_m, cell_xy(15, 90))
    tall = corridor(rows=(5, 65))  # both ends offer cells outside the blacklisted discs
    s.tick(0.2, tall, spec_for(tall), pose(15, 40), NO_ANCHORS, status(d2, "succeeded"))
    np.testing.assert_allclose(s.blacklist_xy_m, [d1.goal_xy_m, d2.goal_xy_m])
    assert s.counters["blacklist_retries"] == 0


def test_when_every_frontier_is_blacklisted_the_oldest_verdict_goes_first():
    occ = corridor()
    spec = spec_for(occ)
    s = Scheduler()
    d1 = s.tick(0.0, occ, spec, pose(15, 40), NO_ANCHORS, None)
    d2 = s.tick(0.1, occ, spec, pose(15, 40), NO_ANCHORS, status(d1, "aborted"))
    d3 = s.tick(0.2, occ, spec, pose(15, 40), NO_ANCHORS, status(d2, "succeeded"))
    # Both ends listed: the older entry (the left end's abort) is forgotten, and tried again.
    assert (d3.state, d3.reason) == ("goal", "new_goal:succeeded")
    np.testing.assert_allclose(d3.goal_xy_m, d1.goal_xy_m)
    np.testing.assert_allclose(s.blacklist_xy_m, [d2.goal_xy_m])
    assert s.counters["blacklist_retries"] == 1


def test_canceled_goal_is_not_blacklisted_and_stale_status_is_ignored():
    occ = corridor()
    spec = spec_for(occ)
    s = Scheduler()
    d1 = s.tick(0.0, occ, spec, pose(15, 40), NO_ANCHORS, None)
    stale = s.tick(0.1, occ, spec, pose(15, 40), NO_ANCHORS, {"goal_id": 99, "state": "aborted"})
    assert (stale.goal_id, stale.reason) == (1, "hold") and s.counters["stale_nav_status"] == 1
    d2 = s.tick(0.2, occ, spec, pose(15, 40), NO_ANCHORS, status(d1, "canceled"))
    assert (d2.goal_id, d2.reason) == (2, "new_goal:canceled")
    assert s.blacklist_xy_m.shape == (0, 2)
    np.testing.assert_allclose(d2.goal_xy_m, d1.goal_xy_m)


def test_hysteresis_keeps_the_goal_for_a_slightly_better_one_and_switches_for_a_clearly_better():
    occ = corridor()
    spec = spec_for(occ)
    s = Scheduler(dataclasses.replace(SP, finish_within_m=0.0))
    d = s.tick(0.0, occ, spec, pose(15, 40), NO_ANCHORS, None)
    assert d.frontier_id == 0
    period = SP.replan_period_s
    slight = s.tick(period, occ, spec, pose(15, 52), NO_ANCHORS, None)
    score = slight.terms.score
    assert score[1] > score[0]  # the right end is now better ...
    assert not exceeds_by_ratio(score[1], score[0], SP.switch_ratio, SP.utility.ratio_floor)
    assert (slight.goal_id, slight.reason, slight.frontier_id) == (1, "hysteresis_keep", 0)
    assert slight.goal_xy_m == d.goal_xy_m
    clear = s.tick(2 * period, occ, spec, pose(15, 80), NO_ANCHORS, None)
    assert exceeds_by_ratio(
        clear.terms.score[1], clear.terms.score[0], SP.switch_ratio, SP.utility.ratio_floor
    )
    assert (clear.goal_id, clear.reason, clear.frontier_id) == (2, "hysteresis_switch", 1)
    assert s.counters["switches"] == 1


def test_a_goal_the_robot_is_close_to_is_not_switched_for_a_better_one():
    occ = corridor()
    spec = spec_for(occ)
    s = Scheduler()
    d = s.tick(0.0, occ, spec, pose(15, 40), NO_ANCHORS, None)
    # Closer to the right end, but still within finish_within_m (2.5 m) of the left-end goal.
    col = 10 + int(SP.finish_within_m / RES) - 1
    held = s.tick(SP.replan_period_s, occ, spec, pose(15, col), NO_ANCHORS, None)
    score = held.terms.score
    assert exceeds_by_ratio(score[1], score[0], SP.switch_ratio, SP.utility.ratio_floor)
    assert (held.goal_id, held.reason) == (d.goal_id, "committed_keep")
    assert s.counters["switches"] == 0


def test_vanished_goal_is_replaced_unless_the_robot_is_close():
    occ = corridor()
    spec = spec_for(occ)
    closed = corridor(left_open=False)
    s = Scheduler()
    d = s.tick(0.0, occ, spec, pose(15, 40), NO_ANCHORS, None)
    np.testing.assert_allclose(d.goal_xy_m, cell_xy(15, 10))  # the left end, 1.5 m away
    # Beyond finish_within_m of the vanished goal: replaced by the other end.
    far = 10 + round(1.2 * SP.finish_within_m / 0.05)
    v = s.tick(SP.replan_period_s, closed, spec, pose(15, far), NO_ANCHORS, None)
    assert (v.goal_id, v.reason) == (d.goal_id + 1, "new_goal:vanished")
    np.testing.assert_allclose(v.goal_xy_m, cell_xy(15, 90))
    # Within finish_within_m of it: driven to the end, same goal.
    s = Scheduler()
    d = s.tick(0.0, occ, spec, pose(15, 40), NO_ANCHORS, None)
    near = 10 + round(0.9 * SP.finish_within_m / 0.05)
    k = s.tick(SP.replan_period_s, closed, spec, pose(15, near), NO_ANCHORS, None)
    assert (k.goal_id, k.reason) == (d.goal_id, "vanished_finishing")


def test_done_without_reachable_frontiers_and_optional_return_to_start():
    closed = corridor(left_open=False, right_open=False)
    spec = spec_for(closed)
    s = Scheduler()
    # Done only once no frontier was found for done_confirm_s at every re-evaluation.
    wait = SP.done_confirm_s
    pending = s.tick(0.0, closed, spec, pose(15, 40), NO_ANCHORS, None)
    assert (pending.done, pending.reason, pending.state) == (False, "done_pending", "idle")
    almost = s.tick(wait - SP.replan_period_s, closed, spec, pose(15, 40), NO_ANCHORS, None)
    assert almost.reason == "done_pending"
    d = s.tick(wait, closed, spec, pose(15, 40), NO_ANCHORS, None)
    assert (d.done, d.goal_id, d.goal_xy_m, d.reason, d.state) == (True, -1, None, "done", "done")
    assert len(d.candidates()["id"]) == 0

    s = Scheduler(dataclasses.replace(SP, return_to_start=True))
    start = pose(15, 40)
    first = s.tick(0.0, corridor(), spec, start, NO_ANCHORS, None)
    assert not first.done
    # The goal is held while done is pending.
    pending = s.tick(1.0, closed, spec, pose(15, 20), NO_ANCHORS, None)
    assert (pending.reason, pending.goal_id, pending.state) == ("done_pending", 1, "goal")
    back = s.tick(1.0 + wait, closed, spec, pose(15, 20), NO_ANCHORS, None)
    assert (back.done, back.reason, back.goal_id) == (True, "done:return_to_start", 2)
    assert back.state == "goal"
    np.testing.assert_allclose(back.goal_xy_m, start[:2])
    held = s.tick(2.0 + wait, closed, spec, pose(15, 30), NO_ANCHORS, None)
    assert (held.reason, held.goal_id) == ("done:returning", 2)
    end = s.tick(2.1 + wait, closed, spec, start, NO_ANCHORS, status(back, "succeeded"))
    assert (end.done, end.reason, end.goal_id) == (True, "done", -1)


def test_unreachable_frontiers_mean_done_but_a_boxed_in_robot_does_not():
    occ = corridor()
    occ[:, 30] = OCCUPIED  # robot between a wall and the closed right end ...
    occ[:, 91] = OCCUPIED
    s = Scheduler()
    s.tick(0.0, occ, spec_for(occ), pose(15, 60), NO_ANCHORS, None)
    d = s.tick(SP.done_confirm_s, occ, spec_for(occ), pose(15, 60), NO_ANCHORS, None)
    assert d.done and d.reason == "done"
    walled = np.full((40, 40), OCCUPIED, np.int8)
    b = Scheduler().tick(0.0, walled, spec_for(walled), pose(20, 20), NO_ANCHORS, None)
    assert (b.done, b.reason, b.goal_id) == (False, "robot_cell_blocked", -1)


def test_each_strategy_picks_its_frontier_on_the_gap_room():
    occ = gap_room()
    spec = spec_for(occ)
    robot = pose(90, 30)
    picks = {}
    for strategy in ("nearest", "explore_lite", "utility"):
        d = Scheduler(with_strategy(strategy)).tick(0.0, occ, spec, robot, NO_ANCHORS, None)
        picks[strategy] = d
    f = picks["nearest"].frontiers
    # Raster order: the open side (right, from row 10) comes before the gap (left, from row 79).
    assert f.size_cells.tolist() == [160, 22]
    side, gap = 0, 1
    t = picks["nearest"].terms
    assert t.cost_m[gap] < t.cost_m[side] and picks["nearest"].frontier_id == gap
    u = SP.utility
    lite = u.potential_scale * t.cost_m - u.gain_scale * f.size_cells * RES
    assert lite[side] < lite[gap] and picks["explore_lite"].frontier_id == side
    assert picks["utility"].frontier_id == side and picks["utility"].choice == "geometric"

    anchor = np.array([[*f.goal_xy_m[gap], 0.9]])  # a doorway anchor at the gap
    util = Scheduler(with_strategy("utility")).tick(0.0, occ, spec, robot, anchor, None)
    assert util.frontier_id == side and util.utility == pytest.approx(util.reference_utility)
    door = Scheduler(with_strategy("doorway")).tick(0.0, occ, spec, robot, anchor, None)
    assert door.frontier_id == gap and door.choice == "anchor_bonus_retained"


def test_bad_inputs_raise_value_errors():
    occ = corridor()
    spec = spec_for(occ)
    s = Scheduler()
    with pytest.raises(ValueError, match="robot_xyyaw"):
        s.tick(0.0, occ, spec, np.zeros(2), NO_ANCHORS, None)
    with pytest.raises(ValueError, match="int8"):
        s.tick(0.0, occ.astype(np.int32), spec, pose(15, 40), NO_ANCHORS, None)
    d = s.tick(0.0, occ, spec, pose(15, 40), NO_ANCHORS, None)
    with pytest.raises(ValueError, match="state"):
        s.tick(0.1, occ, spec, pose(15, 40), NO_ANCHORS, {"goal_id": d.goal_id, "state": "lost"})
    with pytest.raises(ValueError, match="goal_id"):
        s.tick(0.1, occ, spec, pose(15, 40), NO_ANCHORS, {"state": "active"})
    with pytest.raises(ValueError, match="switch_ratio"):
        SchedulerParams(switch_ratio=0.5)


def test_an_unknown_map_is_waiting_not_done():
    blank = np.full((40, 40), -1, np.int8)
    d = Scheduler().tick(0.0, blank, spec_for(blank), pose(20, 20), NO_ANCHORS, None)
    assert (d.done, d.reason, d.goal_id, d.state) == (False, "waiting_for_map", -1, "idle")


def test_an_aborted_return_to_start_is_not_retried():
    closed = corridor(left_open=False, right_open=False)
    spec = spec_for(closed)
    s = Scheduler(dataclasses.replace(SP, return_to_start=True, done_confirm_s=0.0))
    back = s.tick(0.0, closed, spec, pose(15, 40), NO_ANCHORS, None)
    assert back.reason == "done:return_to_start"
    end = s.tick(0.1, closed, spec, pose(15, 40), NO_ANCHORS, status(back, "aborted"))
    assert (end.reason, end.goal_id) == ("done", -1)
    assert s.blacklist_xy_m.shape == (0, 2)


def test_summary_and_status_are_json_ready():
    occ = corridor()
    s = Scheduler()
    d = s.tick(0.0, occ, spec_for(occ), pose(15, 40), NO_ANCHORS, None)
    summary = json.loads(json.dumps(d.summary()))
    assert summary["goal_id"] == 1 and summary["n_candidates"] == 2
    assert summary["reason"] == "new_goal:initial" and summary["goal_xy_m"] == list(d.goal_xy_m)
    assert summary["state"] == "goal"
    st = json.loads(json.dumps(s.status()))
    assert st["strategy"] == SP.utility.strategy
    assert st["counters"]["goals_issued"] == 1 and st["last_decision"]["goal_id"] == 1


@pytest.mark.parametrize("hold", [True, False])
def test_a_goal_keeps_its_anchor_bonus_when_the_anchor_decays_out_of_view(hold):
    occ = corridor()
    spec = spec_for(occ)
    p = dataclasses.replace(
        SP, path_cost=PathCostParams(downsample_cells=1), hold_anchor_bonus=hold
    )
    robot = pose(15, 50)  # the corridor's middle: both ends equal without anchors
    plain = Scheduler(p).tick(0.0, occ, spec, robot, NO_ANCHORS, None)
    other = plain.frontier_id
    loser = 1 - other
    near = plain.frontiers.goal_xy_m[loser] + [0.0, 0.3]
    s = Scheduler(p)
    first = s.tick(0.0, occ, spec, robot, np.array([[*near, 0.7]]), None)
    assert first.frontier_id == loser and first.choice == "anchor_bonus_retained"
    # The robot has drifted toward the other end and the anchor decayed below activation:
    # by this tick's scores alone the other end clearly beats the goal.
    other_col = int(plain.frontiers.goal_rc[other][1])
    drifted = pose(15, 50 + 0.6 * (other_col - 50))
    later = s.tick(SP.replan_period_s, occ, spec, drifted, NO_ANCHORS, None)  # none active
    t = later.terms
    assert t.anchor.max() == 0.0
    assert exceeds_by_ratio(t.score[other], t.score[loser], SP.switch_ratio, SP.utility.ratio_floor)
    if hold:
        # Scored with the bonus it was issued with, the goal stays.
        held = t.score[loser] + SP.utility.lambda_anchor * first.anchor
        assert not exceeds_by_ratio(t.score[other], held, SP.switch_ratio, SP.utility.ratio_floor)
        assert (later.goal_id, later.reason) == (first.goal_id, "hysteresis_keep")
    else:
        assert (later.goal_id, later.reason) == (first.goal_id + 1, "hysteresis_switch")
        assert later.frontier_id == other


def test_a_resumed_scheduler_keeps_driving_its_last_goal_and_numbers_on_from_it():
    occ = corridor()
    spec = spec_for(occ)
    s = Scheduler()
    far_end = cell_xy(15, 70)  # the farther end of the corridor: a fresh start picks the other
    s.resume(7, far_end, np.array([1.0, 2.0, 0.0]))
    d = s.tick(0.0, occ, spec, pose(15, 40), NO_ANCHORS, {"goal_id": 7, "state": "active"})
    assert d.goal_id == 7 and not d.done
    np.testing.assert_allclose(d.goal_xy_m, far_end)
    assert s.status()["next_goal_id"] == 8
    # its goal reached, the next one it issues is goal 8
    nxt = s.tick(SP.replan_period_s, occ, spec, pose(15, 69), NO_ANCHORS, {"goal_id": 7, "state": "succeeded"})
    assert nxt.goal_id == 8
