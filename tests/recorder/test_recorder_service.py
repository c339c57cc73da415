"""The recorder service over real Zenoh on loopback: a fake sim's ground truth, a few ticks of
synthetic messages, and a finish whose metrics agree with what the MCAP file holds."""

from __future__ import annotations

import json
import shutil
import time
from collections import Counter

import numpy as np
import pytest
from synthetic import TICKS, FakeSim, announcement, send_ticks, start_recording, tick_messages

from services.recorder import episode_files as ef
from services.recorder import foxglove as fx
from services.recorder.mcap_log import read_mcap
from services.recorder.metrics import path_length
from services.recorder.service import RecorderParams, RecorderService
from shared.messages import SimEpisode, SimFrame
from shared.run_params import RunParams
from shared.schema import decode, encode

# Views of every profile, per episode of TICKS ticks (5 camera frames): the grids at most once
# a second, and only when changed (the map changes at ticks 3, 6 and 9, the semantic layer
# every tick); one depth image a second.
VIEWS = {fx.TF: TICKS, fx.TF_STATIC: 1, fx.SCAN: TICKS, fx.POSE: TICKS, fx.CMD_VEL: TICKS,
         fx.MAP: 1, fx.SEMANTIC: 1, fx.METRICS: TICKS, fx.PLAN: 1, fx.TRAJECTORY: 1,
         fx.ANCHORS: TICKS, fx.GOAL: TICKS, fx.FRONTIERS: TICKS, fx.REACHABLE: 1, fx.DOORWAYS: 1}
CAMERA_VIEWS = {fx.CAMERA: 5, fx.CALIBRATION: 5, fx.DEPTH: 1}


@pytest.mark.parametrize("profile", ["full", "default", "light"])
def test_finish_writes_metrics_that_agree_with_the_mcap(loopback, tmp_path, profile):
    loopback.add(FakeSim(None, loopback.bus))
    loopback.add(RecorderService(RecorderParams(profile=profile), loopback.bus, run=RunParams(out_root=str(tmp_path))))
    client = loopback.connect()
    assert loopback.query("doorway/tb3/sim/reset", {"episode": "ep1"}) == {}
    reply = loopback.query("doorway/tb3/recorder/reset", {
        "episode": "ep1", "out_dir": str(tmp_path), "window_s": 1.0, "meta": {"seed": 3}})
    assert reply["doorways"] == 2 and reply["reachable_cells"] == 36
    # Noise the recorder must count and drop: a message of another episode, a malformed one.
    stale = tick_messages(0, episode="old")[0][1]
    client.put("doorway/tb3/sim/frame", encode(stale))
    client.put("doorway/tb3/sim/frame", b"\x93not msgpack of a frame")
    for _ in range(2):  # a key no schema names, counted each time (known types are kept)
        client.put("doorway/tb3/made/up", b"\x80")
    sent: Counter[str] = Counter()
    for k in range(TICKS):
        for topic, msg in tick_messages(k):
            client.put(f"doorway/tb3/{topic}", encode(msg))
            sent[topic] += 1
        if k == 3:  # probes: a forged far-future frame, another robot's frame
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
    raw = Counter(x.topic for x in logged if not x.topic.startswith("/"))
    assert raw == (sent if profile == "full" else sent - Counter({"sim/rgbd": 5}))
    frames = [decode(x.data, SimFrame) for x in logged if x.topic == "sim/frame"]
    assert [f.header.tick for f in frames] == list(range(TICKS))
    xy = np.array([f.pose_xyyaw[:2] for f in frames])
    assert m["path_length_m"] == path_length(xy)
    views = Counter(x.topic for x in logged if x.topic.startswith("/"))
    assert views == Counter({**VIEWS, **(CAMERA_VIEWS if profile != "light" else {})})
    # The live plot's coverage is the metrics' coverage of the same map.
    plotted = [json.loads(x.data) for x in logged if x.topic == fx.METRICS]
    assert [p["tick"] for p in plotted] == list(range(TICKS))
    assert plotted[-1]["coverage"] == m["coverage_final"] and plotted[-1]["anchor_q_max"] == 0.7
    assert plotted[-1]["anchors_active"] == 2 and plotted[-1]["collisions"] == m["collisions"]
    assert plotted[-1]["path_length_m"] == pytest.approx(m["path_length_m"], rel=1e-12)
    runtime = json.loads((tmp_path / ef.RUNTIME_FILE).read_text())
    assert runtime["real_time_factor"] == 2.5 and "sim" in runtime["services"]
    status = loopback.query("doorway/tb3/recorder/status")
    assert status["state"] == "finished"
    assert status["rejected"] == {"malformed": 1, "future_tick": 1, "wrong_robot": 1}
    assert status["other_episode_dropped"] == 1 and status["last_tick"] == TICKS - 1
    assert status["unknown_topics"] == {"made/up": 2}
    assert status["live"]["coverage_final"] == 0.5
    assert status["profile"] == profile and status["mcap"]["capped"] == 0
    assert status["live_url"] is None and status["tf_static_from"] == "defaults"


