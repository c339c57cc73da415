"""NavigateToPose core driving an in-process kinematic unicycle on hand-made maps."""

from __future__ import annotations

import numpy as np
import pytest
from nav_worlds import box, clearance_m, closed_room, drive, room

from services.navigator.navigator import Navigator, NavigatorParams
from shared.robot import RobotParams

P = NavigatorParams()
ROBOT = RobotParams()


def _cluttered():
    occ, spec = room(6.0, 6.0)
    box(occ, spec, 1.5, 0.0, 1.8, 3.5)
    box(occ, spec, 3.2, 2.5, 3.5, 6.0)
    box(occ, spec, 4.3, 1.0, 4.8, 1.6)
    box(occ, spec, 2.2, 4.2, 2.6, 4.6)
    return occ, spec


def _two_gaps():
    """A wall across the room with gap A (low, on the short route) and gap B (high)."""
    occ, spec = room(6.0, 6.0)
    box(occ, spec, 2.9, 0.0, 3.1, 1.6)
    box(occ, spec, 2.9, 2.4, 3.1, 4.6)
    box(occ, spec, 2.9, 5.4, 3.1, 6.0)
    a_closed = occ.copy()
    box(a_closed, spec, 2.9, 1.6, 3.1, 2.4)
    both_closed = a_closed.copy()
    box(both_closed, spec, 2.9, 4.6, 3.1, 5.4)
    return occ, a_closed, both_closed, spec


def test_drives_through_clutter_to_the_goal_without_entering_inflated_space():
    occ, spec = _cluttered()
    nav = Navigator()
    nav.set_goal("g1", (5.2, 5.2))
    outs, poses = drive(nav, np.array([0.7, 0.7, 0.0]), lambda t: occ, spec, 120.0)
    final = outs[-1].status
    assert final["state"] == "succeeded" and final["goal_id"] == "g1"
    assert np.hypot(*(poses[-1, :2] - [5.2, 5.2])) <= P.goal_tolerance_m + 0.05
    clearance = min(clearance_m(occ, spec, p[:2]) for p in poses)
    assert clearance > ROBOT.footprint_radius_m
    assert final["recoveries"] == 0
    states = [o.status["state"] for o in outs]
    assert states[0] == "active" and set(states[:-1]) == {"active"}


def test_status_reports_path_and_distance_remaining():
    occ, spec = _cluttered()
    nav = Navigator()
    assert nav.tick(0.0, np.array([0.7, 0.7, 0.0]), occ, spec).status["state"] == "idle"
    nav.set_goal("g1", (5.2, 5.2))
    assert nav.status()["state"] == "accepted"
    out = nav.tick(0.1, np.array([0.7, 0.7, 0.0]))
    s = out.status
    assert s["state"] == "active" and s["plan_status"] == "ok"
    assert s["path_xy"].shape[1] == 2 and len(s["path_xy"]) > 10
    path_len = float(np.hypot(*np.diff(s["path_xy"], axis=0).T).sum())
    assert s["distance_remaining_m"] == pytest.approx(path_len, rel=0.05)
    assert s["distance_remaining_m"] > np.hypot(4.5, 4.5)


def test_unreachable_goal_aborts_at_once():
    occ, spec = closed_room()
    nav = Navigator()
    nav.set_goal("u", (4.5, 4.5))
    outs, _ = drive(nav, np.array([1.0, 1.0, 0.0]), lambda t: occ, spec, P.goal_timeout_s)
    final = outs[-1].status
    assert final["state"] == "aborted" and final["reason"] == "unreachable"
    assert len(outs) == 1 and outs[-1].cmd_v == 0.0


def test_goal_outside_the_map_aborts():
    occ, spec = _cluttered()
    nav = Navigator()
    nav.set_goal("far", (50.0, 5.0))
    out = nav.tick(0.0, np.array([0.7, 0.7, 0.0]), occ, spec)
    assert out.status["state"] == "aborted" and out.status["reason"] == "goal_outside_map"


def test_blocked_route_with_open_alternative_replans_through_it():
    occ, a_closed, _, spec = _two_gaps()
    nav = Navigator()
    nav.set_goal("g", (5.0, 1.0))
    first = {}

    def remember(t, pose, out):
        if "path" not in first and out.status["state"] == "active":
            first["path"] = out.status["path_xy"].copy()

    outs, poses = drive(
        nav,
        np.array([1.0, 1.0, 0.0]),
        lambda t: occ if t < 3.0 else a_closed,
        spec,
        150.0,
        on_tick=remember,
    )
    final = outs[-1].status
    assert final["state"] == "succeeded"
    assert first["path"][:, 1].max() < 3.0  # first route: through gap A
    assert poses[:, 1].max() > 4.6  # driven route: through gap B
    assert min(clearance_m(a_closed, spec, p[:2]) for p in poses[30:]) > ROBOT.footprint_radius_m


