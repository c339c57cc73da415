"""Planar SLAM from lidar scans and wheel odometry: the state behind the SLAM service.

Each scan is matched against the local map (the end points of the last few keyframes, at their
optimised poses) from the odometry's prediction, which gives the robot's pose in the map frame
(:mod:`services.slam.scan_matcher`). A scan taken far enough from the last keyframe becomes a
keyframe: a node of the pose graph (:mod:`services.slam.pose_graph`), linked to the previous
one by the scan-matched motion (the sequential edges of Karto and slam_toolbox). A new keyframe
near an old one that lies far back along the trajectory is matched against that one's
neighbourhood with a wide window; a match scoring above the threshold is a loop closure, and
the graph is re-solved. The estimate then continues from the newest keyframe's optimised pose,
and the local map is rebuilt from the optimised poses.

Why the gate. A match that scores well is not yet a true closure: where a place repeats (a
corridor of equal doors, two furnished alike rooms) the loop matcher's wide window holds more
than one good peak, and the score alone, slam_toolbox's rule
(``loop_match_minimum_response_fine``), takes whichever is best. One such closure bent a house
replay 0.87 m off. So a candidate is also measured against what the graph already knows: the
relative pose the graph predicts between the two keyframes, under the covariance of the chain
of links between them (:func:`chain_covariance`, first-order propagation of the links' noise)
plus a closure's own; a match whose squared Mahalanobis distance from the prediction passes a
chi-square bound (``loop_gate_chi2``) is refused and counted (:attr:`Slam.rejected_closures`).
This is the individual-compatibility test of data association (the innovation gate of a
Kalman filter): cheap (one 3 x 3 solve, no second search), and it leaves a true closure of a
drift that the chain allows. It is conservative where the chain is long (the links' noise adds
up, the gate opens), which is where a robust kernel in the graph (``graph.loop_kernel``) is the
second line. The alternatives weighed: an ambiguity test (best against second-best distinct
peak of the window) needs a second branch-and-bound search per candidate and refuses true
closures in any corridor; checking several closures for mutual consistency delays every
closure by the ones it waits for.

Why a closure's noise has its match's shape. A scan along a corridor fixes the robot across
the corridor and hardly along it: the match's covariance (the refinement's, from the end
points' residuals) is long along the corridor. Its scale is not to be trusted (a millimetre
where the match is good, some millimetres along a corridor, against the centimetres a closure
errs by), but its shape is. With one round noise of ``loop_sigma_xy_m`` (3 cm), two closures in
a corridor of an unseen house (house 1002), matched 6.5 and 10 cm off along it at scores of
0.55, pulled the estimate 18 cm off. So the closure's x-y noise is the match's covariance
scaled until its best-constrained direction has ``loop_sigma_xy_m``, no direction above the
loop matcher's search window (``loop_matcher.linear_window_m``; :func:`closure_covariance`),
in the frame each use needs: the gate's in
the older keyframe's, the graph's in the newer's.

Why a closure's match must be refined. The search's best grid candidate and the
least-squares refinement from it agree on a well-defined match; where the refinement slides
further than two cells or rotation steps (or finds too few surfaces), the window held another
basin about as good, and the match is ambiguous. Such a match closed a long loop of an
unseen house (house 1005, keyframe 43 to 286, score 0.58) within the gate, which a long chain
opens wide, and bent the graph's keyframes from 1.1 to 7.8 cm RMSE (the map's precision fell
to 0.90). A few closures in a hundred are unrefined (1 of 322 on house 1002; 7 to 10 of about
290 fewer were accepted on houses 3 and 1007 once they were refused); ``loop_require_refined``
refuses them.

The map frame is the odometry frame at the first scan (``map -> odom`` starts as the identity),
so with a perfect odometry the two coincide. Everything is deterministic: no random draws, and
ties in the search fall to the first candidate.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from services.slam.likelihood_field import LikelihoodField
from services.slam.pose_graph import PoseGraph, PoseGraphParams
from services.slam.scan_matcher import MatcherParams, match_points
from services.slam.scan_points import check_scan, scan_points
from shared.grid import GridSpec
from shared.params import Params, param
from shared.se2 import between, compose, inverse, transform_points

# The stages of an update whose wall time Slam.last_timings_ms holds (for the bench).
TIMINGS = ("match_ms", "keyframe_ms", "closure_ms", "optimise_ms")
# A loop closure's prior carries the drift gathered around the loop: a window of 1 m and 0.35
# rad (slam_toolbox's coarse_search_angle_offset), coarser blocks so that the wider window
# costs few lookups, and no pull toward the prior.
LOOP_MATCHER = MatcherParams(linear_window_m=1.0, angular_window_rad=0.35, coarse_block_cells=8,
                             penalise=False, refine_prior=False)


@dataclass(frozen=True)
class SlamParams(Params):
    """Keyframes, local map and loop closures, with the matcher and the pose graph."""

    resolution_m: float = param(0.05, "cell size of the matching grids, in metres",
                                source="slam_toolbox resolution", gt=0, finite=True)
    # About a cell: the search moves in whole cells.
    likelihood_sigma_m: float = param(
        0.05, "standard deviation in metres of the likelihood field around each end point", gt=0)
    # Shorter than slam_toolbox's 0.5 m: a robot leaving the mapped part of a room matches
    # ever fewer end points against the local map until the next keyframe, and the keyframe
    # taken then carries what that weaker match got wrong (over the house replays, 0.3 m
    # halved the keyframes' yaw drift).
    keyframe_distance_m: float = param(0.3, "travel in metres since the last keyframe that makes "
                                       "a scan a keyframe", source="slam_toolbox "
                                       "minimum_travel_distance (0.5), shortened", gt=0,
                                       finite=True)
    keyframe_angle_rad: float = param(
        0.5, "rotation in radians since the last keyframe that makes a scan a keyframe",
        source="slam_toolbox minimum_travel_heading", gt=0, le=math.pi)
    local_map_keyframes: int = param(10, "keyframes, newest first, whose end points make the "
                                     "local map", source="slam_toolbox scan_buffer_size",
                                     integer=True, ge=1)
    min_match_score: float = param(
        0.1, "a scan whose match scores below this (mean likelihood, 0..1) keeps the odometry's "
        "prediction", source="slam_toolbox link_match_minimum_response_fine", ge=0, le=1)
    loop_closing: bool = param(True, "look for loop closures at each keyframe")
    loop_search_radius_m: float = param(3.0, "a keyframe within this distance in metres of the "
                                        "new one is a loop candidate", source="slam_toolbox "
                                        "loop_search_maximum_distance", gt=0)
    # Beyond the local map's reach (10 keyframes of 0.5 m), which matches it anyway.
    loop_min_travel_m: float = param(
        6.0, "a loop candidate lies at least this far back along the trajectory, in metres", gt=0)
    loop_chain_keyframes: int = param(
        4, "keyframes on each side of the candidate whose end points join its submap",
        source="slam_toolbox loop_match_minimum_chain_size (10 in all)", integer=True, ge=0)
    loop_min_score: float = param(0.5, "a loop closure's match must score at least this (mean "
                                  "likelihood, 0..1)", source="slam_toolbox "
                                  "loop_match_minimum_response_fine (0.45)", gt=0, le=1)
    loop_gate: bool = param(
        True, "refuse a loop closure whose match disagrees with the graph's prediction of the "
        "relative pose by more than the chain of links between them allows (the Mahalanobis "
        "gate, loop_gate_chi2)")
    loop_shape_from_match: bool = param(
        True, "a loop closure's x-y noise takes the shape of its match's covariance (long along "
        "a corridor), scaled so that its best-constrained direction has graph.loop_sigma_xy_m "
        "(off: round, graph.loop_sigma_xy_m every way)",
        source="doorway-explorer (docs/architecture.md Localization (SLAM))")
    loop_require_refined: bool = param(
        True, "refuse a loop closure whose match the least-squares refinement did not confirm "
        "(it slid more than two cells or rotation steps off the search's best candidate, or "
        "found too few surfaces): the window held another basin as good (with "
        "loop_matcher.refine on)",
        source="doorway-explorer (docs/architecture.md Localization (SLAM))")
    loop_gate_chi2: float = param(
        11.34, "largest squared Mahalanobis distance of a loop closure's match from the graph's "
        "predicted relative pose, under the covariance of the links between them and of a "
        "closure (chi-square, 3 degrees of freedom: 11.34 passes 99 % of true closures)",
        source="chi-square quantile", gt=0, finite=True)
    matcher: MatcherParams = param(MatcherParams(), "the scan matcher of every scan against the local map")
    loop_matcher: MatcherParams = param(
        LOOP_MATCHER, "the scan matcher verifying a loop closure: a window as wide as the drift "
        "a loop can gather (the rotation's as slam_toolbox's coarse_search_angle_offset), "
        "coarse blocks of 8 cells to match, and no penalty nor prior in the refinement: the prior "
        "carries the drift")
    graph: PoseGraphParams = param(PoseGraphParams(), "the pose graph's noise and solver")


@dataclass(frozen=True)
class SlamEstimate:
    """What one scan gives.

    ``pose_xyyaw`` ``(3,)`` float64: the robot in the map frame (m, m, rad);
    ``map_to_odom_xyyaw`` ``(3,)`` float64: the odometry frame in the map frame, so that
    ``compose(map_to_odom, odom) == pose`` (the ``map -> odom`` transform of REP 105);
    ``score``: the scan's match score, 0..1 (below ``min_match_score`` the odometry's
    prediction was kept);
    ``keyframe``: the scan became keyframe number ``keyframe_index`` (-1: it did not);
    ``loop_closed``: that keyframe closed a loop;
    ``anchor_index``, ``anchor_xyyaw`` ``(3,)``: the newest keyframe, which the estimate goes
    on from, and its pose when it was made (what a map drawn per keyframe hangs the scan from,
    :mod:`services.mapping.submaps`).
    """

    pose_xyyaw: np.ndarray
    map_to_odom_xyyaw: np.ndarray
    score: float
    keyframe_index: int
    loop_closed: bool
    anchor_index: int
    anchor_xyyaw: np.ndarray

    @property
    def keyframe(self) -> bool:
        return self.keyframe_index >= 0


@dataclass(frozen=True)
class Keyframes:
    """The keyframes, to rebuild a map from: ``poses_xyyaw`` ``(K, 3)`` float64 optimised
    poses in the map frame, ``ranges`` ``(K, B)`` float32 their scans as received,
    ``scan_index`` ``(K,)`` int64 which update (0-based) each came from."""

    poses_xyyaw: np.ndarray
    ranges: np.ndarray
    scan_index: np.ndarray


def chain_covariance(chain_xyyaw: np.ndarray, link_variance: np.ndarray) -> np.ndarray:
    """``(3, 3)`` float64 covariance (m^2, rad^2) of the last of the poses ``chain_xyyaw``
    ``(n, 3)`` (all in the frame of the first, which is the identity) that chains their
    ``n - 1`` links, each with independent noise of variance ``link_variance`` ``(3,)`` in
    the frame of the pose it leads to (as GTSAM's ``BetweenFactorPose2`` has it).

    First order: link k's error ``d`` moves the end pose by ``R(yaw_k) d_xy + d_yaw J (p_end -
    p_k)`` and turns it by ``d_yaw`` (``J`` the quarter turn), so the covariance is the sum of
    ``A_k diag(link_variance) A_k^T``; one einsum over the chain, no loop."""
    c = np.asarray(chain_xyyaw, dtype=np.float64)[1:]
    if not len(c):
        return np.zeros((3, 3))
    lever = c[-1, :2] - c[:, :2]
    a = np.zeros((len(c), 3, 3))
    cos, sin = np.cos(c[:, 2]), np.sin(c[:, 2])
    a[:, 0, 0], a[:, 0, 1], a[:, 1, 0], a[:, 1, 1] = cos, -sin, sin, cos
    a[:, 0, 2], a[:, 1, 2], a[:, 2, 2] = -lever[:, 1], lever[:, 0], 1.0
    return np.einsum("kij,j,klj->il", a, np.asarray(link_variance, dtype=np.float64), a)


def closure_covariance(match_covariance: np.ndarray, sigma_xy_m: float, sigma_yaw_rad: float,
                       sigma_max_m: float) -> np.ndarray:
    """``(3, 3)`` float64 noise of a loop closure (m^2, rad^2; the frame of
    ``match_covariance``, the closing match's ``(3, 3)`` covariance): its x-y block has the
    shape of the match's, scaled so that the least variance is ``sigma_xy_m^2``, each capped
    at ``sigma_max_m^2``; the yaw's variance is ``sigma_yaw_rad^2``, with no cross terms (the
    module docstring). A match covariance that is not finite or not positive gives the round
    noise ``diag(sigma_xy_m^2, sigma_xy_m^2, sigma_yaw_rad^2)``."""
    out = np.diag([sigma_xy_m ** 2, sigma_xy_m ** 2, sigma_yaw_rad ** 2])
    m = np.asarray(match_covariance, dtype=np.float64)
    if m.shape != (3, 3) or not np.all(np.isfinite(m)):
        return out
    vals, vecs = np.linalg.eigh(0.5 * (m[:2, :2] + m[:2, :2].T))
    if not vals[0] > 0.0:
        return out
    ratio = np.minimum(vals / vals[0], (sigma_max_m / sigma_xy_m) ** 2)
    out[:2, :2] = (vecs * (sigma_xy_m ** 2 * np.maximum(ratio, 1.0))) @ vecs.T
    return out


def rotated_covariance(covariance: np.ndarray, yaw_rad: float) -> np.ndarray:
    """``(3, 3)`` ``covariance`` (m^2, rad^2) of a world-frame pose error seen in the frame of
    a pose at heading ``yaw_rad``: ``A^T C A``, ``A`` the rotation by ``yaw_rad`` on x-y."""
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    a = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return a.T @ np.asarray(covariance, dtype=np.float64) @ a


class Slam:
    """The SLAM state for a lidar whose beam i points at ``angles_rad[i]`` (``(B,)``, scanner
    frame; the scanner at the robot's centre) and reads ``[range_min_m, range_max_m)``."""

    def __init__(self, angles_rad: np.ndarray, range_min_m: float, range_max_m: float,
                 params: SlamParams | None = None) -> None:
        a = np.asarray(angles_rad, dtype=np.float64)
        check_scan(np.zeros_like(a), a)
        scan_points(np.zeros_like(a), a, range_min_m, range_max_m)  # checks the range limits
        self.angles_rad = a.copy()
        self.range_min_m = float(range_min_m)
        self.range_max_m = float(range_max_m)
        self.params = params or SlamParams()
        self._graph = PoseGraph(self.params.graph)
        self._points: list[np.ndarray] = []  # per keyframe, (n, 2) float32 scanner frame
        self._ranges: list[np.ndarray] = []
        self._scan_index: list[int] = []
        self._travel_at: list[float] = []
        self._travel = 0.0
        self._scans = 0
        self._pose = np.zeros(3)
        self._anchor = np.zeros(3)
        self._odom = np.zeros(3)
        self._field: LikelihoodField | None = None
        self._rejected = 0
        # Wall-clock milliseconds of the last update's stages, for the bench; not an output.
        self.last_timings_ms: dict[str, float] = {}

    @property
    def closures(self) -> int:
        """Loop closures accepted so far."""
        return len(self._graph.loops)

    @property
    def rejected_closures(self) -> int:
        """Loop candidates matched and refused so far."""
        return self._rejected

    @property
    def pose_xyyaw(self) -> np.ndarray:
        """``(3,)`` float64 the latest pose estimate in the map frame."""
        return self._pose.copy()

    def update(self, scan_ranges: np.ndarray, odom_xyyaw: np.ndarray) -> SlamEstimate:
        """Take one scan (``(B,)`` float32 metres, REP 117 codes) and the odometry pose of the
        same instant (``(3,)`` float64 in the odometry frame); return the estimate."""
        odom = np.asarray(odom_xyyaw, dtype=np.float64)
        if odom.shape != (3,) or not np.all(np.isfinite(odom)):
            raise ValueError(f"odom_xyyaw must be 3 finite numbers, got {odom_xyyaw!r}")
        ranges = np.asarray(scan_ranges, dtype=np.float32)
        if ranges.shape != self.angles_rad.shape:
            raise ValueError(f"scan_ranges must have shape {self.angles_rad.shape}, got {ranges.shape}")
        points = scan_points(ranges, self.angles_rad, self.range_min_m, self.range_max_m)
        timings = dict.fromkeys(TIMINGS, 0.0)
        self.last_timings_ms = timings
        index = self._scans
        self._scans += 1

        if index == 0:
            self._pose = odom.copy()
            self._odom = odom
            t0 = time.perf_counter()
            key = self._add_keyframe(points, ranges, index, None)
            timings["keyframe_ms"] = 1e3 * (time.perf_counter() - t0)
            return self._estimate(odom, 0.0, key, False)

        prior = compose(self._pose, between(self._odom, odom))
        self._odom = odom
        t0 = time.perf_counter()
        match = match_points(self._field, points, prior, self.params.matcher)
        timings["match_ms"] = 1e3 * (time.perf_counter() - t0)
        pose = match.pose_xyyaw if match.score >= self.params.min_match_score else prior
        self._travel += float(np.hypot(*(pose[:2] - self._pose[:2])))
        self._pose = pose
        moved = between(self._anchor, pose)
        key, closed = -1, False
        if (math.hypot(moved[0], moved[1]) >= self.params.keyframe_distance_m
                or abs(moved[2]) >= self.params.keyframe_angle_rad):
            t0 = time.perf_counter()
            key = self._add_keyframe(points, ranges, index, moved)
            closed = self._close_loop(key, points)
            self._pose = self._graph.pose(key)
            self._anchor = self._pose.copy()
            self._field = self._local_map()
            timings["keyframe_ms"] = 1e3 * (time.perf_counter() - t0)
        return self._estimate(odom, match.score, key, closed)

    def predict(self, odom_xyyaw: np.ndarray) -> SlamEstimate:
        """The estimate of an instant without a scan (the lidar turns slower than the ticks):
        the last estimate carried by the odometry's motion since (``(3,)`` float64, odometry
        frame), which the next scan's match starts from; no keyframe, score 0. Before the first
        scan the map frame is the odometry frame (module docstring), so the estimate is the
        odometry's pose."""
        odom = np.asarray(odom_xyyaw, dtype=np.float64)
        if odom.shape != (3,) or not np.all(np.isfinite(odom)):
            raise ValueError(f"odom_xyyaw must be 3 finite numbers, got {odom_xyyaw!r}")
        self.last_timings_ms = dict.fromkeys(TIMINGS, 0.0)
        if self._scans == 0:
            return SlamEstimate(odom.copy(), np.zeros(3), 0.0, -1, False, -1, np.zeros(3))
        pose = compose(self._pose, between(self._odom, odom))
        self._travel += float(np.hypot(*(pose[:2] - self._pose[:2])))
        self._pose, self._odom = pose, odom
        return self._estimate(odom, 0.0, -1, False)

    def keyframe_poses(self) -> np.ndarray:
        """``(K, 3)`` float64 every keyframe's optimised pose (map frame), without the scans
        :meth:`keyframes` copies."""
        return self._graph.poses()

    def keyframes(self) -> Keyframes:
        """Every keyframe's optimised pose and scan."""
        beams = len(self.angles_rad)
        return Keyframes(self._graph.poses(),
                         np.array(self._ranges, dtype=np.float32).reshape(-1, beams),
                         np.array(self._scan_index, dtype=np.int64))

    def _estimate(self, odom: np.ndarray, score: float, key: int, closed: bool) -> SlamEstimate:
        return SlamEstimate(self._pose.copy(), compose(self._pose, inverse(odom)), float(score),
                            key, closed, len(self._points) - 1, self._anchor.copy())

    def _add_keyframe(self, points: np.ndarray, ranges: np.ndarray, index: int,
                      moved: np.ndarray | None) -> int:
        key = self._graph.add_keyframe(self._pose, moved)
        self._points.append(points.astype(np.float32))
        self._ranges.append(ranges.copy())
        self._scan_index.append(index)
        self._travel_at.append(self._travel)
        if key == 0:
            self._anchor = self._graph.pose(0)
            self._field = self._local_map()
        return key

    def _local_map(self) -> LikelihoodField:
        """The field of the newest keyframes' end points, around the current pose, wide
        enough for every scan until the next keyframe."""
        p = self.params
        first = max(0, len(self._points) - p.local_map_keyframes)
        half = self.range_max_m + p.matcher.linear_window_m + p.keyframe_distance_m + 2 * p.resolution_m
        return self._submap(range(first, len(self._points)), self._pose[:2], half)

    def _submap(self, keys: range | np.ndarray, centre_xy: np.ndarray, half_m: float) -> LikelihoodField:
        """The likelihood field of keyframes ``keys``' end points at their optimised poses, on
        the square of half-side ``half_m`` around ``centre_xy``, its corner on the lattice of
        ``resolution_m`` (so that a map rebuilt around the same place lines up cell for cell)."""
        res = self.params.resolution_m
        poses = self._graph.poses()
        world = np.concatenate([transform_points(poses[k], self._points[k]) for k in keys])
        origins = np.concatenate([np.broadcast_to(poses[k, :2], self._points[k].shape) for k in keys])
        corner = np.floor((np.asarray(centre_xy) - half_m) / res) * res
        side = int(math.ceil(2.0 * half_m / res))
        spec = GridSpec((float(corner[0]), float(corner[1])), res, (side, side))
        return LikelihoodField.from_points(world, spec, self.params.likelihood_sigma_m, origins)

    def loop_mahalanobis2(self, i: int, j: int, measured_xyyaw: np.ndarray,
                          closure_cov: np.ndarray | None = None) -> float:
        """Squared Mahalanobis distance of ``measured_xyyaw`` ``(3,)`` (keyframe ``j`` seen
        from keyframe ``i < j``, m, m, rad) from the graph's current estimate of that relative
        pose, under :func:`chain_covariance` of the links ``i .. j`` plus a closure's own
        noise ``closure_cov`` ``(3, 3)`` in ``i``'s frame (None: the round ``loop_sigma_*``)."""
        g = self.params.graph
        poses = self._graph.poses()
        rel = between(poses[i], poses[i:j + 1])  # (j - i + 1, 3) the chain in i's frame
        link = np.array([g.odometry_sigma_xy_m, g.odometry_sigma_xy_m, g.odometry_sigma_yaw_rad]) ** 2
        loop = (np.diag(np.array([g.loop_sigma_xy_m, g.loop_sigma_xy_m, g.loop_sigma_yaw_rad]) ** 2)
                if closure_cov is None else np.asarray(closure_cov, dtype=np.float64))
        cov = chain_covariance(rel, link) + loop
        nu = np.asarray(measured_xyyaw, dtype=np.float64) - rel[-1]
        nu[2] = (nu[2] + math.pi) % (2 * math.pi) - math.pi
        return float(nu @ np.linalg.solve(cov, nu))

    def _close_loop(self, key: int, points: np.ndarray) -> bool:
        """Try to close a loop from keyframe ``key`` (scan end points ``points``) to the
        nearest keyframe far enough back along the trajectory; add it when its match scores
        high enough."""
        p = self.params
        if not p.loop_closing or key == 0:
            return False
        t_closure = time.perf_counter()
        poses = self._graph.poses()
        travel = np.asarray(self._travel_at)
        old = travel[key] - travel[:key] >= p.loop_min_travel_m
        dist = np.hypot(*(poses[:key, :2] - poses[key, :2]).T)
        candidates = np.flatnonzero(old & (dist <= p.loop_search_radius_m))
        if not len(candidates):
            return False
        target = int(candidates[np.argmin(dist[candidates])])
        chain = np.arange(max(0, target - p.loop_chain_keyframes),
                          min(key, target + p.loop_chain_keyframes + 1))
        chain = chain[old[chain]]
        half = self.range_max_m + p.loop_matcher.linear_window_m + 2 * p.resolution_m
        field = self._submap(chain, poses[key, :2], half)
        match = match_points(field, points, poses[key], p.loop_matcher)
        timings = self.last_timings_ms
        measured = between(poses[target], match.pose_xyyaw)
        g = p.graph
        shaped = (closure_covariance(match.covariance, g.loop_sigma_xy_m, g.loop_sigma_yaw_rad,
                                     p.loop_matcher.linear_window_m) if p.loop_shape_from_match else None)
        gate_cov = None if shaped is None else rotated_covariance(shaped, float(poses[target, 2]))
        unconfirmed = p.loop_require_refined and p.loop_matcher.refine and not match.refined
        if match.score < p.loop_min_score or unconfirmed or (
                p.loop_gate and self.loop_mahalanobis2(target, key, measured, gate_cov) > p.loop_gate_chi2):
            self._rejected += 1
            timings["closure_ms"] = 1e3 * (time.perf_counter() - t_closure)
            return False
        t0 = time.perf_counter()
        self._graph.add_loop(target, key, measured,
                             None if shaped is None else rotated_covariance(shaped, float(match.pose_xyyaw[2])))
        timings["optimise_ms"] = 1e3 * (time.perf_counter() - t0)
        timings["closure_ms"] = 1e3 * (time.perf_counter() - t_closure)
        return True