@pytest.mark.parametrize("arrives", ["before_reset", "after_reset"])
def test_the_sims_ready_announcement_is_logged_whenever_it_arrives(loopback, tmp_path, arrives):
    """The sim announces ``ready`` at its reset, which precedes the recorder's: it belongs to
    the new episode whether it reaches the recorder before or after the recorder's reset."""
    loopback.add(FakeSim(None, loopback.bus))
    loopback.add(RecorderService(RecorderParams(), loopback.bus, run=RunParams(out_root=str(tmp_path))))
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


def answering(client, key: str, timeout_s: float = 10.0) -> None:
    """A service just started answers its queries once its declarations went round: a query
    sent sooner gets no reply at all."""
    deadline = time.monotonic() + timeout_s
    while not any(r.ok is not None for r in client.get(key, timeout=1.0)):
        assert time.monotonic() < deadline, f"nothing answers {key}"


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
    client = start_recording(loopback, tmp_path, RecorderParams())
    send_ticks(client)
    # Every tick is in, the announcement is not: finish waits for it, then says it is missing.
    out = loopback.query("doorway/tb3/recorder/finish",
                         {"end_reason": "window", "final_tick": TICKS - 1, "wait_s": 0.5},
                         timeout=20)
    assert out["missing"] == {"sim/episode": -1} and not out["metrics"]["complete"]


@pytest.mark.parametrize("via", ["start", "reset"])
@pytest.mark.parametrize("item, coverage, wire", [
    (None, 0.5, 0.09),
    # The map's free cells hold 20 at the final tick: known free for 25, not for 10.
    ("scheduler.frontier.free_threshold=10", 0.0, 0.09),
    # Wire support 3/255 = 0.012 is active above 0.001, not above 0.02.
    ("mapping.semantic.active_threshold=0.02", 0.5, 0.0)])
def test_a_set_on_mapping_or_scheduler_moves_the_recorders_recount(loopback, tmp_path, via, item,
                                                                    coverage, wire):
    """The recorder reads the thresholds it recounts with from the mapping's and the
    scheduler's sections of the configuration it starts with, or the one an episode's reset
    carries (variants that differ in the scheduler share one stack)."""
    from shared import config as cfg
    from shared.service import from_config

    sets = [f"run.out_root={tmp_path}"] + ([item] if item else [])
    conf = cfg.load(None, None, sets).with_section("bus", loopback.bus)
    start = conf if via == "start" else cfg.load(None, None, sets[:1]).with_section("bus", loopback.bus)
    loopback.add(FakeSim(None, loopback.bus))
    loopback.add(from_config(RecorderService, start))
    client = loopback.connect()
    loopback.query("doorway/tb3/sim/reset", {"episode": "ep1"})
    loopback.query("doorway/tb3/recorder/reset", {"episode": "ep1", "out_dir": str(tmp_path),
                                                  "config": conf.to_tree()})
    for k in range(TICKS):
        for topic, msg in tick_messages(k):
            if topic == "map/occupancy" and k == TICKS - 1:
                msg.grid[msg.grid == 0] = 20
            client.put(f"doorway/tb3/{topic}", encode(msg))
    client.put("doorway/tb3/sim/episode", encode(announcement()))
    m = loopback.query("doorway/tb3/recorder/finish", {"end_reason": "window", "final_tick": TICKS - 1},
                       timeout=20)["metrics"]
    assert m["complete"] and m["activation_ratio"] == 0.09  # the mapping's own count
    assert (m["coverage_final"], m["activation_ratio_wire"]) == (coverage, wire)


