"""The SLAM state end to end: a lap of the ring corridor with the sim's odometry drift on."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.slam.bench import Episode, position_errors_m, ring_episode
from services.slam.slam import Slam, SlamParams
from shared.se2 import between, compose

# A lap is about 1390 scans: 1500 come back past the start, where the loop closes.
SCANS = 1500
SEED = 1


def run(ep: Episode, params: SlamParams | None = None):
    slam = Slam(ep.angles_rad, ep.range_min_m, ep.range_max_m, params)
    out = [slam.update(ep.scans[k], ep.odom_xyyaw[k]) for k in range(len(ep.scans))]
    return slam, out


@pytest.fixture(scope="module")
def episode() -> Episode:
    # The sim's odometry model with drift on at its default slip (2 % / 5 % per tick).
    return ring_episode(SCANS, SEED)


@pytest.fixture(scope="module")
def closed(episode):
    return run(episode)


def test_the_loop_closure_corrects_the_drift(episode, closed):
    slam, out = closed
    estimate = np.array([o.pose_xyyaw for o in out])
    err = position_errors_m(estimate, episode.true_xyyaw)
    odom_err = position_errors_m(episode.odom_xyyaw, episode.true_xyyaw)
    # Dead reckoning ends 18.5 cm off after the lap; the estimate under 2 cm (measured 0.8),
    # a tenth of it.
    assert odom_err[-1] > 0.15
    assert err[-1] < 0.1 * odom_err[-1] and err[-1] < 0.02
    assert slam.closures >= 5
    closing = [o.keyframe_index for o in out if o.loop_closed]
    assert closing and all(k > 0 for k in closing)
    # The keyframes that closed the loop sit within 2 cm of the truth.
    kf = slam.keyframes()
    kf_err = position_errors_m(kf.poses_xyyaw, episode.true_xyyaw[kf.scan_index])
    assert kf_err[closing].max() < 0.02


def test_without_closures_the_matcher_alone_drifts_more(episode, closed):
    open_loop, out = run(episode, SlamParams(loop_closing=False))
    assert open_loop.closures == 0
    alone = position_errors_m(np.array([o.pose_xyyaw for o in out]), episode.true_xyyaw)
    with_closures = position_errors_m(np.array([o.pose_xyyaw for o in closed[1]]), episode.true_xyyaw)
    # Scan matching alone already beats the odometry (about 3 cm at the end, against 18.5);
    # closing the loop takes the end error down by a factor of three (to under 1 cm).
    assert alone[-1] > 2 * with_closures[-1]
    assert alone[-1] < position_errors_m(episode.odom_xyyaw, episode.true_xyyaw)[-1]


def test_the_outputs_agree_with_each_other(episode, closed):
    slam, out = closed
    for o, odom in zip(out, episode.odom_xyyaw):
        np.testing.assert_allclose(compose(o.map_to_odom_xyyaw, odom), o.pose_xyyaw, atol=1e-9)
    # The first scan defines the map frame: the odometry's own.
    np.testing.assert_array_equal(out[0].pose_xyyaw, episode.odom_xyyaw[0])
    np.testing.assert_allclose(out[0].map_to_odom_xyyaw, 0.0, atol=1e-12)
    kf = slam.keyframes()
    assert kf.poses_xyyaw.shape == (len(kf.scan_index), 3)
    np.testing.assert_array_equal(kf.ranges, episode.scans[kf.scan_index])
    assert [o.keyframe_index for o in out if o.keyframe] == list(range(len(kf.scan_index)))
    # Keyframes are spaced by the travel or turn that makes one (0.3 m or 0.5 rad), as tracked.
    p = SlamParams()
    steps = between(kf.poses_xyyaw[:-1], kf.poses_xyyaw[1:])
    moved = np.hypot(steps[:, 0], steps[:, 1])
    assert np.all((moved > 0.9 * p.keyframe_distance_m) | (np.abs(steps[:, 2]) > 0.9 * p.keyframe_angle_rad))
    assert kf.scan_index[0] == 0 and slam.closures == sum(o.loop_closed for o in out)
    assert math.isfinite(out[-1].score) and 0.0 < out[-1].score <= 1.0


def test_the_same_inputs_give_the_same_outputs(episode, closed):
    slam, out = closed
    again, out2 = run(episode)
    assert again.closures == slam.closures
    for a, b in zip(out, out2):
        np.testing.assert_array_equal(a.pose_xyyaw, b.pose_xyyaw)
        np.testing.assert_array_equal(a.map_to_odom_xyyaw, b.map_to_odom_xyyaw)
        assert (a.score, a.keyframe_index, a.loop_closed) == (b.score, b.keyframe_index, b.loop_closed)
    np.testing.assert_array_equal(again.keyframes().poses_xyyaw, slam.keyframes().poses_xyyaw)


def test_bad_input_is_a_value_error(episode):
    slam = Slam(episode.angles_rad, episode.range_min_m, episode.range_max_m)
    with pytest.raises(ValueError, match="scan_ranges must have shape"):
        slam.update(episode.scans[0][:10], episode.odom_xyyaw[0])
    with pytest.raises(ValueError, match="odom_xyyaw"):
        slam.update(episode.scans[0], np.array([0.0, np.nan, 0.0]))
    with pytest.raises(ValueError, match="angles_rad must be finite"):
        Slam(np.array([0.0, np.inf]), 0.12, 3.5)
    with pytest.raises(ValueError, match="range_min_m < range_max_m"):
        Slam(episode.angles_rad, 3.5, 0.12)
    with pytest.raises(ValueError, match="keyframe_distance_m"):
        SlamParams(keyframe_distance_m=0.0)


def test_between_scans_the_odometry_carries_the_estimate(episode):
    # The lidar scans every second tick: predict() moves the last estimate by the odometry's
    # step, changes no correction, and the next scan's match starts where it would have.
    ep = episode
    slam = Slam(ep.angles_rad, ep.range_min_m, ep.range_max_m)
    before = slam.predict(ep.odom_xyyaw[0])  # no scan yet: the map frame is the odometry's
    np.testing.assert_array_equal(before.pose_xyyaw, ep.odom_xyyaw[0])
    assert (before.score, before.keyframe, before.loop_closed) == (0.0, False, False)
    slam.update(ep.scans[0], ep.odom_xyyaw[0])
    first = slam.update(ep.scans[2], ep.odom_xyyaw[2])
    mid = slam.predict(ep.odom_xyyaw[3])
    np.testing.assert_allclose(mid.pose_xyyaw, compose(first.pose_xyyaw,
                                                       between(ep.odom_xyyaw[2], ep.odom_xyyaw[3])),
                               atol=1e-12)
    np.testing.assert_allclose(mid.map_to_odom_xyyaw, first.map_to_odom_xyyaw, atol=1e-12)
    assert (mid.score, mid.keyframe, mid.anchor_index) == (0.0, False, first.anchor_index)
    after = slam.update(ep.scans[4], ep.odom_xyyaw[4])
    # The same as skipping tick 3 altogether (the prior is the same up to rounding).
    skip = Slam(ep.angles_rad, ep.range_min_m, ep.range_max_m)
    for k in (0, 2, 4):
        direct = skip.update(ep.scans[k], ep.odom_xyyaw[k])
    np.testing.assert_allclose(after.pose_xyyaw, direct.pose_xyyaw, atol=1e-6)
    assert after.score == pytest.approx(direct.score, abs=1e-6)
    with pytest.raises(ValueError, match="odom_xyyaw"):
        slam.predict(np.array([0.0, np.inf, 0.0]))
