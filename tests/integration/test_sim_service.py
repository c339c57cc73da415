"""The sim bridge as a service over real Zenoh on loopback, with real SAPIEN rendering.

The test plays the navigator and the scheduler: it answers each frame with a command and a
decision stamped with that frame's tick, as the stack does in lockstep."""

from __future__ import annotations

import time

import numpy as np
from bus_helpers import Collector

from shared import codec
from shared.messages import CmdVel, Header, SchedulerGoal, SimEpisode, SimFrame, SimRgbd
from shared.run_params import PipelineParams, RunParams
from shared.schema import encode
from sim_bridge.service import SimBridgeService
from sim_bridge.simulator import SimParams

EP = "sim-test"


def answer(client, tick, v=0.2, w=0.0, state="goal"):
    hdr = Header(tick=tick, sim_time_s=tick * 0.1, episode=EP)
    client.put("doorway/tb3/scheduler/goal", encode(SchedulerGoal(
        header=hdr, state=state, goal_id=1, point_xy=(0.0, 0.0), frontier_id=0, info=0.0,
        cost=0.0, anchor=0.0, utility=0.0, reference_utility=0.0, reason="test", strategy="test")))
    client.put("doorway/tb3/nav/cmd_vel", encode(CmdVel(header=hdr, v_mps=v, w_rps=w, goal_id=1)))


STRICT = PipelineParams(map_to_navigator_ticks=0, goal_to_navigator_ticks=0, goal_to_sim_ticks=0)


def test_lockstep_degraded_ticks_queryables_and_reset(loopback):
    run = RunParams(lockstep_timeout_s=0.3, pipeline=STRICT)
    sim = loopback.add(SimBridgeService(SimParams(), loopback.bus, run=run))
    client = loopback.connect()
    frames = Collector(client, "doorway/tb3/sim/frame", SimFrame)
    rgbd = Collector(client, "doorway/tb3/sim/rgbd", SimRgbd)
    episodes = Collector(client, "doorway/tb3/sim/episode", SimEpisode)
    info = loopback.query("doorway/tb3/sim/reset", {"episode": EP, "family": "compact", "layout_seed": 2,
                                                    "seed": 3, "window_s": 1.0}, timeout=90.0)
    assert info["layout_name"] == "compact-2" and info["start_index"] == 3 % 4
    assert loopback.query("doorway/tb3/sim/start", {}) == {"state": "running", "tick": 0,
                                                           "held": []}
    for tick in range(4):
        f = frames.wait(tick + 1)[-1]
        assert f.header.tick == tick and f.header.episode == EP and not f.degraded
        answer(client, tick)
    # No answer for tick 4: after the lockstep timeout the sim steps anyway, with a zero command.
    f5 = frames.wait(6, timeout=5.0)[5]
    assert f5.degraded and f5.header.tick == 5
    assert np.allclose(f5.velocity_vw, 0.0, atol=0.11)  # decelerating, not driven
    st = loopback.query("doorway/tb3/sim/status")
    assert st["degraded_ticks"] == 1 and st["state"] == "running"
    # Camera every second tick, each frame with its RGB-D image of the same tick.
    imgs = rgbd.wait(3)
    assert [i.header.tick for i in imgs[:3]] == [0, 2, 4]
    assert imgs[0].rgb.shape == (240, 320, 3) and imgs[0].depth_m.dtype == np.float32
    assert [f.camera_tick for f in frames.items[:4]] == [True, False, True, False]
    # A decision saying exploration is done ends the episode at that tick.
    answer(client, 5, state="done")
    deadline = time.monotonic() + 5
    while loopback.query("doorway/tb3/sim/status")["state"] != "ended" and time.monotonic() < deadline:
        time.sleep(0.05)
    st = loopback.query("doorway/tb3/sim/status")
    assert (st["state"], st["end_reason"], st["tick"]) == ("ended", "done", 5)
    assert [e.state for e in episodes.wait(2)] == ["ready", "ended"]
    # Ground truth (msgpack) and the top-down PNG.
    gt = codec.unpack(client_get(client, "doorway/tb3/sim/ground_truth"))
    assert gt["episode"] == EP and gt["reachable"].dtype == np.uint8 and gt["reachable"].sum() > 100
    assert len(gt["doorway_centres_xy"]) == len(gt["doorway_styles"]) >= 1
    assert client_get(client, "doorway/tb3/sim/render")[:8] == b"\x89PNG\r\n\x1a\n"
    # A reset mid-episode starts clean: tick 0, no degraded ticks, same first frame as before.
    first = frames.items[0]
    loopback.query("doorway/tb3/sim/reset", {"episode": EP + "b", "family": "compact", "layout_seed": 2,
                                             "seed": 3, "window_s": 1.0}, timeout=90.0)
    st = loopback.query("doorway/tb3/sim/status")
    assert (st["state"], st["tick"], st["degraded_ticks"], st["episode"]) == ("ready", 0, 0, EP + "b")
    loopback.query("doorway/tb3/sim/start", {})
    again = [f for f in frames.wait(len(frames.items) + 1) if f.header.episode == EP + "b"][0]
    assert again.header.tick == 0 and not again.degraded
    np.testing.assert_array_equal(again.scan_m, first.scan_m)
    np.testing.assert_array_equal(again.pose_xyyaw, first.pose_xyyaw)
    # A command stamped far past the sim's own tick is refused and counted.
    client.put("doorway/tb3/nav/cmd_vel", encode(CmdVel(
        header=Header(tick=10**9, episode=EP + "b"), v_mps=0.2, w_rps=0.0, goal_id=1)))
    deadline = time.monotonic() + 5
    while "future_tick" not in loopback.query("doorway/tb3/sim/status")["rejected"] and time.monotonic() < deadline:
        time.sleep(0.05)
    assert loopback.query("doorway/tb3/sim/status")["rejected"] == {"future_tick": 1}
    # Bad reset arguments get a one-line error and leave the episode as it was.
    for bad in ({"window_s": float("nan")}, {"window_s": -5}, {"window_s": 1e12},
                {"lockstep_timeout_s": 0}, {"seed": "3"}):
        err = client_err(client, "doorway/tb3/sim/reset", {"episode": "bad", "family": "compact",
                                                           "layout_seed": 2, **bad})
        assert err.startswith(f"reset: {next(iter(bad))} must be"), err
    # A layout file a query names must lie in the stack's folder (run.out_root; none here).
    err = client_err(client, "doorway/tb3/sim/reset", {"episode": "bad", "layout_file": "/etc/passwd"})
    assert "layout_file '/etc/passwd' refused" in err, err
    assert loopback.query("doorway/tb3/sim/status")["episode"] == EP + "b"
    for c in (frames, rgbd, episodes):
        c.close()
    assert sim.handler_errors == 6  # the refused resets


