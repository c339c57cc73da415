"""The recorder's episode and queue (services.recorder.recording, services.recorder.raw_queue)
without a bus: raw payloads put as the Zenoh callback puts them, decoded by a stand-in for the
shell's step (RecorderService._process without the service base's tick horizon)."""

from __future__ import annotations

import json
from collections import Counter

import numpy as np
import pytest
from synthetic import TICKS, announcement, ground_truth, pose, tick_messages

from services.navigator.costmap import CostmapParams
from services.navigator.navigator import NavigatorParams
from services.recorder import episode_files as ef
from services.recorder import foxglove as fx
from services.recorder.finish import FinishRequest
from services.recorder.mcap_log import McapParams, read_mcap
from services.recorder.params import RecorderParams
from services.recorder.raw_queue import OTHER_KEYS, RawQueue
from services.recorder.recorded import TAKE
from services.recorder.recording import Recording, episode_truth
from shared.messages import Header, SimFrame, SlamPose
from shared.run_params import RunParams
from shared.schema import Rejected, decode, encode
from shared.service import LoopTimer

PREFIX = "doorway/tb3"


class Shell:
    """A recording fed as the service feeds it; ``verdicts`` counts what the shell counts
    itself (decode rejections, other episodes, failed takes)."""

    def __init__(self, out_root, params: RecorderParams | None = None):
        self.episode = ""
        self.verdicts: Counter[str] = Counter()
        self.rec = Recording(params or RecorderParams(), RunParams(out_root=str(out_root)), PREFIX,
                             self.process, LoopTimer())

    def process(self, key: str, payload: bytes, replay: bool = False) -> None:
        if (found := self.rec.topic_of(key, "recorder")) is None:
            return
        topic, cls = found
        try:
            msg = decode(payload, cls)
        except Rejected as exc:
            self.verdicts[exc.reason] += 1
            return
        verdict = self.rec.admit(key, payload, topic, msg, self.episode)
        self.verdicts[verdict] += 1
        if verdict == TAKE and not self.rec.take(topic, payload, msg, replay):
            self.verdicts["failed"] += 1

    def reset(self, episode: str, rejoin_tick: int | None = None, extra_params: dict | None = None,
              **request) -> dict:
        self.episode = episode
        out_dir = self.rec.begin(request)
        gt, self.episode = episode_truth(ground_truth(episode), episode)
        return self.rec.start(request, self.episode, out_dir, gt, rejoin_tick, extra_params or {})

    def put(self, topic: str, msg) -> None:
        self.rec.queue.put(f"{PREFIX}/{topic}", encode(msg))

    def send(self, ticks: range, episode: str = "ep1") -> Counter[str]:
        sent: Counter[str] = Counter()
        for k in ticks:
            for topic, msg in tick_messages(k, episode=episode):
                self.put(topic, msg)
                sent[topic] += 1
        return sent

    def finish(self, request: dict, statuses: dict | None = None) -> dict:
        req = self.rec.finish_request(request)
        return self.rec.finish(req, self.rec.wait_for(req), self.episode, lambda: statuses or {},
                               loop={"count": 7}, rejected={"malformed": 1})


