"""TurtleBot3 kinematics and odometry, checked against hand-computed values."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim_bridge.robot import (
    OdometryParams,
    RobotParams,
    RobotState,
    integrate_pose,
    limit_velocity,
    step_kinematics,
    step_odometry,
)

DT = 0.1


def test_acceleration_limits_then_speed_limits_from_rest():
    p = RobotParams()
    s = RobotState()
    vs, ws = [], []
    for _ in range(7):
        s = step_kinematics(s, (1.0, 5.0), DT, p)
        vs.append(s.v_mps)
        ws.append(s.w_rps)
    dv, dw = p.max_linear_accel_mps2 * DT, p.max_angular_accel_rps2 * DT
    assert vs[0] == pytest.approx(min(dv, p.max_linear_mps))
    assert vs[1:] == pytest.approx([p.max_linear_mps] * 6)
    n = math.ceil(p.max_angular_rps / dw)  # ticks to reach the yaw-rate limit
    assert ws[: n - 1] == pytest.approx([dw * (k + 1) for k in range(n - 1)])
    assert ws[n - 1 :] == pytest.approx([p.max_angular_rps] * (7 - n + 1))


def test_hand_computed_first_ticks():
    # Defaults 2.5 m/s^2 and 3.2 rad/s^2 at 0.1 s: 0.25 m/s and 0.32 rad/s after one tick.
    p = RobotParams()
    v, w = limit_velocity(0.0, 0.0, 1.0, -5.0, DT, p)
    assert (v, w) == pytest.approx((p.max_linear_accel_mps2 * DT, -p.max_angular_accel_rps2 * DT))


def test_deceleration_limit_applies_when_slowing_down():
    p = RobotParams(max_linear_decel_mps2=1.0)
    v, _ = limit_velocity(0.26, 0.0, 0.0, 0.0, DT, p)
    assert v == pytest.approx(0.26 - 1.0 * DT)
    v, _ = limit_velocity(0.05, 0.0, 0.0, 0.0, DT, p)
    assert v == 0.0


def test_reverse_speed_is_clamped_too():
    p = RobotParams()
    v, _ = limit_velocity(-0.2, 0.0, -3.0, 0.0, DT, p)
    assert v == pytest.approx(-p.max_linear_mps)


def test_straight_line_and_quarter_circle():
    x, y, yaw = integrate_pose(0.0, 0.0, math.pi / 2, 0.2, 0.0, 1.0)
    assert (float(x), float(y), float(yaw)) == pytest.approx((0.0, 0.2, math.pi / 2), abs=1e-12)
    # Radius 1 m at pi/2 rad/s for 1 s: a quarter circle to the left.
    x, y, yaw = integrate_pose(0.0, 0.0, 0.0, math.pi / 2, math.pi / 2, 1.0)
    assert (float(x), float(y), float(yaw)) == pytest.approx((1.0, 1.0, math.pi / 2), abs=1e-12)


def test_points_along_one_motion_lie_on_the_arc():
    t = np.linspace(0.1, 1.0, 10)
    x, y, _ = integrate_pose(0.0, 0.0, 0.0, 1.0, 1.0, t)
    np.testing.assert_allclose(x**2 + (y - 1.0) ** 2, 1.0, atol=1e-12)


def test_yaw_is_wrapped():
    s = step_kinematics(RobotState(yaw_rad=3.1, w_rps=1.82), (0.0, 1.82), DT, RobotParams())
    assert s.yaw_rad == pytest.approx(3.1 + 0.182 - 2 * math.pi)


def test_bad_commands_and_params_are_rejected():
    with pytest.raises(ValueError, match="finite"):
        step_kinematics(RobotState(), (math.nan, 0.0), DT, RobotParams())
    with pytest.raises(ValueError, match="time step"):
        step_kinematics(RobotState(), (0.0, 0.0), 0.0, RobotParams())
    with pytest.raises(ValueError, match="max_linear_mps"):
        RobotParams(max_linear_mps=-1.0)


def test_odometry_without_slip_replays_the_motion_in_its_own_frame():
    p = OdometryParams(linear_sigma_frac=0.0, angular_sigma_frac=0.0)
    # The true robot drives 0.1 m along +y and turns 0.2 rad; odometry starts facing +x.
    odom = step_odometry(np.array([1.0, 1.0, 0.0]), np.array([0.0, 0.0, math.pi / 2]),
                         np.array([0.0, 0.1, math.pi / 2 + 0.2]), p, np.random.default_rng(0))
    np.testing.assert_allclose(odom, [1.1, 1.0, 0.2], atol=1e-12)


def test_odometry_slip_is_seeded():
    p = OdometryParams()
    args = (np.zeros(3), np.zeros(3), np.array([0.1, 0.0, 0.1]), p)
    a = step_odometry(*args, np.random.default_rng(3))
    b = step_odometry(*args, np.random.default_rng(3))
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, [0.1, 0.0, 0.1], atol=1e-6)
