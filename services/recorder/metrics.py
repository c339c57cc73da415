"""Episode metrics: what one exploration episode achieved, from the messages of the bus.

Pure numpy (no Zenoh). :class:`EpisodeMetrics` is fed decoded messages (or plain arrays) tick
by tick and keeps one small record per tick and topic, so that :meth:`EpisodeMetrics.final` can
cut the episode at any final tick exactly. Every quantity is a function of sim-time data only
(ticks, sim time, message content): the same messages give the same numbers, bit for bit.

Definitions (each metric of ``metrics.json``; the README links here):

``coverage``
    Known-free reachable cells over all reachable cells. A ground-truth cell counts when it is
    *reachable* (the sim's reachable free area: the cells the robot's centre can reach from the
    start pose) and the ``map/occupancy`` cell containing the ground-truth cell's centre holds a
    known-free value ``0..scheduler.frontier.free_threshold`` (ROS map_saver's rule, the
    scheduler's own, read from the episode's configuration). Reachable cells outside the map
    grid are never covered. The map and the ground truth may differ in origin and shape: every
    reachable cell centre is looked up in the map by world coordinates (:func:`reachable_lookup`).
    ``coverage_final`` is the value of the last map of the episode; the coverage curve is
    ``(sim_time_s, coverage)`` of every ``map/occupancy`` message.
``t50_s``, ``t80_s``, ``t90_s``, ``t95_s``
    Sim time at which the coverage curve first reaches the threshold (:func:`time_to_coverage`:
    linear interpolation between the last sample below and the first sample at or above it);
    ``null`` when the episode never reaches it.
``path_length_m``
    Sum of the Euclidean displacements of the true pose (``sim/frame.pose_xyyaw`` x, y) between
    consecutive frames in tick order (:func:`path_length`).
``goals_succeeded``, ``goals_aborted``, ``goals_canceled``
    The navigator's cumulative outcome totals of the last ``nav/status`` of the episode.
    ``completed_goals`` (the paper's completed navigation goals) = ``goals_succeeded``.
    ``goals_issued`` counts the distinct goal ids the scheduler published with state ``goal``.
``goal_switches``
    New goals the scheduler issued while the navigator still drove the previous one, by reason
    (every key of :data:`services.scheduler.scheduling.SWITCH_REASONS`): the ``scheduler/goal``
    reason of the tick a goal id first appears (:func:`~services.scheduler.scheduling.switch_reason`).
``collisions``
    ``sim/frame.collisions`` (the sim's cumulative count) of the last frame.
``degraded_ticks``
    Frames flagged ``degraded`` (the sim applied a zero command because none came in time).
``normal_termination``
    The paper's: the episode ended by its window or because exploration was done
    (``end_reason`` in :data:`NORMAL_END_REASONS`), not by an error or a timeout.
``activation_ratio``
    The paper's semantic-support activation ratio: the maximum over the episode of
    ``map/semantic.active_cells`` over the semantic grid's cell count (the mapping service counts
    cells with float support above its ``active_threshold``). ``activation_ratio_wire`` is the same
    maximum recounted from the published uint8 grid as cells whose support ``level * scale``
    exceeds the same threshold (``mapping.semantic.active_threshold`` of the episode's
    configuration); the wire grid keeps every active cell at level 1 or more.
``verified_observations``
    Sum of ``len(points_xy)`` of every ``perception/observations`` message.
``semantic_updates``
    Sum of ``map/semantic.updates`` (semantic-cell updates of eq. 15).
``anchor_precision_final``, ``anchor_recall_final``
    Of the last ``anchors/state``: active anchors matched one to one to true doorway centres
    within ``anchor_match_radius_m`` by an optimal assignment (:func:`match_anchors`); precision
    = matched / active anchors (``null`` with no active anchor), recall = matched / doorways
    (``null`` in a layout without doorways).
``anchor_precision_mean``, ``anchor_recall_mean``
    The same, averaged over the camera ticks of the episode (ticks whose anchors may have
    changed) where they are defined.
``ate_rmse_m``, ``ate_max_m``, ``rpe_trans_m``, ``rpe_rot_rad``
    The localization estimate (``slam/pose.pose_xyyaw``) against the true pose over the ticks
    with both, no alignment (the map frame is the world frame): absolute trajectory error
    RMSE and maximum, relative pose error RMSE over ``rpe_distance_m`` of true travel
    (Sturm et al. 2012; :mod:`services.recorder.localization`). ``null`` when no
    ``slam/pose`` came (and the RPE when the robot never travelled that far); ``slam_ticks``
    counts the ticks they are over.
``odom_ate_rmse_m``, ``odom_ate_max_m``, ``odom_rpe_trans_m``, ``odom_rpe_rot_rad``
    The same of the raw odometry (``sim/frame.odom_xyyaw``) over every frame: what
    localization has to correct (0 with ``sim.odometry.drift`` off).
``map_precision``, ``map_recall``
    Of the last ``map/occupancy`` against the ground truth's obstacle cells, on the map's grid,
    within one cell (8-neighbourhood): occupied cells (at or above
    ``navigator.costmap.occupied_threshold``) near a true obstacle over all occupied cells;
    true obstacle cells beside a known cell (seen) near an occupied cell over those seen
    (:mod:`services.recorder.map_accuracy`); ``null`` without an occupied cell, a seen one,
    or the truth's obstacles. ``map_occupied_cells`` and ``map_walls_seen`` are the two
    denominators.

Bookkeeping keys: ``schema`` (``metrics@1``), ``end_reason``, ``final_tick`` and ``sim_time_s``
(of the last frame), ``ticks`` (frames), ``camera_ticks``, ``reachable_cells``,
``reachable_area_m2``, ``covered_area_m2``, ``doorways``, ``anchors_active_final``,
``anchors_matched_final``, ``max_active_cells``, ``semantic_grid_cells``. The recorder service
adds ``complete`` (every per-tick topic reached the final tick, and the log holds a frame of
every tick the sim stepped and as many degraded ones as the sim counted: :func:`log_gaps`),
``problems`` (why the episode is not a clean run, one line each, empty when it is:
:func:`episode_problems`; ``doorway run`` and ``experiment`` exit 1 when it is not empty),
``window_s``, ``meta`` (what the runner passed at reset) and ``messages`` (valid messages of
the episode per topic).
"""