def test_an_episode_is_recorded_from_reset_to_finish(tmp_path):
    shell = Shell(tmp_path)
    reply = shell.reset("ep1", out_dir=str(tmp_path), window_s=1.0, meta={"seed": 3})
    assert reply == {"episode": "ep1", "doorways": 2, "reachable_cells": 36, "replayed": 0,
                     "reachable_area_m2": pytest.approx(0.36),
                     "mcap": str(tmp_path.resolve() / ef.MCAP_FILE)}
    sent = shell.send(range(TICKS))
    shell.put("sim/episode", announcement())
    sent["sim/episode"] += 1
    assert len(shell.rec.queue) == sum(sent.values()) == 96  # 9 a tick, 5 camera frames, the end
    out = shell.finish({"end_reason": "window", "final_tick": TICKS - 1,
                        "sim": {"tick": TICKS - 1, "degraded_ticks": 1}},
                       statuses={"sim": {"real_time_factor": 2.5}})
    m = out["metrics"]
    assert out["missing"] == {} and m["complete"] and m["problems"] == []
    assert m["messages"] == dict(sent) and m["ticks"] == TICKS and m["log_segments"] == 1
    assert (m["coverage_final"], m["goals_issued"], m["window_s"], m["meta"]) == (0.5, 3, 1.0, {"seed": 3})
    # No slam/pose: its metrics null; the odometry is the true pose; no obstacle in the map.
    assert m["ate_rmse_m"] is None and m["slam_ticks"] == 0 and m["odom_ate_rmse_m"] == 0.0
    assert (m["map_precision"], m["map_occupied_cells"]) == (None, 0)
    assert json.loads((tmp_path / ef.METRICS_FILE).read_text()) == json.loads(json.dumps(m))
    runtime = json.loads((tmp_path / ef.RUNTIME_FILE).read_text())
    recorder = runtime["recorder"]
    assert (recorder["processed"], recorder["max_pending"], recorder["loop"], recorder["rejected"]) == (
        96, 96, {"count": 7}, {"malformed": 1})
    assert recorder["mcap_bytes"] == (tmp_path / ef.MCAP_FILE).stat().st_size
    assert runtime["real_time_factor"] == 2.5 and "services" not in out["runtime"]
    raw = Counter(x.topic for x in read_mcap(tmp_path / ef.MCAP_FILE) if not x.topic.startswith("/"))
    assert raw == sent - Counter({"sim/rgbd": 5})  # the default profile logs no camera frame raw
    # Afterwards: one of the episode counted as after the finish, one of another as the shell's.
    shell.put("sim/frame", tick_messages(TICKS)[0][1])
    shell.put("sim/frame", tick_messages(0, episode="old")[0][1])
    shell.rec.idle()
    status = shell.rec.status()
    assert (status["state"], status["processed"], status["after_finish_dropped"]) == ("finished", 96, 1)
    assert shell.verdicts == {TAKE: 96, "after_finish": 1, "other_episode": 1}
    assert status["last_ticks"]["sim/frame"] == TICKS - 1 and status["mcap"]["closed"]
    assert status["pending"] == 0 and status["raw_queue"]["high_water"] == 96
    assert status["live"]["coverage_final"] == 0.5 and status["tf_static_from"] == "defaults"


def test_the_localization_estimate_is_scored_against_the_truth(tmp_path):
    """A slam/pose 0.1 m beside the true pose each tick goes through the recording into the
    metrics: ATE 0.1 m, no relative error; the navigator's occupied threshold is the one
    the map accuracy reads obstacles with."""
    shell = Shell(tmp_path)
    nav = NavigatorParams(costmap=CostmapParams(occupied_threshold=80))
    shell.reset("ep1", out_dir=str(tmp_path), extra_params={"navigator": nav})
    assert shell.rec.metrics.occupied_threshold == 80
    sent = shell.send(range(TICKS))
    for k in range(TICKS):
        shell.put("slam/pose", SlamPose(
            header=Header(tick=k, sim_time_s=0.1 * k, episode="ep1", frame_id="map"),
            pose_xyyaw=pose(k) + [0.1, 0.0, 0.0], map_to_odom_xyyaw=np.array([0.1, 0.0, 0.0])))
    shell.put("sim/episode", announcement())
    out = shell.finish({"end_reason": "window", "final_tick": TICKS - 1,
                        "sim": {"tick": TICKS - 1, "degraded_ticks": 1}})
    m = out["metrics"]
    assert out["missing"] == {} and m["messages"]["slam/pose"] == TICKS
    assert m["messages"]["sim/frame"] == sent["sim/frame"]
    assert m["slam_ticks"] == TICKS
    assert m["ate_rmse_m"] == pytest.approx(0.1, rel=1e-12)
    assert m["ate_max_m"] == pytest.approx(0.1, rel=1e-12)
    assert m["rpe_trans_m"] == pytest.approx(0.0, abs=1e-12) and m["rpe_rot_rad"] == 0.0
    assert m["odom_ate_rmse_m"] == 0.0 and m["odom_rpe_trans_m"] == 0.0


def test_keys_topics_and_episodes_decide_what_is_taken(tmp_path):
    shell = Shell(tmp_path)
    shell.episode = "ep2"
    # Queued before the reset: worked off by it, the sim's ready announcement held for it.
    shell.put("sim/episode", announcement("ready", episode="ep2"))
    shell.put("sim/frame", tick_messages(0, episode="ep1")[0][1])
    for key in (f"{PREFIX}/made/up", f"{PREFIX}/made/up", f"{PREFIX}/recorder/finish",
                f"{PREFIX}/sim/frame/extra"):
        shell.rec.queue.put(key, b"\x80")
    shell.reset("ep2")
    assert shell.verdicts == {"hold_ready": 1, "other_episode": 1, TAKE: 1}
    assert shell.rec.recorded.messages == {"sim/episode": 1} and shell.rec.state == "recording"
    # The recorder's own keys and keys of another form are passed over, unknown topics counted.
    assert shell.rec.unknown_topics == {"made/up": 2}
    shell.rec.queue.put(f"{PREFIX}/sim/frame", b"\x93not msgpack of a frame")
    shell.rec.idle()
    assert shell.verdicts["malformed"] == 1 and shell.rec.processed == 1


