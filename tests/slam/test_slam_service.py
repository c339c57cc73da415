"""The SLAM service over real Zenoh on loopback: fed frames of the synthetic ring corridor as
the sim would send them (one at a time, each answered before the next), it publishes one
``slam/pose`` per tick, the core's estimate bit for bit, which tracks the truth where a
biased odometry does not; it joins nothing while ``run.pose_source`` is odometry; a bad scan
still gets a pose; a restarted one goes on from the last correction."""

from __future__ import annotations

import json
import time

import numpy as np
import pytest
from bus_helpers import ODOMETRY_RUN, Collector

from services.slam.bench import position_errors_m, ring_episode
from services.slam.service import SlamService
from services.slam.slam import Slam, SlamParams
from shared.messages import Header, SimFrame, SlamPose
from shared.run_params import RunParams
from shared.schema import encode
from shared.se2 import between, compose
from sim_bridge.robot import OdometryParams

EP = "slam-1"
TICKS = 400  # 8.8 m along the ring, round its first corner
SLAM_RUN = RunParams(pose_source="slam")


@pytest.fixture(scope="module")
def drive():
    """The ring episode's truth and scans (lidar noise on), with an odometry that reads 2 %
    long and turns 1 mrad a tick too far: a miscalibrated wheel, which dead reckoning never
    takes back."""
    ep = ring_episode(TICKS, 4, OdometryParams(drift=False))
    odom = np.empty_like(ep.true_xyyaw)
    odom[0] = ep.true_xyyaw[0]
    for k in range(1, TICKS):
        step = between(ep.true_xyyaw[k - 1], ep.true_xyyaw[k]) * [1.02, 1.02, 1.0] + [0.0, 0.0, 1e-3]
        odom[k] = compose(odom[k - 1], step)
    return ep, odom


def frame(ep, odom, k, episode=EP, beams=None, tick=None):
    """Tick ``tick`` (default ``k``) with the truth, odometry and scan of step ``k``."""
    scan = ep.scans[k] if beams is None else ep.scans[k][:beams]
    tick = k if tick is None else tick
    return SimFrame(header=Header(tick=tick, sim_time_s=0.1 * tick, episode=episode),
                    pose_xyyaw=ep.true_xyyaw[k], odom_xyyaw=odom[k], velocity_vw=np.zeros(2),
                    scan_m=scan, scan_angle_min_rad=float(ep.angles_rad[0]),
                    scan_angle_increment_rad=float(ep.angles_rad[1] - ep.angles_rad[0]),
                    scan_range_min_m=ep.range_min_m, scan_range_max_m=ep.range_max_m)


def play(client, poses, frames):
    """Each frame, then its pose, before the next (the lockstep sim waits likewise)."""
    start = len(poses.items)
    for i, f in enumerate(frames):
        client.put("doorway/tb3/sim/frame", encode(f))
        poses.wait(start + i + 1)
    return poses.items[start:]


