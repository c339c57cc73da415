"""The sim's episode as its resets and ticks run it (sim_bridge.episode_run) on a stand-in
simulator, no bus and no SAPIEN: what a reset prepares and replies, start, a tick's step and its
timing, the commands of other episodes, the window, status and ``sim/episode``."""

from __future__ import annotations

import time
from types import SimpleNamespace

import numpy as np
import pytest
from sim_rooms import square_room

from shared.messages import SimEpisode
from shared.run_params import RunParams
from shared.schema import Header
from sim_bridge.episode_run import EpisodeRun, config_digest
from sim_bridge.layouts.model import Layout
from sim_bridge.reset_request import episode_request, load_layout, resume_state
from sim_bridge.simulator import SimParams
from sim_bridge.stepping import StepSchedule

TICK_S = 0.1


class StandInSim:
    """What EpisodeRun asks of a Simulator; records the calls."""

    def __init__(self) -> None:
        self.params = SimParams(tick_s=TICK_S)
        self.calls: list[tuple] = []
        self.tick, self.start_index, self.frame = 0, 0, None

    def reset(self, layout, start_index, seed):
        self.calls.append(("reset", layout.name, start_index, seed))
        self.tick, self.start_index = 0, start_index
        self.frame = SimpleNamespace(tick=0, collisions=0)

    def resume(self, layout, start_index, seed, tick, pose, odom, collisions):
        self.calls.append(("resume", layout.name, start_index, seed, tick, list(pose), list(odom), collisions))
        self.tick, self.start_index = tick, start_index
        self.frame = SimpleNamespace(tick=tick, collisions=collisions)

    def step(self, v, w, camera_later):
        time.sleep(0.002)
        self.calls.append(("step", v, w, camera_later))
        self.tick += 1
        self.frame = SimpleNamespace(tick=self.tick, sim_time_s=self.tick * TICK_S, collisions=0,
                                     camera_pending=self.tick % 2 == 0)
        return self.frame

    def finish_camera(self):
        time.sleep(0.002)
        self.calls.append(("finish_camera",))
        return "image"


def room(starts: int = 3) -> Layout:
    lay = square_room()
    lay.start_poses = [(0.1 * i, 0.0, 0.0) for i in range(starts)]
    return lay


def run(**run_params) -> tuple[EpisodeRun, StandInSim, RunParams]:
    sim, rp = StandInSim(), RunParams(**run_params)
    return EpisodeRun(sim, StepSchedule.for_run(rp, TICK_S), rp.window_s), sim, rp


def prepared(request: dict, **run_params) -> tuple[EpisodeRun, StandInSim, dict]:
    ep, sim, rp = run(**run_params)
    req = episode_request(request, rp, TICK_S)
    info = ep.reset(req, room(), resume_state(request.get("resume")), 1, request.get("config"))
    return ep, sim, info


def test_a_reset_prepares_the_episode_its_request_names_and_replies_what_it_is():
    ep, sim, info = prepared({"seed": 7, "layout_seed": 4, "window_s": 2.0, "lockstep": False})
    assert sim.calls == [("reset", "square", 7 % 3, 7)]  # the seed picks the start pose
    assert info == {"layout_name": "square", "family": "", "layout_seed": 4, "seed": 7,
                    "start_index": 1, "window_s": 2.0, "tick_s": TICK_S, "lockstep": False,
                    "bounds_m": list(room().bounds_m()), "start_pose": [0.1, 0.0, 0.0]}
    assert (ep.state, ep.name, ep.count, ep.resumed, ep.config_digest) == ("ready", "square-7-1", 1, False, "")
    assert not ep.schedule.lockstep and ep.schedule.goal_lag == 1
    ep.reset(episode_request({"seed": 7, "start_index": 2}, RunParams(), TICK_S), room(), None, 0, None)
    assert sim.calls[-1] == ("reset", "square", 2, 7) and ep.name == "square-7-2"


def test_the_configuration_digest_is_of_the_tree_whatever_its_key_order():
    assert config_digest(None) == ""
    tree = {"run": {"seed": 3}, "sim": {"tick_s": 0.1}}
    assert config_digest(tree) == "59d92d6932578bb8"
    assert config_digest({"sim": {"tick_s": 0.1}, "run": {"seed": 3}}) == "59d92d6932578bb8"
    assert prepared({"config": tree})[0].config_digest == "59d92d6932578bb8"


def test_a_resume_continues_at_its_tick_with_the_decisions_and_degraded_ticks_it_had():
    resume = {"tick": 50, "pose_xyyaw": [0.5, 0.2, 1.0], "odom_xyyaw": [0.4, 0.2, 1.0],
              "collisions": 2, "degraded_ticks": 7, "goal_states": {"49": "goal"}}
    ep, sim, _ = prepared({"seed": 3, "resume": resume})
    assert sim.calls == [("resume", "square", 0, 3, 50, [0.5, 0.2, 1.0], [0.4, 0.2, 1.0], 2)]
    assert ep.resumed and ep.schedule.goal_states == {49: "goal"}
    assert ep.schedule.degraded_ticks == 7
    assert ep.start(1000.0)  # the resumed tick is one the robot did not move in
    assert ep.schedule.degraded_ticks == 8
    assert ep.schedule.run_wall_start == pytest.approx(1000.0 - 50 * TICK_S)  # real time factor 1


