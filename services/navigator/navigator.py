"""NavigateToPose core: goal lifecycle, replanning, control, progress checking and recoveries.

Driven entirely by the sim time passed to :meth:`Navigator.tick`; it never reads a clock.
Behaviour follows Nav2's default ``navigate_w_replanning_and_recovery`` tree:

* a goal is ``accepted`` when set and ``active`` from its first tick; a new goal preempts the
  current one, which ends ``canceled`` (not ``aborted``); :meth:`Navigator.cancel` likewise;
* the global path is replanned every ``replan_period_s`` and at once when it becomes blocked;
* the controller is Regulated Pure Pursuit; the goal is reached within ``goal_tolerance_m`` of
  the planned path's end (the goal itself, or the reachable cell the planner moved it to);
* a plan that finds no path at the clearance is tried again on the squeezed costmap
  (:func:`~services.navigator.costmap.squeeze_cost`: the footprint alone within the robot's
  ``squeeze_radius_m``), the way out of a pocket whose mapped exit narrowed; a squeezed path
  is checked for blockage on the squeezed costmap it was planned on;
* failures, each answered by the next recovery in turn (spin, wait, back up; run as commands
  over ticks until their angle, time or distance is done): no progress (less than
  ``progress_required_movement_m`` in ``progress_time_allowance_s``), a blocked path that cannot be
  replanned, or the controller seeing a collision ahead for longer than
  ``controller_failure_tolerance_s``; after each recovery the path is replanned;
* ``aborted`` with a reason code: ``unreachable`` / ``start_blocked`` / ``goal_outside_map`` /
  ``start_outside_map`` when the first plan for a goal fails, ``recoveries_exhausted`` on a
  failure after ``max_recoveries`` recoveries (``last_failure`` says which), ``timeout`` after
  ``goal_timeout_s``.
"""

from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass, field

import numpy as np

from shared.grid import GridSpec
from shared.params import Params, param
from shared.pose import wrap_angle
from shared.robot import RobotParams

from .costmap import (
    CostmapLayers,
    CostmapParams,
    DistanceCache,
    ObstacleMemory,
    build_layers,
    obstacle_distance_at,
    squeeze_cost,
)
from .planner import PlannerParams, PlanResult, path_blocked, plan
from .pure_pursuit import RegulatedPurePursuit, RppParams

log = logging.getLogger(__name__)

DISTANCE_CAP_MARGIN_M = 0.5  # beyond the cell or two the distance checks add, at any resolution up to 0.25 m

NAV_STATES = ("idle", "accepted", "active", "succeeded", "aborted", "canceled")
TERMINAL_STATES = ("succeeded", "aborted", "canceled")
RECOVERY_KINDS = ("spin", "wait", "backup")


@dataclass(frozen=True)
class RecoveryParams(Params):
    """Recovery behaviours (Nav2 default behaviour tree and behavior_server)."""

    sequence: tuple[str, ...] = param(
        ("spin", "wait", "backup"), "recoveries tried in turn (round robin)", source="Nav2 BT",
        nonempty=True, choices=RECOVERY_KINDS
    )
    spin_dist_rad: float = param(1.57, "angle turned by a spin recovery", source="Nav2 BT")
    spin_max_vel_rad_s: float = param(1.0, "fastest spin", source="Nav2 behavior_server")
    spin_min_vel_rad_s: float = param(0.4, "slowest spin", source="Nav2 behavior_server")
    spin_accel_rad_s2: float = param(
        3.2, "spin deceleration toward the target angle", source="Nav2 behavior_server"
    )
    wait_duration_s: float = param(5.0, "duration of a wait recovery", source="Nav2 BT")
    backup_dist_m: float = param(0.30, "distance driven backwards by a backup", source="Nav2 BT")
    backup_speed_m_s: float = param(0.05, "speed of a backup", source="Nav2 BT")
    backup_check_ahead_s: float = param(
        2.0,
        "how far ahead in time a backup checks for collisions",
        source="Nav2 behavior_server simulate_ahead_time",
    )
    time_allowance_s: float = param(
        10.0, "longest a spin or backup may run", source="Nav2 behavior_server"
    )


