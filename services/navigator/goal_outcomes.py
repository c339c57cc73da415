"""The navigator's goal outcome totals of one episode, as ``nav/status`` carries them.

The totals are cumulative on the wire (and in the episode's goal metrics), so a goal's end is
counted once: from the core's list of goals it finished on a tick (a goal preempted by a new
one, say), or from the status itself when it turns terminal, or names another goal in the
same terminal state.
"""

from __future__ import annotations

from collections import Counter

TERMINAL = ("succeeded", "aborted", "canceled")


class GoalOutcomes:
    """Goals succeeded, aborted and canceled so far, and the status last counted from."""

    def __init__(self) -> None:
        self.counts: Counter[str] = Counter()
        self.last_status: dict = {}

    def reset(self) -> None:
        self.counts.clear()
        self.last_status = {}

    def resume(self, succeeded: int, aborted: int, canceled: int, goal_id: str, state: str) -> None:
        """Go on from the totals and goal of a recorded ``nav/status`` (a restarted navigator)."""
        self.counts.update(succeeded=succeeded, aborted=aborted, canceled=canceled)
        self.last_status = {"goal_id": goal_id, "state": state}

    def take(self, finished: list[dict], status: dict) -> None:
        """Count one tick: ``finished``, the status dicts of goals the core ended on it, and
        ``status``, the core's status after it (``state``, ``goal_id``)."""
        was = self.last_status.get("state")
        for done in finished:
            self.counts[done["state"]] += 1
        if status["state"] in TERMINAL and (
                was != status["state"] or self.last_status.get("goal_id") != status["goal_id"]):
            self.counts[status["state"]] += 1
        self.last_status = status

    def totals(self) -> dict[str, int]:
        """The ``nav/status`` totals fields."""
        return {f"{s}_total": self.counts[s] for s in TERMINAL}
