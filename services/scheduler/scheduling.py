"""The goal-scheduling state machine: which frontier the robot drives to, and when to change.

One :class:`Scheduler` per robot. Each control tick the service calls :meth:`Scheduler.tick`
with the latest map, pose, anchors and navigation status and publishes the returned
:class:`Decision` (``scheduler/goal``) and its candidate table (``scheduler/frontiers``).

Rules:

* **New goal** when there is none, or when the current goal succeeded, aborted or was canceled
  (a navigation status for the current goal id), or vanished: no candidate's goal point lies
  within ``goal_match_radius_m`` of it at a re-evaluation. A vanished goal is still driven to
  the end when the robot is within ``finish_within_m`` of it or when it lies on the
  way to the new best goal (``on_the_way_ratio``): the lidar clears a frontier from metres
  away, and such goals would otherwise end canceled just before they are reached.
* **Re-evaluation** every ``replan_period_s`` of sim time. The current goal is matched to the
  nearest candidate (its terms recomputed from the new map); the strategy's best candidate
  replaces it only when its score (eq. 13 for ``doorway`` and ``utility``, ``-C`` for
  ``nearest``, minus explore_lite's cost for ``explore_lite``) beats the current one's by
  ``switch_ratio`` under :func:`~services.scheduler.utility.exceeds_by_ratio`, so a goal does not
  flip before arrival for a marginally better one. An issued goal keeps its point and id while
  it holds; a goal the robot is within ``finish_within_m`` of is not switched at all. With
  ``hold_anchor_bonus`` (``doorway`` only) the current goal is scored with the largest anchor
  term it has had since it was issued: the doorway that earned the bonus has not moved when
  its anchor decays out of view. Between re-evaluations a tick only applies navigation results
  and repeats the decision (``reason`` ``hold``), which keeps a 10 Hz loop cheap.
* **Switches**: a goal given up while the navigator still drives it is counted in
  :attr:`Scheduler.switches` by reason (:data:`SWITCH_REASONS`: a better goal, its frontier
  gone, no progress).
* **Progress check** (of exploration, beside the navigator's check of motion): a goal held for
  ``progress_window_s`` during which neither the known area grew by ``progress_min_gain_m2``
  nor the path cost to the goal fell by ``progress_min_approach_m`` below its least value so
  far is given up: blacklisted over ``stall_blacklist_radius_m``, and another goal is chosen
  (``new_goal:no_progress``).
* **Blacklist**: an aborted (or stalled) goal's point is blacklisted for ``blacklist_expiry_s``,
  and so is a reached one (what the robot can see from there it has seen);
  cells within ``blacklist_radius_m`` of a blacklisted point cannot be goal points (their
  clusters may still offer another cell). A success clears blacklisted points within
  ``blacklist_clear_radius_m`` of the succeeded goal: reaching a nearby point shows the region
  is reachable after all. A canceled goal is not blacklisted (cancellation says nothing about
  reachability). When every remaining frontier is blacklisted, the oldest entries are forgotten
  until one is a candidate again (``retry_blacklisted_before_done``), rather than declaring
  done.
* **Small frontiers**: when no cluster reaches ``frontier.min_frontier_size_m``, clusters down
  to ``frontier.fallback_min_size_m`` are the candidates.
* **Squeeze**: when no frontier is reachable at the navigator's inscribed radius, blacklist
  retried (or the robot's cell has no traversable cell near it), the frontiers reachable on the squeezed
  costmap are the candidates (the footprint alone within the robot's ``squeeze_radius_m``,
  :func:`~services.navigator.costmap.squeeze_cost`), as the navigator then plans: a robot in
  a pocket whose mapped exit narrowed drives out instead of declaring done.
* **Done** when no reachable frontier was found at every re-evaluation for ``done_confirm_s``
  (``done_pending`` meanwhile, the current goal held): a map update can cut a frontier off or
  break it up for a moment. With ``return_to_start`` the scheduler then sends one goal back to
  the first pose seen after :meth:`Scheduler.reset`.

Goal ids increase by one for every goal issued since the last reset, starting at 1; ``-1`` means
no goal. Everything is a function of the inputs, so a replay gives the same decisions.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from services.navigator.costmap import CostmapParams, ObstacleMemory
from services.navigator.navigator import NavigatorParams
from services.scheduler import block_graph
from services.scheduler.costs import PathCostCache, PathCostParams, PathCosts, path_costs
from services.scheduler.frontiers import FrontierParams, Frontiers, extract_frontiers
from services.scheduler.rooms import (
    DoorwayMemory,
    RoomsParams,
    rank_candidates,
    room_scores,
    segment_rooms,
    visible_unknown_m2,
)
from services.scheduler.utility import (
    ROOM_STRATEGIES,
    CandidateTerms,
    UtilityParams,
    anchor_attraction,
    choose_target,
    exceeds_by_ratio,
    information_gain,
    score_candidates,
    validate_anchors,
)
from shared.grid import GridSpec
from shared.params import Params, param
from shared.robot import RobotParams

log = logging.getLogger(__name__)

NAV_STATES = ("idle", "accepted", "active", "succeeded", "aborted", "canceled")  # nav/status@1
_TERMINAL = ("succeeded", "aborted", "canceled")
# Why a goal was given up while the navigator still drove it (Scheduler.switches):
# another candidate beat it by switch_ratio, its frontier vanished, or it made no progress.
SWITCH_REASONS = ("better_goal", "frontier_gone", "no_progress")
_SWITCH_OF_DECISION = {
    "hysteresis_switch": "better_goal",
    "new_goal:vanished": "frontier_gone",
    "new_goal:no_progress": "no_progress",
}


def switch_reason(reason: str) -> str | None:
    """The switch (one of :data:`SWITCH_REASONS`) a decision's ``reason`` reports, or None: for
    the recorder, which sees ``scheduler/goal.reason`` (``<reason>|<choice>``) only."""
    return _SWITCH_OF_DECISION.get(reason.partition("|")[0])


@dataclass(frozen=True)
class SchedulerParams(Params):
    """Scheduling rules plus the parameters of the stages the scheduler runs."""

    replan_period_s: float = param(
        1.0, "sim time between re-evaluations of the current goal", source="docs/architecture.md Scheduling (1 Hz)", ge=0
    )
    switch_ratio: float = param(
        1.3,
        "a re-evaluation switches goals only if the best score beats the current goal's by this "
        "ratio (exceeds_by_ratio)",
        source="doorway-explorer: explore_lite goals flip before arrival", ge=1,
    )
    goal_match_radius_m: float = param(
        1.0,
        "the current goal has vanished when no candidate goal point lies this close to it",
        source="doorway-explorer", ge=0,
    )
    finish_within_m: float = param(
        2.5,
        "a goal the robot is this close to (straight line) is finished: not switched for a "
        "better one, and driven to the end when its frontier vanishes (the lidar clears a "
        "frontier from metres away, so goals would otherwise seldom complete; finishing costs "
        "seconds, leaving leaves the frontier's corner behind)",
        source="doorway-explorer (docs/architecture.md Scheduling)", ge=0,
    )
    blacklist_radius_m: float = param(
        0.5, "no goal point within this distance of an aborted goal", source="doorway-explorer", ge=0
    )
    stall_blacklist_radius_m: float = param(
        2.0,
        "a goal given up for no progress blacklists this disc (not blacklist_radius_m): a "
        "pocket the robot cannot get into draws it back from every cell of its frontier",
        source="doorway-explorer (docs/architecture.md Scheduling)", ge=0,
    )
    blacklist_expiry_s: float = param(
        60.0,
        "sim time after which a blacklisted point may be a goal again: an abort is a verdict "
        "about one approach at one time (the map and the route change), not about the "
        "frontier for good (inf: permanent, explore_lite's rule)",
        source="doorway-explorer (docs/architecture.md Scheduling)", gt=0,
    )
    retry_blacklisted_before_done: bool = param(
        True,
        "when every remaining frontier is blacklisted, forget the blacklist and try them again "
        "instead of declaring exploration done",
        source="doorway-explorer (docs/architecture.md Scheduling)",
    )
    done_confirm_s: float = param(
        6.0,
        "exploration is done only after no reachable frontier was found at every re-evaluation "
        "for this long (sim time): a map update can break or cut off a frontier for a moment, "
        "and a remembered obstacle (navigator.obstacle_memory_s, 5 s) can shut the way to one",
        source="doorway-explorer (docs/architecture.md Scheduling)", ge=0,
    )
    on_the_way_ratio: float = param(
        1.15,
        "a goal whose frontier vanished is still driven to the end when it lies on the way to "
        "the new best goal: C(goal) + |goal - best| <= this ratio * C(best)",
        source="doorway-explorer (docs/architecture.md Scheduling)", ge=1,
    )
    progress_window_s: float = param(
        30.0,
        "exploration progress check: a goal held this long (sim time) during which the known "
        "area grew by less than progress_min_gain_m2 and the path cost to the goal fell by less "
        "than progress_min_approach_m is given up (blacklisted, another goal chosen); inf: off",
        source="doorway-explorer (docs/architecture.md Scheduling); explore_lite progress_timeout 30 s", gt=0,
    )
    progress_min_gain_m2: float = param(
        0.5, "known area a goal must add within progress_window_s to count as progress",
        source="doorway-explorer (docs/architecture.md Scheduling)", ge=0,
    )
    progress_min_approach_m: float = param(
        0.5, "fall of the path cost to the goal within progress_window_s that counts as progress",
        source="doorway-explorer (docs/architecture.md Scheduling)", ge=0,
    )
    blacklist_clear_radius_m: float = param(
        1.5,
        "a succeeded goal clears blacklisted points within this distance of it",
        source="doorway-explorer", ge=0,
    )
    hold_anchor_bonus: bool = param(
        True,
        "at a re-evaluation the current goal is scored with the largest anchor term (eq. 14) "
        "it has had since it was issued: an anchor decays below activation seconds after it leaves the "
        "camera's view, so the robot would turn back and forth between a doorway's frontier "
        "and a far one",
        source="doorway-explorer: seen in closed-loop episodes",
    )
    return_to_start: bool = param(
        False, "after exploration is complete, send one goal back to the start", source="doorway-explorer"
    )
    frontier: FrontierParams = param(FrontierParams(), "frontier extraction")
    utility: UtilityParams = param(UtilityParams(), "eq. 13-14 and the strategy")
    rooms: RoomsParams = param(RoomsParams(), "doorway memory, rooms and their order (rooms strategies)")
    path_cost: PathCostParams = param(PathCostParams(), "cost-distance transform")


@dataclass(frozen=True)
class Decision:
    """What the scheduler wants now; published as ``scheduler/goal``.

    ``reason`` says why the goal is what it is: ``new_goal:initial``, ``new_goal:succeeded``,
    ``new_goal:aborted``, ``new_goal:canceled``, ``new_goal:vanished``, ``vanished_finishing``
    (the goal's frontier vanished but the robot is close: driven to the end), ``new_goal:reopened``
    (frontiers again after done), ``hysteresis_switch``, ``keep`` (re-evaluated, still the best),
    ``hysteresis_keep`` (re-evaluated, a better one not better by ``switch_ratio``), ``hold``
    (no re-evaluation this tick), ``done``, ``done:return_to_start``, ``done:returning``,
    ``robot_cell_blocked`` (no traversable cell at the robot; the current goal, if any, is held),
    ``waiting_for_map`` (no known free cell yet, so no frontier and not done either),
    ``done_pending`` (no frontier, not yet for ``done_confirm_s``), ``vanished_on_the_way``,
    ``committed_keep`` (a better candidate, but the robot is within ``finish_within_m``),
    ``new_goal:no_progress``.
    ``choice`` says how the goal's frontier won among the candidates (``geometric``,
    ``anchor_bonus_retained``, ``anchor_bonus_below_retain_ratio``, ``nearest``,
    ``explore_lite``, ``room``; ``""`` without a frontier goal). The terms (``info_m2`` .. ``utility``) are
    the current goal's frontier's at the last evaluation (NaN without one); ``reference_utility``
    is the geometric-only best utility among the candidates. Frontier ids number the candidates
    of one evaluation (``frontiers``, ``terms``); they are not stable across evaluations.
    """

    t_s: float
    goal_id: int
    goal_xy_m: tuple[float, float] | None
    frontier_id: int
    info_m2: float
    cost_m: float
    anchor: float
    utility: float
    reference_utility: float
    reason: str
    choice: str
    done: bool
    evaluated: bool
    strategy: str
    frontiers: Frontiers | None
    terms: CandidateTerms | None

    @property
    def state(self) -> str:
        """``goal`` while a goal is held (the return to start included), else ``done`` or
        ``idle`` (``scheduler/goal@1``'s state)."""
        if self.goal_id >= 0:
            return "goal"
        return "done" if self.done else "idle"

    def summary(self) -> dict:
        """The scalar fields as plain Python values (JSON-ready; NaN where a term is absent)."""
        skip = {"frontiers", "terms"}
        out = {
            f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.name not in skip
        }
        out["goal_xy_m"] = None if self.goal_xy_m is None else list(self.goal_xy_m)
        out["n_candidates"] = 0 if self.frontiers is None else len(self.frontiers)
        out["state"] = self.state
        return out

    def candidates(self) -> dict[str, np.ndarray]:
        """Column table of all candidates with their terms (``scheduler/frontiers``); empty
        columns when nothing was evaluated."""
        f, t = self.frontiers, self.terms
        if f is None or t is None:
            n = 0
            f = Frontiers.empty((0, 0))
            t = CandidateTerms(*(np.zeros(0) for _ in dataclasses.fields(CandidateTerms)))
        else:
            n = len(f)
        return {
            "id": f.id,
            "goal_xy_m": f.goal_xy_m,
            "centroid_xy_m": f.centroid_xy_m,
            "size_cells": f.size_cells,
            "size_m": f.size_m,
            **{fld.name: getattr(t, fld.name) for fld in dataclasses.fields(CandidateTerms)},
            "chosen": f.id == self.frontier_id if n else np.zeros(0, dtype=bool),
        }


@dataclass(frozen=True)
class _Goal:
    goal_id: int
    xy: np.ndarray  # (2,) float64
    returning: bool = False  # the return-to-start goal, not a frontier
    anchor: float = 0.0  # eq. 14 term of its frontier when issued


class Scheduler:
    """Frontier goal scheduling for one robot; see the module docstring for the rules."""

    def __init__(
        self,
        params: SchedulerParams | None = None,
        costmap: CostmapParams | None = None,
        robot: RobotParams | None = None,
        obstacle_memory_s: float | None = None,
    ) -> None:
        """``costmap``: the navigator's traversal-cost rules, ``robot`` the robot's body and
        ``obstacle_memory_s`` the navigator's obstacle memory (the service passes the
        configured ones; defaults: the defaults), so that C follows the planner that will drive
        the path: the same inscribed radius (footprint plus clearance) and the same remembered
        obstacles."""
        self.params = params if params is not None else SchedulerParams()
        self.costmap = costmap if costmap is not None else CostmapParams()
        self.robot = robot if robot is not None else RobotParams()
        memory = NavigatorParams().obstacle_memory_s if obstacle_memory_s is None else obstacle_memory_s
        self._memory = ObstacleMemory(memory, self.costmap.occupied_threshold)
        self.doorways = DoorwayMemory(self.params.rooms)
        block_graph.prepare(self.params.path_cost.downsample_cells)
        self.reset()

    def reset(self) -> None:
        """Forget the goal, the blacklist, the start pose, the goal-id counter and the
        remembered obstacles and doorways."""
        self._memory.reset()
        self.doorways.reset()
        self._rooms = 0  # rooms found at the last evaluation (rooms strategies)
        self._goal: _Goal | None = None
        self._next_id = 1
        # Blacklist rows [x_m, y_m, sim time listed (s), radius (m)].
        self._blacklist = np.zeros((0, 4))
        self._start_xy: np.ndarray | None = None
        self._last_eval_t: float | None = None
        self._last: Decision | None = None
        self._done = False
        self._returned = False
        self._no_frontier_since: float | None = None
        # Exploration progress of the current goal: (sim time, known cells, path cost to it).
        self._checkpoint: tuple[float, int, float] | None = None
        self._issued_t: float | None = None
        # The previous replan's block graph: a replan rebuilds only what the map changed.
        self._path_cache = PathCostCache()
        self.counters = {
            "ticks": 0,
            "evaluations": 0,
            "goals_issued": 0,
            "succeeded": 0,
            "aborted": 0,
            "canceled": 0,
            "vanished": 0,
            "switches": 0,
            "stale_nav_status": 0,
            "blacklist_expired": 0,
            "blacklist_retries": 0,
            "fallback_evaluations": 0,  # only clusters under min_frontier_size_m were left
            "squeezed_evaluations": 0,  # frontiers reachable only on the squeezed costmap
        }
        # Every goal given up while the navigator still drove it, by why (SWITCH_REASONS).
        self.switches = dict.fromkeys(SWITCH_REASONS, 0)

    def status(self) -> dict:
        """Counters, switches by reason, blacklist size and the last decision, for the
        service's ``status``; the rooms strategies add the doorways remembered and the rooms
        of the last evaluation."""
        rooms = ({"doorways": int(self.doorways.xyq.shape[0]), "rooms": self._rooms}
                 if self.params.utility.strategy in ROOM_STRATEGIES else {})
        return {**rooms,
            "strategy": self.params.utility.strategy,
            "counters": dict(self.counters),
            "switches": dict(self.switches),
            "blacklist_size": int(self._blacklist.shape[0]),
            "next_goal_id": self._next_id,
            "last_decision": None if self._last is None else self._last.summary(),
            "path_cost_cache": {
                "calls": self._path_cache.calls,
                "rebuilds": self._path_cache.rebuilds,
                "last_blocks_recomputed": self._path_cache.blocks_recomputed,
            },
        }

    @property
    def blacklist_xy_m(self) -> np.ndarray:
        """``(B, 2)`` float64 blacklisted goal points (m)."""
        return self._blacklist[:, :2].copy()

    def tick(
        self,
        t_s: float,
        occupancy: np.ndarray,
        spec: GridSpec,
        robot_xyyaw: np.ndarray,
        anchors: np.ndarray,
        nav_status: dict | None,
        all_anchors: np.ndarray | None = None,
    ) -> Decision:
        """One control tick.

        ``t_s``: sim time (s); ``occupancy``: ``(rows, cols)`` int8 ROS values on ``spec``;
        ``robot_xyyaw``: ``(3,)`` world pose (m, m, rad); ``anchors``: ``(K, 3)`` float64
        ``[x_m, y_m, q]`` of the anchors flagged active (``anchors/state``); ``nav_status``:
        ``{"goal_id": int, "state": one of NAV_STATES}`` (the fields of ``nav/status@1``) or
        ``None``. A status for another goal id than the current one is stale and ignored.
        ``all_anchors``: ``(K, 3)`` rows of every anchor, active or not, for the doorway memory
        of the rooms strategies (None: none this tick).
        """
        t_s = float(t_s)
        if not math.isfinite(t_s):
            raise ValueError(f"t_s must be finite, got {t_s}")
        pose = np.asarray(robot_xyyaw, dtype=np.float64)
        if pose.shape != (3,) or not np.all(np.isfinite(pose)):
            raise ValueError(f"robot_xyyaw must be 3 finite numbers, got {robot_xyyaw!r}")
        if not isinstance(occupancy, np.ndarray) or occupancy.dtype != np.int8:
            raise ValueError("occupancy must be an int8 numpy array")
        if occupancy.shape != tuple(spec.shape):
            raise ValueError(
                f"occupancy shape {occupancy.shape} differs from the grid spec {tuple(spec.shape)}"
            )
        anchors = validate_anchors(anchors)
        if all_anchors is not None:
            self.doorways.update(validate_anchors(all_anchors))
        # Fed every tick, as the navigator's is, so both remember the same obstacles.
        planned = self._memory.apply(occupancy, t_s)
        self.counters["ticks"] += 1
        if self._start_xy is None:
            self._start_xy = pose[:2].copy()

        event = self._apply_nav_status(nav_status, t_s)
        # Sim times are sums of tick periods: the tolerance keeps 10 ticks of 0.1 s a period.
        elapsed = math.inf if self._last_eval_t is None else t_s - self._last_eval_t
        due = (
            event is not None
            or self._last is None
            or (self._goal is None and not self._done)
            or elapsed < 0.0
            or elapsed >= self.params.replan_period_s - 1e-9
        )
        if not due:
            self._last = dataclasses.replace(self._last, t_s=t_s, reason="hold", evaluated=False)
            return self._last
        self._last_eval_t = t_s
        self._last = self._evaluate(t_s, occupancy, planned, spec, pose[:2], anchors, event)
        return self._last

    # -- internals -------------------------------------------------------------------------

    def _apply_nav_status(self, nav_status: dict | None, t_s: float) -> str | None:
        if nav_status is None:
            return None
        try:
            goal_id = int(nav_status["goal_id"])
            state = str(nav_status["state"])
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(
                f"nav_status needs goal_id (int) and state, got {nav_status!r}"
            ) from exc
        if state not in NAV_STATES:
            raise ValueError(f"nav_status state must be one of {NAV_STATES}, got {state!r}")
        if self._goal is None or goal_id != self._goal.goal_id:
            self.counters["stale_nav_status"] += 1
            return None
        if state not in _TERMINAL:
            return None
        goal = self._goal
        self.counters[state] += 1
        if goal.returning:
            self._returned = True  # reached, or given up on: the start is not retried
        if state == "aborted" and not goal.returning:
            self._add_to_blacklist(goal.xy, t_s)
        elif state == "succeeded":
            d = np.linalg.norm(self._blacklist[:, :2] - goal.xy[None, :], axis=1)
            self._blacklist = self._blacklist[d > self.params.blacklist_clear_radius_m]
            if not goal.returning:
                # The robot has seen what it can from here: a frontier left at this point
                # (unknown the lidar cannot reach from it) would draw it back at once.
                self._add_to_blacklist(goal.xy, t_s)
        self._goal = None
        return state

    def _add_to_blacklist(self, xy: np.ndarray, t_s: float, radius_m: float | None = None) -> None:
        r = self.params.blacklist_radius_m if radius_m is None else radius_m
        row = np.array([[float(xy[0]), float(xy[1]), t_s, r]])
        self._blacklist = np.vstack([self._blacklist, row])

    def _expire_blacklist(self, t_s: float) -> None:
        """Forget points blacklisted ``blacklist_expiry_s`` or longer ago."""
        keep = t_s - self._blacklist[:, 2] < self.params.blacklist_expiry_s
        if not keep.all():
            self.counters["blacklist_expired"] += int((~keep).sum())
            self._blacklist = self._blacklist[keep]

    def _mask_blacklist(self, cost: np.ndarray, spec: GridSpec) -> np.ndarray:
        """A copy of the path cost with cells near blacklisted points set to inf."""
        cost = cost.copy()
        res = spec.resolution_m
        rc = spec.world_to_cell(self._blacklist[:, :2])
        rows, cols = cost.shape
        for (r, c), (x, y, _, rad) in zip(rc, self._blacklist.tolist(), strict=True):
            xy = (x, y)
            k = int(math.ceil(rad / res)) + 1
            r0, r1 = max(r - k, 0), min(r + k + 1, rows)
            c0, c1 = max(c - k, 0), min(c + k + 1, cols)
            if r0 >= r1 or c0 >= c1:
                continue
            ox, oy = spec.origin_xy_m
            xs = ox + (np.arange(c0, c1) + 0.5) * res
            ys = oy + (np.arange(r0, r1) + 0.5) * res
            near = (xs[None, :] - xy[0]) ** 2 + (ys[:, None] - xy[1]) ** 2 <= rad**2
            cost[r0:r1, c0:c1][near] = np.inf
        return cost

    def _path_costs(self, planned: np.ndarray, spec: GridSpec, robot_xy: np.ndarray,
                    squeezed: bool) -> PathCosts:
        """Path costs from the robot on ``planned`` at the navigator's inscribed radius, or
        (``squeezed``) on the squeezed costmap the navigator falls back to."""
        return path_costs(
            planned, spec, robot_xy, self.costmap, self.params.path_cost, cache=self._path_cache,
            inscribed_radius_m=self.robot.passage_radius_m,
            squeeze=((self.robot.footprint_radius_m, self.robot.squeeze_radius_m)
                     if squeezed else None),
        )

    def _frontiers(
        self, occupancy: np.ndarray, spec: GridSpec, cost: np.ndarray,
        squeezed: Callable[[], PathCosts] | None,
    ) -> tuple[Frontiers, np.ndarray]:
        """Frontier clusters reachable at ``cost``, blacklisted points excluded, and the costs
        they were found at: clusters down to ``frontier.fallback_min_size_m`` when none
        reaches the minimum size; when the blacklist excludes every one (and
        ``retry_blacklisted_before_done``), its oldest entries are forgotten until one is a
        candidate again; when none is reachable even so, those reachable at the
        ``squeezed()`` costs (the robot in a pocket whose mapped exit narrowed, as the
        navigator plans then; None: no squeeze). The squeeze comes last, so that it changes nothing while a
        frontier is reachable at the clearance."""
        fr = self._candidates(occupancy, spec, cost)
        if len(fr):
            return fr, cost
        if self.params.retry_blacklisted_before_done:
            while self._blacklist.shape[0]:
                # Forget the oldest verdict first, until a frontier is a candidate again.
                k = int(np.argmin(self._blacklist[:, 2]))
                self._blacklist = np.delete(self._blacklist, k, axis=0)
                self.counters["blacklist_retries"] += 1
                fr = self._candidates(occupancy, spec, cost)
                if len(fr):
                    return fr, cost
        if squeezed is not None:
            wide = squeezed()
            if wide.start_rc is not None:
                found = self._candidates(occupancy, spec, wide.cost_m)
                if len(found):
                    self.counters["squeezed_evaluations"] += 1
                    return found, wide.cost_m
        return fr, cost

    def _candidates(self, occupancy: np.ndarray, spec: GridSpec, cost: np.ndarray) -> Frontiers:
        """Frontier clusters reachable at ``cost`` away from the blacklist, down to
        ``frontier.fallback_min_size_m`` when none reaches the minimum size."""
        fp = self.params.frontier
        masked = self._mask_blacklist(cost, spec) if self._blacklist.shape[0] else cost
        for i, params in enumerate(
                (fp, dataclasses.replace(fp, min_frontier_size_m=fp.fallback_min_size_m))):
            fr = extract_frontiers(occupancy, spec, masked, params)
            if len(fr):
                self.counters["fallback_evaluations"] += i
                return fr
        return fr

    def resume(self, goal_id: int, xy, start_xy) -> None:
        """Take up an episode under way after a restart (from :meth:`reset`): keep driving
        goal ``goal_id`` at ``xy`` (world metres), the goal this scheduler last issued, and
        number new goals after it; ``start_xy`` is the episode's start (the return goal).
        What else it had learnt (the blacklist, the obstacle memory) starts empty."""
        if goal_id >= 0:
            self._goal = _Goal(int(goal_id), np.asarray(xy, dtype=np.float64).copy())
            self._next_id = int(goal_id) + 1
        self._start_xy = np.asarray(start_xy, dtype=np.float64)[:2].copy()

    def _issue(self, xy: np.ndarray, returning: bool = False, anchor: float = 0.0) -> _Goal:
        goal = _Goal(self._next_id, np.asarray(xy, dtype=np.float64).copy(), returning, anchor)
        self._next_id += 1
        self.counters["goals_issued"] += 1
        self._goal = goal
        self._checkpoint = None
        self._issued_t = self._last_eval_t  # the evaluation that issues it
        return goal

    def _switch(self, reason: str) -> None:
        """Count a goal given up while the navigator was still driving it."""
        self.switches[reason] += 1
        self.counters["switches"] += 1

    def _goal_cost(self, cost: np.ndarray, spec: GridSpec, xy: np.ndarray) -> float:
        """Path cost from the robot to the cell of ``xy`` (inf off the grid or unreachable)."""
        rc = spec.world_to_cell(xy)
        return float(cost[rc[0], rc[1]]) if bool(spec.inside(rc)) else math.inf

    def _stuck(self, t_s: float, known_cells: int, goal_cost: float, res_m: float) -> bool:
        """The exploration progress check of the current goal (see ``progress_window_s``):
        True when the goal has made no progress for the whole window. Progress is measured
        against the known area at the last progress and the least path cost to the goal so
        far, so a path cost that flips between two routes (a narrow gap seen open and shut
        from one scan to the next) is not mistaken for approach."""
        p = self.params
        cp = self._checkpoint
        if cp is None:
            # The window starts when the goal was issued, from what its first check sees.
            since = self._issued_t if self._issued_t is not None else t_s
            cp = self._checkpoint = (since, known_cells, goal_cost)
        gained_m2 = (known_cells - cp[1]) * res_m**2
        approached = cp[2] - goal_cost if math.isfinite(goal_cost) else -math.inf
        if gained_m2 >= p.progress_min_gain_m2 or approached >= p.progress_min_approach_m:
            self._checkpoint = (t_s, known_cells, min(cp[2], goal_cost))
            return False
        return t_s - cp[0] >= p.progress_window_s - 1e-9

    def _evaluate(
        self,
        t_s: float,
        occupancy: np.ndarray,
        planned: np.ndarray,
        spec: GridSpec,
        robot_xy: np.ndarray,
        anchors: np.ndarray,
        event: str | None,
    ) -> Decision:
        p = self.params
        self.counters["evaluations"] += 1
        self._expire_blacklist(t_s)
        # Paths on the map with the remembered obstacles, frontiers on the map as it reads.
        costs = self._path_costs(planned, spec, robot_xy, squeezed=False)
        nan = float("nan")
        base = {
            "t_s": t_s,
            "frontier_id": -1,
            "info_m2": nan,
            "cost_m": nan,
            "anchor": nan,
            "utility": nan,
            "reference_utility": nan,
            "choice": "",
            "done": False,
            "evaluated": True,
            "strategy": p.utility.strategy,
            "frontiers": None,
            "terms": None,
        }
        squeezed_start = costs.start_rc is None and self.robot.squeeze_radius_m > 0
        if squeezed_start:
            costs = self._path_costs(planned, spec, robot_xy, squeezed=True)
            if costs.start_rc is not None:
                self.counters["squeezed_evaluations"] += 1
        if costs.start_rc is None:
            log.warning("no traversable cell near the robot at %s; holding the goal", robot_xy)
            return self._decision(base, "robot_cell_blocked")
        cost = costs.cost_m
        goal = self._goal
        if goal is not None and not goal.returning and event is None:
            known = int(np.count_nonzero(occupancy >= 0))
            if self._stuck(t_s, known, self._goal_cost(cost, spec, goal.xy), spec.resolution_m):
                log.info("goal %d made no progress in %.0f s: given up", goal.goal_id,
                         p.progress_window_s)
                self._switch("no_progress")
                self._add_to_blacklist(goal.xy, t_s, p.stall_blacklist_radius_m)
                self._goal = None
                event = "no_progress"
        # No squeeze configured, or costs already squeezed (the robot's cell): nothing wider
        # to fall back to.
        may_squeeze = self.robot.squeeze_radius_m > 0 and not squeezed_start
        fr, cost = self._frontiers(occupancy, spec, cost, (
            lambda: self._path_costs(planned, spec, robot_xy, squeezed=True)) if may_squeeze else None)
        if len(fr) == 0:
            if not np.any((occupancy >= 0) & (occupancy <= p.frontier.free_threshold)):
                return self._decision(base, "waiting_for_map")  # nothing known yet: not done
            if self._no_frontier_since is None:
                self._no_frontier_since = t_s
            if not self._done and t_s - self._no_frontier_since < p.done_confirm_s - 1e-9:
                # A frontier can vanish for a moment: the current goal, if any, is held.
                return self._decision(base, "done_pending")
            return self._finish(base)
        self._no_frontier_since = None

        if p.utility.strategy in ROOM_STRATEGIES and p.rooms.visible_gain:
            info = visible_unknown_m2(occupancy < 0, occupancy >= self.costmap.occupied_threshold,
                                      fr.goal_rc, p.utility.sensor_radius_m, spec.resolution_m,
                                      p.rooms.gain_rays)
        else:
            info = information_gain(occupancy < 0, spec, fr.goal_rc, p.utility.sensor_radius_m)
        attraction = anchor_attraction(fr.goal_xy_m, anchors, p.utility.tau_d_m)
        terms = score_candidates(info, fr.goal_cost_m, fr.size_m, attraction, p.utility)
        if p.utility.strategy in ROOM_STRATEGIES:
            terms = self._by_room(terms, fr, occupancy, spec, robot_xy)
        idx, ref, choice = choose_target(terms, p.utility)
        base.update(frontiers=fr, terms=terms, reference_utility=float(terms.utility_geo[ref]))

        reopened = self._done
        self._done = False
        goal = self._goal
        if goal is not None and goal.returning:
            goal, reopened = None, True
            self._goal = None
        if goal is None:
            trigger = event or ("reopened" if reopened else "initial")
            self._issue(fr.goal_xy_m[idx], anchor=float(terms.anchor[idx]))
            return self._decision(base, f"new_goal:{trigger}", idx, idx, choice)

        d = np.linalg.norm(fr.goal_xy_m - goal.xy[None, :], axis=1)
        match = int(np.argmin(d))
        if d[match] > p.goal_match_radius_m:
            if float(np.hypot(*(robot_xy - goal.xy))) <= p.finish_within_m:
                return self._decision(base, "vanished_finishing")
            via = self._goal_cost(cost, spec, goal.xy) + float(
                np.hypot(*(fr.goal_xy_m[idx] - goal.xy))
            )
            if via <= p.on_the_way_ratio * float(fr.goal_cost_m[idx]):
                return self._decision(base, "vanished_on_the_way")
            self.counters["vanished"] += 1
            self._switch("frontier_gone")
            self._issue(fr.goal_xy_m[idx], anchor=float(terms.anchor[idx]))
            return self._decision(base, "new_goal:vanished", idx, idx, choice)
        # The largest anchor term the goal has had (see hold_anchor_bonus).
        self._goal = goal = dataclasses.replace(
            goal, anchor=max(goal.anchor, float(terms.anchor[match]))
        )
        if idx == match:
            return self._decision(base, "keep", idx, idx, choice)
        if float(np.hypot(*(robot_xy - goal.xy))) <= p.finish_within_m:
            return self._decision(base, "committed_keep", match, idx, choice)
        current = float(terms.score[match])
        if p.hold_anchor_bonus and p.utility.strategy == "doorway":
            current += p.utility.lambda_anchor * (goal.anchor - float(terms.anchor[match]))
        if exceeds_by_ratio(
            float(terms.score[idx]), current, p.switch_ratio, p.utility.ratio_floor
        ):
            self._switch("better_goal")
            self._issue(fr.goal_xy_m[idx], anchor=float(terms.anchor[idx]))
            return self._decision(base, "hysteresis_switch", idx, idx, choice)
        return self._decision(base, "hysteresis_keep", match, idx, choice)

    def _by_room(self, terms: CandidateTerms, fr: Frontiers, occupancy: np.ndarray,
                 spec: GridSpec, robot_xy: np.ndarray) -> CandidateTerms:
        """``terms`` scored by room (services.scheduler.rooms): rooms cut at the remembered
        doorways (``rooms``) or from the map alone (``rooms_geometric``)."""
        p = self.params
        free = (occupancy >= 0) & (occupancy <= p.frontier.free_threshold)
        lethal = occupancy >= self.costmap.occupied_threshold
        doorways = (spec.world_to_cell(self.doorways.xyq[:, :2])
                    if p.utility.strategy == "rooms" else None)
        labels = segment_rooms(free, lethal, spec.resolution_m, doorways, p.rooms)
        goal = self._goal
        ranking = rank_candidates(
            labels, fr.goal_rc, spec.world_to_cell(robot_xy), terms.utility_geo, fr.goal_xy_m,
            fr.goal_cost_m, terms.info_m2, p.rooms,
            None if goal is None or goal.returning else spec.world_to_cell(goal.xy))
        self._rooms = ranking.rooms
        return dataclasses.replace(terms, score=room_scores(
            terms.utility_geo, ranking.candidate_rank, p.rooms.room_rank_step,
            ranking.candidate_tour, p.rooms.tour_step))

    def _finish(self, base: dict) -> Decision:
        """No reachable frontier: exploration is complete (or returning to the start)."""
        self._done = True
        base["done"] = True
        goal = self._goal
        if goal is not None and goal.returning:
            return self._decision(base, "done:returning")
        self._goal = None
        if self.params.return_to_start and not self._returned and self._start_xy is not None:
            self._issue(self._start_xy, returning=True)
            return self._decision(base, "done:return_to_start")
        return self._decision(base, "done")

    def _decision(
        self,
        base: dict,
        reason: str,
        shown: int | None = None,
        chosen: int | None = None,
        choice: str = "",
    ) -> Decision:
        """A Decision for the current goal; ``shown`` is the candidate whose terms describe it,
        ``chosen`` the strategy's pick (their choice label only applies when they agree)."""
        goal = self._goal
        fields = dict(base)
        if goal is not None:
            fields.update(goal_id=goal.goal_id, goal_xy_m=(float(goal.xy[0]), float(goal.xy[1])))
        else:
            fields.update(goal_id=-1, goal_xy_m=None)
        t: CandidateTerms | None = fields["terms"]
        if shown is not None and t is not None:
            fields.update(
                frontier_id=int(fields["frontiers"].id[shown]),
                info_m2=float(t.info_m2[shown]),
                cost_m=float(t.cost_m[shown]),
                anchor=float(t.anchor[shown]),
                utility=float(t.utility[shown]),
                choice=choice if shown == chosen else "",
            )
        return Decision(reason=reason, **fields)