def test_blocked_route_triggers_recoveries_then_a_replan():
    occ, a_closed, both_closed, spec = _two_gaps()
    reopen_s = 15.0
    nav = Navigator()
    nav.set_goal("g", (5.0, 1.0))
    seen = []

    def record(t, pose, out):
        if out.status["recovery"] and (not seen or seen[-1] != out.status["recovery"]):
            seen.append(out.status["recovery"])

    def world(t):
        return occ if t < 3.0 else (both_closed if t < reopen_s else a_closed)

    outs, poses = drive(nav, np.array([1.0, 1.0, 0.0]), world, spec, 200.0, on_tick=record)
    final = outs[-1].status
    assert final["state"] == "succeeded"
    assert final["recoveries"] >= 1 and final["last_failure"] == "unreachable"
    assert seen[: len(P.recovery.sequence)] == list(P.recovery.sequence)[: len(seen)]
    assert final["path_xy"][:, 1].max() > 4.6 or poses[:, 1].max() > 4.6


def test_no_alternative_aborts_after_the_recoveries():
    occ, _, both_closed, spec = _two_gaps()
    nav = Navigator()
    nav.set_goal("g", (5.0, 1.0))
    outs, _ = drive(
        nav, np.array([1.0, 1.0, 0.0]), lambda t: occ if t < 3.0 else both_closed, spec, 300.0
    )
    final = outs[-1].status
    assert final["state"] == "aborted" and final["reason"] == "recoveries_exhausted"
    assert final["recoveries"] == P.max_recoveries


def test_no_progress_starts_a_recovery():
    occ, spec = _cluttered()
    nav = Navigator()
    nav.set_goal("g", (5.2, 5.2))
    pose = np.array([0.7, 0.7, 0.0])  # a robot that never moves
    t, out = 0.0, None
    while t < P.progress_time_allowance_s + 1.0:
        out = nav.tick(t, pose, occ, spec)
        if out.status["recoveries"]:
            break
        t = round(t + 0.1, 9)
    assert out.status["recoveries"] == 1 and out.status["last_failure"] == "no_progress"
    assert out.status["recovery"] == P.recovery.sequence[0]
    assert t == pytest.approx(P.progress_time_allowance_s + 0.1, abs=0.11)


def test_spin_recovery_turns_its_angle():
    occ, spec = _cluttered()
    nav = Navigator()
    nav.set_goal("g", (5.2, 5.2))
    pose = np.array([0.7, 0.7, 0.0])
    t, turned, spinning = 0.0, 0.0, False
    while t < 40.0:
        out = nav.tick(t, pose, occ, spec)
        if out.status["recovery"] == "spin":
            spinning = True
            pose[2] += out.cmd_w * 0.1  # only the spin moves the robot
            turned += out.cmd_w * 0.1
        elif spinning:
            break
        t = round(t + 0.1, 9)
    assert turned == pytest.approx(
        P.recovery.spin_dist_rad, abs=P.recovery.spin_max_vel_rad_s * 0.1
    )


def test_new_goal_preempts_and_the_old_one_is_canceled():
    occ, spec = _cluttered()
    nav = Navigator()
    nav.set_goal("a", (5.2, 5.2))
    pose = np.array([0.7, 0.7, 0.0])
    nav.tick(0.0, pose, occ, spec)
    assert nav.set_goal("a", (5.2, 5.2)) is None  # same goal again: no-op
    preempted = nav.set_goal("b", (0.7, 5.0))
    assert preempted["goal_id"] == "a" and preempted["state"] == "canceled"
    out = nav.tick(0.1, pose)
    assert [f["goal_id"] for f in out.finished] == ["a"] and out.finished[0]["state"] == "canceled"
    assert out.status["goal_id"] == "b" and out.status["state"] == "active"
    assert nav.tick(0.2, pose).finished == []
    nav.cancel()
    out = nav.tick(0.3, pose)
    assert out.status["state"] == "canceled" and out.cmd_v == 0.0 and out.cmd_w == 0.0


def test_goal_timeout_aborts():
    occ, spec = _cluttered()
    nav = Navigator(NavigatorParams(goal_timeout_s=2.0))
    nav.set_goal("g", (5.2, 5.2))
    outs, _ = drive(nav, np.array([0.7, 0.7, 0.0]), lambda t: occ, spec, 10.0)
    assert outs[-1].status["state"] == "aborted" and outs[-1].status["reason"] == "timeout"
    assert len(outs) == pytest.approx(2.0 / 0.1 + 2, abs=1)


