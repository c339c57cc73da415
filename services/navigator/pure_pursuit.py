"""Regulated Pure Pursuit path follower, after Nav2's ``nav2_regulated_pure_pursuit_controller``.

Per control step: find the path point closest to the robot (searching forward from the last one),
pick the carrot at the lookahead distance (``lookahead_time * |v|`` clamped to
``[min_lookahead_m, max_lookahead_m]``, interpolated on the path), and

* rotate in place toward the carrot when its bearing exceeds ``rotate_to_heading_min_angle_rad``
  (angular speed ramped by the robot's ``max_angular_accel_rps2``);
* otherwise drive at the robot's ``max_linear_mps`` regulated down on tight curvature
  (``v * r / regulated_linear_scaling_min_radius_m``) and near obstacles
  (``v * cost_scaling_gain * d / cost_scaling_dist_m``, d the distance to the nearest obstacle),
  floored at ``regulated_linear_scaling_min_speed_m_s``, then slowed on approach to the path end;
  ``w = v * curvature`` with curvature ``2 y / L^2`` of the carrot in the robot frame, clamped
  to the robot's ``max_angular_rps``;
* where the arc toward the carrot would come nearer an obstacle than the robot's passage
  radius (footprint plus the planner's clearance, :class:`shared.robot.RobotParams`) and nearer
  than the robot is now, take a nearer carrot: the lookahead times
  ``tracking_lookahead_factor``, again, down to ``min_tracking_lookahead_m``, until the arc
  stays out (status ``tracking_close``);
* project the command forward up to ``max_allowed_time_to_collision_s`` (and no farther than the
  carrot) and stop with status ``collision_imminent`` if a projected pose enters the inscribed
  radius of an obstacle (or unknown space when that is not traversable).

The nearer carrot is not Nav2's. The planner keeps the path at least the passage radius from
every obstacle cell, but an arc to a carrot past a corner cuts inside it: on an unseen house
(house 1002) the robot passed a cabinet's corner 7 cm inside a path that kept 0.28 m, at 0.23 m
from the obstacle cells by its estimate, which was 2.8 cm off, and drove into the corner for
187 ticks. Stopping at a wider margin instead locked the robot in narrow passages, where any
motion nears one side; the nearer carrot only brings the robot back to the path, and the
hard stop stays at the footprint.

Unlike Nav2, which reports a collision whenever the robot already sits inside inflated space, a
projected pose inside the inscribed radius only counts when it is closer to the obstacle than the
robot is now: a robot nudged into inflated space can drive out of it instead of stalling.

The speed limits are the robot's (config section ``robot``, :mod:`shared.robot`), which the sim
enforces: Nav2's ``desired_linear_vel``, ``max_angular_accel`` and the angular clamp are not
parameters of their own here, so the controller never plans a speed the robot does not have.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from shared.grid import GridSpec
from shared.params import Params, param
from shared.pose import wrap_angle
from shared.robot import RobotParams

from .costmap import CostmapLayers, CostmapParams, obstacle_distance_at

RPP_STATUSES = ("tracking", "tracking_close", "rotating_to_heading", "collision_imminent", "no_path")


@dataclass(frozen=True)
class RppParams(Params):
    """Regulated Pure Pursuit parameters (Nav2 defaults); the speed limits are the robot's."""

    lookahead_time_s: float = param(
        1.5, "lookahead distance = this time * current speed", source="Nav2"
    )
    min_lookahead_m: float = param(0.3, "lower clamp of the lookahead distance", source="Nav2",
                                   gt=0)
    max_lookahead_m: float = param(0.9, "upper clamp of the lookahead distance", source="Nav2")
    use_velocity_scaled_lookahead: bool = param(
        True, "scale the lookahead with speed (else always max_lookahead_m)", source="Nav2"
    )
    use_rotate_to_heading: bool = param(
        True, "rotate in place when the carrot bearing is large", source="Nav2"
    )
    rotate_to_heading_min_angle_rad: float = param(
        0.785, "carrot bearing above which the robot rotates in place", source="Nav2"
    )
    rotate_to_heading_angular_vel_rad_s: float = param(
        1.8, "angular speed of the in-place rotation", source="Nav2"
    )
    use_regulated_linear_velocity_scaling: bool = param(
        True, "slow down on tight curvature", source="Nav2"
    )
    regulated_linear_scaling_min_radius_m: float = param(
        0.9, "turning radius below which speed is scaled down", source="Nav2", gt=0
    )
    regulated_linear_scaling_min_speed_m_s: float = param(
        0.25, "floor of the regulated speed", source="Nav2"
    )
    use_cost_regulated_linear_velocity_scaling: bool = param(
        True, "slow down near obstacles", source="Nav2"
    )
    cost_scaling_dist_m: float = param(
        0.6, "obstacle distance below which speed is scaled down", source="Nav2", gt=0
    )
    cost_scaling_gain: float = param(1.0, "gain of the obstacle-distance scaling", source="Nav2")
    approach_velocity_scaling_dist_m: float = param(
        0.6, "remaining path length below which the robot slows down", source="Nav2", ge=0
    )
    min_approach_linear_velocity_m_s: float = param(
        0.05, "lowest speed while approaching the path end", source="Nav2"
    )
    use_collision_detection: bool = param(
        True, "project the command forward and stop before a collision", source="Nav2"
    )
    max_allowed_time_to_collision_s: float = param(
        1.0, "how far ahead in time the command is projected for collisions", source="Nav2"
    )
    max_robot_pose_search_dist_m: float = param(
        2.0, "path length searched forward from the last closest point", source="doorway-explorer"
    )
    use_close_tracking: bool = param(
        True, "take a nearer carrot where the arc to the carrot would come inside the robot's "
        "passage radius (footprint + clearance) of an obstacle, and nearer it than the robot is",
        source="doorway-explorer (docs/architecture.md Navigation)"
    )
    tracking_lookahead_factor: float = param(
        0.5, "each nearer carrot's lookahead over the one before", source="doorway-explorer",
        gt=0, lt=1
    )
    min_tracking_lookahead_m: float = param(
        0.15, "the nearest carrot close tracking takes", source="doorway-explorer", gt=0
    )

    def __post_init__(self) -> None:
        if not self.min_lookahead_m <= self.max_lookahead_m:
            raise ValueError("need min_lookahead_m <= max_lookahead_m, got "
                             f"{self.min_lookahead_m}, {self.max_lookahead_m}")


