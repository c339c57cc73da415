"""Which occupancy a tick's observations meet: the semantic cycle of tick k runs against the
occupancy of tick k (docs/architecture.md "Time, ticks and determinism"), kept from its scan
until its observations come, and observations that come before their tick's scan went in wait
for it. Apart from the bus and the layers."""

from __future__ import annotations

from typing import Any

STALE, EARLY, LATE, READY = "stale", "early", "late", "ready"


class SemanticPairing:
    """The kept occupancies and held observations of one episode, by tick."""

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        # Occupancy probability of the camera ticks whose scan went in and whose observations
        # have not come yet, and observations that came before their tick's scan went in.
        self.probability: dict[int, Any] = {}
        self.early: dict[int, Any] = {}
        self.last_tick = -1  # the newest tick whose observations were taken
        self.late = 0  # observations of a tick whose scan never went in, or whose occupancy is gone
        self.stale = 0  # observations of a tick already handled: dropped

    def keep(self, tick: int, probability: Any) -> None:
        """The occupancy of camera tick ``tick``, which its observations will take."""
        self.probability[tick] = probability

    def occupancy_out(self, tick: int, horizon_ticks: int) -> Any | None:
        """The occupancy of ``tick`` went out: the observations of ``tick`` held for it, if
        any, to be taken now (:meth:`take`)."""
        # Kept probabilities older than the tick horizon belong to observations that will not
        # come (a perception that missed them); a cycle never waits on them.
        for old in [t for t in self.probability if t < tick - horizon_ticks]:
            del self.probability[old]
        for skipped in [t for t in self.early if t < tick]:  # their scan never went in
            del self.early[skipped]
            self.late += 1
        return self.early.pop(tick, None)

    def take(self, tick: int, obs: Any, occupancy_tick: int | None,
             cycles: bool) -> tuple[str, Any | None]:
        """The observations ``obs`` of ``tick``, the newest occupancy out of ``occupancy_tick``
        (None: none yet); ``cycles``: they run a semantic cycle (a camera tick, the layer on).
        Returns :data:`STALE` (a repeat, dropped), :data:`EARLY` (held until their scan),
        :data:`LATE` (their occupancy is gone: no cycle on a guess) or :data:`READY` with
        the occupancy to cycle against (None where kept for none)."""
        if tick <= self.last_tick:  # perception sends its ticks in order: a repeat
            self.stale += 1
            return STALE, None
        if occupancy_tick is None or tick > occupancy_tick:
            self.early[tick] = obs
            return EARLY, None
        self.last_tick = tick
        prob = self.probability.pop(tick, None)
        if prob is None and cycles:
            self.late += 1
            return LATE, None
        return READY, prob