from __future__ import annotations

import functools
import math
from collections import Counter
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.optimize import linear_sum_assignment

from services.mapping.semantic import SemanticParams
from services.navigator.costmap import CostmapParams
from services.recorder import localization as loc
from services.recorder import map_accuracy as ma
from services.scheduler.frontiers import FrontierParams
from services.scheduler.scheduling import SWITCH_REASONS, switch_reason
from shared.grid import GridSpec
from shared.params import Params, param

NORMAL_END_REASONS = ("window", "done")
INTERRUPTED_END_REASON = "interrupted"  # the runner was stopped by a signal: run it again
METRICS_SCHEMA = "metrics@1"


@dataclass(frozen=True)
class MetricsParams(Params):
    """How the recorder scores an episode."""

    anchor_match_radius_m: float = param(
        0.5, "an active anchor within this distance of a true doorway centre matches it",
        source="doorway-explorer", gt=0)
    coverage_thresholds: tuple[float, ...] = param(
        (0.5, 0.8, 0.9, 0.95), "coverage fractions whose first sim time is reported (t50_s ...)",
        source="docs/architecture.md Metrics", nonempty=True, gt=0, le=1)
    rpe_distance_m: float = param(
        1.0, "relative pose error over this much true travel (rpe_trans_m, rpe_rot_rad): "
        "slip and scan-matching error grow with motion, not time, so a robot standing still "
        "adds no error-free pairs; a room-scale step",
        source="Sturm et al. 2012 (TUM RGB-D benchmark, RPE); intervals of travelled distance "
        "as in Geiger, Lenz, Urtasun 2012 (KITTI)", gt=0)

    def __post_init__(self) -> None:
        th = list(self.coverage_thresholds)
        if th != sorted(set(th)):
            raise ValueError(f"coverage_thresholds must be increasing, got {tuple(th)}")


def threshold_key(threshold: float) -> str:
    """``metrics.json`` key of a coverage threshold: 0.9 -> ``"t90_s"``."""
    pct = threshold * 100
    return f"t{round(pct)}_s" if abs(pct - round(pct)) < 1e-9 else f"t{pct:g}_s".replace(".", "p")