def test_pipelined_lockstep_steps_on_the_decision_of_the_tick_before(loopback):
    """run.pipeline.goal_to_sim_ticks 1: stepping past tick k takes tick k's command and the
    scheduler's decision of tick k-1 (none for tick 0), which may come early; a "done" of tick
    k-1 ends the episode at tick k."""
    sim = loopback.add(SimBridgeService(SimParams(), loopback.bus, run=RunParams(lockstep_timeout_s=0.3)))
    client = loopback.connect()
    frames = Collector(client, "doorway/tb3/sim/frame", SimFrame)
    loopback.query("doorway/tb3/sim/reset", {"episode": EP, "family": "compact", "layout_seed": 2,
                                             "seed": 3, "window_s": 5.0}, timeout=90.0)
    loopback.query("doorway/tb3/sim/start", {})

    def cmd(tick):
        client.put("doorway/tb3/nav/cmd_vel", encode(CmdVel(
            header=Header(tick=tick, sim_time_s=tick * 0.1, episode=EP), v_mps=0.2, w_rps=0.0, goal_id=1)))

    def goal(tick, state="goal"):
        client.put("doorway/tb3/scheduler/goal", encode(SchedulerGoal(
            header=Header(tick=tick, sim_time_s=tick * 0.1, episode=EP), state=state, goal_id=1,
            point_xy=(0.0, 0.0), frontier_id=0, info=0.0, cost=0.0, anchor=0.0, utility=0.0,
            reference_utility=0.0, reason="test", strategy="test")))

    frames.wait(1)
    cmd(0)  # tick 0: no decision before it to wait for
    assert not frames.wait(2)[1].degraded
    goal(0)
    cmd(1)
    assert not frames.wait(3)[2].degraded
    cmd(2)  # decision 1 missing: the sim waits, then steps degraded
    f3 = frames.wait(4, timeout=5.0)[3]
    assert f3.degraded
    goal(3)  # tick 3's decision before tick 3's command, and tick 2's never: tick 3 waits for it
    cmd(3)
    f4 = frames.wait(5, timeout=5.0)[4]
    assert f4.degraded
    cmd(4)  # tick 4 takes tick 3's decision, which came early
    assert not frames.wait(6)[5].degraded
    goal(4, state="done")
    cmd(5)
    deadline = time.monotonic() + 5
    while loopback.query("doorway/tb3/sim/status")["state"] != "ended" and time.monotonic() < deadline:
        time.sleep(0.05)
    st = loopback.query("doorway/tb3/sim/status")
    assert (st["state"], st["end_reason"], st["tick"], st["degraded_ticks"]) == ("ended", "done", 5, 2)
    assert st["tick_wall_ms"]["count"] == 5  # the periods between frames 0..5
    frames.close()
    assert sim.handler_errors == 0


