"""Inbox: bounded per-topic lanes, FIFO across lanes, urgent first (shared/inbox.py)."""

from __future__ import annotations

import threading
import time

import pytest

from shared.inbox import Inbox


def drain(box: Inbox) -> list:
    out = []
    while (item := box.get(0.0)) is not None:
        out.append(item)
    return out


def test_items_come_out_in_put_order_across_topics_and_urgent_ones_first():
    box = Inbox(max_per_topic=10)
    for item in ("a1", "b1", "a2", "c1", "b2"):
        box.put(item[0], item)
    box.put("status", "s1", urgent=True)
    box.put("config", "s2", urgent=True)
    assert drain(box) == ["s1", "s2", "a1", "b1", "a2", "c1", "b2"]
    assert box.get(0.01) is None and box.empty()


def test_a_full_lane_drops_its_oldest_and_counts_it_without_touching_other_lanes():
    box = Inbox(max_per_topic=3)
    for i in range(10):
        box.put("flood", i)
    box.put("quiet", "q")
    assert len(box) == 4
    assert box.stats() == {"pending": 4, "high_water": 4, "dropped": {"flood": 7}}
    assert drain(box) == [7, 8, 9, "q"]
    assert box._lanes == {}  # no lane outlives its items


def test_get_waits_for_an_item_from_another_thread():
    box = Inbox(max_per_topic=1)
    threading.Timer(0.05, lambda: box.put("t", "late")).start()
    t0 = time.monotonic()
    assert box.get(2.0) == "late" and time.monotonic() - t0 < 1.0


def test_a_bound_below_one_is_refused():
    with pytest.raises(ValueError, match="max_per_topic"):
        Inbox(0)
