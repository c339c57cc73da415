"""The sim bridge service: the SAPIEN simulator on the bus.

Publishes ``sim/frame`` every tick and ``sim/rgbd`` on camera ticks; takes ``nav/cmd_vel``.
Lockstep (the default): after publishing tick k the sim waits for the command stamped k and
for the scheduler's decision of tick k - ``run.pipeline.goal_to_sim_ticks`` (1: the decision of
the tick before, so the camera chain of tick k runs beside the control of tick k+1; 0: of tick
k, every stage of a tick in series), then steps; a command that has not come within
``run.lockstep_timeout_s`` of wall time becomes a zero command and the tick is counted as
degraded, so the loop never deadlocks. The episode ends when the window is over or when the
decision the sim waits for says exploration is done; joining that decision by tick makes the
final tick the same in every run. Free-run: the sim steps at ``run.realtime_factor`` times
wall-clock speed with the latest command.

Queryables besides the common ones: ``start`` (begin ticking the episode prepared by
``reset``; in a running episode, release a hold), ``stop``, ``ground_truth`` (msgpack, for the
recorder), ``render`` (PNG), ``episode`` (the last ``sim/episode`` announcement, msgpack: the
latched episode for a process that starts late).

Restarts (docs/architecture.md "Restarts"): a reset carrying ``resume`` (tick, pose, odometry,
collisions and degraded ticks of the last recorded frame) continues that episode at ``tick``
instead of starting it; and while the liveliness token of a service in ``run.hold_for`` is
gone mid-episode the lockstep sim holds (steps nothing) until ``start`` releases that service
(``{"release": name}``, once the runner has reset it into the episode) or ``run.rejoin_wait_s``
passed: a killed service costs the episode wall time, not ticks it would miss.
"""

from __future__ import annotations

import hashlib
import json
import logging
import time

from shared import keys
from shared.messages import CmdVel, SchedulerGoal, SimEpisode
from shared.service import Service, main
from sim_bridge.reset_request import episode_request, resume_state
from sim_bridge.simulator import Frame, SimParams, Simulator
from sim_bridge.stepping import StepSchedule
from sim_bridge.wire import frame_messages, ground_truth_payload, rgbd_message

log = logging.getLogger(__name__)

FREE_RUN_LOOK_S = 0.001  # wall time between looks at the clock while free-running
LOCKSTEP_LOOK_S = 0.01  # and in lockstep (the property idle_period_s says why)


