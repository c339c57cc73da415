"""Exact-time synchronisation of several topics by tick.

A service that needs ``map/occupancy`` and ``sim/frame`` of the same tick feeds every message
to :class:`TickSync`, which hands back each tick once all its inputs are in. A topic may be
joined with a lag: ``{"nav/status": 1}`` pairs the navigator's status of tick k-1 with the
other inputs of tick k (the loop's feedback edge), and is not required for ticks below its lag.
Pure: time is passed in, so tests drive it without clocks.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any


@dataclass(frozen=True)
class Joined:
    """All inputs of one tick, by topic."""

    tick: int
    msgs: dict[str, Any]


@dataclass(frozen=True)
class Gap:
    """A tick given up on: which topics never arrived, and why; ``msgs`` what did arrive."""

    tick: int
    missing: tuple[str, ...]
    reason: str  # "timeout" | "superseded" | "overflow"
    msgs: dict[str, Any] = field(default_factory=dict)


@dataclass
class _Pending:
    first_seen_s: float | None  # when the tick's first own input came; None: only lagged ones yet
    msgs: dict[str, Any] = field(default_factory=dict)
    complete: bool = False  # every input in, held behind an older tick still waiting


class TickSync:
    """Join N topics by tick; fire once per complete tick, in tick order.

    ``topics`` maps each topic to its lag in ticks (0 for same-tick joins). A message whose
    effective tick (tick + lag) is at or below the last fired tick is stale: dropped and
    counted. A tick that completes while an older one is still waiting (within its timeout) is
    held until that one completes or times out, so ticks fire in order: in the pipelined
    lockstep (run.pipeline) the sim may publish tick k+1's frame before tick k's large camera
    image has arrived, and tick k must still be handled. An incomplete tick older than
    ``timeout_s`` is a ``timeout`` gap; one whose own inputs have not begun to come when a later
    tick fires is a ``superseded`` gap. A tick's age counts from its first input of lag 0 (of
    any input, when all are lagged): the lagged inputs of tick k come early by design,
    typically while the sim still waits for tick k-1, and must not time tick k out before its
    own inputs exist.
    ``requires(tick, msgs_so_far)`` may narrow which topics a tick needs (a camera image only
    on camera ticks, as the frame that has arrived says).
    """

    def __init__(
        self,
        topics: Mapping[str, int],
        timeout_s: float,
        max_pending: int = 64,
        requires: Callable[[int, dict[str, Any]], Iterable[str]] | None = None,
    ):
        if not topics:
            raise ValueError("TickSync needs at least one topic")
        if any(lag < 0 for lag in topics.values()):
            raise ValueError(f"lags must be >= 0: {dict(topics)}")
        self.topics = dict(topics)
        self._all_lagged = all(lag > 0 for lag in self.topics.values())
        self.timeout_s = float(timeout_s)
        self.max_pending = int(max_pending)
        self.requires = requires
        self.reset()

    def reset(self) -> None:
        """Forget everything (a new episode starts at tick 0 again)."""
        self._pending: dict[int, _Pending] = {}
        self.last_fired: int | None = None
        self.fired = 0
        self.stale = 0
        self.gaps = 0
        self.partial = 0

    def _required(self, tick: int, msgs: dict[str, Any] | None = None) -> tuple[str, ...]:
        base = tuple(t for t, lag in self.topics.items() if tick - lag >= 0)
        if self.requires is None or msgs is None:
            return base
        narrowed = set(self.requires(tick, msgs))
        return tuple(t for t in base if t in narrowed)

    def add(self, topic: str, tick: int, msg: Any, now_s: float) -> tuple[list[Joined], list[Gap]]:
        """Feed one message; returns the ticks it completed and the gaps it caused."""
        if topic not in self.topics:
            raise KeyError(f"topic {topic!r} is not synchronised here ({sorted(self.topics)})")
        eff = tick + self.topics[topic]
        if self.last_fired is not None and eff <= self.last_fired:
            self.stale += 1
            return [], []
        pend = self._pending.setdefault(eff, _Pending(None))
        if pend.first_seen_s is None and (self.topics[topic] == 0 or self._all_lagged):
            pend.first_seen_s = now_s
        pend.msgs[topic] = msg
        gaps: list[Gap] = []
        if len(self._pending) > self.max_pending:
            oldest = min(self._pending)
            gaps.append(self._gap(oldest, "overflow"))
        if not all(t in pend.msgs for t in self._required(eff, pend.msgs)):
            return [], gaps
        pend.complete = True
        fired, superseded = self._flush()
        return fired, gaps + superseded

    def _flush(self) -> tuple[list[Joined], list[Gap]]:
        """Fire the complete ticks that no older tick still waiting holds back, in order."""
        fired: list[Joined] = []
        gaps: list[Gap] = []
        while True:
            done = [t for t, p in self._pending.items() if p.complete]
            if not done:
                return fired, gaps
            tick = min(done)
            older = sorted(t for t in self._pending if t < tick)
            if any(self._pending[t].first_seen_s is not None for t in older):
                return fired, gaps  # held until that one completes or times out
            for t in older:  # only lagged inputs so far: they cannot catch up now
                gaps.append(self._gap(t, "superseded"))
            pend = self._pending.pop(tick)
            self.last_fired = tick
            self.fired += 1
            fired.append(Joined(tick, pend.msgs))

    def expire(self, now_s: float, optional: Iterable[str] = ()) -> tuple[list[Joined], list[Gap]]:
        """Give up on incomplete ticks that have waited longer than the timeout.

        A timed-out tick that lacks only ``optional`` topics fires anyway with what it has
        (counted in ``partial``): a stage that missed one tick's feedback must not stall the
        loop for good. The others are gaps.
        """
        optional = set(optional)
        fired: list[Joined] = []
        gaps: list[Gap] = []
        for t in sorted(t for t, p in self._pending.items() if not p.complete
                        and p.first_seen_s is not None and now_s - p.first_seen_s > self.timeout_s):
            gap = self._gap(t, "timeout")
            if gap.msgs and set(gap.missing) <= optional and (self.last_fired is None or t > self.last_fired):
                self.gaps -= 1
                self.partial += 1
                self.last_fired = t
                fired.append(Joined(t, gap.msgs))
            else:
                gaps.append(gap)
        if gaps or fired:  # what those held back goes now
            more, superseded = self._flush()
            fired += more
            gaps += superseded
        return fired, gaps

    def _gap(self, tick: int, reason: str) -> Gap:
        pend = self._pending.pop(tick)
        self.gaps += 1
        missing = tuple(t for t in self._required(tick, pend.msgs) if t not in pend.msgs)
        return Gap(tick, missing, reason, pend.msgs)

    def pending_ticks(self) -> list[int]:
        return sorted(self._pending)