# ---------------------------------------------------------------------------- ground truth
@dataclass(frozen=True)
class GroundTruth:
    """What the sim knows and the robot must find: reachable free area, doorways and the
    obstacles (None where not given: no map accuracy then)."""

    spec: GridSpec
    reachable: np.ndarray  # (rows, cols) bool
    doorway_centres_xy: np.ndarray  # (N, 2) float64, metres
    occupied: np.ndarray | None = None  # (rows, cols) bool

    @classmethod
    def from_payload(cls, tree: dict) -> GroundTruth:
        """From the sim's ``ground_truth`` reply (unpacked msgpack: spec dict, reachable and
        occupied uint8 ``(rows, cols)``, doorway_centres_xy ``(N, 2)``); raises ValueError
        naming the problem."""
        if not isinstance(tree, dict):
            raise ValueError(f"ground truth must be a map, got {type(tree).__name__}")
        for key in ("spec", "reachable", "doorway_centres_xy"):
            if key not in tree:
                raise ValueError(f"ground truth lacks {key!r}")
        try:
            spec = GridSpec.from_dict(tree["spec"])
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"ground truth spec is malformed: {exc!r}") from exc
        return cls.of(spec, tree["reachable"], tree["doorway_centres_xy"], tree.get("occupied"))

    @classmethod
    def of(cls, spec: GridSpec, reachable: Any, doorway_centres_xy: Any,
           occupied: Any = None) -> GroundTruth:
        grids = {"reachable": reachable, "occupied": occupied}
        for name, grid in grids.items():
            if grid is not None and np.shape(grid) != tuple(spec.shape):
                raise ValueError(f"{name} has shape {np.shape(grid)}, "
                                 f"the spec says {tuple(spec.shape)}")
        doors = np.asarray(doorway_centres_xy, dtype=np.float64).reshape(-1, 2)
        if not np.isfinite(doors).all():
            raise ValueError("doorway centres hold NaN or infinity")
        occ = np.asarray(occupied).astype(bool) if occupied is not None else None
        return cls(spec, np.asarray(reachable).astype(bool), doors, occ)

    @functools.cached_property
    def reachable_cells(self) -> int:
        """Counted once: the metrics ask for it on every map."""
        return int(np.count_nonzero(self.reachable))


# ---------------------------------------------------------------------------- pure functions
def reachable_lookup(gt: GroundTruth, map_spec: GridSpec) -> np.ndarray:
    """Flat index into a map of ``map_spec`` of the cell holding each reachable ground-truth cell
    centre; ``(n_reachable,)`` int64, -1 where the centre lies outside the map grid."""
    rc = np.argwhere(gt.reachable)
    centres = gt.spec.cell_to_world(rc)
    mrc = map_spec.world_to_cell(centres)
    inside = map_spec.inside(mrc)
    flat = mrc[:, 0] * map_spec.cols + mrc[:, 1]
    return np.where(inside, flat, -1).astype(np.int64)


def covered_cells(occupancy: np.ndarray, lookup: np.ndarray, free_threshold: int) -> int:
    """Reachable cells whose map cell is known free: ``occupancy`` int8 ``(rows, cols)`` ROS values,
    ``lookup`` from :func:`reachable_lookup` for this map's spec."""
    return count_free(occupancy, inside_cells(lookup), free_threshold)


def inside_cells(lookup: np.ndarray) -> np.ndarray:
    """The flat map indices of a :func:`reachable_lookup` that lie inside the map, ascending
    ``(m,)`` intp: what :func:`count_free` gathers (in memory order, the cheapest)."""
    return np.sort(lookup[lookup >= 0]).astype(np.intp)


def count_free(occupancy: np.ndarray, cells: np.ndarray, free_threshold: int) -> int:
    """How many of the flat map indices ``cells`` (:func:`inside_cells`) hold a known-free
    value ``0 .. free_threshold`` in ``occupancy`` ``(rows, cols)`` (int8 ROS values)."""
    vals = np.asarray(occupancy).reshape(-1).take(cells)
    if vals.dtype == np.int8 and 0 <= free_threshold < 128:
        # As uint8 the negative values (unknown: -1) are 128 and up, above any threshold: one
        # comparison instead of two and their conjunction.
        return int(np.count_nonzero(vals.view(np.uint8) <= free_threshold))
    return int(np.count_nonzero((vals >= 0) & (vals <= free_threshold)))


def wire_active_cells(grid: np.ndarray, scale: float, epsilon: float) -> int:
    """Cells of a semantic wire grid ``(rows, cols)`` of levels whose support ``level * scale``
    (float64) exceeds ``epsilon``.

    For a uint8 grid the test is made once per level (256 of them, the same float64 products
    as per cell, so the same answers), and the cells are counted by level: as those at or
    above the first active level when every level from it up is active (any positive scale),
    by a histogram of the levels otherwise. One comparison per cell instead of a conversion, a
    product and a comparison.
    """
    g = np.asarray(grid)
    if g.dtype != np.uint8:
        return int(np.count_nonzero(g.astype(np.float64) * scale > epsilon))
    active = np.arange(256, dtype=np.float64) * scale > epsilon  # (256,) bool per level
    first = int(np.argmax(active)) if active.any() else 256
    if active[first:].all():
        return int(np.count_nonzero(g >= first)) if first < 256 else 0
    return int(np.bincount(g.reshape(-1), minlength=256)[active].sum())


