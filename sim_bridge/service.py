"""The sim bridge service: the SAPIEN simulator on the bus.

Publishes ``sim/frame`` every tick and ``sim/rgbd`` on camera ticks; steps on ``nav/cmd_vel``
and ``scheduler/goal``, and holds while a service of ``run.hold_for`` is away (its liveliness
token gone), as :mod:`sim_bridge.stepping` decides; runs the episode a reset prepares as
:mod:`sim_bridge.episode_run` does. Queryables besides the common ones: ``start`` (begin
ticking the episode ``reset`` prepared; in a running episode, release the hold for
``{"release": name}``, once the runner has reset that service into the episode, or every
hold), ``stop``, ``ground_truth`` (msgpack, for the recorder), ``render`` (PNG), ``episode``
(the last ``sim/episode`` announcement, msgpack: the latched episode for a process that starts
late).
"""

from __future__ import annotations

import logging
import time

from shared import keys
from shared.messages import CmdVel, SchedulerGoal
from shared.service import Service, main
from sim_bridge.episode_run import EpisodeRun
from sim_bridge.reset_request import episode_request, load_layout, resume_state
from sim_bridge.simulator import Frame, SimParams, Simulator
from sim_bridge.stepping import StepSchedule, gone_service
from sim_bridge.wire import frame_messages, ground_truth_payload, rgbd_message

log = logging.getLogger(__name__)


class SimBridgeService(Service):
    NAME = "sim"
    SECTION = "sim"
    EXTRA_SECTIONS = ("robot",)
    HORIZON_FROM_FRAMES = False  # its horizon is the frames it publishes (Service.publish)
    params: SimParams

    @property
    def idle_period_s(self) -> float:  # type: ignore[override]
        return self.schedule.look_s

    def setup(self) -> None:
        self.sim = Simulator(self.params, robot=self.extra_params.get("robot"))
        # Its away services are written on Zenoh's thread and by the loop, under self._lock.
        self.schedule = StepSchedule.for_run(self.run_params, self.params.tick_s)
        self.ep = EpisodeRun(self.sim, self.schedule, self.run_params.window_s)  # self.episode: its id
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

    def on_reset(self, request: dict) -> dict:
        req = episode_request(request, self.run_params, self.params.tick_s)
        goal_lag = self.episode_pipeline(request).goal_to_sim_ticks
        resume = resume_state(request.get("resume"))
        info = self.ep.reset(req, load_layout(req), resume, goal_lag, request.get("config"))
        self.episode = self.episode or self.ep.name
        if self.ep.resumed:
            log.warning("resumed episode %s at tick %d", self.episode, self.sim.tick)
        self._announce("resumed" if self.ep.resumed else "ready")
        if request.get("start"):
            self.on_start({})
        return {"episode": self.episode, **info}

    def on_start(self, request: dict) -> dict:
        held = sorted(self.schedule.away)
        if self.ep.start(time.monotonic()):
            self._publish(self.sim.frame, degraded=self.ep.resumed)
        elif held:
            name, now = request.get("release"), time.monotonic()
            with self._lock:
                since = self.schedule.release([name] if isinstance(name, str) else held, now)
            self._log_released(since.items(), "released", now)
        return {"state": self.ep.state, "tick": self.sim.tick, "held": held}

    def on_episode(self, request: dict) -> bytes:
        if self.last_announcement is None:
            raise ValueError("no episode announced yet: reset one first")
        return self.last_announcement

    def _on_token(self, sample) -> None:
        # Zenoh's thread: records, under the lock; the loop acts (on_idle).
        name = gone_service(str(sample.key_expr), str(sample.kind))
        if name is not None and self.ep.state == "running":
            with self._lock:
                self.schedule.token_gone(name, time.monotonic())

    def _log_released(self, since, why: str, now: float) -> None:
        for name, t in since:
            log.warning("hold for %s %s after %.1f s at tick %d", name, why, now - t, self.sim.tick)

    def on_stop(self, request: dict) -> dict:
        if self.ep.state == "running":
            self._end("stopped")
        return {"state": self.ep.state, "tick": self.sim.tick if self.ep.layout else -1}

    def on_ground_truth(self, request: dict) -> bytes:
        return ground_truth_payload(self.episode, self.sim.ground_truth())

    def on_cmd(self, msg: CmdVel) -> None:
        self.ep.command(msg.header.episode == self.episode, msg.header.tick, msg.v_mps, msg.w_rps)

    def on_goal(self, msg: SchedulerGoal) -> None:
        self.ep.goal(msg.header.episode == self.episode, msg.header.tick, msg.state)

    def on_idle(self, now: float) -> None:
        if self.ep.state != "running":
            return
        with self._lock:
            act = self.schedule.next(now, self.sim.tick)
        self._log_released(act.given_up, f"given up (run.rejoin_wait_s {self.run_params.rejoin_wait_s:g} "
                                         "s): the episode goes on without", now)
        if act.action == "end":
            self._end(act.reason)
        elif act.action == "step":
            frame, camera = self.ep.step(act.v, act.w, lambda f: self._publish(f, act.degraded))
            if camera is not None:
                self.publish(*rgbd_message(frame.tick, frame.sim_time_s, camera, self.header))
            if self.ep.window_over(frame):
                self._end("window")

    def _end(self, reason: str) -> None:
        self.ep.end(reason)
        self._announce("ended")

    def _publish(self, f: Frame, degraded: bool) -> None:
        self.last_tick = f.tick
        for topic, msg in frame_messages(f, self.header, self.params.sensors.lidar, degraded):
            self.publish(topic, msg)
        self.schedule.published(time.monotonic(), self.ep.state == "running")

    def _announce(self, state: str) -> None:
        self.last_announcement = self.publish("sim/episode", self.ep.announcement(self.header, state))

    def status_extra(self) -> dict:
        return self.ep.status(time.monotonic())


if __name__ == "__main__":
    raise SystemExit(main(SimBridgeService))