def test_the_poses_are_the_cores_and_track_the_truth_where_the_odometry_drifts(loopback, drive):
    ep, odom = drive
    loopback.add(SlamService(SlamParams(), loopback.bus, run=SLAM_RUN))
    client = loopback.connect()
    reply = loopback.query("doorway/tb3/slam/reset", {"episode": EP})
    assert reply == {"pose_source": "slam", "started": "at the episode's start"}
    poses = Collector(client, "doorway/tb3/slam/pose", SlamPose)
    got = play(client, poses, [frame(ep, odom, k) for k in range(TICKS)])
    assert [p.header.tick for p in got] == list(range(TICKS))
    estimate = np.array([p.pose_xyyaw for p in got])
    core = Slam(ep.angles_rad, ep.range_min_m, ep.range_max_m, SlamParams())
    want = [core.update(ep.scans[k], odom[k]) for k in range(TICKS)]
    np.testing.assert_array_equal(estimate, [w.pose_xyyaw for w in want])
    np.testing.assert_array_equal(got[-1].map_to_odom_xyyaw, want[-1].map_to_odom_xyyaw)
    # pose = map_to_odom * odom, as REP 105's transforms chain.
    np.testing.assert_allclose(compose(got[-1].map_to_odom_xyyaw, odom[-1]), estimate[-1], atol=1e-9)
    err = position_errors_m(estimate, ep.true_xyyaw)
    odom_err = position_errors_m(odom, ep.true_xyyaw)
    rmse, odom_rmse = (float(np.sqrt(np.mean(e ** 2))) for e in (err, odom_err))
    # Measured: 2.1 cm against the odometry's 79 cm.
    assert rmse < 0.03 and odom_rmse > 5 * rmse
    assert got[-1].keyframes == sum(w.keyframe for w in want) and got[-1].keyframes > 10
    # The keyframes the map follows: each tick names the newest keyframe and where it is; a
    # keyframe tick carries all of them, as the core has them after that tick.
    keys = [k for k, w in enumerate(want) if w.keyframe]
    assert [got[k].keyframe_index for k in keys] == list(range(len(keys)))
    assert all(len(got[k].keyframe_poses_xyyaw) == 0 for k in range(TICKS) if k not in keys)
    last = keys[-1]
    np.testing.assert_array_equal(got[last].keyframe_poses_xyyaw[-1], want[last].pose_xyyaw)
    np.testing.assert_array_equal(got[-1].keyframe_pose_xyyaw, want[last].pose_xyyaw)
    assert got[-1].keyframe_index == len(keys) - 1 and got[-1].keyframe_base == 0
    np.testing.assert_array_equal(got[last].keyframe_poses_xyyaw, core.keyframes().poses_xyyaw)
    status = loopback.query("doorway/tb3/slam/status")
    assert status["estimating"] and status["dead_reckoned"] == 0 and status["published"] == {
        "slam/pose": TICKS}

    # A scan of another geometry is counted and still answered, from the last correction.
    bad = play(client, poses, [frame(ep, odom, TICKS - 1, beams=100, tick=TICKS)])
    np.testing.assert_allclose(bad[0].pose_xyyaw, compose(got[-1].map_to_odom_xyyaw, odom[-1]),
                               atol=1e-12)
    status = loopback.query("doorway/tb3/slam/status")
    assert status["rejected"] == {"bad_scan": 1} and status["dead_reckoned"] == 1


def test_a_tick_between_the_lidars_scans_gets_the_estimate_the_odometry_carries(loopback, drive):
    # The sim scans every second tick (the LDS-01's 5 Hz), from tick 1 here: a tick without a
    # scan is no bad scan and gets the core's predict(), before the first scan the odometry.
    ep, odom = drive
    loopback.add(SlamService(SlamParams(), loopback.bus, run=SLAM_RUN))
    client = loopback.connect()
    loopback.query("doorway/tb3/slam/reset", {"episode": "slam-5hz"})
    poses = Collector(client, "doorway/tb3/slam/pose", SlamPose)
    ticks = range(1, 61)
    got = play(client, poses, [frame(ep, odom, k, episode="slam-5hz", beams=0 if k % 2 else None)
                               for k in ticks])
    core = Slam(ep.angles_rad, ep.range_min_m, ep.range_max_m, SlamParams())
    want = [core.predict(odom[k]) if k % 2 else core.update(ep.scans[k], odom[k]) for k in ticks]
    np.testing.assert_array_equal([p.pose_xyyaw for p in got], [w.pose_xyyaw for w in want])
    np.testing.assert_array_equal(got[0].pose_xyyaw, odom[1])
    # The first scan starts the map (no match); every later one matches.
    assert [p.score for p in got[0::2]] == [0.0] * 30 and all(p.score > 0.5 for p in got[3::2])
    assert all(len(p.keyframe_poses_xyyaw) == 0 for p in got[0::2])
    status = loopback.query("doorway/tb3/slam/status")
    assert status["dead_reckoned"] == 0 and status["rejected"] == {}
    assert status["update"]["count"] == 30 and status["score_last"] > 0.5