def time_to_coverage(t_s: np.ndarray, coverage: np.ndarray, threshold: float) -> float | None:
    """First sim time at which ``coverage`` (n,) sampled at ``t_s`` (n,) reaches ``threshold``.

    Rule: with ``i`` the first sample at or above the threshold, the time is interpolated
    linearly between sample ``i - 1`` (below) and sample ``i``; it is ``t_s[0]`` when the first
    sample already reaches it, and ``None`` when no sample does.
    """
    t = np.asarray(t_s, dtype=np.float64)
    c = np.asarray(coverage, dtype=np.float64)
    if t.shape != c.shape or t.ndim != 1:
        raise ValueError(f"t_s {t.shape} and coverage {c.shape} must be equal 1-D shapes")
    hit = np.flatnonzero(c >= threshold)
    if hit.size == 0:
        return None
    i = int(hit[0])
    if i == 0:
        return float(t[0])
    frac = (threshold - c[i - 1]) / (c[i] - c[i - 1])
    return float(t[i - 1] + frac * (t[i] - t[i - 1]))


def path_length(xy_m: np.ndarray) -> float:
    """Sum of Euclidean steps along ``(n, 2)`` positions in metres (0 for fewer than two)."""
    xy = np.asarray(xy_m, dtype=np.float64).reshape(-1, 2)
    if len(xy) < 2:
        return 0.0
    return float(np.hypot(*np.diff(xy, axis=0).T).sum())


@dataclass(frozen=True)
class AnchorMatch:
    """Active anchors matched to true doorways: ``pairs`` (m, 2) int64 (anchor, doorway)."""

    matched: int
    anchors: int
    doorways: int
    pairs: np.ndarray

    @property
    def precision(self) -> float | None:
        return self.matched / self.anchors if self.anchors else None

    @property
    def recall(self) -> float | None:
        return self.matched / self.doorways if self.doorways else None


def match_anchors(anchors_xy: np.ndarray, doorways_xy: np.ndarray, radius_m: float) -> AnchorMatch:
    """One-to-one matching of anchors ``(K, 2)`` to doorway centres ``(N, 2)`` (metres).

    An optimal assignment (Hungarian, ``scipy.optimize.linear_sum_assignment``) over distances,
    where pairs farther than ``radius_m`` cost more than any set of feasible pairs could: it
    maximises the number of matches within the radius, then minimises their total distance.
    Each anchor and each doorway is matched at most once.
    """
    a = np.asarray(anchors_xy, dtype=np.float64).reshape(-1, 2)
    d = np.asarray(doorways_xy, dtype=np.float64).reshape(-1, 2)
    empty = np.zeros((0, 2), np.int64)
    if len(a) == 0 or len(d) == 0:
        return AnchorMatch(0, len(a), len(d), empty)
    dist = np.hypot(a[:, None, 0] - d[None, :, 0], a[:, None, 1] - d[None, :, 1])
    ok = dist <= radius_m
    big = radius_m * (min(len(a), len(d)) + 1) + 1.0
    rows, cols = linear_sum_assignment(np.where(ok, dist, big))
    keep = ok[rows, cols]
    pairs = np.stack([rows[keep], cols[keep]], axis=1).astype(np.int64)
    return AnchorMatch(int(keep.sum()), len(a), len(d), pairs)


# ---------------------------------------------------------------------------- the episode
class _Series:
    """Rows of one topic's per-tick record, in arrival order, first message per tick only."""

    def __init__(self) -> None:
        self.ticks: list[int] = []
        self.rows: list[tuple] = []
        self.last_tick = -1

    def add(self, tick: int, row: tuple) -> bool:
        if tick <= self.last_tick:
            return False
        self.last_tick = tick
        self.ticks.append(tick)
        self.rows.append(row)
        return True

    def upto(self, final_tick: int | None) -> list[tuple]:
        if final_tick is None:
            return self.rows
        n = int(np.searchsorted(np.asarray(self.ticks, np.int64), final_tick, side="right"))
        return self.rows[:n]

    def ticks_upto(self, final_tick: int | None) -> list[int]:
        return self.ticks[: len(self.upto(final_tick))]