def test_a_message_whose_metrics_fail_is_recorded_but_not_logged(tmp_path, monkeypatch):
    shell = Shell(tmp_path)
    shell.reset("ep1", out_dir=str(tmp_path))

    def fail(topic, msg):
        raise RuntimeError("broken")

    monkeypatch.setattr(shell.rec.metrics, "update", fail)
    shell.send(range(1))
    shell.rec.idle()
    assert shell.verdicts["failed"] == shell.rec.processed == 10  # tick 0 has a camera frame
    assert shell.rec.recorded.last_ticks["nav/cmd_vel"] == 0
    assert shell.rec.status()["message_ms"]["count"] == 10 and shell.rec.log.counts == Counter(
        {fx.TF_STATIC: 1, fx.REACHABLE: 1, fx.DOORWAYS: 1})


def test_a_restarted_recording_replays_its_earlier_segment_without_logging_it(tmp_path):
    params = RecorderParams(mcap=McapParams(flush_period_s=0.2))
    first = Shell(tmp_path, params)
    first.reset("ep1", out_dir=str(tmp_path))
    first.send(range(6))
    first.rec.idle()
    flushed = (tmp_path / ef.MCAP_FILE).read_bytes()  # what a kill leaves: the flushed chunks
    first.rec.close("ep1")
    (tmp_path / ef.MCAP_FILE).write_bytes(flushed)

    second = Shell(tmp_path, params)
    reply = second.reset("ep1", rejoin_tick=6, out_dir=str(tmp_path))
    # Flushed after the frames of ticks 2 and 4: ticks 0-3 whole (9 bus messages a tick logged
    # raw) and frame 4.
    assert reply["replayed"] == 37 and second.verdicts == {TAKE: 37}
    assert second.rec.recorded.last_ticks["sim/frame"] == 4
    assert second.rec.recorded.last_ticks["nav/cmd_vel"] == 3
    second.rec.log.flush()
    seg1 = list(read_mcap(ef.segment_path(tmp_path, 1), quiet=True))
    assert [(x.topic, x.log_time_ns) for x in seg1] == [(fx.TF_STATIC, 400_000_000)]
    second.send(range(6, TICKS))
    second.put("sim/episode", announcement())
    m = second.finish({"end_reason": "window", "final_tick": TICKS - 1,
                       "sim": {"tick": TICKS - 1, "degraded_ticks": 1}})["metrics"]
    assert (m["ticks"], m["lost_ticks"], m["log_segments"], m["complete"]) == (TICKS - 1, 1, 2, False)
    assert ef.segments(tmp_path) == [tmp_path / ef.MCAP_FILE]


def test_latest_and_replay_work_off_the_queue_first(tmp_path):
    shell = Shell(tmp_path)
    with pytest.raises(ValueError, match="no episode log to replay in state 'idle'"):
        shell.rec.replay({"topics": ["sim/frame"]})
    shell.reset("ep1", out_dir=str(tmp_path))
    shell.send(range(3))
    frames = shell.rec.replay({"topics": ["sim/frame"]})
    assert [decode(p, SimFrame).header.tick for _, p in frames] == [0, 1, 2]
    assert {t for t, _ in frames} == {"sim/frame"} and len(shell.rec.queue) == 0
    shell.send(range(3, 5))
    latest = decode(shell.rec.latest({"topic": "sim/frame"}, "ep1"), SimFrame)
    assert latest.header.tick == 4
    assert shell.rec.latest({"topic": "nav/cmd_vel", "tick": 2}, "ep1") == encode(tick_messages(2)[-1][1])
    for request, says in (({"topics": ["map/occupancy"]}, "replay takes topics among"),
                          ({"topics": []}, "replay takes topics among")):
        with pytest.raises(ValueError, match=says):
            shell.rec.replay(request)
    for request, says in (({"topic": 3}, "latest needs a topic"),
                          ({"topic": "sim/frame", "tick": True}, "tick must be an integer"),
                          ({"topic": "map/semantic", "tick": 0}, "no map/semantic of tick 0")):
        with pytest.raises(ValueError, match=says):
            shell.rec.latest(request, "ep1")