@dataclass(frozen=True)
class RppCommand:
    """One controller output: ``v_m_s``, ``w_rad_s``, ``status`` (:data:`RPP_STATUSES`), the
    carrot in world metres, the lookahead used, the path length left from the closest point,
    and the index of that closest path point."""

    v_m_s: float
    w_rad_s: float
    status: str
    carrot_xy: tuple[float, float] | None = None
    lookahead_m: float = 0.0
    remaining_m: float = 0.0
    closest_index: int = 0


def _unicycle(pose: np.ndarray, v: float, w: float, t: np.ndarray) -> np.ndarray:
    """Poses ``(len(t), 3)`` reached from ``pose`` after times ``t`` at constant (v, w)."""
    x, y, th = pose
    if abs(w) < 1e-9:
        return np.stack([x + v * t * np.cos(th), y + v * t * np.sin(th), np.full_like(t, th)], 1)
    th_t = th + w * t
    return np.stack(
        [x + v / w * (np.sin(th_t) - np.sin(th)), y - v / w * (np.cos(th_t) - np.cos(th)), th_t], 1
    )


class RegulatedPurePursuit:
    """Stateful path follower: :meth:`set_path`, then :meth:`compute` once per control step."""

    def __init__(
        self,
        params: RppParams | None = None,
        costmap: CostmapParams | None = None,
        robot: RobotParams | None = None,
    ) -> None:
        """``robot``: the body and limits of config section ``robot`` (the default robot's when
        None): its footprint is what the collision check projects forward, its speed limits
        the cruise speed, the angular clamp and the in-place rotation's ramp."""
        self.params = params or RppParams()
        self.costmap_params = costmap or CostmapParams()
        self.robot = robot if robot is not None else RobotParams()
        self.footprint_radius_m = self.robot.footprint_radius_m
        self.reset()

    def reset(self) -> None:
        """Drop the path and the controller's memory."""
        self.path_xy = np.zeros((0, 2))
        self._arc = np.zeros(0)
        self._closest = 0

    def set_path(self, path_xy: np.ndarray) -> None:
        """Follow ``path_xy`` ``(K, 2)`` float64 world metres from its start."""
        p = np.asarray(path_xy, dtype=np.float64)
        if p.ndim != 2 or p.shape[1] != 2 or not np.all(np.isfinite(p)):
            raise ValueError(f"path_xy must be a finite (K, 2) array, got shape {p.shape}")
        self.path_xy = p
        seg = np.hypot(*np.diff(p, axis=0).T) if len(p) > 1 else np.zeros(0)
        self._arc = np.concatenate([[0.0], np.cumsum(seg)])
        self._closest = 0

    @property
    def closest_index(self) -> int:
        """Index of the path point closest to the robot at the last step."""
        return self._closest

    def remaining_m(self) -> float:
        """Path length left from the last closest point."""
        return float(self._arc[-1] - self._arc[self._closest]) if len(self._arc) else 0.0

    def lookahead(self, speed_m_s: float) -> float:
        p = self.params
        if not p.use_velocity_scaled_lookahead:
            return p.max_lookahead_m
        return float(
            np.clip(abs(speed_m_s) * p.lookahead_time_s, p.min_lookahead_m, p.max_lookahead_m)
        )

    def _update_closest(self, xy: np.ndarray) -> None:
        end = np.searchsorted(
            self._arc, self._arc[self._closest] + self.params.max_robot_pose_search_dist_m, "right"
        )
        window = self.path_xy[self._closest : max(end, self._closest + 1)]
        d2 = ((window - xy) ** 2).sum(axis=1)
        self._closest += int(np.argmin(d2))

    def _carrot(self, xy: np.ndarray, lookahead_m: float) -> np.ndarray:
        rest = self.path_xy[self._closest :]
        d = np.hypot(rest[:, 0] - xy[0], rest[:, 1] - xy[1])
        beyond = np.flatnonzero(d >= lookahead_m)
        if len(beyond) == 0:
            return rest[-1]
        i = int(beyond[0])
        if i == 0:
            return rest[0]
        # Intersect the lookahead circle with the segment that crosses it.
        a, b = rest[i - 1] - xy, rest[i] - xy
        ab = b - a
        qa, qb, qc = ab @ ab, 2.0 * (a @ ab), a @ a - lookahead_m**2
        disc = max(qb * qb - 4.0 * qa * qc, 0.0)
        s = (-qb + np.sqrt(disc)) / (2.0 * qa) if qa > 0 else 1.0
        return xy + a + np.clip(s, 0.0, 1.0) * ab

    def _distance_at(self, xy: np.ndarray, layers: CostmapLayers, spec: GridSpec) -> np.ndarray:
        """Obstacle distance at world points ``(N, 2)`` (exact within the footprint radius and
        a margin, :func:`~services.navigator.costmap.obstacle_distance_at`); ``-inf`` outside the
        grid or on unknown cells when unknown is not traversable (both count as collisions)."""
        out = obstacle_distance_at(layers, spec, xy, self.footprint_radius_m + spec.resolution_m)
        if not self.costmap_params.unknown_traversable:
            rc = spec.world_to_cell(xy)
            inside = spec.inside(rc)
            unknown = np.zeros(len(out), dtype=bool)
            unknown[inside] = layers.unknown[rc[inside, 0], rc[inside, 1]]
            out[unknown] = -np.inf
        return out

    def _collision_ahead(
        self,
        pose: np.ndarray,
        v: float,
        w: float,
        carrot_dist: float,
        layers: CostmapLayers,
        spec: GridSpec,
        radius_m: float | None = None,
    ) -> bool:
        """Whether the arc at ``(v, w)`` from ``pose``, out to ``carrot_dist``, comes within
        ``radius_m`` (default: the footprint) of an obstacle and nearer than ``pose`` is."""
        p = self.params
        res = spec.resolution_m
        if abs(v) > 1e-6:
            dt = res / abs(v)
        elif abs(w) > 1e-6:
            dt = np.arctan2(res, self.footprint_radius_m) / abs(w)
        else:
            return False
        n = int(np.floor(p.max_allowed_time_to_collision_s / dt))
        if n < 1:
            n = 1
        t = dt * np.arange(1, n + 1)
        poses = _unicycle(pose, v, w, t)
        within = np.hypot(poses[:, 0] - pose[0], poses[:, 1] - pose[1]) <= carrot_dist
        poses = poses[within] if within.any() else poses[:1]
        d = self._distance_at(poses[:, :2], layers, spec)
        d_now = self._distance_at(pose[None, :2], layers, spec)[0]
        radius = self.footprint_radius_m if radius_m is None else radius_m
        return bool(np.any((d <= radius) & (d < d_now)))

    def compute(
        self,
        pose_xyyaw: np.ndarray,
        speed_vw: tuple[float, float],
        layers: CostmapLayers,
        spec: GridSpec,
        dt_s: float,
    ) -> RppCommand:
        """Command for the robot at ``pose_xyyaw`` ``(3,)`` (m, m, rad) moving at ``speed_vw``
        (m/s, rad/s), given the costmap ``layers`` on ``spec`` and the control period ``dt_s``."""
        p = self.params
        pose = np.asarray(pose_xyyaw, dtype=np.float64)
        if pose.shape != (3,) or not np.all(np.isfinite(pose)):
            raise ValueError(f"pose_xyyaw must be 3 finite numbers, got {pose_xyyaw!r}")
        if len(self.path_xy) == 0:
            return RppCommand(0.0, 0.0, "no_path")
        v_now, w_now = float(speed_vw[0]), float(speed_vw[1])
        xy = pose[:2]
        self._update_closest(xy)
        remaining = self.remaining_m() + float(np.hypot(*(self.path_xy[self._closest] - xy)))
        lookahead = self.lookahead(v_now)
        v, w, status, carrot, carrot_dist = self._steer(pose, lookahead, w_now, remaining, layers, spec, dt_s)
        if p.use_close_tracking:
            passage = self.robot.passage_radius_m
            nearer = False
            while (lookahead > p.min_tracking_lookahead_m and status == "tracking" and self._collision_ahead(
                    pose, v, w, max(carrot_dist, spec.resolution_m), layers, spec, passage)):
                lookahead = max(lookahead * p.tracking_lookahead_factor, p.min_tracking_lookahead_m)
                v, w, status, carrot, carrot_dist = self._steer(pose, lookahead, w_now, remaining, layers, spec, dt_s)
                nearer = True
            if nearer and status == "tracking":
                status = "tracking_close"
        if p.use_collision_detection and self._collision_ahead(
            pose, v, w, max(carrot_dist, spec.resolution_m), layers, spec
        ):
            v, w, status = 0.0, 0.0, "collision_imminent"
        return RppCommand(
            v, w, status, (float(carrot[0]), float(carrot[1])), lookahead, remaining, self._closest
        )

    def _steer(
        self,
        pose: np.ndarray,
        lookahead: float,
        w_now: float,
        remaining: float,
        layers: CostmapLayers,
        spec: GridSpec,
        dt_s: float,
    ) -> tuple[float, float, str, np.ndarray, float]:
        """``(v, w, status, carrot_xy, carrot_dist)`` toward the carrot at ``lookahead``: the
        in-place rotation or the regulated arc (module docstring), before the collision check."""
        p = self.params
        xy = pose[:2]
        carrot = self._carrot(xy, lookahead)
        dx, dy = carrot - xy
        c, s = np.cos(pose[2]), np.sin(pose[2])
        cx, cy = c * dx + s * dy, -s * dx + c * dy
        carrot_dist = float(np.hypot(cx, cy))
        bearing = float(wrap_angle(np.arctan2(cy, cx))) if carrot_dist > 1e-9 else 0.0

        if p.use_rotate_to_heading and abs(bearing) > p.rotate_to_heading_min_angle_rad:
            w = np.sign(bearing) * p.rotate_to_heading_angular_vel_rad_s
            step = self.robot.max_angular_accel_rps2 * dt_s
            w = float(np.clip(w, w_now - step, w_now + step))
            v, status = 0.0, "rotating_to_heading"
        else:
            curvature = 2.0 * cy / carrot_dist**2 if carrot_dist > 1e-9 else 0.0
            v = self._regulated_speed(curvature, xy, remaining, layers, spec)
            w, status = v * curvature, "tracking"
        w_max = self.robot.max_angular_rps
        w = float(np.clip(w, -w_max, w_max))
        return v, w, status, carrot, carrot_dist

    def _regulated_speed(
        self,
        curvature: float,
        xy: np.ndarray,
        remaining_m: float,
        layers: CostmapLayers,
        spec: GridSpec,
    ) -> float:
        p = self.params
        v = v_max = self.robot.max_linear_mps
        curvature_v = cost_v = v
        if p.use_regulated_linear_velocity_scaling and abs(curvature) > 1e-9:
            radius = 1.0 / abs(curvature)
            if radius < p.regulated_linear_scaling_min_radius_m:
                curvature_v = v * radius / p.regulated_linear_scaling_min_radius_m
        if p.use_cost_regulated_linear_velocity_scaling:
            d = float(self._distance_at(xy[None, :], layers, spec)[0])
            # Nav2 infers d from the inflation cost, which is zero beyond the inflation radius.
            in_inflation = d <= self.costmap_params.inflation_radius_m
            if np.isfinite(d) and in_inflation and d < p.cost_scaling_dist_m:
                cost_v = v * p.cost_scaling_gain * max(d, 0.0) / p.cost_scaling_dist_m
        v = max(min(curvature_v, cost_v), p.regulated_linear_scaling_min_speed_m_s)
        if remaining_m < p.approach_velocity_scaling_dist_m:
            approach = max(
                v * remaining_m / p.approach_velocity_scaling_dist_m,
                p.min_approach_linear_velocity_m_s,
            )
            v = min(v, approach)
        return float(min(v, v_max))