@dataclass(frozen=True)
class NavigatorParams(Params):
    """Everything the navigator needs, composed of its stages' parameters."""

    costmap: CostmapParams = param(CostmapParams(), "costmap inflation and traversal costs")
    planner: PlannerParams = param(PlannerParams(), "global planner")
    rpp: RppParams = param(RppParams(), "Regulated Pure Pursuit controller")
    recovery: RecoveryParams = param(RecoveryParams(), "recovery behaviours")
    replan_period_s: float = param(1.0, "global replanning period", source="Nav2 BT (1 Hz)", gt=0)
    goal_tolerance_m: float = param(
        0.25,
        "distance to the path end at which the goal is reached",
        source="Nav2 xy_goal_tolerance", gt=0,
    )
    progress_required_movement_m: float = param(
        0.5,
        "movement needed within the time allowance to count as progress",
        source="Nav2 SimpleProgressChecker",
    )
    progress_time_allowance_s: float = param(
        10.0, "time allowed for the required movement", source="Nav2 SimpleProgressChecker", gt=0
    )
    max_recoveries: int = param(
        6,
        "recoveries tried before a further failure aborts the goal",
        source="Nav2 BT number_of_retries", ge=0,
    )
    controller_failure_tolerance_s: float = param(
        0.3,
        "how long the controller may report a collision ahead before it counts as failed",
        source="Nav2 controller_server failure_tolerance",
    )
    goal_timeout_s: float = param(
        300.0,
        "a goal still unfinished after this much sim time is aborted (timeout)",
        source="doorway-explorer", gt=0,
    )
    default_dt_s: float = param(
        0.1, "control period assumed on the first tick of a goal",
        source="docs/architecture.md Time, ticks and determinism"
    )
    obstacle_memory_s: float = param(
        5.0,
        "a cell that read occupied stays an obstacle for the costmap (and the scheduler's path "
        "costs) this long (sim time) after its last occupied reading: a wall face on a cell "
        "boundary flickers across the "
        "threshold from scan to scan, and a narrow gap beside it opened and shut, so the robot "
        "turned back and forth between two routes for minutes; 0: the map as it is",
        source="doorway-explorer", ge=0,
    )


@dataclass(frozen=True)
class NavOutput:
    """One tick's output: the velocity command (m/s, rad/s), the current goal's status dict
    (goal_id, state, reason, last_failure, goal_xy, path_xy ``(K, 2)`` float64,
    distance_remaining_m, recoveries, recovery, replans, plan_status, t_s), and ``finished``:
    final status dicts of other goals that ended since the last tick (a preempted goal)."""

    cmd_v: float
    cmd_w: float
    status: dict
    finished: list[dict] = field(default_factory=list)