def test_a_reset_refuses_before_the_episode_changes_and_closes_an_unfinished_log(tmp_path):
    shell = Shell(tmp_path)
    for request, says in (({"out_dir": 42}, "out_dir must be a path string, got int"),
                          ({"out_dir": "/etc"}, "outside the stack's folder")):
        with pytest.raises(ValueError, match=says):
            shell.rec.begin(request)
        assert shell.rec.state == "idle"
    shell.reset("ep1", out_dir=str(tmp_path))
    old_log = shell.rec.log
    with pytest.raises(ValueError, match="reset meta must be a JSON object"):
        shell.reset("ep1", out_dir=str(tmp_path), meta=[1])
    assert old_log.closed and shell.rec.state == "resetting"
    with pytest.raises(ValueError, match="finish in state 'resetting': reset an episode first"):
        shell.rec.finish_request({"end_reason": "window"})


def test_the_ground_truth_names_the_episode_or_must_be_of_it():
    gt, episode = episode_truth(ground_truth("sim-ep"), "")
    assert episode == "sim-ep" and gt.reachable_cells == 36 and len(gt.doorway_centres_xy) == 2
    assert episode_truth(ground_truth("ep1"), "ep1")[1] == "ep1"
    with pytest.raises(ValueError, match="the sim holds episode 'ep0', not 'ep1'"):
        episode_truth(ground_truth("ep0"), "ep1")
    # A malformed ground truth is refused as such, whichever episode it names.
    with pytest.raises(ValueError, match="ground truth lacks 'reachable'"):
        episode_truth({k: v for k, v in ground_truth("ep0").items() if k != "reachable"}, "ep1")


def test_finish_waits_for_what_comes_and_gives_up_on_what_does_not(tmp_path):
    shell = Shell(tmp_path)
    shell.reset("ep1", out_dir=str(tmp_path))
    shell.send(range(TICKS))
    req = FinishRequest("window", TICKS - 1, None, 0.0, None)
    assert shell.rec.wait_for(req) == {"sim/episode": -1}  # every tick in, the end not
    shell.put("sim/episode", announcement())
    assert shell.rec.wait_for(req) == {}
    assert shell.rec.wait_for(FinishRequest("window", TICKS, ["sim/frame"], 0.0, None)) == {
        "sim/frame": TICKS - 1}


def test_a_capped_log_is_a_problem_of_the_episode(tmp_path):
    shell = Shell(tmp_path, RecorderParams(mcap=McapParams(max_bytes=1)))
    shell.reset("ep1", out_dir=str(tmp_path))
    sent = shell.send(range(2))
    shell.put("sim/episode", announcement())
    m = shell.finish({"end_reason": "window", "final_tick": 1})["metrics"]
    capped = shell.rec.log.capped
    assert shell.rec.log.counts == {}  # the file holds more than 1 byte from its header on
    assert {t: n for t, n in capped.items() if not t.startswith("/")} == dict(
        sent - Counter({"sim/rgbd": 1}) + Counter({"sim/episode": 1}))
    assert capped[fx.TF_STATIC] == 1 and capped[fx.TF] == 2
    capped = sum(capped.values())
    assert m["problems"] == [
        f"the log reached recorder.mcap.max_bytes (1 bytes) at sim time 0.0 s: {capped} messages "
        "after it are not in episode.mcap (raise the cap, or record with recorder.profile light)"]


def test_the_raw_queue_keeps_one_lane_per_known_topic_and_works_in_slices():
    done: list[str] = []
    q = RawQueue(2, PREFIX, lambda key, payload: done.append(payload.decode()))
    q.put(f"{PREFIX}/sim/frame", b"f0")
    q.put(f"{PREFIX}/made/up", b"u0")
    q.drain()  # a reset's: not among the most found waiting
    assert done == ["f0", "u0"] and q.most == 0
    for i in range(1, 4):
        q.put(f"{PREFIX}/sim/frame", b"f%d" % i)
        q.put(f"{PREFIX}/made/up{i}", b"u%d" % i)  # made-up keys share one lane
    assert q.stats() == {"pending": 4, "high_water": 4,
                         "dropped": {f"{PREFIX}/sim/frame": 1, OTHER_KEYS: 1}}
    q.work(0.0)  # no time: nothing processed, what waited is counted
    assert done == ["f0", "u0"] and q.most == 4 and len(q) == 4
    q.next(0.0)
    assert done[-1] == "f2"
    q.work(None)
    q.next(0.01)  # nothing comes
    assert done == ["f0", "u0", "f2", "u2", "f3", "u3"] and len(q) == 0 and q.most == 4
