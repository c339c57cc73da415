"""When the sim steps, and with which command: the stepping schedule of docs/architecture.md
"Time, ticks and determinism" (lockstep, strict or pipelined, and free-run) and "Restarts"
(holds), apart from the bus and the physics.

Lockstep (the default): after publishing tick k the sim waits for the command stamped k and
for the scheduler's decision of tick k - ``run.pipeline.goal_to_sim_ticks`` (1: the decision of
the tick before, so the camera chain of tick k runs beside the control of tick k+1; 0: of tick
k, every stage of a tick in series), then steps; a command that has not come within
``run.lockstep_timeout_s`` of wall time becomes a zero command and the tick is counted as
degraded, so the loop never deadlocks. The episode ends when its window is over
(:mod:`sim_bridge.episode_run`) or when the decision the sim waits for says exploration is
done; joining that decision by tick makes the final tick the same in every run. Free-run: the sim steps at ``run.realtime_factor`` times
wall-clock speed with the latest command.

Holds: while the liveliness token of a service in ``run.hold_for`` is gone mid-episode the
lockstep sim steps nothing until ``start`` releases that service or ``run.rejoin_wait_s``
passed: a killed service costs the episode wall time, not ticks it would miss.

The sim bridge hands it what comes (the command of a tick, the scheduler's decision of a tick,
a service's liveliness token gone, a release) and asks it, at wall time ``now`` with the sim
at ``tick``, what to do (:meth:`StepSchedule.next`); it steps the simulator and publishes.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from shared import keys
from shared.run_params import RunParams

TICK_WALL_KEPT = 20_000  # tick periods summarised in status (33 min at 10 Hz); older ones drop
FREE_RUN_LOOK_S = 0.001  # wall time between looks at the clock while free-running
LOCKSTEP_LOOK_S = 0.01  # and in lockstep (StepSchedule.look_s says why)


@dataclass(frozen=True)
class Decision:
    """What the sim does now: ``step`` with ``(v, w)`` (``degraded``: not the command and
    decision the tick waited for), ``end`` the episode for ``reason``, ``hold`` (a service the
    lockstep waits for is away) or ``wait``. ``given_up``: the ``(service, away since)`` whose
    hold ran out on this look, released before deciding."""

    action: str
    v: float = 0.0
    w: float = 0.0
    degraded: bool = False
    reason: str = ""
    given_up: tuple[tuple[str, float], ...] = ()


WAIT = Decision("wait")
HOLD = Decision("hold")


class StepSchedule:
    """The stepping state of one sim: the commands and decisions in, the services away,
    the degraded ticks and the wall times the timeouts and free-run's due times count from."""

    def __init__(self, tick_s: float, realtime_factor: float, rejoin_wait_s: float,
                 hold_for: tuple[str, ...], lockstep: bool, timeout_s: float, goal_lag: int):
        self.tick_s = tick_s
        self.realtime_factor = realtime_factor
        self.rejoin_wait_s = rejoin_wait_s
        self.hold_for = tuple(hold_for)
        self.holds = 0  # since the process started
        # Wall time between successive frames of the episode, the last TICK_WALL_KEPT of them.
        self.tick_wall_s: deque[float] = deque(maxlen=TICK_WALL_KEPT)
        self.reset(lockstep, timeout_s, goal_lag)

    @classmethod
    def for_run(cls, rp: RunParams, tick_s: float) -> StepSchedule:
        """The schedule of the stack's ``run`` section, until a reset names its own."""
        return cls(tick_s, rp.realtime_factor, rp.rejoin_wait_s, rp.hold_for, rp.lockstep,
                   rp.lockstep_timeout_s, rp.pipeline.goal_to_sim_ticks)

    def reset(self, lockstep: bool, timeout_s: float, goal_lag: int,
              goal_states: dict[int, str] | None = None, degraded_ticks: int = 0) -> None:
        """A new episode, or one resumed with the decisions its next step waits for and the
        degraded ticks it had."""
        self.lockstep = lockstep
        self.timeout_s = timeout_s
        # Stepping past tick k takes the decision of tick k - goal_lag
        # (run.pipeline.goal_to_sim_ticks), which may come before the sim is at tick k.
        self.goal_lag = goal_lag
        self.goal_states: dict[int, str] = dict(goal_states or {})
        self.goal_state: str | None = None  # free-run: the latest decision
        self.cmd: tuple[float, float] | None = None  # lockstep: the command of the sim's tick
        self.latest_cmd: tuple[float, float] | None = None  # free-run: the latest command
        self.degraded_ticks = degraded_ticks
        self.stale_cmds = 0
        # Services whose token went away mid-episode, and since when. Replaced, never changed
        # in place: the token's news comes on Zenoh's thread (the caller holds a lock).
        self.away: dict[str, float] = {}
        self.published_wall = 0.0
        self.run_wall_start = 0.0
        self.tick_wall_s.clear()

    @property
    def look_s(self) -> float:
        """Wall time between the sim loop's looks at the schedule when no message comes."""
        # Free-run steps on the wall clock, so the loop looks often; lockstep steps right after
        # the message that completes a tick (Service.run calls on_idle then), and its looks
        # only time out waits (run.lockstep_timeout_s, holds), which 10 ms do not change.
        return LOCKSTEP_LOOK_S if self.lockstep else FREE_RUN_LOOK_S

    # ------------------------------------------------------------------ events
    def begin(self, now: float, tick: int, resumed: bool) -> None:
        """The episode starts ticking at ``tick``; a resumed one's first tick is one the robot
        did not move in."""
        self.run_wall_start = now - tick * self.tick_s / max(self.realtime_factor, 1e-9)
        if resumed:
            self.degraded_ticks += 1
        self.published_wall = 0.0  # the first frame starts the tick clock

    def published(self, now: float, running: bool) -> None:
        """A frame went out at ``now``."""
        if running and self.published_wall > 0:
            self.tick_wall_s.append(now - self.published_wall)  # the loop's period, tick by tick
        self.published_wall = now

    def command(self, tick: int, v: float, w: float, sim_tick: int) -> None:
        """The navigator's command stamped ``tick``, the sim at ``sim_tick``."""
        self.latest_cmd = (v, w)
        if tick == sim_tick:
            self.cmd = (v, w)
        elif self.lockstep:
            self.stale_cmds += 1

    def goal(self, tick: int, state: str, sim_tick: int) -> None:
        """The scheduler's decision of ``tick``, the sim at ``sim_tick``."""
        if not self.lockstep:
            self.goal_state = state
        elif sim_tick - self.goal_lag <= tick <= sim_tick:
            self.goal_states[tick] = state

    def token_gone(self, name: str, now: float) -> None:
        """``name``'s liveliness token went away: the lockstep holds while it is away."""
        if self.lockstep and name in self.hold_for:
            self.away = {**self.away, name: now}
            self.holds += 1

    def release(self, names: list[str], now: float) -> dict[str, float]:
        """End the holds for ``names``; returns those that were held, with since when. The
        tick's timeout counts anew from ``now``."""
        away = dict(self.away)
        since = {name: away.pop(name) for name in names if name in away}
        self.away = away
        self.published_wall = now
        return since

    # ------------------------------------------------------------------ decision
    def next(self, now: float, tick: int) -> Decision:
        """What to do at wall time ``now``, the sim at ``tick`` (running). A ``step`` is taken
        as done: the command of this tick is used up and the decisions older than the next
        step's dropped."""
        given_up: tuple[tuple[str, float], ...] = ()
        if self.away:
            if now - min(self.away.values()) <= self.rejoin_wait_s:
                return HOLD  # nothing steps that an absent stage would miss
            given_up = tuple(sorted(self.release(list(self.away), now).items()))
        if self.lockstep:
            decided = tick - self.goal_lag  # the scheduler's tick this step waits for
            decision = self.goal_states.get(decided, "" if decided < 0 else None)
            if self.cmd is not None and decision is not None:
                if decision == "done":
                    return Decision("end", reason="done", given_up=given_up)
                return self._step(tick, *self.cmd, degraded=False, given_up=given_up)
            if now - self.published_wall > self.timeout_s:
                v, w = self.cmd if self.cmd is not None else (0.0, 0.0)
                return self._step(tick, v, w, degraded=True, given_up=given_up)
            return Decision("wait", given_up=given_up) if given_up else WAIT
        if now >= self.due(tick):
            if self.goal_state == "done":
                return Decision("end", reason="done", given_up=given_up)
            c = self.latest_cmd
            v, w = c if c is not None else (0.0, 0.0)
            return self._step(tick, v, w, degraded=c is None, given_up=given_up)
        return Decision("wait", given_up=given_up) if given_up else WAIT

    def due(self, tick: int) -> float:
        """Free-run: the wall time the step past ``tick`` is due at."""
        return self.run_wall_start + tick * self.tick_s / self.realtime_factor

    def _step(self, tick: int, v: float, w: float, degraded: bool,
              given_up: tuple[tuple[str, float], ...]) -> Decision:
        self.cmd = None
        if self.lockstep:  # what the next step waits for is of a later tick
            oldest = tick + 1 - self.goal_lag
            self.goal_states = {t: g for t, g in self.goal_states.items() if t >= oldest}
        if degraded:
            self.degraded_ticks += 1
        return Decision("step", v, w, degraded, given_up=given_up)

    def tick_wall_ms(self) -> dict | None:
        """Mean, median and 95th percentile of the tick periods, in ms; None for none."""
        if not self.tick_wall_s:
            return None
        a = np.asarray(self.tick_wall_s) * 1e3
        return {"count": int(a.size), "mean": round(float(a.mean()), 3),
                "p50": round(float(np.percentile(a, 50)), 3),
                "p95": round(float(np.percentile(a, 95)), 3)}


def gone_service(key: str, kind: str) -> str | None:
    """The service whose liveliness token a sample of ``key`` (``<prefix>/<robot>/<service>/
    alive``) and ``kind`` (Zenoh's sample kind, as text) says went away; None for a token
    declared or a key of another form."""
    try:
        name = keys.split(key)[2]
    except ValueError:
        return None
    return name if kind.endswith("DELETE") else None
