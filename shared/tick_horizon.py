"""How far ahead of the sim a message's tick may be.

The sim's ``sim/frame`` of tick k is what every stage's output of tick k follows from, so no
honest message of an episode runs far ahead of the newest frame. A forged or corrupt header
with a tick far ahead would otherwise become the tick a join waits for (and every honest tick
after it "stale") or the tick ``status`` reports. :class:`TickHorizon` admits a message when
its tick is at most ``window`` ticks past the newest admitted frame; only ``sim/frame`` moves
that horizon. A real jump of the sim (frames lost while this process was stopped) is taken
after ``confirm`` consecutive frames past the horizon that follow each other within the
window: one forged frame, however far ahead, is refused and counted.
Pure: ticks in, decisions out.
"""

from __future__ import annotations

FRAME_TOPIC = "sim/frame"


class TickHorizon:
    """Admit ticks up to the newest ``sim/frame`` tick + ``window``; see the module doc."""

    def __init__(self, window: int, confirm: int = 3):
        if window < 1 or confirm < 1:
            raise ValueError(f"window and confirm must be >= 1, got {window}, {confirm}")
        self.window = int(window)
        self.confirm = int(confirm)
        self.reset()

    def reset(self) -> None:
        """A new episode: it starts at tick 0."""
        self.newest_frame = 0
        self._ahead: list[int] = []  # consecutive frames past the horizon, oldest first
        self.refused = 0
        self.jumps = 0

    def start_at(self, tick: int) -> None:
        """Join an episode under way: the newest frame is ``tick``."""
        self.newest_frame = int(tick)
        self._ahead.clear()

    @property
    def limit(self) -> int:
        """The highest tick admitted now."""
        return self.newest_frame + self.window

    def admit(self, topic: str, tick: int) -> bool:
        """Whether a message of ``topic`` stamped ``tick`` belongs to the episode as far as
        the sim has got; a frame within the horizon moves it."""
        if tick <= self.limit:
            if topic == FRAME_TOPIC:
                self.newest_frame = max(self.newest_frame, tick)
                self._ahead.clear()
            return True
        if topic == FRAME_TOPIC:
            if self._ahead and self._ahead[-1] < tick <= self._ahead[-1] + self.window:
                self._ahead.append(tick)
            else:
                self._ahead = [tick]
            if len(self._ahead) >= self.confirm:
                self.newest_frame = tick
                self._ahead.clear()
                self.jumps += 1
                return True
        self.refused += 1
        return False
