"""The recorder service over real Zenoh on loopback: a fake sim's ground truth, a few ticks of
synthetic messages, and a finish whose metrics agree with what the MCAP file holds."""

from __future__ import annotations

import json
import shutil
import time
from collections import Counter

import numpy as np
import pytest

from services.recorder import episode_files as ef
from services.recorder.mcap_log import read_mcap
from services.recorder.metrics import path_length
from services.recorder.service import RecorderParams, RecorderService
from shared import codec
from shared.grid import GridSpec
from shared.messages import (
    AnchorsState,
    Header,
    MapOccupancy,
    MapSemantic,
    NavStatus,
    Observations,
    SchedulerGoal,
    SimEpisode,
    SimFrame,
    SimRgbd,
)
from shared.schema import decode, encode
from shared.service import Service

SPEC = GridSpec((0.0, 0.0), 0.1, (10, 10))
DOORS = np.array([[0.5, 0.5], [2.0, 2.0]])
TICKS = 10


class FakeSim(Service):
    """Answers ``ground_truth`` like the sim bridge: 36 reachable cells, two doorways."""

    NAME = "sim"

    def setup(self) -> None:
        reach = np.zeros(SPEC.shape, np.uint8)
        reach[2:8, 2:8] = 1
        self.queryable("ground_truth", lambda req: codec.pack({
            "episode": self.episode, "spec": SPEC.to_dict(), "reachable": reach,
            "occupied": np.zeros(SPEC.shape, np.uint8), "doorway_centres_xy": DOORS,
            "doorway_widths_m": np.ones(2), "doorway_directions_rad": np.zeros(2),
            "doorway_styles": ["open", "open"]}))

    def status_extra(self) -> dict:
        return {"real_time_factor": 2.5}