def test_under_odometry_it_joins_nothing_and_a_reset_switches_it(loopback, drive):
    ep, odom = drive
    svc = loopback.add(SlamService(SlamParams(), loopback.bus, run=ODOMETRY_RUN))
    client = loopback.connect()
    assert loopback.query("doorway/tb3/slam/reset", {"episode": EP})["pose_source"] == "odometry"
    assert svc._sync is None and not svc._topics  # no subscription to the frames at all
    poses = Collector(client, "doorway/tb3/slam/pose", SlamPose)
    for k in range(5):
        client.put("doorway/tb3/sim/frame", encode(frame(ep, odom, k)))
    status = loopback.query("doorway/tb3/slam/status")
    assert status["received"] == {} and status["published"] == {} and status["sync"] is None
    # An episode whose configuration says slam joins the frames; the next, odometry, leaves them.
    slam_episode = {"episode": "slam-2", "config": {"run": {"pose_source": "slam"}}}
    assert loopback.query("doorway/tb3/slam/reset", slam_episode)["pose_source"] == "slam"
    got = play(client, poses, [frame(ep, odom, k, episode="slam-2") for k in range(5)])
    assert [p.header.tick for p in got] == list(range(5))
    loopback.query("doorway/tb3/slam/reset", {"episode": "slam-3", "config": {"run": {
        "pose_source": "odometry"}}})
    assert svc._sync is None and not svc._topics
    before = loopback.query("doorway/tb3/slam/status")["received"]
    for k in range(3):
        client.put("doorway/tb3/sim/frame", encode(frame(ep, odom, k, episode="slam-3")))
    time.sleep(0.3)  # time enough for them to arrive, were it still subscribed
    assert loopback.query("doorway/tb3/slam/status")["received"] == before == {"sim/frame": 5}


def test_a_restarted_service_goes_on_from_the_last_correction(loopback, drive):
    ep, odom = drive
    loopback.add(SlamService(SlamParams(), loopback.bus, run=SLAM_RUN))
    client = loopback.connect()
    correction = np.array([0.3, -0.2, 0.05])
    last = SlamPose(header=Header(tick=49, sim_time_s=4.9, episode=EP),
                    pose_xyyaw=compose(correction, odom[49]), map_to_odom_xyyaw=correction,
                    score=0.8, keyframes=7, closures=0, loop_closed=False)

    def recorder(query):  # the recorder's last slam/pose; it holds no frame of tick 50
        request = json.loads(query.payload.to_bytes())
        if request["topic"] == "slam/pose" and "tick" not in request:
            query.reply(query.key_expr, encode(last))
        else:
            query.reply_err(b'{"error": "not logged"}')

    latest = client.declare_queryable("doorway/tb3/recorder/latest", recorder)
    reply = loopback.query("doorway/tb3/slam/reset", {"episode": EP, "rejoin_tick": 50})
    assert "fresh map, on the odometry corrected as at tick 49" in reply["started"]
    poses = Collector(client, "doorway/tb3/slam/pose", SlamPose)
    got = play(client, poses, [frame(ep, odom, k) for k in range(50, 60)])
    latest.undeclare()
    # Its first pose is the correction over the odometry, as the killed one would have had it.
    np.testing.assert_allclose(got[0].pose_xyyaw, compose(correction, odom[50]), atol=1e-12)
    np.testing.assert_allclose(got[0].map_to_odom_xyyaw, correction, atol=1e-12)
    # Its keyframes are numbered on from the 7 the killed one had made.
    assert got[0].keyframe_base == 7 and got[0].keyframe_index == 7
    assert len(got[0].keyframe_poses_xyyaw) == 1 and got[-1].keyframes >= 8
    assert loopback.query("doorway/tb3/slam/status")["started"] == reply["started"]
