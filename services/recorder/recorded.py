"""What the recorder holds of an episode's messages by topic and tick, apart from the bus and
the log: which messages are the episode's (the sim's ``ready`` announcement held for the reset
it precedes), the last of each topic and those of its last ticks (``recorder/latest``, what a
restarted service rejoins from: docs/architecture.md "Restarts"), and how far each topic got
(what ``finish`` waits for)."""

from __future__ import annotations

from collections import Counter

RECENT_TICKS = 4  # messages of each topic kept by tick for recorder/latest {"tick": k}

TAKE, HOLD_READY, AFTER_FINISH, OTHER_EPISODE = "take", "hold_ready", "after_finish", "other_episode"


def admission(state: str, episode: str, msg_episode: str, topic: str, msg_state: str | None) -> str:
    """What the recorder in ``state`` recording ``episode`` does with a message of
    ``msg_episode`` on ``topic`` (``msg_state``: a ``sim/episode`` announcement's state):
    :data:`TAKE` it, :data:`HOLD_READY` it until the reset, or drop it, counted as
    :data:`AFTER_FINISH` or :data:`OTHER_EPISODE`."""
    if msg_episode == episode and state == "recording":
        return TAKE
    # The sim announces an episode at its own reset, just before ours: whether that reached
    # us before or after our reset was a race, and identical episodes logged different
    # counts. The latest announcement waits for the reset it precedes.
    if topic == "sim/episode" and msg_state == "ready":
        return HOLD_READY
    if state == "finished" and msg_episode == episode:
        return AFTER_FINISH
    return OTHER_EPISODE


class Recorded:
    """The episode's messages taken so far, as received."""

    def __init__(self) -> None:
        self.last_ticks: dict[str, int] = {}
        self.messages: Counter[str] = Counter()
        self.latest: dict[str, bytes] = {}
        # The last few messages of each topic by tick: a service rejoining at tick k with an
        # input lagged by d (run.pipeline) needs that input of tick k - d, not the newest.
        self.recent: dict[str, dict[int, bytes]] = {}
        self.sim_ended = False

    def take(self, topic: str, tick: int, payload: bytes, ended: bool = False) -> None:
        """A message of ``tick`` on ``topic``; ``ended``: the sim's ``ended`` announcement."""
        self.messages[topic] += 1
        self.last_ticks[topic] = max(self.last_ticks.get(topic, -1), tick)
        self.latest[topic] = payload
        recent = self.recent.setdefault(topic, {})
        recent[tick] = payload
        if len(recent) > RECENT_TICKS:
            del recent[min(recent)]
        if ended:
            self.sim_ended = True

    def message(self, topic: str, tick: int | None, episode: str) -> bytes:
        """The last message on ``topic``, or that of ``tick`` among the last
        :data:`RECENT_TICKS`; ``ValueError`` (one line) when there is none."""
        if topic not in self.latest:
            raise ValueError(f"no {topic} recorded in episode {episode!r} yet")
        if tick is None:
            return self.latest[topic]
        if tick not in self.recent.get(topic, {}):
            raise ValueError(f"no {topic} of tick {tick} among the last {RECENT_TICKS} recorded")
        return self.recent[topic][tick]
