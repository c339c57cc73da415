from __future__ import annotations

import pytest

from shared.sync import Joined, TickSync


def test_fires_once_per_complete_tick_in_order():
    s = TickSync({"a": 0, "b": 0}, timeout_s=1.0)
    assert s.add("a", 0, "a0", 0.0) == ([], [])
    fired, gaps = s.add("b", 0, "b0", 0.01)
    assert [(j.tick, j.msgs) for j in fired] == [(0, {"a": "a0", "b": "b0"})] and gaps == []
    s.add("b", 1, "b1", 0.1)
    fired, _ = s.add("a", 1, "a1", 0.1)
    assert fired[0].tick == 1 and s.fired == 2


def test_stale_messages_dropped_and_counted():
    s = TickSync({"a": 0, "b": 0}, timeout_s=1.0)
    s.add("a", 5, 1, 0.0)
    s.add("b", 5, 1, 0.0)
    assert s.add("a", 5, "again", 0.1) == ([], []) and s.add("b", 3, "old", 0.1) == ([], [])
    assert s.stale == 2 and s.pending_ticks() == []


def test_a_later_complete_tick_waits_for_an_earlier_one_then_both_fire_in_order():
    """The pipelined sim may publish tick 3's frame before tick 2's camera image is in."""
    s = TickSync({"a": 0, "b": 0}, timeout_s=1.0)
    s.add("a", 2, "a2", 0.0)
    s.add("a", 3, "a3", 0.1)
    assert s.add("b", 3, "b3", 0.2) == ([], [])  # held behind tick 2
    fired, gaps = s.add("b", 2, "b2", 0.3)
    assert [j.tick for j in fired] == [2, 3] and gaps == [] and s.last_fired == 3


def test_a_held_tick_fires_when_the_earlier_one_times_out():
    s = TickSync({"a": 0, "b": 0}, timeout_s=1.0)
    s.add("a", 2, "a2", 0.0)
    s.add("a", 3, "a3", 0.5)
    assert s.add("b", 3, "b3", 0.5) == ([], [])
    assert s.expire(0.9) == ([], [])
    fired, gaps = s.expire(1.1)
    assert [j.tick for j in fired] == [3]
    assert [(g.tick, g.missing, g.reason) for g in gaps] == [(2, ("b",), "timeout")]


def test_a_tick_with_only_lagged_inputs_is_superseded_by_a_later_complete_one():
    s = TickSync({"a": 0, "n": 1}, timeout_s=1.0)
    s.add("a", 0, "a0", 0.0)  # tick 0 fires: no n of tick -1
    s.add("n", 1, "n1", 0.1)  # joined with tick 2; tick 2's own input never comes
    s.add("n", 2, "n2", 0.2)  # tick 3
    fired, gaps = s.add("a", 3, "a3", 0.3)
    assert [j.tick for j in fired] == [3]
    assert [(g.tick, g.missing, g.reason) for g in gaps] == [(2, ("a",), "superseded")]


def test_timeout_reports_the_gap():
    s = TickSync({"a": 0, "b": 0, "c": 0}, timeout_s=0.5)
    s.add("a", 7, 1, 10.0)
    s.add("c", 7, 1, 10.2)
    assert s.expire(10.4) == ([], [])
    _, gaps = s.expire(10.6)
    assert [(g.tick, g.missing, g.reason) for g in gaps] == [(7, ("b",), "timeout")]
    assert s.gaps == 1 and s.pending_ticks() == []


def test_lagged_topic_joins_previous_tick_and_is_optional_at_start():
    s = TickSync({"map": 0, "nav": 1}, timeout_s=1.0)
    fired, _ = s.add("map", 0, "m0", 0.0)  # tick 0 has no nav of tick -1
    assert fired[0].msgs == {"map": "m0"}
    s.add("nav", 0, "n0", 0.0)  # nav of tick 0 is joined with map of tick 1
    fired, _ = s.add("map", 1, "m1", 0.1)
    assert fired[0].tick == 1 and fired[0].msgs == {"map": "m1", "nav": "n0"}


