"""The recorder's finish and what it holds of an episode (services.recorder.finish,
services.recorder.recorded), without a bus."""

from __future__ import annotations

import pytest

from services.recorder.finish import (
    FinishRequest,
    finish_request,
    laggards,
    runtime_report,
    service_statuses,
)
from services.recorder.recorded import (
    AFTER_FINISH,
    HOLD_READY,
    OTHER_EPISODE,
    RECENT_TICKS,
    TAKE,
    Recorded,
    admission,
)


def test_a_finish_request_is_checked_and_its_wait_capped():
    assert finish_request({"end_reason": "window", "final_tick": 30, "wait_s": 60,
                           "sim": {"degraded_ticks": 2}}, 10.0) == FinishRequest(
        "window", 30, None, 10.0, {"degraded_ticks": 2})
    assert finish_request({"end_reason": "done", "topics": ["sim/frame"], "sim": 3}, 10.0) == \
        FinishRequest("done", None, ["sim/frame"], 10.0, None)
    assert finish_request({"end_reason": "done", "wait_s": 0}, 10.0).wait_s == 0.0


@pytest.mark.parametrize(("request_", "says"), [
    ({}, "finish needs end_reason"),
    ({"end_reason": ""}, "finish needs end_reason"),
    ({"end_reason": "done", "final_tick": True}, "final_tick must be an integer, got True"),
    ({"end_reason": "done", "final_tick": -1}, "final_tick must be >= 0, got -1"),
    ({"end_reason": "done", "topics": "sim/frame"}, "topics must be a list of topic names"),
    ({"end_reason": "done", "wait_s": float("nan")}, "wait_s must be a number >= 0, got nan"),
])
def test_a_finish_request_of_another_form_is_refused(request_, says):
    with pytest.raises(ValueError, match=says):
        finish_request(request_, 10.0)


def test_finish_waits_for_every_per_tick_topic_and_the_sims_end():
    last = {"sim/frame": 30, "nav/cmd_vel": 29, "sim/rgbd": 28, "sim/episode": 0, "map/occupancy": 30}
    seen = list(last)
    # Sparse topics are not waited for; the sim's end is, with a final tick and no topics.
    assert laggards(30, None, last, seen, sim_ended=False) == {"nav/cmd_vel": 29, "sim/episode": 0}
    assert laggards(30, None, last, seen, sim_ended=True) == {"nav/cmd_vel": 29}
    # Without a final tick the target is the newest frame, and the end is not waited for.
    assert laggards(None, None, {**last, "sim/frame": 29}, seen, sim_ended=False) == {}
    # Named topics only; one never recorded lacks everything.
    assert laggards(30, ["map/semantic", "sim/frame"], last, seen, sim_ended=False) == {
        "map/semantic": -1}


def test_the_runtime_report_takes_each_stage_from_its_status():
    statuses = {
        "sim": {"loop": {"count": 31}, "handler_errors": 0, "rejected": {}, "sync": None,
                "real_time_factor": 1.7, "step_ms": 4.25, "state": "ended"},
        "perception": {"loop": {"count": 16}, "handler_errors": 1, "rejected": {"oversize": 2},
                       "sync": {"fired": 16}, "latency": {"detector": 12.5, "pipeline": 20.0}},
    }
    report = runtime_report("house-0-1", 12.34567, statuses, {"nav/cmd_vel": 29}, {"processed": 9})
    assert report == {
        "episode": "house-0-1", "wall_s": 12.346, "real_time_factor": 1.7, "sim_step_ms": 4.25,
        "perception_detector_ms": 12.5, "perception_pipeline_ms": 20.0,
        "stages": {"sim": {"loop": {"count": 31}, "handler_errors": 0, "rejected": {}, "sync": None},
                   "perception": {"loop": {"count": 16}, "handler_errors": 1,
                                  "rejected": {"oversize": 2}, "sync": {"fired": 16}}},
        "missing": {"nav/cmd_vel": 29}, "recorder": {"processed": 9}, "services": statuses}
    assert list(report) == ["episode", "wall_s", "real_time_factor", "sim_step_ms",
                            "perception_detector_ms", "perception_pipeline_ms", "stages",
                            "missing", "recorder", "services"]  # runtime.json's order
    assert runtime_report("e", 0.0, {}, {}, {})["perception_detector_ms"] is None


def test_each_services_status_is_its_last_reply_that_parses():
    assert service_statuses({"sim": [b'{"step_ms": 4}', b'{"step_ms": 5}'], "mapping": [b"\x93"],
                             "anchors": [b'{"loop": 1}', b"not json"], "navigator": []}) == {
        "sim": {"step_ms": 5}, "anchors": {"loop": 1}}


def test_the_sims_ready_announcement_waits_for_the_reset_it_precedes():
    # Before the recorder's reset (it still records the last episode, or resets).
    assert admission("recording", "ep-1", "ep-2", "sim/episode", "ready") == HOLD_READY
    assert admission("resetting", "ep-2", "ep-2", "sim/episode", "ready") == HOLD_READY
    assert admission("recording", "ep-2", "ep-2", "sim/episode", "ready") == TAKE
    assert admission("recording", "ep-1", "ep-2", "sim/frame", None) == OTHER_EPISODE
    assert admission("recording", "ep-1", "ep-2", "sim/episode", "ended") == OTHER_EPISODE
    assert admission("finished", "ep-1", "ep-1", "sim/frame", None) == AFTER_FINISH
    assert admission("finished", "ep-1", "ep-0", "sim/frame", None) == OTHER_EPISODE


def test_the_recorded_messages_keep_the_last_ticks_of_each_topic():
    r = Recorded()
    for tick in range(6):
        r.take("sim/frame", tick, b"f%d" % tick)
    r.take("sim/frame", 3, b"late")  # a late message: the newest received, not the last tick
    r.take("sim/episode", 6, b"end", ended=True)
    assert RECENT_TICKS == 4
    assert sorted(r.recent["sim/frame"]) == [2, 3, 4, 5]
    assert r.last_ticks == {"sim/frame": 5, "sim/episode": 6}
    assert r.messages == {"sim/frame": 7, "sim/episode": 1} and r.sim_ended
    assert r.message("sim/frame", None, "ep") == b"late"
    assert r.message("sim/frame", 5, "ep") == b"f5" and r.message("sim/frame", 3, "ep") == b"late"
    with pytest.raises(ValueError, match="no sim/frame of tick 1 among the last 4 recorded"):
        r.message("sim/frame", 1, "ep")
    with pytest.raises(ValueError, match="no map/semantic recorded in episode 'ep' yet"):
        r.message("map/semantic", None, "ep")
