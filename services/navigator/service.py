"""The navigator service: scheduler/goal + map/occupancy + sim/frame in, nav/cmd_vel + nav/status out.

Once per tick, joined by tick, so that in lockstep the sim's wait for ``nav/cmd_vel`` of tick k
ends exactly when this service has seen tick k's goal, map and pose (``run.pose_source``: the
frame's odometry, or the SLAM estimate of tick k, then joined). A new goal id preempts
the current goal (canceled, as Nav2's NavigateToPose); a ``done`` or ``idle`` decision cancels.

Pipelined (``run.pipeline.map_to_navigator_ticks`` d >= 1), the map tick k uses is of tick
k - d and usually comes before tick k's frame, which the sim publishes only after stepping:
its costmap is built when it comes, so that the frame, which the sim waits on, finds only
the control left to do. The obstacle memory reads each map at the map's own time, as the
scheduler's does, so the two remember the same obstacles whatever the lag.
"""

from __future__ import annotations

import logging

import numpy as np

from services.navigator.goal_outcomes import GoalOutcomes
from services.navigator.navigator import Navigator, NavigatorParams
from shared.grid import GridSpec
from shared.messages import CmdVel, MapOccupancy, NavStatus, SchedulerGoal, SimFrame
from shared.pose_source import pose_inputs, robot_pose
from shared.service import Service, main

log = logging.getLogger(__name__)


def _finite_or(x, default: float) -> float:
    """A finite float, or ``default`` (no path, so no distance to go)."""
    return float(x) if x is not None and np.isfinite(x) else default