def test_overflow_bounds_memory():
    s = TickSync({"a": 0, "b": 0}, timeout_s=100.0, max_pending=3)
    gaps = [g for t in range(5) for g in s.add("a", t, t, 0.0)[1]]
    assert [g.tick for g in gaps] == [0, 1] and all(g.reason == "overflow" for g in gaps)
    assert len(s.pending_ticks()) == 3


def test_reset_and_bad_arguments():
    s = TickSync({"a": 0}, timeout_s=1.0)
    s.add("a", 9, 1, 0.0)
    s.reset()
    assert s.add("a", 0, 1, 0.0)[0][0].tick == 0  # tick 0 is not stale after a reset
    with pytest.raises(KeyError):
        s.add("zzz", 0, 1, 0.0)
    with pytest.raises(ValueError):
        TickSync({}, 1.0)


def test_requires_narrows_a_tick_to_what_its_first_input_announces():
    def needs(tick, msgs):
        frame = msgs.get("frame")
        return ("frame", "image") if frame is None or frame["camera"] else ("frame",)

    s = TickSync({"frame": 0, "image": 0}, timeout_s=1.0, requires=needs)
    fired, _ = s.add("frame", 0, {"camera": False}, 0.0)
    assert fired[0].msgs == {"frame": {"camera": False}}
    assert s.add("frame", 1, {"camera": True}, 0.1) == ([], [])
    fired, _ = s.add("image", 1, "img", 0.1)
    assert fired[0].msgs == {"frame": {"camera": True}, "image": "img"}
    s.add("image", 2, "img2", 0.2)  # the image may come first; it waits for its frame
    fired, _ = s.add("frame", 2, {"camera": True}, 0.2)
    assert fired[0].tick == 2


def test_timeout_fires_a_tick_that_lacks_only_optional_topics():
    s = TickSync({"map": 0, "nav": 1}, timeout_s=0.5)
    s.add("map", 0, "m0", 0.0)
    s.add("map", 1, "m1", 1.0)  # nav of tick 0 never comes
    fired, gaps = s.expire(1.6, optional=("nav",))
    assert [(j.tick, j.msgs) for j in fired] == [(1, {"map": "m1"})] and gaps == []
    assert s.partial == 1 and s.gaps == 0
    assert s.add("nav", 0, "late", 1.7) == ([], []) and s.stale == 1  # too late to join tick 1
    s.add("nav", 1, "n1", 2.0)
    _, gaps = s.expire(2.6, optional=("map",))  # only nav arrived: nothing to fire with
    assert gaps == [] or all(g.reason == "timeout" for g in gaps)


def test_early_lagged_inputs_do_not_start_a_ticks_timeout():
    """Pipelined (run.pipeline): the map and goal of tick k-1 reach the navigator while the sim
    still waits for tick k-1's command; tick k's clock starts with its own frame."""
    s = TickSync({"sim/frame": 0, "scheduler/goal": 1, "map/occupancy": 1}, timeout_s=0.5)
    assert s.add("sim/frame", 0, "f0", 0.0)[0] == [Joined(0, {"sim/frame": "f0"})]  # lags: not yet
    s.add("map/occupancy", 0, "m0", 0.1)
    s.add("scheduler/goal", 0, "g0", 0.1)
    assert s.expire(1.5) == ([], [])  # 1.4 s later, still waiting for frame 1: no gap
    fired, gaps = s.add("sim/frame", 1, "f1", 1.6)
    assert fired == [Joined(1, {"map/occupancy": "m0", "scheduler/goal": "g0", "sim/frame": "f1"})]
    assert gaps == [] and s.gaps == 0
    s.add("sim/frame", 2, "f2", 2.0)  # its own input came: now it times out
    assert s.expire(2.4) == ([], [])
    _, gaps = s.expire(2.6)
    assert [(g.tick, g.missing, g.reason) for g in gaps] == [(2, ("scheduler/goal", "map/occupancy"), "timeout")]
