"""Regulated Pure Pursuit: each regulation term against hand-computed commands."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from nav_worlds import RES_M, box

from services.navigator.costmap import CostmapParams, build_layers
from services.navigator.pure_pursuit import RegulatedPurePursuit, RppParams
from shared.grid import GridSpec
from shared.robot import RobotParams

SPEC = GridSpec((-5.0, -5.0), RES_M, (200, 200))
FREE = build_layers(np.zeros(SPEC.shape, np.int8), RES_M, CostmapParams())
# No speed floor, so each regulation term shows on its own.
P = dataclasses.replace(RppParams(), regulated_linear_scaling_min_speed_m_s=0.0)
DT = 0.1
ROBOT = RobotParams()


def _line(x0, y0, x1, y1, n=200):
    return np.stack([np.linspace(x0, x1, n), np.linspace(y0, y1, n)], axis=1)


def _ctrl(path, params=P):
    c = RegulatedPurePursuit(params, CostmapParams())
    c.set_path(path)
    return c


def test_straight_path_full_speed_no_turn():
    c = _ctrl(_line(0, 0, 4, 0))
    cmd = c.compute(np.array([0.0, 0.0, 0.0]), (ROBOT.max_linear_mps, 0.0), FREE, SPEC, DT)
    assert cmd.status == "tracking"
    assert cmd.v_m_s == pytest.approx(ROBOT.max_linear_mps)
    assert cmd.w_rad_s == pytest.approx(0.0, abs=1e-9)
    expected_lookahead = np.clip(
        ROBOT.max_linear_mps * P.lookahead_time_s, P.min_lookahead_m, P.max_lookahead_m
    )
    assert cmd.lookahead_m == pytest.approx(expected_lookahead)
    assert cmd.carrot_xy[0] == pytest.approx(expected_lookahead)


def test_path_behind_rotates_in_place_with_accel_limit():
    c = _ctrl(_line(0, 0, -4, 0))
    cmd = c.compute(np.array([0.0, 0.0, 0.0]), (0.0, 0.0), FREE, SPEC, DT)
    assert cmd.status == "rotating_to_heading"
    assert cmd.v_m_s == 0.0
    assert abs(cmd.w_rad_s) == pytest.approx(ROBOT.max_angular_accel_rps2 * DT)
    left = _ctrl(_line(0, 0, 0, 4)).compute(np.array([0.0, 0.0, 0.0]), (1.0, 1.0), FREE, SPEC, DT)
    assert left.w_rad_s == pytest.approx(
        min(1.0 + ROBOT.max_angular_accel_rps2 * DT, P.rotate_to_heading_angular_vel_rad_s)
    )


def test_curvature_regulation_on_a_circle():
    # A circle of radius R tangent to the robot's heading: every carrot on it has curvature 1/R.
    radius = 0.45
    a = np.linspace(0, np.pi / 2, 400)
    path = np.stack([radius * np.sin(a), radius * (1 - np.cos(a))], axis=1)
    path = np.vstack([path, path[-1] + _line(0, 0, -0.001, 2.0, 50)[1:]])  # long enough
    c = _ctrl(path)
    cmd = c.compute(np.array([0.0, 0.0, 0.0]), (0.1, 0.0), FREE, SPEC, DT)
    assert cmd.status == "tracking"
    expected_v = ROBOT.max_linear_mps * radius / P.regulated_linear_scaling_min_radius_m
    assert cmd.v_m_s == pytest.approx(expected_v, rel=1e-3)
    assert cmd.w_rad_s == pytest.approx(expected_v / radius, rel=1e-3)


def test_cost_regulation_near_a_wall():
    occ = np.zeros(SPEC.shape, np.int8)
    box(occ, SPEC, -5.0, 0.4, 5.0, 0.4)  # a wall 0.4 m left of the path (cell centres)
    layers = build_layers(occ, RES_M, CostmapParams())
    c = _ctrl(_line(0, 0, 4, 0))
    pose = np.array([0.0, 0.0, 0.0])
    d = layers.distance_m[tuple(SPEC.world_to_cell(pose[:2]))]
    cmd = c.compute(pose, (ROBOT.max_linear_mps, 0.0), layers, SPEC, DT)
    assert d < P.cost_scaling_dist_m
    assert cmd.v_m_s == pytest.approx(
        ROBOT.max_linear_mps * P.cost_scaling_gain * d / P.cost_scaling_dist_m
    )


def test_speed_floor_applies_after_regulation():
    floor = RppParams().regulated_linear_scaling_min_speed_m_s
    params = dataclasses.replace(P, regulated_linear_scaling_min_speed_m_s=floor)
    radius = 0.3
    a = np.linspace(0, np.pi, 400)
    path = np.stack([radius * np.sin(a), radius * (1 - np.cos(a))], axis=1)
    cmd = _ctrl(path, params).compute(np.array([0.0, 0.0, 0.0]), (0.0, 0.0), FREE, SPEC, DT)
    assert cmd.v_m_s == pytest.approx(min(floor, ROBOT.max_linear_mps))


def test_approach_slows_down_near_the_path_end():
    c = _ctrl(_line(0, 0, 0.3, 0, 31))
    cmd = c.compute(np.array([0.0, 0.0, 0.0]), (0.0, 0.0), FREE, SPEC, DT)
    expected = max(
        ROBOT.max_linear_mps * 0.3 / P.approach_velocity_scaling_dist_m,
        P.min_approach_linear_velocity_m_s,
    )
    assert cmd.v_m_s == pytest.approx(expected)


def test_collision_ahead_stops_the_robot():
    occ = np.zeros(SPEC.shape, np.int8)
    box(occ, SPEC, 0.3, -1.0, 0.35, 1.0)  # a wall across the path, 0.3 m ahead
    layers = build_layers(occ, RES_M, CostmapParams())
    c = _ctrl(_line(0, 0, 4, 0))
    cmd = c.compute(np.array([0.0, 0.0, 0.0]), (ROBOT.max_linear_mps, 0.0), layers, SPEC, DT)
    assert cmd.status == "collision_imminent" and cmd.v_m_s == 0.0 and cmd.w_rad_s == 0.0
    far = np.zeros(SPEC.shape, np.int8)
    box(far, SPEC, 2.0, -1.0, 2.05, 1.0)  # well beyond one second of travel
    cmd = _ctrl(_line(0, 0, 4, 0)).compute(
        np.array([0.0, 0.0, 0.0]),
        (ROBOT.max_linear_mps, 0.0),
        build_layers(far, RES_M, CostmapParams()),
        SPEC,
        DT,
    )
    assert cmd.status == "tracking"


def test_robot_inside_inflation_may_drive_out():
    occ = np.zeros(SPEC.shape, np.int8)
    box(occ, SPEC, -0.15, -1.0, -0.15, 1.0)  # wall 0.15 m behind: robot is inside inflated space
    layers = build_layers(occ, RES_M, CostmapParams())
    cmd = _ctrl(_line(0, 0, 4, 0)).compute(np.array([0.0, 0.0, 0.0]), (0.0, 0.0), layers, SPEC, DT)
    assert cmd.status == "tracking" and cmd.v_m_s > 0.0


def test_no_path_and_bad_input():
    c = RegulatedPurePursuit()
    assert c.compute(np.zeros(3), (0.0, 0.0), FREE, SPEC, DT).status == "no_path"
    with pytest.raises(ValueError, match="path_xy"):
        c.set_path(np.zeros((3, 3)))
    with pytest.raises(ValueError, match="pose_xyyaw"):
        c.compute(np.array([0.0, np.nan, 0.0]), (0.0, 0.0), FREE, SPEC, DT)


def _drive(ctrl, layers, pose, steps):
    """Closed loop on the controller alone: each command applied for one period. Returns the
    final pose, the least obstacle distance met and the statuses seen."""
    from services.navigator.pure_pursuit import _unicycle

    v = w = 0.0
    least, seen = np.inf, set()
    for _ in range(steps):
        cmd = ctrl.compute(pose, (v, w), layers, SPEC, DT)
        v, w = cmd.v_m_s, cmd.w_rad_s
        pose = _unicycle(pose, v, w, np.array([DT]))[0]
        least = min(least, float(ctrl._distance_at(pose[None, :2], layers, SPEC)[0]))
        seen.add(cmd.status)
    return pose, least, seen


def test_close_tracking_keeps_the_passage_radius_round_an_inner_corner():
    # A left turn at (1, 0) round a block whose corner (0.7, 0.3) is 0.3 m from the path (the
    # planner's passage radius is 0.27): the arc to a carrot past the corner cuts inside.
    occ = np.zeros(SPEC.shape, np.int8)
    box(occ, SPEC, -2.0, 0.3, 0.7, 3.0)
    layers = build_layers(occ, RES_M, CostmapParams())
    path = np.concatenate([_line(-2, 0, 1, 0, 61), _line(1, 0.05, 1, 3, 60)])
    start = np.array([-0.5, 0.0, 0.0])
    plain = dataclasses.replace(RppParams(), use_close_tracking=False)
    end_plain, least_plain, seen_plain = _drive(_ctrl(path, plain), layers, start, 80)
    end, least, seen = _drive(_ctrl(path, RppParams()), layers, start, 80)
    assert least_plain < ROBOT.passage_radius_m - 0.015  # 0.251 m: 2 cm inside
    assert "tracking_close" not in seen_plain
    assert least >= ROBOT.passage_radius_m and "tracking_close" in seen
    assert "collision_imminent" not in seen | seen_plain
    # Round the corner as far in the same time (8 s): nothing is given up for the margin.
    assert end[1] >= 0.55 and end_plain[1] >= 0.55 and abs(end[0] - 1.0) < 0.08


def test_close_tracking_never_stops_the_robot_in_a_passage_narrower_than_its_radius():
    # Wall cells centred 0.275 m either side of the path, 5 mm outside the passage radius: the
    # robot starts 3 cm off the path, inside it, turned 0.2 rad toward a wall, and still drives
    # on at every step (at the default speed floor) without nearing the footprint.
    occ = np.zeros(SPEC.shape, np.int8)
    box(occ, SPEC, -2.0, 0.275, 3.0, 0.5)
    box(occ, SPEC, -2.0, -0.5, 3.0, -0.275)
    layers = build_layers(occ, RES_M, CostmapParams())
    ctrl = _ctrl(_line(-1.5, 0, 3, 0), RppParams())
    end, least, seen = _drive(ctrl, layers, np.array([-1.0, 0.03, 0.2]), 60)
    assert "collision_imminent" not in seen and "tracking_close" in seen
    assert end[0] > 0.4  # 6 s at the 0.25 m/s floor: 1.5 m less the turn back to the path
    assert least > ROBOT.footprint_radius_m