class EpisodeMetrics:
    """The metrics of one episode, updated per message (any order of topics, any lag).

    Feed it with :meth:`update` (decoded bus messages) or the ``on_*`` methods (plain values).
    A message whose tick is not after the last one of its topic is counted in ``stale`` and
    ignored, so a duplicate can never count twice.
    """

    def __init__(self, ground_truth: GroundTruth, params: MetricsParams | None = None,
                 semantic: SemanticParams | None = None, frontier: FrontierParams | None = None,
                 costmap: CostmapParams | None = None):
        """``semantic``, ``frontier``, ``costmap``: the episode's ``mapping.semantic``,
        ``scheduler.frontier`` and ``navigator.costmap`` (their defaults when None), whose
        thresholds the recount of the activation ratio, the coverage and the map accuracy
        use, so the metrics count as those services do (the navigator's occupied threshold
        is the one the stack reads obstacles off ``map/occupancy`` with, the scheduler's
        included)."""
        self.gt = ground_truth
        self.params = params if params is not None else MetricsParams()
        self.active_threshold = (semantic or SemanticParams()).active_threshold
        self.free_threshold = (frontier or FrontierParams()).free_threshold
        self.occupied_threshold = (costmap or CostmapParams()).occupied_threshold
        self._lookup_spec: GridSpec | None = None
        self._cells = np.zeros(0, np.intp)  # inside_cells of the last map spec
        self._truth: tuple[np.ndarray, np.ndarray] | None = None  # walls of the last map spec
        self.messages: Counter[str] = Counter()
        self.stale: Counter[str] = Counter()
        self._frames = _Series()  # (t, x, y, collisions, degraded, yaw, odom x, y, yaw)
        self._coverage = _Series()  # (t, covered cells)
        self._map = _Series()  # (occupied, near truth, walls seen, mapped): ma.MapCounts
        self._slam = _Series()  # (x, y, yaw) of the estimate
        self._semantic = _Series()  # (active ratio, wire ratio, active cells, cells, updates)
        self._observations = _Series()  # (count,)
        self._anchors = _Series()  # (matched, anchors, doorways)
        self._nav = _Series()  # (succeeded, aborted, canceled)
        self._goals = _Series()  # (goal id or -1, switch reason or "")
        self._camera_ticks: set[int] = set()
        self._path_m, self._path_n = 0.0, 1  # running(): the path over the first _path_n frames

    # ------------------------------------------------------------------ feeding
    def update(self, topic: str, msg: Any) -> None:
        """Feed one decoded message of ``topic`` (a :mod:`shared.messages` type)."""
        self.messages[topic] += 1
        h = msg.header
        if topic == "sim/frame":
            ok = self.on_frame(h.tick, h.sim_time_s, msg.pose_xyyaw, msg.collisions, msg.degraded,
                               msg.camera_tick, msg.odom_xyyaw)
        elif topic == "slam/pose":
            ok = self.on_slam_pose(h.tick, msg.pose_xyyaw)
        elif topic == "map/occupancy":
            spec = GridSpec.of(msg)
            ok = self.on_occupancy(h.tick, h.sim_time_s, msg.grid, spec)
        elif topic == "map/semantic":
            ok = self.on_semantic(h.tick, msg.active_cells, msg.updates, msg.grid, msg.scale)
        elif topic == "perception/observations":
            ok = self.on_observations(h.tick, len(msg.points_xy), msg.camera_tick)
        elif topic == "anchors/state":
            ok = self.on_anchors(h.tick, msg.p_xy, msg.active)
        elif topic == "nav/status":
            ok = self.on_nav_status(h.tick, msg.succeeded_total, msg.aborted_total,
                                    msg.canceled_total)
        elif topic == "scheduler/goal":
            ok = self.on_goal(h.tick, msg.state, msg.goal_id, msg.reason)
        else:
            return
        if not ok:
            self.stale[topic] += 1

    def on_frame(self, tick: int, sim_time_s: float, pose_xyyaw: np.ndarray, collisions: int,
                 degraded: bool, camera_tick: bool, odom_xyyaw: np.ndarray | None = None) -> bool:
        """One ``sim/frame``: true pose and odometry ``(3,)`` each (x m, y m, yaw rad; no
        odometry metrics over frames without it), cumulative collisions."""
        p = np.asarray(pose_xyyaw, dtype=np.float64)
        o = np.full(3, np.nan) if odom_xyyaw is None else np.asarray(odom_xyyaw, np.float64)
        ok = self._frames.add(tick, (float(sim_time_s), float(p[0]), float(p[1]), int(collisions),
                                     bool(degraded), float(p[2]), *map(float, o)))
        if ok and camera_tick:
            self._camera_ticks.add(tick)
        return ok

    def on_slam_pose(self, tick: int, pose_xyyaw: np.ndarray) -> bool:
        """One ``slam/pose``: the estimated pose ``(3,)`` (x m, y m, yaw rad) in the map frame,
        which is the world frame (:mod:`services.recorder.localization`)."""
        return self._slam.add(tick, tuple(map(float, np.asarray(pose_xyyaw, np.float64))))

    def on_occupancy(self, tick: int, sim_time_s: float, grid: np.ndarray, spec: GridSpec) -> bool:
        """One ``map/occupancy``: int8 ``(rows, cols)`` ROS values placed by ``spec``."""
        g = np.asarray(grid)
        if g.shape != tuple(spec.shape):
            raise ValueError(f"occupancy grid has shape {g.shape}, "
                             f"its spec says {tuple(spec.shape)}")
        if spec != self._lookup_spec:
            self._cells = inside_cells(reachable_lookup(self.gt, spec))
            if self.gt.occupied is not None:
                walls = ma.truth_on_grid(self.gt.occupied, self.gt.spec, spec)
                self._truth = walls, ma.within_one_cell(walls)
            self._lookup_spec = spec
        covered = count_free(g, self._cells, self.free_threshold)
        ok = self._coverage.add(tick, (float(sim_time_s), covered))
        if ok and self._truth is not None:
            c = ma.map_counts(g, *self._truth, self.occupied_threshold)
            self._map.add(tick, (c.occupied, c.near_truth, c.seen, c.mapped))
        return ok

    def on_semantic(self, tick: int, active_cells: int, updates: int, grid: np.ndarray,
                    scale: float) -> bool:
        """One ``map/semantic``: the mapping's active-cell count, its update count, and the
        uint8 ``(rows, cols)`` wire grid of support levels (support = level * scale)."""
        g = np.asarray(grid)
        cells = int(g.size)
        wire = wire_active_cells(g, scale, self.active_threshold)
        ratio = active_cells / cells if cells else 0.0
        return self._semantic.add(tick, (ratio, wire / cells if cells else 0.0, int(active_cells),
                                         cells, int(updates)))

    def on_observations(self, tick: int, count: int, camera_tick: bool) -> bool:
        """One ``perception/observations``: how many verified observations it carries."""
        ok = self._observations.add(tick, (int(count),))
        if ok and camera_tick:
            self._camera_ticks.add(tick)
        return ok

    def on_anchors(self, tick: int, p_xy: np.ndarray, active: np.ndarray) -> bool:
        """One ``anchors/state``: positions ``(K, 2)`` metres and the active mask ``(K,)``."""
        p = np.asarray(p_xy, dtype=np.float64).reshape(-1, 2)
        act = np.asarray(active, dtype=bool).reshape(-1)
        if len(act) != len(p):
            raise ValueError(f"anchors: {len(p)} positions but {len(act)} active flags")
        m = match_anchors(p[act], self.gt.doorway_centres_xy, self.params.anchor_match_radius_m)
        return self._anchors.add(tick, (m.matched, m.anchors, m.doorways))

    def on_nav_status(self, tick: int, succeeded_total: int, aborted_total: int,
                      canceled_total: int) -> bool:
        """One ``nav/status``: the navigator's cumulative goal outcome totals."""
        return self._nav.add(tick, (int(succeeded_total), int(aborted_total), int(canceled_total)))

    def on_goal(self, tick: int, state: str, goal_id: int, reason: str = "") -> bool:
        """One ``scheduler/goal``: its state, goal id and reason."""
        switch = switch_reason(str(reason)) or ""
        return self._goals.add(tick, (int(goal_id) if state == "goal" else -1, switch))

    # ------------------------------------------------------------------ results
    @property
    def last_frame_tick(self) -> int:
        return self._frames.last_tick

    def curve(self, final_tick: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """The coverage curve: sim time ``(n,)`` s and coverage ``(n,)`` in [0, 1], float64."""
        rows = self._coverage.upto(final_tick)
        n = self.gt.reachable_cells
        t = np.array([r[0] for r in rows], dtype=np.float64)
        c = np.array([r[1] for r in rows], dtype=np.float64) / n if n else np.zeros(len(rows))
        return t, c

    def final(self, end_reason: str = "", final_tick: int | None = None) -> dict:
        """Every metric (see the module docstring) over ticks up to ``final_tick`` (all by
        default), JSON-ready and deterministic."""
        frames = self._frames.upto(final_tick)
        t, c = self.curve(final_tick)
        cov_rows = self._coverage.upto(final_tick)
        sem = self._semantic.upto(final_tick)
        nav = self._nav.upto(final_tick)
        anchors = self._anchors.upto(final_tick)
        anchor_ticks = self._anchors.ticks_upto(final_tick)
        cam = [a for a, k in zip(anchors, anchor_ticks) if k in self._camera_ticks]
        prec = [m / n for m, n, _ in cam if n]
        rec = [m / d for m, _, d in cam if d]
        last_a = anchors[-1] if anchors else (0, 0, len(self.gt.doorway_centres_xy))
        goal_rows = self._goals.upto(final_tick)
        goals = {g[0] for g in goal_rows if g[0] >= 0}
        switches = dict.fromkeys(SWITCH_REASONS, 0)
        seen: set[int] = set()
        for gid, why in goal_rows:
            if gid >= 0 and gid not in seen:
                seen.add(gid)
                if why:
                    switches[why] += 1
        cell_area = self.gt.spec.resolution_m**2
        n_reach = self.gt.reachable_cells
        best = max(sem, key=lambda r: r[0]) if sem else None
        xy = np.array([(f[1], f[2]) for f in frames], dtype=np.float64).reshape(-1, 2)
        out: dict[str, Any] = {
            "schema": METRICS_SCHEMA,
            "end_reason": end_reason,
            "normal_termination": end_reason in NORMAL_END_REASONS,
            "final_tick": self._frames.ticks_upto(final_tick)[-1] if frames else -1,
            "sim_time_s": frames[-1][0] if frames else 0.0,
            "ticks": len(frames),
            "reachable_cells": n_reach,
            "reachable_area_m2": n_reach * cell_area,
            "coverage_final": float(c[-1]) if len(c) else 0.0,
            "covered_area_m2": cov_rows[-1][1] * cell_area if cov_rows else 0.0,
        }
        for th in self.params.coverage_thresholds:
            out[threshold_key(th)] = time_to_coverage(t, c, th)
        out.update({
            "path_length_m": path_length(xy),
            "goals_issued": len(goals),
            "goals_succeeded": nav[-1][0] if nav else 0,
            "goals_aborted": nav[-1][1] if nav else 0,
            "goals_canceled": nav[-1][2] if nav else 0,
            "goal_switches": switches,
            "completed_goals": nav[-1][0] if nav else 0,
            "collisions": frames[-1][3] if frames else 0,
            "degraded_ticks": sum(1 for f in frames if f[4]),
            "activation_ratio": best[0] if best else 0.0,
            "activation_ratio_wire": max(r[1] for r in sem) if sem else 0.0,
            "max_active_cells": best[2] if best else 0,
            "semantic_grid_cells": best[3] if best else (sem[-1][3] if sem else 0),
            "verified_observations": sum(o[0] for o in self._observations.upto(final_tick)),
            "semantic_updates": sum(r[4] for r in sem),
            "doorways": int(len(self.gt.doorway_centres_xy)),
            "anchors_active_final": last_a[1],
            "anchors_matched_final": last_a[0],
            "anchor_precision_final": last_a[0] / last_a[1] if last_a[1] else None,
            "anchor_recall_final": last_a[0] / last_a[2] if last_a[2] else None,
            "anchor_precision_mean": _mean(prec),
            "anchor_recall_mean": _mean(rec),
            "camera_ticks": sum(1 for k in self._camera_ticks
                                if final_tick is None or k <= final_tick),
        })
        out.update(self._localization(final_tick))
        maps = self._map.upto(final_tick)
        counts = ma.MapCounts(*maps[-1]) if maps else None
        precision, recall = counts.shares() if counts else (None, None)
        out.update({
            "map_precision": precision,
            "map_recall": recall,
            "map_occupied_cells": counts.occupied if counts else None,
            "map_walls_seen": counts.seen if counts else None,
        })
        return out

    def _localization(self, final_tick: int | None) -> dict:
        """The trajectory errors (:mod:`services.recorder.localization`) of the SLAM estimate
        (``None`` without one) and of the odometry against the truth, over the frames up to
        ``final_tick`` that have the estimate (the odometry)."""
        d = self.params.rpe_distance_m
        ticks = np.asarray(self._frames.ticks_upto(final_tick), np.int64)
        f = np.array(self._frames.upto(final_tick), np.float64).reshape(-1, 9)
        truth, odom = f[:, [1, 2, 5]], f[:, 6:9]
        has_odom = np.isfinite(odom).all(axis=1)
        out = {f"odom_{k}": v for k, v in
               loc.trajectory_errors(odom[has_odom], truth[has_odom], d).items()}
        slam = np.array(self._slam.upto(final_tick), np.float64).reshape(-1, 3)
        both, fi, si = np.intersect1d(ticks, np.asarray(self._slam.ticks_upto(final_tick), np.int64),
                                      assume_unique=True, return_indices=True)
        out["slam_ticks"] = int(len(both))
        out.update(loc.trajectory_errors(slam[si], truth[fi], d))
        return out

    def running(self) -> dict:
        """The latest values, at a cost that does not grow with the episode (for the live plots
        of ``/doorway/metrics``; :meth:`final` recomputes everything): coverage of the last map,
        the path length so far (summed as frames arrive, so it may differ from
        ``path_length_m`` in the last digits), the last frame's collisions, the last
        ``nav/status`` totals, the last semantic activation ratio and matched anchors."""
        frames = self._frames.rows
        for f0, f1 in zip(frames[self._path_n - 1:], frames[self._path_n:]):
            self._path_m += math.hypot(f1[1] - f0[1], f1[2] - f0[2])
        self._path_n = max(len(frames), 1)
        n = self.gt.reachable_cells
        cov, sem, nav, anc = (s.rows[-1] if s.rows else None for s in
                              (self._coverage, self._semantic, self._nav, self._anchors))
        return {
            "tick": self._frames.last_tick,
            "coverage": cov[1] / n if cov and n else 0.0,
            "path_length_m": self._path_m,
            "collisions": frames[-1][3] if frames else 0,
            "goals_succeeded": nav[0] if nav else 0,
            "goals_aborted": nav[1] if nav else 0,
            "activation_ratio": sem[0] if sem else 0.0,
            "anchors_matched": anc[0] if anc else 0,
        }

    def live(self) -> dict:
        """A compact subset of :meth:`final` for ``status`` and progress bars."""
        f = self.final()
        keys = ("ticks", "sim_time_s", "coverage_final", "path_length_m", "goals_succeeded",
                "goals_aborted", "collisions", "degraded_ticks", "activation_ratio",
                "anchors_active_final", "anchor_precision_final", "anchor_recall_final")
        out = {k: f[k] for k in keys}
        for th in self.params.coverage_thresholds:
            out[threshold_key(th)] = f[threshold_key(th)]
        return out


def _mean(values: list[float]) -> float | None:
    return math.fsum(values) / len(values) if values else None


def lost_ticks(metrics: dict, sim: dict | None) -> int:
    """Frames the sim stepped (``sim``: its status' ``tick`` at the end) that the log lacks:
    what a killed recorder had not written (docs/architecture.md "Restarts"); 0 without the
    sim's count."""
    tick = sim.get("tick") if sim is not None else None
    if not isinstance(tick, int) or isinstance(tick, bool) or tick < 0:
        return 0
    return max(0, tick + 1 - metrics["ticks"])


def log_gaps(metrics: dict, sim: dict | None, max_lost: int = 0) -> list[str]:
    """Where the recorded frames disagree with the sim's own count (``sim``: its status'
    ``tick`` and ``degraded_ticks`` at the end), one line each: more than ``max_lost`` frames
    missing from the log (:func:`lost_ticks`), frames past the sim's last tick, or degraded
    ticks that neither the log nor its missing frames account for."""
    if sim is None:
        return []
    gaps = []
    tick = sim.get("tick")
    lost = lost_ticks(metrics, sim)
    if isinstance(tick, int) and tick >= 0:
        if metrics["final_tick"] > tick or metrics["ticks"] > tick + 1:
            gaps.append(f"the log holds {metrics['ticks']} frames up to tick "
                        f"{metrics['final_tick']}; the sim stepped ticks 0..{tick}")
        elif lost > max_lost:
            gaps.append(f"the log holds {metrics['ticks']} frames up to tick {metrics['final_tick']}; "
                        f"the sim stepped ticks 0..{tick}: {lost} lost, above run.max_lost_ticks "
                        f"{max_lost}")
    degraded = sim.get("degraded_ticks")
    logged = metrics["degraded_ticks"]
    if isinstance(degraded, int) and not logged <= degraded <= logged + lost:
        gaps.append(f"the sim counted {degraded} degraded ticks, the log {logged}"
                    + (f" and {lost} frames are lost" if lost else ""))
    return gaps


def episode_problems(metrics: dict, missing: dict, gaps: list[str], max_degraded: int) -> list[str]:
    """Why an episode is not a clean run, one line each (empty when it is): it did not end by
    its window or "done", a stage never reached the final tick, the log disagrees with the
    sim's counts (``gaps``, :func:`log_gaps`), or more than ``max_degraded`` ticks were
    degraded."""
    problems = []
    if not metrics["normal_termination"]:
        problems.append(f"ended by {metrics['end_reason'] or 'nothing'}, not by its window or done")
    if missing:
        problems.append("never reached the final tick: " + ", ".join(
            f"{t} (last {k})" for t, k in sorted(missing.items())))
    problems += gaps
    if metrics["degraded_ticks"] > max_degraded:
        problems.append(f"{metrics['degraded_ticks']} degraded ticks, above run.max_degraded_ticks "
                        f"{max_degraded}")
    return problems
