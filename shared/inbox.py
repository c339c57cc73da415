"""What a service's loop works through: items put by Zenoh's threads, taken by the loop thread.

Each topic has its own lane holding at most ``max_per_topic`` items; a full lane drops its
oldest item and counts it, so a flood on one topic costs bounded memory and delays no other
topic by more than one lane's worth. Items are taken in the order they were put, across
lanes, except that urgent items (read-only control queries: ``status``, ``config``) are taken
first, so that ``status`` answers under any flood. Thread-safe; no Zenoh here.
"""

from __future__ import annotations

import threading
from collections import Counter, deque
from typing import Any

URGENT = "\0urgent"  # the lane of urgent items; no topic is named so


class Inbox:
    """Bounded per-topic lanes, FIFO across lanes, urgent items first; see the module doc."""

    def __init__(self, max_per_topic: int):
        if max_per_topic < 1:
            raise ValueError(f"max_per_topic must be >= 1, got {max_per_topic}")
        self.max_per_topic = int(max_per_topic)
        self._cond = threading.Condition()
        self._lanes: dict[str, deque[tuple[int, Any]]] = {}
        self._seq = 0
        self._size = 0
        self.dropped: Counter[str] = Counter()  # by topic: items a full lane pushed out
        self.high_water = 0

    def put(self, topic: str, item: Any, urgent: bool = False) -> None:
        lane_key = URGENT if urgent else topic
        with self._cond:
            lane = self._lanes.get(lane_key)
            if lane is None:
                lane = self._lanes[lane_key] = deque()
            if len(lane) >= self.max_per_topic:
                lane.popleft()
                self.dropped[topic] += 1
                self._size -= 1
            lane.append((self._seq, item))
            self._seq += 1
            self._size += 1
            self.high_water = max(self.high_water, self._size)
            self._cond.notify()

    def get(self, timeout_s: float) -> Any | None:
        """The next item, waiting up to ``timeout_s``; None when none came."""
        with self._cond:
            if not self._size and not self._cond.wait_for(lambda: self._size > 0, timeout_s):
                return None
            key = URGENT if URGENT in self._lanes else min(self._lanes,
                                                            key=lambda k: self._lanes[k][0][0])
            lane = self._lanes[key]
            item = lane.popleft()[1]
            if not lane:  # no lane outlives its items: a flood of made-up topics leaves nothing
                del self._lanes[key]
            self._size -= 1
            return item

    def stats(self) -> dict:
        """Pending items, the most ever pending at once, and the drops by topic."""
        with self._cond:
            return {"pending": self._size, "high_water": self.high_water,
                    "dropped": dict(self.dropped)}

    def __len__(self) -> int:
        with self._cond:
            return self._size

    def empty(self) -> bool:
        return len(self) == 0
