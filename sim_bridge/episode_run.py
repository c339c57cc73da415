"""The sim's episode as its resets and ticks run it: the state it is in (``idle``; ``ready``
once a reset prepared it; ``running`` once started; ``ended`` by its window, a "done" decision
or a stop), the layout, seed and window the reset gave it, the step of a tick with the time it
took, and what the sim's status and ``sim/episode`` say of it.

A reset carrying ``resume`` (:func:`sim_bridge.reset_request.resume_state`: tick, pose,
odometry, collisions and degraded ticks of the last recorded frame) continues that episode at
``tick`` instead of starting it (docs/architecture.md "Restarts"). Apart from the bus: the sim
bridge hands in the checked reset and what :class:`sim_bridge.stepping.StepSchedule` decides,
and publishes what comes back.
"""

from __future__ import annotations

import hashlib
import json
import time
from collections.abc import Callable
from typing import Any

from shared.messages import SimEpisode
from shared.schema import Header
from sim_bridge.layouts.model import Layout
from sim_bridge.reset_request import EpisodeRequest
from sim_bridge.simulator import CameraFrame, Frame, Simulator
from sim_bridge.stepping import StepSchedule


def config_digest(config: Any) -> str:
    """The first 16 hex digits of the sha256 of a reset's resolved configuration (its JSON with
    sorted keys): which configuration ran, in status; empty for none."""
    if config is None:
        return ""
    return hashlib.sha256(json.dumps(config, sort_keys=True).encode()).hexdigest()[:16]