def test_waits_for_a_map_and_rejects_bad_input():
    nav = Navigator()
    nav.set_goal("g", (1.0, 1.0))
    out = nav.tick(0.0, np.zeros(3))
    assert out.status["state"] == "accepted" and out.cmd_v == 0.0
    with pytest.raises(ValueError, match="goal xy"):
        nav.set_goal("h", (np.nan, 1.0))
    with pytest.raises(ValueError, match="pose_xyyaw"):
        nav.tick(0.1, np.zeros(2))
    occ, spec = _cluttered()
    with pytest.raises(ValueError, match="GridSpec"):
        nav.tick(0.1, np.zeros(3), occ)
    with pytest.raises(ValueError, match="shape"):
        nav.set_map(occ[:-1], spec)


def test_a_cell_that_read_occupied_stays_an_obstacle_for_obstacle_memory_s():
    occ, spec = room(3.0, 3.0)
    flicker = occ.copy()
    flicker[30, 30] = 100  # a wall-face cell that reads occupied at one scan, free at the next
    nav = Navigator()
    memory = P.obstacle_memory_s
    nav.set_map(flicker, spec, 0.0)
    assert nav.layers.nav2[30, 30] == 254
    nav.set_map(occ, spec, 1.0)
    assert nav.layers.nav2[30, 30] == 254  # remembered
    nav.set_map(occ, spec, memory - 0.1)
    assert nav.layers.nav2[30, 30] == 254
    nav.set_map(occ, spec, memory)
    assert nav.layers.nav2[30, 30] < 253  # forgotten after obstacle_memory_s
    # Without a time (or with the memory off) the costmap is the map as it is.
    plain = Navigator()
    plain.set_map(flicker, spec)
    plain.set_map(occ, spec)
    assert plain.layers.nav2[30, 30] < 253
    off = Navigator(NavigatorParams(obstacle_memory_s=0.0))
    off.set_map(flicker, spec, 0.0)
    off.set_map(occ, spec, 1.0)
    assert off.layers.nav2[30, 30] < 253
    # A reset (a new episode) forgets it.
    nav.set_map(flicker, spec, 10.0)
    nav.reset()
    nav.set_map(occ, spec, 11.0)
    assert nav.layers.nav2[30, 30] < 253


def test_a_robot_that_cut_a_corner_to_within_its_footprint_drives_away_from_it():
    # A wall corner whose last cell centre is (2.025, 2.025); the robot 0.2215 m from it, as
    # pure pursuit left one at a corner in a house episode. One cell on along its heading the
    # distance layer reads less than at its own cell, though the robot moves away.
    occ, spec = room(6.0, 6.0)
    box(occ, spec, 0.0, 1.95, 2.0, 2.0)
    box(occ, spec, 1.95, 0.0, 2.0, 2.0)
    box(occ, spec, 2.55, 0.0, 2.6, 3.0)  # a wall 0.35 m to its right: the way is up
    start = np.array([2.025 + 0.195, 2.025 + 0.105, 2.06])
    assert abs(clearance_m(occ, spec, start[:2]) - 0.2215) < 1e-3
    nav = Navigator()
    nav.set_goal("g", (2.5, 5.0))
    outs, poses = drive(nav, start, lambda t: occ, spec, 60.0)
    final = outs[-1].status
    assert final["state"] == "succeeded" and final["recoveries"] == 0, final
    assert min(clearance_m(occ, spec, p[:2]) for p in poses) >= ROBOT.footprint_radius_m


def test_a_resumed_goal_follows_the_path_it_was_given_and_replans_when_that_is_blocked():
    """A restarted navigator takes up its predecessor's goal and path (nav/status)
    instead of planning anew; a path blocked on its costmap is planned anew."""
    occ, spec = _cluttered()
    first = Navigator()
    first.set_goal("g1", (5.2, 5.2))
    outs, poses = drive(first, np.array([0.7, 0.7, 0.0]), lambda t: occ, spec, 3.0)
    path = outs[-1].status["path_xy"]
    pose = poses[-1]
    assert outs[-1].status["state"] == "active" and len(path) > 20
    second = Navigator()
    second.resume("g1", (5.2, 5.2), path)
    out = second.tick(3.1, pose, occ, spec)
    nearest = int(np.argmin(((path - pose[:2]) ** 2).sum(axis=1)))
    assert second.replans == 0 and out.status["state"] == "active" and out.cmd_v > 0.0
    np.testing.assert_array_equal(out.status["path_xy"], path[nearest:])
    # The same goal re-sent by the scheduler changes nothing; the path is followed to the goal.
    second.set_goal("g1", (5.2, 5.2))
    outs, _ = drive(second, pose, lambda t: occ, spec, 120.0)
    assert outs[-1].status["state"] == "succeeded"
    # A wall across the given path: planned anew around it.
    blocked = occ.copy()
    r, c = spec.world_to_cell(path[nearest + 10])
    blocked[max(r - 3, 0):r + 4, max(c - 3, 0):c + 4] = 100
    third = Navigator()
    third.resume("g1", (5.2, 5.2), path)
    out = third.tick(3.1, pose, blocked, spec)
    assert third.replans == 1
    assert not np.array_equal(out.status["path_xy"], path[nearest:])
