"""The recorder's queue of raw messages: the ``(key, payload)`` its Zenoh callback put and its
loop has not processed yet, worked off in slices so that queries are answered meanwhile.

Bounded by key like every service's inbox (:class:`shared.inbox.Inbox`), but far deeper
(``recorder.max_pending_per_topic``): the sim does not wait for the recorder, and in a normal
episode it must lag without losing a message (docs/architecture.md "Zenoh topology")."""

from __future__ import annotations

import time
from collections.abc import Callable

from shared.inbox import Inbox
from shared.schema import registered

OTHER_KEYS = "<other keys>"  # the queue lane of keys no message schema names


class RawQueue:
    """Raw messages of ``<prefix>/**`` waiting for ``process(key, payload)``."""

    def __init__(self, max_per_key: int, prefix: str, process: Callable[[str, bytes], None]):
        self._inbox = Inbox(max_per_key)
        # One lane per topic a message schema names, one for every other key: made-up keys
        # must not add lanes without bound.
        self._known = {f"{prefix}/{name.rsplit('@', 1)[0]}" for name in registered()}
        self._process = process
        self.most = 0  # the most found waiting at the start of a slice (runtime max_pending)

    def put(self, key: str, payload: bytes) -> None:
        """One message as received (on Zenoh's thread)."""
        self._inbox.put(key if key in self._known else OTHER_KEYS, (key, payload))

    def work(self, budget_s: float | None) -> None:
        """Process what waits, for at most ``budget_s`` of wall time (None: until none does)."""
        end = time.perf_counter() + budget_s if budget_s is not None else None
        self.most = max(self.most, len(self._inbox))
        while end is None or time.perf_counter() < end:
            item = self._inbox.get(0.0)
            if item is None:
                return
            self._process(*item)

    def drain(self) -> None:
        """Process everything that waits (at a reset: messages of the previous episode or
        none), not counted in :attr:`most`."""
        while (item := self._inbox.get(0.0)) is not None:
            self._process(*item)

    def next(self, timeout_s: float) -> None:
        """Process the next message, waiting up to ``timeout_s`` for one."""
        item = self._inbox.get(timeout_s)
        if item is not None:
            self._process(*item)

    def stats(self) -> dict:
        return self._inbox.stats()

    def __len__(self) -> int:
        return len(self._inbox)
