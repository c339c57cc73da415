"""TickHorizon: which ticks a message may carry (shared/tick_horizon.py)."""

from __future__ import annotations

import pytest

from shared.tick_horizon import FRAME_TOPIC, TickHorizon


def test_other_topics_may_run_a_window_ahead_of_the_newest_frame_and_never_move_it():
    h = TickHorizon(window=10)
    assert h.admit("map/occupancy", 10) and not h.admit("map/occupancy", 11)
    for t in range(4):
        assert h.admit(FRAME_TOPIC, t)
    assert h.limit == 13
    assert h.admit("nav/status", 13) and not h.admit("nav/status", 14)
    assert not h.admit("nav/status", 10**6) and h.newest_frame == 3  # refused, moved nothing
    assert h.admit(FRAME_TOPIC, 1)  # a late frame is admitted and leaves the horizon
    assert h.newest_frame == 3 and h.refused == 3 and h.jumps == 0


def test_forged_frames_between_honest_ones_never_add_up_to_a_jump():
    h = TickHorizon(window=64, confirm=3)
    got = [h.admit(FRAME_TOPIC, t) for t in (0, 1, 10**9, 2, 10**9 + 1, 3, 10**9 + 2, 4)]
    assert got == [True, True, False, True, False, True, False, True]
    assert h.newest_frame == 4 and h.refused == 3 and h.jumps == 0
    # three far frames in a row, but more than a window apart: still no jump
    assert not any(h.admit(FRAME_TOPIC, t) for t in (1000, 2000, 3000))
    assert h.newest_frame == 4


def test_a_real_jump_is_taken_at_the_confirming_frame_and_reset_starts_over():
    h = TickHorizon(window=64, confirm=3)
    h.admit(FRAME_TOPIC, 100)  # within 0 + 64? no: 100 > 64, the first of a run ahead
    assert h.newest_frame == 0
    assert [h.admit(FRAME_TOPIC, t) for t in (101, 130)] == [False, True]  # 100, 101, 130
    assert h.newest_frame == 130 and h.limit == 194 and h.jumps == 1 and h.refused == 2
    assert h.admit("scheduler/goal", 194)
    h.reset()
    assert (h.newest_frame, h.refused, h.jumps) == (0, 0, 0) and not h.admit("x/y", 65)


def test_bad_parameters_are_refused():
    with pytest.raises(ValueError, match="window and confirm"):
        TickHorizon(window=0)