class _Recovery:
    """One recovery behaviour executed as commands over ticks."""

    def __init__(self, kind: str, t_s: float, pose: np.ndarray) -> None:
        self.kind, self.t0, self.pose0 = kind, t_s, pose.copy()
        self.prev_yaw, self.turned = float(pose[2]), 0.0

    def step(
        self,
        t_s: float,
        pose: np.ndarray,
        p: RecoveryParams,
        layers: CostmapLayers,
        spec: GridSpec,
        radius_m: float,
    ) -> tuple[float, float, bool]:
        """(v, w, done) for this tick."""
        elapsed = t_s - self.t0
        if self.kind == "wait":
            return 0.0, 0.0, elapsed >= p.wait_duration_s
        if elapsed >= p.time_allowance_s:
            log.info("%s recovery ran out of time after %.1f s", self.kind, elapsed)
            return 0.0, 0.0, True
        if self.kind == "spin":
            self.turned += abs(float(wrap_angle(pose[2] - self.prev_yaw)))
            self.prev_yaw = float(pose[2])
            left = p.spin_dist_rad - self.turned
            if left <= 0.0:
                return 0.0, 0.0, True
            w = float(
                np.clip(
                    np.sqrt(2.0 * p.spin_accel_rad_s2 * left),
                    p.spin_min_vel_rad_s,
                    p.spin_max_vel_rad_s,
                )
            )
            return 0.0, w, False
        moved = float(np.hypot(*(pose[:2] - self.pose0[:2])))
        if moved >= p.backup_dist_m:
            return 0.0, 0.0, True
        t = np.linspace(0.0, p.backup_check_ahead_s, 9)[1:]
        behind = pose[:2] - np.outer(p.backup_speed_m_s * t, [np.cos(pose[2]), np.sin(pose[2])])
        d = obstacle_distance_at(layers, spec, np.vstack([pose[None, :2], behind]),
                                 radius_m + spec.resolution_m)
        if np.any((d[1:] <= radius_m) & (d[1:] < d[0])):
            log.info("backup recovery stopped: obstacle behind")
            return 0.0, 0.0, True
        return -p.backup_speed_m_s, 0.0, False