class NavigatorService(Service):
    NAME = "navigator"
    EXTRA_SECTIONS = ("robot",)
    params: NavigatorParams

    def setup(self) -> None:
        self.nav = Navigator(self.params, self.extra_params.get("robot"))
        self.goals = GoalOutcomes()
        self._prepared: MapOccupancy | None = None  # the map whose costmap is built already
        self.maps_on_arrival = self.maps_on_tick = 0  # where ticks' maps had their costmaps built
        self.join(self._inputs(self.run_params.pipeline, self.pose_source), self.on_tick,
                  optional=("scheduler/goal",))

    @staticmethod
    def _inputs(pipeline, pose_source: str) -> dict[str, int]:
        """The frame, and which tick's goal and map the command of tick k uses (run.pipeline);
        under ``run.pose_source`` slam, the pose estimate of tick k."""
        return {"sim/frame": 0, "scheduler/goal": pipeline.goal_to_navigator_ticks,
                "map/occupancy": pipeline.map_to_navigator_ticks, **pose_inputs(pose_source)}

    def on_reconfigure(self, changed: list[str]) -> None:
        self.nav = Navigator(self.params, self.extra_params.get("robot"))
        self._prepared = None  # built on the navigator it replaces

    def on_reset(self, request: dict) -> dict:
        self.set_join_topics(self._inputs(self.episode_pipeline(request), self.pose_source))
        self.nav.reset()
        self._prepared = None
        self.maps_on_arrival = self.maps_on_tick = 0
        self.goals.reset()
        if self.rejoin_tick is not None:
            return {"resumed": self._resume_from_recorder()}
        return {}

    def _resume_from_recorder(self) -> dict | None:
        """A restarted navigator rejoining its episode goes on from its last ``nav/status`` as
        the recorder holds it: the goal outcome totals (they are cumulative in nav/status and
        the episode's goal metrics) and, when a goal was under way and the scheduler's last
        decision is that goal, the path it was following. None when the recorder has none."""
        timeout = self.run_params.rejoin_fetch_timeout_s
        try:
            st = self.fetch_recorded("nav/status", NavStatus, timeout)
        except ValueError as exc:
            log.warning("navigator: rejoining without its last status (%s)", exc)
            return None
        gid = str(st.goal_id) if st.goal_id >= 0 else ""
        self.goals.resume(st.succeeded_total, st.aborted_total, st.canceled_total, gid, st.state)
        resumed = False
        if st.state in ("accepted", "active") and gid:
            try:
                goal = self.fetch_recorded("scheduler/goal", SchedulerGoal, timeout)
            except ValueError:
                goal = None
            if goal is not None and goal.state == "goal" and goal.goal_id == st.goal_id:
                try:
                    cmd = self.fetch_recorded("nav/cmd_vel", CmdVel, timeout)
                    last = (cmd.v_mps, cmd.w_rps)
                except ValueError:
                    last = (0.0, 0.0)
                self.nav.resume(gid, goal.point_xy, np.asarray(st.path_xy), last)
                resumed = True
        log.info("navigator: rejoined at nav/status of tick %d, goal %s %s%s, totals %s",
                 st.header.tick, gid or "-", st.state, " (following its path)" if resumed else "",
                 dict(self.goals.counts))
        return {"from_tick": st.header.tick, "goal_id": gid, "following_path": resumed,
                "outcomes": dict(self.goals.counts)}

    def _on_joined_input(self, topic: str, msg) -> None:
        super()._on_joined_input(topic, msg)
        if (topic == "map/occupancy" and msg.header.episode == self.episode and self._sync is not None
                and msg.header.tick == self.last_tick + 1 - self._sync.topics[topic]):
            # The map the next tick takes (not one a later tick will): its costmap now.
            try:
                self.nav.set_map(np.asarray(msg.grid), GridSpec.of(msg), msg.header.sim_time_s)
            except ValueError:
                return  # on_tick meets it again and says why
            self._prepared = msg

    def on_tick(self, tick: int, msgs: dict) -> None:
        goal: SchedulerGoal | None = msgs.get("scheduler/goal")  # absent: keep the current goal
        occ: MapOccupancy | None = msgs.get("map/occupancy")  # absent: a tick below its lag
        frame: SimFrame = msgs["sim/frame"]
        if occ is None:  # nothing mapped yet to plan on: stand still
            self._publish(tick, frame, 0.0, 0.0, {"state": "idle", "goal_id": "", "reason": "no map yet"})
            return
        if goal is not None and goal.state == "goal":
            self.nav.set_goal(goal.goal_id, goal.point_xy)
        elif goal is not None:
            self.nav.cancel()
        pose = robot_pose(self.pose_source, msgs)
        if occ is self._prepared:
            out = self.nav.tick(frame.header.sim_time_s, pose)
            self.maps_on_arrival += 1
        else:
            out = self.nav.tick(frame.header.sim_time_s, pose, np.asarray(occ.grid),
                                GridSpec.of(occ), map_t_s=occ.header.sim_time_s)
            self.maps_on_tick += 1
        self._prepared = None
        self.goals.take(out.finished, out.status)
        self._publish(tick, frame, float(out.cmd_v), float(out.cmd_w), out.status)

    def _publish(self, tick: int, frame: SimFrame, v_mps: float, w_rps: float, st: dict) -> None:
        """Tick ``tick``'s command and ``nav/status`` (``st``: the core's status dict)."""
        hdr = self.header(tick, frame.header.sim_time_s)
        gid = int(st["goal_id"]) if st.get("goal_id") not in (None, "") else -1
        self.publish("nav/cmd_vel", CmdVel(header=hdr, v_mps=v_mps, w_rps=w_rps, goal_id=gid))
        path = np.asarray(st.get("path_xy", np.zeros((0, 2))), np.float64).reshape(-1, 2)
        self.publish("nav/status", NavStatus(
            header=hdr, goal_id=gid, state=st["state"], reason=str(st.get("reason") or ""),
            path_xy=path, distance_remaining_m=_finite_or(st.get("distance_remaining_m"), -1.0),
            recoveries=int(st.get("recoveries") or 0), **self.goals.totals()))

    def status_extra(self) -> dict:
        st = {k: v for k, v in self.goals.last_status.items() if k != "path_xy"}
        d = self.nav.distances
        return {"goal": st, "outcomes": dict(self.goals.counts),
                "maps_taken": {"on_arrival": self.maps_on_arrival, "on_tick": self.maps_on_tick},
                "distance_transform": {"whole_grid": d.misses, "windows": d.windows, "reused": d.hits}}


if __name__ == "__main__":
    raise SystemExit(main(NavigatorService))