class SimBridgeService(Service):
    NAME = "sim"
    SECTION = "sim"
    EXTRA_SECTIONS = ("robot",)
    HORIZON_FROM_FRAMES = False  # its horizon is the frames it publishes (Service.publish)
    params: SimParams

    @property
    def idle_period_s(self) -> float:  # type: ignore[override]
        # Free-run steps on the wall clock, so the loop looks often; lockstep steps right after
        # the message that completes a tick (Service.run calls on_idle then), and its looks
        # only time out waits (run.lockstep_timeout_s, holds), which 10 ms do not change.
        return LOCKSTEP_LOOK_S if self.schedule.lockstep else FREE_RUN_LOOK_S

    def setup(self) -> None:
        rp = self.run_params
        self.sim = Simulator(self.params, robot=self.extra_params.get("robot"))
        self.state = "idle"
        self.layout = None
        self.window_s = rp.window_s
        # Its away services are written on Zenoh's thread and by the loop, under self._lock.
        self.schedule = StepSchedule(self.params.tick_s, rp.realtime_factor, rp.rejoin_wait_s,
                                     rp.hold_for, rp.lockstep, rp.lockstep_timeout_s,
                                     rp.pipeline.goal_to_sim_ticks)
        self.end_reason = ""
        self.episodes = self.sim_seed = 0
        self.step_ms = 0.0
        self.step_ms_total = 0.0  # physics and rendering since the process started
        self.config_digest = ""
        self.resumed = False
        self.last_announcement: bytes | None = None
        self._declared.append(self.session.liveliness().declare_subscriber(
            keys.all_alive(self.bus.robot, self.bus.prefix), self._on_token))
        self.subscribe("nav/cmd_vel", CmdVel, self.on_cmd)
        self.subscribe("scheduler/goal", SchedulerGoal, self.on_goal)
        self.queryable("start", self.on_start)
        self.queryable("stop", self.on_stop)
        self.queryable("ground_truth", self.on_ground_truth)
        self.queryable("render", lambda req: self.sim.render_topdown_png())
        self.queryable("episode", self.on_episode, urgent=True)

    def teardown(self) -> None:
        self.sim.close()

    # ------------------------------------------------------------------ control
    def on_reset(self, request: dict) -> dict:
        from sim_bridge.layouts.cli import load_layout_arg

        req = episode_request(request, self.run_params, self.params.tick_s)
        goal_lag = self.episode_pipeline(request).goal_to_sim_ticks
        resume = resume_state(request.get("resume"))
        if req.layout_file:
            self.layout = load_layout_arg(path=req.layout_file)
        else:
            self.layout = load_layout_arg(family=req.family, seed=req.layout_seed)
        start_index = req.start_index if req.start_index >= 0 else req.seed % len(self.layout.start_poses)
        self.window_s = req.window_s
        if resume is None:
            self.sim.reset(self.layout, start_index=start_index, seed=req.seed)
        else:
            self.sim.resume(self.layout, start_index, req.seed, resume["tick"], resume["pose_xyyaw"],
                            resume["odom_xyyaw"], resume["collisions"])
        self.sim_seed = req.seed
        self.episodes += 1
        if not self.episode:
            self.episode = f"{self.layout.name}-{req.seed}-{self.episodes}"
        # A resumed tick waits for the decisions it had; the tick itself is one the robot did
        # not move in (on_start).
        self.schedule.reset(req.lockstep, req.timeout_s, goal_lag,
                            resume["goal_states"] if resume is not None else None,
                            resume["degraded_ticks"] if resume is not None else 0)
        self.end_reason = ""
        self.config_digest = (hashlib.sha256(json.dumps(request["config"], sort_keys=True).encode())
                              .hexdigest()[:16] if request.get("config") is not None else "")
        self.resumed = resume is not None
        if resume is not None:
            log.warning("resumed episode %s at tick %d", self.episode, self.sim.tick)
        self.state = "ready"
        info = {
            "episode": self.episode, "layout_name": self.layout.name, "family": self.layout.family,
            "layout_seed": req.layout_seed, "seed": req.seed, "start_index": start_index,
            "window_s": self.window_s, "tick_s": self.params.tick_s, "lockstep": req.lockstep,
            "bounds_m": list(self.layout.bounds_m()),
            "start_pose": list(map(float, self.layout.start_poses[start_index])),
        }
        self._announce("resumed" if resume is not None else "ready")
        if request.get("start"):
            self.on_start({})
        return info

    def on_start(self, request: dict) -> dict:
        if self.state not in ("ready", "running"):
            raise ValueError(f"cannot start in state {self.state!r}: reset an episode first")
        held = sorted(self.schedule.away)
        if self.state == "ready":
            self.state = "running"
            self.schedule.begin(time.monotonic(), self.sim.tick, self.resumed)
            self._publish(self.sim.frame, degraded=self.resumed)
        elif held:
            name = request.get("release")
            self._release([name] if isinstance(name, str) else held, "released")
        return {"state": self.state, "tick": self.sim.tick, "held": held}

    def on_episode(self, request: dict) -> bytes:
        if self.last_announcement is None:
            raise ValueError("no episode announced yet: reset one first")
        return self.last_announcement

    def _on_token(self, sample) -> None:
        # Zenoh's thread: records, under the lock; the loop acts (on_idle).
        try:
            name = keys.split(str(sample.key_expr))[2]
        except ValueError:
            return
        if self.state == "running" and str(sample.kind).endswith("DELETE"):
            with self._lock:
                self.schedule.token_gone(name, time.monotonic())

    def _release(self, names: list[str], why: str) -> None:
        now = time.monotonic()
        with self._lock:
            since = self.schedule.release(names, now)
        self._log_released(since.items(), why, now)

    def _log_released(self, since, why: str, now: float) -> None:
        for name, t in since:
            log.warning("hold for %s %s after %.1f s at tick %d", name, why, now - t, self.sim.tick)

    def on_stop(self, request: dict) -> dict:
        if self.state == "running":
            self._end("stopped")
        return {"state": self.state, "tick": self.sim.tick if self.layout else -1}

    def on_ground_truth(self, request: dict) -> bytes:
        return ground_truth_payload(self.episode, self.sim.ground_truth())

    def on_cmd(self, msg: CmdVel) -> None:
        if self.state != "running" or msg.header.episode != self.episode:
            self.schedule.stale_cmds += 1
            return
        self.schedule.command(msg.header.tick, msg.v_mps, msg.w_rps, self.sim.tick)

    def on_goal(self, msg: SchedulerGoal) -> None:
        if self.state == "running" and msg.header.episode == self.episode:
            self.schedule.goal(msg.header.tick, msg.state, self.sim.tick)

    # ------------------------------------------------------------------ stepping
    def on_idle(self, now: float) -> None:
        if self.state != "running":
            return
        with self._lock:
            act = self.schedule.next(now, self.sim.tick)
        self._log_released(act.given_up, f"given up (run.rejoin_wait_s {self.run_params.rejoin_wait_s:g} "
                                         "s): the episode goes on without", now)
        if act.action == "end":
            self._end(act.reason)
        elif act.action == "step":
            t0 = time.perf_counter()
            # The frame goes out while its image renders: the navigator's command, which the
            # next step waits on, needs the frame only (docs/architecture.md "Time, ticks and
            # determinism"); perception and mapping wait for the image that follows.
            frame = self.sim.step(act.v, act.w, camera_later=True)
            step_s = time.perf_counter() - t0
            self._publish(frame, act.degraded)
            if frame.camera_pending:
                t1 = time.perf_counter()
                camera = self.sim.finish_camera()
                step_s += time.perf_counter() - t1
                self.publish(*rgbd_message(frame.tick, frame.sim_time_s, camera, self.header))
            self.step_ms = step_s * 1e3  # physics, sensing and rendering, not the publishing
            self.step_ms_total += self.step_ms
            if frame.sim_time_s >= self.window_s - 1e-9:
                self._end("window")

    def _end(self, reason: str) -> None:
        self.state = "ended"
        self.end_reason = reason
        self._announce("ended")

    def _publish(self, f: Frame, degraded: bool) -> None:
        self.last_tick = f.tick
        for topic, msg in frame_messages(f, self.header, self.params.sensors.lidar, degraded):
            self.publish(topic, msg)
        self.schedule.published(time.monotonic(), self.state == "running")

    def _announce(self, state: str) -> None:
        lay = self.layout
        self.last_announcement = self.publish("sim/episode", SimEpisode(
            header=self.header(self.sim.tick, self.sim.tick * self.params.tick_s), state=state,
            layout_name=lay.name, family=lay.family, seed=int(self.sim_seed),
            start_index=int(self.sim.start_index), window_s=self.window_s,
            tick_s=self.params.tick_s, bounds_m=tuple(map(float, lay.bounds_m())),
            lockstep=self.schedule.lockstep, end_reason=self.end_reason))

    def status_extra(self) -> dict:
        s = self.schedule
        wall = time.monotonic() - s.run_wall_start if self.state in ("running", "ended") else 0.0
        sim_t = self.sim.tick * self.params.tick_s if self.layout else 0.0
        return {
            "state": self.state, "end_reason": self.end_reason,
            "tick": self.sim.tick if self.layout else -1, "sim_time_s": sim_t,
            "layout": self.layout.name if self.layout else None, "lockstep": s.lockstep,
            "config_digest": self.config_digest, "holds": s.holds, "held_for": sorted(s.away),
            "degraded_ticks": s.degraded_ticks, "stale_cmds": s.stale_cmds,
            "collisions": self.sim.frame.collisions if self.sim.frame else 0,
            "step_ms": round(self.step_ms, 3), "step_ms_total": round(self.step_ms_total, 1),
            "real_time_factor": round(sim_t / wall, 3) if wall > 0 else None,
            "tick_wall_ms": s.tick_wall_ms(),
        }


if __name__ == "__main__":
    raise SystemExit(main(SimBridgeService))