def test_start_begins_a_prepared_episode_once():
    ep, _, _ = run()
    with pytest.raises(ValueError, match=r"^cannot start in state 'idle': reset an episode first$"):
        ep.start(10.0)
    ep, _, _ = prepared({})
    assert ep.start(10.0) and ep.state == "running" and ep.schedule.run_wall_start == 10.0
    assert not ep.start(11.0) and ep.schedule.run_wall_start == 10.0
    ep.end("stopped")
    with pytest.raises(ValueError, match="cannot start in state 'ended'"):
        ep.start(12.0)


def test_a_step_sends_its_frame_before_the_image_renders_and_times_both():
    ep, sim, _ = prepared({})
    ep.start(0.0)
    sent = []
    frame, camera = ep.step(0.2, -0.1, lambda f: sent.append(("sent", f.tick)) or sim.calls.append(sent[-1]))
    assert (frame.tick, camera) == (1, None) and sim.calls[-2:] == [("step", 0.2, -0.1, True), ("sent", 1)]
    first = ep.step_ms
    assert first >= 2.0 and ep.step_ms_total == first
    frame, camera = ep.step(0.0, 0.0, lambda f: sim.calls.append(("sent", f.tick)))
    assert camera == "image" and sim.calls[-2:] == [("sent", 2), ("finish_camera",)]
    assert ep.step_ms >= 4.0 and ep.step_ms_total == pytest.approx(first + ep.step_ms)


def test_commands_and_decisions_count_only_for_the_running_episode():
    ep, _, _ = prepared({})
    ep.command(True, 0, 0.2, 0.0)  # not started yet
    ep.goal(True, 0, "goal")
    assert ep.schedule.stale_cmds == 1 and ep.schedule.cmd is None and ep.schedule.goal_states == {}
    ep.start(0.0)
    ep.command(False, 0, 0.2, 0.0)  # of another episode
    ep.goal(False, 0, "goal")
    assert ep.schedule.stale_cmds == 2 and ep.schedule.cmd is None and ep.schedule.goal_states == {}
    ep.command(True, 0, 0.2, 0.1)
    ep.goal(True, 0, "goal")
    assert ep.schedule.cmd == (0.2, 0.1) and ep.schedule.goal_states == {0: "goal"}


def test_the_window_status_and_announcement():
    ep, _, _ = run()
    idle = ep.status(5.0)
    assert (idle["state"], idle["tick"], idle["layout"], idle["sim_time_s"], idle["real_time_factor"],
            idle["collisions"], idle["tick_wall_ms"]) == ("idle", -1, None, 0.0, None, 0, None)
    ep, sim, _ = prepared({"window_s": 1.0})
    ep.start(100.0)
    for _ in range(4):
        frame, _ = ep.step(0.1, 0.0, lambda f: ep.schedule.published(100.0 + f.tick * 0.2, True))
    assert not ep.window_over(frame)
    assert ep.window_over(SimpleNamespace(sim_time_s=0.99999999995)) and not ep.window_over(
        SimpleNamespace(sim_time_s=0.9))
    ep.end("window")
    st = ep.status(100.8)  # 0.4 s of sim time in 0.8 s of wall time
    assert list(st) == ["state", "end_reason", "tick", "sim_time_s", "layout", "lockstep",
                        "config_digest", "holds", "held_for", "degraded_ticks", "stale_cmds",
                        "collisions", "step_ms", "step_ms_total", "real_time_factor", "tick_wall_ms"]
    assert (st["state"], st["end_reason"], st["tick"], st["layout"], st["real_time_factor"]) == (
        "ended", "window", 4, "square", 0.5)
    assert st["sim_time_s"] == pytest.approx(0.4) and st["tick_wall_ms"]["count"] == 3
    assert st["tick_wall_ms"]["mean"] == pytest.approx(200.0)
    msg = ep.announcement(lambda tick, t: Header(tick=tick, sim_time_s=t, episode="e"), "ended")
    assert isinstance(msg, SimEpisode) and (msg.header.tick, msg.state, msg.end_reason) == (4, "ended", "window")
    assert msg.header.sim_time_s == pytest.approx(0.4)
    assert (msg.layout_name, msg.seed, msg.start_index, msg.window_s, msg.tick_s, msg.lockstep) == (
        "square", 1, 1, 1.0, TICK_S, True)
    np.testing.assert_allclose(msg.bounds_m, room().bounds_m())


def test_a_layout_is_the_requests_family_and_seed_or_its_file(tmp_path):
    rp = RunParams()
    lay = load_layout(episode_request({"family": "compact", "layout_seed": 2}, rp, TICK_S))
    assert (lay.name, lay.family, lay.seed) == ("compact-2", "compact", 2)
    path = tmp_path / "room.json"
    room().save(path)
    rp = RunParams(layout_file=str(path))
    assert load_layout(episode_request({}, rp, TICK_S)).name == "square"