@pytest.mark.parametrize("listed", [False, True])
def test_the_services_whose_status_finish_asks_for_are_the_stacks(loopback, tmp_path, monkeypatch,
                                                                  listed):
    """A service added to deploy/stack.yaml is asked for its status at finish, alive token or
    not (a busy peer's liveliness query may miss one)."""
    import yaml

    from shared import supervisor

    assert set(supervisor.stack_services()) == {"router", "sim", "slam", "perception", "anchors",
                                                "mapping", "navigator", "scheduler", "recorder"}
    stack = yaml.safe_load(supervisor.STACK_FILE.read_text())
    if listed:
        stack["programs"].append({"name": "odometer", "module": "shared.echo", "priority": 30})
    (tmp_path / "stack.yaml").write_text(yaml.safe_dump(stack))
    monkeypatch.setattr(supervisor, "STACK_FILE", tmp_path / "stack.yaml")
    client = start_recording(loopback, tmp_path, RecorderParams(status_timeout_s=0.5))
    answers = client.declare_queryable("doorway/tb3/odometer/status",
                                       lambda q: q.reply(q.key_expr, b'{"odometer": 1}'))
    send_ticks(client)
    client.put("doorway/tb3/sim/episode", encode(announcement()))
    loopback.query("doorway/tb3/recorder/finish", {"end_reason": "window", "final_tick": TICKS - 1},
                   timeout=20)
    answers.undeclare()
    services = json.loads((tmp_path / ef.RUNTIME_FILE).read_text())["services"]
    assert "sim" in services
    assert services.get("odometer") == ({"odometer": 1} if listed else None)


def test_reset_without_a_sim_fails_with_a_clear_message(loopback, tmp_path):
    params = RecorderParams(ground_truth_timeout_s=0.5)
    loopback.add(RecorderService(params, loopback.bus, run=RunParams(out_root=str(tmp_path))))
    client = loopback.connect()
    replies = list(client.get("doorway/tb3/recorder/reset", payload=json.dumps(
        {"episode": "x", "out_dir": str(tmp_path)}).encode(), timeout=5))
    err = json.loads(replies[0].err.payload.to_bytes())["error"]
    assert "no answer from doorway/tb3/sim/ground_truth" in err
    replies = list(client.get("doorway/tb3/recorder/finish", payload=b'{"end_reason": "window"}',
                              timeout=5))
    assert "reset an episode first" in json.loads(replies[0].err.payload.to_bytes())["error"]


def test_a_restarted_recorder_replays_its_log_and_finishes_over_both_segments(loopback, tmp_path):
    """A recorder killed mid-episode leaves a log without summary; the restarted one,
    reset with ``rejoin_tick``, makes it whole, replays it into the metrics, records on in a
    second segment, and ``finish`` joins both into one ``episode.mcap``."""
    from mcap.reader import make_reader

    from services.recorder.mcap_log import McapParams, is_complete

    params = RecorderParams(mcap=McapParams(flush_period_s=0.2))
    loopback.add(FakeSim(None, loopback.bus))
    first = loopback.add(RecorderService(params, loopback.bus, run=RunParams(out_root=str(tmp_path))))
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

    loopback.add(RecorderService(params, loopback.bus, run=RunParams(out_root=str(tmp_path))))
    answering(loopback.client, "doorway/tb3/recorder/status")  # its queryables reached the router
    reply = loopback.query("doorway/tb3/recorder/reset", {**reset, "rejoin_tick": 6}, timeout=20)
    # Flushes after the frames of ticks 2 and 4 (0.2 s apart): ticks 0-3 whole (9 messages a
    # tick; the default profile does not log camera frames raw) and frame 4: 4 * 9 + 1.
    assert reply["replayed"] == 37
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


