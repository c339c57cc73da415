"""The scheduler service: map, anchors, pose and navigation status in; goals and frontiers out.

Joins ``map/occupancy``, ``anchors/state`` and ``sim/frame`` of tick k (and ``slam/pose`` of
tick k under ``run.pose_source`` slam: the robot's pose) with ``nav/status`` of tick k-1 (the
loop's feedback edge: the navigator answers tick k only after this service has),
runs the scheduling core and publishes ``scheduler/goal`` and ``scheduler/frontiers`` every tick.
Path costs follow the navigator's own costmap section, so C is priced as the planner drives.
"""

from __future__ import annotations

import logging
import math

import numpy as np

from services.navigator.costmap import CostmapParams
from services.scheduler.scheduling import Scheduler, SchedulerParams
from shared.grid import GridSpec
from shared.messages import (
    AnchorsState,
    MapOccupancy,
    NavStatus,
    SchedulerFrontiers,
    SchedulerGoal,
    SimFrame,
)
from shared.pose_source import pose_inputs, robot_pose
from shared.service import Service, main

log = logging.getLogger(__name__)


def _finite(x: float | None) -> float:
    """Terms absent from a decision are NaN in the core and 0 on the wire (state tells)."""
    return float(x) if x is not None and math.isfinite(x) else 0.0


class SchedulerService(Service):
    NAME = "scheduler"
    EXTRA_SECTIONS = ("navigator", "robot")
    params: SchedulerParams

    def setup(self) -> None:
        self.core = self._core()
        self.join(self._inputs(self.run_params.pipeline, self.pose_source), self.on_tick,
                  optional=("nav/status", "anchors/state"))

    @staticmethod
    def _inputs(pipeline, pose_source: str) -> dict[str, int]:
        """The map, the frame, the navigator's status of the tick before, which tick's anchors
        the decision of tick k uses (run.pipeline), and under ``run.pose_source`` slam the
        pose estimate of tick k."""
        return {"map/occupancy": 0, "sim/frame": 0, "nav/status": 1,
                "anchors/state": pipeline.anchors_to_scheduler_ticks, **pose_inputs(pose_source)}

    def _core(self) -> Scheduler:
        nav = self.extra_params.get("navigator")
        return Scheduler(self.params, nav.costmap if nav is not None else CostmapParams(),
                         self.extra_params.get("robot"),
                         nav.obstacle_memory_s if nav is not None else None)

    def on_reconfigure(self, changed: list[str]) -> None:
        self.core = self._core()  # another strategy or robot: a new core, as at start

    def on_reset(self, request: dict) -> dict:
        self.set_join_topics(self._inputs(self.episode_pipeline(request), self.pose_source))
        self.core.reset()
        reply = {"strategy": self.params.utility.strategy}
        if self.rejoin_tick is not None:
            reply["resumed_goal"] = self._resume(request.get("start_pose"))
        return reply

    def _resume(self, start_pose) -> int | None:
        """A restarted scheduler joining its episode keeps driving the goal it last issued,
        as the recorder holds it (``recorder/latest``): the navigator is on its way there, and
        a fresh choice would send it elsewhere. Returns that goal's id (None: none found)."""
        try:
            last = self.fetch_recorded("scheduler/goal", SchedulerGoal,
                                      self.run_params.rejoin_fetch_timeout_s)
            start = np.asarray(start_pose, dtype=np.float64)
            if start.shape != (3,) or not np.isfinite(start).all():
                raise ValueError(f"start_pose must be [x, y, yaw], got {start_pose!r}")
        except (ValueError, TypeError) as exc:
            log.warning("scheduler: rejoining without its last goal (%s)", exc)
            return None
        goal = last.goal_id if last.state == "goal" else -1
        self.core.resume(goal, last.point_xy, start)
        log.info("scheduler: rejoined, driving goal %d of tick %d", goal, last.header.tick)
        return goal

    def on_tick(self, tick: int, msgs: dict) -> None:
        occ: MapOccupancy = msgs["map/occupancy"]
        anchors: AnchorsState | None = msgs.get("anchors/state")
        frame: SimFrame = msgs["sim/frame"]
        nav: NavStatus | None = msgs.get("nav/status")
        spec = GridSpec.of(occ)
        rows = (np.zeros((0, 3)) if anchors is None else
                np.column_stack([np.asarray(anchors.p_xy).reshape(-1, 2), np.asarray(anchors.q)]))
        # Activity is the anchors' own flag (eq. 12): one threshold, anchors.active_q, for both.
        active = rows if anchors is None else rows[np.asarray(anchors.active, bool)]
        nav_status = None if nav is None else {"goal_id": nav.goal_id, "state": nav.state}
        d = self.core.tick(frame.header.sim_time_s, np.asarray(occ.grid), spec,
                           robot_pose(self.pose_source, msgs),
                           active, nav_status,
                           all_anchors=rows if self.params.utility.strategy == "rooms" else None)
        t = frame.header.sim_time_s
        goal_xy = d.goal_xy_m if d.goal_xy_m is not None else (0.0, 0.0)
        self.publish("scheduler/goal", SchedulerGoal(
            header=self.header(tick, t), state=d.state, goal_id=int(d.goal_id),
            point_xy=(float(goal_xy[0]), float(goal_xy[1])), frontier_id=int(d.frontier_id),
            info=_finite(d.info_m2), cost=_finite(d.cost_m), anchor=_finite(d.anchor),
            utility=_finite(d.utility), reference_utility=_finite(d.reference_utility),
            reason=f"{d.reason}|{d.choice}" if d.choice else d.reason, strategy=d.strategy))
        c = d.candidates()
        n = len(c["id"])

        def col(name: str) -> np.ndarray:
            return np.nan_to_num(np.asarray(c[name], np.float64), nan=0.0, posinf=0.0, neginf=0.0)

        self.publish("scheduler/frontiers", SchedulerFrontiers(
            header=self.header(tick, t), ids=np.asarray(c["id"], np.int64),
            centroids_xy=col("centroid_xy_m").reshape(n, 2), goals_xy=col("goal_xy_m").reshape(n, 2),
            size_m=col("size_m"), info=col("info_m2"), cost=col("cost_m"), anchor=col("anchor"),
            utility=col("utility")))

    def status_extra(self) -> dict:
        return self.core.status()


if __name__ == "__main__":
    raise SystemExit(main(SchedulerService))
