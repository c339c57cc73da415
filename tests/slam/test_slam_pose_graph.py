"""The pose graph on GTSAM's iSAM2: solutions derived by hand on a straight line."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.slam.pose_graph import PoseGraph, PoseGraphParams
from shared.se2 import between, compose

N = 10


def line_graph(params: PoseGraphParams, measured_step_m: float, loop_m: float) -> PoseGraph:
    """Keyframes 0..N along x, each link measuring ``measured_step_m``, then a loop closure
    from keyframe 0 to N measuring ``loop_m``."""
    g = PoseGraph(params)
    g.add_keyframe(np.zeros(3))
    for i in range(1, N + 1):
        g.add_keyframe(np.array([measured_step_m * i, 0.0, 0.0]), np.array([measured_step_m, 0.0, 0.0]))
    g.add_loop(0, N, np.array([loop_m, 0.0, 0.0]))
    return g


def gaussian(sigma_odometry_m: float, sigma_loop_m: float) -> PoseGraphParams:
    return PoseGraphParams(odometry_sigma_xy_m=sigma_odometry_m, loop_sigma_xy_m=sigma_loop_m)


def test_a_loop_closure_spreads_the_drift_over_the_links():
    # True steps are 1 m, odometry says 1.1 m, the closure says keyframe N is 10 m from 0.
    # Minimising N (d - 1.1)^2 / so^2 + (N d - N)^2 / sl^2 over a common step d gives
    # d = (1.1 / so^2 + N / sl^2) / (1 / so^2 + N / sl^2): with so = sl, (1.1 + N) / (1 + N).
    g = line_graph(gaussian(0.02, 0.02), 1.1, 10.0)
    d = (1.1 + N) / (1 + N)
    poses = g.poses()
    np.testing.assert_allclose(poses[:, 0], d * np.arange(N + 1), atol=1e-6)
    np.testing.assert_allclose(poses[:, 1:], 0.0, atol=1e-9)
    assert g.loops == [(0, N)] and len(g) == N + 1


def test_a_tighter_closure_pulls_harder():
    so, sl = 0.02, 0.01
    g = line_graph(gaussian(so, sl), 1.1, 10.0)
    d = (1.1 / so**2 + N / sl**2) / (1 / so**2 + N / sl**2)  # 1.002439...
    assert g.pose(N)[0] == pytest.approx(N * d, abs=1e-6)


def test_the_cauchy_kernel_resists_a_wrong_closure():
    # A closure claiming 5 m where the links add up to 11 m: as a Gaussian it drags keyframe
    # N to N (1.1 + 0.5 N) / (1 + N) = 5.545 m; the Cauchy kernel (3 sigma) leaves it near 11.
    plain = line_graph(gaussian(0.02, 0.02), 1.1, 5.0)
    assert plain.pose(N)[0] == pytest.approx(N * (1.1 + 0.5 * N) / (1 + N), abs=1e-6)
    robust = line_graph(PoseGraphParams(odometry_sigma_xy_m=0.02, loop_sigma_xy_m=0.02,
                                        loop_kernel="cauchy"), 1.1, 5.0)
    assert robust.pose(N)[0] > 10.5


def test_a_square_with_a_yaw_bias_closes():
    # Four sides of four 1 m links; every link turns 0.02 rad too far (a square turns 0.5 pi
    # at each corner). Dead reckoning then misses the start; one closure (keyframe 16 is
    # keyframe 0) brings the far corners back within a few centimetres. The links are as
    # uncertain as the closure (2 cm, 0.01 rad), so that it is they that bend.
    true = [np.zeros(3)]
    for side in range(4):
        for k in range(4):
            turn = 0.5 * math.pi if (k == 3 and side < 3) else 0.0
            true.append(compose(true[-1], np.array([1.0, 0.0, turn])))
    g = PoseGraph(PoseGraphParams(odometry_sigma_xy_m=0.02, odometry_sigma_yaw_rad=0.01))
    g.add_keyframe(true[0])
    reckoned = true[0]
    for i in range(1, len(true)):
        step = between(true[i - 1], true[i]) + np.array([0.0, 0.0, 0.02])
        reckoned = compose(reckoned, step)
        g.add_keyframe(reckoned, step)
    before = np.hypot(*(g.poses()[:, :2] - np.array(true)[:, :2]).T)
    g.add_loop(0, len(true) - 1, between(true[0], true[-1]))
    after = np.hypot(*(g.poses()[:, :2] - np.array(true)[:, :2]).T)
    assert before.max() > 0.5
    assert after.max() < 0.1 * before.max()


def test_bad_input_is_a_value_error():
    g = PoseGraph()
    with pytest.raises(ValueError, match="first keyframe"):
        g.add_keyframe(np.zeros(3), np.zeros(3))
    g.add_keyframe(np.zeros(3))
    with pytest.raises(ValueError, match="needs odometry_xyyaw"):
        g.add_keyframe(np.ones(3))
    with pytest.raises(ValueError, match="3 finite numbers"):
        g.add_keyframe(np.array([0.0, np.inf, 0.0]), np.zeros(3))
    with pytest.raises(ValueError, match="two different keyframes"):
        g.add_loop(0, 0, np.zeros(3))
    with pytest.raises(ValueError, match="loop_sigma_xy_m"):
        PoseGraphParams(loop_sigma_xy_m=0.0)
    with pytest.raises(ValueError, match="loop_kernel"):
        PoseGraphParams(loop_kernel="tukey")


def test_a_closure_long_along_x_pulls_across_it_only():
    # The closure says keyframe N is at (10, 0.2) where the links add up to (11, 0). With a
    # round noise it pulls both ways; with its x variance 1 m^2 (a match along a corridor,
    # slam.closure_covariance) it leaves x to the links (within a centimetre of 11: the links'
    # 0.02 m against the closure's 1 m) and pulls y as the round one does (to 5 mm: the
    # links' yaw noise couples y to the x each leaves).
    so = sl = 0.02

    def graph(cov):
        g = PoseGraph(gaussian(so, sl))
        g.add_keyframe(np.zeros(3))
        for i in range(1, N + 1):
            g.add_keyframe(np.array([1.1 * i, 0.0, 0.0]), np.array([1.1, 0.0, 0.0]))
        g.add_loop(0, N, np.array([10.0, 0.2, 0.0]), cov)
        return g.pose(N)

    p = PoseGraphParams()
    round_ = graph(None)
    long_x = graph(np.diag([1.0, sl**2, p.loop_sigma_yaw_rad**2]))
    assert round_[0] == pytest.approx(N * (1.1 + N) / (1 + N), abs=1e-3)  # 10.545
    assert long_x[0] == pytest.approx(11.0, abs=0.01) and long_x[0] < 11.0
    assert long_x[1] == pytest.approx(round_[1], abs=0.005) and long_x[1] > 0.15
    with pytest.raises(ValueError, match="positive definite"):
        graph(np.diag([1.0, -1.0, 1.0]))