def test_killed_services_hold_the_episode_and_a_reset_resumes_it(loopback):
    """While a stage's liveliness token is gone the lockstep sim steps nothing until
    ``start`` releases it; a reset with ``resume`` goes on at the given tick and pose."""
    run = RunParams(lockstep_timeout_s=0.3)
    loopback.add(SimBridgeService(SimParams(), loopback.bus, run=run))
    client = loopback.connect()
    frames = Collector(client, "doorway/tb3/sim/frame", SimFrame)
    reset = {"episode": EP, "family": "compact", "layout_seed": 2, "seed": 3, "window_s": 30.0}
    loopback.query("doorway/tb3/sim/reset", reset, timeout=90.0)
    tokens = [client.liveliness().declare_token(f"doorway/tb3/{n}/alive")
              for n in ("recorder", "navigator", "echo")]
    loopback.query("doorway/tb3/sim/start", {})
    for tick in range(3):
        frames.wait(tick + 1)
        answer(client, tick)
    frames.wait(4)
    for t in tokens:  # they died; the echo is no stage of the episode (run.hold_for)
        t.undeclare()
    time.sleep(0.3)
    answer(client, 3)
    time.sleep(1.5)  # five lockstep timeouts: a sim that did not hold would have stepped
    st = loopback.query("doorway/tb3/sim/status")
    assert (st["tick"], st["held_for"], st["holds"], st["degraded_ticks"]) == (
        3, ["navigator", "recorder"], 2, 0)
    assert len(frames.items) == 4
    assert loopback.query("doorway/tb3/sim/start", {"release": "recorder"}) == {
        "state": "running", "tick": 3, "held": ["navigator", "recorder"]}
    time.sleep(0.5)
    assert loopback.query("doorway/tb3/sim/status")["held_for"] == ["navigator"]
    assert len(frames.items) == 4
    assert loopback.query("doorway/tb3/sim/start", {"release": "navigator"})["held"] == ["navigator"]
    assert frames.wait(5)[4].header.tick == 4 and not frames.items[4].degraded
    # Resume at tick 50 from frame 2: that pose at rest, its counts, the tick itself degraded.
    f2 = frames.items[2]
    resume = {"tick": 50, "pose_xyyaw": f2.pose_xyyaw.tolist(), "odom_xyyaw": f2.odom_xyyaw.tolist(),
              "collisions": 2, "degraded_ticks": 7}
    scans = []
    for _ in range(2):
        n = len(frames.items)
        loopback.query("doorway/tb3/sim/reset", {**reset, "resume": resume}, timeout=90.0)
        assert loopback.query("doorway/tb3/sim/start", {})["tick"] == 50
        f = frames.wait(n + 1)[n]
        assert (f.header.tick, f.degraded, f.collisions) == (50, True, 2)
        np.testing.assert_allclose(f.pose_xyyaw, f2.pose_xyyaw)
        np.testing.assert_array_equal(f.velocity_vw, [0.0, 0.0])
        scans.append(f.scan_m)
    np.testing.assert_array_equal(scans[0], scans[1])  # noise seeded by (seed, tick)
    st = loopback.query("doorway/tb3/sim/status")
    assert (st["tick"], st["degraded_ticks"], st["state"]) == (50, 8, "running")
    answer(client, 50)
    assert frames.wait(len(frames.items) + 1)[-1].header.tick == 51
    # The latched announcement, for a process that starts late.
    from shared.schema import decode

    ann = decode(client_get(client, "doorway/tb3/sim/episode"), SimEpisode)
    assert (ann.state, ann.header.episode, ann.header.tick) == ("resumed", EP, 50)
    assert len(st["config_digest"]) == 0  # no config in these resets
    for bad, why in (({**resume, "tick": 0}, "resume tick"), ({**resume, "pose_xyyaw": [1.0, "x", 0]},
                     "resume pose_xyyaw"), ({**resume, "pose_xyyaw": [-50.0, -50.0, 0.0]}, "resume: pose")):
        err = client_err(client, "doorway/tb3/sim/reset", {**reset, "resume": bad})
        assert why in err, err
    frames.close()


def client_get(client, key):
    replies = list(client.get(key, timeout=10.0))
    assert replies and replies[0].ok is not None
    return replies[0].ok.payload.to_bytes()


def client_err(client, key, payload):
    import json

    replies = list(client.get(key, payload=json.dumps(payload).encode(), timeout=10.0))
    assert replies and replies[0].ok is None, "expected an error reply"
    return json.loads(replies[0].err.payload.to_bytes())["error"]