class Navigator:
    """NavigateToPose state machine; see the module docstring."""

    def __init__(
        self, params: NavigatorParams | None = None, robot: RobotParams | None = None
    ) -> None:
        """``robot``: the body of config section ``robot`` (:mod:`shared.robot`): the costmap's
        inscribed radius is its footprint plus clearance, the collision checks use its
        footprint."""
        self.params = params or NavigatorParams()
        self.robot = robot if robot is not None else RobotParams()
        self.controller = RegulatedPurePursuit(self.params.rpp, self.params.costmap, self.robot)
        self.layers: CostmapLayers | None = None
        self.spec: GridSpec | None = None
        self._occupancy: np.ndarray | None = None
        # The controller, the recoveries and the Nav2 costs compare obstacle distances only
        # with these (pure_pursuit, backup recovery, inflation), each plus a cell or two:
        # farther distances need not be kept (DistanceCache).
        c = self.params.costmap
        self.distances = DistanceCache(max(c.inflation_radius_m, self.params.rpp.cost_scaling_dist_m,
                                           self.robot.footprint_radius_m) + DISTANCE_CAP_MARGIN_M)
        self.memory = ObstacleMemory(
            self.params.obstacle_memory_s, self.params.costmap.occupied_threshold
        )
        self.reset()

    # ----------------------------------------------------------------- goal lifecycle
    def reset(self) -> None:
        """Forget the goal, the path and the map's derived costmap (the map itself stays) and
        the obstacle memory (a new episode's map starts afresh)."""
        self.memory.reset()
        self.goal_id: str | None = None
        self.goal_xy: np.ndarray | None = None
        self.state = "idle"
        self.reason = ""
        self.last_failure = ""
        self._pending_finished: list[dict] = []
        self._clear_goal_state()

    def _clear_goal_state(self) -> None:
        self.path: PlanResult | None = None
        self.recoveries = 0
        self.replans = 0
        self._recovery: _Recovery | None = None
        self._t_start: float | None = None
        self._t_last: float | None = None
        self._t_plan: float | None = None
        self._progress: tuple[float, np.ndarray] | None = None
        self._collision_since: float | None = None
        self._last_cmd = (0.0, 0.0)
        self._t_now = 0.0
        self._resume_path: np.ndarray | None = None
        self.controller.reset()

    def set_goal(self, goal_id: str, xy) -> dict | None:
        """Accept a goal ``xy`` (world metres). A different goal preempts the current one, whose
        final status (``canceled``) is returned and reported in the next output's ``finished``.
        Re-sending the current goal id is a no-op, also after that goal finished."""
        g = np.asarray(xy, dtype=np.float64)
        if g.shape != (2,) or not np.all(np.isfinite(g)):
            raise ValueError(f"goal xy must be 2 finite numbers, got {xy!r}")
        # A goal id names one goal for good: re-sent ids (the scheduler repeats its decision
        # every tick, and learns of an outcome a tick later) change nothing, even once finished.
        if self.goal_id == str(goal_id):
            return None
        preempted = None
        if self.state in ("accepted", "active"):
            self._finish("canceled", "preempted")
            preempted = self.status()
            self._pending_finished.append(preempted)
        self._clear_goal_state()
        self.goal_id, self.goal_xy = str(goal_id), g
        self.state, self.reason, self.last_failure = "accepted", "", ""
        return preempted

    def resume(self, goal_id: str, xy, path_xy: np.ndarray,
               last_cmd: tuple[float, float] = (0.0, 0.0)) -> None:
        """Take up goal ``goal_id`` at ``xy`` that an earlier navigator process was driving along
        ``path_xy`` ``(K, 2)`` world metres (its last published path), its last command
        ``last_cmd`` (m/s, rad/s; the controller's velocity smoothing starts there): the first
        tick with a map follows the rest of that path from the point nearest the robot instead
        of planning anew, so that a restart does not change the route (docs/architecture.md
        "Restarts")."""
        self.set_goal(goal_id, xy)
        v, w = (float(x) for x in last_cmd)
        if np.isfinite(v) and np.isfinite(w):
            self._last_cmd = (v, w)
        p = np.asarray(path_xy, dtype=np.float64).reshape(-1, 2)
        self._resume_path = p if len(p) >= 2 and np.all(np.isfinite(p)) else None

    def cancel(self) -> None:
        """Cancel the current goal (no-op when none is pending)."""
        if self.state in ("accepted", "active"):
            self._finish("canceled", "canceled")

    def _finish(self, state: str, reason: str) -> None:
        self.state, self.reason = state, reason
        self._recovery = None
        self._last_cmd = (0.0, 0.0)
        log.info("goal %s %s (%s)", self.goal_id, state, reason)

    # ----------------------------------------------------------------- map
    def set_map(self, occupancy: np.ndarray, spec: GridSpec, t_s: float | None = None) -> None:
        """New ROS occupancy ``(rows, cols)`` int8 on ``spec`` at sim time ``t_s``; the
        costmap is rebuilt only when the map changed. Cells that read occupied within the last
        ``obstacle_memory_s`` stay obstacles (``t_s`` None: no memory, the map as it is)."""
        occ = np.asarray(occupancy)
        if occ.shape != tuple(spec.shape):
            raise ValueError(f"occupancy shape {occ.shape} does not match the grid {spec.shape}")
        if self.spec != spec:
            self.memory.reset()
        if t_s is not None:
            occ = self.memory.apply(occ, t_s)
        if (
            self._occupancy is not None
            and self.spec == spec
            and np.array_equal(self._occupancy, occ)
        ):
            return
        self.layers = build_layers(
            occ, spec.resolution_m, self.params.costmap, self.robot.passage_radius_m, self.distances
        )
        self.spec = spec
        self._occupancy = occ.copy()

    # ----------------------------------------------------------------- status
    def status(self) -> dict:
        path_xy = (
            self.path.path_xy if self.path is not None and self.path.found else np.zeros((0, 2))
        )
        return {
            "goal_id": self.goal_id or "",
            "state": self.state,
            "reason": self.reason,
            "last_failure": self.last_failure,
            "goal_xy": None if self.goal_xy is None else [float(v) for v in self.goal_xy],
            "path_xy": path_xy,
            "distance_remaining_m": self._distance_remaining(),
            "recoveries": self.recoveries,
            "recovery": self._recovery.kind if self._recovery is not None else "",
            "replans": self.replans,
            "plan_status": self.path.status if self.path is not None else "",
            "t_s": self._t_now,
        }

    def _distance_remaining(self) -> float:
        if self.state == "succeeded":
            return 0.0
        if self.path is not None and self.path.found and len(self.controller.path_xy):
            return float(self.controller.remaining_m())
        return float("nan")

    def _output(self, v: float, w: float) -> NavOutput:
        self._last_cmd = (v, w)
        finished, self._pending_finished = self._pending_finished, []
        return NavOutput(float(v), float(w), self.status(), finished)

    # ----------------------------------------------------------------- tick
    def tick(
        self,
        t_s: float,
        pose_xyyaw: np.ndarray,
        occupancy: np.ndarray | None = None,
        spec: GridSpec | None = None,
        map_t_s: float | None = None,
    ) -> NavOutput:
        """Advance to sim time ``t_s`` with the robot at ``pose_xyyaw`` ``(3,)`` (m, m, rad);
        pass ``occupancy`` and ``spec`` whenever a new map arrived, and the sim time it was
        made at as ``map_t_s`` where that is not ``t_s`` (a map some ticks old)."""
        if not np.isfinite(t_s):
            raise ValueError(f"t_s must be finite, got {t_s}")
        pose = np.asarray(pose_xyyaw, dtype=np.float64)
        if pose.shape != (3,) or not np.all(np.isfinite(pose)):
            raise ValueError(f"pose_xyyaw must be 3 finite numbers, got {pose_xyyaw!r}")
        if occupancy is not None:
            if spec is None:
                raise ValueError("occupancy given without its GridSpec")
            self.set_map(occupancy, spec, float(t_s if map_t_s is None else map_t_s))
        p = self.params
        dt = p.default_dt_s if self._t_last is None else max(t_s - self._t_last, 1e-6)
        self._t_last = self._t_now = float(t_s)

        if self.state not in ("accepted", "active"):
            return self._output(0.0, 0.0)
        if self.layers is None or self.spec is None:
            return self._output(0.0, 0.0)  # no map yet: the goal waits, accepted
        if self.state == "accepted":
            self.state, self._t_start = "active", float(t_s)
            self._progress = (float(t_s), pose[:2].copy())
            failure = self._adopt_path(t_s, pose) if self._resume_path is not None else self._replan(t_s, pose)
            if failure:
                self._finish("aborted", failure)
                return self._output(0.0, 0.0)
        if t_s - self._t_start > p.goal_timeout_s:
            self._finish("aborted", "timeout")
            return self._output(0.0, 0.0)

        if self._recovery is not None:
            v, w, done = self._recovery.step(
                t_s, pose, p.recovery, self.layers, self.spec, self.robot.footprint_radius_m
            )
            if not done:
                return self._output(v, w)
            self._recovery = None
            self._progress = (float(t_s), pose[:2].copy())
            self._collision_since = None
            failure = self._replan(t_s, pose)
            if failure:
                return self._fail(t_s, pose, failure)

        if self._goal_reached(pose):
            self._finish("succeeded", "")
            return self._output(0.0, 0.0)

        due = self._t_plan is None or t_s - self._t_plan >= p.replan_period_s
        blocked = self._path_blocked()
        if due or blocked:
            failure = self._replan(t_s, pose)
            if failure and blocked:
                return self._fail(t_s, pose, failure)
            if self._goal_reached(pose):
                self._finish("succeeded", "")
                return self._output(0.0, 0.0)

        cmd = self.controller.compute(pose, self._last_cmd, self.layers, self.spec, dt)
        if cmd.status == "collision_imminent":
            if self._collision_since is None:
                self._collision_since = float(t_s)
                self._t_plan = None  # replan at once next tick
            elif t_s - self._collision_since > p.controller_failure_tolerance_s:
                return self._fail(t_s, pose, "collision_imminent")
        else:
            self._collision_since = None

        t_cp, xy_cp = self._progress
        if np.hypot(*(pose[:2] - xy_cp)) >= p.progress_required_movement_m:
            self._progress = (float(t_s), pose[:2].copy())
        elif t_s - t_cp > p.progress_time_allowance_s:
            return self._fail(t_s, pose, "no_progress")
        return self._output(cmd.v_m_s, cmd.w_rad_s)

    # ----------------------------------------------------------------- helpers
    def _replan(self, t_s: float, pose: np.ndarray) -> str:
        """Plan from the pose to the goal: "" on success, else the failure's status (the old
        path, if any, is kept)."""
        spec = self.spec
        self._t_plan = float(t_s)
        start = spec.world_to_cell(pose[:2])
        goal = spec.world_to_cell(self.goal_xy)
        if not spec.inside(start):
            result = PlanResult("start_outside_map")
        elif not spec.inside(goal):
            result = PlanResult("goal_outside_map")
        else:
            result = plan(self.layers.cost, start, goal, self.params.planner, spec)
            if not result.found and self.robot.squeeze_radius_m > 0:
                rc = (int(start[0]), int(start[1]))
                squeezed = plan(self._squeeze_cost(rc), start, goal, self.params.planner, spec)
                if squeezed.found:
                    result = dataclasses.replace(squeezed, squeezed=True, squeeze_rc=rc)
        self.replans += 1
        if result.found:
            self.path = result
            self.controller.set_path(result.path_xy)
            return ""
        if self.path is None:
            self.path = result
        log.debug("plan failed at t=%.2f: %s", t_s, result.status)
        return result.status

    def _adopt_path(self, t_s: float, pose: np.ndarray) -> str:
        """Follow the path given to :meth:`resume` from its point nearest ``pose``; plan anew
        when that rest leaves the map or is blocked on this costmap."""
        path, self._resume_path = self._resume_path, None
        rest = path[int(np.argmin(((path - pose[:2]) ** 2).sum(axis=1))):]
        rc = self.spec.world_to_cell(rest)
        if len(rest) < 2 or not self.spec.inside(rc).all() or path_blocked(rc, self.layers.cost):
            return self._replan(t_s, pose)
        length = float(np.hypot(*np.diff(rest, axis=0).T).sum())
        self.path = PlanResult("ok", rc, rest, length, length, (int(rc[-1, 0]), int(rc[-1, 1])))
        self.controller.set_path(rest)
        self._t_plan = float(t_s)
        return ""

    def _path_blocked(self) -> bool:
        if self.path is None or not self.path.found:
            return True
        rest = self.path.path_rc[self.controller.closest_index :]
        if self.path.squeezed:
            return path_blocked(rest, self._squeeze_cost(self.path.squeeze_rc))
        return path_blocked(rest, self.layers.cost)

    def _squeeze_cost(self, centre_rc: tuple[int, int]) -> np.ndarray:
        """The costmap with the footprint's squeeze around ``centre_rc`` (costmap.squeeze_cost)."""
        return squeeze_cost(self.layers, self.spec.resolution_m, self.params.costmap,
                            self.robot.footprint_radius_m, centre_rc, self.robot.squeeze_radius_m)

    def _goal_reached(self, pose: np.ndarray) -> bool:
        if self.path is None or not self.path.found:
            return False
        end = self.path.path_xy[-1]
        return bool(np.hypot(*(pose[:2] - end)) <= self.params.goal_tolerance_m)

    def _fail(self, t_s: float, pose: np.ndarray, failure: str) -> NavOutput:
        """A navigation failure: start the next recovery, or abort when they are used up."""
        self.last_failure = failure
        if self.recoveries >= self.params.max_recoveries:
            self._finish("aborted", "recoveries_exhausted")
            return self._output(0.0, 0.0)
        seq = self.params.recovery.sequence
        kind = seq[self.recoveries % len(seq)]
        self.recoveries += 1
        log.info("navigation failure (%s): recovery %d, %s", failure, self.recoveries, kind)
        self._recovery = _Recovery(kind, float(t_s), pose)
        v, w, _ = self._recovery.step(
            t_s,
            pose,
            self.params.recovery,
            self.layers,
            self.spec,
            self.robot.footprint_radius_m,
        )
        return self._output(v, w)