def tick_messages(k: int, episode: str = "ep1") -> list[tuple[str, object]]:
    def h(frame_id: str = "map") -> Header:
        return Header(tick=k, sim_time_s=0.1 * k, episode=episode, frame_id=frame_id)

    cam = k % 2 == 0
    occ = np.full(SPEC.shape, -1, np.int8)
    occ[:, : 2 + k // 3] = 0  # at tick 9 the free columns 0..4 hold 3 reachable columns
    sem = np.zeros(SPEC.shape, np.uint8)
    sem.flat[:k] = 3
    pts = np.array([[0.55, 0.5]]) if cam else np.zeros((0, 2))
    anchors = np.array([[0.5, 0.6], [5.0, 5.0]]) if k >= 4 else np.zeros((0, 2))
    out: list[tuple[str, object]] = [
        ("sim/frame", SimFrame(header=h(), pose_xyyaw=np.array([0.1 * k, 0.05 * k * k, 0.0]),
                               odom_xyyaw=np.zeros(3), velocity_vw=np.zeros(2),
                               scan_m=np.full(16, np.inf, np.float32), collisions=k // 5,
                               degraded=k == 7, camera_tick=cam)),
    ]
    if cam:
        out.append(("sim/rgbd", SimRgbd(header=h("camera"), rgb=np.full((24, 32, 3), 90, np.uint8),
                                        depth_m=np.ones((24, 32), np.float32), K=np.eye(3),
                                        T_world_cam=np.eye(4))))
    n = len(pts)
    out += [
        ("perception/observations", Observations(
            header=h(), points_xy=pts, s_det=np.ones(n, np.float32), s_geo=np.ones(n, np.float32),
            r_depth=np.ones(n, np.float32), r_plane=np.ones(n, np.float32),
            rejected_boxes_xyxy=np.zeros((0, 4), np.float32), rejected_reasons=[],
            camera_tick=cam)),
        ("anchors/state", AnchorsState(
            header=h(), ids=np.arange(len(anchors), dtype=np.int64), labels=["door"] * len(anchors),
            p_xy=anchors, q=np.full(len(anchors), 0.7), visible=np.ones(len(anchors), bool),
            misses=np.zeros(len(anchors), np.int32), active=np.ones(len(anchors), bool))),
        ("map/occupancy", MapOccupancy(header=h(), origin_xy_m=SPEC.origin_xy_m,
                                       resolution_m=SPEC.resolution_m, grid=occ)),
        ("map/semantic", MapSemantic(header=h(), origin_xy_m=SPEC.origin_xy_m,
                                     resolution_m=SPEC.resolution_m, scale=1 / 255, active_cells=k,
                                     updates=2 if cam else 0, grid=sem)),
        ("scheduler/goal", SchedulerGoal(
            header=h(), state="goal", goal_id=1 + k // 4, point_xy=(1.0, 2.0), frontier_id=0,
            info=1.0, cost=1.0, anchor=0.0, utility=1.0, reference_utility=1.0, reason="",
            strategy="proposed")),
        ("nav/status", NavStatus(header=h(), goal_id=1 + k // 4, state="active", reason="",
                                 path_xy=np.array([[0.0, 0.0], [1.0, 2.0]]),
                                 succeeded_total=k // 4, aborted_total=int(k >= 8))),
    ]
    return out


def test_finish_writes_metrics_that_agree_with_the_mcap(loopback, tmp_path):
    loopback.add(FakeSim(None, loopback.bus))
    loopback.add(RecorderService(RecorderParams(), loopback.bus))
    client = loopback.connect()
    assert loopback.query("doorway/tb3/sim/reset", {"episode": "ep1"}) == {}
    reply = loopback.query("doorway/tb3/recorder/reset", {
        "episode": "ep1", "out_dir": str(tmp_path), "window_s": 1.0, "meta": {"seed": 3}})
    assert reply["doorways"] == 2 and reply["reachable_cells"] == 36
    # Noise the recorder must count and drop: a message of another episode, a malformed one.
    stale = tick_messages(0, episode="old")[0][1]
    client.put("doorway/tb3/sim/frame", encode(stale))
    client.put("doorway/tb3/sim/frame", b"\x93not msgpack of a frame")
    sent: Counter[str] = Counter()
    for k in range(TICKS):
        for topic, msg in tick_messages(k):
            client.put(f"doorway/tb3/{topic}", encode(msg))
            sent[topic] += 1
        if k == 3:  # probes of issue 13: a forged far-future frame, another robot's frame
            forged, other = tick_messages(k)[0][1], tick_messages(k)[0][1]
            forged.header.tick = 10**9
            other.header.robot = "intruder"
            client.put("doorway/tb3/sim/frame", encode(forged))
            client.put("doorway/tb3/sim/frame", encode(other))
    client.put("doorway/tb3/sim/episode", encode(announcement()))
    sent["sim/episode"] += 1
    out = loopback.query("doorway/tb3/recorder/finish",
                         {"end_reason": "window", "final_tick": TICKS - 1,
                          "sim": {"tick": TICKS - 1, "degraded_ticks": 1}}, timeout=20)
    m = out["metrics"]
    assert out["missing"] == {} and m["complete"] and m["problems"] == []
    assert m["messages"] == dict(sent)
    assert m["meta"] == {"seed": 3} and m["window_s"] == 1.0
    # Hand-computed from the synthetic messages.
    assert m["coverage_final"] == 0.5 and m["t50_s"] == pytest.approx(0.9)
    assert m["collisions"] == 1 and m["degraded_ticks"] == 1 and m["ticks"] == TICKS
    assert m["goals_succeeded"] == 2 and m["goals_aborted"] == 1 and m["goals_issued"] == 3
    assert m["verified_observations"] == 5 and m["semantic_updates"] == 10
    assert m["activation_ratio"] == 0.09
    assert m["anchor_precision_final"] == 0.5 and m["anchor_recall_final"] == 0.5
    assert m["normal_termination"] and m["end_reason"] == "window"
    # The files: metrics.json is the reply's metrics; the MCAP holds every message sent.
    assert json.loads((tmp_path / ef.METRICS_FILE).read_text()) == m
    t, c = ef.read_coverage_csv(tmp_path / ef.COVERAGE_FILE)
    np.testing.assert_allclose(t, 0.1 * np.arange(TICKS))
    assert c[-1] == 0.5
    logged = list(read_mcap(tmp_path / ef.MCAP_FILE))
    raw = Counter(x.topic for x in logged if not x.topic.startswith("foxglove/"))
    assert raw == sent
    frames = [decode(x.data, SimFrame) for x in logged if x.topic == "sim/frame"]
    assert [f.header.tick for f in frames] == list(range(TICKS))
    xy = np.array([f.pose_xyyaw[:2] for f in frames])
    assert m["path_length_m"] == path_length(xy)
    views = Counter(x.topic for x in logged if x.topic.startswith("foxglove/"))
    assert views["foxglove/pose"] == TICKS and views["foxglove/camera"] == sent["sim/rgbd"]
    assert views["foxglove/map"] >= 1 and views["foxglove/ground_truth/doorways"] == 1
    runtime = json.loads((tmp_path / ef.RUNTIME_FILE).read_text())
    assert runtime["real_time_factor"] == 2.5 and "sim" in runtime["services"]
    status = loopback.query("doorway/tb3/recorder/status")
    assert status["state"] == "finished"
    assert status["rejected"] == {"malformed": 1, "future_tick": 1, "wrong_robot": 1}
    assert status["other_episode_dropped"] == 1 and status["last_tick"] == TICKS - 1
    assert status["live"]["coverage_final"] == 0.5


def announcement(state: str = "ended", episode: str = "ep1") -> SimEpisode:
    tick = TICKS - 1 if state == "ended" else 0
    return SimEpisode(
        header=Header(tick=tick, sim_time_s=0.1 * tick, episode=episode),
        state=state, layout_name="test", family="test", seed=3, start_index=0, window_s=1.0,
        tick_s=0.1, bounds_m=(0.0, 0.0, 1.0, 1.0),
        end_reason="window" if state == "ended" else "",
    )


@pytest.mark.parametrize("arrives", ["before_reset", "after_reset"])
def test_the_sims_ready_announcement_is_logged_whenever_it_arrives(loopback, tmp_path, arrives):
    """The sim announces ``ready`` at its reset, which precedes the recorder's: it belongs to
    the new episode whether it reaches the recorder before or after the recorder's reset."""
    loopback.add(FakeSim(None, loopback.bus))
    loopback.add(RecorderService(RecorderParams(), loopback.bus))
    client = loopback.connect()
    loopback.query("doorway/tb3/sim/reset", {"episode": "ep1"})
    # A previous episode is recording, so the announcement of ep1 is first of another episode.
    loopback.query("doorway/tb3/recorder/reset", {"episode": "ep1"})
    loopback.query("doorway/tb3/sim/reset", {"episode": "ep2"})
    loopback.query("doorway/tb3/recorder/finish", {"end_reason": "stopped", "wait_s": 0})
    ready = encode(announcement("ready", episode="ep2"))
    if arrives == "before_reset":
        client.put("doorway/tb3/sim/episode", ready)
        wait_until_processed(loopback, client)
    loopback.query("doorway/tb3/recorder/reset", {"episode": "ep2", "out_dir": str(tmp_path)})
    if arrives == "after_reset":
        client.put("doorway/tb3/sim/episode", ready)
    for k in range(TICKS):
        for topic, msg in tick_messages(k, episode="ep2"):
            client.put(f"doorway/tb3/{topic}", encode(msg))
    client.put("doorway/tb3/sim/episode", encode(announcement("ended", episode="ep2")))
    out = loopback.query("doorway/tb3/recorder/finish",
                         {"end_reason": "window", "final_tick": TICKS - 1}, timeout=20)
    assert out["missing"] == {} and out["metrics"]["messages"]["sim/episode"] == 2
    logged = [decode(x.data, SimEpisode).state for x in read_mcap(tmp_path / ef.MCAP_FILE)
              if x.topic == "sim/episode"]
    assert logged == ["ready", "ended"]


def wait_until_processed(loopback, client) -> None:
    """A publisher's messages arrive in order: once a stale marker sent last is dropped, the
    recorder has handled everything sent before it."""
    dropped = loopback.query("doorway/tb3/recorder/status")["other_episode_dropped"]
    client.put("doorway/tb3/sim/frame", encode(tick_messages(0, episode="old")[0][1]))
    deadline = time.monotonic() + 5.0
    while loopback.query("doorway/tb3/recorder/status")["other_episode_dropped"] == dropped:
        assert time.monotonic() < deadline, "the recorder did not drop the marker"
        time.sleep(0.02)


def test_finish_waits_for_the_sims_end_announcement(loopback, tmp_path):
    loopback.add(FakeSim(None, loopback.bus))
    loopback.add(RecorderService(RecorderParams(), loopback.bus))
    client = loopback.connect()
    loopback.query("doorway/tb3/sim/reset", {"episode": "ep1"})
    loopback.query("doorway/tb3/recorder/reset", {"episode": "ep1", "out_dir": str(tmp_path)})
    for k in range(TICKS):
        for topic, msg in tick_messages(k):
            client.put(f"doorway/tb3/{topic}", encode(msg))
    # Every tick is in, the announcement is not: finish waits for it, then says it is missing.
    out = loopback.query("doorway/tb3/recorder/finish",
                         {"end_reason": "window", "final_tick": TICKS - 1, "wait_s": 0.5},
                         timeout=20)
    assert out["missing"] == {"sim/episode": -1} and not out["metrics"]["complete"]


def test_reset_without_a_sim_fails_with_a_clear_message(loopback, tmp_path):
    params = RecorderParams(ground_truth_timeout_s=0.5)
    loopback.add(RecorderService(params, loopback.bus))
    client = loopback.connect()
    replies = list(client.get("doorway/tb3/recorder/reset", payload=json.dumps(
        {"episode": "x", "out_dir": str(tmp_path)}).encode(), timeout=5))
    err = json.loads(replies[0].err.payload.to_bytes())["error"]
    assert "no answer from doorway/tb3/sim/ground_truth" in err
    replies = list(client.get("doorway/tb3/recorder/finish", payload=b'{"end_reason": "window"}',
                              timeout=5))
    assert "reset an episode first" in json.loads(replies[0].err.payload.to_bytes())["error"]


def test_a_restarted_recorder_replays_its_log_and_finishes_over_both_segments(loopback, tmp_path):
    """Issue 13: a recorder killed mid-episode leaves a log without summary; the restarted one,
    reset with ``rejoin_tick``, makes it whole, replays it into the metrics, records on in a
    second segment, and ``finish`` joins both into one ``episode.mcap``."""
    from mcap.reader import make_reader

    from services.recorder.mcap_log import McapParams, is_complete

    params = RecorderParams(mcap=McapParams(flush_period_s=0.2))
    loopback.add(FakeSim(None, loopback.bus))
    first = loopback.add(RecorderService(params, loopback.bus))
    client = loopback.connect()
    loopback.query("doorway/tb3/sim/reset", {"episode": "ep1"})
    reset = {"episode": "ep1", "out_dir": str(tmp_path), "window_s": 1.0, "meta": {"seed": 3}}
    loopback.query("doorway/tb3/recorder/reset", reset)
    for k in range(6):
        for topic, msg in tick_messages(k):
            client.put(f"doorway/tb3/{topic}", encode(msg))
    deadline = time.monotonic() + 5.0
    while loopback.query("doorway/tb3/recorder/status")["last_ticks"].get("nav/status") != 5:
        assert time.monotonic() < deadline
        time.sleep(0.02)
    on_disk = (tmp_path / ef.MCAP_FILE).read_bytes()  # what a kill -9 leaves: the flushed chunks
    first.stop()
    loopback.threads[loopback.services.index(first)].join(5)
    (tmp_path / ef.MCAP_FILE).write_bytes(on_disk)
    assert not is_complete(tmp_path / ef.MCAP_FILE)

    loopback.add(RecorderService(params, loopback.bus))
    reply = loopback.query("doorway/tb3/recorder/reset", {**reset, "rejoin_tick": 6}, timeout=20)
    # Flushes after the frames of ticks 2 and 4 (0.2 s apart): ticks 0-3 whole (7 messages a
    # tick, 8 with a camera frame) and frame 4: 8 + 7 + 8 + 7 + 1.
    assert reply["replayed"] == 31
    assert is_complete(tmp_path / ef.MCAP_FILE) and ef.segments(tmp_path)[1].name == "episode.seg1.mcap"
    for k in range(6, TICKS):
        for topic, msg in tick_messages(k):
            client.put(f"doorway/tb3/{topic}", encode(msg))
    client.put("doorway/tb3/sim/episode", encode(announcement()))
    out = loopback.query("doorway/tb3/recorder/finish",
                         {"end_reason": "window", "final_tick": TICKS - 1,
                          "sim": {"tick": TICKS - 1, "degraded_ticks": 1}}, timeout=20)
    m = out["metrics"]
    # Frame 5 was never written: one lost tick, within run.max_lost_ticks, so no problem, but
    # not complete either.
    assert (m["ticks"], m["lost_ticks"], m["log_segments"]) == (TICKS - 1, 1, 2)
    assert m["problems"] == [] and not m["complete"]
    assert m["coverage_final"] == 0.5 and m["degraded_ticks"] == 1 and m["goals_issued"] == 3
    assert ef.segments(tmp_path) == [tmp_path / ef.MCAP_FILE]
    with open(tmp_path / ef.MCAP_FILE, "rb") as f:
        reader = make_reader(f)
        ticks = [decode(msg.data, SimFrame).header.tick
                 for _, ch, msg in reader.iter_messages(topics=["sim/frame"])]
        assert reader.get_summary() is not None
    assert ticks == [0, 1, 2, 3, 4, 6, 7, 8, 9]
    # A new episode in the same folder: a segment left from before cannot join its log.
    shutil.copyfile(tmp_path / ef.MCAP_FILE, tmp_path / "episode.seg1.mcap")
    loopback.query("doorway/tb3/recorder/reset", reset, timeout=20)
    assert ef.segments(tmp_path) == [tmp_path / ef.MCAP_FILE]
