from __future__ import annotations

import numpy as np
import pytest

from shared import codec
from shared.messages import AnchorsState, CmdVel, Detections, Header, MapOccupancy, SimFrame
from shared.schema import (
    MAX_HEADER_CHARS,
    MAX_LIST_ITEMS,
    MAX_STRING_CHARS,
    MAX_TICK,
    REASONS,
    SERVICE_REASONS,
    Rejected,
    decode,
    encode,
)


def frame(**over):
    kw = dict(header=Header(tick=4, sim_time_s=0.4, episode="e1"),
              pose_xyyaw=np.array([1.0, 2.0, 0.5]), odom_xyyaw=np.array([1.0, 2.0, 0.5]),
              velocity_vw=np.array([0.1, 0.0]), scan_m=np.full(360, np.inf, np.float32))
    kw.update(over)
    return SimFrame(**kw)


def tree_of(msg):
    return codec.unpack(encode(msg))


def repack(tree):
    return codec.pack(tree)


def reason(payload, expected=None):
    with pytest.raises(Rejected) as info:
        decode(payload, expected)
    return info.value.reason


def test_round_trip_keeps_header_and_values():
    m = frame()
    out = decode(encode(m), SimFrame)
    assert out.header.schema == "sim/frame@1" and out.header.tick == 4
    np.testing.assert_array_equal(out.pose_xyyaw, m.pose_xyyaw)
    assert np.isinf(out.scan_m).all()  # scan_m declares non-finite allowed (ROS out of range)


def test_anchors_round_trip_with_lists_and_bools():
    m = AnchorsState(header=Header(tick=1), ids=np.array([3, 7]), labels=["doorway", "doorway"],
                     p_xy=np.zeros((2, 2)), q=np.array([0.2, 0.7]), visible=np.array([True, False]),
                     misses=np.array([0, 4], np.int32), active=np.array([False, True]))
    out = decode(encode(m), AnchorsState)
    assert out.labels == ["doorway", "doorway"] and out.active.tolist() == [False, True]


def test_every_reason_is_reachable():
    seen = set()
    seen.add(reason(b"\xc1"))  # malformed
    seen.add(reason(b"\x00" * (SimFrame.MAX_BYTES + 1), SimFrame))  # oversize
    t = tree_of(frame())
    t["header"]["schema"] = "sim/nothing@9"
    seen.add(reason(repack(t)))  # unknown_schema
    seen.add(reason(encode(frame()), CmdVel))  # wrong_schema
    t = tree_of(frame())
    del t["scan_m"]
    seen.add(reason(repack(t)))  # missing_field
    t = tree_of(frame())
    t["surprise"] = 1
    seen.add(reason(repack(t)))  # unknown_field
    t = tree_of(frame())
    t["collisions"] = "many"
    seen.add(reason(repack(t)))  # wrong_type
    seen.add(reason(encode(frame(pose_xyyaw=np.zeros(3, np.float32)))))  # bad_dtype
    seen.add(reason(encode(frame(pose_xyyaw=np.zeros(4)))))  # bad_shape
    seen.add(reason(encode(frame(pose_xyyaw=np.array([0.0, np.nan, 0.0])))))  # non_finite
    seen.add(reason(encode(frame(header=Header(tick=-1)))))  # bad_tick
    seen.add(reason(encode(frame(header=Header(robot="r" * (MAX_HEADER_CHARS + 1))))))  # too_long
    assert seen == set(REASONS) - set(SERVICE_REASONS)  # those: tests/shared/test_service_guards.py


def test_ticks_and_lengths_at_their_caps_pass_and_one_past_is_refused():
    assert decode(encode(frame(header=Header(tick=MAX_TICK))), SimFrame).header.tick == MAX_TICK
    assert reason(encode(frame(header=Header(tick=MAX_TICK + 1)))) == "bad_tick"
    assert reason(encode(frame(header=Header(tick=2**64 - 1)))) == "bad_tick"
    ep = "e" * MAX_HEADER_CHARS
    assert decode(encode(frame(header=Header(episode=ep))), SimFrame).header.episode == ep
    assert reason(encode(frame(header=Header(episode=ep + "e")))) == "too_long"

    def dets(labels):
        n = len(labels)
        return Detections(header=Header(), boxes_xyxy=np.zeros((n, 4), np.float32),
                          scores=np.zeros(n, np.float32), screen_outcomes=labels)

    assert len(decode(encode(dets(["x"] * MAX_LIST_ITEMS)), Detections).screen_outcomes) == MAX_LIST_ITEMS
    assert reason(encode(dets(["x"] * (MAX_LIST_ITEMS + 1)))) == "too_long"
    assert decode(encode(dets(["s" * MAX_STRING_CHARS])), Detections).screen_outcomes[0] == "s" * MAX_STRING_CHARS
    assert reason(encode(dets(["s" * (MAX_STRING_CHARS + 1)]))) == "too_long"
    assert reason(encode(dets(["s" * 15_000_000]))) == "too_long"  # a forged 15 MB string


def test_non_finite_scalar_and_bool_as_int_are_refused():
    t = tree_of(CmdVel(header=Header(), v_mps=0.1, w_rps=0.0))
    t["v_mps"] = float("inf")
    assert reason(repack(t)) == "non_finite"
    t["v_mps"] = 0.1
    t["goal_id"] = True
    assert reason(repack(t)) == "wrong_type"


def test_grid_shape_limits():
    big = MapOccupancy(header=Header(), origin_xy_m=(0.0, 0.0), resolution_m=0.05,
                       grid=np.zeros((3000, 3000), np.int8))
    assert reason(encode(big)) == "bad_shape"  # over the element limit
    ok = MapOccupancy(header=Header(), origin_xy_m=(0.0, 0.0), resolution_m=0.05,
                      grid=np.full((40, 30), -1, np.int8))
    assert decode(encode(ok), MapOccupancy).grid.shape == (40, 30)


def test_a_renamed_field_is_a_new_version():
    # perception/detections@2 renamed heuristic to screen_outcomes: a payload of version 1 is
    # refused by name, never read as version 2 with a field missing.
    msg = Detections(header=Header(), boxes_xyxy=np.zeros((1, 4), np.float32),
                     scores=np.zeros(1, np.float32), screen_outcomes=["ok"])
    assert Detections.SCHEMA == "perception/detections@2"
    tree = codec.unpack(encode(msg))
    tree["header"]["schema"] = "perception/detections@1"
    tree["heuristic"] = tree.pop("screen_outcomes")
    assert reason(codec.pack(tree)) == "unknown_schema"
    assert reason(codec.pack(tree), Detections) == "unknown_schema"
