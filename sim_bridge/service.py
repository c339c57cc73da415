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
from collections import deque

import numpy as np

from shared import codec, keys
from shared.messages import CmdVel, SchedulerGoal, SimEpisode, SimFrame, SimRgbd
from shared.schema import MAX_TICK
from shared.service import Service, main
from sim_bridge.simulator import Frame, SimParams, Simulator

log = logging.getLogger(__name__)

TICK_WALL_KEPT = 20_000  # tick periods summarised in status (33 min at 10 Hz); older ones drop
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
        return LOCKSTEP_LOOK_S if self.lockstep else FREE_RUN_LOOK_S

    def setup(self) -> None:
        self.sim = Simulator(self.params, robot=self.extra_params.get("robot"))
        self.state = "idle"
        self.layout = None
        self.lockstep = self.run_params.lockstep
        self.timeout_s = self.run_params.lockstep_timeout_s
        self.window_s = self.run_params.window_s
        self.cmd: CmdVel | None = None
        self.latest_cmd: CmdVel | None = None
        self.goal_state: str | None = None  # free-run: the scheduler's latest decision state
        # Lockstep: the scheduler's decision states by tick; stepping past tick k takes that of
        # tick k - goal_lag (run.pipeline.goal_to_sim_ticks), which may come before the sim is
        # at tick k.
        self.goal_states: dict[int, str] = {}
        self.goal_lag = self.run_params.pipeline.goal_to_sim_ticks
        # Wall time between successive frames of the episode, the last TICK_WALL_KEPT of them:
        # status summarises them on every query, on Zenoh's thread.
        self.tick_wall_s: deque[float] = deque(maxlen=TICK_WALL_KEPT)
        self.end_reason = ""
        self.degraded_ticks = 0
        self.stale_cmds = 0
        self.episodes = 0
        self.sim_seed = 0
        self.published_wall = 0.0
        self.step_ms = 0.0
        self.step_ms_total = 0.0  # physics and rendering since the process started
        self.run_wall_start = 0.0
        self.config_digest = ""
        # Services whose token went away mid-episode, and since when: written on Zenoh's
        # thread and by the loop's releases, both under self._lock.
        self.away: dict[str, float] = {}
        self.holds = 0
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

        rp = self.run_params
        family = request.get("family", rp.family)
        layout_seed = _integer(request, "layout_seed", rp.layout_seed)
        seed = _integer(request, "seed", rp.seed)
        layout_file = request.get("layout_file", rp.layout_file)
        if layout_file and layout_file != rp.layout_file:  # named by the query: in the stack's folder
            if not isinstance(layout_file, str):
                raise ValueError(f"layout_file must be a path string, got {type(layout_file).__name__}")
            layout_file = str(rp.confine(layout_file, "layout_file"))
        start_index = _integer(request, "start_index", rp.start_index)
        # Checked before the scene changes: a refused reset leaves the last episode as it was.
        window_s = _positive(request, "window_s", rp.window_s, most=MAX_TICK * self.params.tick_s)
        timeout_s = _positive(request, "lockstep_timeout_s", rp.lockstep_timeout_s, most=3600.0)
        goal_lag = self.episode_pipeline(request).goal_to_sim_ticks
        resume = _resume_state(request.get("resume"))
        if layout_file:
            self.layout = load_layout_arg(path=layout_file)
        else:
            self.layout = load_layout_arg(family=family, seed=layout_seed)
        if start_index < 0:
            start_index = seed % len(self.layout.start_poses)
        self.window_s = window_s
        self.lockstep = bool(request.get("lockstep", rp.lockstep))
        self.timeout_s = timeout_s
        if resume is None:
            self.sim.reset(self.layout, start_index=start_index, seed=seed)
        else:
            self.sim.resume(self.layout, start_index, seed, resume["tick"], resume["pose_xyyaw"],
                            resume["odom_xyyaw"], resume["collisions"])
        self.sim_seed = seed
        self.episodes += 1
        if not self.episode:
            self.episode = f"{self.layout.name}-{seed}-{self.episodes}"
        self.cmd = self.latest_cmd = None
        self.goal_state = None
        self.goal_states = dict(resume["goal_states"]) if resume is not None else {}
        self.tick_wall_s.clear()
        self.goal_lag = goal_lag
        self.end_reason = ""
        self.degraded_ticks = self.stale_cmds = 0
        self.away = {}
        self.config_digest = (hashlib.sha256(json.dumps(request["config"], sort_keys=True).encode())
                              .hexdigest()[:16] if request.get("config") is not None else "")
        self.resumed = resume is not None
        if resume is not None:  # the resumed tick itself is one the robot did not move in
            self.degraded_ticks = resume["degraded_ticks"]
            log.warning("resumed episode %s at tick %d", self.episode, self.sim.tick)
        self.state = "ready"
        info = {
            "episode": self.episode, "layout_name": self.layout.name, "family": self.layout.family,
            "layout_seed": layout_seed, "seed": seed, "start_index": start_index,
            "window_s": self.window_s, "tick_s": self.params.tick_s, "lockstep": self.lockstep,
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
        held = sorted(self.away)
        if self.state == "ready":
            self.state = "running"
            self.run_wall_start = time.monotonic() - self.sim.tick * self.params.tick_s / max(
                self.run_params.realtime_factor, 1e-9)
            if self.resumed:
                self.degraded_ticks += 1
            self.published_wall = 0.0  # the first frame starts the tick clock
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
        if (self.state == "running" and self.lockstep and name in self.run_params.hold_for
                and str(sample.kind).endswith("DELETE")):
            with self._lock:
                self.away = {**self.away, name: time.monotonic()}
                self.holds += 1

    def _release(self, names: list[str], why: str) -> None:
        now = time.monotonic()
        with self._lock:
            away = dict(self.away)
            since = {name: away.pop(name) for name in names if name in away}
            self.away = away
        for name, t in since.items():
            log.warning("hold for %s %s after %.1f s at tick %d", name, why, now - t, self.sim.tick)
        self.published_wall = now

    def on_stop(self, request: dict) -> dict:
        if self.state == "running":
            self._end("stopped")
        return {"state": self.state, "tick": self.sim.tick if self.layout else -1}

    def on_ground_truth(self, request: dict) -> bytes:
        gt = self.sim.ground_truth()
        return codec.pack({
            "episode": self.episode, "spec": gt.spec.to_dict(),
            "reachable": gt.reachable.astype(np.uint8), "occupied": gt.occupied.astype(np.uint8),
            "doorway_centres_xy": gt.doorway_centres_xy, "doorway_widths_m": gt.doorway_widths_m,
            "doorway_directions_rad": gt.doorway_directions_rad, "doorway_styles": list(gt.doorway_styles),
        })

    def on_cmd(self, msg: CmdVel) -> None:
        if self.state != "running" or msg.header.episode != self.episode:
            self.stale_cmds += 1
            return
        self.latest_cmd = msg
        if msg.header.tick == self.sim.tick:
            self.cmd = msg
        elif self.lockstep:
            self.stale_cmds += 1

    def on_goal(self, msg: SchedulerGoal) -> None:
        if self.state != "running" or msg.header.episode != self.episode:
            return
        if not self.lockstep:
            self.goal_state = msg.state
        elif self.sim.tick - self.goal_lag <= msg.header.tick <= self.sim.tick:
            self.goal_states[msg.header.tick] = msg.state

    # ------------------------------------------------------------------ stepping
    def on_idle(self, now: float) -> None:
        if self.state != "running":
            return
        away = self.away
        if away:
            if now - min(away.values()) <= self.run_params.rejoin_wait_s:
                return  # nothing steps that an absent stage would miss
            self._release(list(away), f"given up (run.rejoin_wait_s "
                                      f"{self.run_params.rejoin_wait_s:g} s): the episode goes on without")
        if self.lockstep:
            decided = self.sim.tick - self.goal_lag  # the scheduler's tick this step waits for
            decision = self.goal_states.get(decided, "" if decided < 0 else None)
            if self.cmd is not None and decision is not None:
                if decision == "done":
                    self._end("done")
                else:
                    self._step(self.cmd.v_mps, self.cmd.w_rps, degraded=False)
            elif now - self.published_wall > self.timeout_s:
                cmd = self.cmd
                self._step(cmd.v_mps if cmd else 0.0, cmd.w_rps if cmd else 0.0, degraded=True)
            return
        due = self.run_wall_start + self.sim.tick * self.params.tick_s / self.run_params.realtime_factor
        if now >= due:
            if self.goal_state == "done":
                self._end("done")
                return
            c = self.latest_cmd
            self._step(c.v_mps if c else 0.0, c.w_rps if c else 0.0, degraded=c is None)

    def _step(self, v: float, w: float, degraded: bool) -> None:
        self.cmd = None
        if self.lockstep:  # what the next step waits for is of a later tick
            oldest = self.sim.tick + 1 - self.goal_lag
            self.goal_states = {t: g for t, g in self.goal_states.items() if t >= oldest}
        if degraded:
            self.degraded_ticks += 1
        t0 = time.perf_counter()
        frame = self.sim.step(v, w)
        self.step_ms = (time.perf_counter() - t0) * 1e3
        self.step_ms_total += self.step_ms
        self._publish(frame, degraded)
        if frame.sim_time_s >= self.window_s - 1e-9:
            self._end("window")

    def _end(self, reason: str) -> None:
        self.state = "ended"
        self.end_reason = reason
        self._announce("ended")

    def _publish(self, f: Frame, degraded: bool) -> None:
        self.last_tick = f.tick
        lidar = self.params.sensors.lidar
        hdr = self.header(f.tick, f.sim_time_s)
        if f.camera is not None:
            c = f.camera
            self.publish("sim/rgbd", SimRgbd(header=self.header(f.tick, f.sim_time_s, "camera"),
                                              rgb=c.rgb, depth_m=c.depth_m, K=c.K, T_world_cam=c.T_world_cam))
        self.publish("sim/frame", SimFrame(
            header=hdr, pose_xyyaw=f.pose_xyyaw, odom_xyyaw=f.odom_xyyaw, velocity_vw=f.velocity,
            scan_m=f.scan, scan_angle_min_rad=lidar.angle_min_rad,
            scan_angle_increment_rad=lidar.angle_increment_rad, scan_range_min_m=lidar.range_min_m,
            scan_range_max_m=lidar.range_max_m, collided=f.collided, collisions=f.collisions,
            degraded=degraded, camera_tick=f.camera is not None))
        now = time.monotonic()
        if self.state == "running" and self.published_wall > 0:
            self.tick_wall_s.append(now - self.published_wall)  # the loop's period, tick by tick
        self.published_wall = now

    def _announce(self, state: str) -> None:
        lay = self.layout
        self.last_announcement = self.publish("sim/episode", SimEpisode(
            header=self.header(self.sim.tick, self.sim.tick * self.params.tick_s), state=state,
            layout_name=lay.name, family=lay.family, seed=int(self.sim_seed),
            start_index=int(self.sim.start_index), window_s=self.window_s,
            tick_s=self.params.tick_s, bounds_m=tuple(map(float, lay.bounds_m())),
            lockstep=self.lockstep, end_reason=self.end_reason))

    def status_extra(self) -> dict:
        wall = time.monotonic() - self.run_wall_start if self.state in ("running", "ended") else 0.0
        sim_t = self.sim.tick * self.params.tick_s if self.layout else 0.0
        return {
            "state": self.state, "end_reason": self.end_reason,
            "tick": self.sim.tick if self.layout else -1, "sim_time_s": sim_t,
            "layout": self.layout.name if self.layout else None, "lockstep": self.lockstep,
            "config_digest": self.config_digest, "holds": self.holds,
            "held_for": sorted(self.away),
            "degraded_ticks": self.degraded_ticks, "stale_cmds": self.stale_cmds,
            "collisions": self.sim.frame.collisions if self.sim.frame else 0,
            "step_ms": round(self.step_ms, 3), "step_ms_total": round(self.step_ms_total, 1),
            "real_time_factor": round(sim_t / wall, 3) if wall > 0 else None,
            "tick_wall_ms": _percentiles_ms(self.tick_wall_s),
        }



def _percentiles_ms(seconds) -> dict | None:
    """Mean, median and 95th percentile of wall durations, in ms; None for none."""
    if not seconds:
        return None
    a = np.asarray(seconds) * 1e3
    return {"count": int(a.size), "mean": round(float(a.mean()), 3),
            "p50": round(float(np.percentile(a, 50)), 3), "p95": round(float(np.percentile(a, 95)), 3)}


def _resume_state(value) -> dict | None:
    """The ``resume`` field of a reset, checked: None for a plain reset."""
    if value is None:
        return None
    if not isinstance(value, dict):
        raise ValueError("reset: resume must be an object {tick, pose_xyyaw, odom_xyyaw, "
                         "collisions, degraded_ticks}")
    out = {k: _integer(value, k, -1) for k in ("tick", "collisions", "degraded_ticks")}
    if not 0 < out["tick"] <= MAX_TICK or out["collisions"] < 0 or out["degraded_ticks"] < 0:
        raise ValueError(f"reset: resume tick must be in 1..{MAX_TICK} and counts >= 0, got "
                         f"{str(out)[:80]}")
    for k in ("pose_xyyaw", "odom_xyyaw"):
        v = value.get(k)
        if (not isinstance(v, list) or len(v) != 3
                or not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v)
                or not np.isfinite(v).all()):
            raise ValueError(f"reset: resume {k} must be 3 finite numbers, got {str(v)[:60]!r}")
        out[k] = np.array(v, dtype=np.float64)
    goals = value.get("goal_states", {})  # the scheduler's decisions the resumed tick waits for
    if (not isinstance(goals, dict) or len(goals) > 8
            or not all(isinstance(k, str) and k.isdigit() and isinstance(g, str) and len(g) <= 16
                       for k, g in goals.items())):
        raise ValueError(f"reset: resume goal_states must map at most 8 ticks to states, got "
                         f"{str(goals)[:60]!r}")
    out["goal_states"] = {int(k): g for k, g in goals.items()}
    return out


def _integer(request: dict, key: str, default: int) -> int:
    value = request.get(key, default)
    if isinstance(value, bool) or not isinstance(value, int):
        raise ValueError(f"reset: {key} must be an integer, got {str(value)[:40]!r}")
    return value


def _positive(request: dict, key: str, default: float, most: float) -> float:
    """A finite number in (0, most] from ``request`` (seconds, in the sim's reset)."""
    value = request.get(key, default)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0 < value <= most:
        raise ValueError(f"reset: {key} must be a number in (0, {most:g}] s, got {str(value)[:40]!r}")
    return float(value)


if __name__ == "__main__":
    raise SystemExit(main(SimBridgeService))