class EpisodeRun:
    """The episode ``sim`` runs, stepped as ``schedule`` decides; ``window_s`` until a reset
    names one."""

    def __init__(self, sim: Simulator, schedule: StepSchedule, window_s: float) -> None:
        self.sim = sim
        self.schedule = schedule
        self.tick_s = sim.params.tick_s
        self.state = "idle"
        self.layout: Layout | None = None
        self.window_s = window_s
        self.end_reason = ""
        self.count = 0  # episodes reset since the process started
        self.seed = 0
        self.step_ms = 0.0
        self.step_ms_total = 0.0  # physics and rendering since the process started
        self.config_digest = ""
        self.resumed = False

    @property
    def name(self) -> str:
        """The episode's id where its reset names none."""
        assert self.layout is not None
        return f"{self.layout.name}-{self.seed}-{self.count}"

    def reset(self, req: EpisodeRequest, layout: Layout, resume: dict | None, goal_lag: int,
              config: Any) -> dict:
        """Prepare the episode ``req`` names on ``layout`` (``resume``: continued at its tick),
        ``goal_lag`` its ``run.pipeline.goal_to_sim_ticks``, ``config`` its resolved
        configuration (None: none given). Returns the reset's reply but for the episode's id."""
        self.layout = layout
        start_index = req.start_index if req.start_index >= 0 else req.seed % len(layout.start_poses)
        self.window_s = req.window_s
        if resume is None:
            self.sim.reset(layout, start_index=start_index, seed=req.seed)
        else:
            self.sim.resume(layout, start_index, req.seed, resume["tick"], resume["pose_xyyaw"],
                            resume["odom_xyyaw"], resume["collisions"])
        self.seed = req.seed
        self.count += 1
        # A resumed tick waits for the decisions it had; the tick itself is one the robot did
        # not move in (start).
        self.schedule.reset(req.lockstep, req.timeout_s, goal_lag,
                            resume["goal_states"] if resume is not None else None,
                            resume["degraded_ticks"] if resume is not None else 0)
        self.end_reason = ""
        self.config_digest = config_digest(config)
        self.resumed = resume is not None
        self.state = "ready"
        return {
            "layout_name": layout.name, "family": layout.family, "layout_seed": req.layout_seed,
            "seed": req.seed, "start_index": start_index, "window_s": self.window_s,
            "tick_s": self.tick_s, "lockstep": req.lockstep, "bounds_m": list(layout.bounds_m()),
            "start_pose": list(map(float, layout.start_poses[start_index])),
        }

    def start(self, now: float) -> bool:
        """``start`` at wall time ``now``: True where it starts the prepared episode ticking
        (its first frame is to go out, degraded where resumed), False where it runs already;
        ``ValueError`` in another state."""
        if self.state not in ("ready", "running"):
            raise ValueError(f"cannot start in state {self.state!r}: reset an episode first")
        if self.state == "running":
            return False
        self.state = "running"
        self.schedule.begin(now, self.sim.tick, self.resumed)
        return True

    def command(self, ours: bool, tick: int, v: float, w: float) -> None:
        """The navigator's command stamped ``tick``; ``ours``: of this episode. A command
        while no episode runs, or of another episode, is stale."""
        if self.state != "running" or not ours:
            self.schedule.stale_cmds += 1
            return
        self.schedule.command(tick, v, w, self.sim.tick)

    def goal(self, ours: bool, tick: int, state: str) -> None:
        """The scheduler's decision of ``tick``; ``ours``: of this episode."""
        if self.state == "running" and ours:
            self.schedule.goal(tick, state, self.sim.tick)

    def step(self, v: float, w: float,
             send: Callable[[Frame], None]) -> tuple[Frame, CameraFrame | None]:
        """One tick with command ``(v, w)``: the frame goes to ``send`` while its image renders,
        since the navigator's command, which the next step waits on, needs the frame only
        (docs/architecture.md "Time, ticks and determinism"); perception and mapping wait for
        the image, returned with the frame (None off camera ticks). ``step_ms`` counts physics,
        sensing and rendering, not the sending."""
        t0 = time.perf_counter()
        frame = self.sim.step(v, w, camera_later=True)
        step_s = time.perf_counter() - t0
        send(frame)
        camera = None
        if frame.camera_pending:
            t1 = time.perf_counter()
            camera = self.sim.finish_camera()
            step_s += time.perf_counter() - t1
        self.step_ms = step_s * 1e3
        self.step_ms_total += self.step_ms
        return frame, camera

    def window_over(self, frame: Frame) -> bool:
        return frame.sim_time_s >= self.window_s - 1e-9

    def end(self, reason: str) -> None:
        self.state = "ended"
        self.end_reason = reason

    def announcement(self, header: Callable[..., Header], state: str) -> SimEpisode:
        """``sim/episode`` saying ``state`` (ready, resumed, ended) at the sim's tick;
        ``header(tick, sim_time_s)`` stamps it."""
        lay, tick = self.layout, self.sim.tick
        assert lay is not None
        return SimEpisode(
            header=header(tick, tick * self.tick_s), state=state, layout_name=lay.name,
            family=lay.family, seed=int(self.seed), start_index=int(self.sim.start_index),
            window_s=self.window_s, tick_s=self.tick_s, bounds_m=tuple(map(float, lay.bounds_m())),
            lockstep=self.schedule.lockstep, end_reason=self.end_reason)

    def status(self, now: float) -> dict:
        """The sim's own status fields at wall time ``now``."""
        s, sim = self.schedule, self.sim
        wall = now - s.run_wall_start if self.state in ("running", "ended") else 0.0
        sim_t = sim.tick * self.tick_s if self.layout else 0.0
        return {
            "state": self.state, "end_reason": self.end_reason,
            "tick": sim.tick if self.layout else -1, "sim_time_s": sim_t,
            "layout": self.layout.name if self.layout else None, "lockstep": s.lockstep,
            "config_digest": self.config_digest, "holds": s.holds, "held_for": sorted(s.away),
            "degraded_ticks": s.degraded_ticks, "stale_cmds": s.stale_cmds,
            "collisions": sim.frame.collisions if sim.frame else 0,
            "step_ms": round(self.step_ms, 3), "step_ms_total": round(self.step_ms_total, 1),
            "real_time_factor": round(sim_t / wall, 3) if wall > 0 else None,
            "tick_wall_ms": s.tick_wall_ms(),
        }