def test_the_recorder_writes_only_inside_its_stacks_folder(loopback, tmp_path):
    """A reset naming a folder outside run.out_root (directly, by '..', or
    through a symbolic link inside it) is refused, and nothing is written there; the recorder
    keeps serving."""
    root, outside = tmp_path / "stack", tmp_path / "elsewhere"
    root.mkdir()
    outside.mkdir()
    (root / "link").symlink_to(outside)
    loopback.add(FakeSim(None, loopback.bus))
    loopback.add(RecorderService(RecorderParams(), loopback.bus, run=RunParams(out_root=str(root))))
    client = loopback.connect()
    loopback.query("doorway/tb3/sim/reset", {"episode": "ep1"})
    for bad in (outside, root / ".." / "elsewhere", root / "link" / "ep", "/etc", 42):
        replies = list(client.get("doorway/tb3/recorder/reset", payload=json.dumps(
            {"episode": "ep1", "out_dir": bad if bad == 42 else str(bad)}).encode(), timeout=5))
        err = json.loads(replies[0].err.payload.to_bytes())["error"]
        assert ("outside the stack's folder" in err) if bad != 42 else ("path string" in err), err
    assert list(outside.iterdir()) == []
    ok = loopback.query("doorway/tb3/recorder/reset", {"episode": "ep1", "out_dir": str(root / "ep")})
    assert ok is not None and (root / "ep" / "episode.mcap").exists()


def test_a_path_is_confined_to_out_root_and_nothing_is_without_one(tmp_path):
    rp = RunParams(out_root=str(tmp_path))
    assert rp.confine(str(tmp_path / "a" / "b"), "out_dir") == (tmp_path / "a" / "b").resolve()
    assert rp.confine(str(tmp_path), "out_dir") == tmp_path.resolve()
    with pytest.raises(ValueError, match="outside the stack's folder"):
        rp.confine(str(tmp_path / "a" / ".." / ".."), "out_dir")
    with pytest.raises(ValueError, match="run.out_root is not set"):
        RunParams().confine(str(tmp_path), "out_dir")


def test_finish_arguments_are_checked_and_its_wait_is_capped(loopback, tmp_path):
    client = start_recording(loopback, tmp_path, RecorderParams(finish_wait_s=0.5))
    for bad, why in (({"wait_s": "x"}, "wait_s must be a number >= 0"),
                     ({"wait_s": -1}, "wait_s must be a number >= 0"),
                     ({"final_tick": -3}, "final_tick must be >= 0"),
                     ({"topics": "sim/frame"}, "topics must be a list")):
        replies = list(client.get("doorway/tb3/recorder/finish", payload=json.dumps(
            {"end_reason": "window", "final_tick": 5, **bad}).encode(), timeout=5))
        assert why in json.loads(replies[0].err.payload.to_bytes())["error"]
    t0 = time.monotonic()  # nothing will come: a wait of 10^9 s ends at finish_wait_s
    out = loopback.query("doorway/tb3/recorder/finish",
                         {"end_reason": "window", "final_tick": 5, "wait_s": 1e9}, timeout=20)
    assert time.monotonic() - t0 < 5.0 and out["missing"]


def test_latest_names_the_newest_message_or_one_of_the_last_ticks(loopback, tmp_path):
    """A service rejoining at tick k with an input lagged by d (run.pipeline) asks for that
    input of tick k - d, which need not be the newest."""
    from services.recorder.recorded import RECENT_TICKS

    client = start_recording(loopback, tmp_path, RecorderParams())
    send_ticks(client)

    def latest(request):
        replies = list(client.get("doorway/tb3/recorder/latest", payload=json.dumps(request).encode(),
                                  timeout=5.0))
        if replies[0].ok is None:
            return replies[0].err.payload.to_bytes().decode()
        return decode(replies[0].ok.payload.to_bytes(), SimFrame).header.tick

    deadline = time.monotonic() + 10
    while latest({"topic": "sim/frame"}) != TICKS - 1 and time.monotonic() < deadline:
        time.sleep(0.05)
    assert latest({"topic": "sim/frame"}) == TICKS - 1
    assert [latest({"topic": "sim/frame", "tick": t}) for t in range(TICKS - RECENT_TICKS, TICKS)] == list(
        range(TICKS - RECENT_TICKS, TICKS))
    too_old = TICKS - RECENT_TICKS - 1
    assert f"no sim/frame of tick {too_old} among the last {RECENT_TICKS}" in latest({"topic": "sim/frame", "tick": too_old})
    assert "tick must be an integer" in latest({"topic": "sim/frame", "tick": "3"})
